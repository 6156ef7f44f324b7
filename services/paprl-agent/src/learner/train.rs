//! How a learner trains: the normalisers refitted on everything observed, then minibatch
//! updates of each model of each ensemble member, the reward model on the rows the method
//! scores (`[s ⊕ a]`, `[s' ⊕ a]` or `[p(s, a) ⊕ a]`).

use paprl_core::features::{ACTION_DIM, POST_STATE_DIM, STATE_DIM};
use paprl_core::seed;
use rand::Rng;

use super::{Learner, Scoring, post_action_rows};
use crate::config::RewardInput;
use crate::error::AgentError;
use crate::model::Normalizer;

impl Learner {
    /// The reward model's training inputs for the replay rows `idx`: `[s ⊕ a]` (dqn),
    /// `[s' ⊕ a]` (pap, observed) or `[p(s, a) ⊕ a]` (pap, predicted: the rows the decision
    /// would feed `Q` for these actions, from member `member`'s transition model as it is now).
    pub(super) fn q_inputs(&mut self, idx: &[usize], member: usize) -> Vec<f32> {
        let r = &self.replay;
        let transition = if member == 0 { &self.transition } else { &self.extra[member - 1].transition };
        match (self.scoring, self.cfg.reward_input) {
            (Scoring::QOfState, _) => r.pre_action(idx),
            (Scoring::RewardOfPrediction, RewardInput::Observed) => r.post_action(idx),
            (Scoring::RewardOfPrediction, RewardInput::Predicted) => {
                let b = &mut self.buffers;
                let mut pa = r.pre_action(idx);
                transition.predict(&mut pa, &mut b.post, &mut b.scratch);
                let mut rows = Vec::new();
                post_action_rows(&b.post, &r.actions(idx), &mut rows);
                rows
            }
        }
    }

    /// Refits the normalisers on everything observed so far, then `updates_per_episode`
    /// minibatch updates of each model. Member 0 draws its minibatches as a single model
    /// does (so `--ensemble 1` is the paper's learner bit for bit); the others draw theirs,
    /// one after another, from a stream of their own.
    pub(super) fn train(&mut self) -> Result<(), AgentError> {
        let n = self.replay.len();
        if n < self.cfg.learning_starts.max(1) {
            return Ok(());
        }
        // A normaliser's statistics are per column, so those of `[s ⊕ a]` or `[s' ⊕ a]` rows
        // are those of the replay's own columns side by side: each column group is fitted
        // once, in place, with the bits of fitting the joined rows (and no copy of them).
        let r = &self.replay;
        let (pre, action) = (Normalizer::fit(&r.pre, STATE_DIM), Normalizer::fit(&r.action, ACTION_DIM));
        let reward = Normalizer::fit(&r.reward, 1);
        let (q_norms, t_norms) = if !self.scoring.predicts() {
            ((pre.beside(&action), reward), None)
        } else {
            let post = Normalizer::fit(&r.post, POST_STATE_DIM);
            ((post.beside(&action), reward), Some((pre.beside(&action), post)))
        };
        let members = std::iter::once((&mut self.own_q, &mut self.transition))
            .chain(self.extra.iter_mut().map(|m| (&mut m.q, &mut m.transition)));
        for (q, transition) in members {
            (q.input_norm, q.output_norm) = q_norms.clone();
            if let Some(t) = &t_norms {
                (transition.input_norm, transition.output_norm) = t.clone();
            }
        }
        let batch = self.cfg.batch.min(n);
        for _ in 0..self.cfg.updates_per_episode {
            let mut first = seed::rng(self.seed, seed::stream::MINIBATCH, self.updates);
            let mut others = seed::rng(self.seed, seed::stream::ENSEMBLE_MINIBATCH, self.updates);
            self.updates += 1;
            for member in 0..=self.extra.len() {
                let draw = if member == 0 { &mut first } else { &mut others };
                let idx: Vec<usize> = (0..batch).map(|_| draw.random_range(0..n)).collect();
                let x = self.q_inputs(&idx, member);
                let r = &self.replay;
                let (q, transition) = match member {
                    0 => (&mut self.own_q, &mut self.transition),
                    k => {
                        let m = &mut self.extra[k - 1];
                        (&mut m.q, &mut m.transition)
                    }
                };
                let loss_q = q.train_raw(&x, &r.rewards(&idx))?;
                let loss_t = if self.scoring.predicts() {
                    Some(transition.train_raw(&r.pre_action(&idx), &r.posts(&idx))?)
                } else {
                    None
                };
                if member == 0 {
                    self.last_loss.1 = Some(loss_q);
                    self.last_loss.0 = loss_t.or(self.last_loss.0);
                }
            }
        }
        Ok(())
    }
}
