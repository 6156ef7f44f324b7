//! The learning policies. `pap` (the paper's): a local transition model `p(s, a) → s'` and a
//! reward model `Q(s', a) → r`, the action `argmax_a Q(p(s, a), a)` over N sampled candidates,
//! ε-greedy exploration, and the trust factor choosing between the object's own `o.Q` and its
//! class's `c.Q`. `dqn` (PHYRE's baseline): `Q(s, a) → r` on the pre-interaction state, the same
//! N-sample argmax, no transition model, no trust factor.
//!
//! Every random draw comes from our seeded RNG keyed by `(seed, purpose, counter)`, so a seeded
//! agent fed the same requests returns the same actions and ends with the same weights.

use std::collections::{HashMap, VecDeque};
use std::path::PathBuf;

use clap::Args;
use paprl_core::features::{ACTION_DIM, POST_STATE_DIM, STATE_DIM};
use paprl_core::{ActionBox, ClassName, seed};
use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::model::{Arch, Mlp, NamedTensor, Normalizer, Scratch};
use crate::policy::{Decision, Policy, Transition};

/// Seed streams private to the learner.
const STREAM_EXPLORE: u64 = 20;
const STREAM_CANDIDATES: u64 = 21;
const STREAM_MINIBATCH: u64 = 22;
const STREAM_INIT_TRANSITION: u64 = 23;
const STREAM_INIT_OWN_Q: u64 = 24;
const STREAM_INIT_CLASS_Q: u64 = 25;

/// Hyperparameters of the learning methods; every one is an agent flag.
#[derive(Args, Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LearnConfig {
    /// Hidden width of every MLP (two hidden layers).
    #[arg(long, env = "PAPRL_HIDDEN", default_value_t = 64)]
    pub hidden: usize,
    /// Adam learning rate.
    #[arg(long, env = "PAPRL_LR", default_value_t = 1e-3)]
    pub lr: f64,
    /// Minibatch size.
    #[arg(long, env = "PAPRL_BATCH", default_value_t = 64)]
    pub batch: usize,
    /// Minibatch updates of each model after every episode the object acted in.
    #[arg(long, env = "PAPRL_UPDATES_PER_EPISODE", default_value_t = 4)]
    pub updates_per_episode: usize,
    /// Interactions observed before training starts.
    #[arg(long, env = "PAPRL_LEARNING_STARTS", default_value_t = 32)]
    pub learning_starts: usize,
    /// Replay buffer capacity (the oldest interactions are overwritten).
    #[arg(long, env = "PAPRL_REPLAY", default_value_t = 10_000)]
    pub replay: usize,
    /// Candidate actions scored per decision (the paper follows PHYRE: 10,000).
    #[arg(long, env = "PAPRL_CANDIDATES", default_value_t = 10_000)]
    pub candidates: usize,
    /// ε at the first episode.
    #[arg(long, env = "PAPRL_EPSILON_START", default_value_t = 1.0)]
    pub epsilon_start: f64,
    /// ε after the decay.
    #[arg(long, env = "PAPRL_EPSILON_END", default_value_t = 0.05)]
    pub epsilon_end: f64,
    /// Episodes (that the object learned from) over which ε decays linearly.
    #[arg(long, env = "PAPRL_EPSILON_DECAY_EPISODES", default_value_t = 500)]
    pub epsilon_decay_episodes: u64,
    /// Trust window K: episodes summed in TF = 1 / (1 + Σ |r − Q(p(s, a), a)|).
    #[arg(long, env = "PAPRL_TRUST_WINDOW", default_value_t = 20)]
    pub trust_window: usize,
    /// Trust threshold h: when TF ≤ h the object switches to the other model (own ↔ class).
    #[arg(long, env = "PAPRL_TRUST_THRESHOLD", default_value_t = 0.1)]
    pub trust_threshold: f64,
    /// The class reward model c.Q to inherit: another agent's checkpoint
    /// (`STATE_DIR/agent.safetensors`), whose own o.Q becomes this object's c.Q. Without it c.Q
    /// is a freshly initialised, frozen network (until the registry supplies one).
    #[arg(long, env = "PAPRL_CLASS_MODEL")]
    pub class_model: Option<PathBuf>,
}

