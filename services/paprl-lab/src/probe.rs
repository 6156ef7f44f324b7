//! Probes of a scene that say how much of the oracle a policy of the observed state can hope to
//! recover, and why the learned models miss where they do:
//! - **sensitivity**: the oracle's best actions replayed under small uniform action noise (the
//!   "robust oracle") and with the ball's start moved by a millimetre and a millimetre per
//!   second — a scene whose successes vanish under either has no learnable policy;
//! - **the best constant action**: one action per object, the same every episode, found by a
//!   grid over the action box (coordinate ascent over objects) on tuning seeds and scored on the
//!   reported episodes — the bar a policy must clear to have learned anything of the state;
//! - **model fits**: transition `p(s, a) → s'`, reward `Q(s', a) → r`, their composition
//!   `Q(p(s, a), a)` and DQN's `Q(s, a)`, fitted offline to random-action episodes of the scene
//!   and scored per output on held-out interactions, and the reward-free simulator's pre-trained
//!   transition model scored on the same in-scene interactions;
//! - **the neighbour policy** (one-object scenes): no model at all — every grid action simulated
//!   on each training episode, each held-out episode acting as its nearest training states did
//!   best — an estimate of what a policy of the observed state can earn from that much data;
//!   and its equal-data form, one random action per training episode (what a run observes),
//!   each grid action scored by the mean reward of the nearest (state, action) pairs.
//!
//! Every draw comes from `seed::stream::PROBE`, keyed by episode, so a probe is reproducible and
//! independent of the thread count.

use std::ops::Range;

use paprl_agent::model::{Arch, Mlp, Scratch};
use paprl_agent::pretrain::train_offline;
use paprl_core::features::{ACTION_DIM, POST_STATE_DIM, POST_STATE_NAMES, STATE_DIM, STATE_NAMES};
use paprl_core::{ClassName, seed};
use paprl_env::ball::BallDraw;
use paprl_env::episode::run_episode;
use paprl_env::oracle;
use paprl_env::template::Template;
use rand::Rng;
use rapier2d::prelude::PhysicsPipeline;
use serde::{Deserialize, Serialize};

use crate::error::LabError;

