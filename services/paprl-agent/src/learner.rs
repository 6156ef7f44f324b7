//! The learning methods, composed from their parts. `pap` (the paper's): a local transition
//! model `p(s, a) → s'` and a reward model `Q(s', a) → r`, the action
//! `argmax_a Q(p(s, a), a)` over sampled candidates (`candidates.rs`), ε-greedy exploration
//! (`config.rs`), the trust factor between the object's own `o.Q` and its class's `c.Q`
//! (`trust.rs`), minibatches from the replay (`replay.rs`). `dqn` (PHYRE's baseline):
//! `Q(s, a) → r` on the pre-interaction state, the same argmax, no transition model, no trust
//! factor, no class model. With `--ensemble K` either method holds K own models, each trained on
//! its own minibatches, and scores a candidate by their mean.
//!
//! This file is the method as the paper states it: what scores an action ([`Scoring`]), how an
//! object acts (`act`: ε-greedy over `argmax` of the scores) and learns (`learn`: the trust
//! factor's evidence, the replay, training). The rest is one concern a file: training
//! (`learner/train.rs`), checkpoints (`learner/persist.rs`), inheritance and publication's
//! model files (`learner/inherit.rs`).
//!
//! Every random draw comes from our seeded RNG keyed by `(seed, stream, counter)`, so a seeded
//! agent fed the same requests returns the same actions and ends with the same weights.

use std::collections::HashMap;

use paprl_core::features::{ACTION_DIM, POST_STATE_DIM, STATE_DIM};
use paprl_core::{ActionBox, ClassName, ModelKind, seed};
use rand::Rng;

use crate::candidates;
use crate::config::LearnConfig;
use crate::error::AgentError;
use crate::model::{Arch, Mlp, NamedTensor, Scratch};
use crate::policy::{Decision, Policy, PolicyState, Publication, Transition};
use crate::replay::Replay;
use crate::state::LearnerMeta;
use crate::trust::{InUse, Trust};

mod inherit;
mod persist;
mod train;

/// What scores a candidate action: the one difference between the paper's method and PHYRE's
/// baseline. Every other difference follows from it — `Q(s, a)` needs no transition model, so a
/// DQN object has nothing to inherit, publish, or weigh a trust factor between.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Scoring {
    /// `pap`: the reward model over the transition model's prediction, `Q(p(s, a), a)`.
    RewardOfPrediction,
    /// `dqn`: `Q(s, a)` on the pre-interaction state.
    QOfState,
}

impl Scoring {
    /// The method's name on the wire and in files.
    pub fn method(self) -> &'static str {
        match self {
            Scoring::RewardOfPrediction => "pap",
            Scoring::QOfState => "dqn",
        }
    }

    /// Whether it predicts the post-state: a transition model, and with it a class model, a
    /// trust factor and publications.
    fn predicts(self) -> bool {
        self == Scoring::RewardOfPrediction
    }

    /// The reward model's architecture: `[s' ⊕ a]` or `[s ⊕ a]` in, one value out.
    fn q_arch(self, hidden: usize) -> Arch {
        let input = if self.predicts() { ModelKind::Reward.input_dim() } else { STATE_DIM + ACTION_DIM };
        Arch { input, hidden, output: 1 }
    }
}

/// The paper's method (`pap`) or PHYRE's baseline (`dqn`), as its [`Scoring`] says.
pub struct Learner {
    scoring: Scoring,
    class: ClassName,
    action_box: ActionBox,
    seed: u64,
    cfg: LearnConfig,
    /// `p(s, a) → s'`; unused by dqn.
    transition: Mlp,
    /// pap: `o.Q(s', a)`; dqn: `Q(s, a)`.
    own_q: Mlp,
    /// pap only: the class model `c.Q`, frozen.
    class_q: Mlp,
    class_model_source: String,
    /// Ensemble members after the first (`--ensemble` − 1 of them); member 0 is `transition`
    /// and `own_q`, the models an object publishes and checkpoints as its own.
    extra: Vec<Member>,
    trust: Trust,
    /// Added to `learned` in the ε schedule: an object that inherited its class model at join
    /// starts at the schedule's end.
    explore_offset: u64,
    replay: Replay,
    learned: u64,
    updates: u64,
    /// Last minibatch losses (transition, reward), normalised units.
    last_loss: (Option<f32>, Option<f32>),
    buffers: Buffers,
    /// Pre-state entries no model sees (`--state-features`): fed as 0, and the first layer's
    /// weights on them held at 0 in every model whose input holds the pre-state.
    hidden_entries: Vec<usize>,
}