impl Default for LearnConfig {
    fn default() -> Self {
        <LearnConfig as clap::FromArgMatches>::from_arg_matches(
            &<LearnConfig as clap::Args>::augment_args(clap::Command::new("defaults")).get_matches_from(["defaults"]),
        )
        .expect("defaults parse")
    }
}

impl LearnConfig {
    pub fn validate(&self) -> Result<(), String> {
        let pos = |name: &str, v: usize| if v == 0 { Err(format!("--{name} must be at least 1")) } else { Ok(()) };
        pos("hidden", self.hidden)?;
        pos("batch", self.batch)?;
        pos("replay", self.replay)?;
        pos("candidates", self.candidates)?;
        pos("trust-window", self.trust_window)?;
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return Err(format!("--lr {} must be finite and > 0", self.lr));
        }
        for (n, v) in [
            ("epsilon-start", self.epsilon_start),
            ("epsilon-end", self.epsilon_end),
            ("trust-threshold", self.trust_threshold),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return Err(format!("--{n} {v} is outside [0, 1]"));
            }
        }
        Ok(())
    }

    fn epsilon(&self, learned: u64) -> f64 {
        if self.epsilon_decay_episodes == 0 || learned >= self.epsilon_decay_episodes {
            return self.epsilon_end;
        }
        let f = learned as f64 / self.epsilon_decay_episodes as f64;
        self.epsilon_start + f * (self.epsilon_end - self.epsilon_start)
    }
}

/// Observed interactions, a ring buffer of flat f32 rows.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Replay {
    capacity: usize,
    next: usize,
    pub pre: Vec<f32>,
    pub action: Vec<f32>,
    pub post: Vec<f32>,
    pub reward: Vec<f32>,
}

impl Replay {
    fn new(capacity: usize) -> Self {
        Replay { capacity, ..Default::default() }
    }

    pub fn len(&self) -> usize {
        self.reward.len()
    }

    pub fn is_empty(&self) -> bool {
        self.reward.is_empty()
    }

    fn push(&mut self, t: &Transition) {
        let f = |v: &[f64]| v.iter().map(|&x| x as f32).collect::<Vec<_>>();
        let (pre, a, post) = (f(&t.pre_state), f(&t.action), f(&t.post_state));
        if self.len() < self.capacity {
            self.pre.extend(pre);
            self.action.extend(a);
            self.post.extend(post);
            self.reward.push(t.reward as f32);
        } else {
            let i = self.next;
            self.pre[i * STATE_DIM..(i + 1) * STATE_DIM].copy_from_slice(&pre);
            self.action[i * ACTION_DIM..(i + 1) * ACTION_DIM].copy_from_slice(&a);
            self.post[i * POST_STATE_DIM..(i + 1) * POST_STATE_DIM].copy_from_slice(&post);
            self.reward[i] = t.reward as f32;
        }
        self.next = (self.next + 1) % self.capacity.max(1);
    }

    /// Rows `[a ⊕ b]` for the given indices.
    fn rows(idx: &[usize], a: (&[f32], usize), b: (&[f32], usize)) -> Vec<f32> {
        let mut out = Vec::with_capacity(idx.len() * (a.1 + b.1));
        for &i in idx {
            out.extend_from_slice(&a.0[i * a.1..(i + 1) * a.1]);
            out.extend_from_slice(&b.0[i * b.1..(i + 1) * b.1]);
        }
        out
    }

    fn all(&self) -> Vec<usize> {
        (0..self.len()).collect()
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum InUse {
    Own,
    Class,
}

impl InUse {
    fn as_str(self) -> &'static str {
        match self {
            InUse::Own => "own",
            InUse::Class => "class",
        }
    }
}

/// A class model this object offers its class.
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

/// The counters and small state a checkpoint carries besides tensors.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LearnerMeta {
    pub method: String,
    pub class: ClassName,
    pub seed: u64,
    pub config: LearnConfig,
    pub learned: u64,
    pub updates: u64,
    pub in_use: InUse,
    pub window: Vec<f64>,
    #[serde(default)]
    pub other_window: Vec<f64>,
    #[serde(default)]
    pub explore_offset: u64,
    pub switches: u32,
    pub class_model_source: String,
    pub replay_next: usize,
    /// Last minibatch losses (normalised units); `None` before the first update.
    pub last_loss_transition: Option<f32>,
    pub last_loss_reward: Option<f32>,
}

