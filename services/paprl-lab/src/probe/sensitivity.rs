//! How sensitive the oracle's successes are: its best actions replayed under small action noise
//! (the robust oracle) and with the ball's start shifted; the clairvoyant, robust, shifted and
//! random references in one pass.

use std::ops::Range;

use paprl_core::seed;
use paprl_env::ball::BallDraw;
use paprl_env::episode::run_episode;
use paprl_env::oracle;
use paprl_env::template::Template;
use rand::Rng;
use serde::{Deserialize, Serialize};

use super::parallel::par_map;

/// How the oracle's successes survive small perturbations.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Sensitivity {
    pub episodes: usize,
    pub oracle_basket: f64,
    pub oracle_mean: f64,
    /// Uniform noise on each action attribute, as a fraction of its range (± this).
    pub action_noise: f64,
    pub trials: usize,
    /// Of the oracle's basket episodes, the fraction of noisy replays that stay in the basket
    /// (`None` when the oracle found none).
    pub kept_under_action_noise: Option<f64>,
    /// Mean reward and basket rate of the oracle's actions under the noise, over every episode.
    pub robust_oracle_mean: f64,
    pub robust_oracle_basket: f64,
    /// The ball's start moved by ± this many metres (x, y) and metres per second (vx, vy).
    pub start_shift: f64,
    pub kept_under_start_shift: Option<f64>,
    pub start_shifted_mean: f64,
}

/// How the oracle's actions and the ball's start are perturbed.
#[derive(Clone, Debug, PartialEq)]
pub struct Perturbation {
    /// Uniform noise on each action attribute, ± this fraction of its range.
    pub action_noise: f64,
    /// The ball's start moved by ± this (m on x, y; m/s on vx, vy).
    pub start_shift: f64,
    /// Noisy and shifted replays per episode.
    pub trials: usize,
}

/// What one episode of [`perturbed`] found.
struct EpisodeTrial {
    basket: bool,
    reward: f64,
    noisy_basket: usize,
    noisy_reward: f64,
    shifted_basket: usize,
    shifted_reward: f64,
    /// The random policy on the same episode (when asked for).
    random: Option<(f64, bool)>,
}

/// The oracle on episodes `range` of `seed_value`, then its actions replayed `trials` times with
/// action noise and `trials` times with the ball's start shifted.
pub fn sensitivity(
    template: &Template,
    seed_value: u64,
    range: Range<u64>,
    budget: usize,
    perturb: &Perturbation,
    threads: usize,
) -> Sensitivity {
    summarise_perturbed(&perturbed(template, seed_value, range, budget, perturb, threads, false), perturb)
}

/// The references of a preset's window from one oracle search per episode: the oracle and the
/// random policy exactly as [`oracle::evaluate_range`] gives them (the same draws, and the means
/// summed in its order, so the figures are the same to the last bit), and [`sensitivity`] on the
/// same searches — instead of searching every episode twice.
#[derive(Clone, Debug, PartialEq)]
pub struct OnePass {
    pub oracle_mean: f64,
    pub oracle_basket: f64,
    pub random_mean: f64,
    pub random_basket: f64,
    pub sensitivity: Sensitivity,
}

pub fn references_in_one_pass(
    template: &Template,
    seed_value: u64,
    range: Range<u64>,
    budget: usize,
    perturb: &Perturbation,
    threads: usize,
) -> OnePass {
    let per = perturbed(template, seed_value, range, budget, perturb, threads, true);
    // `evaluate_range` sums per thread (episodes t, t + threads, …) and then adds the threads'
    // sums in order; the same order here gives the same f64.
    let threads = threads.max(1);
    let ordered_sum = |f: &dyn Fn(&EpisodeTrial) -> f64| {
        (0..threads).fold(0.0, |total, t| total + per.iter().skip(t).step_by(threads).fold(0.0, |part, o| part + f(o)))
    };
    let n = per.len().max(1) as f64;
    let random = |o: &EpisodeTrial| o.random.unwrap_or((0.0, false));
    OnePass {
        oracle_mean: ordered_sum(&|o| o.reward) / n,
        oracle_basket: per.iter().filter(|o| o.basket).count() as f64 / n,
        random_mean: ordered_sum(&|o| random(o).0) / n,
        random_basket: per.iter().filter(|o| random(o).1).count() as f64 / n,
        sensitivity: summarise_perturbed(&per, perturb),
    }
}

