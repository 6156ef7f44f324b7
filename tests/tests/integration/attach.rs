//! `Environment.Attach`: an object whose agent serves nothing joins over one stream, answers
//! its decisions on it, hears of every episode it acted in, and leaves when the stream ends;
//! bad first messages are refused with the field named and leave the world unchanged.

use std::time::Duration;

use futures::StreamExt;
use paprl_proto::v1::attach_event::Kind as Event;
use paprl_proto::v1::attach_request::Kind as Message;
use paprl_proto::v1::*;
use paprl_tests::*;
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::Code;

fn join(endpoint: &str) -> AttachRequest {
    AttachRequest {
        kind: Some(Message::Join(JoinRequest {
            class_name: "rotating-wall".into(),
            endpoint: endpoint.into(),
            schema: Some(paprl_core::features::schema()),
            method: "python".into(),
            ..Default::default()
        })),
    }
}

async fn attach_with(
    env: &mut environment_client::EnvironmentClient<tonic::transport::Channel>,
    first: AttachRequest,
) -> (mpsc::Sender<AttachRequest>, Result<tonic::Streaming<AttachEvent>, tonic::Status>) {
    let (tx, rx) = mpsc::channel(16);
    tx.send(first).await.unwrap();
    let r = env.attach(as_operator(ReceiverStream::new(rx))).await.map(|r| r.into_inner());
    (tx, r)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_attached_object_decides_learns_and_leaves_over_one_stream() {
    let env = InProcessEnv::start(&["--scene", "single-rotating"]).await;
    let mut c = env.client().await;
    let (tx, events) = attach_with(&mut c, join("")).await;
    let mut events = events.expect("attach");
    let Some(Ok(AttachEvent { kind: Some(Event::Joined(j)) })) = events.next().await else {
        panic!("the first event is not `joined`")
    };
    assert!(j.object_id > 0 && j.object_secret.len() >= 16 && j.action_space.len() == 3);
    // Answer every decide: a valid action in even episodes, one outside the box in odd ones.
    let answering = tokio::spawn(async move {
        let mut ended = Vec::new();
        while let Some(Ok(ev)) = events.next().await {
            match ev.kind {
                Some(Event::Decide(d)) => {
                    let theta = if d.episode % 2 == 0 { 0.1 } else { 3.0 };
                    let response = DecideResponse { action: vec![0.6, 0.6, theta], ..Default::default() };
                    let decision = AttachDecision { episode: d.episode, response: Some(response) };
                    tx.send(AttachRequest { kind: Some(Message::Decision(decision)) }).await.unwrap();
                }
                Some(Event::EndEpisode(e)) => {
                    ended.push(e.episode);
                    if ended.len() == 3 {
                        break; // dropping tx ends our side of the stream
                    }
                }
                other => panic!("unexpected event {other:?}"),
            }
        }
        ended
    });
    // Five episodes, so that the third `end_episode` (episode 4's) is the last: the answering
    // task then ends the stream, and no episode can start after the object left.
    let results = run_episodes(&mut c, 5).await;
    assert!(results.iter().all(|r| r.objects.len() == 1), "the object is in every episode: {results:?}");
    let acted: Vec<u64> = results.iter().filter(|r| r.objects[0].acted).map(|r| r.episode).collect();
    assert_eq!(acted, vec![0, 2, 4], "{results:?}");
    let failed = &results[1].objects[0];
    assert!(failed.failed && failed.failure.contains("theta"), "{failed:?}");
    let ended = tokio::time::timeout(TIMEOUT, answering).await.unwrap().unwrap();
    assert_eq!(ended, acted, "exactly one end_episode per episode acted in, in order");
    // The stream ended: the object is gone (the world is idle, so at once).
    eventually("the attached object left", TIMEOUT, || {
        let mut c = c.clone();
        async move { c.list_objects(ListObjectsRequest {}).await.ok()?.into_inner().objects.is_empty().then_some(()) }
    })
    .await;
    env.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_bad_first_message_is_refused_and_changes_nothing() {
    let env = InProcessEnv::start(&["--scene", "single-rotating"]).await;
    let mut c = env.client().await;
    let decision = AttachRequest { kind: Some(Message::Decision(AttachDecision::default())) };
    for (first, needle) in [
        (decision, "the first Attach message must be `join`"),
        (AttachRequest { kind: None }, "the first Attach message must be `join`"),
        (join("127.0.0.1:1"), "endpoint must be empty on Attach"),
        (
            AttachRequest { kind: Some(Message::Join(JoinRequest { class_name: "box".into(), ..Default::default() })) },
            "class_name",
        ),
    ] {
        let (_tx, r) = attach_with(&mut c, first).await;
        let e = r.expect_err("refused");
        assert_eq!(e.code(), Code::InvalidArgument, "{e:?}");
        assert!(e.message().contains(needle), "{e:?}");
    }
    assert!(c.list_objects(ListObjectsRequest {}).await.unwrap().into_inner().objects.is_empty());
    // A stream that never says anything is refused after the join deadline.
    let (tx, rx) = mpsc::channel::<AttachRequest>(1);
    let r = tokio::time::timeout(Duration::from_secs(60), c.attach(as_operator(ReceiverStream::new(rx))))
        .await
        .expect("answered within the join deadline");
    assert_eq!(r.expect_err("refused").code(), Code::DeadlineExceeded);
    drop(tx);
    env.stop().await;
}
