//! `paprl learn`: a whole world in one process — the same episode loop as the server, agents
//! called in-process through `LocalLink` — to measure learning curves quickly: for each seed,
//! the method's agents, uniform-random agents and the oracle on the same episodes.

use std::sync::Arc;
use std::time::Instant;

use clap::Args;
use paprl_agent::Method;
use paprl_agent::agent::{Agent, AgentHandle, LocalLink};
use paprl_agent::learner::{LearnConfig, Learner};
use paprl_agent::policy::{Policy, RandomPolicy};
use paprl_env::physics::Template;
use paprl_env::scene::SceneSpec;
use paprl_env::world::{JoinSpec, World, WorldConfig};

#[derive(Args, Debug, Clone)]
pub struct LearnArgs {
    #[arg(long, default_value = "single-rotating")]
    pub scene: String,
    #[arg(long, value_enum, default_value_t = Method::Pap)]
    pub method: Method,
    #[arg(long, default_value_t = 3000)]
    pub episodes: u64,
    /// World seeds, comma-separated; agent seeds derive from them.
    #[arg(long, default_value = "0,1,2", value_delimiter = ',')]
    pub seeds: Vec<u64>,
    /// Episodes per row of the learning-curve table.
    #[arg(long, default_value_t = 250)]
    pub block: usize,
    /// The final window the summary averages over.
    #[arg(long, default_value_t = 500)]
    pub last: usize,
    /// Oracle search budget per episode (0: no oracle).
    #[arg(long, default_value_t = 300)]
    pub oracle_budget: usize,
    /// Write per-episode rewards (seed, episode, method, random) as CSV here.
    #[arg(long)]
    pub csv: Option<std::path::PathBuf>,
    #[command(flatten)]
    pub learn: LearnConfig,
}

/// Rewards of one run, in episode order.
pub struct Curve {
    pub rewards: Vec<f64>,
    pub baskets: Vec<bool>,
}

impl Curve {
    pub fn mean_last(&self, n: usize) -> f64 {
        let tail = &self.rewards[self.rewards.len().saturating_sub(n)..];
        tail.iter().sum::<f64>() / tail.len().max(1) as f64
    }
    pub fn basket_last(&self, n: usize) -> f64 {
        let tail = &self.baskets[self.baskets.len().saturating_sub(n)..];
        tail.iter().filter(|&&b| b).count() as f64 / tail.len().max(1) as f64
    }
}

/// Joins an agent with `policy` to `world` at `slot`, called in-process through `LocalLink`.
pub fn join_in_process(
    world: &World,
    slot: &paprl_env::scene::SlotSpec,
    method: &str,
    policy: Box<dyn Policy>,
) -> anyhow::Result<Arc<AgentHandle>> {
    let handle = AgentHandle::new(Agent::new(slot.class, policy));
    let j = world.join(JoinSpec {
        class: slot.class,
        position: Some((slot.x, slot.y)),
        method: method.into(),
        link: Arc::new(LocalLink { handle: handle.clone() }),
    })?;
    handle.lock().set_object_id(j.object_id);
    Ok(handle)
}

/// Runs `episodes` episodes of `scene` in-process with one agent per slot of `method`.
pub async fn run_curve(
    scene: &SceneSpec,
    method: Method,
    world_seed: u64,
    episodes: u64,
    learn: &LearnConfig,
    progress: &indicatif::ProgressBar,
) -> anyhow::Result<Curve> {
    let world = World::new(scene.clone(), WorldConfig { seed: world_seed, ..WorldConfig::default() });
    for (i, slot) in scene.slots.iter().enumerate() {
        let agent_seed = paprl_core::seed::derive(world_seed, paprl_core::seed::stream::AGENT_INIT, i as u64);
        let policy: Box<dyn Policy> = match method {
            Method::Pap | Method::Dqn => Box::new(
                Learner::new(slot.class, method == Method::Dqn, agent_seed, learn.clone())
                    .map_err(|e| anyhow::anyhow!(e))?,
            ),
            Method::Random => Box::new(RandomPolicy::new(slot.class, agent_seed)),
            Method::Fixed => Box::new(paprl_agent::policy::FixedPolicy::new(slot.default_action())),
        };
        join_in_process(&world, slot, method.as_str(), policy)?;
    }
    let mut runner = world.runner().await;
    let mut curve =
        Curve { rewards: Vec::with_capacity(episodes as usize), baskets: Vec::with_capacity(episodes as usize) };
    for _ in 0..episodes {
        let r = world.run_episode(&mut runner).await;
        curve.rewards.push(r.reward);
        curve.baskets.push(r.in_basket);
        progress.inc(1);
    }
    Ok(curve)
}

