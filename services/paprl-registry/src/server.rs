//! The registry process: flags and `run(listener, args, shutdown)`.

use std::future::Future;
use std::path::PathBuf;

use clap::Parser;
use paprl_proto::v1::class_registry_server::ClassRegistryServer;
use tokio::net::TcpListener;

use crate::service::RegistryService;
use crate::store::ModelStore;

/// Flags of `paprl-registry` (and `paprl serve registry`); each also reads a `PAPRL_…` variable.
#[derive(Parser, Debug, Clone)]
#[command(name = "paprl-registry", about = "PaPRL class registry: versioned class models")]
pub struct RegistryArgs {
    /// Address to listen on; port 0 picks a free port.
    #[arg(long, env = "PAPRL_LISTEN", default_value = "127.0.0.1:50052")]
    pub listen: String,
    /// Write the bound host:port to this file once listening.
    #[arg(long, env = "PAPRL_PORT_FILE")]
    pub port_file: Option<PathBuf>,
    /// Unused by the registry (it draws nothing at random); accepted like every binary's.
    #[arg(long, env = "PAPRL_SEED", default_value_t = 0)]
    pub seed: u64,
    /// Where models are kept: a directory, `file:///…`, or an object-store URL (`s3://bucket/prefix`).
    #[arg(long, env = "PAPRL_STORE", default_value = "./registry-data")]
    pub store: String,
    /// When set, PutModel needs `authorization: Bearer <token>`; reads stay open.
    #[arg(long, env = "PAPRL_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// Largest model upload, bytes.
    #[arg(long, env = "PAPRL_MAX_UPLOAD_BYTES", default_value_t = 16 << 20)]
    pub max_upload_bytes: usize,
}

pub async fn run(
    listener: TcpListener,
    args: RegistryArgs,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> anyhow::Result<()> {
    let store = ModelStore::open(&args.store)?;
    let svc = RegistryService::open(store, args.token.clone(), args.max_upload_bytes).await?;
    let (router, _health) = paprl_core::server::router_with_standard_services("paprl.v1.ClassRegistry").await;
    // Let oversized uploads reach our own check (a precise RESOURCE_EXHAUSTED naming the flag).
    let limit = args.max_upload_bytes.saturating_mul(2).max(4 << 20);
    let svc = ClassRegistryServer::new(svc).max_decoding_message_size(limit).max_encoding_message_size(limit);
    router.add_service(svc).serve_with_incoming_shutdown(paprl_core::server::incoming(listener), shutdown).await?;
    Ok(())
}

pub async fn main_with(args: RegistryArgs) -> anyhow::Result<()> {
    paprl_core::server::init_tracing();
    let (listener, local) = paprl_core::server::bind(&args.listen, args.port_file.as_deref()).await?;
    tracing::info!(listen = %local, store = %args.store, token = args.token.is_some(), "paprl-registry serving");
    run(listener, args, paprl_core::server::shutdown_signal()).await
}
