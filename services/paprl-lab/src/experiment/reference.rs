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
    let path = cache_dir.join(window_key("oracle", scene, slots, seed, &range, budget));
    if let Some(r) = read_cached::<Reference>(&path) {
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
    write_cached(&path, &reference)?;
    Ok(reference)
}

/// A window's cache file name: what it is, the scene (by [`scene_key`]), seed, episodes, budget
/// and membership.
fn window_key(
    what: &str,
    scene: &SceneSpec,
    slots: &[usize],
    seed: u64,
    range: &std::ops::Range<u64>,
    budget: usize,
) -> String {
    format!(
        "{what}-{}-seed{seed}-{}-{}-b{budget}-s{}.json",
        scene_key(scene),
        range.start,
        range.end,
        slots.iter().map(|s| s.to_string()).collect::<Vec<_>>().join("_")
    )
}

/// A cached JSON file, when it exists and parses.
fn read_cached<T: serde::de::DeserializeOwned>(path: &Path) -> Option<T> {
    serde_json::from_str(&std::fs::read_to_string(path).ok()?).ok()
}

/// Writes `value` as the cache file `path` (its directory made when missing), atomically.
fn write_cached<T: Serialize>(path: &Path, value: &T) -> Result<(), LabError> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(LabError::io(format!("creating {}", dir.display())))?;
    }
    let json = serde_json::to_string_pretty(value).map_err(|e| LabError::Preset(e.to_string()))?;
    write_atomic(path, &json)
}

/// The oracle's and uniform-random actions' mean rewards on a phase's window: what a phase's
/// summary uses of the references.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct WindowMeans {
    pub oracle_mean: f64,
    pub random_mean: f64,
    pub seconds: f64,
}

/// [`WindowMeans`] of `slots` on episodes `range` of `seed`: from the full reference when one is
/// cached for that window (the final phase's window is the final window), else from the oracle's
/// search and the random actions alone — the same two means, bit for bit, without the perturbed
/// replays that only the final window reports — cached apart from the full references.
pub fn window_means(
    scene: &SceneSpec,
    slots: &[usize],
    seed: u64,
    range: std::ops::Range<u64>,
    budget: usize,
    cache_dir: &Path,
    threads: usize,
) -> Result<WindowMeans, LabError> {
    if let Some(r) = read_cached::<Reference>(&cache_dir.join(window_key("oracle", scene, slots, seed, &range, budget)))
    {
        return Ok(WindowMeans { oracle_mean: r.oracle_mean, random_mean: r.random_mean, seconds: r.seconds });
    }
    let path = cache_dir.join(window_key("window-means", scene, slots, seed, &range, budget));
    if let Some(m) = read_cached::<WindowMeans>(&path) {
        return Ok(m);
    }
    let t0 = std::time::Instant::now();
    let template = Template::new(scene, slots);
    let none = crate::probe::Perturbation { action_noise: ROBUST_NOISE, start_shift: START_SHIFT, trials: 0 };
    let r = crate::probe::references_in_one_pass(&template, seed, range, budget, &none, threads);
    let m = WindowMeans { oracle_mean: r.oracle_mean, random_mean: r.random_mean, seconds: t0.elapsed().as_secs_f64() };
    write_cached(&path, &m)?;
    Ok(m)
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
    if let Some(r) = read_cached::<ConstantReference>(&path) {
        return Ok(r);
    }
    let t0 = std::time::Instant::now();
    let template = Template::new(scene, &slots);
    // The search depends on the scene, the membership and the tuning set-up alone, so presets
    // that share those (`fig3-two-rotating`, `transfer`, `transfer-new-scene`) share it; only
    // the scoring on each preset's seeds and window is their own.
    let search_path = cache_dir.join(format!(
        "constant-search-{}-s{}-t{}x{tuning_episodes}-g{grid}.json",
        scene_key(scene),
        slots.iter().map(|s| s.to_string()).collect::<Vec<_>>().join("_"),
        TUNING_SEEDS.iter().map(|s| s.to_string()).collect::<Vec<_>>().join("_"),
    ));
    let constant = match read_cached::<crate::probe::Constant>(&search_path) {
        Some(c) => c,
        None => {
            let c = crate::probe::best_constant(&template, &TUNING_SEEDS, tuning_episodes, grid, threads, |_, _| {});
            write_cached(&search_path, &c)?;
            c
        }
    };
    let per_seed = preset
        .seed_list()
        .into_iter()
        .map(|s| (s, crate::probe::score_constant(&template, &constant.actions, &[s], first..end, threads)))
        .collect();
    let r = ConstantReference { constant, per_seed, seconds: t0.elapsed().as_secs_f64() };
    write_cached(&path, &r)?;
    Ok(r)
}

