//! Harnesses built from the services' libraries, for the command line and the tests alike:
//! a whole world in one process with its agents called directly (`harness`), the paper's
//! experiments as presets (`preset`), their runner and outputs (`experiment`, its Markdown
//! report in `experiment/markdown`) and statistics (`stats`), the paper's claims read from their summaries (`claims`), PaP-offline pre-training of a
//! class transition model (`pretrain`: the env's reward-free simulator feeding the agent's
//! offline trainer), probes of why a scene is or is not learnable (`probe`), episodes drawn as
//! SVG (`record`), the benchmarks (`bench`), and local worlds of PaPRL processes started from
//! typed specs and stopped in order (`launch`). The services never depend on this crate; the
//! command line only parses flags, calls these and prints.

pub mod bench;
pub mod claims;
pub mod distributed;
pub mod error;
pub mod experiment;
pub mod harness;
pub mod launch;
pub mod plot;
pub mod preset;
pub mod pretrain;
pub mod probe;
pub mod record;
pub mod stats;

pub use error::LabError;
