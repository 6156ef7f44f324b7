//! The `Environment` gRPC service: request validation (every refusal names the field and the
//! allowed values, and leaves the world unchanged) and the mapping of the world's errors to
//! status codes. The logic itself is in `world.rs`.

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use futures::StreamExt;
use paprl_core::auth::{self, require_bearer};
use paprl_core::features;
use paprl_core::server::{BoxStream, DialAddr, Secret, echo};
use paprl_proto::v1::environment_server::Environment;
use paprl_proto::v1::*;
use tokio_util::sync::CancellationToken;
use tonic::{Request, Response, Status};

use crate::client::GrpcLink;
use crate::join;
use crate::world::{JoinSpec, Membership as WorldMembership, World};

/// Longest accepted `endpoint`, in bytes.
pub const MAX_ENDPOINT_LEN: usize = 256;

/// How the service admits callers and objects; every field is a server flag.
#[derive(Clone, Debug)]
pub struct Admission {
    /// `--token`: needed on Join, Leave (unless the object's own secret) and RunEpisodes.
    pub token: Option<Secret>,
    /// `--lease-ms` (`None`: 0, objects never lapse).
    pub lease: Option<Duration>,
    /// `--join-check-timeout-ms`: how long a joining agent has to answer its health check.
    pub join_check: Duration,
    /// The environment's own bound address; an object there would be the environment itself.
    pub own_addr: SocketAddr,
    /// This run of the process (JoinResponse.env_instance), drawn at start.
    pub instance: String,
    /// How the environment dials agents (TLS verified against `--tls-ca`, presenting its own
    /// certificate to agents that require one), its files read once at start.
    pub dialer: paprl_core::tls::Dialer,
}

pub struct EnvService {
    world: Arc<World>,
    autorun: bool,
    shutdown: CancellationToken,
    admission: Admission,
}

impl EnvService {
    pub fn new(world: Arc<World>, autorun: bool, shutdown: CancellationToken, admission: Admission) -> Self {
        EnvService { world, autorun, shutdown, admission }
    }
}

/// Checks a `Join` and turns it into what the world needs, the agent's health check included.
async fn validate_join(req: &JoinRequest, world: &World, admission: &Admission) -> Result<JoinSpec, Status> {
    let (class, position) = join::validate_placement(req)?;
    if req.endpoint.is_empty() {
        return Err(Status::invalid_argument("endpoint is required: host:port of the agent's ObjectAgent service"));
    }
    if req.endpoint.len() > MAX_ENDPOINT_LEN {
        return Err(Status::invalid_argument(format!(
            "endpoint is {} bytes; at most {MAX_ENDPOINT_LEN}",
            req.endpoint.len()
        )));
    }
    let addr = DialAddr::parse(&req.endpoint)
        .map_err(|e| Status::invalid_argument(format!("endpoint {}: {e}", echo(&req.endpoint))))?;
    if addr.is_own(admission.own_addr) {
        return Err(Status::invalid_argument(format!(
            "endpoint {}: that is this environment's own address; give the agent's ObjectAgent address",
            echo(&req.endpoint)
        )));
    }
    let secret = if req.object_secret.is_empty() {
        auth::new_secret()
    } else {
        auth::validate_secret("object_secret", &req.object_secret)?;
        req.object_secret.parse().unwrap_or_else(|e| match e {})
    };
    let cfg = world.config();
    let link = GrpcLink::new(
        &req.endpoint,
        &addr,
        &admission.dialer,
        secret.clone(),
        cfg.decide_timeout,
        cfg.end_episode_timeout,
    )?;
    // An object whose agent does not answer would take a slot and fail every call: refuse it now.
    link.check(admission.join_check)
        .await
        .map_err(|e| Status::failed_precondition(format!("endpoint {}: the agent {e}", echo(&req.endpoint))))?;
    Ok(JoinSpec {
        class,
        position,
        method: req.method.clone(),
        link: Arc::new(link),
        secret: Some(secret),
        lease: admission.lease,
    })
}

#[tonic::async_trait]
impl Environment for EnvService {
    async fn join(&self, request: Request<JoinRequest>) -> Result<Response<JoinResponse>, Status> {
        require_bearer(request.metadata(), self.admission.token.as_ref(), "Join")?;
        let req = request.into_inner();
        let spec = validate_join(&req, &self.world, &self.admission).await?;
        let class = spec.class;
        let secret = spec.secret.clone();
        let j = self.world.join(spec)?;
        let secret = secret.map(|s| s.expose().to_string()).unwrap_or_default();
        Ok(Response::new(join::response(class, j, secret, self.lease_ms(), self.admission.instance.clone())))
    }

