//! What a learner keeps across restarts: its metadata and every model, optimiser moment and
//! replay row as named tensors, and their restoration (a bad checkpoint changes nothing).

use std::collections::HashMap;

use paprl_core::{ModelKind, seed};

use super::{Learner, Member};
use crate::error::AgentError;
use crate::model::{Arch, Mlp, NamedTensor};
use crate::policy::Policy;
use crate::replay::Replay;
use crate::state::LearnerMeta;

impl Learner {
    pub fn meta(&self) -> LearnerMeta {
        LearnerMeta {
            method: self.method().into(),
            class: self.class,
            seed: self.seed,
            config: self.cfg.clone(),
            learned: self.learned,
            updates: self.updates,
            trust: self.trust.state(),
            explore_offset: self.explore_offset,
            class_model_source: self.class_model_source.clone(),
            replay_next: self.replay.next(),
            last_loss_transition: self.last_loss.0,
            last_loss_reward: self.last_loss.1,
        }
    }

    /// Everything a restart needs, as named tensors (models, optimiser moments, replay).
    pub fn tensors(&self) -> Result<Vec<NamedTensor>, AgentError> {
        let mut t = self.own_q.export("q.", true)?;
        if self.scoring.predicts() {
            t.extend(self.transition.export(ModelKind::Transition.prefix(), true)?);
            t.extend(self.class_q.export("class_q.", false)?);
        }
        for (k, m) in self.extra.iter().enumerate() {
            t.extend(m.q.export(&member_prefix(k + 1, "q."), true)?);
            if self.scoring.predicts() {
                t.extend(m.transition.export(&member_prefix(k + 1, ModelKind::Transition.prefix()), true)?);
            }
        }
        t.extend(self.replay.export());
        Ok(t)
    }

    /// Restores from a checkpoint written by the same method, class and architecture; a bad
    /// checkpoint changes nothing.
    pub fn restore(&mut self, meta: &LearnerMeta, tensors: &HashMap<String, NamedTensor>) -> Result<(), AgentError> {
        if meta.method != self.method() || meta.class != self.class {
            return Err(AgentError::Model(format!(
                "checkpoint is of a {} {} agent; this one is {} {}",
                meta.class,
                meta.method,
                self.class,
                self.method()
            )));
        }
        if meta.config.hidden != self.cfg.hidden {
            return Err(AgentError::Model(format!(
                "checkpoint has hidden width {}; this agent {}",
                meta.config.hidden, self.cfg.hidden
            )));
        }
        if meta.config.ensemble != self.cfg.ensemble {
            return Err(AgentError::Model(format!(
                "checkpoint has an ensemble of {} members; this agent {}",
                meta.config.ensemble, self.cfg.ensemble
            )));
        }
        if meta.config.hidden_state_entries()? != self.hidden_entries {
            return Err(AgentError::Model(format!(
                "checkpoint's models see the pre-state entries {:?}; this agent's --state-features are {:?}",
                meta.config.state_features, self.cfg.state_features
            )));
        }
        let replay = Replay::import(self.cfg.replay, meta.replay_next, tensors)?;
        // Import into copies first so that a bad file changes nothing.
        let own_q = self.imported(&self.own_q.arch, "q.", tensors, true)?;
        let models = if self.scoring.predicts() {
            Some((
                self.imported(&self.transition.arch, ModelKind::Transition.prefix(), tensors, true)?,
                self.imported(&self.class_q.arch, "class_q.", tensors, false)?,
            ))
        } else {
            None
        };
        let extra = (1..self.cfg.ensemble)
            .map(|k| {
                let q = self.imported(&self.own_q.arch, &member_prefix(k, "q."), tensors, true)?;
                let transition = if self.scoring.predicts() {
                    let prefix = member_prefix(k, ModelKind::Transition.prefix());
                    self.imported(&self.transition.arch, &prefix, tensors, true)?
                } else {
                    self.placeholder(&self.transition.arch)?
                };
                Ok(Member { transition, q })
            })
            .collect::<Result<Vec<_>, AgentError>>()?;
        self.own_q = own_q;
        self.extra = extra;
        if let Some((transition, class_q)) = models {
            self.transition = transition;
            self.class_q = class_q;
        }
        self.replay = replay;
        self.learned = meta.learned;
        self.updates = meta.updates;
        self.trust.restore(&meta.trust);
        self.explore_offset = meta.explore_offset;
        self.class_model_source = meta.class_model_source.clone();
        self.last_loss = (meta.last_loss_transition, meta.last_loss_reward);
        Ok(())
    }

    /// A model of `arch` whose weights nothing reads before they are overwritten (or ever, for
    /// a DQN member's transition slot), so their fixed seed does not matter.
    pub(super) fn placeholder(&self, arch: &Arch) -> Result<Mlp, AgentError> {
        // The learning rate and weight decay travel with it: an imported or restored own model
        // trains on after this.
        Ok(Mlp::new(arch.clone(), self.cfg.lr, &mut seed::rng(0, seed::stream::PLACEHOLDER, 0))?
            .with_weight_decay(self.cfg.weight_decay))
    }

    /// A new model of `arch` holding `tensors` under `prefix`; the learner itself is untouched.
    pub(super) fn imported(
        &self,
        arch: &Arch,
        prefix: &str,
        tensors: &HashMap<String, NamedTensor>,
        with_optimizer: bool,
    ) -> Result<Mlp, AgentError> {
        let mut m = self.placeholder(arch)?;
        m.import(prefix, tensors, with_optimizer)?;
        Ok(m)
    }
}

/// Where member `k` (≥ 1) of an ensemble keeps a model in a checkpoint: `ens{k}.` before the
/// model's own prefix.
pub(super) fn member_prefix(k: usize, prefix: &str) -> String {
    format!("ens{k}.{prefix}")
}