pub async fn run(a: LearnArgs) -> anyhow::Result<()> {
    let scene = SceneSpec::load(&a.scene)?;
    a.learn.validate().map_err(|e| anyhow::anyhow!(e))?;
    let total = a.episodes * a.seeds.len() as u64 * 2;
    let bar = indicatif::ProgressBar::new(total);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} episodes  {per_sec}  eta {eta}  {msg}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let t0 = Instant::now();
    let mut rows = Vec::new();
    let mut csv = String::from("seed,episode,method_reward,random_reward\n");
    for &seed in &a.seeds {
        bar.set_message(format!("seed {seed} {}", a.method.as_str()));
        let learned = run_curve(&scene, a.method, seed, a.episodes, &a.learn, &bar).await?;
        bar.set_message(format!("seed {seed} random"));
        let random = run_curve(&scene, Method::Random, seed, a.episodes, &a.learn, &bar).await?;
        let oracle = if a.oracle_budget > 0 {
            bar.set_message(format!("seed {seed} oracle"));
            let t = Template::new(&scene, &(0..scene.slots.len()).collect::<Vec<_>>());
            let (s, e, b) = (seed, a.episodes, a.oracle_budget);
            // The oracle on the final window's episodes only: it is the bound there.
            let first = e.saturating_sub(a.last as u64);
            Some(
                tokio::task::spawn_blocking(move || paprl_env::oracle::evaluate_range(&t, s, first..e, b, 2, &|| {}))
                    .await?,
            )
        } else {
            None
        };
        for (e, (m, r)) in learned.rewards.iter().zip(&random.rewards).enumerate() {
            csv.push_str(&format!("{seed},{e},{m},{r}\n"));
        }
        rows.push((seed, learned, random, oracle));
    }
    bar.finish_and_clear();
    let secs = t0.elapsed().as_secs_f64();
    println!(
        "scene {}  method {}  {} episodes  seeds {:?}  ({secs:.0} s)\n",
        scene.name,
        a.method.as_str(),
        a.episodes,
        a.seeds
    );
    println!("{:>12}  {:>14}  {:>14}", "episodes", format!("{} mean", a.method.as_str()), "random mean");
    let n = a.episodes as usize;
    for start in (0..n).step_by(a.block.max(1)) {
        let end = (start + a.block).min(n);
        let avg = |f: &dyn Fn(&(u64, Curve, Curve, Option<paprl_env::oracle::Report>)) -> &Curve| {
            rows.iter().map(|r| f(r).rewards[start..end].iter().sum::<f64>() / (end - start) as f64).sum::<f64>()
                / rows.len() as f64
        };
        println!("{:>12}  {:>14.3}  {:>14.3}", format!("{start}-{}", end - 1), avg(&|r| &r.1), avg(&|r| &r.2));
    }
    println!("\nlast {} episodes:", a.last);
    println!(
        "{:>6}  {:>12} {:>9}  {:>12} {:>9}  {:>12} {:>9}",
        "seed", "method mean", "basket", "random mean", "basket", "oracle mean", "basket"
    );
    let mut sums = [0.0; 3];
    for (seed, m, r, o) in &rows {
        let (om, ob) = o.as_ref().map_or((f64::NAN, f64::NAN), |o| (o.oracle_mean(), o.oracle_rate()));
        // (NaN prints as "NaN": the oracle was not run, --oracle-budget 0.)
        println!(
            "{seed:>6}  {:>12.3} {:>8.1}%  {:>12.3} {:>8.1}%  {:>12.3} {:>8.1}%",
            m.mean_last(a.last),
            100.0 * m.basket_last(a.last),
            r.mean_last(a.last),
            100.0 * r.basket_last(a.last),
            om,
            100.0 * ob
        );
        sums[0] += m.mean_last(a.last);
        sums[1] += r.mean_last(a.last);
        sums[2] += om;
    }
    let k = rows.len() as f64;
    println!("{:>6}  {:>12.3} {:>9}  {:>12.3} {:>9}  {:>12.3}", "mean", sums[0] / k, "", sums[1] / k, "", sums[2] / k);
    if let Some(p) = &a.csv {
        std::fs::write(p, csv)?;
    }
    Ok(())
}