/// The paper's method (`pap`) or PHYRE's baseline (`dqn`).
pub struct Learner {
    dqn: bool,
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
    in_use: InUse,
    window: VecDeque<f64>,
    /// Added to `learned` in the ε schedule: an object that inherited its class model at join
    /// starts at the schedule's end.
    explore_offset: u64,
    /// The same errors for the model not in use.
    other_window: VecDeque<f64>,
    switches: u32,
    replay: Replay,
    learned: u64,
    updates: u64,
    last_loss: (Option<f32>, Option<f32>),
    // Reused buffers of the argmax.
    rows: Vec<f32>,
    post: Vec<f32>,
    q: Vec<f32>,
    scratch: Scratch,
}

fn q_input_dim(dqn: bool) -> usize {
    if dqn { STATE_DIM + ACTION_DIM } else { POST_STATE_DIM + ACTION_DIM }
}

impl Learner {
    pub fn new(class: ClassName, dqn: bool, seed_value: u64, cfg: LearnConfig) -> Result<Learner, String> {
        cfg.validate()?;
        let err = |e: candle_core::Error| e.to_string();
        let t_arch = Arch { input: STATE_DIM + ACTION_DIM, hidden: cfg.hidden, output: POST_STATE_DIM };
        let q_arch = Arch { input: q_input_dim(dqn), hidden: cfg.hidden, output: 1 };
        let transition =
            Mlp::new(t_arch, cfg.lr, &mut seed::rng(seed_value, STREAM_INIT_TRANSITION, 0)).map_err(err)?;
        let own_q = Mlp::new(q_arch.clone(), cfg.lr, &mut seed::rng(seed_value, STREAM_INIT_OWN_Q, 0)).map_err(err)?;
        let mut class_q = Mlp::new(q_arch, cfg.lr, &mut seed::rng(seed_value, STREAM_INIT_CLASS_Q, 0)).map_err(err)?;
        let (source, in_use) = match (&cfg.class_model, dqn) {
            (Some(path), false) => {
                let file =
                    crate::checkpoint::read(path).map_err(|e| format!("--class-model {}: {e}", path.display()))?;
                class_q.import("q.", &file.tensors, false).map_err(|e| {
                    format!("--class-model {}: {e} (architecture {:?} expected)", path.display(), class_q.arch)
                })?;
                (path.display().to_string(), InUse::Class)
            }
            _ => ("fresh".to_string(), InUse::Own),
        };
        let cfg_decay = cfg.epsilon_decay_episodes;
        Ok(Learner {
            dqn,
            class,
            action_box: class.action_box(),
            seed: seed_value,
            replay: Replay::new(cfg.replay),
            cfg,
            transition,
            own_q,
            class_q,
            class_model_source: source,
            in_use,
            window: VecDeque::new(),
            explore_offset: if in_use == InUse::Class { cfg_decay } else { 0 },
            other_window: VecDeque::new(),
            switches: 0,
            learned: 0,
            updates: 0,
            last_loss: (None, None),
            rows: Vec::new(),
            post: Vec::new(),
            q: Vec::new(),
            scratch: Scratch::default(),
        })
    }

    fn q_in_use(&self) -> &Mlp {
        if self.dqn || self.in_use == InUse::Own { &self.own_q } else { &self.class_q }
    }

    pub fn trust_factor(&self) -> f64 {
        1.0 / (1.0 + self.window.iter().sum::<f64>())
    }

    /// Scores `actions` (`[n, 3]`) from `pre`: `Q(p(s, a), a)` (pap) or `Q(s, a)` (dqn). The
    /// state is the same for every candidate, so it enters the first layer once.
    fn score(&mut self, pre: &[f32], actions: &[f32], use_own: bool) {
        let n = actions.len() / ACTION_DIM;
        self.rows.clear();
        self.rows.extend_from_slice(actions);
        let q_model = if self.dqn || use_own { &self.own_q } else { &self.class_q };
        if self.dqn {
            q_model.predict_with_prefix(pre, &mut self.rows, &mut self.q, &mut self.scratch);
            return;
        }
        self.transition.predict_with_prefix(pre, &mut self.rows, &mut self.post, &mut self.scratch);
        self.rows.clear();
        for (s, a) in self.post.chunks_exact(POST_STATE_DIM).zip(actions.chunks_exact(ACTION_DIM)) {
            self.rows.extend_from_slice(s);
            self.rows.extend_from_slice(a);
        }
        debug_assert_eq!(self.rows.len(), n * (POST_STATE_DIM + ACTION_DIM));
        q_model.predict(&mut self.rows, &mut self.q, &mut self.scratch);
    }

