//! `Environment.Attach`: objects whose agent serves nothing and keeps one stream open to the
//! environment instead. [`StreamLink`] is the [`ObjectLink`] over such a stream, so the episode
//! loop drives an attached object exactly as it drives one it dials; [`attach`] admits the
//! object and pumps the stream. Membership is the stream itself: it ends, the object leaves.
//!
//! Why a second way in: an agent behind NAT, in a notebook or on a laptop beside a container
//! stack can dial the environment but cannot be dialled back; and a language whose gRPC server
//! is slow (Python's) pays one stream message per call instead of a unary call's set-up.

use std::sync::{Arc, Mutex};

use async_trait::async_trait;
use futures::StreamExt;
use paprl_core::ObjectLink;
use paprl_core::server::BoxStream;
use paprl_proto::v1::attach_event::Kind as Event;
use paprl_proto::v1::attach_request::Kind as Message;
use paprl_proto::v1::{
    AttachEvent, AttachRequest, DecideRequest, DecideResponse, EndEpisodeRequest, JoinRequest, RemovedRequest,
};
use tokio::sync::{mpsc, oneshot};
use tokio_util::sync::CancellationToken;
use tonic::{Status, Streaming};

use crate::world::{JoinSpec, World};

/// Events queued for one attached agent before the environment waits for it to read (an
/// episode sends at most two, so this only absorbs a reader's hiccup).
const EVENT_BUFFER: usize = 16;

/// The environment's side of one attached object's stream.
pub struct StreamLink {
    peer: String,
    events: mpsc::Sender<Result<AttachEvent, Status>>,
    /// The `decide` waiting for its `decision`: (episode, where the answer goes).
    pending: Mutex<Option<(u64, oneshot::Sender<DecideResponse>)>>,
    /// Set once `joined` is queued: nothing may overtake it on the stream.
    announced: CancellationToken,
}

impl StreamLink {
    fn pending(&self) -> std::sync::MutexGuard<'_, Option<(u64, oneshot::Sender<DecideResponse>)>> {
        // Only this file locks it, and nothing in it panics while holding it.
        self.pending.lock().unwrap_or_else(|p| p.into_inner())
    }

    async fn send(&self, event: Event) -> Result<(), Status> {
        self.announced.cancelled().await;
        self.events
            .send(Ok(AttachEvent { kind: Some(event) }))
            .await
            .map_err(|_| Status::unavailable(format!("the Attach stream of {} is closed", self.peer)))
    }

    /// The agent's answer to the `decide` of `episode`; a late or unasked one is dropped.
    fn answer(&self, episode: u64, response: DecideResponse) {
        let mut pending = self.pending();
        match pending.take() {
            Some((ep, tx)) if ep == episode => {
                let _ = tx.send(response);
            }
            other => {
                tracing::debug!(peer = %self.peer, episode, "a decision no decide waits for (late?); dropped");
                *pending = other;
            }
        }
    }
}

#[async_trait]
impl ObjectLink for StreamLink {
    async fn decide(&self, req: DecideRequest) -> Result<DecideResponse, Status> {
        let (tx, rx) = oneshot::channel();
        *self.pending() = Some((req.episode, tx));
        self.send(Event::Decide(req)).await?;
        rx.await.map_err(|_| Status::unavailable(format!("the Attach stream of {} ended before it decided", self.peer)))
    }

    /// Queues the outcome and returns: the stream keeps its order, so the agent reads it before
    /// the next `decide`, which is all that waiting for an answer would guarantee.
    async fn end_episode(&self, req: EndEpisodeRequest) -> Result<(), Status> {
        self.send(Event::EndEpisode(req)).await
    }

    async fn removed(&self, notice: RemovedRequest) {
        let _ = self.send(Event::Removed(notice)).await;
    }

    fn endpoint(&self) -> String {
        format!("attached from {}", self.peer)
    }
}

