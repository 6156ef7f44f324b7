//! The agent process: flags, serving `ObjectAgent` (with health and reflection), joining the
//! environment with backoff, leaving on SIGTERM / ctrl-c, and exiting (or rejoining) when the
//! environment removes the object.

use std::future::Future;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use clap::Parser;
use paprl_core::ClassName;
use paprl_core::auth;
use paprl_core::server::Secret;
use paprl_core::server::ServerFlags;
use paprl_proto::v1::environment_client::EnvironmentClient;
use paprl_proto::v1::object_agent_server::ObjectAgentServer;
use paprl_proto::v1::{HeartbeatRequest, JoinRequest, JoinResponse, LeaveRequest, Membership, Vec2};
use tokio::net::TcpListener;
use tokio_util::sync::CancellationToken;
use tonic::transport::Channel;

use crate::agent::{Agent, AgentHandle};
use crate::error::AgentError;
use crate::method::{Method, build_policy};
use crate::policy::Policy;
use crate::service::{AgentService, SecretSlot};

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
    /// Bearer token for joining an environment started with --token.
    #[arg(long, env = "PAPRL_ENV_TOKEN", hide_env_values = true)]
    pub env_token: Option<paprl_core::server::Secret>,
    /// The object secret to join with (16..=128 printable characters). Without it every Join
    /// draws a fresh one, which is what you want; fixing it is for tests and for calling this
    /// agent's ObjectAgent by hand.
    #[arg(long, env = "PAPRL_OBJECT_SECRET", hide_env_values = true)]
    pub object_secret: Option<paprl_core::server::Secret>,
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

/// A lazily connected channel to the environment (no I/O here: the dialer holds the TLS files,
/// read once at start, so a new channel after every failure costs nothing).
fn env_channel(env: &str, dialer: &paprl_core::tls::Dialer) -> Result<Channel, AgentError> {
    Ok(dialer
        .endpoint(env)
        .map_err(|e| AgentError::Config(format!("--env: {e}")))?
        .connect_timeout(Duration::from_secs(2))
        .tcp_nodelay(true)
        .connect_lazy())
}

fn with_token<T>(msg: T, token: Option<&Secret>, secret: Option<&Secret>) -> Result<tonic::Request<T>, tonic::Status> {
    let mut r = tonic::Request::new(msg);
    r.set_timeout(Duration::from_secs(10));
    if let Some(t) = token {
        auth::set_bearer(r.metadata_mut(), t)?;
    }
    if let Some(s) = secret {
        auth::set_object_secret(r.metadata_mut(), s)?;
    }
    Ok(r)
}

async fn join_once(
    args: &AgentArgs,
    env: &Channel,
    advertise: &str,
    secret: &Secret,
) -> Result<JoinResponse, tonic::Status> {
    let req = JoinRequest {
        class_name: args.class.as_str().into(),
        position: args.at.map(|(x, y)| Vec2 { x, y }),
        endpoint: advertise.to_string(),
        schema: Some(paprl_core::features::schema()),
        method: args.method.as_str().into(),
        object_secret: secret.expose().to_string(),
    };
    let mut client = EnvironmentClient::new(env.clone());
    let call = client.join(with_token(req, args.env_token.as_ref(), None)?);
    // The deadline is enforced here: `grpc-timeout` only asks the server to keep it, and a call
    // queued on a connection that died mid-restart would otherwise wait forever.
    match tokio::time::timeout(JOIN_DEADLINE, call).await {
        Ok(r) => Ok(r?.into_inner()),
        Err(_) => Err(tonic::Status::deadline_exceeded(format!("no answer to Join within {JOIN_DEADLINE:?}"))),
    }
}

/// How long one `Join` may take, the environment's health check of this agent included.
const JOIN_DEADLINE: Duration = Duration::from_secs(10);

