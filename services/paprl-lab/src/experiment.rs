//! The experiment runner: every (method, seed) run of a preset as a whole world in one process
//! — the env's episode loop with every agent called directly, objects joining and leaving at the
//! preset's episodes, newcomers inheriting their class's latest models from the in-memory class
//! store (`paprl_agent::class_models::MemoryStore`, the registry's rules shared, not copied;
//! objects publish on the `publish_every` cadence and when they leave) — and its outputs: one CSV row per episode and
//! object, the oracle and random references on the same episodes (cached on disk), and the
//! summary statistics (`stats.rs`) as JSON.
//!
//! One concept a file under `experiment/`: one in-process run
//! (`in_process`), the CSV files (`csv`), the reference lines (`reference`), phases
//! (`phase`), what each membership change does (`change`), the plots (`figures`), method summaries and orderings (`summary`), run options (`options`), the printed
//! and Markdown tables (`tables`); this file
//! runs a whole preset and writes its report.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use paprl_agent::config::LearnConfig;
use paprl_agent::model::NamedTensor;
use paprl_core::ClassName;
use paprl_core::features::{STATE_DIM, STATE_NAMES};
use paprl_env::scene::SceneSpec;
use paprl_proto::v1::EpisodeResult;
use serde::Serialize;

use crate::error::LabError;
use crate::preset::{ExpMethod, Preset};
use crate::stats;

mod change;
mod csv;
mod figures;
pub(crate) mod in_process;
mod options;
mod phase;
mod reference;
mod summary;
mod tables;

pub use change::*;
pub use csv::*;
pub use figures::*;
pub use in_process::*;
pub use options::*;
pub use phase::*;
pub use reference::*;
pub use summary::*;
pub use tables::*;

/// Where a run's CSV goes: `{dir}/{preset}__{method}__{seed}.csv` (cleanrl's naming).
pub fn run_path(dir: &Path, preset: &str, method: ExpMethod, seed: u64) -> PathBuf {
    dir.join(format!("{preset}__{method}__{seed}.csv"))
}

/// What a preset run produced.
#[derive(Clone, Debug, Serialize)]
pub struct PresetReport {
    pub preset: Preset,
    pub commit: String,
    pub jobs: usize,
    /// Seconds spent pre-training class transition models (PaP-offline), not counted as episodes.
    pub pretrain_seconds: f64,
    /// Seconds spent on the oracle and random references (0 when all were cached).
    pub reference_seconds: f64,
    /// Runs this invocation ran (the others had finished before and were only summarised).
    pub runs_this_pass: usize,
    /// Seconds spent running episodes, and the episodes run then: this pass's, or, when it ran
    /// nothing, those of the pass that ran them (read back from the earlier `summary.json`).
    pub run_seconds: f64,
    pub episodes_run: u64,
    pub references: BTreeMap<u64, Reference>,
    /// The best constant action on the same episodes (absent without an oracle reference).
    pub constant: Option<ConstantReference>,
    /// With a schedule: statistics per phase of fixed membership (the final window's alone
    /// describes only the world after the last change).
    pub phases: Vec<PhaseSummary>,
    /// With a schedule: the episodes after each change against those before, and the methods
    /// compared there on the same seeds.
    pub changes: Vec<ChangeSummary>,
    pub methods: Vec<MethodSummary>,
    pub orderings: Vec<Ordering>,
}

impl PresetReport {
    /// Episodes per second over the runs that ran.
    pub fn episodes_per_second(&self) -> f64 {
        self.episodes_run as f64 / self.run_seconds.max(1e-9)
    }

    /// One reference figure (`|r| r.oracle_mean`, …) averaged over the world seeds: the value
    /// the plot's line and the results table show.
    pub fn reference_mean(&self, f: impl Fn(&Reference) -> f64) -> f64 {
        reference_mean(&self.references, f)
    }
}

/// `(run_seconds, episodes_run)` of an earlier summary, when it ran episodes.
fn previous_timing(path: &Path) -> Option<(f64, u64)> {
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(path).ok()?).ok()?;
    let secs = v.get("run_seconds")?.as_f64()?;
    let eps = v.get("episodes_run")?.as_u64()?;
    (secs > 0.0 && eps > 0).then_some((secs, eps))
}

/// The commit the code was built from, with `-modified` when tracked files differed from it
/// then (recorded by `build.rs`); "unknown (…)" for a build outside a git checkout.
pub fn commit() -> String {
    env!("PAPRL_BUILD_COMMIT").to_string()
}

