//! What a learner takes from and hands to its class: an inherited reward model `c.Q` (which
//! the trust factor weighs against the object's own), an inherited transition model (plugged
//! in as its own: PaP-offline), and the reward model in use as a file.

use std::collections::HashMap;

use paprl_core::ModelKind;

use super::Learner;
use crate::error::AgentError;
use crate::model::NamedTensor;
use crate::trust::InUse;

impl Learner {
    /// Makes `tensors` (`q.*`, a class reward model) this object's c.Q. Before the first
    /// episode the object then starts on it (it inherited); later it becomes the alternative.
    pub fn inherit_reward(&mut self, tensors: &HashMap<String, NamedTensor>, source: &str) -> Result<(), AgentError> {
        if !self.scoring.predicts() {
            return Err(AgentError::Model("dqn agents inherit nothing (PHYRE's baseline has no class model)".into()));
        }
        let q = self.imported(&self.class_q.arch, ModelKind::Reward.prefix(), tensors, false).map_err(|e| {
            AgentError::Model(format!(
                "cannot inherit {source}: {e} (this object's reward model has architecture {:?})",
                self.class_q.arch
            ))
        })?;
        self.class_q = q;
        self.class_model_source = source.to_string();
        self.trust.class_arrived();
        if self.learned == 0 {
            self.trust.start_on(InUse::Class);
            // It starts from what its class knows: no random-exploration phase.
            self.explore_offset = self.cfg.epsilon_decay_episodes;
        }
        Ok(())
    }

    /// Plugs a class transition model (`transition.*`) in as this object's own, which keeps
    /// learning online from there (PaP-offline when it was pretrained).
    pub fn inherit_transition(
        &mut self,
        tensors: &HashMap<String, NamedTensor>,
        source: &str,
    ) -> Result<(), AgentError> {
        if !self.scoring.predicts() {
            return Err(AgentError::Model("dqn agents have no transition model".into()));
        }
        let t = self.imported(&self.transition.arch, ModelKind::Transition.prefix(), tensors, false).map_err(|e| {
            AgentError::Model(format!(
                "cannot inherit {source}: {e} (this object's transition model has architecture {:?})",
                self.transition.arch
            ))
        })?;
        // Every member starts from it; their own minibatches set them apart from there.
        let mut members = Vec::with_capacity(self.extra.len());
        for _ in &self.extra {
            members.push(self.imported(&self.transition.arch, ModelKind::Transition.prefix(), tensors, false)?);
        }
        self.transition = t;
        self.extra.iter_mut().zip(members).for_each(|(m, t)| m.transition = t);
        // A model that read the entries this object hides would otherwise take their 0 as a
        // real value; with its weights there zeroed it is projected onto what this one sees.
        self.mask_models()
    }

    /// The reward model in use, as a model file (`q.*` tensors) another object can inherit.
    pub fn export_q(&self) -> Result<Vec<NamedTensor>, AgentError> {
        Ok(self.q(self.trust.in_use() == InUse::Own).export(ModelKind::Reward.prefix(), false)?)
    }
}
