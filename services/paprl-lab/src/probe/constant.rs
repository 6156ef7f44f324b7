//! The best constant action: one action per object, the same every episode, found by a grid
//! over the action box (coordinate ascent over objects) on tuning seeds.

use std::ops::Range;

use paprl_core::ClassName;
use paprl_env::ball::BallDraw;
use paprl_env::episode::run_episode;
use paprl_env::template::Template;
use serde::{Deserialize, Serialize};

use super::parallel::par_map;

/// Mean reward and basket rate of fixed actions (one per object of `template`) on `episodes`
/// episodes of each seed.
pub fn score_constant(
    template: &Template,
    actions: &[Vec<f64>],
    seeds: &[u64],
    episodes: Range<u64>,
    threads: usize,
) -> (f64, f64) {
    let (mut reward, mut basket, mut n) = (0.0, 0usize, 0usize);
    for &s in seeds {
        let outcomes = par_map(episodes.clone(), threads, &|e, pipeline| {
            let draw = BallDraw::for_episode(&template.scene, s, e);
            let o = run_episode(template, &draw, pipeline, |k, _| Some(actions[k].clone()));
            (o.reward, o.in_basket())
        });
        n += outcomes.len();
        for (r, b) in outcomes {
            reward += r;
            basket += usize::from(b);
        }
    }
    (reward / n.max(1) as f64, basket as f64 / n.max(1) as f64)
}

/// The best constant action, and how it scores.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Constant {
    /// Per object of the template (its final slots, in order): the action.
    pub actions: Vec<Vec<f64>>,
    pub tuning_seeds: Vec<u64>,
    pub tuning_episodes: u64,
    pub tuning_mean: f64,
    /// Grid points per friction / restitution axis (the third attribute gets `2 × grid + 1`).
    pub grid: usize,
    /// Action sets scored while searching.
    pub evaluated: usize,
}

fn axis(min: f64, max: f64, points: usize) -> Vec<f64> {
    if points <= 1 {
        return vec![0.5 * (min + max)];
    }
    (0..points).map(|i| min + (max - min) * i as f64 / (points - 1) as f64).collect()
}

/// The grid of one class's actions.
pub fn action_grid(class: ClassName, grid: usize) -> Vec<Vec<f64>> {
    let d = class.action_box().dims;
    let mut out = Vec::new();
    for &f in &axis(d[0].min, d[0].max, grid) {
        for &r in &axis(d[1].min, d[1].max, grid) {
            for &t in &axis(d[2].min, d[2].max, 2 * grid + 1) {
                out.push(vec![f, r, t]);
            }
        }
    }
    out
}

/// Searches the best constant action per object on the tuning seeds: every grid point of each
/// object in turn with the others held (two rounds when there are several objects; one
/// suffices for one), starting from the box's midpoints. Ties keep the earlier candidate.
pub fn best_constant(
    template: &Template,
    tuning_seeds: &[u64],
    tuning_episodes: u64,
    grid: usize,
    threads: usize,
    mut progress: impl FnMut(usize, usize),
) -> Constant {
    let n = template.objects.len();
    let mut actions: Vec<Vec<f64>> = template.objects.iter().map(|o| o.class.action_box().midpoint()).collect();
    let rounds = if n > 1 { 2 } else { 1 };
    let total: usize = rounds * template.objects.iter().map(|o| action_grid(o.class, grid).len()).sum::<usize>();
    // The midpoints are the first candidate, so the result is never worse than them.
    let (mut best, _) = score_constant(template, &actions, tuning_seeds, 0..tuning_episodes, threads);
    let mut evaluated = 1;
    for _ in 0..rounds {
        for k in 0..n {
            for a in action_grid(template.objects[k].class, grid) {
                let mut trial = actions.clone();
                trial[k] = a;
                let (mean, _) = score_constant(template, &trial, tuning_seeds, 0..tuning_episodes, threads);
                evaluated += 1;
                progress(evaluated, total);
                if mean > best {
                    best = mean;
                    actions = trial;
                }
            }
        }
    }
    Constant { actions, tuning_seeds: tuning_seeds.to_vec(), tuning_episodes, tuning_mean: best, grid, evaluated }
}
