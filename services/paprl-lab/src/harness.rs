//! A whole world in one process: the environment's episode loop (`paprl_env::world::World`)
//! with every object's agent called directly through `LocalLink` — the same loop and the same
//! agent code as the distributed system, so the same seed gives the same numbers, only faster.

use std::sync::Arc;

use paprl_agent::agent::{Agent, AgentHandle, LocalLink};
use paprl_agent::policy::Policy;
use paprl_agent::{LearnConfig, Method, build_policy};
use paprl_env::scene::{SceneSpec, SlotSpec};
use paprl_env::world::{JoinSpec, World, WorldConfig};
use paprl_proto::v1::EpisodeResult;

use crate::error::LabError;

/// The seed of the agent in slot `slot` of a world seeded `world_seed` (in-process runs and the
/// demo give each object its own seed this way).
pub fn agent_seed(world_seed: u64, slot: usize) -> u64 {
    paprl_core::seed::derive(world_seed, paprl_core::seed::stream::AGENT_INIT, slot as u64)
}

/// Joins an agent with `policy` to `world` at `slot`, called in-process through `LocalLink`.
pub fn join_in_process(
    world: &World,
    slot: &SlotSpec,
    method: &str,
    policy: Box<dyn Policy>,
) -> Result<Arc<AgentHandle>, LabError> {
    let handle = AgentHandle::new(Agent::new(slot.class, policy));
    let j = world.join(JoinSpec::in_process(
        slot.class,
        Some((slot.x, slot.y)),
        method.into(),
        Arc::new(LocalLink { handle: handle.clone() }),
    ))?;
    handle.lock().set_object_id(j.object_id);
    Ok(handle)
}

/// Rewards of one run, in episode order.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Curve {
    pub rewards: Vec<f64>,
    pub baskets: Vec<bool>,
}

impl Curve {
    pub fn push(&mut self, r: &EpisodeResult) {
        self.rewards.push(r.reward);
        self.baskets.push(r.in_basket);
    }

    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }

    /// Mean reward over the last `n` episodes (all of them when fewer).
    pub fn mean_last(&self, n: usize) -> f64 {
        let tail = &self.rewards[self.rewards.len().saturating_sub(n)..];
        tail.iter().sum::<f64>() / tail.len().max(1) as f64
    }

    /// Fraction of the last `n` episodes that ended in the basket.
    pub fn basket_last(&self, n: usize) -> f64 {
        let tail = &self.baskets[self.baskets.len().saturating_sub(n)..];
        tail.iter().filter(|&&b| b).count() as f64 / tail.len().max(1) as f64
    }

    /// Mean reward of episodes `start..end`.
    pub fn mean_of(&self, start: usize, end: usize) -> f64 {
        let s = &self.rewards[start.min(self.len())..end.min(self.len())];
        s.iter().sum::<f64>() / s.len().max(1) as f64
    }
}

/// Runs `episodes` episodes of `scene` in one process with one agent of `method` in every slot
/// (`fixed` agents take their slot's default action); `on_episode` sees every result.
pub async fn run_curve(
    scene: &SceneSpec,
    method: Method,
    world_seed: u64,
    episodes: u64,
    learn: &LearnConfig,
    mut on_episode: impl FnMut(&EpisodeResult),
) -> Result<Curve, LabError> {
    let world = World::new(scene.clone(), WorldConfig { seed: world_seed, ..WorldConfig::in_process() });
    for (i, slot) in scene.slots.iter().enumerate() {
        let fixed = (method == Method::Fixed).then(|| slot.default_action());
        let policy = build_policy(method, slot.class, agent_seed(world_seed, i), learn, fixed)?;
        join_in_process(&world, slot, method.as_str(), policy)?;
    }
    let mut runner = world.runner().await;
    let mut curve = Curve::default();
    for _ in 0..episodes {
        let r = world.run_episode(&mut runner).await;
        on_episode(&r);
        curve.push(&r);
    }
    Ok(curve)
}
