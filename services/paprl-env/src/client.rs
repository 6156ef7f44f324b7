//! The gRPC side of [`ObjectLink`]: the environment as a client of an agent's `ObjectAgent`
//! service, at the endpoint the agent gave at `Join`.

use std::time::Duration;

use async_trait::async_trait;
use paprl_core::ObjectLink;
use paprl_core::auth::set_object_secret;
use paprl_core::server::{DialAddr, Secret};
use paprl_proto::v1::object_agent_client::ObjectAgentClient;
use paprl_proto::v1::{DecideRequest, DecideResponse, EndEpisodeRequest, RemovedRequest};
use tonic::transport::Channel;
use tonic::{Request, Status};

use crate::error::EnvError;

pub struct GrpcLink {
    endpoint: String,
    channel: Channel,
    client: ObjectAgentClient<Channel>,
    /// Sent as `x-paprl-object-secret` on every call, so the agent knows it is its environment.
    secret: Secret,
    decide_timeout: Duration,
    end_episode_timeout: Duration,
}

impl GrpcLink {
    /// A lazily connected client: the environment checks it once at `Join`
    /// ([`GrpcLink::check`]); after that a dead agent shows up as failed calls, which the world
    /// counts.
    pub fn new(
        endpoint: &str,
        addr: &DialAddr,
        dialer: &paprl_core::tls::Dialer,
        secret: Secret,
        decide_timeout: Duration,
        end_episode_timeout: Duration,
    ) -> Result<GrpcLink, EnvError> {
        let ep = dialer
            .endpoint(&addr.uri())
            .map_err(|e| EnvError::InvalidArgument(format!("endpoint {}: {e}", paprl_core::server::echo(endpoint))))?
            .connect_timeout(Duration::from_secs(2))
            .tcp_nodelay(true);
        let channel = ep.connect_lazy();
        Ok(GrpcLink {
            endpoint: endpoint.to_string(),
            client: ObjectAgentClient::new(channel.clone()),
            channel,
            secret,
            decide_timeout,
            end_episode_timeout,
        })
    }

    /// The agent answers its health check as a serving `paprl.v1.ObjectAgent` within `deadline`.
    pub async fn check(&self, deadline: Duration) -> Result<(), paprl_core::CoreError> {
        paprl_core::server::check_health(self.channel.clone(), "paprl.v1.ObjectAgent", deadline).await
    }

    fn request<T>(&self, msg: T, timeout: Duration) -> Result<Request<T>, Status> {
        let mut r = Request::new(msg);
        r.set_timeout(timeout);
        set_object_secret(r.metadata_mut(), &self.secret)?;
        Ok(r)
    }
}

#[async_trait]
impl ObjectLink for GrpcLink {
    async fn decide(&self, req: DecideRequest) -> Result<DecideResponse, Status> {
        let r = self.request(req, self.decide_timeout)?;
        Ok(self.client.clone().decide(r).await?.into_inner())
    }

    async fn end_episode(&self, req: EndEpisodeRequest) -> Result<(), Status> {
        let r = self.request(req, self.end_episode_timeout)?;
        self.client.clone().end_episode(r).await.map(|_| ())
    }

    async fn removed(&self, notice: RemovedRequest) {
        let object_id = notice.object_id;
        let Ok(r) = self.request(notice, Duration::from_secs(2)) else {
            return;
        };
        if let Err(s) = self.client.clone().removed(r).await {
            tracing::debug!(object_id, error = %s, "Removed notice not delivered");
        }
    }

    fn endpoint(&self) -> String {
        self.endpoint.clone()
    }

    fn probes(&self) -> bool {
        true
    }

    async fn probe(&self, deadline: Duration) -> Result<(), Status> {
        self.check(deadline).await.map_err(|e| Status::unavailable(e.to_string()))
    }
}