/// Runs `f(episode index)` for every index of `range` on `threads` threads, each with its own
/// physics pipeline; results come back in index order (so they do not depend on the threads).
fn par_map<T: Send>(range: Range<u64>, threads: usize, f: &(dyn Fn(u64, &mut PhysicsPipeline) -> T + Sync)) -> Vec<T> {
    let threads = threads.max(1) as u64;
    let mut parts: Vec<Vec<(u64, T)>> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads)
            .map(|t| {
                let range = range.clone();
                s.spawn(move || {
                    let mut pipeline = PhysicsPipeline::new();
                    (range.start + t..range.end).step_by(threads as usize).map(|e| (e, f(e, &mut pipeline))).collect()
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap_or_else(|p| std::panic::resume_unwind(p))).collect()
    });
    let mut all: Vec<(u64, T)> = parts.iter_mut().flat_map(std::mem::take).collect();
    all.sort_by_key(|(e, _)| *e);
    all.into_iter().map(|(_, v)| v).collect()
}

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
struct One {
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
    let ordered_sum = |f: &dyn Fn(&One) -> f64| {
        (0..threads).fold(0.0, |total, t| total + per.iter().skip(t).step_by(threads).fold(0.0, |part, o| part + f(o)))
    };
    let n = per.len().max(1) as f64;
    let random = |o: &One| o.random.unwrap_or((0.0, false));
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
) -> Vec<One> {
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
        let mut one = One {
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

fn summarise_perturbed(per: &[One], perturb: &Perturbation) -> Sensitivity {
    let Perturbation { action_noise, start_shift, trials } = *perturb;
    let n = per.len().max(1) as f64;
    let t = (trials.max(1) * per.len().max(1)) as f64;
    let successes: Vec<&One> = per.iter().filter(|o| o.basket).collect();
    let kept = |f: fn(&One) -> usize| {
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

/// One model's held-out fit.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Fit {
    /// The object (index into the final slots) and its class.
    pub object: usize,
    pub class: ClassName,
    /// What was fitted, e.g. `p(s, a) → s'`.
    pub model: String,
    /// Where the data came from.
    pub data: String,
    pub train_rows: usize,
    pub held_out_rows: usize,
    /// Held-out mean squared error per output in target-standard-deviation units (1.0 = no better
    /// than predicting the mean; 0 = exact), with the outputs' names.
    pub per_output: Vec<(String, f64)>,
}

/// One object's interactions from random-action episodes of the scene, aligned row for row.
#[derive(Default)]
struct Rows {
    pre_action: Vec<f32>,
    post_action: Vec<f32>,
    post: Vec<f32>,
    reward: Vec<f32>,
}

impl Rows {
    fn len(&self) -> usize {
        self.reward.len()
    }
}

/// Random-action episodes of the scene: per object, every interaction where it acted.
fn scene_rows(template: &Template, seed_value: u64, episodes: u64, threads: usize) -> Vec<Rows> {
    let per = par_map(0..episodes, threads, &|e, pipeline| {
        let draw = BallDraw::for_episode(&template.scene, seed_value, e);
        let mut rng = seed::rng(seed_value, seed::stream::PROBE, e);
        let o = run_episode(template, &draw, pipeline, |k, _| {
            Some(template.objects[k].class.action_box().sample(&mut rng))
        });
        (o.reward, o.interactions)
    });
    let mut rows: Vec<Rows> = (0..template.objects.len()).map(|_| Rows::default()).collect();
    for (reward, interactions) in per {
        for (k, it) in interactions.iter().enumerate() {
            if let (Some(pre), Some(post), Some(a)) = (it.pre_state, it.post_state, &it.action) {
                let r = &mut rows[k];
                r.pre_action.extend(pre.iter().chain(a).map(|&v| v as f32));
                r.post_action.extend(post.iter().chain(a).map(|&v| v as f32));
                r.post.extend(post.iter().map(|&v| v as f32));
                r.reward.push(reward as f32);
            }
        }
    }
    rows
}

/// Held-out error per output with the target's own spread as the unit.
fn per_output_in_target_units(predicted: &[f32], target: &[f32], dim: usize) -> Vec<f64> {
    let n = (target.len() / dim).max(1) as f64;
    (0..dim)
        .map(|j| {
            let t: Vec<f64> = target.iter().skip(j).step_by(dim).map(|&v| f64::from(v)).collect();
            let mean = t.iter().sum::<f64>() / n;
            let var = t.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
            let se =
                predicted.iter().skip(j).step_by(dim).zip(&t).map(|(&p, v)| (f64::from(p) - v).powi(2)).sum::<f64>()
                    / n;
            se / var.max(1e-12)
        })
        .collect()
}

/// Raw outputs of `m` on raw rows (copied: prediction normalises in place).
fn predict(m: &Mlp, rows: &[f32]) -> Vec<f32> {
    let mut out = Vec::new();
    m.predict(&mut rows.to_vec(), &mut out, &mut Scratch::default());
    out
}

fn named(names: &[&str], values: Vec<f64>) -> Vec<(String, f64)> {
    names.iter().map(|n| n.to_string()).zip(values).collect()
}

/// The fits of every object's models on `episodes` random-action episodes of `seed_value`
/// (90 % train, the last 10 % held out); `pretrained` scores a class's simulator-trained
/// transition model on all of the object's in-scene rows.
pub fn fits(
    template: &Template,
    seed_value: u64,
    episodes: u64,
    hidden: usize,
    epochs: usize,
    threads: usize,
    pretrained: &dyn Fn(ClassName) -> Option<Mlp>,
) -> Result<Vec<Fit>, LabError> {
    let data = "scene, random actions".to_string();
    let mut out = Vec::new();
    for (k, rows) in scene_rows(template, seed_value, episodes, threads).into_iter().enumerate() {
        let class = template.objects[k].class;
        let n = rows.len();
        if n < 100 {
            continue;
        }
        let split = n * 9 / 10;
        let fit = |model: &str, data: &str, per_output: Vec<(String, f64)>| Fit {
            object: k,
            class,
            model: model.into(),
            data: data.into(),
            train_rows: split,
            held_out_rows: n - split,
            per_output,
        };
        let din = STATE_DIM + ACTION_DIM;
        let qin = POST_STATE_DIM + ACTION_DIM;
        // Fitted on the first 90 % of the rows (train_offline's split), scored on the rest.
        let train = |x: &[f32], y: &[f32], input: usize, output: usize| {
            train_offline(x, y, Arch { input, hidden, output }, epochs, seed_value, || {}).map(|(m, _)| m)
        };
        let held = |v: &[f32], dim: usize| v[split * dim..].to_vec();
        let r_held = held(&rows.reward, 1);
        let reward_fit = |model: &str, predicted: &[f32]| {
            fit(model, &data, named(&["r"], per_output_in_target_units(predicted, &r_held, 1)))
        };
        let p = train(&rows.pre_action, &rows.post, din, POST_STATE_DIM)?;
        let predicted_post = predict(&p, &held(&rows.pre_action, din));
        out.push(fit(
            "p(s, a) → s'",
            &data,
            named(
                &POST_STATE_NAMES,
                per_output_in_target_units(&predicted_post, &held(&rows.post, POST_STATE_DIM), POST_STATE_DIM),
            ),
        ));
        let q = train(&rows.post_action, &rows.reward, qin, 1)?;
        out.push(reward_fit("Q(s', a) → r, true s'", &predict(&q, &held(&rows.post_action, qin))));
        // The composition the argmax uses: the reward model on the transition model's s'.
        let mut composed_in: Vec<f32> = Vec::with_capacity((n - split) * qin);
        for (s, a) in predicted_post.chunks_exact(POST_STATE_DIM).zip(held(&rows.pre_action, din).chunks_exact(din)) {
            composed_in.extend_from_slice(s);
            composed_in.extend_from_slice(&a[STATE_DIM..]);
        }
        out.push(reward_fit("Q(p(s, a), a) → r", &predict(&q, &composed_in)));
        let dqn = train(&rows.pre_action, &rows.reward, din, 1)?;
        out.push(reward_fit("Q(s, a) → r (DQN)", &predict(&dqn, &held(&rows.pre_action, din))));
        if let Some(m) = pretrained(class) {
            let all = predict(&m, &rows.pre_action);
            let mut f = fit(
                "p(s, a) → s', pre-trained in the simulator",
                "scene, random actions (all rows held out)",
                named(&POST_STATE_NAMES, per_output_in_target_units(&all, &rows.post, POST_STATE_DIM)),
            );
            f.train_rows = 0;
            f.held_out_rows = n;
            out.push(f);
        }
    }
    Ok(out)
}

/// A model-free estimate of what a policy of the observed state can earn from a given amount of
/// data: every action of a grid over the box is simulated on each of `train_episodes` training
/// episodes (far more than a learner sees — one action per episode), and each held-out episode
/// takes the grid action with the highest mean reward over its `k` nearest training states. At
/// `k` = every training state it is the best constant action of those episodes; at `k` = 1 it
/// copies the single most similar episode's best action. Where the outcome is smooth in the
/// state, some `k` comes near the oracle; where it is chaotic, none gets far past the constant.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NeighbourPolicy {
    pub train_seed: u64,
    pub train_episodes: u64,
    /// Training episodes in which the ball reached the object (the others have no state).
    pub train_states: usize,
    /// Grid points per friction / restitution axis (the third attribute gets `2 × grid + 1`).
    pub grid: usize,
    /// Grid actions a decision chooses among (with `every-action` data each is also simulated
    /// on every training episode).
    pub actions: usize,
    /// What each training episode holds. Reports written before this field existed are of
    /// `every-action` data.
    #[serde(default)]
    pub data: NeighbourData,
    /// The pre-state entries the distance uses, each standardised over the training states
    /// (with `one-action` data the action's three attributes too, standardised the same way).
    pub features: Vec<String>,
    pub test_seeds: Vec<u64>,
    pub window: (u64, u64),
    pub rows: Vec<NeighbourRow>,
}

/// The held-out score of the `k`-nearest-neighbour policy.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NeighbourRow {
    pub k: usize,
    pub mean: f64,
    pub basket: f64,
}

/// What each training episode of the neighbour policy holds (`paprl probe --neighbour-data`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum NeighbourData {
    /// Every grid action's exact outcome: 144 outcomes an episode at the default grid, far more
    /// than a learner observes; a decision takes the grid action with the best mean over the
    /// k nearest training states.
    #[default]
    EveryAction,
    /// One action drawn uniformly from the box and its outcome: exactly as much as a run of as
    /// many episodes observes (and spread more evenly than a learner's mostly greedy actions).
    /// A decision scores each grid action by the mean reward of the k training pairs nearest
    /// to (its state, that action), and takes the best.
    OneAction,
}