/// One reference figure averaged over the world seeds.
pub(crate) fn reference_mean(references: &BTreeMap<u64, Reference>, f: impl Fn(&Reference) -> f64) -> f64 {
    references.values().map(f).sum::<f64>() / references.len().max(1) as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two presets of one scene and membership but other windows and seeds share one search and
    /// score it on their own episodes: the second finds the first's search in the cache (a
    /// marked copy of it comes back) and writes its own scores.
    #[test]
    fn presets_of_one_scene_share_the_constant_search_and_score_it_on_their_own_window() {
        let dir = tempfile::tempdir().unwrap();
        let opts = Options {
            cache: dir.path().to_path_buf(),
            jobs: 2,
            tuning_episodes: 3,
            constant_grid: 1,
            ..Options::new(dir.path().join("out"))
        };
        let scene = SceneSpec::load("two-rotating").unwrap();
        let mut first = Preset::builtin("fig3-two-rotating").unwrap();
        (first.episodes, first.last, first.seeds) = (20, 10, 2);
        let a = constant_reference(&first, &scene, &opts).unwrap();
        let searches: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.file_name().unwrap().to_string_lossy().starts_with("constant-search-"))
            .collect();
        assert_eq!(searches.len(), 1, "{searches:?}");
        let mut marked: crate::probe::Constant =
            serde_json::from_str(&std::fs::read_to_string(&searches[0]).unwrap()).unwrap();
        assert_eq!(marked, a.constant);
        marked.evaluated = 123_456;
        std::fs::write(&searches[0], serde_json::to_string(&marked).unwrap()).unwrap();
        let mut second = first.clone();
        (second.episodes, second.last, second.seeds) = (14, 7, 3);
        let b = constant_reference(&second, &scene, &opts).unwrap();
        assert_eq!(b.constant, marked, "the second preset searched again");
        let want: BTreeMap<u64, (f64, f64)> = (0..3)
            .map(|s| {
                let t = Template::new(&scene, &[0, 1]);
                (s, crate::probe::score_constant(&t, &marked.actions, &[s], 7..14, 1))
            })
            .collect();
        assert_eq!(b.per_seed, want);
        assert_ne!(a.per_seed, b.per_seed);
    }

    /// A phase's window computed without the perturbed replays has the full reference's oracle
    /// and random means, bit for bit; where the full reference is cached, it is what is read.
    #[test]
    fn a_phase_window_without_replays_has_the_full_references_means() {
        let (light_dir, full_dir) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
        let scene = SceneSpec::load("two-rotating").unwrap();
        for slots in [vec![0], vec![0, 1]] {
            let light = window_means(&scene, &slots, 3, 10..16, 20, light_dir.path(), 2).unwrap();
            let full = window_reference(&scene, &slots, 3, 10..16, 20, full_dir.path(), 2).unwrap();
            assert_eq!(light.oracle_mean.to_bits(), full.oracle_mean.to_bits(), "{slots:?}");
            assert_eq!(light.random_mean.to_bits(), full.random_mean.to_bits(), "{slots:?}");
            let read = window_means(&scene, &slots, 3, 10..16, 20, full_dir.path(), 2).unwrap();
            assert_eq!(read.seconds, full.seconds, "{slots:?}: the cached full reference was not the one read");
        }
        let names = |d: &Path| -> Vec<String> {
            std::fs::read_dir(d).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect()
        };
        assert!(names(full_dir.path()).iter().all(|n| n.starts_with("oracle-")), "{:?}", names(full_dir.path()));
        assert!(
            names(light_dir.path()).iter().all(|n| n.starts_with("window-means-")),
            "{:?}",
            names(light_dir.path())
        );
    }
}
