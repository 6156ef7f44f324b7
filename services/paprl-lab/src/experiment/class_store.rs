//! The in-process class store: each class's latest published models, with the registry's
//! rule (the latest version wins), for experiments that run every object in one process.

use std::collections::{BTreeMap, HashMap};

use paprl_agent::model::NamedTensor;
use paprl_agent::policy::Publication;
use paprl_agent::registry_client::Fetched;
use paprl_core::{ClassName, ModelKind};

/// The latest class models, as the registry would hand them out.
#[derive(Default)]
pub struct ClassStore {
    latest: BTreeMap<(ClassName, ModelKind), (u64, HashMap<String, NamedTensor>)>,
}

fn to_map(tensors: &[NamedTensor]) -> HashMap<String, NamedTensor> {
    tensors.iter().map(|t| (t.name.clone(), t.clone())).collect()
}

impl ClassStore {
    pub fn put(&mut self, class: ClassName, kind: ModelKind, tensors: &[NamedTensor]) -> u64 {
        let version = self.latest.get(&(class, kind)).map_or(1, |(v, _)| v + 1);
        self.latest.insert((class, kind), (version, to_map(tensors)));
        version
    }

    pub fn publish(&mut self, class: ClassName, p: &Publication) {
        self.put(class, ModelKind::Reward, &p.reward);
        self.put(class, ModelKind::Transition, &p.transition);
    }

    /// The latest model of every kind, in the registry client's shape.
    pub fn fetch(&self, class: ClassName) -> Vec<(ModelKind, Fetched)> {
        ModelKind::ALL.iter().map(|&k| (k, self.latest.get(&(class, k)).cloned())).collect()
    }
}
