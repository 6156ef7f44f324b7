//! Load as people run it: one `paprl-env` process and 256 `paprl-agent` processes (random
//! rotating walls) on a generated 256-slot scene, on loopback. Asserts what must hold: every
//! agent joins, 300 episodes run with every object in the world and no call failing, and every
//! agent got exactly one EndEpisode per episode it acted in. Prints, never asserts: episodes/s,
//! decisions per episode, the Decide round trip of a probe agent process under that load (p50,
//! p99), and the memory of an agent process (resident, proportional and private), idle after
//! joining and after the episodes.
//! A test binary of its own, so that nothing else runs beside it.

use std::path::Path;
use std::time::{Duration, Instant};

use paprl_env::scene::{SceneSpec, SlotSpec};
use paprl_proto::v1::*;
use paprl_tests::launch::{AgentSpec, LocalWorld};
use paprl_tests::*;

const EXE: &str = env!("CARGO_BIN_EXE_paprl-under-test");
const AGENTS: usize = 256;
const EPISODES: u32 = 300;
/// Everything this test does, bounded (starting 256 processes on two loaded cores included).
const WHOLE_TEST: Duration = Duration::from_secs(900);

/// `single-rotating` with 255 more short walls on a grid under the spawn region, clear of the
/// first wall, so that a falling ball meets several of them (every agent is asked sometimes).
fn scene_file(dir: &Path) -> (String, SceneSpec) {
    let mut s: SceneSpec = paprl_env::scene::builtin("single-rotating").expect("built in");
    s.name = format!("load-{AGENTS}");
    let first = s.slots[0].clone();
    let half = first.size / 2.0;
    'grid: for row in 0..17 {
        for col in 0..17 {
            let (x, y) = (0.7 + 1.15 * f64::from(col), 1.0 + 0.95 * f64::from(row));
            // Clear of the first wall's swept sectors (|θ| ≤ π/10) by a ball's width.
            let (dx, dy) = (x - first.x, y - first.y);
            if dx.abs() < half + 1.0 && dy.abs() < half * (std::f64::consts::PI / 10.0).sin() + 1.0 {
                continue;
            }
            s.slots.push(SlotSpec { x, y, size: 0.5, ..first.clone() });
            if s.slots.len() == AGENTS {
                break 'grid;
            }
        }
    }
    assert_eq!(s.slots.len(), AGENTS, "the grid has room for every agent");
    s.validate().expect("the generated scene is valid");
    let path = dir.join(format!("load-{AGENTS}.toml"));
    std::fs::write(&path, s.to_toml()).expect("scene written");
    (path.display().to_string(), s)
}

/// A process's memory, MiB: resident (RSS, counting the binary's pages every process shares),
/// proportional (PSS: shared pages divided among their users) and private (USS: what the process
/// alone holds, given back when it exits), from `/proc/PID/smaps_rollup`.
#[derive(Clone, Copy, Debug)]
struct Memory {
    rss: f64,
    pss: f64,
    private: f64,
}

fn memory(pid: u32) -> Option<Memory> {
    let rollup = std::fs::read_to_string(format!("/proc/{pid}/smaps_rollup")).ok()?;
    let kb = |key: &str| {
        rollup
            .lines()
            .find_map(|l| l.strip_prefix(key))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
    };
    let mib = |v: f64| v / 1024.0;
    Some(Memory {
        rss: mib(kb("Rss:")?),
        pss: mib(kb("Pss:")?),
        private: mib(kb("Private_Clean:")? + kb("Private_Dirty:")?),
    })
}

fn median_max(mut v: Vec<f64>) -> (f64, f64) {
    v.sort_by(f64::total_cmp);
    (v[v.len() / 2], v[v.len() - 1])
}