    fn random_action(&self, rng: &mut rand_chacha::ChaCha8Rng) -> Vec<f64> {
        self.action_box.sample(rng)
    }

    fn train(&mut self) -> Result<(), candle_core::Error> {
        let n = self.replay.len();
        if n < self.cfg.learning_starts.max(1) {
            return Ok(());
        }
        let r = &self.replay;
        let all = r.all();
        // Normalisers from everything observed so far, refitted each episode.
        let q_in = if self.dqn {
            Replay::rows(&all, (&r.pre, STATE_DIM), (&r.action, ACTION_DIM))
        } else {
            Replay::rows(&all, (&r.post, POST_STATE_DIM), (&r.action, ACTION_DIM))
        };
        self.own_q.input_norm = Normalizer::fit(&q_in, q_input_dim(self.dqn));
        self.own_q.output_norm = Normalizer::fit(&r.reward, 1);
        if !self.dqn {
            let t_in = Replay::rows(&all, (&r.pre, STATE_DIM), (&r.action, ACTION_DIM));
            self.transition.input_norm = Normalizer::fit(&t_in, STATE_DIM + ACTION_DIM);
            self.transition.output_norm = Normalizer::fit(&r.post, POST_STATE_DIM);
        }
        for _ in 0..self.cfg.updates_per_episode {
            let mut rng = seed::rng(self.seed, STREAM_MINIBATCH, self.updates);
            self.updates += 1;
            let idx: Vec<usize> = (0..self.cfg.batch.min(n)).map(|_| rng.random_range(0..n)).collect();
            let r = &self.replay;
            let (x, y) = if self.dqn {
                (
                    Replay::rows(&idx, (&r.pre, STATE_DIM), (&r.action, ACTION_DIM)),
                    idx.iter().map(|&i| r.reward[i]).collect::<Vec<_>>(),
                )
            } else {
                (
                    Replay::rows(&idx, (&r.post, POST_STATE_DIM), (&r.action, ACTION_DIM)),
                    idx.iter().map(|&i| r.reward[i]).collect(),
                )
            };
            self.last_loss.1 = Some(self.own_q.train_raw(&x, &y)?);
            if !self.dqn {
                let r = &self.replay;
                let x = Replay::rows(&idx, (&r.pre, STATE_DIM), (&r.action, ACTION_DIM));
                let y: Vec<f32> =
                    idx.iter().flat_map(|&i| r.post[i * POST_STATE_DIM..(i + 1) * POST_STATE_DIM].to_vec()).collect();
                self.last_loss.0 = Some(self.transition.train_raw(&x, &y)?);
            }
        }
        Ok(())
    }

    pub fn meta(&self) -> LearnerMeta {
        LearnerMeta {
            method: self.method().into(),
            class: self.class,
            seed: self.seed,
            config: self.cfg.clone(),
            learned: self.learned,
            updates: self.updates,
            in_use: self.in_use,
            window: self.window.iter().copied().collect(),
            other_window: self.other_window.iter().copied().collect(),
            explore_offset: self.explore_offset,
            switches: self.switches,
            class_model_source: self.class_model_source.clone(),
            replay_next: self.replay.next,
            last_loss_transition: self.last_loss.0,
            last_loss_reward: self.last_loss.1,
        }
    }

