//! The learning methods' hyperparameters: one struct, every field a documented agent flag with
//! its default, validated once, and the ε-greedy schedule they define.

use std::path::PathBuf;

use clap::Args;
use paprl_core::features::{STATE_DIM, STATE_NAMES};
use serde::{Deserialize, Serialize};

use crate::error::AgentError;
use crate::trust::TrustRule;

/// What PaP's reward model `Q(·, a)` is trained on.
///
/// The paper trains it on the observed post-state. Where the transition model predicts the exit
/// poorly (a spinning arc's, which is nearly chaotic in how the ball arrives), a reward model
/// that is sharp in the true `s'` is then fed a blurred prediction at decision time; trained
/// on the prediction instead, it learns the expected reward given what the decision will feed
/// it. The default departs from the paper for that reason (measured on the tuning seeds of
/// every preset: docs/results.md). DQN ignores this (it has no transition model).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum RewardInput {
    /// The post-state the object observed (the paper's).
    Observed,
    /// The transition model's prediction `p(s, a)` of the post-state.
    #[default]
    Predicted,
}

impl RewardInput {
    pub fn as_str(self) -> &'static str {
        match self {
            RewardInput::Observed => "observed",
            RewardInput::Predicted => "predicted",
        }
    }
}

/// Hidden width of every MLP by default. 32, not the 64 we started from: on the tuning seeds
/// the narrower nets scored higher on both arc presets for PaP and DQN alike (our reading: the
/// argmax over 10,000 candidates finds the bumps a wider net fits to noisy rewards) and about
/// level on the walls; docs/results.md, evidence section 5.
pub const DEFAULT_HIDDEN: usize = 32;

/// The most members `--ensemble` takes.
pub const MAX_ENSEMBLE: usize = 16;

/// Hyperparameters of the learning methods; every one is an agent flag.
#[derive(Args, Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LearnConfig {
    /// Hidden width of every MLP (two hidden layers).
    #[arg(long, env = "PAPRL_HIDDEN", default_value_t = DEFAULT_HIDDEN)]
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
    /// Trust threshold h: when TF ≤ h the object may switch to the other model (own ↔ class).
    #[arg(long, env = "PAPRL_TRUST_THRESHOLD", default_value_t = 0.1)]
    pub trust_threshold: f64,
    /// When to switch: `paper` (whenever TF ≤ h) or `guarded` (only to an inherited class
    /// model, or back to the own one, whose trust factor over the window is higher).
    #[arg(long, env = "PAPRL_TRUST_RULE", value_enum, default_value_t = TrustRule::Guarded)]
    pub trust_rule: TrustRule,
    /// What PaP's reward model is trained on: `predicted` (the transition model's prediction
    /// `p(s, a)` of the post-state, the input the decision feeds it) or `observed` (the
    /// paper's: the post-state the object saw).
    #[arg(long, env = "PAPRL_REWARD_INPUT", value_enum, default_value_t = RewardInput::Predicted)]
    pub reward_input: RewardInput,
    /// Members of the object's own models: with more than one, each member (a transition
    /// model and a reward model; dqn: a Q) starts from its own weights and trains on its own
    /// minibatches, and a candidate's score is the members' mean. 1 is the paper's single model.
    #[arg(long, env = "PAPRL_ENSEMBLE", default_value_t = 1)]
    pub ensemble: usize,
    /// Decoupled weight decay λ of every model the object trains (AdamW's: each step also
    /// multiplies the weights by `1 − lr·λ`). 0 (the default) is the paper's plain Adam.
    #[arg(long, env = "PAPRL_WEIGHT_DECAY", default_value_t = 0.0)]
    pub weight_decay: f64,
    /// The entries of the ball's pre-interaction state the models see, by name
    /// (`x,y,vx,vy,omega,theta,f,e,m`, comma-separated); the others reach no model: they are
    /// fed as 0 and the first layer's weights on them are held at 0, so a model trained this
    /// way is a model of the listed entries alone. Empty (the default): all nine, the paper's.
    /// Applies to the transition model and DQN's Q (the inputs that hold the pre-state).
    #[arg(long, env = "PAPRL_STATE_FEATURES", value_delimiter = ',')]
    pub state_features: Vec<String>,
    /// The class reward model c.Q to inherit: another agent's checkpoint
    /// (`STATE_DIR/agent.safetensors`), whose own o.Q becomes this object's c.Q. Without it c.Q
    /// is a freshly initialised, frozen network (until the registry supplies one).
    #[arg(long, env = "PAPRL_CLASS_MODEL")]
    pub class_model: Option<PathBuf>,
}

