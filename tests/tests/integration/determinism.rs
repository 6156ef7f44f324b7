//! Same seed and same agent behaviour ⇒ bit-identical episodes, whether the world runs in one
//! process (agents called directly) or over loopback gRPC (env server + agent servers); and an
//! episode's randomness depends only on (seed, episode index), so 50 + 50 episodes equal 100.

use futures::StreamExt;
use paprl_agent::policy::RandomPolicy;
use paprl_env::world::World;
use paprl_lab::harness::join_in_process;
use paprl_proto::v1::*;
use paprl_tests::*;

const SEED: u64 = 17;
const EPISODES: u32 = 100;
const AGENT_SEEDS: [u64; 3] = [101, 202, 303];

fn scene() -> paprl_env::scene::SceneSpec {
    paprl_env::scene::builtin("mixed").unwrap()
}

async fn in_process() -> Vec<EpisodeResult> {
    let args = <paprl_env::EnvArgs as clap::Parser>::try_parse_from([
        "paprl-env",
        "--seed",
        &SEED.to_string(),
        "--decide-timeout-ms",
        GENEROUS_DECIDE_MS,
    ])
    .unwrap();
    let world = World::new(scene(), args.world_config());
    for (slot, seed) in scene().slots.iter().zip(AGENT_SEEDS) {
        join_in_process(&world, slot, "random", Box::new(RandomPolicy::new(slot.class, seed))).unwrap();
    }
    let mut runner = world.runner().await;
    let mut out = Vec::new();
    for _ in 0..EPISODES {
        out.push(world.run_episode(&mut runner).await);
    }
    out
}

async fn over_grpc(batches: &[u32]) -> Vec<EpisodeResult> {
    // A generous deadline: the equality must not depend on the machine's load.
    let env = InProcessEnv::start(&[
        "--scene",
        "mixed",
        "--seed",
        &SEED.to_string(),
        "--decide-timeout-ms",
        GENEROUS_DECIDE_MS,
    ])
    .await;
    let mut c = env.client().await;
    let mut agents = Vec::new();
    for (i, (slot, seed)) in scene().slots.iter().zip(AGENT_SEEDS).enumerate() {
        let at = format!("{},{}", slot.x, slot.y);
        let class = slot.class.as_str();
        let seed = seed.to_string();
        agents.push(InProcessAgent::start(&["--env", &env.addr, "--class", class, "--at", &at, "--seed", &seed]).await);
        // Join one at a time so object ids follow the slots, as in the in-process run.
        wait_objects(&mut c, i + 1).await;
    }
    let mut out = Vec::new();
    for &n in batches {
        let mut s = c.run_episodes(RunEpisodesRequest { episodes: n }).await.unwrap().into_inner();
        while let Some(r) = s.next().await {
            out.push(r.unwrap());
        }
    }
    for a in agents {
        a.stop().await;
    }
    env.stop().await;
    out
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn in_process_and_grpc_give_identical_episodes() {
    let local = in_process().await;
    let remote = over_grpc(&[EPISODES]).await;
    assert_eq!(local.len(), remote.len());
    let acted: usize = local.iter().map(|r| r.objects.iter().filter(|o| o.acted).count()).sum();
    assert!(acted > 100, "objects hardly acted ({acted}); the comparison would be vacuous");
    assert!(local.iter().all(|r| r.objects.iter().all(|o| !o.failed)), "a decision failed: the runs may differ");
    for (a, b) in local.iter().zip(&remote) {
        assert_eq!(a, b, "episode {} differs", a.episode);
        assert_eq!(a.reward.to_bits(), b.reward.to_bits());
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn fifty_plus_fifty_equals_one_hundred() {
    let whole = over_grpc(&[100]).await;
    let split = over_grpc(&[50, 50]).await;
    assert_eq!(whole.len(), 100);
    assert_eq!(whole, split);
}
