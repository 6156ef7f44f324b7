//! The class-model file contract, written once and imported by every side: the model kinds and
//! their kind strings, the tensor names and shapes a model of each kind holds for a hidden
//! width, and the metadata keys that travel with it. The agent's models export these names,
//! the registry validates uploads against them, and every publisher (agents, `paprl pretrain`)
//! states the same metadata.
//!
//! A model is an MLP `input → hidden → hidden → output` with ReLU: tensors
//! `{prefix}fc{0,1,2}.{weight,bias}` (weights `[out, in]`) and its normalisers
//! `{prefix}norm.{input,output}_{mean,std}`, all f32.

use std::collections::BTreeMap;
use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::error::CoreError;
use crate::features::{ACTION_DIM, POST_STATE_DIM, STATE_DIM};

/// The architecture name every model states; a model of another architecture is not inherited.
pub const ARCHITECTURE: &str = "mlp-relu-2x";
/// Widest hidden layer a registry accepts.
pub const MAX_HIDDEN: usize = 1024;
/// Layers of every model.
pub const LAYERS: usize = 3;

/// What a class model predicts.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ModelKind {
    /// The class reward model c.Q: `Q(post-state, action) → reward`.
    Reward,
    /// The class transition model p_c: `p(pre-state, action) → post-state`.
    Transition,
}

impl ModelKind {
    pub const ALL: [ModelKind; 2] = [ModelKind::Reward, ModelKind::Transition];

    /// The kind string on the wire and in the store.
    pub fn as_str(self) -> &'static str {
        match self {
            ModelKind::Reward => "reward",
            ModelKind::Transition => "transition",
        }
    }

    /// The prefix of this kind's tensor names.
    pub fn prefix(self) -> &'static str {
        match self {
            ModelKind::Reward => "q.",
            ModelKind::Transition => "transition.",
        }
    }

    /// Input width: post-state ⊕ action (reward), pre-state ⊕ action (transition).
    pub fn input_dim(self) -> usize {
        match self {
            ModelKind::Reward => POST_STATE_DIM + ACTION_DIM,
            ModelKind::Transition => STATE_DIM + ACTION_DIM,
        }
    }

    pub fn output_dim(self) -> usize {
        match self {
            ModelKind::Reward => 1,
            ModelKind::Transition => POST_STATE_DIM,
        }
    }

    /// The tensors a model of this kind and hidden width holds: name → shape.
    pub fn expected_tensors(self, hidden: usize) -> BTreeMap<String, Vec<usize>> {
        tensor_shapes(self.prefix(), self.input_dim(), hidden, self.output_dim())
    }
}

impl fmt::Display for ModelKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        // `pad`, not `write_str`, so that a width such as `{:<12}` in a table applies.
        f.pad(self.as_str())
    }
}

impl FromStr for ModelKind {
    type Err = CoreError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "reward" => Ok(ModelKind::Reward),
            "transition" => Ok(ModelKind::Transition),
            other => Err(CoreError::UnknownKind(other.to_string())),
        }
    }
}

/// `{prefix}fc{l}.weight` and `{prefix}fc{l}.bias` for every layer, in layer order.
pub fn layer_names(prefix: &str) -> Vec<String> {
    (0..LAYERS).flat_map(|l| [format!("{prefix}fc{l}.weight"), format!("{prefix}fc{l}.bias")]).collect()
}

/// The four normaliser tensors, in the order input mean, input std, output mean, output std.
pub fn norm_names(prefix: &str) -> [String; 4] {
    [
        format!("{prefix}norm.input_mean"),
        format!("{prefix}norm.input_std"),
        format!("{prefix}norm.output_mean"),
        format!("{prefix}norm.output_std"),
    ]
}

