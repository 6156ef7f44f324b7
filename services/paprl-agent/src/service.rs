//! The `ObjectAgent` gRPC service: a thin shell over [`AgentHandle`].

use std::sync::Arc;

use paprl_proto::v1::object_agent_server::ObjectAgent;
use paprl_proto::v1::*;
use tonic::{Request, Response, Status};

use crate::agent::AgentHandle;

pub struct AgentService {
    handle: Arc<AgentHandle>,
    endpoint: String,
}

impl AgentService {
    pub fn new(handle: Arc<AgentHandle>, endpoint: String) -> Self {
        AgentService { handle, endpoint }
    }
}

#[tonic::async_trait]
impl ObjectAgent for AgentService {
    async fn decide(&self, request: Request<DecideRequest>) -> Result<Response<DecideResponse>, Status> {
        let req = request.into_inner();
        Ok(Response::new(self.handle.lock().decide(&req)?))
    }

    async fn end_episode(&self, request: Request<EndEpisodeRequest>) -> Result<Response<EndEpisodeResponse>, Status> {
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
        let req = request.into_inner();
        let ours = self.handle.lock().describe().object_id;
        if req.object_id != ours {
            return Err(Status::failed_precondition(format!(
                "object_id {} is not this agent's object ({ours})",
                req.object_id
            )));
        }
        self.handle.notify_removed(req.object_id, req.reason);
        Ok(Response::new(RemovedResponse {}))
    }
}
