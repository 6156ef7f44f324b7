//! The agent process: flags, serving `ObjectAgent` (with health and reflection), joining the
//! environment with backoff, leaving on SIGTERM / ctrl-c, and exiting (or rejoining) when the
//! environment removes the object.

use std::future::Future;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use clap::Parser;
use paprl_core::ClassName;
use paprl_core::server::ServerFlags;
use paprl_proto::v1::environment_client::EnvironmentClient;
use paprl_proto::v1::object_agent_server::ObjectAgentServer;
use paprl_proto::v1::{JoinRequest, LeaveRequest, Vec2};
use tokio::net::TcpListener;
use tokio_util::sync::CancellationToken;

use crate::agent::{Agent, AgentHandle};
use crate::error::AgentError;
use crate::method::{Method, build_policy};
use crate::policy::Policy;
use crate::service::AgentService;

fn parse_class(s: &str) -> Result<ClassName, String> {
    s.parse().map_err(|e: paprl_core::CoreError| e.to_string())
}

fn parse_floats(s: &str) -> Result<Vec<f64>, String> {
    s.split(',').map(|p| p.trim().parse::<f64>().map_err(|e| format!("{p:?}: {e}"))).collect()
}

/// A comma-separated vector flag (clap would read a bare `Vec` as a repeated flag).
#[derive(Clone, Debug, PartialEq)]
pub struct Floats(pub Vec<f64>);

fn parse_action(s: &str) -> Result<Floats, String> {
    parse_floats(s).map(Floats)
}

fn parse_xy(s: &str) -> Result<(f64, f64), String> {
    match parse_floats(s)?.as_slice() {
        [x, y] if x.is_finite() && y.is_finite() => Ok((*x, *y)),
        _ => Err(format!("{s:?}: expected X,Y (two finite numbers, metres)")),
    }
}

/// PaPRL object agent: serves ObjectAgent for one active object.
///
/// Every flag is also read from a `PAPRL_…` variable.
#[derive(Parser, Debug, Clone)]
#[command(name = "paprl-agent", mut_arg("listen", |a| a.default_value(DEFAULT_LISTEN)))]
pub struct AgentArgs {
    /// `--listen` (loopback, a free port, by default), `--port-file`, and `--seed` (the agent's
    /// one seed: initial weights, exploration, candidates).
    #[command(flatten)]
    pub server: ServerFlags,
    /// The environment server to join.
    #[arg(long, env = "PAPRL_ENV", default_value = "127.0.0.1:50051")]
    pub env: String,
    /// The object's class: rotating-wall or arc-wall.
    #[arg(long, env = "PAPRL_CLASS", value_parser = parse_class)]
    pub class: ClassName,
    /// Stand at the slot centred at X,Y (metres); without it, the next free slot of the class.
    #[arg(long, env = "PAPRL_AT", value_parser = parse_xy, allow_hyphen_values = true)]
    pub at: Option<(f64, f64)>,
    #[arg(long, env = "PAPRL_METHOD", value_enum, default_value_t = Method::Random)]
    pub method: Method,
    /// With --method fixed: the action, comma-separated (rotating-wall f,e,theta_rad; arc-wall f,e,omega_deg_s).
    #[arg(long, env = "PAPRL_ACTION", value_parser = parse_action, allow_hyphen_values = true)]
    pub action: Option<Floats>,
    /// The address the environment should dial (default: the bound listen address). `{hostname}`
    /// and `{port}` expand to this machine's host name and the bound port, so that every replica
    /// of a scaled container service advertises its own (`{hostname}:{port}`).
    #[arg(long, env = "PAPRL_ADVERTISE")]
    pub advertise: Option<String>,
    /// When the environment removes the object, join again instead of exiting.
    #[arg(long, env = "PAPRL_REJOIN")]
    pub rejoin: bool,
    /// Give up joining after this many seconds (0: keep trying).
    #[arg(long, env = "PAPRL_JOIN_TIMEOUT_S", default_value_t = 0)]
    pub join_timeout_s: u64,
    /// Keep checkpoints here (models, optimiser, replay, counters) and resume from them.
    #[arg(long, env = "PAPRL_STATE_DIR")]
    pub state_dir: Option<PathBuf>,
    /// With --state-dir: checkpoint every this many ended episodes (and at shutdown).
    #[arg(long, env = "PAPRL_CHECKPOINT_EVERY", default_value_t = 100)]
    pub checkpoint_every: u64,
    /// The class registry: inherit the class's latest models at start, publish this object's.
    #[arg(long, env = "PAPRL_REGISTRY")]
    pub registry: Option<String>,
    /// Bearer token for publishing to a registry started with --token.
    #[arg(long, env = "PAPRL_TOKEN", hide_env_values = true)]
    pub token: Option<paprl_core::server::Secret>,
    /// Publish only after learning from this many episodes.
    #[arg(long, env = "PAPRL_PUBLISH_AFTER", default_value_t = 200)]
    pub publish_after: u64,
    /// Publish every this many ended episodes (and when leaving).
    #[arg(long, env = "PAPRL_PUBLISH_EVERY", default_value_t = 200)]
    pub publish_every: u64,
    #[command(flatten)]
    pub learn: crate::config::LearnConfig,
}

