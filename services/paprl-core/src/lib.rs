//! The shared vocabulary of PaPRL: object classes and their action boxes, the feature layout
//! exchanged between the environment and the agents, the [`ObjectLink`] trait the episode loop
//! talks to agents through, seed derivation, and the plumbing every server shares (binding,
//! health and reflection, shutdown, tracing).
//!
//! Physics lives in `paprl-env`, learning in `paprl-agent`; this crate knows neither.

pub mod class;
pub mod features;
pub mod link;
pub mod seed;
pub mod server;

pub use class::{ActionBox, ClassName};
pub use link::ObjectLink;
