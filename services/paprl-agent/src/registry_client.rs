//! The agent's side of the class registry: fetch the latest class models at start-up (and keep
//! retrying in the background while the registry is unreachable), and publish models as new
//! versions ([`publish_model`], also what `paprl pretrain` publishes through).

use std::collections::HashMap;
use std::sync::Arc;
use std::time::Duration;

use paprl_core::{ClassName, ModelKind, ModelMetadata};
use paprl_proto::v1::class_registry_client::ClassRegistryClient;
use paprl_proto::v1::{GetModelRequest, ModelInfo, PutModelRequest};
use tokio_util::sync::CancellationToken;
use tonic::Code;
use tonic::transport::Channel;

use crate::agent::AgentHandle;
use crate::error::AgentError;
use crate::model::NamedTensor;
use crate::policy::Publication;

/// How long one registry call may take.
pub const REGISTRY_TIMEOUT: Duration = Duration::from_secs(3);
/// Pause between background attempts while the registry is unreachable.
pub const RETRY_EVERY: Duration = Duration::from_secs(2);

/// A connection to the registry at `addr` (plaintext).
pub async fn connect(addr: &str) -> Result<ClassRegistryClient<Channel>, AgentError> {
    connect_with(addr, &paprl_core::tls::Dialer::default()).await
}

/// A connection to the registry at `addr`, over TLS when `dialer` has a CA.
pub async fn connect_with(
    addr: &str,
    dialer: &paprl_core::tls::Dialer,
) -> Result<ClassRegistryClient<Channel>, AgentError> {
    let ep = dialer
        .endpoint(addr)
        .map_err(|e| AgentError::Config(format!("--registry: {e}")))?
        .connect_timeout(REGISTRY_TIMEOUT)
        .timeout(REGISTRY_TIMEOUT);
    Ok(ClassRegistryClient::new(ep.connect().await.map_err(|e| AgentError::Registry(format!("{addr}: {e}")))?))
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

pub struct Registry {
    pub addr: String,
    pub token: Option<paprl_core::server::Secret>,
    /// How to reach it (TLS files read once, at start).
    pub dialer: paprl_core::tls::Dialer,
    pub object_id: std::sync::atomic::AtomicU64,
}

/// The latest model of one kind: its version and tensors.
pub type Fetched = Option<(u64, HashMap<String, NamedTensor>)>;

impl Registry {
    /// The latest class model of every kind (`None` for a kind the class has none of yet): the
    /// latest reward model, and the transition model published with it when it names one
    /// ([`ModelMetadata::transition_version`]), else the latest transition model.
    pub async fn fetch(&self, class: ClassName) -> Result<Vec<(ModelKind, Fetched)>, AgentError> {
        let mut c = connect_with(&self.addr, &self.dialer).await?;
        let mut out = Vec::new();
        let mut partner = 0;
        // ALL is reward first, so the reward model says which transition model goes with it.
        for kind in ModelKind::ALL {
            let version = if kind == ModelKind::Transition { partner } else { 0 };
            let req = GetModelRequest { class_name: class.as_str().into(), kind: kind.as_str().into(), version };
            let fetched = match c.get_model(req).await {
                Ok(r) => {
                    let r = r.into_inner();
                    if kind == ModelKind::Reward {
                        partner = r
                            .info
                            .as_ref()
                            .and_then(|i| ModelMetadata::parse(&i.metadata_json).ok())
                            .and_then(|m| m.transition_version)
                            .unwrap_or(0);
                    }
                    let version = r.info.map_or(0, |i| i.version);
                    let file = crate::checkpoint::decode(&r.weights)
                        .map_err(|e| AgentError::Registry(format!("{kind} v{version}: {e}")))?;
                    Some((version, file.tensors))
                }
                Err(s) if s.code() == Code::NotFound => None,
                Err(s) => return Err(AgentError::Registry(format!("GetModel {kind}: {}: {}", s.code(), s.message()))),
            };
            out.push((kind, fetched));
        }
        Ok(out)
    }

    /// Publishes a transition and then a reward model that names it (one pair: an heir that
    /// sees the reward model inherits exactly this transition model with it); returns the
    /// versions, reward first. A retry after a failure in between publishes both again; the
    /// transition model left without a partner is never inherited as one.
    pub async fn publish(&self, class: ClassName, p: &Publication) -> Result<Vec<u64>, AgentError> {
        let mut c = connect_with(&self.addr, &self.dialer).await?;
        let mut versions = Vec::new();
        for (kind, tensors, loss) in
            [(ModelKind::Transition, &p.transition, p.loss_transition), (ModelKind::Reward, &p.reward, p.loss_reward)]
        {
            let transition_version = (kind == ModelKind::Reward).then(|| versions.first().copied()).flatten();
            let record = ModelRecord {
                class,
                kind,
                metadata: ModelMetadata {
                    episodes: Some(p.episodes),
                    transition_version,
                    ..ModelMetadata::new(p.hidden)
                },
                producer_object_id: self.object_id.load(std::sync::atomic::Ordering::Relaxed),
                trust_factor: p.trust_factor,
                loss,
            };
            versions.push(publish_model(&mut c, self.token.as_ref().map(|t| t.expose()), &record, tensors).await?);
        }
        versions.reverse();
        Ok(versions)
    }
}

/// Applies fetched class models to the agent; logs what it could and could not inherit.
pub fn apply(handle: &AgentHandle, addr: &str, models: Vec<(ModelKind, Fetched)>) {
    inherit_fetched(&mut handle.lock(), &format!("registry {addr}"), models);
}

/// Hands each fetched class model to the agent's policy, naming it `{origin} {class} {kind}
/// v{version}`; a model the policy cannot take is logged and skipped. Returns how many it took.
/// The registry client and in-process class stores share this, so both inherit alike.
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

/// Fetches now; when the registry is unreachable, starts from fresh models and keeps retrying
/// in the background until it answers (or `token` is cancelled).
pub async fn inherit(registry: Arc<Registry>, handle: Arc<AgentHandle>, class: ClassName, token: CancellationToken) {
    match registry.fetch(class).await {
        Ok(models) => apply(&handle, &registry.addr, models),
        Err(e) => {
            tracing::warn!(error = %e, "registry unreachable: starting from fresh models, retrying in the background");
            tokio::spawn(async move {
                loop {
                    tokio::select! {
                        _ = token.cancelled() => return,
                        _ = tokio::time::sleep(RETRY_EVERY) => {}
                    }
                    match registry.fetch(class).await {
                        Ok(models) => {
                            apply(&handle, &registry.addr, models);
                            return;
                        }
                        Err(e) => tracing::debug!(error = %e, "registry still unreachable"),
                    }
                }
            });
        }
    }
}