    /// Everything a restart needs, as named tensors (models, optimiser moments, replay).
    pub fn tensors(&self) -> Result<Vec<NamedTensor>, candle_core::Error> {
        let mut t = Vec::new();
        t.extend(self.own_q.export("q.", true)?);
        if !self.dqn {
            t.extend(self.transition.export("transition.", true)?);
            t.extend(self.class_q.export("class_q.", false)?);
        }
        let r = &self.replay;
        let n = r.len();
        for (name, data, w) in [
            ("replay.pre", &r.pre, STATE_DIM),
            ("replay.action", &r.action, ACTION_DIM),
            ("replay.post", &r.post, POST_STATE_DIM),
            ("replay.reward", &r.reward, 1),
        ] {
            t.push(NamedTensor { name: name.into(), shape: vec![n, w], data: data.clone() });
        }
        Ok(t)
    }

    /// Restores from a checkpoint written by the same method, class and architecture.
    pub fn restore(&mut self, meta: &LearnerMeta, tensors: &HashMap<String, NamedTensor>) -> Result<(), String> {
        if meta.method != self.method() || meta.class != self.class {
            return Err(format!(
                "checkpoint is of a {} {} agent; this one is {} {}",
                meta.class,
                meta.method,
                self.class,
                self.method()
            ));
        }
        if meta.config.hidden != self.cfg.hidden {
            return Err(format!("checkpoint has hidden width {}; this agent {}", meta.config.hidden, self.cfg.hidden));
        }
        let get = |name: &str, w: usize| -> Result<Vec<f32>, String> {
            let t = tensors.get(name).ok_or_else(|| format!("missing tensor {name}"))?;
            if t.shape.len() != 2 || t.shape[1] != w || t.data.len() != t.shape[0] * w {
                return Err(format!("tensor {name} has shape {:?}; expected [n, {w}]", t.shape));
            }
            Ok(t.data.clone())
        };
        let replay = Replay {
            capacity: self.cfg.replay,
            next: meta.replay_next,
            pre: get("replay.pre", STATE_DIM)?,
            action: get("replay.action", ACTION_DIM)?,
            post: get("replay.post", POST_STATE_DIM)?,
            reward: get("replay.reward", 1)?,
        };
        // Import into copies first so that a bad file changes nothing.
        let own_q = self.imported(&self.own_q.arch, "q.", tensors, true)?;
        let models = if self.dqn {
            None
        } else {
            Some((
                self.imported(&self.transition.arch, "transition.", tensors, true)?,
                self.imported(&self.class_q.arch, "class_q.", tensors, false)?,
            ))
        };
        self.own_q = own_q;
        if let Some((transition, class_q)) = models {
            self.transition = transition;
            self.class_q = class_q;
        }
        self.replay = replay;
        self.learned = meta.learned;
        self.updates = meta.updates;
        self.in_use = meta.in_use;
        self.window = meta.window.iter().copied().collect();
        self.other_window = meta.other_window.iter().copied().collect();
        self.explore_offset = meta.explore_offset;
        self.switches = meta.switches;
        self.class_model_source = meta.class_model_source.clone();
        self.last_loss = (meta.last_loss_transition, meta.last_loss_reward);
        Ok(())
    }

    /// Trust factors `(own, class)` over the current windows.
    pub fn trust_factors(&self) -> (f64, f64) {
        let tf = |w: &VecDeque<f64>| 1.0 / (1.0 + w.iter().sum::<f64>());
        match self.in_use {
            InUse::Own => (tf(&self.window), tf(&self.other_window)),
            InUse::Class => (tf(&self.other_window), tf(&self.window)),
        }
    }

    /// What this object would publish for its class: its own reward model (`q.*`) and its
    /// transition model (`transition.*`), or `None` when it must not — too few episodes, or a
    /// trust factor below the class model's (a fresh model never becomes what the class hands on).
    pub fn publication(&self, min_episodes: u64) -> Option<Publication> {
        if self.dqn || self.learned < min_episodes || self.window.len() + self.other_window.len() == 0 {
            return None;
        }
        let (own, class) = self.trust_factors();
        if own < class {
            return None;
        }
        let q = self.own_q.export("q.", false).ok()?;
        let transition = self.transition.export("transition.", false).ok()?;
        Some(Publication {
            reward: q,
            transition,
            hidden: self.cfg.hidden,
            trust_factor: own,
            loss_reward: f64::from(self.last_loss.1.unwrap_or(f32::NAN)),
            loss_transition: f64::from(self.last_loss.0.unwrap_or(f32::NAN)),
            episodes: self.learned,
        })
    }

