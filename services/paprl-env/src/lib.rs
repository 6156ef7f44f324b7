//! The PaPRL environment server. One concept per file: the scene format and built-in scenes
//! (`scene`), the rapier wrapper (`physics`), building a world for a set of occupied slots
//! (`template`), the ball's draw (`ball`), the action-independent trigger (`trigger`) and which
//! objects are near enough the ball to test (`near`), the
//! reward (`reward`), one episode as a state machine (`episode`), the table of joined objects
//! (`membership`) and the wait-and-see loop over it (`world`), its gRPC face (`service`), what every way of
//! joining shares (`join`), the gRPC client of each agent (`client`), the stream of an agent
//! that attaches instead of serving (`attach`), the oracle (`oracle`), the reward-free
//! simulator of PaP-offline (`simulator`), the live web viewer (`viewer`), the crate's errors
//! (`error`) and the server entry point (`server`). Learning lives in `paprl-agent`; this crate
//! never imports it.

pub mod attach;
pub mod ball;
pub mod client;
pub mod episode;
pub mod error;
pub mod join;
pub mod membership;
pub mod near;
pub mod oracle;
pub mod physics;
pub mod reward;
pub mod scene;
pub mod server;
pub mod service;
pub mod simulator;
pub mod template;
pub mod trigger;
pub mod viewer;
pub mod watch;
pub mod world;

pub use error::EnvError;
pub use server::{EnvArgs, main_with, run};