/// Name → shape of every tensor of an MLP `input → hidden → hidden → output` under `prefix`.
pub fn tensor_shapes(prefix: &str, input: usize, hidden: usize, output: usize) -> BTreeMap<String, Vec<usize>> {
    let dims = [input, hidden, hidden, output];
    let mut m = BTreeMap::new();
    for (l, pair) in layer_names(prefix).chunks(2).enumerate() {
        m.insert(pair[0].clone(), vec![dims[l + 1], dims[l]]);
        m.insert(pair[1].clone(), vec![dims[l + 1]]);
    }
    let [im, is, om, os] = norm_names(prefix);
    m.insert(im, vec![input]);
    m.insert(is, vec![input]);
    m.insert(om, vec![output]);
    m.insert(os, vec![output]);
    m
}

/// The metadata a class model travels with (`ModelInfo.metadata_json`). `hidden` is required;
/// the rest describes where the model came from.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ModelMetadata {
    /// Width of both hidden layers.
    pub hidden: usize,
    /// [`ARCHITECTURE`] for every model this project writes.
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub architecture: String,
    /// Episodes the producing object had learned from.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub episodes: Option<u64>,
    /// Trained offline in the reward-free simulator (PaP-offline).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub pretrained: bool,
    /// Interactions it was trained on (offline training).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub interactions: Option<u64>,
    /// Wall length or arc radius of the object it was trained on, metres (offline training).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub size: Option<f64>,
    /// On a reward model published together with a transition model: that transition model's
    /// version. The pair is stored transition first, so a reward model that names its partner
    /// can always be inherited with exactly it (never with a newer or older transition model).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub transition_version: Option<u64>,
}

impl ModelMetadata {
    pub fn new(hidden: usize) -> Self {
        ModelMetadata { hidden, architecture: ARCHITECTURE.into(), ..Default::default() }
    }

    /// Parses and checks `metadata_json`; the message names the field and the allowed range.
    pub fn parse(json: &str) -> Result<ModelMetadata, CoreError> {
        let m: ModelMetadata = serde_json::from_str(json)
            .map_err(|e| CoreError::Metadata(format!("must be JSON with at least {{\"hidden\": N}} ({e})")))?;
        if !(1..=MAX_HIDDEN).contains(&m.hidden) {
            return Err(CoreError::Metadata(format!("hidden = {} is outside [1, {MAX_HIDDEN}]", m.hidden)));
        }
        if !m.architecture.is_empty() && m.architecture != ARCHITECTURE {
            return Err(CoreError::Metadata(format!(
                "architecture = {:?}; this project's models are {ARCHITECTURE:?}",
                m.architecture
            )));
        }
        Ok(m)
    }

    pub fn to_json(&self) -> String {
        // Plain data with string keys: serialising cannot fail.
        serde_json::to_string(self).unwrap_or_default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kinds_round_trip_and_shapes_follow_the_layout() {
        for k in ModelKind::ALL {
            assert_eq!(k.as_str().parse::<ModelKind>().unwrap(), k);
        }
        assert!("policy".parse::<ModelKind>().unwrap_err().to_string().contains("\"reward\" or \"transition\""));
        assert_eq!(format!("{:<11}|", ModelKind::Reward), "reward     |");
        let t = ModelKind::Transition.expected_tensors(8);
        assert_eq!(t["transition.fc0.weight"], vec![8, 12]);
        assert_eq!(t["transition.fc2.bias"], vec![6]);
        assert_eq!(t["transition.norm.output_std"], vec![6]);
        assert_eq!(t.len(), 10);
        assert_eq!(ModelKind::Reward.expected_tensors(8)["q.fc0.weight"], vec![8, 9]);
    }

    #[test]
    fn metadata_round_trips_and_names_bad_fields() {
        let mut m = ModelMetadata::new(64);
        m.episodes = Some(200);
        assert_eq!(ModelMetadata::parse(&m.to_json()).unwrap(), m);
        assert_eq!(ModelMetadata::parse(r#"{"hidden": 8}"#).unwrap().hidden, 8);
        assert!(ModelMetadata::parse("{}").unwrap_err().to_string().contains("hidden"));
        assert!(ModelMetadata::parse(r#"{"hidden": 0}"#).unwrap_err().to_string().contains("[1, 1024]"));
        assert!(ModelMetadata::parse(r#"{"hidden": 8, "architecture": "cnn"}"#).is_err());
    }
}
