//! Upload validation: a model must parse as safetensors and hold exactly the tensors the
//! model-file contract (`paprl_core::model_file`) names for its kind and the hidden width its
//! metadata states — f32, those shapes, only finite values, positive normaliser deviations.

use paprl_core::{ClassName, ModelKind, ModelMetadata};
use safetensors::tensor::{Dtype, SafeTensors};

use crate::error::RegistryError;

/// Longest `metadata_json` a model may carry (ours are a few hundred bytes).
pub const MAX_METADATA_BYTES: usize = 16 * 1024;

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

#[cfg(test)]
mod tests {
    use super::*;
    use paprl_core::{ModelKind, ModelMetadata};
    use proptest::prelude::*;
    use safetensors::tensor::TensorView;

    /// A model file of `kind` at width `hidden` whose values come from `value(i)`.
    fn model(kind: ModelKind, hidden: usize, mut value: impl FnMut(usize) -> f32) -> Vec<u8> {
        let shapes = kind.expected_tensors(hidden);
        let mut i = 0;
        let data: Vec<(String, Vec<usize>, Vec<u8>)> = shapes
            .into_iter()
            .map(|(name, shape)| {
                let n: usize = shape.iter().product();
                let bytes = (0..n)
                    .flat_map(|_| {
                        i += 1;
                        value(i).to_le_bytes()
                    })
                    .collect();
                (name, shape, bytes)
            })
            .collect();
        let views: Vec<(String, TensorView<'_>)> =
            data.iter().map(|(n, s, b)| (n.clone(), TensorView::new(Dtype::F32, s.clone(), b).unwrap())).collect();
        safetensors::serialize(views, None).unwrap()
    }

    fn special() -> impl Strategy<Value = f32> {
        prop_oneof![
            8 => -3.0f32..3.0,
            1 => Just(f32::NAN),
            1 => Just(f32::INFINITY),
            1 => Just(0.0f32),
            1 => Just(-1.0f32),
        ]
    }

    proptest! {
        #![proptest_config(paprl_core::testing::fixed_cases(2000))]

        /// Any bytes and any metadata: an answer, never a panic.
        #[test]
        fn any_upload_is_answered(
            weights in prop::collection::vec(any::<u8>(), 0..2048),
            meta in "\\PC{0,200}",
            kind in prop::sample::select(vec!["reward", "transition", "", "other"]),
        ) {
            let _ = validate("rotating-wall", kind, &meta, &weights);
        }

        /// A well-formed file whose values may be non-finite or whose normaliser may hold a
        /// deviation of 0 or less: accepted exactly when every value is finite and every
        /// deviation positive, and the refusal names a tensor.
        #[test]
        fn values_decide_acceptance(
            kind in prop::sample::select(ModelKind::ALL.to_vec()),
            hidden in 1usize..6,
            poison in prop::collection::vec((1usize..120, special()), 0..4),
        ) {
            let file = model(kind, hidden, |i| poison.iter().find(|(at, _)| *at == i).map_or(0.5, |(_, v)| *v));
            let meta = ModelMetadata::new(hidden).to_json();
            let st = SafeTensors::deserialize(&file).unwrap();
            let ok_values = st.tensors().iter().all(|(name, v)| {
                v.data().chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).all(|x| {
                    x.is_finite() && (!name.ends_with("_std") || x > 0.0)
                })
            });
            match validate("arc-wall", kind.as_str(), &meta, &file) {
                Ok(()) => prop_assert!(ok_values),
                Err(e) => {
                    prop_assert!(!ok_values, "a sound file was refused: {e}");
                    prop_assert!(e.to_string().contains("tensor"), "{e}");
                }
            }
        }
    }
}
