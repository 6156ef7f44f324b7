//! What an agent's checkpoint carries besides tensors: the learner's counters and trust-factor
//! windows, and the agent's own counters, as JSON in the safetensors metadata. The key names
//! and the schema version are part of the checkpoint format.

use paprl_core::ClassName;
use serde::{Deserialize, Serialize};

use crate::config::LearnConfig;
use crate::trust::TrustState;

/// Metadata key of [`AgentCounters`].
pub const AGENT_KEY: &str = "agent";
/// Metadata key of the policy's state ([`LearnerMeta`] for the learning methods).
pub const POLICY_KEY: &str = "learner";
/// Metadata key of the feature schema version the checkpoint was written with.
pub const SCHEMA_KEY: &str = "schema_version";

/// A learner's counters and small state.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LearnerMeta {
    pub method: String,
    pub class: ClassName,
    pub seed: u64,
    pub config: LearnConfig,
    pub learned: u64,
    pub updates: u64,
    #[serde(flatten)]
    pub trust: TrustState,
    #[serde(default)]
    pub explore_offset: u64,
    pub class_model_source: String,
    pub replay_next: usize,
    /// Last minibatch losses (normalised units); `None` before the first update.
    pub last_loss_transition: Option<f32>,
    pub last_loss_reward: Option<f32>,
}

/// The agent's counters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AgentCounters {
    pub class: ClassName,
    pub method: String,
    pub decisions: u64,
    pub episodes_ended: u64,
    pub rejected_end_episodes: u64,
    pub last_action: Vec<f64>,
}