/// For each `k` of `ks` (ascending, each at most `points.len()`), the grid action (index into
/// `grid`) whose `k` nearest training pairs have the best mean reward, the distance being the
/// squared Euclidean one over `query ⊕ grid action` against `points ⊕ actions`, all already
/// standardised. Ties go to the nearer (then earlier) training pair and the earlier grid point.
fn nearest_pairs_choice(
    points: &[Vec<f64>],
    actions: &[Vec<f64>],
    rewards: &[f64],
    query: &[f64],
    grid: &[Vec<f64>],
    ks: &[usize],
) -> Vec<usize> {
    let state: Vec<f64> = points.iter().map(|p| p.iter().zip(query).map(|(a, b)| (a - b).powi(2)).sum()).collect();
    let mut best = vec![(f64::NEG_INFINITY, 0usize); ks.len()];
    let kmax = ks.last().copied().unwrap_or(0);
    let nearer = |a: &(f64, usize), b: &(f64, usize)| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1));
    let mut order: Vec<(f64, usize)> = Vec::with_capacity(points.len());
    for (g, a) in grid.iter().enumerate() {
        order.clear();
        order.extend(
            actions
                .iter()
                .zip(&state)
                .enumerate()
                .map(|(i, (b, d))| (d + b.iter().zip(a).map(|(x, y)| (x - y).powi(2)).sum::<f64>(), i)),
        );
        // Only the nearest `kmax` are read: select them, then sort just those (a total order,
        // so the same prefix as sorting them all).
        if kmax < order.len() {
            order.select_nth_unstable_by(kmax, nearer);
            order.truncate(kmax);
        }
        order.sort_unstable_by(nearer);
        let mut sum = 0.0;
        let mut next = 0;
        for (j, &(_, i)) in order.iter().enumerate() {
            sum += rewards[i];
            while next < ks.len() && ks[next] == j + 1 {
                let mean = sum / ks[next] as f64;
                if mean > best[next].0 {
                    best[next] = (mean, g);
                }
                next += 1;
            }
            if next == ks.len() {
                break;
            }
        }
    }
    best.into_iter().map(|(_, g)| g).collect()
}

/// Entries of the pre-state the neighbour distance uses by default: all but the mass, which
/// against the static and kinematic objects of a scene does not change the ball's path.
pub const NEIGHBOUR_FEATURES: [usize; 8] = [0, 1, 2, 3, 4, 5, 6, 7];