/// One more member of an ensemble: its own transition model (unused by dqn) and reward model
/// (dqn: its Q), initialised from its own draws.
struct Member {
    transition: Mlp,
    q: Mlp,
}

/// Reused buffers of the argmax: no allocation per decision beyond the candidates.
#[derive(Default)]
struct Buffers {
    rows: Vec<f32>,
    post: Vec<f32>,
    q: Vec<f32>,
    /// The members' scores summed, for an ensemble.
    sum: Vec<f32>,
    scratch: Scratch,
}

/// One model pair's scores of `actions` from `pre` into `b.q`: `Q(p(s, a), a)` (pap) or
/// `Q(s, a)` (dqn). The state is the same for every candidate, so it enters the first layer
/// once.
fn score_one(scoring: Scoring, transition: &Mlp, q: &Mlp, pre: &[f32], actions: &[f32], b: &mut Buffers) {
    b.rows.clear();
    b.rows.extend_from_slice(actions);
    if !scoring.predicts() {
        q.predict_with_prefix(pre, &mut b.rows, &mut b.q, &mut b.scratch);
        return;
    }
    transition.predict_with_prefix(pre, &mut b.rows, &mut b.post, &mut b.scratch);
    post_action_rows(&b.post, actions, &mut b.rows);
    q.predict(&mut b.rows, &mut b.q, &mut b.scratch);
}

fn transition_arch(hidden: usize) -> Arch {
    Arch { input: ModelKind::Transition.input_dim(), hidden, output: ModelKind::Transition.output_dim() }
}

/// `out` = the rows `[post ⊕ action]`, the reward model's inputs, from flat columns.
fn post_action_rows(post: &[f32], actions: &[f32], out: &mut Vec<f32>) {
    const ROW: usize = POST_STATE_DIM + ACTION_DIM;
    let rows = (post.len() / POST_STATE_DIM).min(actions.len() / ACTION_DIM);
    out.clear();
    out.resize(rows * ROW, 0.0);
    // Fixed-size copies into a sized buffer: two `extend_from_slice` per row cost a tenth of a
    // decision's time outside the kernel.
    for ((o, s), a) in
        out.chunks_exact_mut(ROW).zip(post.chunks_exact(POST_STATE_DIM)).zip(actions.chunks_exact(ACTION_DIM))
    {
        o[..POST_STATE_DIM].copy_from_slice(s);
        o[POST_STATE_DIM..].copy_from_slice(a);
    }
}

impl Learner {
    pub fn new(class: ClassName, scoring: Scoring, seed_value: u64, cfg: LearnConfig) -> Result<Learner, AgentError> {
        cfg.validate()?;
        // Member k draws its initial weights at index k of the streams (member 0 at 0).
        let init = |arch: Arch, stream: u64, k: u64| {
            Ok::<_, candle_core::Error>(
                Mlp::new(arch, cfg.lr, &mut seed::rng(seed_value, stream, k))?.with_weight_decay(cfg.weight_decay),
            )
        };
        let transition = init(transition_arch(cfg.hidden), seed::stream::INIT_TRANSITION, 0)?;
        let own_q = init(scoring.q_arch(cfg.hidden), seed::stream::INIT_OWN_Q, 0)?;
        let class_q = init(scoring.q_arch(cfg.hidden), seed::stream::INIT_CLASS_Q, 0)?;
        let extra = (1..cfg.ensemble as u64)
            .map(|k| {
                Ok(Member {
                    transition: init(transition_arch(cfg.hidden), seed::stream::INIT_TRANSITION, k)?,
                    q: init(scoring.q_arch(cfg.hidden), seed::stream::INIT_OWN_Q, k)?,
                })
            })
            .collect::<Result<Vec<_>, AgentError>>()?;
        let mut l = Learner {
            scoring,
            class,
            action_box: class.action_box(),
            seed: seed_value,
            replay: Replay::new(cfg.replay),
            trust: Trust::new(cfg.trust_window, cfg.trust_threshold, cfg.trust_rule, InUse::Own),
            transition,
            own_q,
            class_q,
            class_model_source: "fresh".into(),
            extra,
            explore_offset: 0,
            learned: 0,
            updates: 0,
            last_loss: (None, None),
            buffers: Buffers::default(),
            hidden_entries: cfg.hidden_state_entries()?,
            cfg,
        };
        l.mask_models()?;
        if let (Some(path), true) = (l.cfg.class_model.clone(), scoring.predicts()) {
            let file = crate::checkpoint::read(&path).map_err(|e| AgentError::Config(format!("--class-model {e}")))?;
            l.inherit_reward(&file.tensors, &path.display().to_string())
                .map_err(|e| AgentError::Config(format!("--class-model {}: {e}", path.display())))?;
        }
        Ok(l)
    }

