//! The `paprl` command line: it parses flags, calls the libraries, and prints. `demo` (the whole
//! system as local processes), `oracle`, `bench`, `learn` (learning curves in one process),
//! `pretrain` (PaP-offline), `experiment` (the paper's figures), `probe` (why a scene is or is
//! not learnable), `record` (episodes as an animated SVG), `serve env|agent|registry` (the same `run()` the thin `paprl-env` /
//! `paprl-agent` / `paprl-registry` binaries call, so `paprl` can start every process of a world
//! from itself), and small clients of a running world (`objects`, `watch`, `run`, `join`,
//! `leave`, `describe`, `models`, `health`). The work itself lives in the service crates and
//! `paprl-lab`.

pub mod bench;
pub mod commands;
pub mod demo;
pub mod experiment;
pub mod learn;
pub mod pretrain;
pub mod probe;
pub mod progress;
pub mod record;
pub mod report;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

#[derive(Parser, Debug)]
#[command(name = "paprl", version, about = "Plug and Play, Model-Based RL: a world of object agents over gRPC")]
pub struct Cli {
    #[command(subcommand)]
    pub cmd: Cmd,
}

#[derive(Subcommand, Debug)]
pub enum Cmd {
    /// Start an environment and one agent process per slot on loopback, run episodes, summarise.
    Demo(demo::DemoArgs),
    /// Best reachable reward per episode with the true simulator, next to random actions.
    Oracle(commands::OracleArgs),
    /// The paper's experiments (Figures 3 and 4) as presets: runs, statistics, CSV and plots.
    Experiment(experiment::ExperimentArgs),
    /// The paper's claims, each with its statistic, interval and verdict, from written summaries.
    Claims(experiment::ClaimsArgs),
    /// Learning curves in one process: agents of a method on a scene, several seeds, next to
    /// random actions and the oracle.
    Learn(learn::LearnArgs),
    /// How learnable a preset's world is: the oracle under action noise and a shifted ball
    /// start, and how well each object's models fit held-out interactions.
    Probe(probe::ProbeArgs),
    /// PaP-offline: train a class's transition model in the reward-free simulator and publish it.
    Pretrain(pretrain::PretrainArgs),
    /// Render episodes to an animated SVG (a scene with random/oracle/default actions, or a
    /// running env's viewer), for docs and papers.
    Record(record::RecordArgs),
    /// Benchmarks (not tests).
    Bench {
        #[command(subcommand)]
        what: bench::BenchCmd,
    },
    /// Run a service in this process (what `paprl-env` / `paprl-agent` run).
    Serve {
        #[command(subcommand)]
        what: ServeCmd,
    },
    /// List the objects joined to a running environment.
    Objects(commands::EnvAddr),
    /// Print the episodes a running environment plays, as they finish.
    Watch(commands::WatchArgs),
    /// Ask a running environment to run episodes, with progress and a summary.
    Run(commands::RunArgs),
    /// Start a new agent process that joins a running environment (it keeps running).
    Join(commands::JoinArgs),
    /// Make an object leave a running environment.
    Leave(commands::LeaveArgs),
    /// List a class registry's latest model versions per class and kind.
    Models(commands::ModelsArgs),
    /// Ask a server for its gRPC health (exit 0 only when SERVING): the images' HEALTHCHECK.
    Health(commands::HealthArgs),
    /// Ask an agent to describe itself: class, method, model in use, trust factor, counters.
    Describe(commands::DescribeArgs),
}

#[derive(Subcommand, Debug)]
pub enum ServeCmd {
    Env(paprl_env::EnvArgs),
    Agent(Box<paprl_agent::AgentArgs>),
    Registry(paprl_registry::RegistryArgs),
}

/// The whole `paprl` process; the `paprl` binary and the test harness binary both call it.
pub fn main_entry() -> ExitCode {
    paprl_core::server::single_threaded_math();
    let cli = Cli::parse();
    let rt = match tokio::runtime::Builder::new_multi_thread().enable_all().build() {
        Ok(rt) => rt,
        Err(e) => {
            eprintln!("error: cannot start the async runtime: {e}");
            return ExitCode::FAILURE;
        }
    };
    let r = rt.block_on(async move {
        match cli.cmd {
            Cmd::Serve { what: ServeCmd::Env(a) } => Ok(paprl_env::main_with(a).await?),
            Cmd::Serve { what: ServeCmd::Agent(a) } => Ok(paprl_agent::main_with(*a).await?),
            Cmd::Serve { what: ServeCmd::Registry(a) } => Ok(paprl_registry::main_with(a).await?),
            Cmd::Demo(a) => demo::run(a).await,
            Cmd::Oracle(a) => commands::oracle(a).await,
            Cmd::Learn(a) => learn::run(a).await,
            Cmd::Experiment(a) => experiment::run(a).await,
            Cmd::Claims(a) => experiment::claims(a),
            Cmd::Pretrain(a) => pretrain::run(a).await,
            Cmd::Probe(a) => probe::run(a).await,
            Cmd::Record(a) => record::run(a).await,
            Cmd::Bench { what } => bench::run(what).await,
            Cmd::Objects(a) => commands::objects(a).await,
            Cmd::Watch(a) => commands::watch(a).await,
            Cmd::Run(a) => commands::run_episodes(a).await,
            Cmd::Leave(a) => commands::leave(a).await,
            Cmd::Join(a) => commands::join(a).await,
            Cmd::Describe(a) => commands::describe(a).await,
            Cmd::Health(a) => commands::health(a).await,
            Cmd::Models(a) => commands::models(a).await,
        }
    });
    match r {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
