//! Upload validation: a model must parse as safetensors and hold exactly the tensors the
//! model-file contract (`paprl_core::model_file`) names for its kind and the hidden width its
//! metadata states — f32, those shapes, only finite values, positive normaliser deviations.

use paprl_core::{ClassName, ModelKind, ModelMetadata};
use safetensors::tensor::{Dtype, SafeTensors};

use crate::error::RegistryError;

fn invalid(m: String) -> RegistryError {
    RegistryError::InvalidArgument(m)
}

/// Checks class, kind, architecture and weights; the message names what is wrong.
pub fn validate(class: &str, kind: &str, metadata_json: &str, weights: &[u8]) -> Result<(), RegistryError> {
    class.parse::<ClassName>().map_err(|e| invalid(format!("info.class_name: {e}")))?;
    let kind: ModelKind = kind.parse().map_err(|e| invalid(format!("info.{e}")))?;
    let meta = ModelMetadata::parse(metadata_json)?;
    let want = kind.expected_tensors(meta.hidden);
    let st =
        SafeTensors::deserialize(weights).map_err(|e| invalid(format!("weights do not parse as safetensors: {e}")))?;
    let mut seen = 0;
    // In name order, so the first problem reported is the same every time.
    let mut tensors = st.tensors();
    tensors.sort_by(|a, b| a.0.cmp(&b.0));
    for (name, view) in tensors {
        let Some(shape) = want.get(&name) else {
            return Err(invalid(format!(
                "weights: unexpected tensor {name:?} for a {kind} model (expected {})",
                want.keys().cloned().collect::<Vec<_>>().join(", ")
            )));
        };
        if view.dtype() != Dtype::F32 {
            return Err(invalid(format!("weights: tensor {name} is {:?}; expected F32", view.dtype())));
        }
        if view.shape() != shape.as_slice() {
            return Err(invalid(format!(
                "weights: tensor {name} has shape {:?}; expected {shape:?} for hidden {}",
                view.shape(),
                meta.hidden
            )));
        }
        let mut values = view.data().chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]));
        if let Some(x) = values.clone().find(|x| !x.is_finite()) {
            return Err(invalid(format!("weights: tensor {name} holds a non-finite value ({x})")));
        }
        if name.ends_with("_std")
            && let Some(x) = values.find(|&x| x <= 0.0)
        {
            return Err(invalid(format!("weights: tensor {name} holds a standard deviation of {x}; must be > 0")));
        }
        seen += 1;
    }
    if seen != want.len() {
        let names: Vec<String> = st.names().into_iter().map(|s| s.to_string()).collect();
        let missing: Vec<&String> = want.keys().filter(|k| !names.contains(k)).collect();
        return Err(invalid(format!("weights: missing tensors {missing:?}")));
    }
    Ok(())
}
