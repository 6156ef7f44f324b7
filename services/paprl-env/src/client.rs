//! The gRPC side of [`ObjectLink`]: the environment as a client of an agent's `ObjectAgent`
//! service, at the endpoint the agent gave at `Join`.

use std::time::Duration;

use async_trait::async_trait;
use paprl_core::ObjectLink;
use paprl_proto::v1::object_agent_client::ObjectAgentClient;
use paprl_proto::v1::{DecideRequest, DecideResponse, EndEpisodeRequest, RemovedRequest};
use tonic::transport::{Channel, Endpoint};
use tonic::{Request, Status};

use crate::error::EnvError;

pub struct GrpcLink {
    endpoint: String,
    client: ObjectAgentClient<Channel>,
    decide_timeout: Duration,
    end_episode_timeout: Duration,
}

impl GrpcLink {
    /// A lazily connected client: a `Join` never waits on the agent, and a dead agent shows up
    /// as failed decisions, which the world counts.
    pub fn new(endpoint: &str, decide_timeout: Duration, end_episode_timeout: Duration) -> Result<GrpcLink, EnvError> {
        let uri = paprl_core::server::to_uri(endpoint);
        let ep = Endpoint::from_shared(uri.clone())
            .map_err(|e| {
                EnvError::InvalidArgument(format!(
                    "endpoint {endpoint:?} is not a valid address ({e}); expected host:port"
                ))
            })?
            .connect_timeout(Duration::from_secs(2))
            .tcp_nodelay(true);
        Ok(GrpcLink {
            endpoint: endpoint.to_string(),
            client: ObjectAgentClient::new(ep.connect_lazy()),
            decide_timeout,
            end_episode_timeout,
        })
    }
}

#[async_trait]
impl ObjectLink for GrpcLink {
    async fn decide(&self, req: DecideRequest) -> Result<DecideResponse, Status> {
        let mut r = Request::new(req);
        r.set_timeout(self.decide_timeout);
        Ok(self.client.clone().decide(r).await?.into_inner())
    }

    async fn end_episode(&self, req: EndEpisodeRequest) -> Result<(), Status> {
        let mut r = Request::new(req);
        r.set_timeout(self.end_episode_timeout);
        self.client.clone().end_episode(r).await.map(|_| ())
    }

    async fn removed(&self, object_id: u64, reason: &str) {
        let mut r = Request::new(RemovedRequest { object_id, reason: reason.to_string() });
        r.set_timeout(Duration::from_secs(2));
        if let Err(s) = self.client.clone().removed(r).await {
            tracing::debug!(object_id, error = %s, "Removed notice not delivered");
        }
    }

    fn endpoint(&self) -> String {
        self.endpoint.clone()
    }
}