impl Default for LearnConfig {
    fn default() -> Self {
        LearnConfig {
            hidden: DEFAULT_HIDDEN,
            lr: 1e-3,
            batch: 64,
            updates_per_episode: 4,
            learning_starts: 32,
            replay: 10_000,
            candidates: 10_000,
            epsilon_start: 1.0,
            epsilon_end: 0.05,
            epsilon_decay_episodes: 500,
            trust_window: 20,
            trust_threshold: 0.1,
            trust_rule: TrustRule::Guarded,
            reward_input: RewardInput::Predicted,
            ensemble: 1,
            weight_decay: 0.0,
            state_features: Vec::new(),
            class_model: None,
        }
    }
}

impl LearnConfig {
    /// Checks every value's range; the message names the flag.
    pub fn validate(&self) -> Result<(), AgentError> {
        let pos = |name: &str, v: usize| {
            if v == 0 { Err(AgentError::Config(format!("--{name} must be at least 1"))) } else { Ok(()) }
        };
        pos("hidden", self.hidden)?;
        pos("batch", self.batch)?;
        pos("replay", self.replay)?;
        pos("candidates", self.candidates)?;
        pos("trust-window", self.trust_window)?;
        pos("ensemble", self.ensemble)?;
        if self.ensemble > MAX_ENSEMBLE {
            return Err(AgentError::Config(format!(
                "--ensemble {} is above {MAX_ENSEMBLE}: each member multiplies a decision's cost",
                self.ensemble
            )));
        }
        self.hidden_state_entries()?;
        if self.hidden > paprl_core::model_file::MAX_HIDDEN {
            return Err(AgentError::Config(format!(
                "--hidden {} is above {}, the widest a registry accepts",
                self.hidden,
                paprl_core::model_file::MAX_HIDDEN
            )));
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return Err(AgentError::Config(format!("--lr {} must be finite and > 0", self.lr)));
        }
        if !(self.weight_decay.is_finite() && self.weight_decay >= 0.0 && self.lr * self.weight_decay < 1.0) {
            return Err(AgentError::Config(format!(
                "--weight-decay {} must be finite, ≥ 0 and below 1 / --lr ({}): each step multiplies the weights by 1 − lr·λ",
                self.weight_decay,
                1.0 / self.lr
            )));
        }
        for (n, v) in [
            ("epsilon-start", self.epsilon_start),
            ("epsilon-end", self.epsilon_end),
            ("trust-threshold", self.trust_threshold),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return Err(AgentError::Config(format!("--{n} {v} is outside [0, 1]")));
            }
        }
        Ok(())
    }

    /// The flags that give an agent process exactly this configuration (`--class-model`
    /// included when set), for launching agents from a harness.
    pub fn to_args(&self) -> Vec<String> {
        let rule = match self.trust_rule {
            TrustRule::Paper => "paper",
            TrustRule::Guarded => "guarded",
        };
        // `{}` prints the shortest representation that parses back to the same f64.
        let mut v: Vec<String> = [
            ("--hidden", self.hidden.to_string()),
            ("--lr", self.lr.to_string()),
            ("--batch", self.batch.to_string()),
            ("--updates-per-episode", self.updates_per_episode.to_string()),
            ("--learning-starts", self.learning_starts.to_string()),
            ("--replay", self.replay.to_string()),
            ("--candidates", self.candidates.to_string()),
            ("--epsilon-start", self.epsilon_start.to_string()),
            ("--epsilon-end", self.epsilon_end.to_string()),
            ("--epsilon-decay-episodes", self.epsilon_decay_episodes.to_string()),
            ("--trust-window", self.trust_window.to_string()),
            ("--trust-threshold", self.trust_threshold.to_string()),
            ("--trust-rule", rule.to_string()),
            ("--reward-input", self.reward_input.as_str().to_string()),
            ("--ensemble", self.ensemble.to_string()),
            ("--weight-decay", self.weight_decay.to_string()),
        ]
        .into_iter()
        .flat_map(|(k, v)| [k.to_string(), v])
        .collect();
        if !self.state_features.is_empty() {
            v.extend(["--state-features".into(), self.state_features.join(",")]);
        }
        if let Some(p) = &self.class_model {
            v.extend(["--class-model".into(), p.display().to_string()]);
        }
        v
    }

    /// Indices of the pre-state entries `--state-features` leaves out (empty: it lists all
    /// or is empty); an unknown or repeated name is refused with the allowed ones.
    pub fn hidden_state_entries(&self) -> Result<Vec<usize>, AgentError> {
        if self.state_features.is_empty() {
            return Ok(Vec::new());
        }
        let mut seen = [false; STATE_DIM];
        for name in &self.state_features {
            let i = paprl_core::features::state_index(name).ok_or_else(|| {
                AgentError::Config(format!(
                    "--state-features {name:?} is not an entry of the pre-state; allowed: {}",
                    STATE_NAMES.join(",")
                ))
            })?;
            if std::mem::replace(&mut seen[i], true) {
                return Err(AgentError::Config(format!("--state-features lists {name:?} twice")));
            }
        }
        Ok((0..STATE_DIM).filter(|&i| !seen[i]).collect())
    }

    /// ε after `learned` episodes: linear from `epsilon_start` to `epsilon_end`.
    pub fn epsilon(&self, learned: u64) -> f64 {
        if self.epsilon_decay_episodes == 0 || learned >= self.epsilon_decay_episodes {
            return self.epsilon_end;
        }
        let f = learned as f64 / self.epsilon_decay_episodes as f64;
        self.epsilon_start + f * (self.epsilon_end - self.epsilon_start)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
    fn to_args_round_trips_through_the_flags() {
        let c = LearnConfig {
            lr: 3.3e-4,
            candidates: 777,
            epsilon_end: 0.1 + 0.2,
            trust_rule: TrustRule::Paper,
            reward_input: RewardInput::Observed,
            ensemble: 3,
            weight_decay: 0.1 + 0.2,
            state_features: vec!["x".into(), "e".into()],
            ..LearnConfig::default()
        };
        let mut argv = vec!["t".to_string()];
        argv.extend(c.to_args());
        let parsed = <LearnConfig as clap::FromArgMatches>::from_arg_matches(
            &<LearnConfig as clap::Args>::augment_args(clap::Command::new("t")).get_matches_from(argv),
        )
        .unwrap();
        assert_eq!(parsed, c);
    }

    #[test]
    fn defaults_match_the_flags_and_validate() {
        let parsed = <LearnConfig as clap::FromArgMatches>::from_arg_matches(
            &<LearnConfig as clap::Args>::augment_args(clap::Command::new("t")).get_matches_from(["t"]),
        )
        .unwrap();
        assert_eq!(parsed, LearnConfig::default());
        LearnConfig::default().validate().unwrap();
        let e = LearnConfig { trust_threshold: 2.0, ..LearnConfig::default() }.validate().unwrap_err();
        assert!(e.to_string().contains("--trust-threshold 2 is outside [0, 1]"), "{e}");
        for (n, want) in [(0, "--ensemble must be at least 1"), (17, "--ensemble 17 is above 16")] {
            let e = LearnConfig { ensemble: n, ..LearnConfig::default() }.validate().unwrap_err();
            assert!(e.to_string().contains(want), "{e}");
        }
        // λ = 1 / lr would zero every weight at each step; below it, and 0, are fine.
        for wd in [-0.1, f64::NAN, f64::INFINITY, 1000.0, 5000.0] {
            let e = LearnConfig { weight_decay: wd, ..LearnConfig::default() }.validate().unwrap_err();
            assert!(
                e.to_string().contains(&format!("--weight-decay {wd} must be finite, ≥ 0 and below 1 / --lr (1000)")),
                "{e}"
            );
        }
        LearnConfig { weight_decay: 999.0, ..LearnConfig::default() }.validate().unwrap();
    }

    #[test]
    fn state_features_name_the_entries_left_out_and_refuse_unknown_or_repeated_names() {
        let c = |names: &[&str]| LearnConfig {
            state_features: names.iter().map(|n| n.to_string()).collect(),
            ..LearnConfig::default()
        };
        assert_eq!(c(&[]).hidden_state_entries().unwrap(), Vec::<usize>::new());
        assert_eq!(c(&["x", "e"]).hidden_state_entries().unwrap(), vec![1, 2, 3, 4, 5, 6, 8]);
        assert_eq!(c(&STATE_NAMES).hidden_state_entries().unwrap(), Vec::<usize>::new());
        let e = c(&["x", "speed"]).validate().unwrap_err().to_string();
        assert!(e.contains("\"speed\" is not an entry") && e.contains("x,y,vx,vy,omega,theta,f,e,m"), "{e}");
        let e = c(&["e", "e"]).validate().unwrap_err().to_string();
        assert!(e.contains("lists \"e\" twice"), "{e}");
    }
}
