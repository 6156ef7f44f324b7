//! The agent's side of the class registry: fetch the latest class models at start-up (and keep
//! retrying in the background while the registry is unreachable), and publish this object's
//! models as new versions.

use std::collections::HashMap;
use std::sync::Arc;
use std::time::Duration;

use paprl_core::ClassName;
use paprl_proto::v1::class_registry_client::ClassRegistryClient;
use paprl_proto::v1::{GetModelRequest, ModelInfo, PutModelRequest};
use tokio_util::sync::CancellationToken;
use tonic::Code;
use tonic::transport::Channel;

use crate::agent::AgentHandle;
use crate::learner::Publication;
use crate::model::NamedTensor;

/// How long one registry call may take.
pub const REGISTRY_TIMEOUT: Duration = Duration::from_secs(3);
/// Pause between background attempts while the registry is unreachable.
pub const RETRY_EVERY: Duration = Duration::from_secs(2);

pub struct Registry {
    pub addr: String,
    pub token: Option<String>,
    pub object_id: std::sync::atomic::AtomicU64,
}

/// The latest class models: (version, tensors) for `reward` and `transition`, each `None` when
/// the class has none yet.
pub type ClassModels = (Option<(u64, HashMap<String, NamedTensor>)>, Option<(u64, HashMap<String, NamedTensor>)>);

impl Registry {
    async fn client(&self) -> Result<ClassRegistryClient<Channel>, String> {
        let ep = tonic::transport::Endpoint::from_shared(paprl_core::server::to_uri(&self.addr))
            .map_err(|e| e.to_string())?
            .connect_timeout(REGISTRY_TIMEOUT)
            .timeout(REGISTRY_TIMEOUT);
        Ok(ClassRegistryClient::new(ep.connect().await.map_err(|e| format!("registry {}: {e}", self.addr))?))
    }

    pub async fn fetch(&self, class: ClassName) -> Result<ClassModels, String> {
        let mut c = self.client().await?;
        let mut get = async |kind: &str| -> Result<Option<(u64, HashMap<String, NamedTensor>)>, String> {
            let req = GetModelRequest { class_name: class.as_str().into(), kind: kind.into(), version: 0 };
            match c.get_model(req).await {
                Ok(r) => {
                    let r = r.into_inner();
                    let version = r.info.map_or(0, |i| i.version);
                    let file = crate::checkpoint::decode(&r.weights).map_err(|e| format!("{kind} v{version}: {e}"))?;
                    Ok(Some((version, file.tensors)))
                }
                Err(s) if s.code() == Code::NotFound => Ok(None),
                Err(s) => Err(format!("GetModel {kind}: {}: {}", s.code(), s.message())),
            }
        };
        let reward = get("reward").await?;
        let transition = get("transition").await?;
        Ok((reward, transition))
    }

    pub async fn publish(&self, class: ClassName, p: &Publication) -> Result<Vec<u64>, String> {
        let mut c = self.client().await?;
        let mut versions = Vec::new();
        for (kind, tensors, loss) in
            [("reward", &p.reward, p.loss_reward), ("transition", &p.transition, p.loss_transition)]
        {
            let weights = crate::checkpoint::encode(tensors, Default::default()).map_err(|e| e.to_string())?;
            let metadata =
                serde_json::json!({ "hidden": p.hidden, "architecture": "mlp-relu-2x", "episodes": p.episodes });
            let mut req = tonic::Request::new(PutModelRequest {
                info: Some(ModelInfo {
                    class_name: class.as_str().into(),
                    kind: kind.into(),
                    metadata_json: metadata.to_string(),
                    producer_object_id: self.object_id.load(std::sync::atomic::Ordering::Relaxed),
                    trust_factor: p.trust_factor,
                    loss: if loss.is_finite() { loss } else { 0.0 },
                    ..Default::default()
                }),
                weights,
            });
            if let Some(t) = &self.token {
                let v = format!("Bearer {t}")
                    .parse()
                    .map_err(|_| "--token holds characters not allowed in metadata".to_string())?;
                req.metadata_mut().insert("authorization", v);
            }
            let r = c.put_model(req).await.map_err(|s| format!("PutModel {kind}: {}: {}", s.code(), s.message()))?;
            versions.push(r.into_inner().info.map_or(0, |i| i.version));
        }
        Ok(versions)
    }
}

/// Applies fetched class models to the agent; logs what it could and could not inherit.
pub fn apply(handle: &AgentHandle, addr: &str, models: ClassModels) {
    let mut agent = handle.lock();
    let class = agent.class();
    let Some(learner) = agent.policy_mut().as_learner_mut() else { return };
    match models.0 {
        Some((v, t)) => match learner.inherit_reward(&t, &format!("registry {addr} {class} reward v{v}")) {
            Ok(()) => tracing::info!(version = v, "inherited the class reward model c.Q"),
            Err(e) => tracing::warn!(error = %e, "not inheriting the class reward model"),
        },
        None => tracing::info!("the class has no reward model yet; c.Q stays fresh"),
    }
    if let Some((v, t)) = models.1 {
        match learner.inherit_transition(&t, &format!("registry {addr} {class} transition v{v}")) {
            Ok(()) => tracing::info!(version = v, "plugged in the class transition model"),
            Err(e) => tracing::warn!(error = %e, "not inheriting the class transition model"),
        }
    }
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