/// The outbound stream: every queued event, ending after `removed` (the object is gone).
fn outbound(rx: mpsc::Receiver<Result<AttachEvent, Status>>) -> BoxStream<AttachEvent> {
    let events = futures::stream::unfold(Some(rx), |rx| async move {
        let mut rx = rx?;
        let item = rx.recv().await?;
        let last = matches!(&item, Ok(AttachEvent { kind: Some(Event::Removed(_)) }) | Err(_));
        Some((item, (!last).then_some(rx)))
    });
    Box::pin(events)
}

/// An object asking to attach, its `join` checked by the service (class, schema, position).
pub struct Attaching {
    pub peer: String,
    pub req: JoinRequest,
    pub class: paprl_core::ClassName,
    pub position: Option<(f64, f64)>,
    /// For `joined`: the environment's lease (informative here) and this run's instance.
    pub lease_ms: u32,
    pub env_instance: String,
}

/// The first message of an Attach stream as the `join` it must be.
pub fn first_join(first: Option<AttachRequest>) -> Result<JoinRequest, Status> {
    match first.and_then(|m| m.kind) {
        Some(Message::Join(j)) => Ok(j),
        Some(Message::Decision(_)) => Err(Status::invalid_argument(
            "the first Attach message must be `join` (a JoinRequest); a `decision` came first",
        )),
        None => Err(Status::invalid_argument("the first Attach message must be `join` (a JoinRequest)")),
    }
}

/// Admits the object and returns the stream of its events; a task reads its decisions until
/// either side ends, and then the object leaves at the next episode boundary.
pub fn attach(
    world: Arc<World>,
    a: Attaching,
    mut inbound: Streaming<AttachRequest>,
    shutdown: CancellationToken,
) -> Result<BoxStream<AttachEvent>, Status> {
    let Attaching { peer, req, class, position, lease_ms, env_instance } = a;
    if !req.endpoint.is_empty() {
        return Err(Status::invalid_argument(
            "endpoint must be empty on Attach (the environment talks to an attached agent over the stream); \
             to be dialled, serve ObjectAgent and call Join",
        ));
    }
    if !req.object_secret.is_empty() {
        return Err(Status::invalid_argument(
            "object_secret must be empty on Attach: the environment draws one (JoinResponse.object_secret)",
        ));
    }
    // Not needed on the stream itself; it lets the agent Leave at once (a synchronous boundary
    // for a harness that steps the world) instead of only by ending the stream.
    let secret = paprl_core::auth::new_secret();
    let (tx, rx) = mpsc::channel(EVENT_BUFFER);
    let link = Arc::new(StreamLink {
        peer: peer.clone(),
        events: tx.clone(),
        pending: Mutex::new(None),
        announced: CancellationToken::new(),
    });
    let joined = world.join(JoinSpec {
        class,
        position,
        method: req.method.clone(),
        link: link.clone(),
        secret: Some(secret.clone()),
        lease: None,
    })?;
    let id = joined.object_id;
    let response = crate::join::response(class, joined, secret.expose().to_string(), lease_ms, env_instance);
    // The channel is new and holds nothing: the first event always fits.
    let _ = tx.try_send(Ok(AttachEvent { kind: Some(Event::Joined(response)) }));
    link.announced.cancel();
    tracing::info!(object_id = id, %peer, "object attached");
    tokio::spawn(async move {
        let reason = loop {
            let msg = tokio::select! {
                _ = shutdown.cancelled() => return,
                _ = tx.closed() => break "its Attach stream closed".to_string(),
                m = inbound.next() => m,
            };
            match msg {
                Some(Ok(AttachRequest { kind: Some(Message::Decision(d)) })) => {
                    link.answer(d.episode, d.response.unwrap_or_default());
                }
                Some(Ok(_)) => {
                    let _ = tx
                        .send(Err(Status::invalid_argument(
                            "after `join`, an Attach stream carries only `decision` messages; the object leaves",
                        )))
                        .await;
                    break "sent a second join on its Attach stream".to_string();
                }
                Some(Err(status)) => break format!("its Attach stream broke: {}", status.message()),
                None => break "its agent ended the Attach stream".to_string(),
            }
        };
        // A decide in flight fails at once instead of waiting out its deadline.
        link.pending().take();
        // NotFound: the world removed it already.
        let _ = world.leave_because(id, &reason);
    });
    Ok(outbound(rx))
}
