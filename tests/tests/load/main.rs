//! Load: one environment with 100 joined agents (real gRPC servers in this process) on a
//! generated 100-slot scene, 1,000 episodes with churn (five objects leave and five join every
//! 50 episodes) while 300 WatchEpisodes watchers never read. Asserts what must survive: no
//! panic, exactly one EndEpisode per acted episode, the world never stalls, and file
//! descriptors, tasks and memory back to (near) their baseline afterwards. Throughput under this
//! load (episodes/s with and without the idle watchers) is printed, never asserted. A test binary
//! of its own, so that the process-wide counts are this test's alone.

use std::collections::BTreeMap;

use paprl_env::scene::{SceneSpec, SlotSpec};
use paprl_proto::v1::*;
use paprl_tests::*;

const OBJECTS: usize = 100;
const EPISODES: u32 = 1000;
const CHURN_EVERY: u32 = 50;
const CHURN: usize = 5;
const WATCHERS: usize = 300;
/// Episodes in each timed batch of the throughput figures.
const RATE_EPISODES: u32 = 300;

/// `single-rotating` with 99 more rotating-wall slots on a grid above the spawn region.
fn scene_file(dir: &std::path::Path) -> String {
    let mut s: SceneSpec = paprl_env::scene::builtin("single-rotating").unwrap();
    s.name = "load-100".into();
    let first = s.slots[0].clone();
    for i in 0..(OBJECTS - 1) {
        let (col, row) = (i % 11, i / 11);
        s.slots.push(SlotSpec { x: 1.0 + 1.8 * col as f64, y: 2.0 + 1.9 * row as f64, size: 0.6, ..first.clone() });
    }
    s.validate().expect("the generated scene is valid");
    let path = dir.join("load-100.toml");
    std::fs::write(&path, s.to_toml()).unwrap();
    path.to_str().unwrap().to_string()
}

fn open_fds() -> usize {
    std::fs::read_dir("/proc/self/fd").map_or(0, |d| d.count())
}

fn rss_mib() -> f64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
        .map_or(0.0, |kb| kb / 1024.0)
}