    async fn leave(&self, request: Request<LeaveRequest>) -> Result<Response<LeaveResponse>, Status> {
        let (md, _, req) = request.into_parts();
        let id = req.object_id;
        if id == 0 {
            return Err(Status::invalid_argument("object_id is required (ids start at 1)"));
        }
        // The operator (the env's token) or the object's own agent (its secret); nobody else.
        let operator =
            self.admission.token.is_some() && require_bearer(&md, self.admission.token.as_ref(), "Leave").is_ok();
        if !operator && !self.world.secret_matches(id, auth::object_secret(&md))? {
            return Err(Status::unauthenticated(format!(
                "Leave of object {id} needs that object's secret ({} metadata){}",
                auth::OBJECT_SECRET_HEADER,
                if self.admission.token.is_some() {
                    " or this environment's token (authorization: Bearer …)"
                } else {
                    "; start the environment with --token to let an operator remove objects"
                }
            )));
        }
        self.world.leave(id)?;
        Ok(Response::new(LeaveResponse {}))
    }

    async fn heartbeat(&self, request: Request<HeartbeatRequest>) -> Result<Response<HeartbeatResponse>, Status> {
        let (md, _, req) = request.into_parts();
        if req.object_id == 0 {
            return Err(Status::invalid_argument("object_id is required (ids start at 1)"));
        }
        let answer = |membership: Membership, reason: String| HeartbeatResponse {
            membership: membership as i32,
            reason,
            lease_ms: self.lease_ms(),
            env_instance: self.admission.instance.clone(),
        };
        if !req.env_instance.is_empty() && req.env_instance != self.admission.instance {
            return Ok(Response::new(answer(
                Membership::Unknown,
                "this environment restarted since the object joined; join again".into(),
            )));
        }
        let r = match self.world.heartbeat(req.object_id, auth::object_secret(&md))? {
            WorldMembership::Active => answer(Membership::Active, String::new()),
            WorldMembership::Removed(reason) => answer(Membership::Removed, reason),
            WorldMembership::Unknown => answer(
                Membership::Unknown,
                format!("object_id {} was never in this environment (it restarted?); join again", req.object_id),
            ),
        };
        Ok(Response::new(r))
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
        require_bearer(request.metadata(), self.admission.token.as_ref(), "RunEpisodes")?;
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

    type AttachStream = BoxStream<AttachEvent>;

    async fn attach(
        &self,
        request: Request<tonic::Streaming<AttachRequest>>,
    ) -> Result<Response<Self::AttachStream>, Status> {
        require_bearer(request.metadata(), self.admission.token.as_ref(), "Attach")?;
        let peer = request.remote_addr().map_or_else(|| "an unknown peer".to_string(), |a| a.to_string());
        let mut inbound = request.into_inner();
        // The join must come promptly, as a dialled agent's health check must.
        let first = tokio::time::timeout(self.admission.join_check, inbound.message()).await.map_err(|_| {
            Status::deadline_exceeded(format!(
                "no `join` on the Attach stream within {} ms (--join-check-timeout-ms)",
                self.admission.join_check.as_millis()
            ))
        })??;
        let req = crate::attach::first_join(first)?;
        let (class, position) = join::validate_placement(&req)?;
        let attaching = crate::attach::Attaching {
            peer,
            req,
            class,
            position,
            lease_ms: self.lease_ms(),
            env_instance: self.admission.instance.clone(),
        };
        let events = crate::attach::attach(self.world.clone(), attaching, inbound, self.shutdown.clone())?;
        Ok(Response::new(events))
    }

    type WatchEpisodesStream = BoxStream<WatchEpisodesResponse>;

    async fn watch_episodes(
        &self,
        _: Request<WatchEpisodesRequest>,
    ) -> Result<Response<Self::WatchEpisodesStream>, Status> {
        // The server answers this path in `watch.rs` (each result encoded once for every watcher);
        // this is the same stream for callers of the trait itself.
        let batched = crate::watch::batched(&self.world, self.shutdown.clone())
            .map(|(p, dropped)| Ok(WatchEpisodesResponse { result: Some(p.result.clone()), dropped }));
        Ok(Response::new(Box::pin(batched)))
    }
}

impl EnvService {
    fn lease_ms(&self) -> u32 {
        self.admission.lease.map_or(0, |l| l.as_millis().min(u32::MAX as u128) as u32)
    }
}
