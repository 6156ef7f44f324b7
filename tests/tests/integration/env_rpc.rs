//! The Environment service over loopback gRPC: validation of every RPC (precise codes, messages
//! naming the field, nothing changed by a refusal), one RunEpisodes at a time, WatchEpisodes,
//! reflection v1 and v1alpha, health.

use futures::StreamExt;
use paprl_proto::v1::*;
use paprl_tests::*;
use tonic::Code;

fn join_req(class: &str, endpoint: &str) -> JoinRequest {
    JoinRequest {
        class_name: class.into(),
        position: None,
        endpoint: endpoint.into(),
        schema: Some(paprl_core::features::schema()),
        method: "random".into(),
        object_secret: String::new(),
    }
}

async fn objects(c: &mut environment_client::EnvironmentClient<tonic::transport::Channel>) -> Vec<ObjectInfo> {
    c.list_objects(ListObjectsRequest {}).await.unwrap().into_inner().objects
}

fn expect(r: Result<impl std::fmt::Debug, tonic::Status>, code: Code, needle: &str) {
    let s = r.expect_err("request should have been refused");
    assert_eq!(s.code(), code, "{s:?}");
    assert!(s.message().contains(needle), "message {:?} lacks {needle:?}", s.message());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_requests_are_refused_precisely_and_change_nothing() {
    let env = InProcessEnv::start(&[
        "--scene",
        "two-rotating",
        "--max-objects",
        "3",
        "--max-episodes-per-call",
        "50",
        "--join-check-timeout-ms",
        "500",
    ])
    .await;
    let mut c = env.client().await;
    // Joins need an endpoint that answers the agent's health check.
    let stub = HealthyEndpoint::start().await;
    let ep = stub.addr.as_str();
    // One legitimate object so "unchanged" means something.
    let ok = c.join(join_req("rotating-wall", ep)).await.unwrap().into_inner();
    assert_eq!(ok.object_id, 1);
    assert_eq!(ok.object_secret.len(), 64, "a secret is drawn when the agent gives none");
    assert!(ok.lease_ms > 0 && !ok.env_instance.is_empty());
    let before = objects(&mut c).await;

    expect(c.join(JoinRequest::default()).await, Code::InvalidArgument, "class_name is required");
    expect(c.join(join_req("wall", ep)).await, Code::InvalidArgument, "class_name: unknown class \"wall\"");
    let huge = "w".repeat(1 << 20);
    let s = c.join(join_req(&huge, ep)).await.unwrap_err();
    assert!(
        s.code() == Code::InvalidArgument && s.message().len() < 200,
        "the message echoes a megabyte: {} bytes",
        s.message().len()
    );
    expect(c.join(join_req("rotating-wall", "")).await, Code::InvalidArgument, "endpoint is required");
    expect(c.join(join_req("rotating-wall", &"x".repeat(300))).await, Code::InvalidArgument, "endpoint is 300 bytes");
    expect(c.join(join_req("rotating-wall", "not a uri")).await, Code::InvalidArgument, "endpoint");
    expect(
        c.join(join_req("rotating-wall", "ftp://x:1")).await,
        Code::InvalidArgument,
        "scheme \"ftp\" is not supported",
    );
    expect(
        c.join(join_req("rotating-wall", "localhost:99999")).await,
        Code::InvalidArgument,
        "port \"99999\" is not in 1..=65535",
    );
    expect(c.join(join_req("rotating-wall", "localhost")).await, Code::InvalidArgument, "has no port");
    expect(c.join(join_req("rotating-wall", &env.addr)).await, Code::InvalidArgument, "this environment's own address");
    let own_port = env.addr.rsplit_once(':').unwrap().1;
    expect(
        c.join(join_req("rotating-wall", &format!("localhost:{own_port}"))).await,
        Code::InvalidArgument,
        "own address",
    );
    // Refuses connections; accepts TCP and never answers; answers gRPC but is no agent.
    let (_held, refused) = reserve_port();
    expect(c.join(join_req("rotating-wall", &refused)).await, Code::FailedPrecondition, "the agent");
    let silent = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let silent_addr = silent.local_addr().unwrap().to_string();
    expect(
        c.join(join_req("rotating-wall", &silent_addr)).await,
        Code::FailedPrecondition,
        "did not answer the health check within 500 ms",
    );
    let reg = InProcessRegistry::start(&["--store", tempfile::tempdir().unwrap().path().to_str().unwrap()]).await;
    expect(c.join(join_req("rotating-wall", &reg.addr)).await, Code::FailedPrecondition, "paprl.v1.ObjectAgent");
    reg.stop().await;
    let mut r = join_req("rotating-wall", ep);
    r.object_secret = "short".into();
    expect(c.join(r).await, Code::InvalidArgument, "object_secret is 5 bytes; allowed 16..=128");
    let mut r = join_req("rotating-wall", ep);
    r.schema = None;
    expect(c.join(r).await, Code::InvalidArgument, "schema is required");
    let mut r = join_req("rotating-wall", ep);
    r.schema.as_mut().unwrap().state_dim = 7;
    expect(c.join(r).await, Code::InvalidArgument, "schema.state_dim = 7; this environment requires 9");
    let mut r = join_req("rotating-wall", ep);
    r.position = Some(Vec2 { x: f64::NAN, y: 1.0 });
    expect(c.join(r).await, Code::InvalidArgument, "must be finite");
    let mut r = join_req("rotating-wall", ep);
    r.position = Some(Vec2 { x: 3.0, y: 3.0 });
    expect(c.join(r).await, Code::InvalidArgument, "no rotating-wall slot within 0.25 m of (3, 3)");
    let mut r = join_req("rotating-wall", ep);
    r.position = Some(Vec2 { x: 7.0, y: 14.0 });
    expect(c.join(r).await, Code::FailedPrecondition, "is taken");
    expect(c.join(join_req("arc-wall", ep)).await, Code::FailedPrecondition, "has no arc-wall slot");
    // A request past --max-message-bytes (4 MiB by default).
    let mut r = join_req("rotating-wall", ep);
    r.method = "m".repeat(5 << 20);
    expect(c.join(r).await, Code::ResourceExhausted, "--max-message-bytes");
    expect(c.leave(LeaveRequest { object_id: 0 }).await, Code::InvalidArgument, "object_id is required");
    expect(c.leave(LeaveRequest { object_id: 42 }).await, Code::NotFound, "object_id 42");
    // Only the object's own agent (or an operator with the env's token) makes it leave.
    expect(c.leave(LeaveRequest { object_id: 1 }).await, Code::Unauthenticated, "needs that object's secret");
    let forged = with_metadata(LeaveRequest { object_id: 1 }, &[("x-paprl-object-secret", &"f".repeat(64))]);
    expect(c.leave(forged).await, Code::Unauthenticated, "needs that object's secret");
    expect(
        c.heartbeat(HeartbeatRequest { object_id: 0, env_instance: String::new() }).await,
        Code::InvalidArgument,
        "object_id is required",
    );
    expect(
        c.heartbeat(HeartbeatRequest { object_id: 1, env_instance: String::new() }).await,
        Code::Unauthenticated,
        "needs that object's secret",
    );
    let unknown =
        c.heartbeat(HeartbeatRequest { object_id: 99, env_instance: String::new() }).await.unwrap().into_inner();
    assert_eq!(unknown.membership(), Membership::Unknown);
    let restarted =
        c.heartbeat(HeartbeatRequest { object_id: 1, env_instance: "another-run".into() }).await.unwrap().into_inner();
    assert_eq!(restarted.membership(), Membership::Unknown, "{restarted:?}");
    expect(
        c.run_episodes(RunEpisodesRequest { episodes: 0 }).await,
        Code::InvalidArgument,
        "episodes = 0; allowed 1..=50",
    );
    expect(c.run_episodes(RunEpisodesRequest { episodes: 51 }).await, Code::InvalidArgument, "allowed 1..=50");

    assert_eq!(objects(&mut c).await, before, "a refused request changed the object table");
    let scene = c.get_scene(GetSceneRequest {}).await.unwrap().into_inner();
    assert_eq!(scene.next_episode, 0, "a refused RunEpisodes ran episodes");
    assert_serving(&env.addr, "paprl.v1.Environment").await;

    // The object's own secret renews its lease and makes it leave.
    let secret = ok.object_secret.as_str();
    let beat = c
        .heartbeat(with_metadata(
            HeartbeatRequest { object_id: 1, env_instance: ok.env_instance.clone() },
            &[("x-paprl-object-secret", secret)],
        ))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(beat.membership(), Membership::Active);
    c.leave(with_metadata(LeaveRequest { object_id: 1 }, &[("x-paprl-object-secret", secret)])).await.unwrap();
    assert!(objects(&mut c).await.is_empty(), "an object that never took part leaves at once");
    let gone = c.heartbeat(HeartbeatRequest { object_id: 1, env_instance: String::new() }).await.unwrap().into_inner();
    assert!(gone.membership() == Membership::Removed && gone.reason == "left", "{gone:?}");

    // Fill both slots, then the limits: no slot left, then too many objects.
    c.join(join_req("rotating-wall", ep)).await.unwrap();
    c.join(join_req("rotating-wall", ep)).await.unwrap();
    expect(c.join(join_req("rotating-wall", ep)).await, Code::FailedPrecondition, "every rotating-wall slot");
    let env2 = InProcessEnv::start(&["--scene", "two-rotating", "--max-objects", "1"]).await;
    let mut c2 = env2.client().await;
    c2.join(join_req("rotating-wall", ep)).await.unwrap();
    expect(c2.join(join_req("rotating-wall", ep)).await, Code::ResourceExhausted, "--max-objects");
    env2.stop().await;
    stub.stop().await;
    env.stop().await;
}

/// The server answers its health check as SERVING.
async fn assert_serving(addr: &str, service: &str) {
    launch::wait_healthy(addr, service, std::time::Duration::from_secs(5)).await.expect("still SERVING");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn scene_lists_slots_and_round_trips_as_toml() {
    let env = InProcessEnv::start(&["--scene", "mixed", "--seed", "9"]).await;
    let mut c = env.client().await;
    let s = c.get_scene(GetSceneRequest {}).await.unwrap().into_inner();
    assert_eq!(s.name, "mixed");
    assert_eq!(s.seed, 9);
    assert_eq!(s.slots.len(), 3);
    assert!(s.slots.iter().all(|sl| sl.object_id == 0));
    let parsed = paprl_env::scene::SceneSpec::from_toml(&s.scene_toml).unwrap();
    assert_eq!(parsed, paprl_env::scene::builtin("mixed").unwrap());
    env.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn one_run_at_a_time_and_watchers_see_every_episode() {
    let env = InProcessEnv::start(&["--scene", "single-rotating"]).await;
    let agent = InProcessAgent::start(&["--env", &env.addr, "--class", "rotating-wall", "--seed", "1"]).await;
    let mut c = env.client().await;
    wait_objects(&mut c, 1).await;
    let mut watch = c.watch_episodes(WatchEpisodesRequest {}).await.unwrap().into_inner();
    let mut run = c.run_episodes(RunEpisodesRequest { episodes: 30 }).await.unwrap().into_inner();
    let first = run.next().await.unwrap().unwrap();
    assert_eq!(first.episode, 0);
    expect(c.run_episodes(RunEpisodesRequest { episodes: 1 }).await, Code::FailedPrecondition, "one at a time");
    let mut n = 1;
    while let Some(r) = run.next().await {
        let r = r.unwrap();
        assert_eq!(r.episode, n);
        n += 1;
    }
    assert_eq!(n, 30);
    for i in 0..30 {
        let w = watch.next().await.unwrap().unwrap();
        assert_eq!(w.dropped, 0);
        assert_eq!(w.result.unwrap().episode, i);
    }
    // Once the first call is done, the next one runs, continuing the episode index.
    let mut run = c.run_episodes(RunEpisodesRequest { episodes: 2 }).await.unwrap().into_inner();
    assert_eq!(run.next().await.unwrap().unwrap().episode, 30);
    drop(run);
    agent.stop().await;
    env.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_slow_watcher_is_told_what_it_missed() {
    const WINDOW: u32 = 64 * 1024;
    const EPISODES: u32 = 5000;
    let env = InProcessEnv::start(&["--scene", "single-rotating", "--watch-buffer", "4"]).await;
    let mut c = env.client().await;
    // The watcher's own connection, with HTTP/2 windows of 64 KiB stated explicitly (tonic's
    // defaults are larger): a watcher that does not read holds at most that much in flight.
    let ch = tonic::transport::Endpoint::from_shared(format!("http://{}", env.addr))
        .unwrap()
        .initial_stream_window_size(Some(WINDOW))
        .initial_connection_window_size(Some(WINDOW))
        .connect()
        .await
        .unwrap();
    let mut watch = environment_client::EnvironmentClient::new(ch)
        .watch_episodes(WatchEpisodesRequest {})
        .await
        .unwrap()
        .into_inner();
    // No object: episodes are just the ball falling, fast. The watcher reads nothing meanwhile;
    // 5000 results (~50 bytes each on the wire) are several windows' worth, so the server must drop.
    let mut run = c.run_episodes(RunEpisodesRequest { episodes: EPISODES }).await.unwrap().into_inner();
    let mut ran = 0;
    while let Some(r) = run.next().await {
        r.unwrap();
        ran += 1;
    }
    assert_eq!(ran, EPISODES, "the world stalled behind a watcher that does not read");
    let mut got = Vec::new();
    let mut dropped = 0;
    while got.len() + (dropped as usize) < EPISODES as usize {
        let w = tokio::time::timeout(TIMEOUT, watch.next()).await.unwrap().unwrap().unwrap();
        dropped += w.dropped;
        got.push(w.result.unwrap().episode);
    }
    assert!(dropped > 0, "nothing dropped with a buffer of 4");
    assert_eq!(got.len() + dropped as usize, EPISODES as usize);
    assert_eq!(*got.last().unwrap(), u64::from(EPISODES) - 1);
    assert!(got.windows(2).all(|w| w[0] < w[1]), "results out of order");
    env.stop().await;
}

async fn reflected_services(addr: &str, v1alpha: bool) -> Vec<String> {
    use tonic_reflection::pb::{v1, v1alpha as va};
    let uri = format!("http://{addr}");
    if v1alpha {
        let ch = tonic::transport::Endpoint::from_shared(uri).unwrap().connect().await.unwrap();
        let mut c = va::server_reflection_client::ServerReflectionClient::new(ch);
        let req = va::ServerReflectionRequest {
            host: String::new(),
            message_request: Some(va::server_reflection_request::MessageRequest::ListServices(String::new())),
        };
        let mut s = c.server_reflection_info(futures::stream::iter([req])).await.unwrap().into_inner();
        match s.next().await.unwrap().unwrap().message_response.unwrap() {
            va::server_reflection_response::MessageResponse::ListServicesResponse(l) => {
                l.service.into_iter().map(|s| s.name).collect()
            }
            other => panic!("{other:?}"),
        }
    } else {
        let ch = tonic::transport::Endpoint::from_shared(uri).unwrap().connect().await.unwrap();
        let mut c = v1::server_reflection_client::ServerReflectionClient::new(ch);
        let req = v1::ServerReflectionRequest {
            host: String::new(),
            message_request: Some(v1::server_reflection_request::MessageRequest::ListServices(String::new())),
        };
        let mut s = c.server_reflection_info(futures::stream::iter([req])).await.unwrap().into_inner();
        match s.next().await.unwrap().unwrap().message_response.unwrap() {
            v1::server_reflection_response::MessageResponse::ListServicesResponse(l) => {
                l.service.into_iter().map(|s| s.name).collect()
            }
            other => panic!("{other:?}"),
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn reflection_lists_the_services_on_env_and_agent() {
    let env = InProcessEnv::start(&["--scene", "single-arc"]).await;
    let agent = InProcessAgent::start(&["--env", &env.addr, "--class", "arc-wall"]).await;
    for v1alpha in [false, true] {
        let on_env = reflected_services(&env.addr, v1alpha).await;
        assert!(on_env.iter().any(|s| s == "paprl.v1.Environment"), "{on_env:?}");
        assert!(on_env.iter().any(|s| s == "grpc.health.v1.Health"), "{on_env:?}");
        let on_agent = reflected_services(&agent.addr, v1alpha).await;
        assert!(on_agent.iter().any(|s| s == "paprl.v1.ObjectAgent"), "{on_agent:?}");
    }
    agent.stop().await;
    env.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn autorun_plays_episodes_while_objects_are_joined() {
    let env = InProcessEnv::start(&["--scene", "single-rotating", "--autorun"]).await;
    let mut c = env.client().await;
    let mut watch = c.watch_episodes(WatchEpisodesRequest {}).await.unwrap().into_inner();
    expect(c.run_episodes(RunEpisodesRequest { episodes: 1 }).await, Code::FailedPrecondition, "--autorun");
    assert_eq!(c.get_scene(GetSceneRequest {}).await.unwrap().into_inner().next_episode, 0, "ran with nothing joined");
    let agent = InProcessAgent::start(&["--env", &env.addr, "--class", "rotating-wall"]).await;
    let mut last = None;
    for _ in 0..5 {
        let w = tokio::time::timeout(TIMEOUT, watch.next()).await.unwrap().unwrap().unwrap();
        let r = w.result.unwrap();
        assert_eq!(r.objects.len(), 1, "an autorun episode without the joined object");
        if let Some(prev) = last {
            assert!(r.episode > prev);
        }
        last = Some(r.episode);
    }
    // The last object leaves: episodes stop. Watched for half a second (25 polls), bounded.
    agent.stop().await;
    wait_objects(&mut c, 0).await;
    let next = |mut c: environment_client::EnvironmentClient<tonic::transport::Channel>| async move {
        c.get_scene(GetSceneRequest {}).await.unwrap().into_inner().next_episode
    };
    let stopped_at = next(c.clone()).await;
    for _ in 0..25 {
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
        assert_eq!(next(c.clone()).await, stopped_at, "autorun kept running episodes with no object joined");
    }
    env.stop().await;
}
