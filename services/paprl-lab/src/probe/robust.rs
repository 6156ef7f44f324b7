//! The δ-robust oracle: for each episode, the actions that earn the most *on average over a box of
//! start states* around the ball's (x, y moved by up to ±δ m, vx, vy by up to ±δ m/s, uniformly),
//! not on its one exact start. The clairvoyant oracle sees the start exactly and simulates it; a
//! policy of the observed state cannot act on differences finer than what it can resolve, so the
//! δ-robust oracle is the reference for "how much is there to learn" at resolution δ. Beside it,
//! the clairvoyant oracle's own actions scored on the same box.
//!
//! The search per episode and δ: candidates are the clairvoyant oracle's best actions (objects it
//! left untriggered given a random action) and `budget / starts − 1` uniformly random joint
//! actions; each is scored by its mean reward over `starts` starts drawn from the box, the best
//! is kept, and the figure reported is that candidate's mean over `starts` *fresh* starts — so
//! the selection's luck does not inflate it. Every draw comes from `seed::stream::PROBE`, keyed
//! by episode, in a fixed order over the δs: reproducible and independent of the thread count.

use std::ops::Range;

use paprl_core::seed;
use paprl_env::ball::BallDraw;
use paprl_env::episode::run_episode;
use paprl_env::oracle;
use paprl_env::template::Template;
use rand::Rng;
use rapier2d::prelude::PhysicsPipeline;
use serde::{Deserialize, Serialize};

use super::parallel::par_map;

/// What to search: the box half-widths (m and m/s) and the starts per candidate.
#[derive(Clone, Debug, PartialEq)]
pub struct RobustOptions {
    pub deltas: Vec<f64>,
    pub starts: usize,
    /// The first this many episodes of the window (all when `None`).
    pub episodes: Option<u64>,
}

impl Default for RobustOptions {
    fn default() -> Self {
        RobustOptions { deltas: vec![0.25e-3, 1e-3, 4e-3], starts: 8, episodes: Some(100) }
    }
}

/// The δ-robust oracle and its references on one seed's episodes.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DeltaRobust {
    /// Half-width of the box of starts, metres (x, y) and metres per second (vx, vy).
    pub delta: f64,
    pub episodes: usize,
    /// Candidate joint actions scored per episode, and starts per score.
    pub candidates: usize,
    pub starts: usize,
    /// The chosen candidate's mean reward and basket rate over fresh starts from the box.
    pub robust_mean: f64,
    pub robust_basket: f64,
    /// The clairvoyant oracle's actions on the same fresh starts.
    pub clairvoyant_on_box_mean: f64,
    pub clairvoyant_on_box_basket: f64,
    /// On the exact starts, the same episodes: the clairvoyant oracle and uniform-random actions.
    pub oracle_mean: f64,
    pub random_mean: f64,
}

/// `starts` draws of the episode's ball with x, y, vx, vy each moved uniformly within ±`delta`.
fn box_starts(draw: &BallDraw, delta: f64, starts: usize, rng: &mut impl Rng) -> Vec<BallDraw> {
    let mut shift = || if delta > 0.0 { rng.random_range(-delta..=delta) } else { 0.0 };
    (0..starts)
        .map(|_| BallDraw {
            x: draw.x + shift(),
            y: draw.y + shift(),
            vx: draw.vx + shift(),
            vy: draw.vy + shift(),
            ..*draw
        })
        .collect()
}

/// Mean reward and basket share of `actions` over `starts`.
fn score(
    template: &Template,
    starts: &[BallDraw],
    actions: &[Option<Vec<f64>>],
    pipeline: &mut PhysicsPipeline,
) -> (f64, f64) {
    let (mut reward, mut basket) = (0.0, 0usize);
    for d in starts {
        let o = run_episode(template, d, pipeline, |k, _| actions[k].clone());
        reward += o.reward;
        basket += usize::from(o.in_basket());
    }
    let n = starts.len().max(1) as f64;
    (reward / n, basket as f64 / n)
}

/// Per episode: (oracle, random, then per δ: robust (mean, basket), clairvoyant on the box).
type EpisodeFigures = (f64, f64, Vec<((f64, f64), (f64, f64))>);

