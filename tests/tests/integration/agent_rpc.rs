//! The ObjectAgent service over loopback gRPC: bad input is refused with precise codes and
//! leaves the agent's counters (and, later, its models) untouched.

use paprl_core::features::{EXAMPLE_POST_STATE, EXAMPLE_PRE_STATE};
use paprl_proto::v1::*;
use paprl_tests::*;
use tonic::Code;

const SECRET: &str = "the-secret-of-this-test-object";

/// Adds the object's secret, as the environment does on every call.
#[derive(Clone)]
struct AsTheEnv;

impl tonic::service::Interceptor for AsTheEnv {
    fn call(&mut self, mut r: tonic::Request<()>) -> Result<tonic::Request<()>, tonic::Status> {
        r.metadata_mut().insert("x-paprl-object-secret", SECRET.parse().expect("ascii"));
        Ok(r)
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_decide_and_end_episode_are_refused() {
    let env = InProcessEnv::start(&["--scene", "single-rotating"]).await;
    let agent = InProcessAgent::start(&[
        "--env",
        &env.addr,
        "--class",
        "rotating-wall",
        "--method",
        "fixed",
        "--action",
        "0.5,0.6,-0.1",
        // Fixed, so this test can act as the environment; agents draw one per Join otherwise.
        "--object-secret",
        SECRET,
    ])
    .await;
    let mut e = env.client().await;
    let id = wait_objects(&mut e, 1).await[0];
    let mut plain = agent.client().await;
    let channel =
        tonic::transport::Endpoint::from_shared(format!("http://{}", agent.addr)).unwrap().connect().await.unwrap();
    let mut a = object_agent_client::ObjectAgentClient::with_interceptor(channel, AsTheEnv);
    // Nobody but the environment (which has the object's secret) can make the object act.
    for secret in [None, Some("not-the-secret-of-this-object")] {
        let entries: Vec<(&'static str, &str)> = secret.map(|s| ("x-paprl-object-secret", s)).into_iter().collect();
        let d = plain.decide(with_metadata(
            DecideRequest { object_id: 1, episode: 0, pre_state: EXAMPLE_PRE_STATE.to_vec() },
            &entries,
        ));
        assert_eq!(d.await.unwrap_err().code(), Code::Unauthenticated);
        let e = plain.end_episode(with_metadata(EndEpisodeRequest::default(), &entries)).await.unwrap_err();
        assert_eq!(e.code(), Code::Unauthenticated);
        let r = plain.removed(with_metadata(
            RemovedRequest { object_id: 1, reason: "forged".into(), ..Default::default() },
            &entries,
        ));
        assert_eq!(r.await.unwrap_err().code(), Code::Unauthenticated);
    }
    // The agent records its id when the Join answer reaches it, just after the env lists it.
    let before = eventually("the agent knows its id", TIMEOUT, || {
        let mut a = a.clone();
        async move { a.describe(DescribeRequest {}).await.ok().map(|r| r.into_inner()).filter(|d| d.object_id == id) }
    })
    .await;
    assert_eq!(before.method, "fixed");
    assert_eq!((before.decisions, before.episodes_ended), (0, 0), "a forged call was taken");

    let code = |r: Result<tonic::Response<DecideResponse>, tonic::Status>| r.unwrap_err();
    let s = code(a.decide(DecideRequest { object_id: id, episode: 0, pre_state: vec![0.0; 4] }).await);
    assert_eq!(s.code(), Code::InvalidArgument);
    assert!(s.message().contains("pre_state has 4 values; expected 9"), "{}", s.message());
    let mut nan = EXAMPLE_PRE_STATE.to_vec();
    nan[2] = f64::INFINITY;
    let s = code(a.decide(DecideRequest { object_id: id, episode: 0, pre_state: nan }).await);
    assert!(s.code() == Code::InvalidArgument && s.message().contains("pre_state[2] = inf is not finite"), "{s:?}");
    // Finite, but what no physics produces: a speed of 1e308 m/s, a negative mass.
    for (i, v, says) in [
        (2, 1e308, "pre_state[2] (vx) = 1e308 is outside [-1000, 1000] m/s"),
        (8, -1.0, "(m) = -1 is outside [5, 25] kg"),
    ] {
        let mut p = EXAMPLE_PRE_STATE.to_vec();
        p[i] = v;
        let s = code(a.decide(DecideRequest { object_id: id, episode: 0, pre_state: p }).await);
        assert!(s.code() == Code::InvalidArgument && s.message().contains(says), "{s:?}");
    }
    let s =
        code(a.decide(DecideRequest { object_id: id + 7, episode: 0, pre_state: EXAMPLE_PRE_STATE.to_vec() }).await);
    assert_eq!(s.code(), Code::FailedPrecondition);

    let end = |episode: u64, reward: f64| EndEpisodeRequest {
        object_id: id,
        episode,
        pre_state: EXAMPLE_PRE_STATE.to_vec(),
        action: vec![0.5, 0.6, -0.1],
        post_state: EXAMPLE_POST_STATE.to_vec(),
        reward,
        in_basket: false,
    };
    let s = a.end_episode(end(3, 0.5)).await.unwrap_err();
    assert!(s.code() == Code::FailedPrecondition && s.message().contains("episode 3 has no pending decision"), "{s:?}");
    let d = a
        .decide(DecideRequest { object_id: id, episode: 3, pre_state: EXAMPLE_PRE_STATE.to_vec() })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(d.action, vec![0.5, 0.6, -0.1]);
    let s = a.end_episode(end(3, 1.5)).await.unwrap_err();
    assert!(s.code() == Code::InvalidArgument && s.message().contains("reward = 1.5 is outside [0, 1]"), "{s:?}");
    let mut wrong = end(3, 0.5);
    wrong.action = vec![0.5, 0.5, 0.0];
    assert_eq!(a.end_episode(wrong).await.unwrap_err().code(), Code::InvalidArgument);
    let mut short = end(3, 0.5);
    short.post_state = vec![0.0; 2];
    assert_eq!(a.end_episode(short).await.unwrap_err().code(), Code::InvalidArgument);
    let mid = a.describe(DescribeRequest {}).await.unwrap().into_inner();
    assert_eq!(mid.episodes_ended, 0, "a refused EndEpisode was taken");
    assert_eq!(mid.decisions, 1);
    a.end_episode(end(3, 0.5)).await.unwrap();
    assert_eq!(
        a.end_episode(end(3, 0.5)).await.unwrap_err().code(),
        Code::FailedPrecondition,
        "a second EndEpisode for one episode"
    );
    let after = a.describe(DescribeRequest {}).await.unwrap().into_inner();
    assert_eq!(after.episodes_ended, 1);
    let s =
        a.removed(RemovedRequest { object_id: id + 1, reason: "x".into(), ..Default::default() }).await.unwrap_err();
    assert_eq!(s.code(), Code::FailedPrecondition);
    agent.stop().await;
    env.stop().await;
}