    /// Zeroes the first-layer weights on the hidden pre-state entries of every model whose
    /// input holds the pre-state (the transition models; dqn's Qs). No-op without a mask, so
    /// the default learner is the paper's bit for bit.
    fn mask_models(&mut self) -> Result<(), AgentError> {
        let cols = &self.hidden_entries;
        if cols.is_empty() {
            return Ok(());
        }
        self.transition.zero_input_columns(cols)?;
        for m in &mut self.extra {
            m.transition.zero_input_columns(cols)?;
        }
        if !self.scoring.predicts() {
            self.own_q.zero_input_columns(cols)?;
            self.extra.iter_mut().try_for_each(|m| m.q.zero_input_columns(cols))?;
        }
        Ok(())
    }

    /// `pre` with the hidden entries set to 0: what every model is fed and the replay keeps.
    fn seen(&self, pre: &[f64]) -> Vec<f64> {
        let mut v = pre.to_vec();
        for &i in &self.hidden_entries {
            if let Some(x) = v.get_mut(i) {
                *x = 0.0;
            }
        }
        v
    }

    fn q(&self, own: bool) -> &Mlp {
        if !self.scoring.predicts() || own { &self.own_q } else { &self.class_q }
    }

    /// Scores `actions` (`[n, 3]`) from `pre` into `self.buffers.q` with the own (`own`) or
    /// class reward model: `Q(p(s, a), a)` (pap) or `Q(s, a)` (dqn), averaged over the
    /// ensemble's members. The class model is one network; each member's transition model
    /// feeds it.
    fn score(&mut self, pre: &[f32], actions: &[f32], own: bool) {
        let own = !self.scoring.predicts() || own;
        let b = &mut self.buffers;
        score_one(self.scoring, &self.transition, if own { &self.own_q } else { &self.class_q }, pre, actions, b);
        if self.extra.is_empty() {
            return;
        }
        b.sum.clear();
        b.sum.extend_from_slice(&b.q);
        for m in &self.extra {
            score_one(self.scoring, &m.transition, if own { &m.q } else { &self.class_q }, pre, actions, b);
            b.sum.iter_mut().zip(&b.q).for_each(|(s, &x)| *s += x);
        }
        let k = (1 + self.extra.len()) as f32;
        b.q.clear();
        b.q.extend(b.sum.iter().map(|&s| s / k));
    }

    /// `|r − Q(p(s, a), a)|` of the own (`own`) or class model for the action taken.
    fn error(&mut self, t: &Transition, own: bool) -> f64 {
        let pre: Vec<f32> = t.pre_state.iter().map(|&x| x as f32).collect();
        let a: Vec<f32> = t.action.iter().map(|&x| x as f32).collect();
        self.score(&pre, &a, own);
        (t.reward - f64::from(self.buffers.q[0])).abs()
    }

    pub fn learned(&self) -> u64 {
        self.learned
    }
}

impl Policy for Learner {
    fn act(&mut self, episode: u64, pre_state: &[f64]) -> Decision {
        let mut explore = seed::rng(self.seed, seed::stream::EXPLORE, episode);
        let eps = self.cfg.epsilon(self.learned + self.explore_offset);
        let action = if explore.random::<f64>() < eps {
            self.action_box.sample(&mut explore)
        } else {
            let candidates = candidates::sample(&self.action_box, self.cfg.candidates, self.seed, episode);
            let pre: Vec<f32> = self.seen(pre_state).iter().map(|&x| x as f32).collect();
            self.score(&pre, &candidates, self.trust.in_use() == InUse::Own);
            candidates::action(&self.action_box, &candidates, candidates::argmax(&self.buffers.q))
        };
        Decision { action, model_in_use: self.model_in_use(), trust_factor: self.trust_factor_now() }
    }

