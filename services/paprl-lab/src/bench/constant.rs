//! `paprl bench constant`: one round of the best-constant search's grid (every grid point of
//! every object, the others held at the box's midpoints) scored two ways side by side — each
//! trial simulated from the episode start (`score_constant` per point) and each object's grid
//! continued from one simulated prefix (`score_object_grid`) — with the two checked equal bit for
//! bit and the median ratio of their times.

use std::io::Write;
use std::time::Instant;

use clap::Args;
use paprl_env::scene::SceneSpec;
use paprl_env::template::Template;

use crate::error::LabError;
use crate::experiment::TUNING_SEEDS;
use crate::probe::{action_grid, score_constant, score_object_grid};

#[derive(Args, Debug)]
pub struct ConstantBench {
    /// Scenes, comma-separated (every slot filled).
    #[arg(long, value_delimiter = ',', default_value = "single-rotating,two-arc,cascade-4,cascade-8")]
    pub scenes: Vec<String>,
    /// Episodes per tuning seed (the experiments' search uses 200).
    #[arg(long, default_value_t = 20)]
    pub episodes: u64,
    /// Grid points per friction / restitution axis (the experiments' search uses 4).
    #[arg(long, default_value_t = 4)]
    pub grid: usize,
    /// Threads of each scoring, as `paprl experiment --jobs`.
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
    /// Rounds; in each both ways run once, in turn. The median round is reported.
    #[arg(long, default_value_t = 3)]
    pub rounds: usize,
}

/// Per object, every grid point's (mean, basket) — one way or the other — and the seconds.
fn one_round(t: &Template, b: &ConstantBench, shared: bool) -> (Vec<Vec<(f64, f64)>>, f64) {
    let held: Vec<Vec<f64>> = t.objects.iter().map(|o| o.class.action_box().midpoint()).collect();
    let t0 = Instant::now();
    let scores = (0..t.objects.len())
        .map(|k| {
            let points = action_grid(t.objects[k].class, b.grid);
            if shared {
                score_object_grid(t, &held, k, &points, &TUNING_SEEDS, 0..b.episodes, b.threads)
            } else {
                points
                    .iter()
                    .map(|a| {
                        let mut trial = held.clone();
                        trial[k] = a.clone();
                        score_constant(t, &trial, &TUNING_SEEDS, 0..b.episodes, b.threads)
                    })
                    .collect()
            }
        })
        .collect();
    (scores, t0.elapsed().as_secs_f64())
}

pub fn constant(b: &ConstantBench, out: &mut impl Write) -> Result<(), LabError> {
    if b.episodes == 0 || b.grid == 0 || b.rounds == 0 {
        return Err(LabError::Bench("--episodes, --grid and --rounds must be at least 1".into()));
    }
    writeln!(
        out,
        "{:<18} {:>7} {:>12} {:>14} {:>14} {:>8}",
        "scene", "trials", "episodes", "per trial s", "shared s", "ratio"
    )?;
    for name in &b.scenes {
        let scene = SceneSpec::load(name)?;
        let t = Template::new(&scene, &(0..scene.slots.len()).collect::<Vec<_>>());
        let trials: usize = t.objects.iter().map(|o| action_grid(o.class, b.grid).len()).sum();
        let (mut plain, mut shared) = (Vec::new(), Vec::new());
        for _ in 0..b.rounds {
            let (want, secs_plain) = one_round(&t, b, false);
            let (got, secs_shared) = one_round(&t, b, true);
            if got != want {
                return Err(LabError::Bench(format!("{name}: the shared-prefix scores differ from per-trial scoring")));
            }
            plain.push(secs_plain);
            shared.push(secs_shared);
        }
        let median = |v: &mut Vec<f64>| {
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        };
        let ratios: Vec<f64> = plain.iter().zip(&shared).map(|(p, s)| p / s).collect();
        let (p, s, r) = (median(&mut plain), median(&mut shared), median(&mut ratios.clone()));
        let episodes = trials as u64 * b.episodes * TUNING_SEEDS.len() as u64;
        writeln!(out, "{name:<18} {trials:>7} {episodes:>12} {p:>14.2} {s:>14.2} {r:>7.2}×")?;
    }
    Ok(())
}