/// Runs `ep` to its end with `action` for the object now deciding and no action for any later one.
fn finish(mut ep: paprl_env::episode::Episode, action: &[f64], pipeline: &mut PhysicsPipeline) -> (f64, bool) {
    use paprl_env::episode::Advance;
    ep.apply(Some(action));
    while let Advance::Decide { .. } = ep.advance(pipeline) {
        ep.apply(None);
    }
    ep.outcome().map_or((0.0, false), |o| (o.reward, o.in_basket()))
}

/// The `k`-nearest-neighbour policy of [`NeighbourPolicy`] for a one-object template, for every
/// `k` of `opts.ks` (one above the training states counts as all of them; with `one-action`
/// data, where every grid action would then score the same mean, `k`s of all are left out):
/// trained on episodes `0..opts.train_episodes` of `train_seed`, scored on episodes `window` of
/// each of `test_seeds`. Deterministic: the one-action draws come from `seed::stream::PROBE`
/// keyed by training episode, ties go to the earlier grid point and the nearer (then earlier)
/// training episode. `tick` is called once per training simulation (each grid action of each
/// training episode, or its one action) and once per scored episode.
pub fn neighbour_policy(
    template: &Template,
    train_seed: u64,
    opts: &NeighbourOptions,
    test_seeds: &[u64],
    window: Range<u64>,
    threads: usize,
    tick: &(dyn Fn() + Sync),
) -> Result<NeighbourPolicy, LabError> {
    let NeighbourOptions { train_episodes, grid, ref ks, ref features, data } = *opts;
    if features.is_empty() || features.iter().any(|&i| i >= STATE_DIM) {
        return Err(LabError::Preset(format!(
            "neighbour features {features:?} must be a non-empty list of pre-state indices below {STATE_DIM}"
        )));
    }
    use paprl_env::episode::{Advance, Episode};
    if template.objects.len() != 1 {
        return Err(LabError::Preset(format!(
            "the neighbour policy is measured on one-object scenes; this one has {} objects",
            template.objects.len()
        )));
    }
    let class = template.objects[0].class;
    let grid_actions = action_grid(class, grid);
    let g = grid_actions.len();
    // Per training episode that reaches the object: its state and its rewards — every grid
    // action's, or the one drawn action's (with that action).
    let trained: Vec<([f64; STATE_DIM], Vec<f64>, Vec<f64>)> = par_map(0..train_episodes, threads, &|e, pipeline| {
        let draw = BallDraw::for_episode(&template.scene, train_seed, e);
        let mut ep = Episode::new(template, &draw);
        let simulations = match data {
            NeighbourData::EveryAction => g,
            NeighbourData::OneAction => 1,
        };
        match ep.advance(pipeline) {
            Advance::Done => {
                (0..simulations).for_each(|_| tick());
                None
            }
            Advance::Decide { pre_state, .. } => Some(match data {
                NeighbourData::EveryAction => {
                    let rewards = grid_actions
                        .iter()
                        .map(|a| {
                            tick();
                            finish(ep.clone(), a, pipeline).0
                        })
                        .collect();
                    (pre_state, Vec::new(), rewards)
                }
                NeighbourData::OneAction => {
                    let action = class.action_box().sample(&mut seed::rng(train_seed, seed::stream::PROBE, e));
                    tick();
                    let reward = finish(ep, &action, pipeline).0;
                    (pre_state, action, vec![reward])
                }
            }),
        }
    })
    .into_iter()
    .flatten()
    .collect();
    let n = trained.len();
    let policy = |rows: Vec<NeighbourRow>| NeighbourPolicy {
        train_seed,
        train_episodes,
        train_states: n,
        grid,
        actions: g,
        data,
        features: features.iter().map(|&i| STATE_NAMES[i].to_string()).collect(),
        test_seeds: test_seeds.to_vec(),
        window: (window.start, window.end),
        rows,
    };
    // A k above the training states means all of them.
    let mut ks: Vec<usize> = ks.iter().map(|&k| k.min(n)).filter(|&k| k >= 1).collect();
    if data == NeighbourData::OneAction {
        ks.retain(|&k| k < n);
    }
    ks.sort_unstable();
    ks.dedup();
    if n == 0 || ks.is_empty() {
        return Ok(policy(Vec::new()));
    }
    let states: Vec<Vec<f64>> = trained.iter().map(|(s, _, _)| features.iter().map(|&i| s[i]).collect()).collect();
    let state_scale = Standardiser::over(&states);
    let points: Vec<Vec<f64>> = states.iter().map(|s| state_scale.apply(s)).collect();
    let pick = |s: &[f64; STATE_DIM]| -> Vec<f64> { features.iter().map(|&i| s[i]).collect() };
    // Which grid action each k takes for a pre-state.
    let choose: Chooser = match data {
        NeighbourData::EveryAction => Box::new(|pre: &[f64; STATE_DIM]| {
            let q = state_scale.apply(&pick(pre));
            let mut order: Vec<(f64, usize)> = points
                .iter()
                .enumerate()
                .map(|(i, p)| (p.iter().zip(&q).map(|(a, b)| (a - b).powi(2)).sum::<f64>(), i))
                .collect();
            order.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            // Running sums over the neighbours in order of distance; each k reads them in turn.
            let mut acc = vec![0.0f64; g];
            let mut out = Vec::with_capacity(ks.len());
            for (j, &(_, i)) in order.iter().enumerate() {
                for (a, r) in acc.iter_mut().zip(&trained[i].2) {
                    *a += r;
                }
                while out.len() < ks.len() && ks[out.len()] == j + 1 {
                    out.push((0..g).fold(0, |b, c| if acc[c] > acc[b] { c } else { b }));
                }
                if out.len() == ks.len() {
                    break;
                }
            }
            out
        }),
        NeighbourData::OneAction => {
            let taken: Vec<Vec<f64>> = trained.iter().map(|(_, a, _)| a.clone()).collect();
            let action_scale = Standardiser::over(&taken);
            let actions: Vec<Vec<f64>> = taken.iter().map(|a| action_scale.apply(a)).collect();
            let rewards: Vec<f64> = trained.iter().map(|(_, _, r)| r[0]).collect();
            let scored_grid: Vec<Vec<f64>> = grid_actions.iter().map(|a| action_scale.apply(a)).collect();
            // The closure owns what it alone reads and borrows the rest.
            let (ks, points, state_scale, pick) = (&ks, &points, &state_scale, &pick);
            Box::new(move |pre: &[f64; STATE_DIM]| {
                nearest_pairs_choice(points, &actions, &rewards, &state_scale.apply(&pick(pre)), &scored_grid, ks)
            })
        }
    };
    let mut sums = vec![0.0f64; ks.len()];
    let mut baskets = vec![0usize; ks.len()];
    let mut count = 0usize;
    for &seed_value in test_seeds {
        let per = par_map(window.clone(), threads, &|e, pipeline| {
            tick();
            let draw = BallDraw::for_episode(&template.scene, seed_value, e);
            let mut ep = Episode::new(template, &draw);
            match ep.advance(pipeline) {
                Advance::Done => {
                    let o = ep.outcome().map_or((0.0, false), |o| (o.reward, o.in_basket()));
                    vec![o; ks.len()]
                }
                Advance::Decide { pre_state, .. } => {
                    choose(&pre_state).into_iter().map(|c| finish(ep.clone(), &grid_actions[c], pipeline)).collect()
                }
            }
        });
        for one in per {
            count += 1;
            for (j, (r, b)) in one.into_iter().enumerate() {
                sums[j] += r;
                baskets[j] += usize::from(b);
            }
        }
    }
    let c = count.max(1) as f64;
    let rows = ks
        .iter()
        .enumerate()
        .map(|(j, &k)| NeighbourRow { k, mean: sums[j] / c, basket: baskets[j] as f64 / c })
        .collect();
    Ok(policy(rows))
}

