//! The `ObjectAgent` gRPC service: a thin shell over [`AgentHandle`].

use std::sync::{Arc, RwLock};

use paprl_core::auth;
use paprl_core::server::Secret;
use paprl_proto::v1::object_agent_server::ObjectAgent;
use paprl_proto::v1::*;
use tonic::metadata::MetadataMap;
use tonic::{Request, Response, Status};

use crate::agent::AgentHandle;

/// The secret of the agent's current membership (`None` before the first Join and between
/// memberships), shared by the membership task that sets it and the service that checks it.
#[derive(Clone, Default)]
pub struct SecretSlot(Arc<RwLock<Option<Secret>>>);

impl SecretSlot {
    pub fn set(&self, s: Option<Secret>) {
        *self.0.write().unwrap_or_else(|p| p.into_inner()) = s;
    }

    /// Whether a call may act on the object: it carries the current membership's secret.
    fn authorize(&self, md: &MetadataMap, rpc: &str) -> Result<(), Status> {
        match &*self.0.read().unwrap_or_else(|p| p.into_inner()) {
            None => {
                Err(Status::failed_precondition(format!("{rpc}: this agent is not a member of an environment now")))
            }
            Some(s) if auth::has_object_secret(md, s) => Ok(()),
            Some(_) => Err(Status::unauthenticated(format!(
                "{rpc} needs this object's secret as {} metadata (only its environment has it)",
                auth::OBJECT_SECRET_HEADER
            ))),
        }
    }
}

pub struct AgentService {
    handle: Arc<AgentHandle>,
    endpoint: String,
    secret: SecretSlot,
}

impl AgentService {
    pub fn new(handle: Arc<AgentHandle>, endpoint: String, secret: SecretSlot) -> Self {
        AgentService { handle, endpoint, secret }
    }
}

#[tonic::async_trait]
impl ObjectAgent for AgentService {
    async fn decide(&self, request: Request<DecideRequest>) -> Result<Response<DecideResponse>, Status> {
        self.secret.authorize(request.metadata(), "Decide")?;
        let req = request.into_inner();
        Ok(Response::new(self.handle.lock().decide(&req)?))
    }

    async fn end_episode(&self, request: Request<EndEpisodeRequest>) -> Result<Response<EndEpisodeResponse>, Status> {
        self.secret.authorize(request.metadata(), "EndEpisode")?;
        let req = request.into_inner();
        self.handle.lock().end_episode(&req)?;
        Ok(Response::new(EndEpisodeResponse {}))
    }

    async fn describe(&self, _: Request<DescribeRequest>) -> Result<Response<DescribeResponse>, Status> {
        let mut d = self.handle.lock().describe();
        d.endpoint = self.endpoint.clone();
        Ok(Response::new(d))
    }

    async fn removed(&self, request: Request<RemovedRequest>) -> Result<Response<RemovedResponse>, Status> {
        self.secret.authorize(request.metadata(), "Removed")?;
        let req = request.into_inner();
        let ours = self.handle.lock().describe().object_id;
        if req.object_id != ours {
            return Err(Status::failed_precondition(format!(
                "object_id {} is not this agent's object ({ours})",
                req.object_id
            )));
        }
        self.handle.notify_removed(req);
        Ok(Response::new(RemovedResponse {}))
    }
}
