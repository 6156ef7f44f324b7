//! `paprl pretrain`: PaP-offline from the command line — flags in, `paprl_lab::pretrain` does
//! the work, the figures and where the model went are printed.

use clap::Args;
use paprl_core::ClassName;
use paprl_lab::pretrain::{PretrainSpec, pretrain};

use crate::progress;

#[derive(Args, Debug)]
pub struct PretrainArgs {
    /// rotating-wall or arc-wall.
    #[arg(long, value_parser = parse_class)]
    pub class: ClassName,
    /// Wall length or arc radius, metres (default: 5 for walls, 2 for arcs).
    #[arg(long)]
    pub size: Option<f64>,
    /// Simulated episodes (each one ball thrown at the object).
    #[arg(long, default_value_t = 20_000)]
    pub episodes: u64,
    /// Training passes over the interactions.
    #[arg(long, default_value_t = 40)]
    pub epochs: usize,
    /// Hidden width; an agent plugs in only a model of its own width (`--hidden`).
    #[arg(long, default_value_t = paprl_agent::config::DEFAULT_HIDDEN)]
    pub hidden: usize,
    /// The pre-state entries the model sees (comma-separated names, as the agent's
    /// `--state-features`; an agent should plug in a model trained with its own list).
    /// Empty: all nine.
    #[arg(long, value_delimiter = ',')]
    pub state_features: Vec<String>,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[arg(long, default_value_t = std::thread::available_parallelism().map_or(1, |n| n.get()))]
    pub threads: usize,
    /// Publish the model to this registry.
    #[arg(long, env = "PAPRL_REGISTRY")]
    pub registry: Option<String>,
    /// Bearer token of a registry started with --token.
    #[arg(long, env = "PAPRL_TOKEN", hide_env_values = true)]
    pub token: Option<paprl_core::server::Secret>,
    /// Also write the model (safetensors) here.
    #[arg(long)]
    pub out: Option<std::path::PathBuf>,
}

pub fn parse_class(s: &str) -> Result<ClassName, String> {
    s.parse().map_err(|e: paprl_core::CoreError| e.to_string())
}

pub async fn run(a: PretrainArgs) -> anyhow::Result<()> {
    let learn = paprl_agent::config::LearnConfig { state_features: a.state_features.clone(), ..Default::default() };
    let hidden_entries = learn.hidden_state_entries()?;
    let spec = PretrainSpec {
        hidden_entries,
        class: a.class,
        size: a.size,
        episodes: a.episodes,
        epochs: a.epochs,
        hidden: a.hidden,
        seed: a.seed,
        threads: a.threads,
    };
    let bar = progress::bar(a.epochs as u64, "epochs");
    bar.set_message(format!("simulating {} episodes, then training", a.episodes));
    let b = bar.clone();
    let m = tokio::task::spawn_blocking(move || pretrain(&spec, || b.inc(1))).await??;
    bar.finish_and_clear();
    println!(
        "simulated {} episodes on {} threads in {:.1} s: {} interactions ({:.0} interactions/s, {:.0} steps/s)",
        a.episodes,
        a.threads,
        m.simulate_secs,
        m.interactions,
        m.interactions as f64 / m.simulate_secs,
        m.simulated_steps as f64 / m.simulate_secs
    );
    println!(
        "trained {} epochs in {:.1} s; mean squared error in output-std units (1.0 = predicting the mean): train {:.4}, held-out {:.4} on {} interactions",
        a.epochs, m.train_secs, m.report.train_mse, m.report.held_out_mse, m.report.held_out_interactions
    );
    if let Some(p) = &a.out {
        m.write(p)?;
        println!("wrote {}", p.display());
    }
    if let Some(addr) = &a.registry {
        let v = m.publish(addr, a.token.as_ref().map(|t| t.expose())).await?;
        println!("published {} transition model v{v} to {addr}", a.class);
    }
    if a.out.is_none() && a.registry.is_none() {
        println!("(the model was neither written nor published: pass --out FILE and/or --registry ADDR)");
    }
    Ok(())
}
