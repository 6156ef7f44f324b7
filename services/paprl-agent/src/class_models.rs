//! Where a class's models are published and inherited from, behind one interface as decisions
//! are behind `ObjectLink`: [`ModelStore`] (put one model, get one by version or the latest),
//! implemented by the gRPC class registry ([`RegistryStore`]) and by an in-memory store for
//! worlds run in one process ([`MemoryStore`]). The two rules every store shares live here once:
//! a publication is a pair stored transition first, its reward model naming that transition
//! model ([`publish`]); an heir takes the latest reward model and the transition model it names,
//! else the latest transition model ([`fetch`]). So an in-process experiment and a distributed
//! one inherit alike by construction, not by a second copy of the rule.

use std::collections::{BTreeMap, HashMap};
use std::future::Future;

use paprl_core::{ClassName, ModelKind, ModelMetadata};
use paprl_proto::v1::class_registry_client::ClassRegistryClient;
use paprl_proto::v1::{GetModelRequest, ModelInfo, PutModelRequest};
use tonic::Code;
use tonic::transport::Channel;

use crate::error::AgentError;
use crate::model::NamedTensor;
use crate::policy::Publication;

/// The latest model of one kind an heir is handed: its version and tensors by name.
pub type Fetched = Option<(u64, HashMap<String, NamedTensor>)>;

/// One stored model as a store hands it back.
#[derive(Clone, Debug)]
pub struct StoredModel {
    pub version: u64,
    pub metadata: ModelMetadata,
    pub tensors: HashMap<String, NamedTensor>,
}

/// What a class-model store can do. Versions count from 1 per (class, kind); `version` 0 in
/// [`get`](ModelStore::get) asks for the latest.
pub trait ModelStore {
    /// Stores one model as a new version; returns the version.
    fn put(
        &mut self,
        record: &ModelRecord,
        tensors: &[NamedTensor],
    ) -> impl Future<Output = Result<u64, AgentError>> + Send;
    /// One version of a class's model of `kind` (0: the latest); `None` when there is none.
    fn get(
        &mut self,
        class: ClassName,
        kind: ModelKind,
        version: u64,
    ) -> impl Future<Output = Result<Option<StoredModel>, AgentError>> + Send;
}

/// Publishes `p` as one pair: the transition model, then the reward model naming it (an heir that
/// sees the reward model inherits exactly this transition model with it). Returns the versions,
/// reward first. A retry after a failure in between stores both again; the transition model left
/// without a partner is never inherited as one.
pub async fn publish<S: ModelStore>(
    store: &mut S,
    class: ClassName,
    p: &Publication,
    producer_object_id: u64,
) -> Result<Vec<u64>, AgentError> {
    let mut versions = Vec::new();
    for (kind, tensors, loss) in
        [(ModelKind::Transition, &p.transition, p.loss_transition), (ModelKind::Reward, &p.reward, p.loss_reward)]
    {
        let transition_version = (kind == ModelKind::Reward).then(|| versions.first().copied()).flatten();
        let record = ModelRecord {
            class,
            kind,
            metadata: ModelMetadata { episodes: Some(p.episodes), transition_version, ..ModelMetadata::new(p.hidden) },
            producer_object_id,
            trust_factor: p.trust_factor,
            loss,
        };
        versions.push(store.put(&record, tensors).await?);
    }
    versions.reverse();
    Ok(versions)
}

/// What an heir of `class` inherits, one entry per kind of [`ModelKind::ALL`] (`None` for a kind
/// the class has none of yet): the latest reward model, and the transition model published with
/// it when it names one ([`ModelMetadata::transition_version`]), else the latest transition model.
pub async fn fetch<S: ModelStore>(store: &mut S, class: ClassName) -> Result<Vec<(ModelKind, Fetched)>, AgentError> {
    let mut out = Vec::new();
    let mut partner = 0;
    // ALL is reward first, so the reward model says which transition model goes with it.
    for kind in ModelKind::ALL {
        let version = if kind == ModelKind::Transition { partner } else { 0 };
        let got = store.get(class, kind, version).await?;
        if kind == ModelKind::Reward {
            partner = got.as_ref().and_then(|m| m.metadata.transition_version).unwrap_or(0);
        }
        out.push((kind, got.map(|m| (m.version, m.tensors))));
    }
    Ok(out)
}

/// What one published model says about itself besides its tensors.
pub struct ModelRecord {
    pub class: ClassName,
    pub kind: ModelKind,
    pub metadata: ModelMetadata,
    pub producer_object_id: u64,
    pub trust_factor: f64,
    pub loss: f64,
}