/// For a pre-state, the grid action (its index) each `k` of the neighbour policy takes.
type Chooser<'a> = Box<dyn Fn(&[f64; STATE_DIM]) -> Vec<usize> + Sync + 'a>;

/// Per-column standardisation over a set of rows: `(x − mean) / std`; a constant column drops
/// out (scale 0), so it adds nothing to a distance.
struct Standardiser {
    mean: Vec<f64>,
    scale: Vec<f64>,
}

impl Standardiser {
    fn over(rows: &[Vec<f64>]) -> Standardiser {
        let n = rows.len().max(1) as f64;
        let cols = rows.first().map_or(0, Vec::len);
        let (mean, scale) = (0..cols)
            .map(|j| {
                let m = rows.iter().map(|r| r[j]).sum::<f64>() / n;
                let v = rows.iter().map(|r| (r[j] - m).powi(2)).sum::<f64>() / n;
                (m, if v > 1e-18 { 1.0 / v.sqrt() } else { 0.0 })
            })
            .unzip();
        Standardiser { mean, scale }
    }

    fn apply(&self, row: &[f64]) -> Vec<f64> {
        row.iter().zip(self.mean.iter().zip(&self.scale)).map(|(x, (m, s))| (x - m) * s).collect()
    }
}

/// Everything [`probe_preset`] measured.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ProbeReport {
    pub preset: String,
    pub scene: String,
    /// The final window's objects (slot, class), in template order.
    pub objects: Vec<(usize, ClassName)>,
    pub seeds: Vec<u64>,
    pub window: (u64, u64),
    pub oracle_budget: usize,
    /// Per reported seed.
    pub sensitivity: Vec<(u64, Sensitivity)>,
    pub fits: Vec<Fit>,
    /// Random-action episodes (of the first tuning seed) behind the fits.
    pub fit_episodes: u64,
    /// One-object presets, when asked for.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub neighbours: Option<NeighbourPolicy>,
    pub seconds: f64,
    pub commit: String,
}

/// What the neighbour policy is trained on.
#[derive(Clone, Debug)]
pub struct NeighbourOptions {
    pub train_episodes: u64,
    pub grid: usize,
    /// Neighbour counts to score; one above the training states means all of them.
    pub ks: Vec<usize>,
    /// Pre-state indices (`features::STATE_NAMES`) the distance uses.
    pub features: Vec<usize>,
    pub data: NeighbourData,
}