async fn start_agent(env: &str, slot: &SlotSpec, seed: usize) -> InProcessAgent {
    let at = format!("{},{}", slot.x, slot.y);
    let seed = seed.to_string();
    InProcessAgent::start(&[
        "--env",
        env,
        "--class",
        "rotating-wall",
        "--at",
        &at,
        "--method",
        "random",
        "--seed",
        &seed,
    ])
    .await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_hundred_agents_a_thousand_episodes_with_churn_and_idle_watchers() {
    let dir = tempfile::tempdir().unwrap();
    let scene = scene_file(dir.path());
    let spec = SceneSpec::load(&scene).unwrap();
    let fds_before = open_fds();
    let rss_before = rss_mib();
    let tasks_before = tokio::runtime::Handle::current().metrics().num_alive_tasks();
    let env = InProcessEnv::start(&["--scene", &scene, "--max-objects", "100", "--watch-buffer", "16"]).await;
    let mut c = env.client().await;
    let mut agents: BTreeMap<usize, InProcessAgent> = BTreeMap::new();
    let mut seed = 0;
    for (i, slot) in spec.slots.iter().enumerate() {
        agents.insert(i, start_agent(&env.addr, slot, seed).await);
        seed += 1;
    }
    wait_objects(&mut c, OBJECTS).await;
    // Batches long enough (a few seconds each) that the machine's own noise averages out.
    let rate = async |c: &mut environment_client::EnvironmentClient<tonic::transport::Channel>| {
        let t = std::time::Instant::now();
        let rs = run_episodes(c, RATE_EPISODES).await;
        let bytes = rs.iter().map(prost::Message::encoded_len).sum::<usize>() / rs.len();
        (rs.len() as f64 / t.elapsed().as_secs_f64(), bytes)
    };
    let (alone, result_bytes) = rate(&mut c).await;
    // 300 watchers that never read: their buffers fill, the world must not wait for them.
    let mut watchers = Vec::new();
    for _ in 0..WATCHERS {
        let mut w = env.client().await;
        watchers.push(w.watch_episodes(WatchEpisodesRequest {}).await.unwrap().into_inner());
    }
    // While their flow-control windows fill, every result goes to every watcher.
    let (watched, _) = rate(&mut c).await;

    // acted[object id] over every result since the counts below start (the 200 timed episodes
    // are counted by the agents too, so they are read back first).
    let mut acted: BTreeMap<u64, u64> = BTreeMap::new();
    for a in agents.values() {
        let d = a.client().await.describe(DescribeRequest {}).await.unwrap().into_inner();
        acted.insert(d.object_id, d.episodes_ended);
    }
    // A probe agent in the same process, under the same load, that never joins (its env address
    // refuses connections): its Decide round trips while the world runs are the figure to print.
    let (held, dead) = reserve_port();
    const PROBE_SECRET: &str = "probe-secret-of-the-load-test";
    let probe = InProcessAgent::start(&[
        "--env",
        &dead,
        "--class",
        "rotating-wall",
        "--method",
        "random",
        "--object-secret",
        PROBE_SECRET,
    ])
    .await;
    let probing = Probe::start(probe.client().await, PROBE_SECRET).await;
    let mut ran = 0;
    let mut churned = 0;
    while ran < EPISODES {
        for r in run_episodes(&mut c, CHURN_EVERY).await {
            assert!(r.objects.iter().all(|o| !o.failed), "a call failed under load: {r:?}");
            for o in r.objects.iter().filter(|o| o.acted) {
                *acted.entry(o.object_id).or_default() += 1;
            }
        }
        ran += CHURN_EVERY;
        // Every agent got exactly one EndEpisode per episode it acted in (the env waits for
        // them before answering), then five leave and five newcomers take their slots.
        let leaving: Vec<usize> = (0..CHURN).map(|k| (churned * CHURN + k * 7) % OBJECTS).collect();
        for slot in &leaving {
            let a = agents.remove(slot).unwrap();
            let d = a.client().await.describe(DescribeRequest {}).await.unwrap().into_inner();
            assert_eq!(d.episodes_ended, acted.get(&d.object_id).copied().unwrap_or(0), "object {}", d.object_id);
            assert_eq!(d.decisions, d.episodes_ended);
            a.stop().await;
        }
        for slot in &leaving {
            agents.insert(*slot, start_agent(&env.addr, &spec.slots[*slot], seed).await);
            seed += 1;
        }
        churned += 1;
        wait_objects(&mut c, OBJECTS).await;
    }
    for a in agents.values() {
        let d = a.client().await.describe(DescribeRequest {}).await.unwrap().into_inner();
        assert_eq!(d.episodes_ended, acted.get(&d.object_id).copied().unwrap_or(0), "object {}", d.object_id);
    }
    let times = probing.finish().await;
    println!(
        "load: Decide round trip under it (a random agent, {} calls): p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms",
        times.len(),
        quantile(&times, 0.5),
        quantile(&times, 0.99),
        quantile(&times, 1.0)
    );
    probe.stop().await;
    drop(held);
    let peak_rss = rss_mib();
    assert!(acted.len() > 10, "too few objects ever acted to prove anything: {}", acted.len());

    // Long after their windows filled: nothing more can go to them, the world runs on.
    let (watched_late, _) = rate(&mut c).await;
    // The idle watchers were sent results all along (what their flow-control windows took):
    // the first one each holds is a whole result of the world's first watched episode or later.
    for w in watchers.iter_mut().step_by(50) {
        let m = tokio::time::timeout(TIMEOUT, w.message()).await.expect("a buffered result").unwrap().unwrap();
        let r = m.result.expect("a result");
        assert!(
            r.objects.len() == OBJECTS && r.episode >= u64::from(RATE_EPISODES),
            "episode {} with {} objects",
            r.episode,
            r.objects.len()
        );
    }
    drop(watchers);
    let (alone_after, _) = rate(&mut c).await;
    println!(
        "load: {OBJECTS} objects ({result_bytes} bytes a result), episodes/s over {RATE_EPISODES}: {alone:.0} with no \
         watcher, {watched:.0} in the first {RATE_EPISODES} after {WATCHERS} idle watchers connected, \
         {watched_late:.0} after {EPISODES} more, {alone_after:.0} once they left"
    );
    // Everything goes; what it held is given back.
    for (_, a) in std::mem::take(&mut agents) {
        a.stop().await;
    }
    wait_objects(&mut c, 0).await;
    drop(c);
    env.stop().await;
    let fds = eventually("file descriptors back to the baseline", TIMEOUT, || async {
        let n = open_fds();
        (n <= fds_before + 4).then_some(n)
    })
    .await;
    let tasks = eventually("tasks back to the baseline", TIMEOUT, || async {
        let n = tokio::runtime::Handle::current().metrics().num_alive_tasks();
        (n <= tasks_before + 2).then_some(n)
    })
    .await;
    let rss_after = rss_mib();
    println!(
        "load: {OBJECTS} agents, {EPISODES} episodes, {} churns, {WATCHERS} idle watchers; fds {fds_before} -> {fds}, \
         tasks {tasks_before} -> {tasks}, RSS {rss_before:.0} -> peak {peak_rss:.0} -> {rss_after:.0} MiB",
        churned
    );
    // The stated bound: 100 agents with 10,000-entry replay rings and their servers, in one process.
    assert!(peak_rss < rss_before + 1024.0, "RSS grew from {rss_before:.0} to {peak_rss:.0} MiB");
}
