//! The integration tests, as one test binary (one link of the whole dependency graph instead of
//! one per file): real servers on 127.0.0.1 port 0 and real processes, waiting on health checks,
//! every loop bounded.

mod agent_rpc;
mod attach;
mod determinism;
mod env_rpc;
mod experiments;
mod inheritance;
mod learning;
mod processes;
mod python_sdk;
mod registry;
mod registry_s3;
mod reliability;
mod stock_clients;
mod tls;
mod viewer;
mod wire;
