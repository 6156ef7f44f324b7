//! A PaPRL object agent: one active object's policy served over gRPC as `ObjectAgent`
//! (`service`, `server`; its flags `args`, its membership of the environment `membership`, its
//! publications to the registry `publish`), and callable in-process through the same core
//! (`agent::LocalLink`), so that the episode loop gets the same answers either way.
//!
//! The learning method is composed of one concept per file: hyperparameters (`config`), the
//! replay buffer (`replay`), the candidate search (`candidates`), the trust factor (`trust`),
//! the MLPs (`model`, their training layers in `bias_op`) and their inference kernels
//! (`kernel`), and the learner that composes them (`learner`). Policies behind one trait
//! (`policy`), built from a method name in one place (`method`); checkpoint files
//! (`checkpoint`) and what they carry (`state`); a class-model file evaluated as an heir does
//! (`evaluate`); where class models are published and inherited from, one interface over the
//! registry and an in-memory store with the rules they share (`class_models`), and the
//! registry client (`registry_client`); offline training of class transition
//! models (`pretrain`).

pub mod agent;
pub mod args;
pub mod bias_op;
pub mod candidates;
pub mod checkpoint;
pub mod class_models;
pub mod config;
pub mod error;
pub mod evaluate;
pub mod kernel;
pub mod learner;
pub mod membership;
pub mod method;
pub mod model;
pub mod policy;
pub mod pretrain;
pub mod publish;
pub mod registry_client;
pub mod replay;
pub mod server;
pub mod service;
pub mod state;
pub mod trust;

pub use config::LearnConfig;
pub use error::AgentError;
pub use method::{Method, build_policy};
pub use server::{AgentArgs, main_with, run};
