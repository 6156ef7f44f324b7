//! Policies: how an object chooses its attributes from the ball's pre-interaction state, what
//! it learns from the outcome, and the capabilities the agent needs of a policy without
//! knowing which one it holds — checkpoint state, what it would publish for its class, and
//! inheriting a class model. The reference policies (`random`, `fixed`) learn nothing and keep
//! the defaults; the learning methods (`learner.rs`) implement all of it.

use std::collections::HashMap;

use paprl_core::{ActionBox, ClassName, ModelKind, seed};

use crate::error::AgentError;
use crate::model::NamedTensor;

/// One observed interaction and its global reward.
#[derive(Clone, Debug, PartialEq)]
pub struct Transition {
    pub episode: u64,
    pub pre_state: Vec<f64>,
    pub action: Vec<f64>,
    pub post_state: Vec<f64>,
    pub reward: f64,
}

/// What a policy answers.
#[derive(Clone, Debug, PartialEq)]
pub struct Decision {
    pub action: Vec<f64>,
    pub model_in_use: String,
    pub trust_factor: f64,
}

/// What a checkpoint holds of a policy: tensors and a JSON document of everything else.
#[derive(Clone, Debug, PartialEq)]
pub struct PolicyState {
    pub tensors: Vec<NamedTensor>,
    pub meta_json: String,
}

/// Class models an object offers its class: its reward model (`q.*`) and its transition model
/// (`transition.*`), with what the registry records about them.
#[derive(Clone, Debug)]
pub struct Publication {
    pub reward: Vec<NamedTensor>,
    pub transition: Vec<NamedTensor>,
    pub hidden: usize,
    pub trust_factor: f64,
    pub loss_reward: f64,
    pub loss_transition: f64,
    pub episodes: u64,
}

pub trait Policy: Send {
    /// The action for `episode` from the ball's pre-interaction state; must lie in the box.
    fn act(&mut self, episode: u64, pre_state: &[f64]) -> Decision;
    /// Learns from an episode the object acted in.
    fn learn(&mut self, _t: &Transition) {}
    fn method(&self) -> &'static str;
    /// `own` / `class` for learners with a trust factor; otherwise the method's name.
    fn model_in_use(&self) -> String {
        self.method().into()
    }
    fn trust_factor_now(&self) -> f64 {
        0.0
    }
    fn switches(&self) -> u32 {
        0
    }
    /// Where the class model came from (empty for policies without one).
    fn class_model(&self) -> String {
        String::new()
    }
    /// What a checkpoint must keep to resume this policy exactly; `None` when it holds nothing.
    fn checkpoint_state(&self) -> Result<Option<PolicyState>, AgentError> {
        Ok(None)
    }
    /// Restores what [`checkpoint_state`](Self::checkpoint_state) returned; on error nothing
    /// changed.
    fn restore_state(&mut self, _state: &PolicyState) -> Result<(), AgentError> {
        Ok(())
    }
    /// The class models this object would publish now, or `None` when it must not (too few
    /// episodes, or a model its class should not inherit).
    fn publication(&self, _min_episodes: u64) -> Option<Publication> {
        None
    }
    /// Takes a class model of `kind` (tensors under the kind's prefix) from `source`; on error
    /// nothing changed and the message says why.
    fn inherit(
        &mut self,
        kind: ModelKind,
        _tensors: &HashMap<String, NamedTensor>,
        _source: &str,
    ) -> Result<(), AgentError> {
        Err(AgentError::Model(format!("a {} policy has no {kind} model to inherit into", self.method())))
    }
}

/// Uniform-random actions. Each episode's draw derives from `(seed, episode)`, so the answers
/// do not depend on how many calls came before.
pub struct RandomPolicy {
    seed: u64,
    action_box: ActionBox,
}

impl RandomPolicy {
    pub fn new(class: ClassName, seed: u64) -> Self {
        RandomPolicy { seed, action_box: class.action_box() }
    }
}

impl Policy for RandomPolicy {
    fn act(&mut self, episode: u64, _pre_state: &[f64]) -> Decision {
        let mut rng = seed::rng(self.seed, seed::stream::AGENT_POLICY, episode);
        Decision { action: self.action_box.sample(&mut rng), model_in_use: "random".into(), trust_factor: 0.0 }
    }

    fn method(&self) -> &'static str {
        "random"
    }
}

/// The same action every time.
pub struct FixedPolicy {
    action: Vec<f64>,
}

impl FixedPolicy {
    /// Checks `action` against the class's box.
    pub fn new(class: ClassName, action: Vec<f64>) -> Result<Self, AgentError> {
        class.action_box().validate(class, &action).map_err(|e| AgentError::Config(format!("--action: {e}")))?;
        Ok(FixedPolicy { action })
    }
}

impl Policy for FixedPolicy {
    fn act(&mut self, _episode: u64, _pre_state: &[f64]) -> Decision {
        Decision { action: self.action.clone(), model_in_use: "fixed".into(), trust_factor: 0.0 }
    }

    fn method(&self) -> &'static str {
        "fixed"
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn random_is_in_the_box_and_depends_only_on_seed_and_episode() {
        let b = ClassName::ArcWall.action_box();
        let mut p = RandomPolicy::new(ClassName::ArcWall, 7);
        let mut q = RandomPolicy::new(ClassName::ArcWall, 7);
        let a5 = p.act(5, &[]).action;
        for e in 0..100 {
            let a = p.act(e, &[]).action;
            b.validate(ClassName::ArcWall, &a).unwrap();
        }
        assert_eq!(q.act(5, &[]).action, a5);
        assert_ne!(q.act(6, &[]).action, a5);
        assert_ne!(RandomPolicy::new(ClassName::ArcWall, 8).act(5, &[]).action, a5);
    }

    #[test]
    fn fixed_refuses_an_action_outside_the_box_and_inherits_nothing() {
        let e = FixedPolicy::new(ClassName::ArcWall, vec![0.5, 0.5, 60.0]).err().unwrap();
        assert!(e.to_string().contains("--action") && e.to_string().contains("omega"), "{e}");
        let mut p = FixedPolicy::new(ClassName::ArcWall, vec![0.5, 0.5, 10.0]).unwrap();
        assert!(p.inherit(ModelKind::Reward, &HashMap::new(), "x").is_err());
        assert!(p.checkpoint_state().unwrap().is_none());
    }
}
