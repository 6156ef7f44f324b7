//! Each method's summary over its seeds (final means, intervals, episodes to a threshold) and
//! the orderings of methods the claims are read from.

use std::collections::BTreeMap;

use serde::Serialize;

use super::reference::Reference;
use crate::preset::ExpMethod;
use crate::stats::{self, Estimate};

/// One method's statistics over seeds.
#[derive(Clone, Debug, Serialize)]
pub struct MethodSummary {
    pub method: ExpMethod,
    pub seeds: Vec<u64>,
    /// Mean reward over the final window, per seed.
    pub final_mean_per_seed: Vec<f64>,
    pub final_mean: Estimate,
    pub final_iqm: Estimate,
    pub normalised: Option<Estimate>,
    /// `(method − random) / (robust oracle − random)`: the share of what a policy that cannot
    /// place actions finer than ±2 % could get.
    pub normalised_robust: Option<Estimate>,
    /// Episodes until the 100-episode moving average reaches 80 % of the oracle's mean reward;
    /// seeds that never reach it count as the whole run.
    pub episodes_to_80pct_oracle: Option<Estimate>,
    /// The same per seed (in `seeds`' order), for paired comparisons; empty without references.
    pub episodes_to_80pct_per_seed: Vec<f64>,
    pub seeds_reaching_80pct: usize,
}

/// The moving-average window of curves and of the time-to-target statistic.
pub const SMOOTHING: usize = 100;

/// Statistics of one method from its per-seed curves and the per-seed references.
pub fn summarise(
    method: ExpMethod,
    curves: &[(u64, Vec<f64>)],
    last: usize,
    refs: &BTreeMap<u64, Reference>,
) -> MethodSummary {
    let seeds: Vec<u64> = curves.iter().map(|(s, _)| *s).collect();
    let finals: Vec<f64> = curves.iter().map(|(_, c)| stats::mean(&c[c.len().saturating_sub(last)..])).collect();
    let rng = stats_seed(method);
    let (mut norm, mut robust, mut times, mut reached) = (Vec::new(), Vec::new(), Vec::new(), 0);
    for ((s, c), f) in curves.iter().zip(&finals) {
        if let Some(r) = refs.get(s) {
            norm.push(stats::normalised(*f, r.random_mean, r.oracle_mean));
            robust.push(stats::normalised(*f, r.random_mean, r.robust_oracle_mean));
            let (t, got_there) = stats::episodes_to_reach_censored(c, SMOOTHING, 0.8 * r.oracle_mean);
            times.push(t);
            reached += usize::from(got_there);
        }
    }
    let complete = !curves.is_empty() && norm.len() == curves.len();
    MethodSummary {
        method,
        seeds,
        final_mean: stats::bootstrap(&finals, stats::mean, rng),
        final_iqm: stats::bootstrap(&finals, stats::iqm, rng),
        normalised: complete.then(|| stats::bootstrap(&norm, stats::mean, rng)),
        normalised_robust: complete.then(|| stats::bootstrap(&robust, stats::mean, rng)),
        episodes_to_80pct_oracle: complete.then(|| stats::bootstrap(&times, stats::mean, rng)),
        seeds_reaching_80pct: reached,
        episodes_to_80pct_per_seed: if complete { times } else { Vec::new() },
        final_mean_per_seed: finals,
    }
}

/// A fixed bootstrap seed per method, so a summary is reproducible.
pub(crate) fn stats_seed(method: ExpMethod) -> u64 {
    method as u64 + 1
}

/// Two methods compared over their final-window means: `P(a > b)` with its interval, and,
/// when both ran the same world seeds, the paired difference `a − b` per seed.
#[derive(Clone, Debug, Serialize)]
pub struct Ordering {
    pub better: ExpMethod,
    pub worse: ExpMethod,
    pub probability_of_improvement: Estimate,
    /// Mean of `a − b` over the shared seeds, with its paired-bootstrap interval.
    pub paired_difference: Option<Estimate>,
    /// Mean of `a − b` of the episodes to 80 % of the oracle over the shared seeds (negative:
    /// `a` gets there sooner), with its paired-bootstrap interval; seeds that never get there
    /// count the whole run, as in [`MethodSummary::episodes_to_80pct_oracle`].
    pub paired_episodes_to_80pct: Option<Estimate>,
}

/// The paper's claimed orderings among the methods present.
pub fn orderings(summaries: &[MethodSummary]) -> Vec<Ordering> {
    let order = [ExpMethod::PapOffline, ExpMethod::PapOnline, ExpMethod::PapFresh, ExpMethod::Dqn, ExpMethod::Random];
    let mut out = Vec::new();
    for (i, &a) in order.iter().enumerate() {
        for &b in &order[i + 1..] {
            let (Some(x), Some(y)) =
                (summaries.iter().find(|s| s.method == a), summaries.iter().find(|s| s.method == b))
            else {
                continue;
            };
            let paired = !x.seeds.is_empty() && x.seeds == y.seeds;
            out.push(Ordering {
                better: a,
                worse: b,
                probability_of_improvement: stats::probability_of_improvement_ci(
                    &x.final_mean_per_seed,
                    &y.final_mean_per_seed,
                    7,
                ),
                paired_difference: paired
                    .then(|| stats::paired_difference(&x.final_mean_per_seed, &y.final_mean_per_seed, 7)),
                paired_episodes_to_80pct: (paired
                    && !x.episodes_to_80pct_per_seed.is_empty()
                    && x.episodes_to_80pct_per_seed.len() == y.episodes_to_80pct_per_seed.len())
                .then(|| stats::paired_difference(&x.episodes_to_80pct_per_seed, &y.episodes_to_80pct_per_seed, 7)),
            });
        }
    }
    out
}
