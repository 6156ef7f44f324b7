//! `WatchEpisodes`, served so that a result is encoded once however many watch it. The generated
//! service would clone and encode each 100-object result once per watcher (a few hundred
//! allocations each); here the world's publication carries its encoding, and every watcher's
//! message is that encoding plus its own `dropped` count. The bytes on the wire are exactly a
//! `WatchEpisodesResponse` (an embedded message and a `bytes` field are encoded alike), so
//! clients built from the protos see no difference.

use std::convert::Infallible;
use std::sync::Arc;
use std::task::{Context, Poll};

use futures::StreamExt;
use futures::future::BoxFuture;
use paprl_core::server::BoxStream;
use paprl_proto::v1::WatchEpisodesRequest;
use tokio_util::sync::CancellationToken;
use tonic::body::Body;
use tonic::server::NamedService;

use crate::world::{Published, World};

/// The path a watcher calls; every other path goes to the generated service.
pub const WATCH_PATH: &str = "/paprl.v1.Environment/WatchEpisodes";

/// Most results sent together to a watcher, and how long the first of them may wait.
pub const WATCH_BATCH: usize = 64;
pub const WATCH_BATCH_WAIT: std::time::Duration = std::time::Duration::from_millis(100);

/// `WatchEpisodesResponse` as it travels: field 1 is the result's encoding, taken as is.
#[derive(Clone, PartialEq, prost::Message)]
pub struct WatchEpisodesWire {
    #[prost(bytes = "bytes", tag = "1")]
    pub result: bytes::Bytes,
    #[prost(uint64, tag = "2")]
    pub dropped: u64,
}

/// Every publication from now on with the count this watcher missed before it, batched: results
/// that arrive close together leave in one HTTP/2 DATA frame (one small frame per result would
/// make a watcher's own HTTP/2 library, h2's small-frame flood guard, close the connection of a
/// watcher that falls a few hundred results behind).
pub fn batched(
    world: &World,
    shutdown: CancellationToken,
) -> impl futures::Stream<Item = (Arc<Published>, u64)> + Send + use<> {
    tokio_stream::StreamExt::chunks_timeout(world.watch(shutdown), WATCH_BATCH, WATCH_BATCH_WAIT)
        .flat_map(futures::stream::iter)
}

/// The environment's generated service with `WatchEpisodes` answered from encoded results.
#[derive(Clone)]
pub struct WithWatch<S> {
    inner: S,
    world: Arc<World>,
    shutdown: CancellationToken,
    max_message: usize,
}

impl<S> WithWatch<S> {
    pub fn new(inner: S, world: Arc<World>, shutdown: CancellationToken, max_message: usize) -> Self {
        WithWatch { inner, world, shutdown, max_message }
    }
}

struct WatchSvc {
    world: Arc<World>,
    shutdown: CancellationToken,
}

impl tonic::server::ServerStreamingService<WatchEpisodesRequest> for WatchSvc {
    type Response = WatchEpisodesWire;
    type ResponseStream = BoxStream<WatchEpisodesWire>;
    type Future = futures::future::Ready<Result<tonic::Response<Self::ResponseStream>, tonic::Status>>;

    fn call(&mut self, _: tonic::Request<WatchEpisodesRequest>) -> Self::Future {
        let stream = batched(&self.world, self.shutdown.clone())
            .map(|(p, dropped)| Ok(WatchEpisodesWire { result: p.encoded_result(), dropped }));
        futures::future::ready(Ok(tonic::Response::new(Box::pin(stream))))
    }
}

impl<S> tower::Service<http::Request<Body>> for WithWatch<S>
where
    S: tower::Service<http::Request<Body>, Response = http::Response<Body>, Error = Infallible>,
    S::Future: Send + 'static,
{
    type Response = http::Response<Body>;
    type Error = Infallible;
    type Future = BoxFuture<'static, Result<http::Response<Body>, Infallible>>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Infallible>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, req: http::Request<Body>) -> Self::Future {
        if req.uri().path() != WATCH_PATH {
            return Box::pin(self.inner.call(req));
        }
        let svc = WatchSvc { world: self.world.clone(), shutdown: self.shutdown.clone() };
        let max_message = self.max_message;
        Box::pin(async move {
            // The same limit both ways as every other RPC of the service (`--max-message-bytes`).
            let mut grpc =
                tonic::server::Grpc::new(tonic_prost::ProstCodec::<WatchEpisodesWire, WatchEpisodesRequest>::default())
                    .apply_max_message_size_config(Some(max_message), Some(max_message));
            Ok(grpc.server_streaming(svc, req).await)
        })
    }
}

impl<S> NamedService for WithWatch<S> {
    const NAME: &'static str = "paprl.v1.Environment";
}

#[cfg(test)]
mod tests {
    use super::*;
    use paprl_proto::v1::{EpisodeResult, ObjectOutcome, WatchEpisodesResponse};
    use prost::Message;

    #[test]
    fn the_wire_message_is_byte_for_byte_a_watch_episodes_response() {
        let result = EpisodeResult {
            episode: 7,
            reward: 0.25,
            objects: vec![ObjectOutcome { object_id: 3, class_name: "arc-wall".into(), ..Default::default() }],
            ..Default::default()
        };
        for dropped in [0, 1, 300] {
            let wire = WatchEpisodesWire { result: result.encode_to_vec().into(), dropped };
            let generated = WatchEpisodesResponse { result: Some(result.clone()), dropped };
            assert_eq!(wire.encode_to_vec(), generated.encode_to_vec(), "dropped = {dropped}");
            assert_eq!(WatchEpisodesResponse::decode(&wire.encode_to_vec()[..]).unwrap(), generated);
        }
    }
}
