//! The `Environment` gRPC service: request validation (every refusal names the field and the
//! allowed values, and leaves the world unchanged) and the mapping of the world's errors to
//! status codes. The logic itself is in `world.rs`.

use std::sync::Arc;

use futures::StreamExt;
use paprl_core::ClassName;
use paprl_core::features;
use paprl_core::server::BoxStream;
use paprl_proto::v1::environment_server::Environment;
use paprl_proto::v1::*;
use tokio_util::sync::CancellationToken;
use tonic::{Request, Response, Status};

use crate::client::GrpcLink;
use crate::world::{JoinSpec, World};

/// Longest accepted `endpoint`, and `method`, in bytes.
pub const MAX_ENDPOINT_LEN: usize = 256;
pub const MAX_METHOD_LEN: usize = 32;

pub struct EnvService {
    world: Arc<World>,
    autorun: bool,
    shutdown: CancellationToken,
}

impl EnvService {
    pub fn new(world: Arc<World>, autorun: bool, shutdown: CancellationToken) -> Self {
        EnvService { world, autorun, shutdown }
    }
}

/// Checks a `Join` and turns it into what the world needs.
fn validate_join(req: &JoinRequest, world: &World) -> Result<JoinSpec, Status> {
    if req.class_name.is_empty() {
        return Err(Status::invalid_argument("class_name is required; expected one of: rotating-wall, arc-wall"));
    }
    let class: ClassName = req
        .class_name
        .parse()
        .map_err(|e: paprl_core::CoreError| Status::invalid_argument(format!("class_name: {e}")))?;
    if req.endpoint.is_empty() {
        return Err(Status::invalid_argument("endpoint is required: host:port of the agent's ObjectAgent service"));
    }
    if req.endpoint.len() > MAX_ENDPOINT_LEN {
        return Err(Status::invalid_argument(format!(
            "endpoint is {} bytes; at most {MAX_ENDPOINT_LEN}",
            req.endpoint.len()
        )));
    }
    if req.method.len() > MAX_METHOD_LEN {
        return Err(Status::invalid_argument(format!(
            "method is {} bytes; at most {MAX_METHOD_LEN}",
            req.method.len()
        )));
    }
    let Some(schema) = &req.schema else {
        return Err(Status::invalid_argument(format!(
            "schema is required; this environment uses version {} with state_dim {}, post_state_dim {}, action_dim {}",
            features::SCHEMA_VERSION,
            features::STATE_DIM,
            features::POST_STATE_DIM,
            features::ACTION_DIM
        )));
    };
    let ours = features::schema();
    for (field, got, want) in [
        ("schema.version", schema.version, ours.version),
        ("schema.state_dim", schema.state_dim, ours.state_dim),
        ("schema.post_state_dim", schema.post_state_dim, ours.post_state_dim),
        ("schema.action_dim", schema.action_dim, ours.action_dim),
    ] {
        if got != want {
            return Err(Status::invalid_argument(format!("{field} = {got}; this environment requires {want}")));
        }
    }
    let position = match &req.position {
        None => None,
        Some(p) => {
            if !(p.x.is_finite() && p.y.is_finite()) {
                return Err(Status::invalid_argument(format!("position ({}, {}) must be finite", p.x, p.y)));
            }
            Some((p.x, p.y))
        }
    };
    let cfg = world.config();
    let link = GrpcLink::new(&req.endpoint, cfg.decide_timeout, cfg.end_episode_timeout)?;
    Ok(JoinSpec { class, position, method: req.method.clone(), link: Arc::new(link) })
}

#[tonic::async_trait]
impl Environment for EnvService {
    async fn join(&self, request: Request<JoinRequest>) -> Result<Response<JoinResponse>, Status> {
        let req = request.into_inner();
        let spec = validate_join(&req, &self.world)?;
        let class = spec.class;
        let j = self.world.join(spec)?;
        Ok(Response::new(JoinResponse {
            object_id: j.object_id,
            slot: j.slot as u32,
            position: Some(Vec2 { x: j.position.0, y: j.position.1 }),
            effective_from_episode: j.effective_from_episode,
            action_space: class.action_box().to_proto(),
            default_action: j.default_action,
        }))
    }

