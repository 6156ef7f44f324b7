//! `paprl probe NAME|all`: how learnable a preset's world is — the oracle under action noise
//! and a shifted ball start, the held-out fit of each object's models and, on one-object
//! presets when asked, a model-free nearest-neighbour policy of the state — printed as tables
//! and written as JSON (`runs/probe/<preset>.json`). The work is `paprl_lab::probe`.

use std::path::PathBuf;

use clap::{Args, ValueEnum};
use paprl_core::ClassName;
use paprl_lab::experiment::{Options, pretrained_models};
use paprl_lab::preset::{BUILTIN, Preset};
use paprl_lab::probe::{NeighbourData, NeighbourOptions, ProbeOptions, ProbeReport, probe_preset, transition_model};

#[derive(Args, Debug)]
pub struct ProbeArgs {
    /// A preset (as `paprl experiment`) or `all`.
    #[arg(default_value = "all")]
    pub name: String,
    /// World seeds 0..N whose final window is probed (default: the preset's, 5).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    pub seeds: Option<u64>,
    /// Uniform action noise, as a fraction of each attribute's range (±).
    #[arg(long, default_value_t = 0.02)]
    pub action_noise: f64,
    /// Shift of the ball's start, metres and metres per second (±, on x, y, vx and vy).
    #[arg(long, default_value_t = 1e-3)]
    pub start_shift: f64,
    /// Noisy and shifted replays per episode.
    #[arg(long, default_value_t = 8, value_parser = clap::value_parser!(u64).range(1..=1000))]
    pub trials: u64,
    /// Random-action episodes behind the model fits.
    #[arg(long, default_value_t = 20_000, value_parser = clap::value_parser!(u64).range(100..))]
    pub fit_episodes: u64,
    /// What to measure (comma-separated): `sensitivity` (the oracle under action noise and a
    /// shifted start), `fits` (held-out model fits), `neighbours` (the nearest-neighbour policy
    /// of the state; one-object presets only), `robust` (the δ-robust oracle beside the
    /// clairvoyant one).
    #[arg(long, value_enum, value_delimiter = ',', default_value = "sensitivity,fits")]
    pub parts: Vec<Part>,
    /// Training episodes (of the first tuning seed) behind the neighbour policy; every grid
    /// action is simulated on each (`--neighbour-data every-action`) or one random action
    /// (`one-action`).
    #[arg(long, default_value_t = 5_000, value_parser = clap::value_parser!(u64).range(1..=1_000_000))]
    pub neighbour_episodes: u64,
    /// Grid points per friction / restitution axis for the neighbour policy (the third attribute
    /// gets 2 × this + 1), as the best constant action's search.
    #[arg(long, default_value_t = 4, value_parser = clap::value_parser!(u64).range(1..=16))]
    pub neighbour_grid: u64,
    /// Pre-state entries the neighbour distance uses (comma-separated, of x, y, vx, vy, omega,
    /// theta, f, e, m); default: all but the mass.
    #[arg(long, value_delimiter = ',', value_parser = state_entry)]
    pub neighbour_features: Vec<usize>,
    /// What each training episode of the neighbour policy holds: `every-action` (every grid
    /// action's outcome, far more than a run observes) or `one-action` (one uniformly random
    /// action's outcome, as much as a run of as many episodes observes; each grid action is then
    /// scored by the nearest (state, action) pairs).
    #[arg(long, value_enum, default_value_t = NeighbourData::EveryAction)]
    pub neighbour_data: NeighbourData,
    /// Half-widths δ of the δ-robust oracle's box of starts, millimetres (and mm/s), comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "0.25,1,4")]
    pub deltas_mm: Vec<f64>,
    /// Starts the δ-robust oracle scores each candidate on (and as many fresh ones it reports).
    #[arg(long, default_value_t = 8, value_parser = clap::value_parser!(u64).range(1..=256))]
    pub robust_starts: u64,
    /// Episodes of the final window the δ-robust oracle searches (its first ones; 0: all).
    #[arg(long, default_value_t = 100)]
    pub robust_episodes: u64,
    /// Output folder.
    #[arg(long, default_value = "runs/probe")]
    pub out: PathBuf,
    #[arg(long, default_value_t = std::thread::available_parallelism().map_or(1, |n| n.get()))]
    pub jobs: usize,
}

/// A pre-state entry by name, as its index.
fn state_entry(name: &str) -> Result<usize, String> {
    use paprl_core::features::{STATE_NAMES, state_index};
    state_index(name).ok_or_else(|| format!("'{name}' is no pre-state entry; one of {}", STATE_NAMES.join(", ")))
}

/// A part of the probe.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Part {
    Sensitivity,
    Fits,
    Neighbours,
    Robust,
}

