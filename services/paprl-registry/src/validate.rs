//! Upload validation: a model must parse as safetensors, hold exactly the tensors its class and
//! kind expect (names, shapes, f32) for the architecture its metadata states, and only finite
//! values. The expected names are those `paprl_agent::model::Mlp::export` writes.

use std::collections::BTreeMap;

use paprl_core::ClassName;
use paprl_core::features::{ACTION_DIM, POST_STATE_DIM, STATE_DIM};
use safetensors::tensor::{Dtype, SafeTensors};

/// Widest hidden layer accepted.
pub const MAX_HIDDEN: usize = 1024;

/// The kinds of class model.
pub const KINDS: [&str; 2] = ["reward", "transition"];

/// What an upload's `metadata_json` must at least say.
#[derive(serde::Deserialize)]
struct Arch {
    hidden: usize,
}

/// The tensors a `kind` model of hidden width `h` must hold: name → shape.
pub fn expected(kind: &str, h: usize) -> Option<BTreeMap<String, Vec<usize>>> {
    let (prefix, input, output) = match kind {
        "reward" => ("q.", POST_STATE_DIM + ACTION_DIM, 1),
        "transition" => ("transition.", STATE_DIM + ACTION_DIM, POST_STATE_DIM),
        _ => return None,
    };
    let dims = [input, h, h, output];
    let mut m = BTreeMap::new();
    for l in 0..3 {
        m.insert(format!("{prefix}fc{l}.weight"), vec![dims[l + 1], dims[l]]);
        m.insert(format!("{prefix}fc{l}.bias"), vec![dims[l + 1]]);
    }
    m.insert(format!("{prefix}norm.input_mean"), vec![input]);
    m.insert(format!("{prefix}norm.input_std"), vec![input]);
    m.insert(format!("{prefix}norm.output_mean"), vec![output]);
    m.insert(format!("{prefix}norm.output_std"), vec![output]);
    Some(m)
}

/// Checks class, kind, architecture and weights; the message names what is wrong.
pub fn validate(class: &str, kind: &str, metadata_json: &str, weights: &[u8]) -> Result<(), String> {
    class.parse::<ClassName>().map_err(|e| format!("info.class_name: {e}"))?;
    if !KINDS.contains(&kind) {
        return Err(format!("info.kind = {kind:?}; expected \"reward\" or \"transition\""));
    }
    let arch: Arch = serde_json::from_str(metadata_json)
        .map_err(|e| format!("info.metadata_json must be JSON with at least {{\"hidden\": N}}: {e}"))?;
    if !(1..=MAX_HIDDEN).contains(&arch.hidden) {
        return Err(format!("info.metadata_json: hidden = {} is outside [1, {MAX_HIDDEN}]", arch.hidden));
    }
    let want = expected(kind, arch.hidden).expect("kind checked above");
    let st = SafeTensors::deserialize(weights).map_err(|e| format!("weights do not parse as safetensors: {e}"))?;
    let mut seen = 0;
    // In name order, so the first problem reported is the same every time.
    let mut tensors = st.tensors();
    tensors.sort_by(|a, b| a.0.cmp(&b.0));
    for (name, view) in tensors {
        let Some(shape) = want.get(&name) else {
            return Err(format!(
                "weights: unexpected tensor {name:?} for a {kind} model (expected {})",
                want.keys().cloned().collect::<Vec<_>>().join(", ")
            ));
        };
        if view.dtype() != Dtype::F32 {
            return Err(format!("weights: tensor {name} is {:?}; expected F32", view.dtype()));
        }
        if view.shape() != shape.as_slice() {
            return Err(format!(
                "weights: tensor {name} has shape {:?}; expected {shape:?} for hidden {}",
                view.shape(),
                arch.hidden
            ));
        }
        if let Some(x) =
            view.data().chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).find(|x| !x.is_finite())
        {
            return Err(format!("weights: tensor {name} holds a non-finite value ({x})"));
        }
        seen += 1;
    }
    if seen != want.len() {
        let names: Vec<String> = st.names().into_iter().map(|s| s.to_string()).collect();
        let missing: Vec<&String> = want.keys().filter(|k| !names.contains(k)).collect();
        return Err(format!("weights: missing tensors {missing:?}"));
    }
    Ok(())
}