    async fn leave(&self, request: Request<LeaveRequest>) -> Result<Response<LeaveResponse>, Status> {
        let id = request.into_inner().object_id;
        if id == 0 {
            return Err(Status::invalid_argument("object_id is required (ids start at 1)"));
        }
        self.world.leave(id)?;
        Ok(Response::new(LeaveResponse {}))
    }

    async fn list_objects(&self, _: Request<ListObjectsRequest>) -> Result<Response<ListObjectsResponse>, Status> {
        Ok(Response::new(ListObjectsResponse { objects: self.world.list_objects() }))
    }

    async fn get_scene(&self, _: Request<GetSceneRequest>) -> Result<Response<GetSceneResponse>, Status> {
        let s = self.world.scene();
        Ok(Response::new(GetSceneResponse {
            name: s.name.clone(),
            width: s.width,
            height: s.height,
            basket_x0: s.basket.x0,
            basket_x1: s.basket.x1,
            basket_y0: s.basket.y0,
            basket_y1: s.basket.y1,
            slots: self.world.slots(),
            scene_toml: s.to_toml(),
            seed: self.world.config().seed,
            next_episode: self.world.next_episode(),
            schema: Some(features::schema()),
        }))
    }

    type RunEpisodesStream = BoxStream<EpisodeResult>;

    async fn run_episodes(
        &self,
        request: Request<RunEpisodesRequest>,
    ) -> Result<Response<Self::RunEpisodesStream>, Status> {
        let n = request.into_inner().episodes;
        let max = self.world.config().max_episodes_per_call;
        if n == 0 || n > max {
            return Err(Status::invalid_argument(format!(
                "episodes = {n}; allowed 1..={max} (--max-episodes-per-call)"
            )));
        }
        if self.autorun {
            return Err(Status::failed_precondition(
                "this environment runs episodes itself (--autorun); watch them with WatchEpisodes",
            ));
        }
        let Some(mut runner) = self.world.try_runner() else {
            return Err(Status::failed_precondition("another RunEpisodes call is running; one at a time"));
        };
        let (tx, rx) = tokio::sync::mpsc::channel(16);
        let world = self.world.clone();
        let shutdown = self.shutdown.clone();
        tokio::spawn(async move {
            for _ in 0..n {
                if shutdown.is_cancelled() {
                    let _ = tx.send(Err(Status::unavailable("the environment is shutting down"))).await;
                    break;
                }
                let result = world.run_episode(&mut runner).await;
                // The caller cancelled: stop after the episode that was running.
                if tx.send(Ok(result)).await.is_err() {
                    tracing::info!("RunEpisodes cancelled by the client");
                    break;
                }
            }
            drop(runner);
            world.boundary_if_idle();
        });
        Ok(Response::new(Box::pin(tokio_stream::wrappers::ReceiverStream::new(rx))))
    }

    type WatchEpisodesStream = BoxStream<WatchEpisodesResponse>;

    async fn watch_episodes(
        &self,
        _: Request<WatchEpisodesRequest>,
    ) -> Result<Response<Self::WatchEpisodesStream>, Status> {
        let stream = futures::StreamExt::map(self.world.watch(self.shutdown.clone()), |(p, dropped)| {
            Ok(WatchEpisodesResponse { result: Some(p.result.clone()), dropped })
        });
        // Results that arrive close together leave in one HTTP/2 DATA frame: one small frame per
        // result would make a watcher's own HTTP/2 library (h2's small-frame flood guard) close
        // the connection of a watcher that falls a few hundred results behind.
        let batched = tokio_stream::StreamExt::chunks_timeout(stream, WATCH_BATCH, WATCH_BATCH_WAIT)
            .flat_map(futures::stream::iter);
        Ok(Response::new(Box::pin(batched)))
    }
}

/// Most results sent together to a watcher, and how long the first of them may wait.
pub const WATCH_BATCH: usize = 64;
pub const WATCH_BATCH_WAIT: std::time::Duration = std::time::Duration::from_millis(20);
