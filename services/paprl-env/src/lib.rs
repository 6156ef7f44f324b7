//! The PaPRL environment server: the basket-ball platform in rapier2d (`scene`, `physics`,
//! `trigger`, `reward`), the wait-and-see episode loop over a table of joined objects
//! (`world`), its gRPC face (`service`), the gRPC client of each agent (`client`), the oracle
//! (`oracle`) and the server entry point (`run`). Learning lives in `paprl-agent`.

pub mod client;
pub mod oracle;
pub mod physics;
pub mod reward;
pub mod scene;
pub mod server;
pub mod service;
pub mod trigger;
pub mod world;

pub use server::{EnvArgs, main_with, run};