/// The pre-trained transition model of every class in `scene`, from the cache or trained now
/// (PaP-offline's one-time cost, in the reward-free simulator, seed 0, default size per class).
pub fn pretrained_models(
    scene: &SceneSpec,
    learn: &LearnConfig,
    sizes: &BTreeMap<ClassName, f64>,
    opts: &Options,
) -> Result<(BTreeMap<ClassName, Vec<NamedTensor>>, f64), LabError> {
    let hidden = learn.hidden;
    let hidden_entries = learn.hidden_state_entries()?;
    // A model that sees fewer entries is another model: its own cache file, named by the entries
    // it sees in the state's order (so `e,x` and `x,e` share one).
    let sees = if hidden_entries.is_empty() {
        String::new()
    } else {
        let seen = (0..STATE_DIM).filter(|i| !hidden_entries.contains(i)).map(|i| STATE_NAMES[i]);
        format!("-sees-{}", seen.collect::<Vec<_>>().join("-"))
    };
    let mut out = BTreeMap::new();
    let mut seconds = 0.0;
    let classes: std::collections::BTreeSet<ClassName> = scene.slots.iter().map(|s| s.class).collect();
    for class in classes {
        // A model simulated at another size is another model: its own cache file.
        let size = sizes.get(&class).map_or(String::new(), |r| format!("-size{r}"));
        let spec = crate::pretrain::PretrainSpec {
            class,
            size: sizes.get(&class).copied(),
            episodes: opts.pretrain_episodes,
            epochs: 40,
            hidden,
            seed: 0,
            threads: opts.jobs.max(1),
            hidden_entries: hidden_entries.clone(),
        };
        let path = opts
            .cache
            .join(format!("pretrain-{class}{size}-e{}-h{hidden}-seed{}{sees}.safetensors", spec.episodes, spec.seed));
        if let Ok(f) = paprl_agent::checkpoint::read(&path) {
            let mut t: Vec<NamedTensor> = f.tensors.into_values().collect();
            t.sort_by(|a, b| a.name.cmp(&b.name));
            out.insert(class, t);
            continue;
        }
        let t0 = std::time::Instant::now();
        let m = crate::pretrain::pretrain(&spec, || {})?;
        seconds += t0.elapsed().as_secs_f64();
        std::fs::create_dir_all(&opts.cache).map_err(LabError::io(format!("creating {}", opts.cache.display())))?;
        m.write(&path)?;
        let mut t = m.tensors;
        t.sort_by(|a, b| a.name.cmp(&b.name));
        out.insert(class, t);
    }
    Ok((out, seconds))
}

