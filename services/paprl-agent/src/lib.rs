//! A PaPRL object agent: one active object's policy served over gRPC as `ObjectAgent`
//! (`service`, `server`), and callable in-process through the same core (`agent::LocalLink`),
//! so that the episode loop gets the same answers either way. Policies are in `policy`.

pub mod agent;
pub mod checkpoint;
pub mod learner;
pub mod model;
pub mod policy;
pub mod registry_client;
pub mod server;
pub mod service;

pub use server::{AgentArgs, Method, main_with, run};
