//! The reference lines of a preset's plots and tables: the oracle (clairvoyant, robust and
//! start-shifted), random actions and the best constant action, on the same episodes as the
//! runs, cached on disk by scene and window.

use std::collections::BTreeMap;
use std::path::Path;

use paprl_env::scene::SceneSpec;
use paprl_env::template::Template;
use serde::{Deserialize, Serialize};

use super::csv::write_atomic;
use super::options::{Options, TUNING_SEEDS};
use crate::error::LabError;
use crate::preset::Preset;

/// The oracle and random-action references on a run's final window (same world seed, same
/// episodes as the methods).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Reference {
    pub scene: String,
    pub seed: u64,
    pub first: u64,
    pub end: u64,
    pub budget: usize,
    pub slots: Vec<usize>,
    pub oracle_mean: f64,
    pub oracle_basket: f64,
    pub random_mean: f64,
    pub random_basket: f64,
    /// The oracle's actions replayed under ±[`ROBUST_NOISE`] uniform action noise
    /// ([`ROBUST_TRIALS`] replays per episode): what a policy can keep when it cannot place an
    /// action more finely than that.
    pub robust_oracle_mean: f64,
    /// The oracle's actions replayed with the ball's start moved by ±[`START_SHIFT`] (m, m/s).
    pub start_shifted_mean: f64,
    pub seconds: f64,
}

/// Action noise of the robust oracle, as a fraction of each attribute's range.
pub const ROBUST_NOISE: f64 = 0.02;

/// Shift of the ball's start for the start-sensitivity figure, metres and metres per second.
pub const START_SHIFT: f64 = 1e-3;

/// Noisy replays per episode behind the robust oracle.
pub const ROBUST_TRIALS: usize = 4;

/// The slots filled after the last scheduled change (the final window's membership).
pub fn final_slots(preset: &Preset, slots: usize) -> Vec<usize> {
    let mut filled: Vec<usize> = preset.initial_slots(slots);
    for c in &preset.schedule {
        filled.retain(|s| !c.leave.contains(s));
        filled.extend(&c.join);
    }
    filled.sort_unstable();
    filled
}

/// The reference of one world seed on the preset's final window, from `cache_dir` when
/// computed before, else computed on `threads` threads and cached.
pub fn reference(
    preset: &Preset,
    scene: &SceneSpec,
    seed: u64,
    cache_dir: &Path,
    threads: usize,
) -> Result<Reference, LabError> {
    let slots = final_slots(preset, scene.slots.len());
    let (first, end) = (preset.episodes.saturating_sub(preset.last), preset.episodes);
    window_reference(scene, &slots, seed, first..end, preset.oracle_budget, cache_dir, threads)
}

/// A scene's name and a checksum of everything in it, for cache keys: an edited scene file that
/// keeps its name is another scene, and its references must be computed anew.
pub fn scene_key(scene: &SceneSpec) -> String {
    // serde_json writes each f64 exactly and the fields in declaration order, so the same scene
    // always gives the same bytes.
    let bytes = serde_json::to_vec(scene).unwrap_or_default();
    format!("{}-{:08x}", scene.name, crc32fast::hash(&bytes))
}