impl Default for NeighbourOptions {
    fn default() -> Self {
        NeighbourOptions {
            train_episodes: 5_000,
            grid: 4,
            ks: vec![1, 2, 5, 10, 20, 50, 100, 200, 500, 1000, 2000, usize::MAX],
            features: NEIGHBOUR_FEATURES.to_vec(),
            data: NeighbourData::EveryAction,
        }
    }
}

/// How to probe.
#[derive(Clone, Debug)]
pub struct ProbeOptions {
    pub action_noise: f64,
    pub start_shift: f64,
    pub trials: usize,
    pub fit_episodes: u64,
    pub fit_epochs: usize,
    pub threads: usize,
    /// Which parts to run: the oracle's sensitivity, the model fits, the neighbour policy.
    pub sensitivity: bool,
    pub fits: bool,
    pub neighbours: Option<NeighbourOptions>,
}

impl Default for ProbeOptions {
    fn default() -> Self {
        ProbeOptions {
            action_noise: 0.02,
            start_shift: 1e-3,
            trials: 8,
            fit_episodes: 20_000,
            fit_epochs: 40,
            threads: std::thread::available_parallelism().map_or(1, |n| n.get()),
            sensitivity: true,
            fits: true,
            neighbours: None,
        }
    }
}

/// Probes a preset's final-window world: sensitivity on the reported seeds' final window (the
/// episodes the statistics use), model fits on random-action episodes of the first tuning seed,
/// the simulator-trained transition models from `pretrained`, and the neighbour policy when
/// asked for on a one-object preset (`neighbour_tick` as [`neighbour_policy`]'s). `scene` is the
/// preset's scene, loaded once by the caller, which needs it too.
pub fn probe_preset(
    preset: &crate::preset::Preset,
    scene: &paprl_env::scene::SceneSpec,
    opts: &ProbeOptions,
    pretrained: &dyn Fn(ClassName) -> Option<Mlp>,
    neighbour_tick: &(dyn Fn() + Sync),
) -> Result<ProbeReport, LabError> {
    let t0 = std::time::Instant::now();
    preset.check_against(scene.slots.len())?;
    let slots = crate::experiment::final_slots(preset, scene.slots.len());
    let template = Template::new(scene, &slots);
    let window = (preset.episodes.saturating_sub(preset.last), preset.episodes);
    let seeds = preset.seed_list();
    let sensitivity = seeds
        .iter()
        .filter(|_| opts.sensitivity)
        .map(|&s| {
            let perturb =
                Perturbation { action_noise: opts.action_noise, start_shift: opts.start_shift, trials: opts.trials };
            let r = sensitivity(&template, s, window.0..window.1, preset.oracle_budget.max(1), &perturb, opts.threads);
            (s, r)
        })
        .collect();
    let tuning = crate::experiment::TUNING_SEEDS[0];
    let fits = if opts.fits {
        fits(&template, tuning, opts.fit_episodes, preset.learn.hidden, opts.fit_epochs, opts.threads, pretrained)?
    } else {
        Vec::new()
    };
    let neighbours = match &opts.neighbours {
        Some(n) if template.objects.len() == 1 => {
            Some(neighbour_policy(&template, tuning, n, &seeds, window.0..window.1, opts.threads, neighbour_tick)?)
        }
        _ => None,
    };
    Ok(ProbeReport {
        preset: preset.name.clone(),
        scene: scene.name.clone(),
        objects: template.objects.iter().map(|o| (o.slot, o.class)).collect(),
        seeds,
        window,
        oracle_budget: preset.oracle_budget,
        sensitivity,
        fits,
        fit_episodes: opts.fit_episodes,
        neighbours,
        seconds: t0.elapsed().as_secs_f64(),
        commit: crate::experiment::commit(),
    })
}

/// Loads a class transition model from its tensors (a pre-trained one, `transition.*`).
pub fn transition_model(tensors: &[paprl_agent::model::NamedTensor], hidden: usize) -> Result<Mlp, LabError> {
    let kind = paprl_core::ModelKind::Transition;
    let mut m = Mlp::new(
        Arch { input: kind.input_dim(), hidden, output: kind.output_dim() },
        paprl_agent::pretrain::LR,
        &mut seed::rng(0, seed::stream::PLACEHOLDER, 0),
    )
    .map_err(paprl_agent::AgentError::from)?;
    let map = tensors.iter().map(|t| (t.name.clone(), t.clone())).collect();
    m.import(kind.prefix(), &map, false)?;
    Ok(m)
}

#[cfg(test)]
mod tests {
    use super::*;
    use paprl_env::scene::builtin;

    #[test]
    fn grids_cover_the_box_and_par_map_keeps_order() {
        let g = action_grid(ClassName::ArcWall, 4);
        assert_eq!(g.len(), 4 * 4 * 9);
        assert_eq!(g[0], vec![0.4, 0.4, -50.0]);
        assert_eq!(g[g.len() - 1], vec![0.9, 0.9, 50.0]);
        assert!(g.iter().any(|a| a[2] == 0.0), "the spin axis has its midpoint");
        let v = par_map(3..40, 3, &|e, _| e * 2);
        assert_eq!(v, (3..40).map(|e| e * 2).collect::<Vec<_>>());
    }

