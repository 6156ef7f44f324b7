//! The experiment runner: every (method, seed) run of a preset as a whole world in one process
//! — the env's episode loop with every agent called directly, objects joining and leaving at the
//! preset's episodes, newcomers inheriting their class's latest models from an in-memory class
//! store that follows the registry's rules (latest version wins; objects publish on the
//! `publish_every` cadence and when they leave) — and its outputs: one CSV row per episode and
//! object, the oracle and random references on the same episodes (cached on disk), and the
//! summary statistics (`stats.rs`) as JSON.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use paprl_agent::agent::{Agent, AgentHandle, LocalLink};
use paprl_agent::build_policy;
use paprl_agent::config::LearnConfig;
use paprl_agent::model::NamedTensor;
use paprl_agent::policy::Publication;
use paprl_agent::registry_client::{Fetched, inherit_fetched};
use paprl_core::features::{STATE_DIM, STATE_NAMES};
use paprl_core::{ClassName, ModelKind};
use paprl_env::scene::SceneSpec;
use paprl_env::template::Template;
use paprl_env::world::{JoinSpec, World, WorldConfig};
use paprl_proto::v1::EpisodeResult;
use serde::{Deserialize, Serialize};

use crate::error::LabError;
use crate::harness::agent_seed;
use crate::preset::{ExpMethod, Preset};
use crate::stats::{self, Estimate};

/// The CSV header of a run's file: one row per episode and object (one row with an empty
/// object for an episode without objects).
pub const CSV_HEADER: &str = "preset,method,seed,episode,reward,in_basket,objects,object_id,model_in_use,trust_factor";

/// The latest class models, as the registry would hand them out.
#[derive(Default)]
pub struct ClassStore {
    latest: BTreeMap<(ClassName, ModelKind), (u64, HashMap<String, NamedTensor>)>,
}

fn to_map(tensors: &[NamedTensor]) -> HashMap<String, NamedTensor> {
    tensors.iter().map(|t| (t.name.clone(), t.clone())).collect()
}

impl ClassStore {
    pub fn put(&mut self, class: ClassName, kind: ModelKind, tensors: &[NamedTensor]) -> u64 {
        let version = self.latest.get(&(class, kind)).map_or(1, |(v, _)| v + 1);
        self.latest.insert((class, kind), (version, to_map(tensors)));
        version
    }

    pub fn publish(&mut self, class: ClassName, p: &Publication) {
        self.put(class, ModelKind::Reward, &p.reward);
        self.put(class, ModelKind::Transition, &p.transition);
    }

    /// The latest model of every kind, in the registry client's shape.
    pub fn fetch(&self, class: ClassName) -> Vec<(ModelKind, Fetched)> {
        ModelKind::ALL.iter().map(|&k| (k, self.latest.get(&(class, k)).cloned())).collect()
    }
}

/// One object of a run.
struct Member {
    object_id: u64,
    class: ClassName,
    handle: Arc<AgentHandle>,
    publications: tokio::sync::mpsc::UnboundedReceiver<Publication>,
}

/// What one run needs besides its preset.
pub struct RunInputs<'a> {
    pub preset: &'a Preset,
    pub scene: &'a SceneSpec,
    pub method: ExpMethod,
    pub seed: u64,
    /// Pre-trained class transition models (`pap-offline`).
    pub pretrained: &'a BTreeMap<ClassName, Vec<NamedTensor>>,
}

