//! Probes of a scene that say how much of the oracle a policy of the observed state can hope to
//! recover, and why the learned models miss where they do:
//! - **sensitivity**: the oracle's best actions replayed under small uniform action noise (the
//!   "robust oracle") and with the ball's start moved by a millimetre and a millimetre per
//!   second — a scene whose successes vanish under either has no learnable policy;
//! - **the δ-robust oracle**: per episode, the actions with the best mean reward over a box of
//!   starts ±δ around the ball's (δ swept), beside the clairvoyant oracle — what a policy that
//!   cannot resolve the start finer than δ could earn;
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
//! One probe a file under `probe/` (`sensitivity`, `constant`, `fits`, `neighbours`, with the
//! parallel map they share in `parallel`); this file runs the probes a preset asks for.
//!
//! Every draw comes from `seed::stream::PROBE`, keyed by episode, so a probe is reproducible and
//! independent of the thread count.

use paprl_agent::model::{Arch, Mlp};
use paprl_core::{ClassName, seed};
use paprl_env::template::Template;
use serde::{Deserialize, Serialize};

use crate::error::LabError;

mod constant;
mod fits;
mod markdown;
mod neighbours;
mod parallel;
mod robust;
mod sensitivity;
pub use constant::*;
pub use fits::*;
pub use markdown::*;
pub use neighbours::*;
pub use robust::*;
pub use sensitivity::*;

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
    /// Per reported seed, one figure per δ, when asked for.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub robust: Vec<(u64, Vec<DeltaRobust>)>,
    pub seconds: f64,
    pub commit: String,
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
    pub robust: Option<RobustOptions>,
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
            robust: None,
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
    let robust = match &opts.robust {
        Some(o) => {
            let end = o.episodes.map_or(window.1, |n| (window.0 + n).min(window.1));
            let budget = preset.oracle_budget.max(1);
            seeds.iter().map(|&s| (s, delta_robust(&template, s, window.0..end, budget, o, opts.threads))).collect()
        }
        None => Vec::new(),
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
        robust,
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
    use super::neighbours::nearest_pairs_choice;
    use super::parallel::par_map;
    use super::*;
    use paprl_env::ball::BallDraw;
    use paprl_env::episode::run_episode;
    use paprl_env::oracle;
    use paprl_env::scene::builtin;
    use rapier2d::prelude::PhysicsPipeline;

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

    /// The grid's shared-prefix scores are `score_constant` of each trial, bit for bit, for
    /// every object of scenes with two, four and eight walls (later walls of a cascade often
    /// never decide: those episodes score alike for every point), and on two seeds at once.
    #[test]
    fn grid_scores_from_a_shared_prefix_equal_scoring_each_trial() {
        for (scene, grid) in [("two-rotating", 2), ("mixed", 2), ("cascade-4", 1), ("cascade-8", 1)] {
            let s = builtin(scene).unwrap();
            let t = Template::new(&s, &(0..s.slots.len()).collect::<Vec<_>>());
            // Not the midpoints: held actions that differ from object to object.
            let held: Vec<Vec<f64>> = t
                .objects
                .iter()
                .enumerate()
                .map(|(i, o)| {
                    let g = action_grid(o.class, 2);
                    g[(i * 5) % g.len()].clone()
                })
                .collect();
            let mut differs = false;
            for k in 0..t.objects.len() {
                let points = action_grid(t.objects[k].class, grid);
                let shared = score_object_grid(&t, &held, k, &points, &[100, 101], 0..12, 2);
                assert_eq!(shared.len(), points.len());
                for (a, got) in points.iter().zip(&shared) {
                    let mut trial = held.clone();
                    trial[k] = a.clone();
                    let want = score_constant(&t, &trial, &[100, 101], 0..12, 1);
                    assert_eq!(got.0.to_bits(), want.0.to_bits(), "{scene}, object {k}, {a:?}: mean reward");
                    assert_eq!(got.1.to_bits(), want.1.to_bits(), "{scene}, object {k}, {a:?}: basket rate");
                }
                differs |= shared.iter().any(|x| x.0 != shared[0].0);
            }
            assert!(differs, "{scene}: every point scored alike, so nothing was compared");
        }
    }
}