/// Where an agent listens unless told: loopback, a free port (the env is told the address).
pub const DEFAULT_LISTEN: &str = "127.0.0.1:0";

impl AgentArgs {
    pub fn policy(&self) -> Result<Box<dyn Policy>, crate::AgentError> {
        build_policy(self.method, self.class, self.server.seed, &self.learn, self.action.clone().map(|f| f.0))
    }
}

async fn join_once(args: &AgentArgs, advertise: &str) -> Result<u64, tonic::Status> {
    let mut client = EnvironmentClient::connect(paprl_core::server::to_uri(&args.env))
        .await
        .map_err(|e| tonic::Status::unavailable(e.to_string()))?;
    let resp = client
        .join(JoinRequest {
            class_name: args.class.as_str().into(),
            position: args.at.map(|(x, y)| Vec2 { x, y }),
            endpoint: advertise.to_string(),
            schema: Some(paprl_core::features::schema()),
            method: args.method.as_str().into(),
        })
        .await?
        .into_inner();
    Ok(resp.object_id)
}

/// Joins with exponential backoff while the environment is unreachable; a refusal is final.
async fn join_with_backoff(args: &AgentArgs, advertise: &str, token: &CancellationToken) -> Result<u64, AgentError> {
    let fail = |m: String| Err(AgentError::Process(m));
    let started = std::time::Instant::now();
    let mut delay = Duration::from_millis(100);
    loop {
        match join_once(args, advertise).await {
            Ok(id) => return Ok(id),
            Err(s)
                if matches!(
                    s.code(),
                    tonic::Code::Unavailable | tonic::Code::DeadlineExceeded | tonic::Code::Unknown
                ) =>
            {
                tracing::info!(env = %args.env, error = %s.message(), retry_in = ?delay, "environment not reachable yet");
            }
            Err(s) => return fail(format!("the environment refused Join: {}: {}", s.code(), s.message())),
        }
        if args.join_timeout_s > 0 && started.elapsed() > Duration::from_secs(args.join_timeout_s) {
            return fail(format!("could not reach the environment at {} within {} s", args.env, args.join_timeout_s));
        }
        tokio::select! {
            _ = token.cancelled() => return fail("stopped before joining".into()),
            _ = tokio::time::sleep(delay) => {}
        }
        delay = (delay * 2).min(Duration::from_secs(2));
    }
}

async fn leave(env: &str, object_id: u64) {
    let attempt = async {
        let mut c = EnvironmentClient::connect(paprl_core::server::to_uri(env)).await.ok()?;
        c.leave(LeaveRequest { object_id }).await.ok()
    };
    match tokio::time::timeout(Duration::from_secs(2), attempt).await {
        Ok(Some(_)) => tracing::info!(object_id, "left the environment"),
        _ => tracing::warn!(object_id, "could not tell the environment this object leaves"),
    }
}

/// Serves the agent on `listener`, joins, and runs until `shutdown` or removal.
/// This machine's host name (a container's is its id, which its network's DNS resolves).
fn hostname() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .map(|h| h.trim().to_string())
        .filter(|h| !h.is_empty())
        .or_else(|| std::env::var("HOSTNAME").ok())
        .unwrap_or_else(|| "localhost".into())
}

/// `--advertise` with `{hostname}` and `{port}` filled in.
pub fn expand_advertise(template: &str, port: u16) -> String {
    let mut a = template.replace("{port}", &port.to_string());
    if a.contains("{hostname}") {
        a = a.replace("{hostname}", &hostname());
    }
    a
}

