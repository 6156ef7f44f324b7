//! One (method, seed) run of a preset as a whole world in one process: the env's episode loop
//! with every agent called directly, objects joining and leaving at the preset's episodes, and
//! newcomers inheriting from the class store; for transfer into a new environment, a world of
//! the source scene played first into the same store.

use std::collections::BTreeMap;
use std::sync::Arc;

use paprl_agent::agent::{Agent, AgentHandle, LocalLink};
use paprl_agent::build_policy;
use paprl_agent::class_models::{MemoryStore, ModelRecord, inherit_fetched};
use paprl_agent::model::NamedTensor;
use paprl_agent::policy::Publication;
use paprl_core::ClassName;
use paprl_env::scene::SceneSpec;
use paprl_env::world::{JoinSpec, World, WorldConfig};
use paprl_proto::v1::EpisodeResult;

use crate::error::LabError;
use crate::harness::agent_seed;
use crate::preset::{Change, ExpMethod, Preset};

/// The object standing in one slot of a run, and where its publications arrive.
struct Occupant {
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
    on_episode: impl FnMut(&EpisodeResult),
) -> Result<Vec<EpisodeResult>, LabError> {
    let RunInputs { preset, scene, method, seed, pretrained } = *inputs;
    preset.check_against(scene.slots.len())?;
    // The class registry's numbering and rules, in memory (`paprl_agent::class_models`).
    let mut store = MemoryStore::default();
    if method == ExpMethod::PapOffline {
        for (&class, tensors) in pretrained {
            let record = ModelRecord::pretrained_transition(class, preset.learn.hidden);
            store.put_now(&record, tensors);
        }
    }
    if let Some(src) = preset.inherit_from.as_ref().filter(|_| method.inherits()) {
        // Transfer into a new environment: the classes learn in the source scene first (every
        // slot filled, agents seeded apart from the preset's own), and what they published is
        // what the preset's objects start from.
        let source = SceneSpec::load(&src.scene)?;
        let world = WorldRun {
            preset,
            scene: &source,
            method,
            seed,
            initial: (0..source.slots.len()).collect(),
            schedule: &[],
            episodes: src.episodes,
            seed_base: SOURCE_SEEDS,
        };
        run_world(&world, &mut store, |_| {}).await?;
    }
    let world = WorldRun {
        preset,
        scene,
        method,
        seed,
        initial: preset.initial_slots(scene.slots.len()),
        schedule: &preset.schedule,
        episodes: preset.episodes,
        seed_base: 0,
    };
    run_world(&world, &mut store, on_episode).await
}

/// Agent seeds of a source world's objects start here (its slots' `agent_seed(seed, 2000 + slot)`),
/// apart from the preset's initial objects (slot index) and newcomers (1000 on).
const SOURCE_SEEDS: usize = 2000;

/// One world of a run: its scene, who starts, who joins and leaves, for how many episodes.
struct WorldRun<'a> {
    preset: &'a Preset,
    scene: &'a SceneSpec,
    method: ExpMethod,
    seed: u64,
    initial: Vec<usize>,
    schedule: &'a [Change],
    episodes: u64,
    /// Added to the initial objects' agent-seed index (0 for the preset's own world).
    seed_base: usize,
}

/// Plays one world, its objects inheriting from and publishing to `store`; when it ends every
/// object still there offers what it learned, as on leaving.
async fn run_world(
    w: &WorldRun<'_>,
    store: &mut MemoryStore,
    mut on_episode: impl FnMut(&EpisodeResult),
) -> Result<Vec<EpisodeResult>, LabError> {
    let WorldRun { preset, scene, method, seed, .. } = *w;
    let world = World::new(scene.clone(), WorldConfig { seed, ..WorldConfig::in_process() });
    let mut occupants: BTreeMap<usize, Occupant> = BTreeMap::new();
    let mut joins = 0usize;
    let mut join = |slot: usize, store: &mut MemoryStore, newcomer: bool| -> Result<Occupant, LabError> {
        let s = &scene.slots[slot];
        // Initial objects take their slot's seed; each newcomer a seed of its own.
        let agent_seed = if newcomer { agent_seed(seed, 1000 + joins) } else { agent_seed(seed, w.seed_base + slot) };
        joins += usize::from(newcomer);
        let policy = build_policy(method.agent_method(), s.class, agent_seed, &preset.learn, None)?;
        let mut agent = Agent::new(s.class, policy);
        // As `paprl-agent --registry`: fetch the class's latest at start (pap-fresh newcomers
        // start from nothing, on purpose).
        if method.inherits() || (method == ExpMethod::PapFresh && !newcomer) {
            inherit_fetched(&mut agent, "class store", store.fetch_now(s.class));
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
        Ok(Occupant { object_id: j.object_id, class: s.class, handle, publications: rx })
    };
    for &slot in &w.initial {
        let m = join(slot, store, false)?;
        occupants.insert(slot, m);
    }
    let mut runner = world.runner().await;
    let mut results = Vec::with_capacity(w.episodes as usize);
    for episode in 0..w.episodes {
        for change in w.schedule.iter().filter(|c| c.after == episode) {
            for slot in &change.leave {
                if let Some(m) = occupants.remove(slot) {
                    world.leave(m.object_id)?;
                    // Leaving, an agent offers what it learned (the same rule as its cadence).
                    if let Some(p) = m.handle.lock().final_publication() {
                        store.publish_now(m.class, &p, m.object_id);
                    }
                }
            }
            for &slot in &change.join {
                let m = join(slot, store, true)?;
                occupants.insert(slot, m);
            }
        }
        let r = world.run_episode(&mut runner).await;
        // Publications arrive in object-id order, as a registry would number them.
        let mut by_id: Vec<&mut Occupant> = occupants.values_mut().collect();
        by_id.sort_by_key(|m| m.object_id);
        for m in by_id {
            while let Ok(p) = m.publications.try_recv() {
                store.publish_now(m.class, &p, m.object_id);
            }
        }
        on_episode(&r);
        results.push(r);
    }
    // The world ends: who is still there offers what it learned, as on leaving (what a source
    // world hands on; for the preset's own world the store is dropped after).
    let mut by_id: Vec<Occupant> = occupants.into_values().collect();
    by_id.sort_by_key(|m| m.object_id);
    for m in by_id {
        if let Some(p) = m.handle.lock().final_publication() {
            store.publish_now(m.class, &p, m.object_id);
        }
    }
    Ok(results)
}
