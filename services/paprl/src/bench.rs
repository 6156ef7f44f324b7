//! `paprl bench …`: benchmarks, not tests — physics episodes and steps per second on one core
//! per scene, a PaP agent's Decide latency in-process and over gRPC and its training speed, each
//! dense layer of a decision with every kernel this CPU runs, and one experiment run over the
//! two transports, and the best-constant grid scored two ways. Parses the flags, calls `paprl_lab::bench` and prints what it writes.

use clap::Subcommand;
use paprl_lab::bench::{AgentBench, ConstantBench, ExperimentBench, LayersBench, ObjectsBench, PhysicsBench};

#[derive(Subcommand, Debug)]
pub enum BenchCmd {
    /// Episodes/s and steps/s of the rapier2d platform on one core.
    Physics(PhysicsBench),
    /// Decide latency (in-process and over loopback gRPC) and training updates/s of a PaP agent.
    Agent(AgentBench),
    /// Each dense layer of a PaP decision alone, with every kernel this CPU runs: where Decide's
    /// arithmetic time goes.
    Layers(LayersBench),
    /// Physics steps/s of worlds of N objects (`crowd-N`), and each N's ratio to the first.
    Objects(ObjectsBench),
    /// Episodes/s of one experiment run in one process and over processes (the two transports),
    /// the agent processes placed by the scheduler and pinned to CPUs.
    Experiment(ExperimentBench),
    /// The best-constant search's grid scored trial by trial and from shared prefixes, side by
    /// side (checked equal): what the references' search saves by not re-simulating prefixes.
    Constant(ConstantBench),
}

pub async fn run(cmd: BenchCmd) -> anyhow::Result<()> {
    // Each benchmark writes its table as it goes, to stdout.
    let stdout = || std::io::stdout().lock();
    match cmd {
        BenchCmd::Physics(b) => {
            tokio::task::spawn_blocking(move || paprl_lab::bench::physics(&b, &mut stdout())).await??
        }
        BenchCmd::Agent(b) => paprl_lab::bench::agent(&b, &mut std::io::stdout()).await?,
        BenchCmd::Layers(b) => {
            tokio::task::spawn_blocking(move || paprl_lab::bench::layers(&b, &mut stdout())).await??
        }
        BenchCmd::Objects(b) => {
            tokio::task::spawn_blocking(move || paprl_lab::bench::objects(&b, &mut stdout())).await??
        }
        BenchCmd::Experiment(b) => paprl_lab::bench::transports(&b, &mut std::io::stdout()).await?,
        BenchCmd::Constant(b) => {
            tokio::task::spawn_blocking(move || paprl_lab::bench::constant(&b, &mut stdout())).await??
        }
    }
    Ok(())
}
