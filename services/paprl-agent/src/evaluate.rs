//! A class-model file evaluated as an agent that inherits it evaluates it: the tensors imported
//! into an [`Mlp`] and raw rows run through its inference path. Other languages' readers of the
//! model-file contract are tested against this (`paprl models --eval`).

use std::collections::HashMap;

use paprl_core::{ModelKind, ModelMetadata};

use crate::error::AgentError;
use crate::model::{Arch, Mlp, NamedTensor, Scratch};

/// Outputs (raw units, `rows / input_dim × output_dim`, row-major) of the `kind` model in
/// `tensors`, whose metadata says its hidden width, on `rows` (raw units, row-major).
pub fn evaluate(
    kind: ModelKind,
    metadata: &ModelMetadata,
    tensors: &HashMap<String, NamedTensor>,
    rows: &[f32],
) -> Result<Vec<f32>, AgentError> {
    let arch = Arch { input: kind.input_dim(), hidden: metadata.hidden, output: kind.output_dim() };
    if !rows.len().is_multiple_of(arch.input) {
        return Err(AgentError::Model(format!(
            "{} inputs is not a whole number of rows of {} ({kind} model)",
            rows.len(),
            arch.input
        )));
    }
    let mut rng = paprl_core::seed::rng(0, paprl_core::seed::stream::PLACEHOLDER, 0);
    let mut mlp = Mlp::new(arch, 1e-3, &mut rng)?;
    mlp.import(kind.prefix(), tensors, false)?;
    let mut x = rows.to_vec();
    let mut out = Vec::new();
    mlp.predict(&mut x, &mut out, &mut Scratch::default());
    Ok(out)
}
