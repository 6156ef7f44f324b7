//! The agent process's flags (`AgentArgs`), each also read from a `PAPRL_…` variable, and their
//! value parsers.

use std::path::PathBuf;

use clap::Parser;
use paprl_core::ClassName;
use paprl_core::server::ServerFlags;

use crate::method::{Method, build_policy};
use crate::policy::Policy;

/// `--class` (the CLI's `join` shares it).
pub fn parse_class(s: &str) -> Result<ClassName, String> {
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

/// `--at X,Y` (the CLI's `join` shares it).
pub fn parse_xy(s: &str) -> Result<(f64, f64), String> {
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