/// Runs one (method, seed) of a preset in one process; `on_episode` sees every result.
pub async fn run_in_process(
    inputs: &RunInputs<'_>,
    mut on_episode: impl FnMut(&EpisodeResult),
) -> Result<Vec<EpisodeResult>, LabError> {
    let RunInputs { preset, scene, method, seed, pretrained } = *inputs;
    preset.check_against(scene.slots.len())?;
    let world = World::new(scene.clone(), WorldConfig { seed, ..WorldConfig::in_process() });
    let mut store = ClassStore::default();
    if method == ExpMethod::PapOffline {
        for (&class, tensors) in pretrained {
            store.put(class, ModelKind::Transition, tensors);
        }
    }
    let mut members: BTreeMap<usize, Member> = BTreeMap::new();
    let mut joins = 0usize;
    let mut join = |slot: usize, store: &ClassStore, newcomer: bool| -> Result<Member, LabError> {
        let s = &scene.slots[slot];
        // Initial objects take their slot's seed; each newcomer a seed of its own.
        let agent_seed = if newcomer { agent_seed(seed, 1000 + joins) } else { agent_seed(seed, slot) };
        joins += usize::from(newcomer);
        let policy = build_policy(method.agent_method(), s.class, agent_seed, &preset.learn, None)?;
        let mut agent = Agent::new(s.class, policy);
        // As `paprl-agent --registry`: fetch the class's latest at start (pap-fresh newcomers
        // start from nothing, on purpose).
        if method.inherits() || (method == ExpMethod::PapFresh && !newcomer) {
            inherit_fetched(&mut agent, "class store", store.fetch(s.class));
        }
        let (tx, rx) = tokio::sync::mpsc::unbounded_channel();
        agent.publish_to(tx, preset.publish_every, preset.publish_every);
        let handle = AgentHandle::new(agent);
        let j = world.join(JoinSpec::in_process(
            s.class,
            Some((s.x, s.y)),
            method.agent_method().as_str().into(),
            Arc::new(LocalLink { handle: handle.clone() }),
        ))?;
        handle.lock().set_object_id(j.object_id);
        Ok(Member { object_id: j.object_id, class: s.class, handle, publications: rx })
    };
    for slot in preset.initial_slots(scene.slots.len()) {
        let m = join(slot, &store, false)?;
        members.insert(slot, m);
    }
    let mut runner = world.runner().await;
    let mut results = Vec::with_capacity(preset.episodes as usize);
    for episode in 0..preset.episodes {
        for change in preset.schedule.iter().filter(|c| c.after == episode) {
            for slot in &change.leave {
                if let Some(m) = members.remove(slot) {
                    world.leave(m.object_id)?;
                    // Leaving, an agent offers what it learned (the same rule as its cadence).
                    if let Some(p) = m.handle.lock().final_publication() {
                        store.publish(m.class, &p);
                    }
                }
            }
            for &slot in &change.join {
                let m = join(slot, &store, true)?;
                members.insert(slot, m);
            }
        }
        let r = world.run_episode(&mut runner).await;
        // Publications arrive in object-id order, as a registry would number them.
        let mut by_id: Vec<&mut Member> = members.values_mut().collect();
        by_id.sort_by_key(|m| m.object_id);
        for m in by_id {
            while let Ok(p) = m.publications.try_recv() {
                store.publish(m.class, &p);
            }
        }
        on_episode(&r);
        results.push(r);
    }
    Ok(results)
}

/// The CSV rows of one run.
pub fn csv_rows(preset: &str, method: ExpMethod, seed: u64, results: &[EpisodeResult]) -> String {
    let mut out = String::with_capacity(results.len() * 80);
    for r in results {
        let n = r.objects.len();
        let head = format!("{preset},{method},{seed},{},{},{},{n}", r.episode, r.reward, r.in_basket);
        if r.objects.is_empty() {
            out.push_str(&format!("{head},,,\n"));
        }
        for o in &r.objects {
            out.push_str(&format!("{head},{},{},{}\n", o.object_id, o.model_in_use, o.trust_factor));
        }
    }
    out
}

/// Per-episode rewards read back from a run's CSV (one value per episode).
pub fn read_rewards(path: &Path) -> Result<Vec<f64>, LabError> {
    let text = std::fs::read_to_string(path).map_err(LabError::io(format!("reading {}", path.display())))?;
    let mut rewards: Vec<f64> = Vec::new();
    let mut last_episode = None;
    for (i, line) in text.lines().enumerate().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let bad = || LabError::Preset(format!("{}:{}: not a run CSV row", path.display(), i + 1));
        if f.len() != 10 {
            return Err(bad());
        }
        let episode: u64 = f[3].parse().map_err(|_| bad())?;
        if last_episode != Some(episode) {
            rewards.push(f[4].parse().map_err(|_| bad())?);
            last_episode = Some(episode);
        }
    }
    Ok(rewards)
}

