//! A preset's phases (the stretches between joins and leaves) and each method's summary per
//! phase.

use std::collections::BTreeMap;
use std::path::Path;

use paprl_env::scene::SceneSpec;
use serde::Serialize;

use super::reference::{WindowMeans, window_means};
use super::summary::{MethodSummary, Ordering, orderings, stats_seed};
use crate::error::LabError;
use crate::preset::{ExpMethod, Preset};
use crate::stats::{self, Estimate};

/// A stretch of a run with a fixed membership: between two scheduled changes.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Phase {
    pub start: u64,
    pub end: u64,
    pub slots: Vec<usize>,
}

/// The phases of a preset (one when nothing joins or leaves).
pub fn phases(preset: &Preset, slots: usize) -> Vec<Phase> {
    let mut filled = preset.initial_slots(slots);
    filled.sort_unstable();
    let mut out = Vec::new();
    let mut start = 0;
    for c in &preset.schedule {
        if c.after > start {
            out.push(Phase { start, end: c.after, slots: filled.clone() });
            start = c.after;
        }
        filled.retain(|s| !c.leave.contains(s));
        filled.extend(&c.join);
        filled.sort_unstable();
    }
    out.push(Phase { start, end: preset.episodes, slots: filled });
    out
}

/// One method's per-episode rewards, per seed (in seed order).
pub type SeedCurves = Vec<(u64, Vec<f64>)>;

/// One method within one phase.
#[derive(Clone, Debug, Serialize)]
pub struct PhaseMethod {
    pub method: ExpMethod,
    pub mean_per_seed: Vec<f64>,
    pub mean: Estimate,
    pub normalised: Option<Estimate>,
}

/// Statistics over the last episodes of one phase, with the oracle and random references of
/// that phase's membership on the same episodes.
#[derive(Clone, Debug, Serialize)]
pub struct PhaseSummary {
    pub phase: Phase,
    /// The episodes averaged: the last `min(preset.last, phase length / 2)` of the phase.
    pub window: (u64, u64),
    pub oracle_mean: Option<f64>,
    /// The oracle's mean over the window per world seed, in seed order (empty without an
    /// oracle reference).
    pub oracle_per_seed: Vec<f64>,
    pub random_mean: Option<f64>,
    pub methods: Vec<PhaseMethod>,
    pub orderings: Vec<Ordering>,
}

/// Per-phase statistics of a preset with a schedule; `curves` per method (per seed, in seed
/// order) and the references computed per phase and seed (cached like the final window's).
pub fn phase_summaries(
    preset: &Preset,
    scene: &SceneSpec,
    curves: &[(ExpMethod, SeedCurves)],
    cache_dir: &Path,
    threads: usize,
) -> Result<Vec<PhaseSummary>, LabError> {
    let mut out = Vec::new();
    for phase in phases(preset, scene.slots.len()) {
        let len = phase.end - phase.start;
        let window = (phase.end - preset.last.min(len / 2).max(1), phase.end);
        let mut refs = BTreeMap::new();
        if preset.oracle_budget > 0 {
            for s in preset.seed_list() {
                let r =
                    window_means(scene, &phase.slots, s, window.0..window.1, preset.oracle_budget, cache_dir, threads)?;
                refs.insert(s, r);
            }
        }
        let mut methods = Vec::new();
        for (m, per_seed) in curves {
            let means: Vec<f64> = per_seed
                .iter()
                .map(|(_, c)| stats::mean(&c[(window.0 as usize).min(c.len())..(window.1 as usize).min(c.len())]))
                .collect();
            let norm: Vec<f64> = per_seed
                .iter()
                .zip(&means)
                .filter_map(|((s, _), &v)| refs.get(s).map(|r| stats::normalised(v, r.random_mean, r.oracle_mean)))
                .collect();
            let rng = stats_seed(*m);
            methods.push(PhaseMethod {
                method: *m,
                mean: stats::bootstrap(&means, stats::mean, rng),
                normalised: (!norm.is_empty() && norm.len() == means.len())
                    .then(|| stats::bootstrap(&norm, stats::mean, rng)),
                mean_per_seed: means,
            });
        }
        let mean_ref = |f: fn(&WindowMeans) -> f64| {
            (!refs.is_empty()).then(|| refs.values().map(f).sum::<f64>() / refs.len() as f64)
        };
        let as_summaries: Vec<MethodSummary> = methods
            .iter()
            .map(|p| MethodSummary {
                method: p.method,
                seeds: preset.seed_list(),
                final_mean_per_seed: p.mean_per_seed.clone(),
                final_mean: p.mean,
                final_iqm: p.mean,
                normalised: None,
                normalised_robust: None,
                episodes_to_80pct_oracle: None,
                episodes_to_80pct_per_seed: Vec::new(),
                seeds_reaching_80pct: 0,
            })
            .collect();
        out.push(PhaseSummary {
            oracle_mean: mean_ref(|r| r.oracle_mean),
            oracle_per_seed: refs.values().map(|r| r.oracle_mean).collect(),
            random_mean: mean_ref(|r| r.random_mean),
            orderings: orderings(&as_summaries),
            phase,
            window,
            methods,
        });
    }
    Ok(out)
}