/// Joins with exponential backoff while the environment is unreachable; a refusal is final.
/// After a failed attempt the channel is replaced by a fresh one, so that no attempt inherits a
/// connection that broke while the environment restarted.
async fn join_with_backoff(
    args: &AgentArgs,
    env: &mut Channel,
    dialer: &paprl_core::tls::Dialer,
    advertise: &str,
    secret: &Secret,
    token: &CancellationToken,
) -> Result<JoinResponse, AgentError> {
    let fail = |m: String| Err(AgentError::Process(m));
    let started = std::time::Instant::now();
    let mut delay = Duration::from_millis(100);
    loop {
        match join_once(args, env, advertise, secret).await {
            Ok(joined) => return Ok(joined),
            // Transport failures, not the environment's answer (it never answers these itself).
            Err(s)
                if matches!(
                    s.code(),
                    tonic::Code::Unavailable
                        | tonic::Code::DeadlineExceeded
                        | tonic::Code::Unknown
                        | tonic::Code::Cancelled
                ) =>
            {
                tracing::info!(env = %args.env, error = %format!("{}: {}", s.code(), s.message()), retry_in = ?delay, "environment not reachable yet");
                *env = env_channel(&args.env, dialer)?;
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

async fn leave(args: &AgentArgs, env: &Channel, object_id: u64, secret: &Secret) {
    let attempt = async {
        let r = with_token(LeaveRequest { object_id }, args.env_token.as_ref(), Some(secret)).ok()?;
        EnvironmentClient::new(env.clone()).leave(r).await.ok()
    };
    match tokio::time::timeout(Duration::from_secs(2), attempt).await {
        Ok(Some(_)) => tracing::info!(object_id, "left the environment"),
        _ => tracing::warn!(object_id, "could not tell the environment this object leaves"),
    }
}

/// Why an object stopped being a member.
enum Gone {
    /// This environment removed it (the reason is the environment's).
    Removed(String),
    /// The environment no longer knows it: it restarted.
    Restarted(String),
}

/// One heartbeat: `Ok(None)` while a member, `Ok(Some(..))` once not, `Err` when the
/// environment did not answer.
async fn heartbeat(env: &Channel, joined: &JoinResponse, secret: &Secret) -> Result<Option<Gone>, tonic::Status> {
    let req = HeartbeatRequest { object_id: joined.object_id, env_instance: joined.env_instance.clone() };
    let mut r = with_token(req, None, Some(secret))?;
    let deadline = Duration::from_millis(u64::from(joined.lease_ms).clamp(200, 2000));
    r.set_timeout(deadline);
    let mut client = EnvironmentClient::new(env.clone());
    let answer = tokio::time::timeout(deadline, client.heartbeat(r))
        .await
        .unwrap_or_else(|_| Err(tonic::Status::deadline_exceeded("heartbeat not answered in time")));
    let resp = match answer {
        Ok(r) => r.into_inner(),
        // The environment holds another secret for this id: it is not our membership any more.
        Err(s) if s.code() == tonic::Code::Unauthenticated => {
            return Ok(Some(Gone::Restarted(s.message().to_string())));
        }
        Err(s) => return Err(s),
    };
    Ok(match resp.membership() {
        Membership::Active | Membership::Unspecified => None,
        Membership::Removed => Some(Gone::Removed(resp.reason)),
        Membership::Unknown => Some(Gone::Restarted(resp.reason)),
    })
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
    let agent = build_agent(&args)?;
    run_with(listener, args, agent, shutdown).await
}

/// The agent `args` describe: its policy built (`--action` checked, a `--class-model` file
/// read) and, with `--state-dir`, resumed from the checkpoint there — everything that can
/// refuse the flags' values, so that [`main_with`] does it before binding a port.
fn build_agent(args: &AgentArgs) -> Result<Agent, AgentError> {
    let agent = Agent::new(args.class, args.policy()?);
    match &args.state_dir {
        Some(dir) => agent.with_state_dir(dir.clone(), args.checkpoint_every),
        None => Ok(agent),
    }
}

/// [`run`] with the agent already built from `args` ([`build_agent`]).
async fn run_with(
    listener: TcpListener,
    args: AgentArgs,
    agent: Agent,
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
    let handle = AgentHandle::new(agent);
    let token = CancellationToken::new();
    let secret_slot = SecretSlot::default();
    let dialer = args.server.tls.dialer().map_err(AgentError::Config)?;
    let registry = args.registry.as_ref().map(|addr| {
        Arc::new(crate::registry_client::Registry {
            addr: addr.clone(),
            token: args.token.clone(),
            dialer: dialer.clone(),
            object_id: std::sync::atomic::AtomicU64::new(0),
        })
    });
    if let Some(r) = &registry {
        crate::registry_client::inherit(r.clone(), handle.clone(), args.class, token.clone()).await;
        let (tx, rx) = tokio::sync::mpsc::unbounded_channel();
        handle.lock().publish_to(tx, args.publish_after, args.publish_every);
        let (class, t) = (args.class, token.clone());
        let publisher_handle = handle.clone();
        tokio::spawn(deliver_publications(r.clone(), class, rx, publisher_handle, t));
    }
    const SERVICE: &str = "paprl.v1.ObjectAgent";
    let (router, health) =
        paprl_core::server::router_with_tls(SERVICE, &args.server.tls).await.map_err(AgentError::Process)?;
    let svc = ObjectAgentServer::new(AgentService::new(handle.clone(), advertise.clone(), secret_slot.clone()));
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

    let outcome =
        serve_membership(&args, &dialer, &advertise, &handle, &token, registry.as_deref(), &secret_slot).await;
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
    dialer: &paprl_core::tls::Dialer,
    advertise: &str,
    handle: &Arc<AgentHandle>,
    token: &CancellationToken,
    registry: Option<&crate::registry_client::Registry>,
    secret_slot: &SecretSlot,
) -> Result<(), AgentError> {
    let mut env = env_channel(&args.env, dialer)?;
    let mut removed = handle.removed();
    loop {
        // The secret is in place before Join is sent: the environment may call Decide as soon as
        // it has admitted the object, before its answer reaches this task.
        let secret = args.object_secret.clone().unwrap_or_else(auth::new_secret);
        secret_slot.set(Some(secret.clone()));
        let joined = join_with_backoff(args, &mut env, dialer, advertise, &secret, token).await?;
        let id = joined.object_id;
        handle.lock().set_object_id(id);
        if let Some(r) = registry {
            r.object_id.store(id, std::sync::atomic::Ordering::Relaxed);
        }
        tracing::info!(object_id = id, class = %args.class, method = args.method.as_str(), env = %args.env, %advertise, lease_ms = joined.lease_ms, "joined");
        // Three heartbeats per lease: one lost or late beat never lapses it.
        let beats = joined.lease_ms > 0;
        let mut beat = tokio::time::interval(Duration::from_millis((u64::from(joined.lease_ms) / 3).max(20)));
        beat.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let mut unreachable_since: Option<std::time::Instant> = None;
        let gone = loop {
            tokio::select! {
                _ = token.cancelled() => {
                    leave(args, &env, id, &secret).await;
                    return Ok(());
                }
                changed = removed.changed() => {
                    if changed.is_err() {
                        return Ok(());
                    }
                    let notice = removed.borrow_and_update().clone();
                    if let Some(n) = notice
                        && n.object_id == id
                    {
                        break if n.environment_stopping { Gone::Restarted(n.reason) } else { Gone::Removed(n.reason) };
                    }
                }
                _ = beat.tick(), if beats => match heartbeat(&env, &joined, &secret).await {
                    Ok(None) => {
                        if let Some(t) = unreachable_since.take() {
                            tracing::info!(object_id = id, after = ?t.elapsed(), "the environment answers heartbeats again");
                        }
                    }
                    Ok(Some(g)) => break g,
                    Err(s) => {
                        if unreachable_since.is_none() {
                            tracing::warn!(object_id = id, error = %format!("{}: {}", s.code(), s.message()), "heartbeat not answered; retrying (the object rejoins if the environment restarted)");
                            unreachable_since = Some(std::time::Instant::now());
                        }
                        // The next beat goes out on a fresh connection, not one that may have died.
                        env = env_channel(&args.env, dialer)?;
                    }
                },
            }
        };
        // Nothing the old membership's environment sends is this object's any more.
        secret_slot.set(None);
        // Nor is its connection: one that broke while the environment stopped can leave a call
        // queued on it forever (tonic's channel does not always notice; hyperium/tonic#1254).
        env = env_channel(&args.env, dialer)?;
        match gone {
            Gone::Removed(reason) => {
                tracing::info!(object_id = id, %reason, "the environment removed this object");
                if !args.rejoin {
                    return Ok(());
                }
                tracing::info!("rejoining (--rejoin)");
            }
            Gone::Restarted(reason) => {
                tracing::info!(object_id = id, %reason, "the environment no longer knows this object; joining again");
            }
        }
    }
}

/// First pause before retrying a publication the registry did not take, and the longest.
const PUBLISH_RETRY_FIRST: Duration = Duration::from_millis(250);
const PUBLISH_RETRY_MAX: Duration = Duration::from_secs(5);

/// Hands the agent's publications to the registry. While the registry is unreachable the one
/// owed publication is kept and retried with backoff, and a newer one replaces it (latest wins:
/// it holds the newer models, so the queue is bounded at one); a refusal (bad upload, wrong
/// token) is logged and dropped, since sending it again would be refused again.
async fn deliver_publications(
    registry: Arc<crate::registry_client::Registry>,
    class: ClassName,
    mut rx: tokio::sync::mpsc::UnboundedReceiver<crate::policy::Publication>,
    handle: Arc<AgentHandle>,
    token: CancellationToken,
) {
    let mut owed: Option<crate::policy::Publication> = None;
    let mut delay = PUBLISH_RETRY_FIRST;
    let mut failing_since: Option<std::time::Instant> = None;
    loop {
        if owed.is_none() {
            owed = tokio::select! {
                _ = token.cancelled() => return,
                p = rx.recv() => match p { Some(p) => Some(p), None => return },
            };
        }
        while let Ok(newer) = rx.try_recv() {
            handle.lock().publication_answered();
            owed = Some(newer);
        }
        let Some(p) = owed.as_ref() else { continue };
        match registry.publish(class, p).await {
            Ok(v) => {
                match failing_since.take() {
                    Some(t) => {
                        tracing::info!(versions = ?v, trust_factor = p.trust_factor, episodes = p.episodes, after = ?t.elapsed(), "the registry is back: delivered the owed publication")
                    }
                    None => {
                        tracing::info!(versions = ?v, trust_factor = p.trust_factor, episodes = p.episodes, "published class models")
                    }
                }
                owed = None;
                delay = PUBLISH_RETRY_FIRST;
                handle.lock().publication_answered();
            }
            Err(AgentError::Registry(e)) => {
                if failing_since.is_none() {
                    tracing::warn!(error = %e, "registry unreachable: keeping the publication, retrying with backoff (a newer one replaces it)");
                    failing_since = Some(std::time::Instant::now());
                }
                tokio::select! {
                    _ = token.cancelled() => return,
                    _ = tokio::time::sleep(delay) => {}
                }
                delay = (delay * 2).min(PUBLISH_RETRY_MAX);
            }
            Err(e) => {
                tracing::warn!(error = %e, "the registry refused the publication; dropping it");
                owed = None;
                handle.lock().publication_answered();
            }
        }
    }
}

/// The whole `paprl-agent` process.
pub async fn main_with(args: AgentArgs) -> Result<(), AgentError> {
    // Every flag value before a port is bound or "serving" logged: the learning flags whatever
    // the method (a value that can never be valid is a mistake even where `random` or `fixed`
    // does not read it), and the agent built — `--action` checked, a `--class-model` file read,
    // a `--state-dir` checkpoint restored.
    args.learn.validate()?;
    let agent = build_agent(&args)?;
    let (listener, local) = args.server.start().await?;
    tracing::info!(listen = %local, config = ?args, "paprl-agent serving");
    run_with(listener, args, agent, paprl_core::server::shutdown_signal()).await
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

    /// A bad flag value ends the process before it binds or serves, whatever the method: no
    /// port file is written. The environment address is one nothing listens on: an agent that
    /// went on instead of refusing would keep trying to join it until the timeout below.
    #[tokio::test]
    async fn a_bad_flag_is_refused_before_serving_whatever_the_method() {
        let cases: [(&[&str], &str); 6] = [
            (&["--method", "pap", "--weight-decay", "nan"], "--weight-decay"),
            (&["--method", "random", "--weight-decay", "nan"], "--weight-decay"),
            (&["--method", "fixed", "--hidden", "0"], "--hidden"),
            (&["--method", "random", "--epsilon-end", "2"], "--epsilon-end"),
            (&["--method", "fixed", "--action", "0.5,0.5,99"], "--action"),
            (&["--method", "pap", "--class-model", "/nonexistent/c.safetensors"], "--class-model"),
        ];
        let dir = tempfile::tempdir().unwrap();
        let port_file = dir.path().join("port");
        let port_file = port_file.to_str().unwrap();
        for (flags, named) in cases {
            let argv = ["paprl-agent", "--class", "arc-wall", "--env", "127.0.0.1:9", "--port-file", port_file]
                .into_iter()
                .chain(flags.iter().copied());
            let args = AgentArgs::try_parse_from(argv).unwrap();
            let r = tokio::time::timeout(Duration::from_secs(30), main_with(args)).await;
            let e = r.unwrap_or_else(|_| panic!("{flags:?}: the agent went on instead of refusing")).unwrap_err();
            assert!(e.to_string().contains(named), "{flags:?}: {e}");
            assert!(!dir.path().join("port").exists(), "{flags:?}: refused only after binding a port");
        }
    }

    /// A `--state-dir` checkpoint this agent cannot resume from (another class's) ends the
    /// process before it binds, naming the file, and is left as it was.
    #[tokio::test]
    async fn a_checkpoint_of_another_agent_is_refused_before_serving() {
        let dir = tempfile::tempdir().unwrap();
        let state = dir.path().join("state");
        let other =
            AgentArgs::try_parse_from(["paprl-agent", "--class", "rotating-wall", "--method", "random"]).unwrap();
        let written = build_agent(&other).unwrap().with_state_dir(state.clone(), 1).unwrap();
        written.checkpoint().unwrap();
        drop(written);
        let checkpoint = Agent::checkpoint_path(&state);
        let before = std::fs::read(&checkpoint).unwrap();
        let port_file = dir.path().join("port");
        let args = AgentArgs::try_parse_from([
            "paprl-agent",
            "--class",
            "arc-wall",
            "--method",
            "random",
            "--env",
            "127.0.0.1:9",
            "--port-file",
            port_file.to_str().unwrap(),
            "--state-dir",
            state.to_str().unwrap(),
        ])
        .unwrap();
        let r = tokio::time::timeout(Duration::from_secs(30), main_with(args)).await;
        let e = r.expect("the agent went on instead of refusing the checkpoint").unwrap_err().to_string();
        assert!(e.contains("agent.safetensors") && e.contains("rotating-wall"), "{e}");
        assert!(!port_file.exists(), "refused only after binding a port");
        assert_eq!(std::fs::read(&checkpoint).unwrap(), before, "the refused checkpoint was changed");
    }

    #[test]
    fn advertise_expands_the_host_name_and_the_bound_port() {
        assert_eq!(expand_advertise("agent-3:{port}", 50060), "agent-3:50060");
        let h = expand_advertise("{hostname}:{port}", 7);
        assert!(h.ends_with(":7") && !h.contains('{') && h.len() > 2, "{h}");
        assert_eq!(expand_advertise("10.0.0.5:9000", 1), "10.0.0.5:9000");
    }
}