fn agent_name(i: usize) -> String {
    format!("agent-{i:03}")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_hundred_fifty_six_agent_processes_on_one_env() {
    tokio::time::timeout(WHOLE_TEST, run()).await.expect("the 256-process load test finished in time");
}

async fn run() {
    let dir = tempfile::tempdir().expect("temp dir");
    let (scene, spec) = scene_file(dir.path());
    let mut w = LocalWorld::new(Path::new(EXE), dir.path());
    // Deadlines and leases no call misses on two loaded cores: the assertions count calls.
    let env_flags: Vec<String> = [
        "--scene",
        &scene,
        "--max-objects",
        &AGENTS.to_string(),
        "--decide-timeout-ms",
        GENEROUS_DECIDE_MS,
        "--end-episode-timeout-ms",
        GENEROUS_DECIDE_MS,
        "--lease-ms",
        GENEROUS_DECIDE_MS,
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    w.start_env(&env_flags).await.expect("env starts and serves");
    let mut c = w.env_client().expect("env client");

    // One at a time, each waited on until it serves and has joined (so object ids follow the
    // slots' order).
    let started = Instant::now();
    let mut ids = Vec::with_capacity(AGENTS);
    let mut pids = Vec::with_capacity(AGENTS);
    for (i, slot) in spec.slots.iter().enumerate() {
        let mut a = AgentSpec::new("rotating-wall", "random", i as u64);
        a.at = Some((slot.x, slot.y));
        a.join_timeout_s = 300;
        ids.push(w.start_agent(&agent_name(i), &a).await.unwrap_or_else(|e| panic!("agent {i}: {e}")));
        pids.push(w.service(&agent_name(i)).and_then(|s| s.child.id()).expect("a running agent has a pid"));
    }
    let joined_s = started.elapsed().as_secs_f64();
    let listed = w.wait_objects(AGENTS).await.expect("every agent is listed");
    assert_eq!(listed.len(), AGENTS);
    let idle: Vec<Memory> = pids.iter().filter_map(|&p| memory(p)).collect();
    assert_eq!(idle.len(), AGENTS, "every agent process is alive after joining");

    // A probe agent process that never joins (its env address refuses connections): its Decide
    // round trips while the world runs are the latency figure.
    let (held, dead) = reserve_port();
    const PROBE_SECRET: &str = "probe-secret-of-the-process-load-test";
    let probe_args: Vec<String> =
        ["agent", "--env", &dead, "--class", "rotating-wall", "--method", "random", "--object-secret", PROBE_SECRET]
            .iter()
            .map(|s| s.to_string())
            .collect();
    let probe_addr = launch::spawn(Path::new(EXE), dir.path(), "probe", &probe_args).await.expect("probe starts");
    launch::wait_healthy(&probe_addr.addr, "paprl.v1.ObjectAgent", Duration::from_secs(60))
        .await
        .expect("probe serves");
    let probe_client = object_agent_client::ObjectAgentClient::connect(format!("http://{}", probe_addr.addr))
        .await
        .expect("probe connects");
    let probing = Probe::start(probe_client, PROBE_SECRET).await;

    let t = Instant::now();
    let results = run_episodes(&mut c, EPISODES).await;
    let episodes_per_s = results.len() as f64 / t.elapsed().as_secs_f64();
    let times = probing.finish().await;
    assert_eq!(results.len(), EPISODES as usize);
    let mut acted = std::collections::BTreeMap::<u64, u64>::new();
    let mut decisions = 0u64;
    for r in &results {
        assert_eq!(r.objects.len(), AGENTS, "episode {}: every agent is in the world", r.episode);
        assert!(r.objects.iter().all(|o| !o.failed), "a call failed under load: episode {}", r.episode);
        assert!(r.removed.is_empty(), "episode {} removed {:?}", r.episode, r.removed);
        for o in r.objects.iter().filter(|o| o.acted) {
            *acted.entry(o.object_id).or_default() += 1;
            decisions += 1;
        }
    }
    // The first wall and enough of the grid acted to make this a test of many agents.
    assert!(acted.len() >= 20, "only {} distinct objects acted in {EPISODES} episodes", acted.len());
    // Exactly one EndEpisode per acted episode: each agent's own count against the results.
    for (i, id) in ids.iter().enumerate() {
        let addr = w.service(&agent_name(i)).expect("agent").addr.clone();
        let mut a = object_agent_client::ObjectAgentClient::connect(format!("http://{addr}")).await.expect("connect");
        let d = a.describe(DescribeRequest {}).await.expect("Describe").into_inner();
        assert_eq!(d.object_id, *id);
        assert_eq!(d.episodes_ended, acted.get(id).copied().unwrap_or(0), "object {id}: EndEpisodes");
        assert_eq!(d.decisions, d.episodes_ended, "object {id}: decisions");
    }
    let after: Vec<Memory> = pids.iter().filter_map(|&p| memory(p)).collect();
    assert_eq!(after.len(), AGENTS, "every agent process is alive after the episodes");
    let env_mem = w.service("env").and_then(|s| s.child.id()).and_then(memory);

    let describe = |m: &[Memory]| {
        let (rss, _) = median_max(m.iter().map(|m| m.rss).collect());
        let (pss, _) = median_max(m.iter().map(|m| m.pss).collect());
        let (private, private_max) = median_max(m.iter().map(|m| m.private).collect());
        format!("RSS {rss:.1}, PSS {pss:.1}, private {private:.1} (max {private_max:.1})")
    };
    println!(
        "load-processes: {AGENTS} agent processes joined in {joined_s:.1} s; {EPISODES} episodes at {episodes_per_s:.1} \
         episodes/s, {:.2} decisions an episode ({} distinct objects acted)",
        decisions as f64 / f64::from(EPISODES),
        acted.len()
    );
    println!(
        "load-processes: Decide round trip of a probe agent process under it ({} calls): p50 {:.2} ms, p99 {:.2} ms, \
         max {:.2} ms",
        times.len(),
        quantile(&times, 0.5),
        quantile(&times, 0.99),
        quantile(&times, 1.0)
    );
    println!(
        "load-processes: memory per agent process, MiB, medians: idle after joining {}; after the episodes {}; \
         all {AGENTS} agents' PSS {:.0} MiB; the env: {}",
        describe(&idle),
        describe(&after),
        after.iter().map(|m| m.pss).sum::<f64>(),
        env_mem.map_or("unread".to_string(), |m| describe(&[m]))
    );

    // Everything goes: the agents leave, the world empties.
    let mut probe_service = probe_addr;
    probe_service.stop().await;
    drop(held);
    w.stop().await;
}
