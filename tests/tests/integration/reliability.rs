//! A world that heals: agents rejoin an environment that restarted (stopped or killed, same
//! address), an object whose agent stopped heartbeating lapses even if never triggered, a frozen
//! agent (SIGSTOP) costs the world its deadline a few times and is removed and, once thawed,
//! learns it (no zombie), and publications made while the registry is down are delivered when
//! it is back. Every wait is bounded.

use std::path::Path;
use std::time::Instant;

use paprl_proto::v1::*;
use paprl_tests::launch::{self, Service};
use paprl_tests::*;

const EXE: &str = env!("CARGO_BIN_EXE_paprl-under-test");

async fn describe(addr: &str) -> Option<DescribeResponse> {
    let mut c = object_agent_client::ObjectAgentClient::connect(format!("http://{addr}")).await.ok()?;
    Some(c.describe(DescribeRequest {}).await.ok()?.into_inner())
}

/// Waits until the environment lists `n` objects, each an agent that knows its id; returns them.
async fn wait_members(
    c: &mut environment_client::EnvironmentClient<tonic::transport::Channel>,
    n: usize,
) -> Vec<ObjectInfo> {
    eventually(&format!("{n} members whose agents know their ids"), TIMEOUT, || {
        let mut c = c.clone();
        async move {
            let objs = c.list_objects(ListObjectsRequest {}).await.ok()?.into_inner().objects;
            if objs.len() != n {
                return None;
            }
            for o in &objs {
                if describe(&o.endpoint).await?.object_id != o.object_id {
                    return None;
                }
            }
            Some(objs)
        }
    })
    .await
}