/// Writes `text` to `path` atomically (a crash never leaves a half-written run that a later
/// invocation would take as finished).
pub fn write_atomic(path: &Path, text: &str) -> Result<(), LabError> {
    // `.tmp` after the whole name: `with_extension` would give `a.1.csv` and `a.1.json` (or
    // `a.1` and `a.2`) the same temporary file.
    let tmp = paprl_core::server::with_suffix(path, ".tmp");
    std::fs::write(&tmp, text).map_err(LabError::io(format!("writing {}", tmp.display())))?;
    std::fs::rename(&tmp, path).map_err(LabError::io(format!("renaming {}", tmp.display())))
}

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
                let r = window_reference(
                    scene,
                    &phase.slots,
                    s,
                    window.0..window.1,
                    preset.oracle_budget,
                    cache_dir,
                    threads,
                )?;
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
        let mean_ref = |f: fn(&Reference) -> f64| (!refs.is_empty()).then(|| reference_mean(&refs, f));
        let as_summaries: Vec<MethodSummary> = methods
            .iter()
            .map(|p| MethodSummary {
                method: p.method,
                seeds: Vec::new(),
                final_mean_per_seed: p.mean_per_seed.clone(),
                final_mean: p.mean,
                final_iqm: p.mean,
                normalised: None,
                normalised_robust: None,
                episodes_to_80pct_oracle: None,
                seeds_reaching_80pct: 0,
            })
            .collect();
        out.push(PhaseSummary {
            oracle_mean: mean_ref(|r| r.oracle_mean),
            random_mean: mean_ref(|r| r.random_mean),
            orderings: orderings(&as_summaries),
            phase,
            window,
            methods,
        });
    }
    Ok(out)
}

/// World seeds the best constant action is searched on: never the reported ones (`0..seeds`).
pub const TUNING_SEEDS: [u64; 2] = [100, 101];
/// Episodes per tuning seed the constant search scores each grid point on.
pub const TUNING_EPISODES: u64 = 200;
/// Grid points per friction / restitution axis of the constant search (the pose or spin gets
/// `2 × grid + 1`): 144 action sets per object.
pub const CONSTANT_GRID: usize = 4;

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
            match stats::episodes_to_reach(c, SMOOTHING, 0.8 * r.oracle_mean) {
                Some(t) => {
                    reached += 1;
                    times.push(t as f64);
                }
                None => times.push(c.len() as f64),
            }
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
        final_mean_per_seed: finals,
    }
}

/// A fixed bootstrap seed per method, so a summary is reproducible.
fn stats_seed(method: ExpMethod) -> u64 {
    method as u64 + 1
}

/// `P(a > b)` over the final-window means of two methods, with its interval.
#[derive(Clone, Debug, Serialize)]
pub struct Ordering {
    pub better: ExpMethod,
    pub worse: ExpMethod,
    pub probability_of_improvement: Estimate,
}

/// The paper's claimed orderings among the methods present.
pub fn orderings(summaries: &[MethodSummary]) -> Vec<Ordering> {
    let order = [ExpMethod::PapOffline, ExpMethod::PapOnline, ExpMethod::Dqn, ExpMethod::Random];
    let mut out = Vec::new();
    for (i, &a) in order.iter().enumerate() {
        for &b in &order[i + 1..] {
            let (Some(x), Some(y)) =
                (summaries.iter().find(|s| s.method == a), summaries.iter().find(|s| s.method == b))
            else {
                continue;
            };
            out.push(Ordering {
                better: a,
                worse: b,
                probability_of_improvement: stats::probability_of_improvement_ci(
                    &x.final_mean_per_seed,
                    &y.final_mean_per_seed,
                    7,
                ),
            });
        }
    }
    out
}

/// Where a run's CSV goes: `{dir}/{preset}__{method}__{seed}.csv` (cleanrl's naming).
pub fn run_path(dir: &Path, preset: &str, method: ExpMethod, seed: u64) -> PathBuf {
    dir.join(format!("{preset}__{method}__{seed}.csv"))
}

/// The prefix of a progress label that names a stage rather than a run (see [`run_preset`]).
pub const STAGE: &str = "stage: ";

