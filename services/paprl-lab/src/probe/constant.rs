//! The best constant action: one action per object, the same every episode, found by a grid
//! over the action box (coordinate ascent over objects) on tuning seeds.

use std::ops::Range;

use paprl_core::ClassName;
use paprl_env::ball::BallDraw;
use paprl_env::episode::{Advance, Episode, run_episode};
use paprl_env::template::Template;
use rapier2d::prelude::PhysicsPipeline;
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

/// [`score_constant`] of every trial that puts one of `points` in object `k`'s place in
/// `actions`, in `points`' order: each episode runs once up to object `k`'s decision, then each
/// point continues from a clone of that moment (an episode that ends before `k` decides scores
/// the same for every point). A clone continues exactly as the episode would have (the oracle's
/// search relies on it and checks it by replay), and the sums run in `score_constant`'s order,
/// so every figure has the same bits.
pub fn score_object_grid(
    template: &Template,
    actions: &[Vec<f64>],
    k: usize,
    points: &[Vec<f64>],
    seeds: &[u64],
    episodes: Range<u64>,
    threads: usize,
) -> Vec<(f64, f64)> {
    let (mut reward, mut basket, mut n) = (vec![0.0; points.len()], vec![0usize; points.len()], 0usize);
    for &s in seeds {
        let per_episode = par_map(episodes.clone(), threads, &|e, pipeline| {
            let draw = BallDraw::for_episode(&template.scene, s, e);
            let mut ep = Episode::new(template, &draw);
            let finish = |mut ep: Episode, pipeline: &mut PhysicsPipeline| {
                while let Advance::Decide { index, .. } = ep.advance(pipeline) {
                    ep.apply(Some(&actions[index]));
                }
                // advance() returned Done, so the outcome is set.
                let o = ep.outcome().expect("episode finished");
                (o.reward, o.in_basket())
            };
            loop {
                match ep.advance(pipeline) {
                    Advance::Done => {
                        let o = ep.outcome().expect("episode finished");
                        return vec![(o.reward, o.in_basket()); points.len()];
                    }
                    Advance::Decide { index, .. } if index == k => break,
                    Advance::Decide { index, .. } => ep.apply(Some(&actions[index])),
                }
            }
            points
                .iter()
                .map(|a| {
                    let mut branch = ep.clone();
                    branch.apply(Some(a));
                    finish(branch, pipeline)
                })
                .collect::<Vec<_>>()
        });
        n += per_episode.len();
        for outcomes in per_episode {
            for (i, (r, b)) in outcomes.into_iter().enumerate() {
                reward[i] += r;
                basket[i] += usize::from(b);
            }
        }
    }
    let n = n.max(1) as f64;
    reward.iter().zip(&basket).map(|(&r, &b)| (r / n, b as f64 / n)).collect()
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
///
/// A trial differs from the others of its object's grid only in that object's action, so every
/// episode is simulated once up to that object's decision and each grid point continues from a
/// clone of it ([`score_object_grid`]): the same scores, bit for bit, as [`score_constant`] on
/// each trial (a test holds them equal), without re-simulating the shared part.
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
            let points = action_grid(template.objects[k].class, grid);
            let scores = score_object_grid(template, &actions, k, &points, tuning_seeds, 0..tuning_episodes, threads);
            for (a, (mean, _)) in points.into_iter().zip(scores) {
                evaluated += 1;
                progress(evaluated, total);
                if mean > best {
                    best = mean;
                    actions[k] = a;
                }
            }
        }
    }
    Constant { actions, tuning_seeds: tuning_seeds.to_vec(), tuning_episodes, tuning_mean: best, grid, evaluated }
}
