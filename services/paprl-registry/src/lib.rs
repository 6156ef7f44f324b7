//! The PaPRL class registry: versioned class models — kind `reward` (c.Q) and `transition`
//! (p_c) — that objects inherit when they join and publish as they learn. `store` keeps them in
//! an `object_store` store, `validate` checks uploads, `service` is the gRPC face, `server` the
//! process.

pub mod error;
pub mod server;
pub mod service;
pub mod store;
pub mod validate;

pub use error::RegistryError;
pub use server::{RegistryArgs, main_with, run};