    /// A new model of `arch` holding `tensors` under `prefix` (its initial weights are
    /// overwritten, so their seed does not matter); the learner itself is untouched.
    fn imported(
        &self,
        arch: &Arch,
        prefix: &str,
        tensors: &HashMap<String, NamedTensor>,
        with_optimizer: bool,
    ) -> Result<Mlp, String> {
        let mut m = Mlp::new(arch.clone(), self.cfg.lr, &mut seed::rng(0, 0, 0)).map_err(|e| e.to_string())?;
        m.import(prefix, tensors, with_optimizer)?;
        Ok(m)
    }

    /// Makes `tensors` (`q.*`, a class reward model) this object's c.Q. Before the first
    /// episode the object then starts on it (it inherited); later it becomes the alternative.
    pub fn inherit_reward(&mut self, tensors: &HashMap<String, NamedTensor>, source: &str) -> Result<(), String> {
        if self.dqn {
            return Err("dqn agents inherit nothing (PHYRE's baseline has no class model)".into());
        }
        let q = self.imported(&self.class_q.arch, "q.", tensors, false).map_err(|e| {
            format!("cannot inherit {source}: {e} (this object's reward model is {:?})", self.class_q.arch)
        })?;
        self.class_q = q;
        self.class_model_source = source.to_string();
        if self.learned == 0 {
            self.in_use = InUse::Class;
            // It starts from what its class knows: no random-exploration phase.
            self.explore_offset = self.cfg.epsilon_decay_episodes;
        }
        Ok(())
    }

    /// Plugs a class transition model (`transition.*`) in as this object's own, which keeps
    /// learning online from there (PaP-offline when it was pretrained).
    pub fn inherit_transition(&mut self, tensors: &HashMap<String, NamedTensor>, source: &str) -> Result<(), String> {
        if self.dqn {
            return Err("dqn agents have no transition model".into());
        }
        let t = self.imported(&self.transition.arch, "transition.", tensors, false).map_err(|e| {
            format!("cannot inherit {source}: {e} (this object's transition model is {:?})", self.transition.arch)
        })?;
        self.transition = t;
        Ok(())
    }

    /// The reward model in use, as a model file (`q.*` tensors) another object can inherit.
    pub fn export_q(&self) -> Result<Vec<NamedTensor>, candle_core::Error> {
        self.q_in_use().export("q.", false)
    }

    pub fn learned(&self) -> u64 {
        self.learned
    }
}

impl Policy for Learner {
    fn act(&mut self, episode: u64, pre_state: &[f64]) -> Decision {
        let mut explore = seed::rng(self.seed, STREAM_EXPLORE, episode);
        let eps = self.cfg.epsilon(self.learned + self.explore_offset);
        let action = if explore.random::<f64>() < eps {
            self.random_action(&mut explore)
        } else {
            let mut rng = seed::rng(self.seed, STREAM_CANDIDATES, episode);
            let n = self.cfg.candidates;
            let dims = &self.action_box.dims;
            let mut candidates = Vec::with_capacity(n * ACTION_DIM);
            for _ in 0..n {
                for d in dims {
                    candidates.push((d.min + rng.random::<f64>() * (d.max - d.min)) as f32);
                }
            }
            let pre: Vec<f32> = pre_state.iter().map(|&x| x as f32).collect();
            let use_own = self.in_use == InUse::Own;
            self.score(&pre, &candidates, use_own);
            // First maximum wins ties; NaN scores never win.
            let mut best = 0;
            for (i, &q) in self.q.iter().enumerate() {
                if q > self.q[best] || self.q[best].is_nan() {
                    best = i;
                }
            }
            // Candidates were drawn inside the box; the f32 round trip may not leave it.
            let a = &candidates[best * ACTION_DIM..(best + 1) * ACTION_DIM];
            a.iter().zip(&self.action_box.dims).map(|(&x, d)| f64::from(x).clamp(d.min, d.max)).collect()
        };
        Decision { action, model_in_use: self.model_in_use(), trust_factor: self.trust_factor() }
    }

