//! `paprl learn`: learning curves in one process (`paprl_lab::harness`) — for each seed, the
//! method's agents, uniform-random agents and the oracle on the same episodes — printed as a
//! table per block and a summary of the final window.

use std::time::Instant;

use clap::Args;
use paprl_agent::{LearnConfig, Method};
use paprl_env::oracle::Report;
use paprl_env::scene::SceneSpec;
use paprl_env::template::Template;
use paprl_lab::harness::{Curve, run_curve};

use crate::progress;

#[derive(Args, Debug, Clone)]
pub struct LearnArgs {
    /// Built-in scene name or TOML file.
    #[arg(long, default_value = "single-rotating")]
    pub scene: String,
    #[arg(long, value_enum, default_value_t = Method::Pap)]
    pub method: Method,
    /// Episodes per run.
    #[arg(long, default_value_t = 3000, value_parser = clap::value_parser!(u64).range(1..))]
    pub episodes: u64,
    /// World seeds, comma-separated; agent seeds derive from them.
    #[arg(long, default_value = "0,1,2", value_delimiter = ',')]
    pub seeds: Vec<u64>,
    /// Episodes per row of the learning-curve table.
    #[arg(long, default_value_t = 250, value_parser = clap::value_parser!(u64).range(1..))]
    pub block: u64,
    /// The final window the summary averages over.
    #[arg(long, default_value_t = 500, value_parser = clap::value_parser!(u64).range(1..))]
    pub last: u64,
    /// Oracle search budget per episode (0: no oracle).
    #[arg(long, default_value_t = 300)]
    pub oracle_budget: usize,
    /// Write per-episode rewards (seed, episode, method, random) as CSV here.
    #[arg(long)]
    pub csv: Option<std::path::PathBuf>,
    #[command(flatten)]
    pub learn: LearnConfig,
}

struct Row {
    seed: u64,
    learned: Curve,
    random: Curve,
    oracle: Option<Report>,
}

pub async fn run(a: LearnArgs) -> anyhow::Result<()> {
    let scene = SceneSpec::load(&a.scene)?;
    a.learn.validate()?;
    let bar = progress::bar(a.episodes * a.seeds.len() as u64 * 2, "episodes");
    let t0 = Instant::now();
    let mut rows = Vec::new();
    for &seed in &a.seeds {
        bar.set_message(format!("seed {seed} {}", a.method));
        let learned = run_curve(&scene, a.method, seed, a.episodes, &a.learn, |_| bar.inc(1)).await?;
        bar.set_message(format!("seed {seed} random"));
        let random = run_curve(&scene, Method::Random, seed, a.episodes, &a.learn, |_| bar.inc(1)).await?;
        let oracle = if a.oracle_budget > 0 {
            bar.set_message(format!("seed {seed} oracle"));
            let t = Template::new(&scene, &(0..scene.slots.len()).collect::<Vec<_>>());
            let (e, b) = (a.episodes, a.oracle_budget);
            // The oracle on the final window's episodes only: it is the bound there.
            let first = e.saturating_sub(a.last);
            Some(
                tokio::task::spawn_blocking(move || {
                    paprl_env::oracle::evaluate_range(&t, seed, first..e, b, 2, &|| {})
                })
                .await?,
            )
        } else {
            None
        };
        rows.push(Row { seed, learned, random, oracle });
    }
    bar.finish_and_clear();
    let secs = t0.elapsed().as_secs_f64();
    println!(
        "scene {}  method {}  {} episodes  seeds {:?}  ({secs:.0} s)\n",
        scene.name, a.method, a.episodes, a.seeds
    );
    println!("{:>12}  {:>14}  {:>14}", "episodes", format!("{} mean", a.method), "random mean");
    let (n, block, last) = (a.episodes as usize, a.block as usize, a.last as usize);
    let k = rows.len() as f64;
    for start in (0..n).step_by(block) {
        let end = (start + block).min(n);
        let m = rows.iter().map(|r| r.learned.mean_of(start, end)).sum::<f64>() / k;
        let r = rows.iter().map(|r| r.random.mean_of(start, end)).sum::<f64>() / k;
        println!("{:>12}  {m:>14.3}  {r:>14.3}", format!("{start}-{}", end - 1));
    }
    println!("\nlast {last} episodes:");
    println!(
        "{:>6}  {:>12} {:>9}  {:>12} {:>9}  {:>12} {:>9}",
        "seed", "method mean", "basket", "random mean", "basket", "oracle mean", "basket"
    );
    let mut sums = [0.0; 3];
    for r in &rows {
        let (om, ob) = r.oracle.as_ref().map_or((f64::NAN, f64::NAN), |o| (o.oracle_mean(), o.oracle_rate()));
        // (NaN prints as "NaN": the oracle was not run, --oracle-budget 0.)
        println!(
            "{:>6}  {:>12.3} {:>8.1}%  {:>12.3} {:>8.1}%  {:>12.3} {:>8.1}%",
            r.seed,
            r.learned.mean_last(last),
            100.0 * r.learned.basket_last(last),
            r.random.mean_last(last),
            100.0 * r.random.basket_last(last),
            om,
            100.0 * ob
        );
        sums[0] += r.learned.mean_last(last);
        sums[1] += r.random.mean_last(last);
        sums[2] += om;
    }
    println!("{:>6}  {:>12.3} {:>9}  {:>12.3} {:>9}  {:>12.3}", "mean", sums[0] / k, "", sums[1] / k, "", sums[2] / k);
    if let Some(p) = &a.csv {
        let mut csv = String::from("seed,episode,method_reward,random_reward\n");
        for r in &rows {
            for (e, (m, x)) in r.learned.rewards.iter().zip(&r.random.rewards).enumerate() {
                csv.push_str(&format!("{},{e},{m},{x}\n", r.seed));
            }
        }
        std::fs::write(p, csv).map_err(|e| anyhow::anyhow!("writing {}: {e}", p.display()))?;
    }
    Ok(())
}
