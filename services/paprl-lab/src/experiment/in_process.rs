//! One (method, seed) run of a preset as a whole world in one process: the env's episode loop
//! with every agent called directly, objects joining and leaving at the preset's episodes, and
//! newcomers inheriting from the class store.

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
use crate::preset::{ExpMethod, Preset};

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
    mut on_episode: impl FnMut(&EpisodeResult),
) -> Result<Vec<EpisodeResult>, LabError> {
    let RunInputs { preset, scene, method, seed, pretrained } = *inputs;
    preset.check_against(scene.slots.len())?;
    let world = World::new(scene.clone(), WorldConfig { seed, ..WorldConfig::in_process() });
    // The class registry's numbering and rules, in memory (`paprl_agent::class_models`).
    let mut store = MemoryStore::default();
    if method == ExpMethod::PapOffline {
        for (&class, tensors) in pretrained {
            let record = ModelRecord::pretrained_transition(class, preset.learn.hidden);
            store.put_now(&record, tensors);
        }
    }
    let mut occupants: BTreeMap<usize, Occupant> = BTreeMap::new();
    let mut joins = 0usize;
    let mut join = |slot: usize, store: &mut MemoryStore, newcomer: bool| -> Result<Occupant, LabError> {
        let s = &scene.slots[slot];
        // Initial objects take their slot's seed; each newcomer a seed of its own.
        let agent_seed = if newcomer { agent_seed(seed, 1000 + joins) } else { agent_seed(seed, slot) };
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
    for slot in preset.initial_slots(scene.slots.len()) {
        let m = join(slot, &mut store, false)?;
        occupants.insert(slot, m);
    }
    let mut runner = world.runner().await;
    let mut results = Vec::with_capacity(preset.episodes as usize);
    for episode in 0..preset.episodes {
        for change in preset.schedule.iter().filter(|c| c.after == episode) {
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
                let m = join(slot, &mut store, true)?;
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
    Ok(results)
}