    /// The single-pass references are the two-pass ones, bit for bit: the oracle and the random
    /// policy as `evaluate_range` gives them (on 1 and 3 threads, whose sums run in different
    /// orders) and the sensitivity as `sensitivity` gives it.
    #[test]
    fn one_search_per_episode_gives_the_references_of_two() {
        for (scene, slots) in [("single-arc", vec![0]), ("two-rotating", vec![0, 1])] {
            let t = Template::new(&builtin(scene).unwrap(), &slots);
            let perturb = Perturbation { action_noise: 0.02, start_shift: 0.001, trials: 2 };
            for threads in [1, 3] {
                let one = references_in_one_pass(&t, 5, 7..17, 30, &perturb, threads);
                let r = oracle::evaluate_range(&t, 5, 7..17, 30, threads, &|| {});
                assert_eq!(
                    (one.oracle_mean, one.oracle_basket, one.random_mean, one.random_basket),
                    (r.oracle_mean(), r.oracle_rate(), r.random_mean(), r.random_rate()),
                    "{scene} on {threads} threads"
                );
                assert_eq!(one.sensitivity, sensitivity(&t, 5, 7..17, 30, &perturb, threads));
                assert!(r.random_basket < r.oracle_basket, "{scene}: nothing to tell the policies apart");
            }
        }
    }

    /// Zero noise and zero shift replay the oracle exactly: everything it put in the basket
    /// stays there, and the robust mean equals the oracle's; perturbing leaves the search alone.
    #[test]
    fn sensitivity_without_perturbation_is_the_oracle_itself() {
        let s = builtin("single-rotating").unwrap();
        let t = Template::new(&s, &[0]);
        let none = Perturbation { action_noise: 0.0, start_shift: 0.0, trials: 2 };
        let exact = sensitivity(&t, 3, 0..12, 40, &none, 2);
        assert_eq!(exact.episodes, 12);
        assert!(exact.oracle_basket > 0.3, "the oracle found too little to test with: {exact:?}");
        assert_eq!(exact.kept_under_action_noise, Some(1.0));
        assert_eq!(exact.kept_under_start_shift, Some(1.0));
        assert!((exact.robust_oracle_mean - exact.oracle_mean).abs() < 1e-12);
        let noisy = sensitivity(&t, 3, 0..12, 40, &Perturbation { action_noise: 0.2, start_shift: 0.05, trials: 2 }, 2);
        assert_eq!(noisy.oracle_mean, exact.oracle_mean, "perturbations must not change the search");
    }

    /// With every training state as its neighbourhood the policy is the best constant grid
    /// action of the training episodes; with one, scored on its own training episodes, it is
    /// each episode's best grid action; neither depends on the threads; and it refuses a scene
    /// of two objects.
    #[test]
    fn the_neighbour_policy_spans_the_best_constant_to_each_episodes_best_action() {
        let s = builtin("single-rotating").unwrap();
        let t = Template::new(&s, &[0]);
        let grid = action_grid(ClassName::RotatingWall, 2);
        let opts = |ks: Vec<usize>| NeighbourOptions { train_episodes: 30, grid: 2, ks, ..NeighbourOptions::default() };
        let ticks = std::sync::atomic::AtomicU64::new(0);
        let tick = || {
            ticks.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        };
        let n = neighbour_policy(&t, 100, &opts(vec![1, usize::MAX]), &[3], 0..12, 2, &tick).unwrap();
        assert_eq!(ticks.into_inner(), 30 * grid.len() as u64 + 12, "a tick per simulation and per scored episode");
        assert_eq!(n.actions, grid.len());
        assert_eq!(n.rows.iter().map(|r| r.k).collect::<Vec<_>>(), vec![1, n.train_states]);
        assert!(n.train_states > 20, "too few training episodes reached the wall: {n:?}");
        let mut best = (f64::NEG_INFINITY, 0);
        for (i, a) in grid.iter().enumerate() {
            let (mean, _) = score_constant(&t, std::slice::from_ref(a), &[100], 0..30, 1);
            if mean > best.0 {
                best = (mean, i);
            }
        }
        let (expected, _) = score_constant(&t, std::slice::from_ref(&grid[best.1]), &[3], 0..12, 1);
        assert!((n.rows[1].mean - expected).abs() < 1e-12, "{} against {expected}", n.rows[1].mean);

        let own = neighbour_policy(&t, 100, &opts(vec![1]), &[100], 0..30, 1, &|| {}).unwrap();
        let mut pipeline = PhysicsPipeline::new();
        let per_episode_best = (0..30)
            .map(|e| {
                let draw = BallDraw::for_episode(&s, 100, e);
                grid.iter()
                    .map(|a| run_episode(&t, &draw, &mut pipeline, |_, _| Some(a.clone())).reward)
                    .fold(f64::NEG_INFINITY, f64::max)
            })
            .sum::<f64>()
            / 30.0;
        assert!((own.rows[0].mean - per_episode_best).abs() < 1e-12, "{} against {per_episode_best}", own.rows[0].mean);
        assert!(
            own.rows[0].mean >= best.0,
            "each episode's best action cannot lose to one constant on the same episodes"
        );

        let one_thread = neighbour_policy(&t, 100, &opts(vec![1, usize::MAX]), &[3], 0..12, 1, &|| {}).unwrap();
        assert_eq!(one_thread, n);
        let two = builtin("two-rotating").unwrap();
        let err =
            neighbour_policy(&Template::new(&two, &[0, 1]), 100, &opts(vec![1]), &[3], 0..5, 1, &|| {}).unwrap_err();
        assert!(err.to_string().contains("one-object"), "{err}");
        let none = NeighbourOptions { features: vec![], ..opts(vec![1]) };
        assert!(neighbour_policy(&t, 100, &none, &[3], 0..5, 1, &|| {}).is_err(), "no features is refused");
    }

