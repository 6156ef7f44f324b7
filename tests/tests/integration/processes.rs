//! The system as people run it: `paprl-env` and `paprl-agent` as separate OS processes on
//! loopback (started from the test binary, ready when health says SERVING), exactly one
//! `EndEpisode` per acted episode, join and leave between episodes, SIGTERM and SIGKILL.

use std::path::Path;

use futures::StreamExt;
use paprl_proto::v1::*;
use paprl_tests::launch::{AgentSpec, LocalWorld};
use paprl_tests::*;

const EXE: &str = env!("CARGO_BIN_EXE_paprl-under-test");

/// A world of processes launched as `paprl demo` launches them, with an env on `two-rotating`.
async fn start_env(dir: &Path, extra: &[&str]) -> LocalWorld {
    // A generous Decide deadline: these tests count decisions and EndEpisodes exactly, and a
    // deadline missed under load would change the counts (a killed agent is refused at once).
    let mut args = vec!["--scene".to_string(), "two-rotating".into(), "--seed".into(), "5".into()];
    args.extend(["--decide-timeout-ms".into(), GENEROUS_DECIDE_MS.into()]);
    // These tests are the world's operator: Leave and RunEpisodes carry its token.
    args.extend(["--token".into(), OPERATOR_TOKEN.into()]);
    args.extend(extra.iter().map(|s| s.to_string()));
    let mut w = LocalWorld::new(Path::new(EXE), dir);
    w.start_env(&args).await.expect("env starts and serves");
    w
}

/// A random rotating wall at `at`, joined (the env lists it, and it knows its id).
async fn start_agent(w: &mut LocalWorld, name: &str, at: (f64, f64), seed: u64) -> u64 {
    let mut spec = AgentSpec::new("rotating-wall", "random", seed);
    spec.at = Some(at);
    spec.extra = vec!["--env-token".into(), OPERATOR_TOKEN.into()];
    w.start_agent(name, &spec).await.expect("agent starts and joins")
}

/// An env process on `two-rotating` and one random agent process per wall, all joined.
struct World {
    w: LocalWorld,
    c: environment_client::EnvironmentClient<tonic::transport::Channel>,
    ids: Vec<u64>,
}

async fn two_agent_world(dir: &Path, env_flags: &[&str]) -> World {
    let mut w = start_env(dir, env_flags).await;
    let c = w.env_client().unwrap();
    // One at a time, so that a1 is object 1 and a2 object 2 (a Join waits on the agent's health
    // check, so two joins in flight may finish in either order).
    let ids = vec![start_agent(&mut w, "a1", (7.0, 14.0), 1).await, start_agent(&mut w, "a2", (12.0, 8.0), 2).await];
    assert_eq!(ids, vec![1, 2]);
    World { w, c, ids }
}

async fn describe(w: &mut LocalWorld, name: &str) -> DescribeResponse {
    let addr = w.service(name).unwrap().addr.clone();
    let mut c = object_agent_client::ObjectAgentClient::connect(format!("http://{addr}")).await.unwrap();
    c.describe(DescribeRequest {}).await.unwrap().into_inner()
}