impl ModelRecord {
    /// A class transition model trained offline in the reward-free simulator (PaP-offline),
    /// published before any object of the class has learned.
    pub fn pretrained_transition(class: ClassName, hidden: usize) -> ModelRecord {
        ModelRecord {
            class,
            kind: ModelKind::Transition,
            metadata: ModelMetadata { pretrained: true, ..ModelMetadata::new(hidden) },
            producer_object_id: 0,
            trust_factor: 0.0,
            loss: 0.0,
        }
    }
}

/// Uploads one model; returns the version the registry assigned.
pub async fn publish_model(
    client: &mut ClassRegistryClient<Channel>,
    token: Option<&str>,
    record: &ModelRecord,
    tensors: &[NamedTensor],
) -> Result<u64, AgentError> {
    let weights = crate::checkpoint::encode(tensors, Default::default())?;
    let finite = |x: f64| if x.is_finite() { x } else { 0.0 };
    let mut req = tonic::Request::new(PutModelRequest {
        info: Some(ModelInfo {
            class_name: record.class.as_str().into(),
            kind: record.kind.as_str().into(),
            metadata_json: record.metadata.to_json(),
            producer_object_id: record.producer_object_id,
            trust_factor: finite(record.trust_factor),
            loss: finite(record.loss),
            ..Default::default()
        }),
        weights,
    });
    if let Some(t) = token {
        let v = format!("Bearer {t}")
            .parse()
            .map_err(|_| AgentError::Config("--token holds characters not allowed in gRPC metadata".into()))?;
        req.metadata_mut().insert("authorization", v);
    }
    let r = client.put_model(req).await.map_err(|s| {
        let m = format!("PutModel {}: {}: {}", record.kind, s.code(), s.message());
        // Codes a registry that is down, restarting or overloaded gives; any other is its answer.
        if matches!(
            s.code(),
            Code::Unavailable | Code::DeadlineExceeded | Code::Unknown | Code::Cancelled | Code::Aborted
        ) {
            AgentError::Registry(m)
        } else {
            AgentError::RegistryRefused(m)
        }
    })?;
    Ok(r.into_inner().info.map_or(0, |i| i.version))
}

/// The class registry over gRPC, as one connection (and the bearer token its writes need).
pub struct RegistryStore {
    pub client: ClassRegistryClient<Channel>,
    pub token: Option<String>,
}

impl ModelStore for RegistryStore {
    async fn put(&mut self, record: &ModelRecord, tensors: &[NamedTensor]) -> Result<u64, AgentError> {
        publish_model(&mut self.client, self.token.as_deref(), record, tensors).await
    }

    async fn get(
        &mut self,
        class: ClassName,
        kind: ModelKind,
        version: u64,
    ) -> Result<Option<StoredModel>, AgentError> {
        let req = GetModelRequest { class_name: class.as_str().into(), kind: kind.as_str().into(), version };
        match self.client.get_model(req).await {
            Ok(r) => {
                let r = r.into_inner();
                let metadata = r
                    .info
                    .as_ref()
                    .and_then(|i| ModelMetadata::parse(&i.metadata_json).ok())
                    .unwrap_or_else(|| ModelMetadata::new(0));
                let version = r.info.map_or(0, |i| i.version);
                let file = crate::checkpoint::decode(&r.weights)
                    .map_err(|e| AgentError::Registry(format!("{kind} v{version}: {e}")))?;
                Ok(Some(StoredModel { version, metadata, tensors: file.tensors }))
            }
            Err(s) if s.code() == Code::NotFound => Ok(None),
            Err(s) => Err(AgentError::Registry(format!("GetModel {kind}: {}: {}", s.code(), s.message()))),
        }
    }
}

/// Every version of every class model, in memory: the registry's numbering (from 1 per class
/// and kind, the latest wins), for worlds that run every object in one process.
#[derive(Default)]
pub struct MemoryStore {
    models: BTreeMap<(ClassName, ModelKind), Vec<StoredModel>>,
}

impl ModelStore for MemoryStore {
    async fn put(&mut self, record: &ModelRecord, tensors: &[NamedTensor]) -> Result<u64, AgentError> {
        let versions = self.models.entry((record.class, record.kind)).or_default();
        let version = versions.len() as u64 + 1;
        let tensors = tensors.iter().map(|t| (t.name.clone(), t.clone())).collect();
        versions.push(StoredModel { version, metadata: record.metadata.clone(), tensors });
        Ok(version)
    }

    async fn get(
        &mut self,
        class: ClassName,
        kind: ModelKind,
        version: u64,
    ) -> Result<Option<StoredModel>, AgentError> {
        let versions = self.models.get(&(class, kind));
        Ok(versions.and_then(|v| if version == 0 { v.last() } else { v.get(version as usize - 1) }).cloned())
    }
}