    fn learn(&mut self, t: &Transition) {
        if !self.dqn {
            // Trust factor of the model in use, on what it predicts for the action taken.
            let pre: Vec<f32> = t.pre_state.iter().map(|&x| x as f32).collect();
            let a: Vec<f32> = t.action.iter().map(|&x| x as f32).collect();
            let use_own = self.in_use == InUse::Own;
            self.score(&pre, &a, use_own);
            let err = (t.reward - f64::from(self.q[0])).abs();
            self.window.push_back(if err.is_finite() { err } else { 1.0 });
            while self.window.len() > self.cfg.trust_window {
                self.window.pop_front();
            }
            // The other model's errors too: publishing compares the two trust factors.
            self.score(&pre, &a, !use_own);
            let err = (t.reward - f64::from(self.q[0])).abs();
            self.other_window.push_back(if err.is_finite() { err } else { 1.0 });
            while self.other_window.len() > self.cfg.trust_window {
                self.other_window.pop_front();
            }
            if self.window.len() >= self.cfg.trust_window && self.trust_factor() <= self.cfg.trust_threshold {
                let from = self.in_use;
                self.in_use = if from == InUse::Own { InUse::Class } else { InUse::Own };
                self.switches += 1;
                self.window.clear();
                self.other_window.clear();
                tracing::info!(
                    from = from.as_str(),
                    to = self.in_use.as_str(),
                    switches = self.switches,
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
        if self.dqn { "dqn" } else { "pap" }
    }

    fn model_in_use(&self) -> String {
        if self.dqn { "dqn".into() } else { self.in_use.as_str().into() }
    }

    fn trust_factor_now(&self) -> f64 {
        if self.dqn { 0.0 } else { self.trust_factor() }
    }

    fn switches(&self) -> u32 {
        self.switches
    }

    fn class_model(&self) -> String {
        if self.dqn { String::new() } else { self.class_model_source.clone() }
    }

    fn as_learner(&self) -> Option<&Learner> {
        Some(self)
    }

    fn as_learner_mut(&mut self) -> Option<&mut Learner> {
        Some(self)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> LearnConfig {
        LearnConfig { candidates: 500, learning_starts: 4, ..LearnConfig::default() }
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
            let mut a = Learner::new(ClassName::RotatingWall, dqn, 9, cfg()).unwrap();
            let mut b = Learner::new(ClassName::RotatingWall, dqn, 9, cfg()).unwrap();
            assert_eq!(drive(&mut a, 60), drive(&mut b, 60));
            assert_eq!(a.tensors().unwrap(), b.tensors().unwrap());
            assert_eq!(a.meta(), b.meta());
            let mut c = Learner::new(ClassName::RotatingWall, dqn, 10, cfg()).unwrap();
            assert_ne!(drive(&mut c, 60), drive(&mut a, 60), "the seed does nothing");
        }
    }

    #[test]
    fn epsilon_decays_linearly_to_its_floor() {
        let c =
            LearnConfig { epsilon_start: 1.0, epsilon_end: 0.1, epsilon_decay_episodes: 100, ..LearnConfig::default() };
        assert_eq!(c.epsilon(0), 1.0);
        assert!((c.epsilon(50) - 0.55).abs() < 1e-12);
        assert_eq!(c.epsilon(100), 0.1);
        assert_eq!(c.epsilon(10_000), 0.1);
    }

    #[test]
    fn a_low_trust_factor_switches_models_after_the_window() {
        // Threshold 1: any error at all switches, but never before K episodes.
        let c = LearnConfig { trust_window: 5, trust_threshold: 1.0, ..cfg() };
        let mut l = Learner::new(ClassName::RotatingWall, false, 1, c).unwrap();
        assert_eq!(l.model_in_use(), "own");
        drive(&mut l, 4);
        assert_eq!(l.switches, 0, "switched before the trust window was full");
        drive(&mut l, 1);
        assert_eq!((l.switches, l.model_in_use().as_str()), (1, "class"));
        assert!(l.window.is_empty(), "the window restarts after a switch");
        // Threshold 0: never switches.
        let mut l = Learner::new(
            ClassName::RotatingWall,
            false,
            1,
            LearnConfig { trust_window: 5, trust_threshold: 0.0, ..cfg() },
        )
        .unwrap();
        drive(&mut l, 30);
        assert_eq!(l.switches, 0);
    }
}