    fn learn(&mut self, t: &Transition) {
        let masked;
        let t = if self.hidden_entries.is_empty() {
            t
        } else {
            masked = Transition { pre_state: self.seen(&t.pre_state), ..t.clone() };
            &masked
        };
        if self.scoring.predicts() {
            let own = self.trust.in_use() == InUse::Own;
            let (in_use, other) = (self.error(t, own), self.error(t, !own));
            if let Some((from, to)) = self.trust.record(in_use, other) {
                tracing::info!(
                    from = from.as_str(),
                    to = to.as_str(),
                    switches = self.trust.switches(),
                    "trust factor at or below threshold: switching reward model"
                );
            }
        }
        self.replay.push(t);
        self.learned += 1;
        if let Err(e) = self.train() {
            tracing::error!(error = %e, "training step failed; the models keep their previous weights");
        }
    }

    fn method(&self) -> &'static str {
        self.scoring.method()
    }

    fn model_in_use(&self) -> String {
        if self.scoring.predicts() { self.trust.in_use().as_str().into() } else { self.method().into() }
    }

    fn trust_factor_now(&self) -> f64 {
        if self.scoring.predicts() { self.trust.trust_factor() } else { 0.0 }
    }

    fn switches(&self) -> u32 {
        self.trust.switches()
    }

    fn class_model(&self) -> String {
        if self.scoring.predicts() { self.class_model_source.clone() } else { String::new() }
    }

    fn checkpoint_state(&self) -> Result<Option<PolicyState>, AgentError> {
        let meta_json = serde_json::to_string(&self.meta()).map_err(|e| AgentError::Model(e.to_string()))?;
        Ok(Some(PolicyState { tensors: self.tensors()?, meta_json }))
    }

    fn restore_state(&mut self, state: &PolicyState) -> Result<(), AgentError> {
        let meta: LearnerMeta = serde_json::from_str(&state.meta_json)
            .map_err(|e| AgentError::Model(format!("learner state does not parse: {e}")))?;
        let tensors: HashMap<String, NamedTensor> = state.tensors.iter().map(|t| (t.name.clone(), t.clone())).collect();
        self.restore(&meta, &tensors)
    }

    /// Its own reward model and transition model — but only once it learned from
    /// `min_episodes` and, when a real class model exists, while its own trust factor is at
    /// least that model's, so an object never hands on a model worse than the one its class
    /// already has. Before a class model arrived, `c.Q` is the fresh, untrained network, which
    /// is no model to beat (as for switching, `trust.rs`): by chance it can look better than a
    /// young own model for a while, and comparing with it held back a class's first
    /// publication for no reason.
    fn publication(&self, min_episodes: u64) -> Option<Publication> {
        if !self.scoring.predicts() || self.learned < min_episodes || !self.trust.has_evidence() {
            return None;
        }
        let (own, class) = self.trust.trust_factors();
        if self.trust.class_available() && own < class {
            return None;
        }
        Some(Publication {
            reward: self.own_q.export(ModelKind::Reward.prefix(), false).ok()?,
            transition: self.transition.export(ModelKind::Transition.prefix(), false).ok()?,
            hidden: self.cfg.hidden,
            trust_factor: own,
            loss_reward: f64::from(self.last_loss.1.unwrap_or(f32::NAN)),
            loss_transition: f64::from(self.last_loss.0.unwrap_or(f32::NAN)),
            episodes: self.learned,
        })
    }

    fn inherit(
        &mut self,
        kind: ModelKind,
        tensors: &HashMap<String, NamedTensor>,
        source: &str,
    ) -> Result<(), AgentError> {
        match kind {
            ModelKind::Reward => self.inherit_reward(tensors, source),
            ModelKind::Transition => self.inherit_transition(tensors, source),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::RewardInput;

    fn cfg() -> LearnConfig {
        LearnConfig { candidates: 500, learning_starts: 4, ..LearnConfig::default() }
    }

    #[test]
    fn post_action_rows_interleave_each_post_state_with_its_action() {
        let n = 5;
        let post: Vec<f32> = (0..n * POST_STATE_DIM).map(|i| i as f32).collect();
        let actions: Vec<f32> = (0..n * ACTION_DIM).map(|i| -(i as f32) - 0.5).collect();
        let mut out = vec![7.0; 3];
        post_action_rows(&post, &actions, &mut out);
        let want: Vec<f32> = (0..n)
            .flat_map(|r| {
                let s = &post[r * POST_STATE_DIM..(r + 1) * POST_STATE_DIM];
                let a = &actions[r * ACTION_DIM..(r + 1) * ACTION_DIM];
                s.iter().chain(a).copied().collect::<Vec<_>>()
            })
            .collect();
        assert_eq!(out, want);
    }

    fn transition(episode: u64, a: Vec<f64>) -> Transition {
        let pre: Vec<f64> = (0..STATE_DIM).map(|i| (i as f64 + episode as f64 * 0.1).sin()).collect();
        let post: Vec<f64> = (0..POST_STATE_DIM).map(|i| pre[i] * a[0] - a[2]).collect();
        let reward = 1.0 / (1.0 + (a[2] - 0.1).abs() * 5.0);
        Transition { episode, pre_state: pre, action: a, post_state: post, reward }
    }

    fn drive(l: &mut Learner, episodes: u64) -> Vec<Vec<f64>> {
        let mut actions = Vec::new();
        for e in 0..episodes {
            let pre: Vec<f64> = (0..STATE_DIM).map(|i| (i as f64 + e as f64 * 0.1).sin()).collect();
            let d = l.act(e, &pre);
            ClassName::RotatingWall.action_box().validate(ClassName::RotatingWall, &d.action).unwrap();
            l.learn(&transition(e, d.action.clone()));
            actions.push(d.action);
        }
        actions
    }

    #[test]
    fn same_seed_same_requests_same_actions_and_weights() {
        for dqn in [false, true] {
            let scoring = if dqn { Scoring::QOfState } else { Scoring::RewardOfPrediction };
            let mut a = Learner::new(ClassName::RotatingWall, scoring, 9, cfg()).unwrap();
            let mut b = Learner::new(ClassName::RotatingWall, scoring, 9, cfg()).unwrap();
            assert_eq!(drive(&mut a, 60), drive(&mut b, 60));
            assert_eq!(a.tensors().unwrap(), b.tensors().unwrap());
            assert_eq!(a.meta(), b.meta());
            let mut c = Learner::new(ClassName::RotatingWall, scoring, 10, cfg()).unwrap();
            assert_ne!(drive(&mut c, 60), drive(&mut a, 60), "the seed does nothing");
        }
    }

    #[test]
    fn state_features_hide_the_other_entries_from_every_model() {
        // Two learners, one fed pre-states whose hidden entries (all but x and e) are changed:
        // with the mask they act and end alike, and the first layer's weights on those entries
        // stay 0; without it the same change changes the actions.
        let shifted = |t: &Transition, hidden: &[usize]| {
            let mut u = t.clone();
            // Not a constant shift, which the input normaliser would undo.
            hidden.iter().for_each(|&i| u.pre_state[i] = (t.episode as f64 * 0.37 + i as f64).cos() * 3.0);
            u
        };
        let run = |l: &mut Learner, shift: bool| {
            let hidden =
                LearnConfig { state_features: vec!["x".into(), "e".into()], ..cfg() }.hidden_state_entries().unwrap();
            let mut actions = Vec::new();
            for e in 0..60 {
                let mut t = transition(e, vec![0.0; ACTION_DIM]);
                if shift {
                    t = shifted(&t, &hidden);
                }
                let d = l.act(e, &t.pre_state);
                let t = Transition { action: d.action.clone(), ..transition(e, d.action.clone()) };
                l.learn(&if shift { shifted(&t, &hidden) } else { t });
                actions.push(d.action);
            }
            actions
        };
        // Greedy from the first episode, so every action comes from the models.
        let greedy = LearnConfig { epsilon_start: 0.0, epsilon_end: 0.0, ..cfg() };
        let masked = LearnConfig { state_features: vec!["x".into(), "e".into()], ..greedy.clone() };
        for dqn in [false, true] {
            let scoring = if dqn { Scoring::QOfState } else { Scoring::RewardOfPrediction };
            let mut a = Learner::new(ClassName::RotatingWall, scoring, 4, masked.clone()).unwrap();
            let mut b = Learner::new(ClassName::RotatingWall, scoring, 4, masked.clone()).unwrap();
            assert_eq!(run(&mut a, false), run(&mut b, true), "dqn {dqn}");
            assert_eq!(a.tensors().unwrap(), b.tensors().unwrap(), "dqn {dqn}");
            let name = if dqn { "q.fc0.weight" } else { "transition.fc0.weight" };
            let w = a.tensors().unwrap().into_iter().find(|t| t.name == name).unwrap();
            let (rows, cols) = (w.shape[0], w.shape[1]);
            assert_eq!(cols, STATE_DIM + ACTION_DIM);
            for r in 0..rows {
                for c in 0..cols {
                    let hidden = ![0, 7].contains(&c) && c < STATE_DIM;
                    assert_eq!(w.data[r * cols + c] == 0.0, hidden, "{name}[{r}, {c}] = {}", w.data[r * cols + c]);
                }
            }
            let mut c = Learner::new(ClassName::RotatingWall, scoring, 4, greedy.clone()).unwrap();
            let mut d = Learner::new(ClassName::RotatingWall, scoring, 4, greedy.clone()).unwrap();
            assert_ne!(run(&mut c, false), run(&mut d, true), "dqn {dqn}: the change changes nothing unmasked");
        }
        // A transition model that read every entry is projected onto x and e when plugged in,
        // and a checkpoint of one mask does not restore into an agent of another.
        let full = Learner::new(ClassName::RotatingWall, Scoring::RewardOfPrediction, 5, cfg()).unwrap();
        let tensors: HashMap<String, NamedTensor> =
            full.transition.export("transition.", false).unwrap().into_iter().map(|t| (t.name.clone(), t)).collect();
        let mut m = Learner::new(ClassName::RotatingWall, Scoring::RewardOfPrediction, 6, masked.clone()).unwrap();
        m.inherit_transition(&tensors, "test").unwrap();
        let w = m.transition.export("transition.", false).unwrap().into_iter().find(|t| t.name.ends_with("fc0.weight"));
        let w = w.unwrap();
        assert!(w.data.chunks_exact(12).all(|r| r[1..7].iter().chain(&r[8..9]).all(|&x| x == 0.0)));
        assert!(w.data.chunks_exact(12).any(|r| r[0] != 0.0 && r[7] != 0.0));
        let mut full = full;
        let before = full.tensors().unwrap();
        let e = full.restore_state(&m.checkpoint_state().unwrap().unwrap()).unwrap_err().to_string();
        assert!(e.contains("--state-features are []"), "{e}");
        assert_eq!(full.tensors().unwrap(), before);
    }

    #[test]
    fn a_low_trust_factor_switches_models_after_the_window() {
        // Threshold 1 and the paper's rule: any error at all switches, but never before K episodes.
        let c =
            LearnConfig { trust_window: 5, trust_threshold: 1.0, trust_rule: crate::trust::TrustRule::Paper, ..cfg() };
        let mut l = Learner::new(ClassName::RotatingWall, Scoring::RewardOfPrediction, 1, c).unwrap();
        assert_eq!(l.model_in_use(), "own");
        drive(&mut l, 4);
        assert_eq!(l.switches(), 0, "switched before the trust window was full");
        drive(&mut l, 1);
        assert_eq!((l.switches(), l.model_in_use().as_str()), (1, "class"));
    }

    #[test]
    fn the_reward_model_trains_on_the_post_state_its_reward_input_names() {
        let idx = [0, 3, 7];
        let rows = |input| {
            let mut l = Learner::new(
                ClassName::RotatingWall,
                Scoring::RewardOfPrediction,
                5,
                LearnConfig { reward_input: input, ..cfg() },
            )
            .unwrap();
            drive(&mut l, 12);
            let mut pa = l.replay.pre_action(&idx);
            let mut predicted = Vec::new();
            l.transition.predict(&mut pa, &mut predicted, &mut Scratch::default());
            (l.q_inputs(&idx, 0), l.replay.post_action(&idx), predicted, l.replay.actions(&idx))
        };
        let (observed_rows, observed, _, _) = rows(RewardInput::Observed);
        assert_eq!(observed_rows, observed);
        let (predicted_rows, observed, predicted, actions) = rows(RewardInput::Predicted);
        let width = POST_STATE_DIM + ACTION_DIM;
        assert_eq!(predicted_rows.len(), idx.len() * width);
        for (i, row) in predicted_rows.chunks_exact(width).enumerate() {
            assert_eq!(&row[..POST_STATE_DIM], &predicted[i * POST_STATE_DIM..(i + 1) * POST_STATE_DIM]);
            assert_eq!(&row[POST_STATE_DIM..], &actions[i * ACTION_DIM..(i + 1) * ACTION_DIM]);
        }
        // The trained transition model is not exact on these rows, so the two inputs differ.
        assert_ne!(predicted_rows, observed);
        // And a dqn learner's rows are the pre-state's, whatever the setting says.
        let mut d = Learner::new(
            ClassName::RotatingWall,
            Scoring::QOfState,
            5,
            LearnConfig { reward_input: RewardInput::Predicted, ..cfg() },
        )
        .unwrap();
        drive(&mut d, 12);
        assert_eq!(d.q_inputs(&idx, 0), d.replay.pre_action(&idx));
    }

    #[test]
    fn it_publishes_after_min_episodes_unless_a_real_class_model_is_better() {
        // No class model yet: the fresh c.Q is no bar, whatever the two trust factors say.
        let mut l = Learner::new(ClassName::RotatingWall, Scoring::RewardOfPrediction, 2, cfg()).unwrap();
        drive(&mut l, 10);
        assert!(l.publication(20).is_none(), "published before min_episodes");
        assert!(l.publication(10).is_some(), "a fresh c.Q held the first publication back");
        // A real class model, far better than a new object's untrained own model: no publication.
        let mut teacher = Learner::new(ClassName::RotatingWall, Scoring::RewardOfPrediction, 3, cfg()).unwrap();
        drive(&mut teacher, 300);
        let published = teacher.publication(1).expect("the teacher publishes");
        let map = |t: Vec<NamedTensor>| -> HashMap<String, NamedTensor> {
            t.into_iter().map(|t| (t.name.clone(), t)).collect()
        };
        // The heir never trains (learning_starts), so its own o.Q stays the untrained one.
        let mut heir = Learner::new(
            ClassName::RotatingWall,
            Scoring::RewardOfPrediction,
            4,
            LearnConfig { learning_starts: 1000, ..cfg() },
        )
        .unwrap();
        heir.inherit_transition(&map(published.transition), "test").unwrap();
        heir.inherit_reward(&map(published.reward), "test").unwrap();
        drive(&mut heir, 10);
        let (own, class) = heir.trust.trust_factors();
        assert!(own < class, "the test needs the class model ahead: own {own}, class {class}");
        assert!(heir.publication(1).is_none(), "handed on a model worse than its class's");
    }

    #[test]
    fn an_ensemble_scores_its_members_mean_and_checkpoints_every_member() {
        let c = LearnConfig { ensemble: 3, ..cfg() };
        let mut a = Learner::new(ClassName::RotatingWall, Scoring::RewardOfPrediction, 3, c.clone()).unwrap();
        drive(&mut a, 40);
        let pre: Vec<f32> = (0..STATE_DIM).map(|i| i as f32 * 0.1).collect();
        let actions = candidates::sample(&a.action_box, 50, 1, 0);
        a.score(&pre, &actions, true);
        let mean = a.buffers.q.clone();
        let mut b = Buffers::default();
        let mut sum = [0f32; 50];
        let mut each = Vec::new();
        for (t, q) in std::iter::once((&a.transition, &a.own_q)).chain(a.extra.iter().map(|m| (&m.transition, &m.q))) {
            score_one(Scoring::RewardOfPrediction, t, q, &pre, &actions, &mut b);
            sum.iter_mut().zip(&b.q).for_each(|(s, &x)| *s += x);
            each.push(b.q.clone());
        }
        assert_eq!(mean, sum.iter().map(|&s| s / 3.0).collect::<Vec<_>>());
        assert!(each[0] != each[1] && each[1] != each[2], "the members are one model three times");
        // A restart holds every member: the same tensors and, from there, the same actions.
        let state = a.checkpoint_state().unwrap().unwrap();
        assert!(state.tensors.iter().any(|t| t.name == "ens2.transition.fc1.weight.adam_m"));
        let mut r = Learner::new(ClassName::RotatingWall, Scoring::RewardOfPrediction, 3, c.clone()).unwrap();
        r.restore_state(&state).unwrap();
        assert_eq!(r.tensors().unwrap(), a.tensors().unwrap());
        assert_eq!(drive(&mut r, 5), drive(&mut a, 5));
        // A single-model agent refuses it and is unchanged.
        let mut single = Learner::new(ClassName::RotatingWall, Scoring::RewardOfPrediction, 4, cfg()).unwrap();
        let before = single.tensors().unwrap();
        let e = single.restore_state(&state).unwrap_err().to_string();
        assert!(e.contains("ensemble of 3 members; this agent 1"), "{e}");
        assert_eq!(single.tensors().unwrap(), before);
        // DQN's ensemble: same seed, same actions; a member's Q is checkpointed, no transition.
        let d = LearnConfig { ensemble: 2, ..cfg() };
        let mut x = Learner::new(ClassName::RotatingWall, Scoring::QOfState, 5, d.clone()).unwrap();
        let mut y = Learner::new(ClassName::RotatingWall, Scoring::QOfState, 5, d).unwrap();
        assert_eq!(drive(&mut x, 40), drive(&mut y, 40));
        let names: Vec<String> = x.tensors().unwrap().into_iter().map(|t| t.name).collect();
        assert!(
            names.iter().any(|n| n == "ens1.q.fc0.weight") && !names.iter().any(|n| n.starts_with("ens1.transition."))
        );
        let mut z =
            Learner::new(ClassName::RotatingWall, Scoring::QOfState, 5, LearnConfig { ensemble: 2, ..cfg() }).unwrap();
        z.restore_state(&x.checkpoint_state().unwrap().unwrap()).unwrap();
        assert_eq!(z.tensors().unwrap(), x.tensors().unwrap());
        assert_eq!(drive(&mut z, 5), drive(&mut x, 5));
    }

    #[test]
    fn weight_decay_reaches_every_model_and_a_restored_one() {
        let decayed = LearnConfig { weight_decay: 0.5, ensemble: 2, ..cfg() };
        let run = |l: &mut Learner, episodes: std::ops::Range<u64>| {
            for e in episodes {
                let pre: Vec<f64> = (0..STATE_DIM).map(|i| (i as f64 + e as f64 * 0.1).sin()).collect();
                let d = l.act(e, &pre);
                l.learn(&transition(e, d.action));
            }
        };
        for dqn in [false, true] {
            let scoring = if dqn { Scoring::QOfState } else { Scoring::RewardOfPrediction };
            let mut plain =
                Learner::new(ClassName::RotatingWall, scoring, 3, LearnConfig { ensemble: 2, ..cfg() }).unwrap();
            let mut a = Learner::new(ClassName::RotatingWall, scoring, 3, decayed.clone()).unwrap();
            run(&mut plain, 0..30);
            run(&mut a, 0..30);
            // Every trained tensor (each member's models; the frozen c.Q aside) differs.
            let (p, d) = (plain.tensors().unwrap(), a.tensors().unwrap());
            let trained = |n: &str| !n.starts_with("class_q.") && (n.ends_with(".weight") || n.ends_with(".bias"));
            let pairs: Vec<_> = p.iter().zip(&d).filter(|(t, _)| trained(&t.name)).collect();
            assert_eq!(pairs.len(), if dqn { 2 * 6 } else { 4 * 6 }, "two members' models, six tensors each");
            for (tp, td) in pairs {
                assert_eq!(tp.name, td.name);
                assert_ne!(tp, td, "{}: λ changed nothing (dqn {dqn})", tp.name);
            }
            // A learner restored from a checkpoint trains on with its own λ: it stays with `a`.
            let state = a.checkpoint_state().unwrap().unwrap();
            let mut b = Learner::new(ClassName::RotatingWall, scoring, 3, decayed.clone()).unwrap();
            b.restore_state(&state).unwrap();
            run(&mut a, 30..50);
            run(&mut b, 30..50);
            assert_eq!(a.tensors().unwrap(), b.tensors().unwrap(), "dqn {dqn}");
        }
    }

    #[test]
    fn checkpoint_state_restores_exactly_and_a_bad_one_changes_nothing() {
        let mut a = Learner::new(ClassName::RotatingWall, Scoring::RewardOfPrediction, 3, cfg()).unwrap();
        drive(&mut a, 30);
        let state = a.checkpoint_state().unwrap().unwrap();
        let mut b = Learner::new(ClassName::RotatingWall, Scoring::RewardOfPrediction, 4, cfg()).unwrap();
        b.restore_state(&state).unwrap();
        assert_eq!((b.tensors().unwrap(), b.meta().learned), (a.tensors().unwrap(), 30));
        let mut bad = state.clone();
        bad.tensors.retain(|t| t.name != "replay.post");
        let mut c = Learner::new(ClassName::RotatingWall, Scoring::RewardOfPrediction, 4, cfg()).unwrap();
        let before = c.tensors().unwrap();
        assert!(c.restore_state(&bad).unwrap_err().to_string().contains("replay.post"));
        assert_eq!(c.tensors().unwrap(), before);
    }
}