    /// The equal-data scorer on pairs with a known answer: the reward is 1 where the action's
    /// attribute has the state's sign, so near a positive state the largest grid action pays,
    /// near a negative one the smallest; with every pair as the neighbourhood each grid action
    /// scores the same mean and the earliest wins.
    #[test]
    fn nearest_pairs_choose_the_action_that_paid_near_this_state() {
        let (mut points, mut actions, mut rewards) = (Vec::new(), Vec::new(), Vec::new());
        for i in 0..40 {
            for j in 0..5 {
                let s = if i % 2 == 0 { 1.0 } else { -1.0 } * (1.0 + i as f64 / 40.0);
                let a = -1.0 + 0.5 * j as f64;
                points.push(vec![s]);
                actions.push(vec![a]);
                rewards.push(if a * s > 0.0 { 1.0 } else { 0.0 });
            }
        }
        let grid = vec![vec![-1.0], vec![0.0], vec![1.0]];
        let n = points.len();
        assert_eq!(nearest_pairs_choice(&points, &actions, &rewards, &[1.2], &grid, &[1, 5, n]), vec![2, 2, 0]);
        assert_eq!(nearest_pairs_choice(&points, &actions, &rewards, &[-1.2], &grid, &[1, 5]), vec![0, 0]);
        // Only the nearest pair counts at k = 1: a lone paying pair at the query decides it.
        let mut lone = rewards.clone();
        lone.iter_mut().for_each(|r| *r = 0.0);
        let at = points.iter().zip(&actions).position(|(p, a)| p[0] == 1.2 && a[0] == 0.0).unwrap();
        lone[at] = 1.0;
        assert_eq!(nearest_pairs_choice(&points, &actions, &lone, &[1.2], &grid, &[1]), vec![1]);
    }

    /// The equal-data neighbour policy simulates one action per training episode, leaves out
    /// the k of all (where every grid action would score alike), and does not depend on the
    /// threads.
    #[test]
    fn the_one_action_neighbour_policy_sees_what_a_run_sees() {
        let s = builtin("single-rotating").unwrap();
        let t = Template::new(&s, &[0]);
        let opts = NeighbourOptions {
            train_episodes: 60,
            grid: 2,
            ks: vec![1, 5, usize::MAX],
            data: NeighbourData::OneAction,
            ..NeighbourOptions::default()
        };
        let ticks = std::sync::atomic::AtomicU64::new(0);
        let tick = || {
            ticks.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        };
        let two = neighbour_policy(&t, 100, &opts, &[3], 0..12, 2, &tick).unwrap();
        assert_eq!(ticks.into_inner(), 60 + 12, "one simulation per training episode and one per scored episode");
        assert_eq!(two.data, NeighbourData::OneAction);
        assert_eq!(two.rows.iter().map(|r| r.k).collect::<Vec<_>>(), vec![1, 5]);
        assert!(two.train_states > 40, "too few training episodes reached the wall: {two:?}");
        assert_eq!(neighbour_policy(&t, 100, &opts, &[3], 0..12, 1, &|| {}).unwrap(), two);
        let every_action = NeighbourOptions { data: NeighbourData::EveryAction, ..opts };
        let every = neighbour_policy(&t, 100, &every_action, &[3], 0..12, 2, &|| {}).unwrap();
        assert_ne!(every.rows, two.rows, "the two kinds of data give the same policy");
    }

    /// The constant search returns a grid point at least as good as the box's midpoint, and
    /// scores it reproducibly.
    #[test]
    fn the_best_constant_beats_the_midpoint() {
        let s = builtin("single-rotating").unwrap();
        let t = Template::new(&s, &[0]);
        let c = best_constant(&t, &[100], 30, 2, 2, |_, _| {});
        assert_eq!(c.evaluated, 1 + 2 * 2 * 5);
        let (mid, _) = score_constant(&t, &[ClassName::RotatingWall.action_box().midpoint()], &[100], 0..30, 2);
        assert!(c.tuning_mean >= mid, "{} < midpoint {mid}", c.tuning_mean);
        assert_eq!(score_constant(&t, &c.actions, &[100], 0..30, 1).0, c.tuning_mean);
    }
}