/// The oracle and random references of `slots` on episodes `range` of `seed`, cached in
/// `cache_dir` keyed by scene, seed, episodes, budget and membership.
pub fn window_reference(
    scene: &SceneSpec,
    slots: &[usize],
    seed: u64,
    range: std::ops::Range<u64>,
    budget: usize,
    cache_dir: &Path,
    threads: usize,
) -> Result<Reference, LabError> {
    let (first, end) = (range.start, range.end);
    let key = format!(
        "oracle-{}-seed{seed}-{first}-{end}-b{budget}-s{}.json",
        scene_key(scene),
        slots.iter().map(|s| s.to_string()).collect::<Vec<_>>().join("_")
    );
    let path = cache_dir.join(key);
    if let Ok(text) = std::fs::read_to_string(&path)
        && let Ok(r) = serde_json::from_str::<Reference>(&text)
    {
        return Ok(r);
    }
    let t0 = std::time::Instant::now();
    let template = Template::new(scene, slots);
    let perturb =
        crate::probe::Perturbation { action_noise: ROBUST_NOISE, start_shift: START_SHIFT, trials: ROBUST_TRIALS };
    // One oracle search per episode serves the oracle, the random policy and the robust oracle.
    let r = crate::probe::references_in_one_pass(&template, seed, first..end, budget, &perturb, threads);
    let reference = Reference {
        scene: scene.name.clone(),
        seed,
        first,
        end,
        budget,
        slots: slots.to_vec(),
        oracle_mean: r.oracle_mean,
        oracle_basket: r.oracle_basket,
        random_mean: r.random_mean,
        random_basket: r.random_basket,
        robust_oracle_mean: r.sensitivity.robust_oracle_mean,
        start_shifted_mean: r.sensitivity.start_shifted_mean,
        seconds: t0.elapsed().as_secs_f64(),
    };
    std::fs::create_dir_all(cache_dir).map_err(LabError::io(format!("creating {}", cache_dir.display())))?;
    let json = serde_json::to_string_pretty(&reference).map_err(|e| LabError::Preset(e.to_string()))?;
    write_atomic(&path, &json)?;
    Ok(reference)
}

/// The best constant action (found on [`TUNING_SEEDS`]) scored on each reported seed's final
/// window: a policy that beats it has learned something of the ball's state.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ConstantReference {
    pub constant: crate::probe::Constant,
    /// Per reported seed: mean reward and basket rate over the final window.
    pub per_seed: BTreeMap<u64, (f64, f64)>,
    pub seconds: f64,
}

impl ConstantReference {
    pub fn mean(&self) -> f64 {
        self.per_seed.values().map(|v| v.0).sum::<f64>() / self.per_seed.len().max(1) as f64
    }
}

/// The constant reference of a preset, from `cache_dir` when computed before (keyed by scene,
/// final membership, tuning set-up, reported seeds and window).
pub fn constant_reference(preset: &Preset, scene: &SceneSpec, opts: &Options) -> Result<ConstantReference, LabError> {
    let (cache_dir, threads, grid, tuning_episodes) =
        (&opts.cache, opts.jobs, opts.constant_grid, opts.tuning_episodes);
    let slots = final_slots(preset, scene.slots.len());
    let (first, end) = (preset.episodes.saturating_sub(preset.last), preset.episodes);
    let key = format!(
        "constant-{}-s{}-t{}x{tuning_episodes}-g{grid}-seeds{}_{}-{first}-{end}.json",
        scene_key(scene),
        slots.iter().map(|s| s.to_string()).collect::<Vec<_>>().join("_"),
        TUNING_SEEDS.iter().map(|s| s.to_string()).collect::<Vec<_>>().join("_"),
        preset.first_seed,
        preset.first_seed + preset.seeds,
    );
    let path = cache_dir.join(key);
    if let Ok(text) = std::fs::read_to_string(&path)
        && let Ok(r) = serde_json::from_str::<ConstantReference>(&text)
    {
        return Ok(r);
    }
    let t0 = std::time::Instant::now();
    let template = Template::new(scene, &slots);
    let constant = crate::probe::best_constant(&template, &TUNING_SEEDS, tuning_episodes, grid, threads, |_, _| {});
    let per_seed = preset
        .seed_list()
        .into_iter()
        .map(|s| (s, crate::probe::score_constant(&template, &constant.actions, &[s], first..end, threads)))
        .collect();
    let r = ConstantReference { constant, per_seed, seconds: t0.elapsed().as_secs_f64() };
    std::fs::create_dir_all(cache_dir).map_err(LabError::io(format!("creating {}", cache_dir.display())))?;
    let json = serde_json::to_string_pretty(&r).map_err(|e| LabError::Preset(e.to_string()))?;
    write_atomic(&path, &json)?;
    Ok(r)
}

/// One reference figure averaged over the world seeds.
pub(crate) fn reference_mean(references: &BTreeMap<u64, Reference>, f: impl Fn(&Reference) -> f64) -> f64 {
    references.values().map(f).sum::<f64>() / references.len().max(1) as f64
}
