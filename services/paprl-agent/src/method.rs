//! The methods an object can run, and the one place a method becomes a policy — used by the
//! agent process and by in-process harnesses alike, so both build exactly the same policy.

use clap::ValueEnum;
use paprl_core::ClassName;

use crate::config::LearnConfig;
use crate::error::AgentError;
use crate::learner::{Learner, Scoring};
use crate::policy::{FixedPolicy, Policy, RandomPolicy};

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, ValueEnum, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// The paper's: transition model + reward model, argmax over sampled candidates, trust factor.
    Pap,
    /// PHYRE's DQN baseline: Q(pre-state, action), the same argmax, no transition model.
    Dqn,
    /// Uniform-random actions from the class's box.
    Random,
    /// The same action every episode (`--action`, or the box's centre).
    Fixed,
}

impl Method {
    pub fn as_str(self) -> &'static str {
        match self {
            Method::Pap => "pap",
            Method::Dqn => "dqn",
            Method::Random => "random",
            Method::Fixed => "fixed",
        }
    }

    /// Whether the method learns (and so has models, checkpoints worth keeping, a registry use).
    pub fn learns(self) -> bool {
        matches!(self, Method::Pap | Method::Dqn)
    }
}

impl std::fmt::Display for Method {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // `pad`, not `write_str`, so that a width such as `{:<12}` in a table applies.
        f.pad(self.as_str())
    }
}

/// The policy of `method` for an object of `class`. `fixed_action` is the action of `fixed`
/// (default: the box's centre); the learning methods take `learn`.
pub fn build_policy(
    method: Method,
    class: ClassName,
    seed: u64,
    learn: &LearnConfig,
    fixed_action: Option<Vec<f64>>,
) -> Result<Box<dyn Policy>, AgentError> {
    Ok(match method {
        Method::Pap => Box::new(Learner::new(class, Scoring::RewardOfPrediction, seed, learn.clone())?),
        Method::Dqn => Box::new(Learner::new(class, Scoring::QOfState, seed, learn.clone())?),
        Method::Random => Box::new(RandomPolicy::new(class, seed)),
        Method::Fixed => {
            Box::new(FixedPolicy::new(class, fixed_action.unwrap_or_else(|| class.action_box().midpoint()))?)
        }
    })
}