pub async fn run(
    listener: TcpListener,
    args: AgentArgs,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<(), AgentError> {
    let local = listener.local_addr()?;
    let advertise = match &args.advertise {
        Some(a) => expand_advertise(a, local.port()),
        None => local.to_string(),
    };
    if advertise.starts_with("0.0.0.0") || advertise.starts_with("[::]") {
        tracing::warn!(%advertise, "advertising an unspecified address; pass --advertise HOST:PORT the environment can dial");
    }
    let mut agent = Agent::new(args.class, args.policy()?);
    if let Some(dir) = &args.state_dir {
        agent = agent.with_state_dir(dir.clone(), args.checkpoint_every)?;
    }
    let handle = AgentHandle::new(agent);
    let token = CancellationToken::new();
    let registry = args.registry.as_ref().map(|addr| {
        Arc::new(crate::registry_client::Registry {
            addr: addr.clone(),
            token: args.token.clone(),
            object_id: std::sync::atomic::AtomicU64::new(0),
        })
    });
    if let Some(r) = &registry {
        crate::registry_client::inherit(r.clone(), handle.clone(), args.class, token.clone()).await;
        let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel();
        handle.lock().publish_to(tx, args.publish_after, args.publish_every);
        let (r, class, t) = (r.clone(), args.class, token.clone());
        let publisher_handle = handle.clone();
        tokio::spawn(async move {
            loop {
                let p = tokio::select! {
                    _ = t.cancelled() => return,
                    p = rx.recv() => match p { Some(p) => p, None => return },
                };
                match r.publish(class, &p).await {
                    Ok(v) => {
                        tracing::info!(versions = ?v, trust_factor = p.trust_factor, episodes = p.episodes, "published class models")
                    }
                    Err(e) => tracing::warn!(error = %e, "publishing to the registry failed"),
                }
                publisher_handle.lock().publication_answered();
            }
        });
    }
    const SERVICE: &str = "paprl.v1.ObjectAgent";
    let (router, health) = paprl_core::server::router_with_standard_services(SERVICE).await;
    let svc = ObjectAgentServer::new(AgentService::new(handle.clone(), advertise.clone()));
    let t = token.clone();
    let server =
        tokio::spawn(paprl_core::server::serve(router.add_service(svc), listener, health, SERVICE, async move {
            t.cancelled().await
        }));
    let t = token.clone();
    let signal = tokio::spawn(async move {
        shutdown.await;
        t.cancel();
    });

    let outcome = serve_membership(&args, &advertise, &handle, &token, registry.as_deref()).await;
    token.cancel();
    signal.abort();
    server.await.map_err(|e| AgentError::Process(format!("the agent's server task failed: {e}")))??;
    if let Err(e) = handle.lock().checkpoint() {
        tracing::error!(error = %e, "final checkpoint failed");
    }
    // Leaving: offer the class what this object learned (same rules as the periodic publish).
    let last = handle.lock().final_publication();
    if let (Some(r), Some(p)) = (&registry, last) {
        match tokio::time::timeout(crate::registry_client::REGISTRY_TIMEOUT * 2, r.publish(args.class, &p)).await {
            Ok(Ok(v)) => tracing::info!(versions = ?v, "published class models on leaving"),
            Ok(Err(e)) => tracing::warn!(error = %e, "publishing on leaving failed"),
            Err(_) => tracing::warn!("publishing on leaving timed out"),
        }
    }
    outcome
}

async fn serve_membership(
    args: &AgentArgs,
    advertise: &str,
    handle: &Arc<AgentHandle>,
    token: &CancellationToken,
    registry: Option<&crate::registry_client::Registry>,
) -> Result<(), AgentError> {
    let mut removed = handle.removed();
    loop {
        let id = join_with_backoff(args, advertise, token).await?;
        handle.lock().set_object_id(id);
        if let Some(r) = registry {
            r.object_id.store(id, std::sync::atomic::Ordering::Relaxed);
        }
        tracing::info!(object_id = id, class = %args.class, method = args.method.as_str(), env = %args.env, %advertise, "joined");
        loop {
            tokio::select! {
                _ = token.cancelled() => {
                    leave(&args.env, id).await;
                    return Ok(());
                }
                changed = removed.changed() => {
                    if changed.is_err() {
                        return Ok(());
                    }
                    let notice = removed.borrow_and_update().clone();
                    if let Some((rid, reason)) = notice
                        && rid == id
                    {
                        tracing::info!(object_id = id, %reason, "the environment removed this object");
                        break;
                    }
                }
            }
        }
        if !args.rejoin {
            return Ok(());
        }
        tracing::info!("rejoining (--rejoin)");
    }
}

/// The whole `paprl-agent` process.
pub async fn main_with(args: AgentArgs) -> Result<(), AgentError> {
    let (listener, local) = args.server.start().await?;
    tracing::info!(listen = %local, config = ?args, "paprl-agent serving");
    run(listener, args, paprl_core::server::shutdown_signal()).await
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_resolved_configuration_never_shows_the_token() {
        let args =
            AgentArgs::try_parse_from(["paprl-agent", "--class", "arc-wall", "--token", "s3cr3t-t0ken"]).unwrap();
        let logged = format!("{args:?}");
        assert!(!logged.contains("s3cr3t-t0ken"), "{logged}");
        assert!(logged.contains("<redacted>"));
        assert_eq!(args.token.unwrap().expose(), "s3cr3t-t0ken");
        assert_eq!(args.server.listen(), DEFAULT_LISTEN, "the agent's own default listen address");
    }

    #[test]
    fn advertise_expands_the_host_name_and_the_bound_port() {
        assert_eq!(expand_advertise("agent-3:{port}", 50060), "agent-3:50060");
        let h = expand_advertise("{hostname}:{port}", 7);
        assert!(h.ends_with(":7") && !h.contains('{') && h.len() > 2, "{h}");
        assert_eq!(expand_advertise("10.0.0.5:9000", 1), "10.0.0.5:9000");
    }
}
