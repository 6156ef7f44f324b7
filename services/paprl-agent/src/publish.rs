//! Delivering class-model publications to the registry: in the background, retried with backoff
//! while the registry is down, the latest superseding any older one still owed.

use std::sync::Arc;
use std::time::Duration;

use paprl_core::ClassName;
use tokio_util::sync::CancellationToken;

use crate::agent::AgentHandle;
use crate::error::AgentError;

/// First pause before retrying a publication the registry did not take, and the longest.
const PUBLISH_RETRY_FIRST: Duration = Duration::from_millis(250);

const PUBLISH_RETRY_MAX: Duration = Duration::from_secs(5);

/// Hands the agent's publications to the registry. While the registry is unreachable the one
/// owed publication is kept and retried with backoff, and a newer one replaces it (latest wins:
/// it holds the newer models, so the queue is bounded at one); a refusal (bad upload, wrong
/// token) is logged and dropped, since sending it again would be refused again.
pub(crate) async fn deliver_publications(
    registry: Arc<crate::registry_client::Registry>,
    class: ClassName,
    mut rx: tokio::sync::mpsc::UnboundedReceiver<crate::policy::Publication>,
    handle: Arc<AgentHandle>,
    token: CancellationToken,
) {
    let mut owed: Option<crate::policy::Publication> = None;
    let mut delay = PUBLISH_RETRY_FIRST;
    let mut failing_since: Option<std::time::Instant> = None;
    loop {
        if owed.is_none() {
            owed = tokio::select! {
                _ = token.cancelled() => return,
                p = rx.recv() => match p { Some(p) => Some(p), None => return },
            };
        }
        while let Ok(newer) = rx.try_recv() {
            handle.lock().publication_answered();
            owed = Some(newer);
        }
        let Some(p) = owed.as_ref() else { continue };
        match registry.publish(class, p).await {
            Ok(v) => {
                match failing_since.take() {
                    Some(t) => {
                        tracing::info!(versions = ?v, trust_factor = p.trust_factor, episodes = p.episodes, after = ?t.elapsed(), "the registry is back: delivered the owed publication")
                    }
                    None => {
                        tracing::info!(versions = ?v, trust_factor = p.trust_factor, episodes = p.episodes, "published class models")
                    }
                }
                owed = None;
                delay = PUBLISH_RETRY_FIRST;
                handle.lock().publication_answered();
            }
            Err(AgentError::Registry(e)) => {
                if failing_since.is_none() {
                    tracing::warn!(error = %e, "registry unreachable: keeping the publication, retrying with backoff (a newer one replaces it)");
                    failing_since = Some(std::time::Instant::now());
                }
                tokio::select! {
                    _ = token.cancelled() => return,
                    _ = tokio::time::sleep(delay) => {}
                }
                delay = (delay * 2).min(PUBLISH_RETRY_MAX);
            }
            Err(e) => {
                tracing::warn!(error = %e, "the registry refused the publication; dropping it");
                owed = None;
                handle.lock().publication_answered();
            }
        }
    }
}