/// The δ-robust oracle on episodes `range` of `seed_value`, one figure per δ of `opts`.
pub fn delta_robust(
    template: &Template,
    seed_value: u64,
    range: Range<u64>,
    budget: usize,
    opts: &RobustOptions,
    threads: usize,
) -> Vec<DeltaRobust> {
    let starts = opts.starts.max(1);
    let candidates = (budget.max(1) / starts).max(2);
    let per: Vec<EpisodeFigures> = par_map(range, threads, &|e, pipeline| {
        let draw = BallDraw::for_episode(&template.scene, seed_value, e);
        // The clairvoyant oracle and the random policy exactly as the experiment's references
        // draw them (the oracle's stream, the random actions right after the search).
        let mut rng = seed::rng(seed_value, seed::stream::ORACLE, e);
        let found = oracle::search(template, &draw, budget, &mut rng);
        let random =
            run_episode(template, &draw, pipeline, |k, _| Some(oracle::random_action(template, k, &mut rng))).reward;
        let mut probe = seed::rng(seed_value, seed::stream::PROBE, e);
        let figures = opts
            .deltas
            .iter()
            .map(|&delta| {
                let mut pool: Vec<Vec<Option<Vec<f64>>>> = Vec::with_capacity(candidates);
                // The clairvoyant's actions, completed for the objects its branch never reached
                // (a shifted start may reach them).
                pool.push(
                    found
                        .actions
                        .iter()
                        .enumerate()
                        .map(|(k, a)| Some(a.clone().unwrap_or_else(|| oracle::random_action(template, k, &mut probe))))
                        .collect(),
                );
                while pool.len() < candidates {
                    pool.push(
                        (0..template.objects.len())
                            .map(|k| Some(oracle::random_action(template, k, &mut probe)))
                            .collect(),
                    );
                }
                let select = box_starts(&draw, delta, starts, &mut probe);
                let fresh = box_starts(&draw, delta, starts, &mut probe);
                let mut best = (f64::NEG_INFINITY, 0usize);
                for (i, c) in pool.iter().enumerate() {
                    let (m, _) = score(template, &select, c, pipeline);
                    if m > best.0 {
                        best = (m, i);
                    }
                }
                (score(template, &fresh, &pool[best.1], pipeline), score(template, &fresh, &found.actions, pipeline))
            })
            .collect();
        (found.reward, random, figures)
    });
    let n = per.len().max(1) as f64;
    let mean = |f: &dyn Fn(&EpisodeFigures) -> f64| per.iter().map(f).sum::<f64>() / n;
    opts.deltas
        .iter()
        .enumerate()
        .map(|(i, &delta)| DeltaRobust {
            delta,
            episodes: per.len(),
            candidates,
            starts,
            robust_mean: mean(&|p| p.2[i].0.0),
            robust_basket: mean(&|p| p.2[i].0.1),
            clairvoyant_on_box_mean: mean(&|p| p.2[i].1.0),
            clairvoyant_on_box_basket: mean(&|p| p.2[i].1.1),
            oracle_mean: mean(&|p| p.0),
            random_mean: mean(&|p| p.1),
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use paprl_env::scene::builtin;

    /// At δ = 0 every start is the exact one: the clairvoyant's actions on the "box" earn exactly
    /// the oracle's reward, and the robust oracle (which has them among its candidates, scored on
    /// the same exact start) earns at least as much. At δ > 0 the figures are those of a real
    /// box: below the oracle on average, and the same on 1 and 3 threads.
    #[test]
    fn at_zero_width_the_robust_oracle_is_the_clairvoyant_and_threads_do_not_matter() {
        let t = Template::new(&builtin("single-arc").unwrap(), &[0]);
        let opts = RobustOptions { deltas: vec![0.0, 4e-3], starts: 3, episodes: None };
        let one = delta_robust(&t, 3, 10..22, 30, &opts, 1);
        let three = delta_robust(&t, 3, 10..22, 30, &opts, 3);
        assert_eq!(one, three);
        let (exact, boxed) = (&one[0], &one[1]);
        assert_eq!(exact.clairvoyant_on_box_mean, exact.oracle_mean);
        assert!(exact.robust_mean >= exact.oracle_mean - 1e-12, "{exact:?}");
        assert!(boxed.clairvoyant_on_box_mean < boxed.oracle_mean, "{boxed:?}");
        assert!(boxed.robust_mean > boxed.random_mean, "{boxed:?}");
        assert_eq!((exact.candidates, exact.starts, exact.episodes), (10, 3, 12));
    }
}
