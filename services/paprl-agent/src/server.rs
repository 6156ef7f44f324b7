//! The agent process: serving `ObjectAgent` (with health and reflection) for as long as the
//! object is a member, and shutting down on SIGTERM / ctrl-c. Its flags are `args.rs`, its
//! membership of the environment (join, heartbeats, leave, rejoin) `membership.rs`, the
//! delivery of its publications to the registry `publish.rs`.

use std::future::Future;
use std::sync::Arc;

use paprl_proto::v1::object_agent_server::ObjectAgentServer;
use tokio::net::TcpListener;
use tokio_util::sync::CancellationToken;

use crate::agent::{Agent, AgentHandle};
use crate::error::AgentError;
use crate::service::{AgentService, SecretSlot};

pub use crate::args::{AgentArgs, DEFAULT_LISTEN, Floats};
use crate::membership::serve_membership;
use crate::publish::deliver_publications;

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
    let dialer = args.server.tls.dialer().map_err(|e| AgentError::Config(e.to_string()))?;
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
    let t = token.clone();
    let service = AgentService::new(handle.clone(), advertise.clone(), secret_slot.clone());
    let server =
        tokio::spawn(serve_agent(listener, service, args.server.tls.clone(), async move { t.cancelled().await }));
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

/// Serves `service` as `paprl.v1.ObjectAgent` on `listener`, with the standard health and
/// reflection services (TLS when `tls` says so), until `shutdown`. The agent process serves
/// through this, and so does `paprl bench agent`, so that the benchmark times the real server.
pub async fn serve_agent(
    listener: TcpListener,
    service: AgentService,
    tls: paprl_core::tls::TlsFlags,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<(), AgentError> {
    const SERVICE: &str = "paprl.v1.ObjectAgent";
    let (router, health) =
        paprl_core::server::router_with_tls(SERVICE, &tls).await.map_err(|e| AgentError::Process(e.to_string()))?;
    let svc = ObjectAgentServer::new(service);
    paprl_core::server::serve(router.add_service(svc), listener, health, SERVICE, shutdown).await?;
    Ok(())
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
    use std::time::Duration;

    use clap::Parser;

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
