//! Policies: how an object chooses its attributes from the ball's pre-interaction state, and
//! what it learns from the outcome. The reference policies (`random`, `fixed`) learn nothing;
//! the learning methods plug in behind the same trait.

use paprl_core::{ActionBox, ClassName, seed};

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
    /// The learning policies expose their models (checkpoints, publishing).
    fn as_learner(&self) -> Option<&crate::learner::Learner> {
        None
    }
    fn as_learner_mut(&mut self) -> Option<&mut crate::learner::Learner> {
        None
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
    /// `action` must already be validated against the class box.
    pub fn new(action: Vec<f64>) -> Self {
        FixedPolicy { action }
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
}