// It once timed out in 2 of 6 runs of the whole suite: an agent's Join after the graceful stop
// sat forever on a connection that died with the old environment (tonic's channel does not always
// notice; hyperium/tonic#1254). Agents now take a fresh channel after every lost membership and
// failed attempt and enforce their own deadlines. With `RUST_LOG=info` a failure prints the
// agents' and the environment's log lines.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn agents_rejoin_an_environment_that_restarted_stopped_or_killed() {
    let _ = tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .with_test_writer()
        .try_init();
    let (held, addr) = reserve_port();
    drop(held);
    let flags = ["--scene", "two-rotating", "--lease-ms", "1500"];
    let env = InProcessEnv::start_at(&addr, &flags).await;
    let mut agents = Vec::new();
    let mut c = env.client().await;
    for (i, at) in ["7,14", "12,8"].iter().enumerate() {
        // No --rejoin: coming back to a restarted environment is not a rejoin after removal.
        agents.push(InProcessAgent::start(&["--env", &addr, "--class", "rotating-wall", "--at", at]).await);
        wait_members(&mut c, i + 1).await;
    }
    assert_eq!(run_episodes(&mut c, 5).await.len(), 5);

    // A graceful stop: the env tells its agents it is stopping; they wait and join again.
    env.stop().await;
    let env = InProcessEnv::start_at(&addr, &flags).await;
    let mut c = env.client().await;
    let t = Instant::now();
    let members = wait_members(&mut c, 2).await;
    println!("after a graceful restart both agents rejoined in {:.2} s", t.elapsed().as_secs_f64());
    let results = run_episodes(&mut c, 10).await;
    assert!(results.iter().all(|r| r.objects.len() == 2 && r.objects.iter().all(|o| !o.failed)), "{results:?}");
    assert_eq!(members.iter().map(|o| o.object_id).collect::<Vec<_>>(), vec![1, 2], "new objects of the new env");

    // A crash: nothing is told; heartbeats fail until the env is back, which does not know them.
    env.abort().await;
    let env = InProcessEnv::start_at(&addr, &flags).await;
    let mut c = env.client().await;
    let t = Instant::now();
    wait_members(&mut c, 2).await;
    println!("after a crash both agents rejoined in {:.2} s", t.elapsed().as_secs_f64());
    assert!(run_episodes(&mut c, 10).await.iter().all(|r| r.objects.len() == 2));
    for a in agents {
        assert!(a.task.as_ref().is_some_and(|t| !t.is_finished()), "an agent gave up");
        a.stop().await;
    }
    env.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_object_whose_agent_sends_no_heartbeat_lapses_untriggered() {
    let env = InProcessEnv::start(&["--scene", "two-rotating", "--lease-ms", "400"]).await;
    let mut c = env.client().await;
    let stub = HealthyEndpoint::start().await;
    let j = c
        .join(JoinRequest {
            class_name: "rotating-wall".into(),
            endpoint: stub.addr.clone(),
            schema: Some(paprl_core::features::schema()),
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(j.lease_ms, 400);
    // No episode runs, so the object is never triggered: only its lease can free the slot.
    eventually("the lapsed object to be removed", TIMEOUT, || {
        let mut c = c.clone();
        async move { c.list_objects(ListObjectsRequest {}).await.ok()?.into_inner().objects.is_empty().then_some(()) }
    })
    .await;
    let beat = with_metadata(
        HeartbeatRequest { object_id: j.object_id, env_instance: j.env_instance.clone() },
        &[("x-paprl-object-secret", &j.object_secret)],
    );
    let r = c.heartbeat(beat).await.unwrap().into_inner();
    assert_eq!(r.membership(), Membership::Removed);
    assert!(r.reason.contains("lease lapsed"), "{}", r.reason);
    stub.stop().await;
    env.stop().await;
}

fn spawn_args(env: &str, class: &str, at: &str, seed: u64) -> Vec<String> {
    let mut v: Vec<String> = ["agent", "--env", env, "--class", class, "--at", at, "--method", "random"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    v.extend(["--seed".into(), seed.to_string()]);
    v
}

fn signal(s: &Service, sig: &str) {
    let pid = s.child.id().expect("running").to_string();
    let ok = std::process::Command::new("kill").args([sig, &pid]).status().expect("kill runs").success();
    assert!(ok, "kill {sig} {pid}");
}

/// Episodes per second over a batch of `n` (a figure to print, never to assert on).
async fn timed(
    c: &mut environment_client::EnvironmentClient<tonic::transport::Channel>,
    n: u32,
) -> (Vec<EpisodeResult>, f64) {
    let t = Instant::now();
    let r = run_episodes(c, n).await;
    (r, f64::from(n) / t.elapsed().as_secs_f64())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_frozen_agent_is_removed_fast_and_learns_it_when_thawed() {
    let dir = tempfile::tempdir().unwrap();
    const DECIDE_MS: u64 = 1000;
    const MAX_FAILURES: usize = 2;
    let env = InProcessEnv::start(&[
        "--scene",
        "mixed",
        "--seed",
        "3",
        "--decide-timeout-ms",
        &DECIDE_MS.to_string(),
        "--max-failures",
        &MAX_FAILURES.to_string(),
        "--lease-ms",
        "60000",
    ])
    .await;
    let mut c = env.client().await;
    let scene = c.get_scene(GetSceneRequest {}).await.unwrap().into_inner();
    let mut agents = Vec::new();
    for (i, s) in scene.slots.iter().enumerate() {
        let p = s.position.unwrap();
        let args = spawn_args(&env.addr, &s.class_name, &format!("{},{}", p.x, p.y), i as u64);
        let a = launch::spawn(Path::new(EXE), dir.path(), &format!("agent-{i}"), &args).await.unwrap();
        agents.push(a);
        wait_members(&mut c, i + 1).await;
    }
    let ids: Vec<u64> = wait_members(&mut c, 3).await.iter().map(|o| o.object_id).collect();
    let (before, rate_before) = timed(&mut c, 60).await;
    // Freeze the agent whose object the ball reaches most often.
    let triggered = |id: u64, rs: &[EpisodeResult]| {
        rs.iter().filter(|r| r.objects.iter().any(|o| o.object_id == id && o.triggered)).count()
    };
    let frozen_at = (0..3).max_by_key(|&i| triggered(ids[i], &before)).unwrap();
    let frozen = ids[frozen_at];
    assert!(triggered(frozen, &before) > 0, "no object was ever reached");
    signal(&agents[frozen_at], "-STOP");

    // The world waits out one Decide deadline for it, once; from then on it is not asked (it
    // keeps its defaults) while the environment probes its health in the background, and after
    // --max-failures failures in all (the missed deadline, then failed health checks) it is
    // removed. Bounded: at most 20,000 episodes, the stream runs episodes back to back.
    let mut during = Vec::new();
    let t = Instant::now();
    while !during.iter().any(|r: &EpisodeResult| r.removed.contains(&frozen)) {
        assert!(during.len() < 20_000, "the frozen object was never removed");
        during.extend(run_episodes(&mut c, 50).await);
    }
    let rate_during = during.len() as f64 / t.elapsed().as_secs_f64();
    let failed: Vec<&ObjectOutcome> =
        during.iter().flat_map(|r| &r.objects).filter(|o| o.object_id == frozen && o.failed).collect();
    assert!(!failed.is_empty(), "the frozen object never failed");
    let missed = failed.iter().filter(|o| o.failure.contains("missed its deadline")).count();
    assert_eq!(missed, 1, "the world waited out exactly one deadline for it: {failed:?}");
    assert!(failed[0].failure.contains("missed its deadline"), "{failed:?}");
    assert!(failed[1..].iter().all(|o| o.failure.starts_with("not asked")), "{failed:?}");
    // No episode after its removal holds it.
    let removed_at = during.iter().position(|r| r.removed.contains(&frozen)).unwrap();
    assert!(during[removed_at + 1..].iter().all(|r| r.objects.iter().all(|o| o.object_id != frozen)));
    // The healthy objects never failed and acted whenever the ball reached them.
    for r in before.iter().chain(&during) {
        for o in r.objects.iter().filter(|o| o.object_id != frozen) {
            assert!(!o.failed && o.acted == o.triggered, "a healthy object suffered: {o:?}");
        }
    }
    let (after, rate_after) = timed(&mut c, 60).await;
    assert!(after.iter().all(|r| r.objects.len() == 2 && r.objects.iter().all(|o| !o.failed)));
    println!(
        "healthy objects' episodes/s: before {rate_before:.1}, from the freeze to its removal {rate_during:.1} ({} \
         episodes, {missed} deadline waited out), after {rate_after:.1}",
        during.len()
    );

    // Thawed, the agent finds out it is no longer a member and exits (it has no --rejoin).
    signal(&agents[frozen_at], "-CONT");
    let exited = tokio::time::timeout(TIMEOUT, agents[frozen_at].child.wait()).await;
    assert!(
        matches!(exited, Ok(Ok(s)) if s.success()),
        "the thawed agent lived on: {exited:?}\n{}",
        std::fs::read_to_string(&agents[frozen_at].log).unwrap_or_default()
    );
    let log = std::fs::read_to_string(&agents[frozen_at].log).unwrap();
    assert!(log.contains("the environment removed this object"), "{log}");
    for a in agents.iter_mut() {
        a.stop().await;
    }
    env.stop().await;
}

async fn latest_reward(reg: &str) -> Option<ModelInfo> {
    let mut c = class_registry_client::ClassRegistryClient::connect(format!("http://{reg}")).await.ok()?;
    let req = GetModelRequest { class_name: "rotating-wall".into(), kind: "reward".into(), version: 0 };
    c.get_model(req).await.ok()?.into_inner().info
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn publications_made_while_the_registry_is_down_land_when_it_is_back() {
    let store = tempfile::tempdir().unwrap();
    let store_flags = ["--store", store.path().to_str().unwrap()];
    let (held, reg_addr) = reserve_port();
    drop(held);
    let bind = || async { tokio::net::TcpListener::bind(&reg_addr).await.expect("the registry's port") };
    let reg = InProcessRegistry::start_on(Some(bind().await), &store_flags).await;
    let env = InProcessEnv::start(&["--scene", "single-rotating", "--seed", "4"]).await;
    let mut flags = vec!["--env", &env.addr, "--class", "rotating-wall", "--method", "pap", "--seed", "1"];
    flags.extend(["--registry", &reg_addr, "--publish-after", "40", "--publish-every", "40"]);
    flags.extend(["--candidates", "1000", "--epsilon-decay-episodes", "60"]);
    let agent = InProcessAgent::start(&flags).await;
    let mut c = env.client().await;
    wait_members(&mut c, 1).await;
    // The registry goes away before the object has anything to publish.
    reg.stop().await;
    run_episodes(&mut c, 120).await;
    let d = describe(&agent.addr).await.unwrap();
    assert_eq!(d.episodes_ended, 120);
    // Owed: the newest (older ones are replaced by it as the retry loop comes round).
    assert!(d.publications_pending >= 1, "{d:?}");
    // Back on the same address and store: the owed publication lands, as the newest models.
    let reg = InProcessRegistry::start_on(Some(bind().await), &store_flags).await;
    eventually("the owed publication to land", TIMEOUT, || {
        let a = agent.addr.clone();
        async move { (describe(&a).await?.publications_pending == 0).then_some(()) }
    })
    .await;
    let info = latest_reward(&reg.addr).await.expect("a reward model");
    let meta = paprl_core::ModelMetadata::parse(&info.metadata_json).unwrap();
    assert_eq!(meta.episodes, Some(120), "the delivered models are the newest: {}", info.metadata_json);
    // One pair: the reward model names the transition model stored with it, from the same
    // publication.
    let partner = meta.transition_version.expect("the reward model names its transition model");
    let mut rc = class_registry_client::ClassRegistryClient::connect(format!("http://{}", reg.addr)).await.unwrap();
    let req = GetModelRequest { class_name: "rotating-wall".into(), kind: "transition".into(), version: partner };
    let t = rc.get_model(req).await.unwrap().into_inner().info.unwrap();
    assert_eq!(paprl_core::ModelMetadata::parse(&t.metadata_json).unwrap().episodes, Some(120));
    agent.stop().await;
    reg.stop().await;
    env.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tokens_guard_the_world_and_no_secret_reaches_a_log() {
    const ENV_TOKEN: &str = "env-token-3f9a1c7e5b2d";
    const REG_TOKEN: &str = "registry-token-8e4b2a6c0d1f";
    const OBJECT_SECRET: &str = "object-secret-5c7e9a1b3d2f";
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    let var = |k: &str, v: &str| (k.to_string(), v.to_string());
    // Debug logging everywhere: the most any log line could say.
    let debug = var("RUST_LOG", "debug");
    let exe = Path::new(EXE);
    let reg_args: Vec<String> =
        ["registry", "--store", store.to_str().unwrap()].iter().map(|s| s.to_string()).collect();
    let reg = launch::spawn_with_vars(
        exe,
        dir.path(),
        "registry",
        &reg_args,
        &[debug.clone(), var("PAPRL_TOKEN", REG_TOKEN)],
    )
    .await
    .unwrap();
    let env_args: Vec<String> =
        ["env", "--scene", "single-rotating", "--seed", "4", "--decide-timeout-ms", GENEROUS_DECIDE_MS]
            .iter()
            .map(|s| s.to_string())
            .collect();
    let env =
        launch::spawn_with_vars(exe, dir.path(), "env", &env_args, &[debug.clone(), var("PAPRL_ENV_TOKEN", ENV_TOKEN)])
            .await
            .unwrap();
    launch::wait_healthy(&env.addr, "paprl.v1.Environment", TIMEOUT).await.unwrap();
    launch::wait_healthy(&reg.addr, "paprl.v1.ClassRegistry", TIMEOUT).await.unwrap();
    let mut c = connect_env(&env.addr).await;

    // Without the env's token nobody joins, runs episodes or makes an object leave.
    let stub = HealthyEndpoint::start().await;
    let join = JoinRequest {
        class_name: "rotating-wall".into(),
        endpoint: stub.addr.clone(),
        schema: Some(paprl_core::features::schema()),
        ..Default::default()
    };
    assert_eq!(c.join(join.clone()).await.unwrap_err().code(), tonic::Code::Unauthenticated);
    let wrong = [("authorization", "Bearer not-the-token")];
    assert_eq!(c.join(with_metadata(join, &wrong)).await.unwrap_err().code(), tonic::Code::Unauthenticated);
    let run = RunEpisodesRequest { episodes: 1 };
    assert_eq!(c.run_episodes(run).await.unwrap_err().code(), tonic::Code::Unauthenticated);
    stub.stop().await;
    assert!(c.list_objects(ListObjectsRequest {}).await.unwrap().into_inner().objects.is_empty());

    let mut agent_args = spawn_args(&env.addr, "rotating-wall", "8,11", 1);
    agent_args[8] = "pap".into();
    agent_args.extend(["--registry".into(), reg.addr.clone(), "--publish-after".into(), "20".into()]);
    agent_args.extend(["--publish-every".into(), "20".into(), "--candidates".into(), "500".into()]);
    let vars = [
        debug,
        var("PAPRL_ENV_TOKEN", ENV_TOKEN),
        var("PAPRL_TOKEN", REG_TOKEN),
        var("PAPRL_OBJECT_SECRET", OBJECT_SECRET),
    ];
    let mut agent = launch::spawn_with_vars(exe, dir.path(), "agent", &agent_args, &vars).await.unwrap();
    let id = wait_members(&mut c, 1).await[0].object_id;
    let bearer = format!("Bearer {ENV_TOKEN}");
    let mut s = c
        .run_episodes(with_metadata(RunEpisodesRequest { episodes: 60 }, &[("authorization", &bearer)]))
        .await
        .unwrap()
        .into_inner();
    let mut n = 0;
    while let Some(r) = futures::StreamExt::next(&mut s).await {
        r.unwrap();
        n += 1;
    }
    assert_eq!(n, 60);
    // Published with the registry's token (a write without it is refused elsewhere).
    eventually("a publication", TIMEOUT, || {
        let r = reg.addr.clone();
        async move { latest_reward(&r).await }
    })
    .await;
    // The operator makes the object leave with the env's token; its agent exits.
    c.leave(with_metadata(LeaveRequest { object_id: id }, &[("authorization", &bearer)])).await.unwrap();
    run_episodes_with(&mut c, &bearer).await;
    let exited = tokio::time::timeout(TIMEOUT, agent.child.wait()).await;
    assert!(matches!(exited, Ok(Ok(s)) if s.success()), "{exited:?}");
    let mut services = vec![reg, env];
    launch::stop_all(&mut services).await;

    let mut lines = 0;
    for name in ["registry", "env", "agent"] {
        let log = std::fs::read_to_string(dir.path().join(format!("{name}.log"))).unwrap();
        lines += log.lines().count();
        for secret in [ENV_TOKEN, REG_TOKEN, OBJECT_SECRET] {
            assert!(!log.contains(secret), "{name}.log shows a secret:\n{log}");
        }
        assert!(!log.contains("Bearer "), "{name}.log shows an authorization header");
    }
    assert!(lines > 50, "the logs hold too little to prove anything ({lines} lines)");
}

/// One episode, as the operator (a boundary, so a pending leave takes effect).
async fn run_episodes_with(c: &mut environment_client::EnvironmentClient<tonic::transport::Channel>, bearer: &str) {
    let mut s = c
        .run_episodes(with_metadata(RunEpisodesRequest { episodes: 1 }, &[("authorization", bearer)]))
        .await
        .unwrap()
        .into_inner();
    while futures::StreamExt::next(&mut s).await.is_some() {}
}
