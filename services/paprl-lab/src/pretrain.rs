//! PaP-offline end to end: the environment's reward-free simulator produces interactions of one
//! class, the agent's offline trainer fits the class transition model to them, and the model is
//! written to a file and/or published to a registry (kind `transition`, `"pretrained": true`) for
//! objects of the class to plug in.

use std::path::Path;
use std::time::Instant;

use paprl_agent::class_models::{ModelRecord, publish_model};
use paprl_agent::model::NamedTensor;
use paprl_agent::pretrain::{TrainReport, train_transition};
use paprl_agent::registry_client::connect;
use paprl_core::{ClassName, ModelKind, ModelMetadata};
use paprl_env::simulator::{default_size, simulate, solo_scene};

use crate::error::LabError;

/// What to pre-train.
#[derive(Clone, Debug)]
pub struct PretrainSpec {
    pub class: ClassName,
    /// Wall length or arc radius, metres (default: the built-in scenes' size of the class).
    pub size: Option<f64>,
    pub episodes: u64,
    pub epochs: usize,
    pub hidden: usize,
    pub seed: u64,
    pub threads: usize,
    /// Pre-state entries the model must not see (`LearnConfig::hidden_state_entries`): fed as
    /// 0 in training and its weights on them zeroed, as an object with that mask trains it.
    pub hidden_entries: Vec<usize>,
}

/// The trained model and how it was made.
pub struct Pretrained {
    pub class: ClassName,
    pub size: f64,
    pub hidden: usize,
    pub interactions: usize,
    pub simulated_steps: u64,
    pub simulate_secs: f64,
    pub train_secs: f64,
    pub report: TrainReport,
    /// `transition.*` tensors.
    pub tensors: Vec<NamedTensor>,
}

/// Fewest interactions worth training on.
pub const MIN_INTERACTIONS: usize = 100;

/// Simulates and trains (CPU-bound: call from a blocking thread); `on_epoch` after each pass.
pub fn pretrain(spec: &PretrainSpec, on_epoch: impl FnMut()) -> Result<Pretrained, LabError> {
    let size = spec.size.unwrap_or_else(|| default_size(spec.class));
    let scene = solo_scene(spec.class, size);
    scene.validate()?;
    let t0 = Instant::now();
    let data = simulate(&scene, spec.seed, spec.episodes, spec.threads);
    let simulate_secs = t0.elapsed().as_secs_f64();
    if data.len() < MIN_INTERACTIONS {
        return Err(LabError::Process(format!(
            "only {} interactions in {} episodes: too few to train on (at least {MIN_INTERACTIONS}); raise --episodes",
            data.len(),
            spec.episodes
        )));
    }
    let t1 = Instant::now();
    let mut x = data.x;
    let din = ModelKind::Transition.input_dim();
    for row in x.chunks_exact_mut(din) {
        spec.hidden_entries.iter().filter(|&&i| i < din).for_each(|&i| row[i] = 0.0);
    }
    let (mut model, report) = train_transition(&x, &data.y, spec.hidden, spec.epochs, spec.seed, on_epoch)?;
    // Those inputs were 0 (normalised 0) throughout, so their weights never mattered; zeroed,
    // the model ignores whatever a consumer feeds there.
    model.zero_input_columns(&spec.hidden_entries).map_err(paprl_agent::AgentError::from)?;
    let tensors = model.export(ModelKind::Transition.prefix(), false).map_err(paprl_agent::AgentError::from)?;
    Ok(Pretrained {
        class: spec.class,
        size,
        hidden: spec.hidden,
        interactions: data.y.len() / ModelKind::Transition.output_dim(),
        simulated_steps: data.steps,
        simulate_secs,
        train_secs: t1.elapsed().as_secs_f64(),
        report,
        tensors,
    })
}

impl Pretrained {
    pub fn metadata(&self) -> ModelMetadata {
        ModelMetadata {
            pretrained: true,
            interactions: Some(self.interactions as u64),
            size: Some(self.size),
            ..ModelMetadata::new(self.hidden)
        }
    }

    /// Writes the model as a safetensors file (atomically).
    pub fn write(&self, path: &Path) -> Result<(), LabError> {
        let mut meta = std::collections::HashMap::new();
        meta.insert("metadata_json".to_string(), self.metadata().to_json());
        let bytes = paprl_agent::checkpoint::encode(&self.tensors, meta)?;
        Ok(paprl_agent::checkpoint::write_atomic(path, &bytes)?)
    }

    /// Publishes the model to the registry at `addr`; returns its version.
    pub async fn publish(&self, addr: &str, token: Option<&str>) -> Result<u64, LabError> {
        let mut c = connect(addr).await?;
        let record = ModelRecord {
            class: self.class,
            kind: ModelKind::Transition,
            metadata: self.metadata(),
            producer_object_id: 0,
            trust_factor: 0.0,
            loss: self.report.held_out_mse,
        };
        Ok(publish_model(&mut c, token, &record, &self.tensors).await?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use paprl_agent::model::{Arch, Mlp, Scratch};

    #[test]
    fn a_model_pretrained_on_some_entries_ignores_the_others() {
        let spec = |hidden_entries: Vec<usize>| PretrainSpec {
            class: ClassName::RotatingWall,
            size: None,
            episodes: 400,
            epochs: 2,
            hidden: 8,
            seed: 3,
            threads: 2,
            hidden_entries,
        };
        // x and e seen; every other entry of the pre-state hidden.
        let hidden = vec![1, 2, 3, 4, 5, 6, 8];
        let m = pretrain(&spec(hidden.clone()), || {}).unwrap();
        let full = pretrain(&spec(Vec::new()), || {}).unwrap();
        let tensors: std::collections::HashMap<_, _> = m.tensors.iter().map(|t| (t.name.clone(), t.clone())).collect();
        let mut model =
            Mlp::new(Arch { input: 12, hidden: 8, output: 6 }, 1e-3, &mut paprl_core::seed::rng(0, 0, 0)).unwrap();
        model.import(ModelKind::Transition.prefix(), &tensors, false).unwrap();
        // The same rows but for the hidden entries give the same prediction.
        let row: Vec<f32> = (0..12).map(|i| 0.1 * i as f32).collect();
        let mut other = row.clone();
        hidden.iter().for_each(|&i| other[i] = 5.0 - i as f32);
        let predict = |r: &[f32]| {
            let (mut rows, mut out) = (r.to_vec(), Vec::new());
            model.predict(&mut rows, &mut out, &mut Scratch::default());
            out
        };
        assert_eq!(predict(&row), predict(&other));
        assert_ne!(m.tensors, full.tensors, "the hidden entries changed nothing in training");
        assert_eq!(m.interactions, full.interactions);
    }
}
