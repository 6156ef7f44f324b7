//! The contract other languages read instead of restating it: the feature layout (names, units,
//! bounds), each class's action box, and the class-model file format, as one JSON document.
//! The Python package ships it (`python/src/paprl/contract.json`); a test here fails when the
//! committed copy differs from what this crate defines, and `PAPRL_WRITE_CONTRACT=1 cargo test
//! -p paprl-core contract` rewrites it.

use serde_json::{Value, json};

use crate::class::ClassName;
use crate::features::{self, POST_STATE_NAMES, STATE_NAMES};
use crate::model_file::{self, ARCHITECTURE, LAYERS, MAX_HIDDEN, ModelKind};

/// Bumped when the meaning of a key below changes (a reader refuses a version it does not know).
pub const CONTRACT_VERSION: u32 = 1;

fn bounds(b: &[(&'static str, f64, f64, &'static str)]) -> Value {
    b.iter().map(|&(name, min, max, unit)| json!({ "name": name, "unit": unit, "min": min, "max": max })).collect()
}

/// The whole contract.
pub fn contract() -> Value {
    let classes: serde_json::Map<String, Value> = ClassName::ALL
        .iter()
        .map(|c| {
            let dims: Vec<Value> = c
                .action_box()
                .dims
                .iter()
                .map(|d| json!({ "name": d.name, "unit": d.unit, "min": d.min, "max": d.max }))
                .collect();
            (c.as_str().to_string(), json!({ "action": dims }))
        })
        .collect();
    let kinds: serde_json::Map<String, Value> = ModelKind::ALL
        .iter()
        .map(|&k| {
            let (inputs, outputs): (Vec<String>, Vec<String>) = match k {
                ModelKind::Reward => (
                    POST_STATE_NAMES.iter().map(|n| format!("post.{n}")).chain(action_columns()).collect(),
                    vec!["reward".into()],
                ),
                ModelKind::Transition => (
                    STATE_NAMES.iter().map(|n| format!("pre.{n}")).chain(action_columns()).collect(),
                    POST_STATE_NAMES.iter().map(|n| format!("post.{n}")).collect(),
                ),
            };
            let [im, is, om, os] = model_file::norm_names(k.prefix());
            let value = json!({
                "prefix": k.prefix(),
                "input_dim": k.input_dim(),
                "output_dim": k.output_dim(),
                "inputs": inputs,
                "outputs": outputs,
                "layers": model_file::layer_names(k.prefix()),
                "input_mean": im, "input_std": is, "output_mean": om, "output_std": os,
            });
            (k.as_str().to_string(), value)
        })
        .collect();
    json!({
        "contract_version": CONTRACT_VERSION,
        "schema": {
            "version": features::SCHEMA_VERSION,
            "state_dim": features::STATE_DIM,
            "post_state_dim": features::POST_STATE_DIM,
            "action_dim": features::ACTION_DIM,
            "pre_state": bounds(&features::pre_state_bounds()),
            "post_state": bounds(&features::post_state_bounds()),
            "frame": "world axes, SI units; x, y relative to the object's centre; theta = atan2(vy, vx)",
        },
        "classes": classes,
        "model_file": {
            "format": "safetensors, every tensor f32, weights [out, in] row-major",
            "architecture": ARCHITECTURE,
            "layers": LAYERS,
            "max_hidden": MAX_HIDDEN,
            "forward": "x' = (x - input_mean) / input_std; h = relu(W0 x' + b0); h = relu(W1 h + b1); \
                        y' = W2 h + b2; y = y' * output_std + output_mean",
            "metadata": "ModelInfo.metadata_json: {\"hidden\": N, \"architecture\": ..., ...}",
            "kinds": kinds,
        },
    })
}

/// The action's columns in a model's inputs (the class decides what the third one means).
fn action_columns() -> impl Iterator<Item = String> {
    (0..features::ACTION_DIM).map(|i| format!("action.{i}"))
}

/// The contract as the committed file holds it (pretty, with a final newline).
pub fn to_json() -> String {
    // A `Value` of strings, numbers and arrays: serialising cannot fail.
    serde_json::to_string_pretty(&contract()).unwrap_or_default() + "\n"
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_python_packages_contract_is_this_crates() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../python/src/paprl/contract.json");
        let ours = to_json();
        if std::env::var_os("PAPRL_WRITE_CONTRACT").is_some() {
            std::fs::write(&path, &ours).unwrap();
        }
        let committed = std::fs::read_to_string(&path).unwrap_or_default();
        assert!(
            committed == ours,
            "{} differs from paprl-core's contract; rewrite it with PAPRL_WRITE_CONTRACT=1 cargo test -p paprl-core contract",
            path.display()
        );
        let v: Value = serde_json::from_str(&committed).unwrap();
        assert_eq!(v["model_file"]["kinds"]["transition"]["inputs"].as_array().unwrap().len(), 12);
        assert_eq!(v["classes"]["arc-wall"]["action"][2]["unit"], "deg/s");
    }
}
