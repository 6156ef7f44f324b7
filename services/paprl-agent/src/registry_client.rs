//! The agent's side of the class registry: fetch the latest class models at start-up (and keep
//! retrying in the background while the registry is unreachable), and publish models as new
//! versions, through the rules every class-model store shares (`class_models`).

use std::sync::Arc;
use std::time::Duration;

use paprl_core::{ClassName, ModelKind};
use paprl_proto::v1::class_registry_client::ClassRegistryClient;
use tokio_util::sync::CancellationToken;
use tonic::transport::Channel;

use crate::agent::AgentHandle;
use crate::class_models::{self, Fetched, RegistryStore, inherit_fetched};
use crate::error::AgentError;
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

pub struct Registry {
    pub addr: String,
    pub token: Option<paprl_core::server::Secret>,
    /// How to reach it (TLS files read once, at start).
    pub dialer: paprl_core::tls::Dialer,
    pub object_id: std::sync::atomic::AtomicU64,
}

impl Registry {
    /// One connection to the registry as a [`ModelStore`](crate::class_models::ModelStore).
    async fn store(&self) -> Result<RegistryStore, AgentError> {
        let client = connect_with(&self.addr, &self.dialer).await?;
        Ok(RegistryStore { client, token: self.token.as_ref().map(|t| t.expose().to_string()) })
    }

    /// What an heir of `class` inherits ([`class_models::fetch`], the rule every store shares).
    pub async fn fetch(&self, class: ClassName) -> Result<Vec<(ModelKind, Fetched)>, AgentError> {
        class_models::fetch(&mut self.store().await?, class).await
    }

    /// Publishes `p` as one pair ([`class_models::publish`]); returns the versions, reward first.
    pub async fn publish(&self, class: ClassName, p: &Publication) -> Result<Vec<u64>, AgentError> {
        let producer = self.object_id.load(std::sync::atomic::Ordering::Relaxed);
        class_models::publish(&mut self.store().await?, class, p, producer).await
    }
}

/// Applies fetched class models to the agent; logs what it could and could not inherit.
pub fn apply(handle: &AgentHandle, addr: &str, models: Vec<(ModelKind, Fetched)>) {
    inherit_fetched(&mut handle.lock(), &format!("registry {addr}"), models);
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
