//! The shared vocabulary of PaPRL: object classes and their action boxes, the feature layout
//! exchanged between the environment and the agents, the class-model file contract (and
//! its export for other languages, `contract`), the
//! [`ObjectLink`] trait the episode loop talks to agents through, seed derivation, and the
//! plumbing every server shares (flags, binding, health and reflection, shutdown, tracing).
//!
//! Physics lives in `paprl-env`, learning in `paprl-agent`; this crate knows neither.

pub mod auth;
pub mod class;
pub mod contract;
pub mod error;
pub mod features;
pub mod link;
pub mod model_file;
pub mod seed;
pub mod server;
#[cfg(feature = "proptest")]
pub mod testing;
pub mod text;
pub mod tls;

pub use class::{ActionBox, ClassName};
pub use error::CoreError;
pub use link::ObjectLink;
pub use model_file::{ModelKind, ModelMetadata};