/// Hands each fetched class model to the agent's policy, naming it `{origin} {class} {kind}
/// v{version}`; a model the policy cannot take is logged and skipped. Returns how many it took.
/// Every store's heirs take their models through this, so all inherit alike.
pub fn inherit_fetched(agent: &mut crate::agent::Agent, origin: &str, models: Vec<(ModelKind, Fetched)>) -> usize {
    let class = agent.class();
    let mut taken = 0;
    for (kind, fetched) in models {
        let Some((v, tensors)) = fetched else {
            tracing::info!(%kind, "the class has no {kind} model yet");
            continue;
        };
        match agent.policy_mut().inherit(kind, &tensors, &format!("{origin} {class} {kind} v{v}")) {
            Ok(()) => {
                tracing::info!(version = v, %kind, "inherited the class model");
                taken += 1;
            }
            Err(e) => tracing::warn!(error = %e, %kind, "not inheriting the class model"),
        }
    }
    taken
}

/// Runs a [`MemoryStore`] future, which never waits: its `put` and `get` are ready when polled.
fn now<T>(f: impl Future<Output = Result<T, AgentError>>) -> T {
    let mut f = std::pin::pin!(f);
    let mut cx = std::task::Context::from_waker(std::task::Waker::noop());
    match f.as_mut().poll(&mut cx) {
        // The memory store has no error of its own to return.
        std::task::Poll::Ready(r) => r.unwrap_or_else(|e| unreachable!("the in-memory store failed: {e}")),
        std::task::Poll::Pending => unreachable!("the in-memory store never waits"),
    }
}

impl MemoryStore {
    /// [`publish`] without an executor (the store never waits); versions reward first.
    pub fn publish_now(&mut self, class: ClassName, p: &Publication, producer_object_id: u64) -> Vec<u64> {
        now(publish(self, class, p, producer_object_id))
    }

    /// [`fetch`] without an executor.
    pub fn fetch_now(&mut self, class: ClassName) -> Vec<(ModelKind, Fetched)> {
        now(fetch(self, class))
    }

    /// Stores one model directly (pre-trained models published before a run).
    pub fn put_now(&mut self, record: &ModelRecord, tensors: &[NamedTensor]) -> u64 {
        now(self.put(record, tensors))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tensor(name: &str, v: f32) -> NamedTensor {
        NamedTensor { name: name.into(), shape: vec![1], data: vec![v] }
    }

    fn publication(v: f32) -> Publication {
        Publication {
            reward: vec![tensor("r", v)],
            transition: vec![tensor("t", v)],
            hidden: 8,
            trust_factor: 0.5,
            loss_reward: 0.1,
            loss_transition: 0.2,
            episodes: 10,
        }
    }

    fn value(f: &Fetched, name: &str) -> Option<(u64, f32)> {
        f.as_ref().map(|(v, t)| (*v, t[name].data[0]))
    }

    #[test]
    fn an_heir_takes_the_latest_reward_model_and_the_transition_model_it_names() {
        let mut s = MemoryStore::default();
        let class = ClassName::RotatingWall;
        assert!(s.fetch_now(class).iter().all(|(_, f)| f.is_none()), "nothing published yet");
        // A pre-trained transition model alone is inherited as the latest transition model.
        let pre = ModelRecord {
            class,
            kind: ModelKind::Transition,
            metadata: ModelMetadata { pretrained: true, ..ModelMetadata::new(8) },
            producer_object_id: 0,
            trust_factor: 0.0,
            loss: 0.0,
        };
        assert_eq!(s.put_now(&pre, &[tensor("t", 9.0)]), 1);
        let f = s.fetch_now(class);
        assert_eq!(f[0].0, ModelKind::Reward);
        assert_eq!(value(&f[0].1, "r"), None);
        assert_eq!(value(&f[1].1, "t"), Some((1, 9.0)));
        // Pairs: transition first, the reward model naming it; the latest pair wins.
        assert_eq!(s.publish_now(class, &publication(1.0), 3), vec![1, 2]);
        assert_eq!(s.publish_now(class, &publication(2.0), 4), vec![2, 3]);
        let f = s.fetch_now(class);
        assert_eq!(value(&f[0].1, "r"), Some((2, 2.0)));
        assert_eq!(value(&f[1].1, "t"), Some((3, 2.0)));
        // A transition model published after the latest pair (a retry cut short) is not the heir's.
        let stray = ModelRecord { metadata: ModelMetadata::new(8), ..pre };
        assert_eq!(s.put_now(&stray, &[tensor("t", 7.0)]), 4);
        let f = s.fetch_now(class);
        assert_eq!(value(&f[1].1, "t"), Some((3, 2.0)), "the partner of the latest reward model, not v4");
        // Classes do not mix.
        assert!(s.fetch_now(ClassName::ArcWall).iter().all(|(_, f)| f.is_none()));
    }
}