/// How to run a preset.
#[derive(Clone, Debug)]
pub struct Options {
    pub out: PathBuf,
    /// Shared caches (oracle references, pre-trained models).
    pub cache: PathBuf,
    /// Runs (and oracle threads) in parallel.
    pub jobs: usize,
    /// Redo finished runs instead of skipping them.
    pub force: bool,
    /// Run each (method, seed) as processes over gRPC, re-executing this `paprl` binary, instead
    /// of in one process. The results are the same (see `distributed.rs`).
    pub distributed: Option<PathBuf>,
    /// Where a distributed run's agent processes run.
    pub placement: crate::distributed::Placement,
    /// Episodes of the reward-free simulator behind each pre-trained class model.
    pub pretrain_episodes: u64,
    /// The best-constant search: episodes per tuning seed ([`TUNING_EPISODES`]) and grid points
    /// per coefficient axis ([`CONSTANT_GRID`]).
    pub tuning_episodes: u64,
    pub constant_grid: usize,
}

impl Options {
    /// The defaults for runs written to `out`: caches in `runs/cache`, one job per core.
    pub fn new(out: PathBuf) -> Options {
        Options {
            out,
            cache: PathBuf::from("runs").join("cache"),
            jobs: std::thread::available_parallelism().map_or(1, |n| n.get()),
            force: false,
            distributed: None,
            placement: Default::default(),
            pretrain_episodes: PRETRAIN_EPISODES,
            tuning_episodes: TUNING_EPISODES,
            constant_grid: CONSTANT_GRID,
        }
    }
}

/// The reward-free simulator's default budget per class (PaP-offline).
pub const PRETRAIN_EPISODES: u64 = 20_000;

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

fn reference_mean(references: &BTreeMap<u64, Reference>, f: impl Fn(&Reference) -> f64) -> f64 {
    references.values().map(f).sum::<f64>() / references.len().max(1) as f64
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
    let phases = if preset.schedule.is_empty() {
        Vec::new()
    } else {
        progress(&format!("{STAGE}references of every phase (cached after the first time)"), 0);
        phase_summaries(preset, &scene, &all_curves, &opts.cache, opts.jobs)?
    };
    let reference_seconds = t1.elapsed().as_secs_f64();
    let orderings = orderings(&methods);
    let mean_ref = |f: fn(&Reference) -> f64| reference_mean(&references, f);
    let mut fig = crate::plot::Figure {
        title: format!("{} — {}", preset.name, scene.name),
        series: figure_series,
        references: Vec::new(),
        markers: preset
            .schedule
            .iter()
            .map(|c| {
                let what = match (c.join.len(), c.leave.len()) {
                    (j, 0) => format!("+{j}"),
                    (0, l) => format!("−{l}"),
                    (j, l) => format!("+{j} −{l}"),
                };
                (c.after, what)
            })
            .collect(),
    };
    if !references.is_empty() {
        fig.references.push(("oracle".into(), mean_ref(|r| r.oracle_mean)));
        fig.references.push(("random".into(), mean_ref(|r| r.random_mean)));
        fig.references.push(("robust oracle (±2 % action noise)".into(), mean_ref(|r| r.robust_oracle_mean)));
        // The oracle's own actions with the ball's start moved by a millimetre: where it falls far
        // below the oracle, the oracle's solutions rest on knowing the state to the millimetre,
        // and the plot shows how much of the oracle line that is. No bound: on `mixed` PaP ends
        // far above it, by actions that work across states.
        fig.references.push(("oracle, start ±1 mm, ±1 mm/s".into(), mean_ref(|r| r.start_shifted_mean)));
    }
    if let Some(c) = &constant {
        fig.references.push(("best constant".into(), c.mean()));
    }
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
        let ph = phases(&p, 3);
        let got: Vec<(u64, u64, Vec<usize>)> = ph.into_iter().map(|x| (x.start, x.end, x.slots)).collect();
        assert_eq!(
            got,
            vec![(0, 1000, vec![0]), (1000, 2000, vec![0, 1]), (2000, 4000, vec![0, 1, 2]), (4000, 5000, vec![0])]
        );
        assert_eq!(final_slots(&p, 3), vec![0]);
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