async fn wait_exit(w: &mut LocalWorld, name: &str) -> std::process::ExitStatus {
    w.wait_exit(name, TIMEOUT).await.unwrap_or_else(|e| {
        panic!("{e}; its log:\n{}", std::fs::read_to_string(w.dir().join(format!("{name}.log"))).unwrap_or_default())
    })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_acting_object_gets_exactly_one_end_episode_per_episode() {
    let dir = tempfile::tempdir().unwrap();
    let World { mut w, mut c, ids } = two_agent_world(dir.path(), &[]).await;
    let mut watch = c.watch_episodes(WatchEpisodesRequest {}).await.unwrap().into_inner();

    let results = run_episodes(&mut c, 100).await;
    assert_eq!(results.len(), 100);
    assert_eq!(results.iter().map(|r| r.episode).collect::<Vec<_>>(), (0..100).collect::<Vec<_>>());
    for (agent, id) in [("a1", ids[0]), ("a2", ids[1])] {
        let acted = results.iter().filter(|r| r.objects.iter().any(|o| o.object_id == id && o.acted)).count() as u64;
        let d = describe(&mut w, agent).await;
        assert_eq!(d.object_id, id);
        assert!(acted > 0, "object {id} never acted");
        assert_eq!(d.decisions, acted, "object {id}: decisions");
        assert_eq!(d.episodes_ended, acted, "object {id}: one EndEpisode per acted episode");
        assert_eq!(d.rejected_end_episodes, 0, "object {id}: a duplicate or unknown EndEpisode arrived");
    }
    // The first wall is hit in every episode of this scene's spawn region.
    assert!(results.iter().all(|r| r.objects.iter().any(|o| o.object_id == ids[0] && o.acted)));
    // WatchEpisodes saw the same episodes.
    for want in &results {
        let w = tokio::time::timeout(TIMEOUT, watch.next()).await.unwrap().unwrap().unwrap();
        assert_eq!(w.result.as_ref(), Some(want));
    }
    for s in ["a1", "a2"] {
        assert!(w.stop_one(s).await, "agent did not exit on SIGTERM");
    }
    // Agents that exit on SIGTERM leave the world.
    wait_objects(&mut c, 0).await;
    assert!(w.stop_one("env").await, "env did not exit on SIGTERM");
}

fn ids_in(r: &EpisodeResult) -> Vec<u64> {
    r.objects.iter().map(|o| o.object_id).collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn join_and_leave_between_episodes() {
    let dir = tempfile::tempdir().unwrap();
    let World { mut w, mut c, ids } = two_agent_world(dir.path(), &[]).await;
    assert!(run_episodes(&mut c, 10).await.iter().all(|r| ids_in(r) == ids));

    // Leave: the object is gone from the next episode, and its agent is told and exits.
    c.leave(as_operator(LeaveRequest { object_id: ids[0] })).await.unwrap();
    let after = run_episodes(&mut c, 10).await;
    assert!(after.iter().all(|r| ids_in(r) == vec![ids[1]]), "left object still in episodes");
    assert!(wait_exit(&mut w, "a1").await.success(), "agent 1 did not exit cleanly after removal");

    // Join: a new process takes the free slot with a new id, from the next episode on.
    let new_id = start_agent(&mut w, "a3", (7.0, 14.0), 3).await;
    assert_eq!(wait_objects(&mut c, 2).await.len(), 2);
    assert!(new_id > ids[1], "ids are never reused");
    let later = run_episodes(&mut c, 10).await;
    assert_eq!(later[0].episode, 20);
    assert!(later.iter().all(|r| ids_in(r) == vec![ids[1], new_id]));
    for s in ["a2", "a3", "env"] {
        assert!(w.stop_one(s).await);
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_agent_killed_mid_run_does_not_stop_the_world() {
    let dir = tempfile::tempdir().unwrap();
    let World { mut w, mut c, ids } = two_agent_world(dir.path(), &["--max-failures", "2"]).await;
    let mut s = c.run_episodes(as_operator(RunEpisodesRequest { episodes: 150 })).await.unwrap().into_inner();
    let mut results = Vec::new();
    while let Some(r) = tokio::time::timeout(TIMEOUT, s.next()).await.expect("the world stalled") {
        results.push(r.unwrap());
        if results.len() == 30 {
            w.service("a2").unwrap().kill().await;
        }
    }
    assert_eq!(results.len(), 150, "the run stopped early");
    let removed_at =
        results.iter().position(|r| r.removed.contains(&ids[1])).expect("the killed object was never removed");
    assert!(removed_at >= 30);
    // Every failed call is reported — a failed Decide, or an EndEpisode that found the agent
    // gone after it decided — and removal comes after exactly --max-failures of them in a row.
    let failures =
        results[30..=removed_at].iter().filter(|r| r.objects.iter().any(|o| o.object_id == ids[1] && o.failed)).count();
    assert_eq!(failures, 2, "removed after --max-failures consecutive failures");
    assert!(results[removed_at + 1..].iter().all(|r| ids_in(r) == vec![ids[0]]));
    // The survivor (hit first in every episode) kept acting to the end, and got one EndEpisode for each of its decisions.
    let d = describe(&mut w, "a1").await;
    assert_eq!(d.decisions, d.episodes_ended);
    assert!(results[120..].iter().any(|r| r.objects.iter().any(|o| o.object_id == ids[0] && o.acted)));
    assert_eq!(c.list_objects(ListObjectsRequest {}).await.unwrap().into_inner().objects.len(), 1);
    for s in ["a1", "env"] {
        assert!(w.stop_one(s).await);
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn join_and_leave_while_run_episodes_is_streaming() {
    let dir = tempfile::tempdir().unwrap();
    let mut w = start_env(dir.path(), &[]).await;
    let mut c = w.env_client().unwrap();
    let env_addr = w.env().unwrap().to_string();
    let first = start_agent(&mut w, "a1", (7.0, 14.0), 1).await;
    // Long enough for both changes whatever the timing; the stream is cancelled once they show.
    let mut stream = c.run_episodes(as_operator(RunEpisodesRequest { episodes: 20_000 })).await.unwrap().into_inner();
    let mut results: Vec<EpisodeResult> = Vec::new();
    let mut join_cmd = None;
    let mut joined: Option<(u64, i32)> = None;
    let mut left_at = None;
    while let Some(r) = tokio::time::timeout(TIMEOUT, stream.next()).await.expect("the stream stalled") {
        let r = r.unwrap();
        let ids = ids_in(&r);
        results.push(r);
        if results.len() == 50 {
            // `paprl join` starts a detached agent process and returns once it is listed; it runs
            // while this loop keeps reading the stream.
            let mut cmd = tokio::process::Command::new(EXE);
            cmd.args(["join", "--env", &env_addr, "--env-token", OPERATOR_TOKEN])
                .args(["--class", "rotating-wall", "--method", "random", "--log-dir"])
                .arg(dir.path());
            join_cmd = Some(tokio::spawn(async move { cmd.output().await }));
        }
        if joined.is_none() && join_cmd.as_ref().is_some_and(|h| h.is_finished()) {
            let out = join_cmd.take().unwrap().await.unwrap().unwrap();
            let text = String::from_utf8_lossy(&out.stdout).to_string();
            assert!(out.status.success(), "{text}{}", String::from_utf8_lossy(&out.stderr));
            let id: u64 = text.split_whitespace().nth(1).unwrap().parse().unwrap();
            let pid: i32 = text.split("agent pid ").nth(1).unwrap().split(',').next().unwrap().parse().unwrap();
            joined = Some((id, pid));
        }
        // Once the newcomer takes part, the first object leaves.
        if let Some((id, _)) = joined
            && left_at.is_none()
            && ids.contains(&id)
        {
            c.leave(as_operator(LeaveRequest { object_id: first })).await.unwrap();
            left_at = Some(results.len());
        }
        if left_at.is_some_and(|at| results.len() >= at + 50) {
            break; // cancels the run after the current episode
        }
    }
    drop(stream);
    let (new_id, pid) = joined.expect("paprl join never finished");
    // Membership changes only between episodes: first the old set, then both, then the newcomer.
    let sets: Vec<Vec<u64>> = results.iter().map(ids_in).collect();
    let join_at = sets.iter().position(|s| s.contains(&new_id)).expect("the joined object never took part");
    let leave_at = sets.iter().position(|s| !s.contains(&first)).expect("the left object never left");
    assert!(join_at >= 50 && join_at < leave_at, "join at {join_at}, leave at {leave_at}");
    assert!(sets[..join_at].iter().all(|s| *s == vec![first]));
    assert!(sets[join_at..leave_at].iter().all(|s| *s == vec![first, new_id]));
    assert!(sets[leave_at..].iter().all(|s| *s == vec![new_id]));
    assert!(wait_exit(&mut w, "a1").await.success(), "the agent that left did not exit");
    // The detached agent leaves when asked, too.
    c.leave(as_operator(LeaveRequest { object_id: new_id })).await.unwrap();
    eventually("the joined agent's process to exit", TIMEOUT, || async move {
        nix::sys::signal::kill(nix::unistd::Pid::from_raw(pid), None).is_err().then_some(())
    })
    .await;
    assert!(w.stop_one("env").await);
}
