//! The neighbour policy: no model, every grid action simulated on each training episode, each
//! held-out episode acting as its nearest training states did best (and its equal-data form).

use std::ops::Range;

use paprl_core::features::{STATE_DIM, STATE_NAMES};
use paprl_core::seed;
use paprl_env::ball::BallDraw;
use paprl_env::template::Template;
use rapier2d::prelude::PhysicsPipeline;
use serde::{Deserialize, Serialize};

use super::constant::action_grid;
use super::parallel::par_map;
use crate::error::LabError;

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
pub(crate) fn nearest_pairs_choice(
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
    let state_scale = Normalizer::over(&states);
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
            let action_scale = Normalizer::over(&taken);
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
struct Normalizer {
    mean: Vec<f64>,
    scale: Vec<f64>,
}

impl Normalizer {
    fn over(rows: &[Vec<f64>]) -> Normalizer {
        let n = rows.len().max(1) as f64;
        let cols = rows.first().map_or(0, Vec::len);
        let (mean, scale) = (0..cols)
            .map(|j| {
                let m = rows.iter().map(|r| r[j]).sum::<f64>() / n;
                let v = rows.iter().map(|r| (r[j] - m).powi(2)).sum::<f64>() / n;
                (m, if v > 1e-18 { 1.0 / v.sqrt() } else { 0.0 })
            })
            .unzip();
        Normalizer { mean, scale }
    }

    fn apply(&self, row: &[f64]) -> Vec<f64> {
        row.iter().zip(self.mean.iter().zip(&self.scale)).map(|(x, (m, s))| (x - m) * s).collect()
    }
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