pub async fn run(a: ProbeArgs) -> anyhow::Result<()> {
    if !(0.0..=0.5).contains(&a.action_noise) {
        anyhow::bail!("--action-noise {} must be in [0, 0.5] (a fraction of each attribute's range)", a.action_noise);
    }
    if !(a.start_shift.is_finite() && a.start_shift >= 0.0) {
        anyhow::bail!("--start-shift {} must be finite and ≥ 0", a.start_shift);
    }
    if let Some(d) = a.deltas_mm.iter().find(|d| !(d.is_finite() && (0.0..=100.0).contains(*d))) {
        anyhow::bail!("--deltas-mm: {d} must be in [0, 100] (millimetres)");
    }
    let list: Vec<Preset> = if a.name == "all" {
        BUILTIN.iter().map(|(n, _)| Preset::builtin(n)).collect::<Result<_, _>>()?
    } else {
        vec![Preset::builtin(&a.name)?]
    };
    std::fs::create_dir_all(&a.out).map_err(|e| anyhow::anyhow!("creating {}: {e}", a.out.display()))?;
    let mut all = String::new();
    for mut preset in list {
        if let Some(s) = a.seeds {
            preset.seeds = s;
        }
        let opts = ProbeOptions {
            action_noise: a.action_noise,
            start_shift: a.start_shift,
            trials: a.trials as usize,
            fit_episodes: a.fit_episodes,
            threads: a.jobs.max(1),
            sensitivity: a.parts.contains(&Part::Sensitivity),
            fits: a.parts.contains(&Part::Fits),
            neighbours: a.parts.contains(&Part::Neighbours).then(|| {
                let mut n = NeighbourOptions {
                    train_episodes: a.neighbour_episodes,
                    grid: a.neighbour_grid as usize,
                    data: a.neighbour_data,
                    ..NeighbourOptions::default()
                };
                // Without the flag, the library's default list.
                if !a.neighbour_features.is_empty() {
                    n.features = a.neighbour_features.clone();
                }
                n
            }),
            robust: a.parts.contains(&Part::Robust).then(|| paprl_lab::probe::RobustOptions {
                deltas: a.deltas_mm.iter().map(|d| d * 1e-3).collect(),
                starts: a.robust_starts as usize,
                episodes: (a.robust_episodes > 0).then_some(a.robust_episodes),
            }),
            ..ProbeOptions::default()
        };
        let exp = Options { jobs: a.jobs.max(1), ..Options::new(a.out.clone()) };
        let parts: Vec<String> = a.parts.iter().map(|p| format!("{p:?}").to_lowercase()).collect();
        eprintln!("probing {} ({} on {} seeds' final window) …", preset.name, parts.join(", "), preset.seeds);
        let p = preset.clone();
        let report = tokio::task::spawn_blocking(move || -> anyhow::Result<ProbeReport> {
            let scene = paprl_env::scene::SceneSpec::load(&p.scene)?;
            // Only the fits score the simulator-trained models; the other parts need none.
            let models = if opts.fits {
                pretrained_models(&scene, &p.learn, &p.pretrain_size, &exp)?.0
            } else {
                Default::default()
            };
            let hidden = p.learn.hidden;
            let lookup = |c: ClassName| models.get(&c).and_then(|t| transition_model(t, hidden).ok());
            let slots = paprl_lab::experiment::final_slots(&p, scene.slots.len());
            let only = (slots.len() == 1).then(|| scene.slots.get(slots[0])).flatten();
            let bar = opts.neighbours.as_ref().zip(only).map(|(n, slot)| {
                let per_episode = match n.data {
                    NeighbourData::EveryAction => paprl_lab::probe::action_grid(slot.class, n.grid).len() as u64,
                    NeighbourData::OneAction => 1,
                };
                let total = n.train_episodes * per_episode + p.seeds * p.last.min(p.episodes);
                let bar = crate::progress::bar(total, "simulations");
                bar.set_message(format!("{}: neighbour policy", p.name));
                bar
            });
            let tick = || {
                if let Some(b) = &bar {
                    b.inc(1);
                }
            };
            let report = probe_preset(&p, &scene, &opts, &lookup, &tick)?;
            if let Some(b) = &bar {
                b.finish_and_clear();
            }
            if opts.neighbours.is_some() && report.neighbours.is_none() {
                eprintln!(
                    "{}: no neighbour policy (it is measured on one-object presets; this one has {} objects)",
                    p.name,
                    report.objects.len()
                );
            }
            Ok(report)
        })
        .await??;
        let md = paprl_lab::probe::markdown(&report);
        print!("{md}");
        let path = a.out.join(format!("{}.json", preset.name));
        std::fs::write(&path, serde_json::to_string_pretty(&report)?)
            .map_err(|e| anyhow::anyhow!("writing {}: {e}", path.display()))?;
        println!("({:.0} s; wrote {})\n", report.seconds, path.display());
        all.push_str(&md);
        all.push('\n');
    }
    let path = a.out.join("probe.md");
    std::fs::write(&path, all).map_err(|e| anyhow::anyhow!("writing {}: {e}", path.display()))?;
    println!("wrote {}", path.display());
    Ok(())
}