fn perturbed(
    template: &Template,
    seed_value: u64,
    range: Range<u64>,
    budget: usize,
    perturb: &Perturbation,
    threads: usize,
    with_random: bool,
) -> Vec<EpisodeTrial> {
    let Perturbation { action_noise, start_shift, trials } = *perturb;
    par_map(range, threads, &|e, pipeline| {
        let draw = BallDraw::for_episode(&template.scene, seed_value, e);
        let mut rng = seed::rng(seed_value, seed::stream::ORACLE, e);
        let found = oracle::search(template, &draw, budget, &mut rng);
        // Drawn from the oracle's stream right after its search, as `evaluate_range` does.
        let random = with_random.then(|| {
            let o = run_episode(template, &draw, pipeline, |k, _| Some(oracle::random_action(template, k, &mut rng)));
            (o.reward, o.in_basket())
        });
        let mut probe = seed::rng(seed_value, seed::stream::PROBE, e);
        let mut one = EpisodeTrial {
            basket: found.in_basket,
            reward: found.reward,
            noisy_basket: 0,
            noisy_reward: 0.0,
            shifted_basket: 0,
            shifted_reward: 0.0,
            random,
        };
        for _ in 0..trials {
            let noisy: Vec<Option<Vec<f64>>> = found
                .actions
                .iter()
                .enumerate()
                .map(|(k, a)| {
                    a.as_ref().map(|a| {
                        let dims = template.objects[k].class.action_box().dims;
                        a.iter()
                            .zip(&dims)
                            .map(|(&v, d)| {
                                let w = action_noise * (d.max - d.min);
                                (v + probe.random_range(-w..=w)).clamp(d.min, d.max)
                            })
                            .collect()
                    })
                })
                .collect();
            let o = oracle::replay(template, &draw, &noisy);
            one.noisy_basket += usize::from(o.in_basket());
            one.noisy_reward += o.reward;
            let mut sign = || if probe.random::<bool>() { start_shift } else { -start_shift };
            let shifted =
                BallDraw { x: draw.x + sign(), y: draw.y + sign(), vx: draw.vx + sign(), vy: draw.vy + sign(), ..draw };
            let o = oracle::replay(template, &shifted, &found.actions);
            one.shifted_basket += usize::from(o.in_basket());
            one.shifted_reward += o.reward;
        }
        one
    })
}

fn summarise_perturbed(per: &[EpisodeTrial], perturb: &Perturbation) -> Sensitivity {
    let Perturbation { action_noise, start_shift, trials } = *perturb;
    let n = per.len().max(1) as f64;
    let t = (trials.max(1) * per.len().max(1)) as f64;
    let successes: Vec<&EpisodeTrial> = per.iter().filter(|o| o.basket).collect();
    let kept = |f: fn(&EpisodeTrial) -> usize| {
        let s = successes.iter().map(|o| f(o)).sum::<usize>() as f64;
        (!successes.is_empty()).then(|| s / (successes.len() * trials.max(1)) as f64)
    };
    Sensitivity {
        episodes: per.len(),
        oracle_basket: successes.len() as f64 / n,
        oracle_mean: per.iter().map(|o| o.reward).sum::<f64>() / n,
        action_noise,
        trials,
        kept_under_action_noise: kept(|o| o.noisy_basket),
        robust_oracle_mean: per.iter().map(|o| o.noisy_reward).sum::<f64>() / t,
        robust_oracle_basket: per.iter().map(|o| o.noisy_basket).sum::<usize>() as f64 / t,
        start_shift,
        kept_under_start_shift: kept(|o| o.shifted_basket),
        start_shifted_mean: per.iter().map(|o| o.shifted_reward).sum::<f64>() / t,
    }
}
