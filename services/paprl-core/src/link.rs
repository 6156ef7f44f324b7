//! The trait the episode loop talks to an object's agent through. One implementation is a gRPC
//! client of `ObjectAgent` (in `paprl-env`), the other a direct call into an agent living in the
//! same process (in `paprl-agent`); the loop cannot tell them apart, which is what makes an
//! in-process experiment produce the same numbers as the distributed system.

use async_trait::async_trait;
use paprl_proto::v1::{DecideRequest, DecideResponse, EndEpisodeRequest, RemovedRequest};
use tonic::Status;

#[async_trait]
pub trait ObjectLink: Send + Sync + 'static {
    /// Asks for the object's action. The caller applies its own deadline.
    async fn decide(&self, req: DecideRequest) -> Result<DecideResponse, Status>;
    /// Delivers the outcome of an episode the object acted in.
    async fn end_episode(&self, req: EndEpisodeRequest) -> Result<(), Status>;
    /// Best-effort notice that the environment removed the object.
    async fn removed(&self, notice: RemovedRequest);
    /// Where the agent lives, for logs and listings.
    fn endpoint(&self) -> String;
    /// Whether [`probe`](ObjectLink::probe) can tell a frozen agent from a live one. Only then
    /// does the world, after a missed deadline, go on without the object while it probes;
    /// otherwise it asks the object again at its next turn.
    fn probes(&self) -> bool {
        false
    }
    /// Whether the agent answers at all within `deadline` (its health check), asked in the
    /// background while the world goes on without it.
    async fn probe(&self, _deadline: std::time::Duration) -> Result<(), Status> {
        Ok(())
    }
}