/// Runs (or skips, when their CSV exists) every method × seed of `preset` on `opts.jobs`
/// threads, computes the references and statistics, writes `summary.json` and the plots.
/// `progress(label, episodes_done_in_that_run)` is called as runs advance; a label that starts
/// with [`STAGE`] announces a stage after the runs (the references), with 0.
pub fn run_preset(
    preset: &Preset,
    opts: &Options,
    progress: &(dyn Fn(&str, u64) + Sync),
) -> Result<PresetReport, LabError> {
    let commit = commit();
    let scene = SceneSpec::load(&preset.scene)?;
    preset.check_against(scene.slots.len())?;
    std::fs::create_dir_all(&opts.out).map_err(LabError::io(format!("creating {}", opts.out.display())))?;
    let (pretrained, pretrain_seconds) = if preset.methods.contains(&ExpMethod::PapOffline) {
        pretrained_models(&scene, &preset.learn, &preset.pretrain_size, opts)?
    } else {
        (BTreeMap::new(), 0.0)
    };
    let seeds = preset.seed_list();
    // The runs still to do, in a queue the workers take from.
    let todo: Vec<(ExpMethod, u64)> = preset
        .methods
        .iter()
        .flat_map(|&m| seeds.iter().map(move |&s| (m, s)))
        .filter(|&(m, s)| opts.force || !run_path(&opts.out, &preset.name, m, s).exists())
        .collect();
    let queue = std::sync::Mutex::new(std::collections::VecDeque::from(todo.clone()));
    let t0 = std::time::Instant::now();
    let failures: Vec<LabError> = std::thread::scope(|s| {
        let workers: Vec<_> = (0..opts.jobs.max(1).min(todo.len().max(1)))
            .map(|_| {
                s.spawn(|| -> Result<(), LabError> {
                    let rt = tokio::runtime::Builder::new_current_thread()
                        .enable_all()
                        .build()
                        .map_err(LabError::io("starting a runtime"))?;
                    loop {
                        let next = queue.lock().unwrap_or_else(|p| p.into_inner()).pop_front();
                        let Some((method, seed)) = next else { return Ok(()) };
                        let label = format!("{}__{method}__{seed}", preset.name);
                        let inputs = RunInputs { preset, scene: &scene, method, seed, pretrained: &pretrained };
                        let on = |r: &EpisodeResult| progress(&label, r.episode + 1);
                        let results = match &opts.distributed {
                            None => rt.block_on(run_in_process(&inputs, on))?,
                            Some(exe) => {
                                let logs = opts.out.join("logs").join(&label);
                                let _ = std::fs::remove_dir_all(&logs);
                                std::fs::create_dir_all(&logs)
                                    .map_err(LabError::io(format!("creating {}", logs.display())))?;
                                rt.block_on(crate::distributed::run_distributed(
                                    &inputs,
                                    exe,
                                    &logs,
                                    opts.placement,
                                    on,
                                ))?
                            }
                        };
                        let csv = format!("{CSV_HEADER}\n{}", csv_rows(&preset.name, method, seed, &results));
                        write_atomic(&run_path(&opts.out, &preset.name, method, seed), &csv)?;
                    }
                })
            })
            .collect();
        workers.into_iter().filter_map(|w| w.join().unwrap_or_else(|p| std::panic::resume_unwind(p)).err()).collect()
    });
    if let Some(e) = failures.into_iter().next() {
        return Err(e);
    }
    let run_seconds = t0.elapsed().as_secs_f64();
    let t1 = std::time::Instant::now();
    let mut references = BTreeMap::new();
    let mut constant = None;
    if preset.oracle_budget > 0 {
        for (i, &seed) in seeds.iter().enumerate() {
            // Up to a minute or more per seed the first time on a new scene (the oracle's
            // search), nothing once cached: say which stage the run is in.
            progress(
                &format!(
                    "{STAGE}references on world seed {seed} ({} of {}; the oracle's search, cached after the first time)",
                    i + 1,
                    seeds.len()
                ),
                0,
            );
            references.insert(seed, reference(preset, &scene, seed, &opts.cache, opts.jobs)?);
        }
        progress(
            &format!("{STAGE}the best constant action (a grid on the tuning seeds, cached after the first time)"),
            0,
        );
        constant = Some(constant_reference(preset, &scene, opts)?);
    }
    // Cached references cost nothing now; what this invocation spent is what is reported.
    let mut methods = Vec::new();
    let mut figure_series = Vec::new();
    let mut all_curves = Vec::new();
    for &m in &preset.methods {
        let curves: Vec<(u64, Vec<f64>)> = seeds
            .iter()
            .map(|&s| Ok((s, read_rewards(&run_path(&opts.out, &preset.name, m, s))?)))
            .collect::<Result<_, LabError>>()?;
        methods.push(summarise(m, &curves, preset.last as usize, &references));
        figure_series.push(crate::plot::Series {
            label: m.to_string(),
            per_seed: curves.iter().map(|(_, c)| stats::moving_average(c, SMOOTHING)).collect(),
        });
        all_curves.push((m, curves));
    }
    let phases = if preset.schedule.is_empty() && preset.inherit_from.is_none() {
        Vec::new()
    } else {
        progress(&format!("{STAGE}references of every phase (cached after the first time)"), 0);
        phase_summaries(preset, &scene, &all_curves, &opts.cache, opts.jobs)?
    };
    let reference_seconds = t1.elapsed().as_secs_f64();
    let changes = change_summaries(preset, &all_curves, &phases);
    for c in changes.iter().filter(|c| c.after > 0 && !c.joined.is_empty()) {
        crate::plot::write(
            &after_change_figure(preset, &scene, c, &all_curves, &phases),
            &opts.out.join(format!("{}-after-{}", preset.name, c.after)),
        )?;
    }
    let orderings = orderings(&methods);
    let fig = run_figure(preset, &scene, figure_series, &references, constant.as_ref(), &phases);
    crate::plot::write(&fig, &opts.out.join(&preset.name))?;
    let mut episodes_run = todo.len() as u64 * preset.episodes;
    let mut run_seconds = if todo.is_empty() { 0.0 } else { run_seconds };
    // A pass that only re-summarises keeps the timing of the pass that ran the episodes.
    if todo.is_empty()
        && let Some((secs, eps)) = previous_timing(&opts.out.join("summary.json"))
    {
        (run_seconds, episodes_run) = (secs, eps);
    }
    let report = PresetReport {
        preset: preset.clone(),
        commit,
        jobs: opts.jobs,
        pretrain_seconds,
        reference_seconds,
        runs_this_pass: todo.len(),
        run_seconds,
        episodes_run,
        references,
        constant,
        phases,
        changes,
        methods,
        orderings,
    };
    let json = serde_json::to_string_pretty(&report).map_err(|e| LabError::Preset(e.to_string()))?;
    write_atomic(&opts.out.join("summary.json"), &json)?;
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Fig. 4's schedule splits the run where the membership changes, and only there.
    #[test]
    fn phases_follow_the_schedule() {
        let p = Preset::builtin("fig4-add-remove").unwrap();
        let ph = phases(&p, 4);
        let got: Vec<(u64, u64, Vec<usize>)> = ph.into_iter().map(|x| (x.start, x.end, x.slots)).collect();
        assert_eq!(
            got,
            vec![
                (0, 1000, vec![0]),
                (1000, 2000, vec![0, 1]),
                (2000, 3000, vec![0, 1, 2]),
                (3000, 4000, vec![0, 1, 2, 3]),
                (4000, 5000, vec![0, 1])
            ]
        );
        assert_eq!(final_slots(&p, 4), vec![0, 1]);
        let single = Preset::builtin("fig3-single-arc").unwrap();
        assert_eq!(phases(&single, 1), vec![Phase { start: 0, end: 5000, slots: vec![0] }]);
    }

    /// The summary names the commit the code was built from, whatever directory runs it: in
    /// a git checkout (as the tests run) that is HEAD's abbreviated hash, as `git` says now.
    #[test]
    fn the_commit_is_the_builds_not_the_working_directorys() {
        let dir = env!("CARGO_MANIFEST_DIR");
        let head = std::process::Command::new("git").args(["-C", dir, "rev-parse", "--short=12", "HEAD"]).output();
        let c = commit();
        match head.ok().filter(|o| o.status.success()) {
            // Built from this checkout: its HEAD, with or without `-modified`.
            Some(o) => {
                let head = String::from_utf8_lossy(&o.stdout).trim().to_string();
                assert!(c == head || c == format!("{head}-modified"), "commit() = {c}, HEAD = {head}");
            }
            None => assert_eq!(c, "unknown (built outside a git checkout)"),
        }
    }

    /// An edited scene that keeps its name gets its own cached references: the key follows
    /// every field, not the name alone, and the same scene always gives the same key.
    #[test]
    fn cache_keys_follow_the_scene_not_its_name() {
        let scene = SceneSpec::load("single-arc").unwrap();
        assert_eq!(scene_key(&scene), scene_key(&SceneSpec::load("single-arc").unwrap()));
        assert!(scene_key(&scene).starts_with("single-arc-"));
        let mut wider = scene.clone();
        wider.slots[0].size = 4.0;
        let mut moved = scene.clone();
        moved.basket.x0 += 1e-9;
        for other in [&wider, &moved] {
            assert_eq!(other.name, scene.name);
            assert_ne!(scene_key(other), scene_key(&scene));
        }
    }

    /// A re-summarising pass reports the timing read back from `summary.json`, and the cached
    /// references are read back the same way: both must be the very f64 that was written.
    /// `Duration::as_secs_f64` of 1,374,356,496 ns is the case that came back one ulp off.
    #[test]
    fn summaries_and_caches_round_trip_every_f64_exactly() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("summary.json");
        let secs = std::time::Duration::from_nanos(1_374_356_496).as_secs_f64();
        for x in [secs, 0.1 + 0.2, std::f64::consts::PI / 7.0, 1e-300, 123_456.789_012_345_67] {
            let json = serde_json::to_string_pretty(&serde_json::json!({"run_seconds": x, "episodes_run": 240}));
            write_atomic(&path, &json.unwrap()).unwrap();
            assert_eq!(previous_timing(&path), Some((x, 240)), "{x:?} changed on its way through JSON");
        }
    }
}
