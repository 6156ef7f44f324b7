//! The registry process: flags and `run(listener, args, shutdown)`.

use std::future::Future;

use clap::Parser;
use paprl_core::server::ServerFlags;
use paprl_proto::v1::class_registry_server::ClassRegistryServer;
use tokio::net::TcpListener;

use crate::error::RegistryError;
use crate::service::RegistryService;
use crate::store::ModelStore;

/// PaPRL class registry: versioned class models.
///
/// Every flag is also read from a `PAPRL_…` variable.
#[derive(Parser, Debug, Clone)]
#[command(name = "paprl-registry", mut_arg("listen", |a| a.default_value(DEFAULT_LISTEN)))]
pub struct RegistryArgs {
    /// `--listen`, `--port-file` and `--seed` (the registry draws nothing at random; accepted
    /// like every server's).
    #[command(flatten)]
    pub server: ServerFlags,
    /// Where models are kept: a directory, `file:///…`, or an object-store URL (`s3://bucket/prefix`).
    #[arg(long, env = "PAPRL_STORE", default_value = "./registry-data")]
    pub store: String,
    /// An object-store setting `key=value`, repeatable (in `PAPRL_STORE_OPTIONS`: comma
    /// separated), e.g. `aws_endpoint=http://127.0.0.1:9000`, `aws_allow_http=true`. Wins over
    /// the `AWS_*` variables, which S3 stores also read. Prefer the variables for secret keys.
    #[arg(
        long = "store-option",
        value_name = "KEY=VALUE",
        env = "PAPRL_STORE_OPTIONS",
        value_delimiter = ',',
        hide_env_values = true
    )]
    pub store_options: Vec<crate::store::StoreOption>,
    /// When set, PutModel needs `authorization: Bearer <token>`; reads stay open.
    #[arg(long, env = "PAPRL_TOKEN", hide_env_values = true)]
    pub token: Option<paprl_core::server::Secret>,
    /// Largest model upload, bytes.
    #[arg(long, env = "PAPRL_MAX_UPLOAD_BYTES", default_value_t = 16 << 20)]
    pub max_upload_bytes: usize,
}

/// Where the registry listens unless told.
pub const DEFAULT_LISTEN: &str = "127.0.0.1:50052";

pub async fn run(
    listener: TcpListener,
    args: RegistryArgs,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<(), RegistryError> {
    let store = ModelStore::open(&args.store, &args.store_options)?;
    let token = args.token.as_ref().map(|t| t.expose().to_string());
    let svc = RegistryService::open(store, token, args.max_upload_bytes).await?;
    const SERVICE: &str = "paprl.v1.ClassRegistry";
    let (router, health) = paprl_core::server::router_with_tls(SERVICE, &args.server.tls)
        .await
        .map_err(|e| RegistryError::Internal(e.to_string()))?;
    // Let oversized uploads reach our own check (a precise RESOURCE_EXHAUSTED naming the flag).
    let limit = args.max_upload_bytes.saturating_mul(2).max(4 << 20);
    let svc = ClassRegistryServer::new(svc).max_decoding_message_size(limit).max_encoding_message_size(limit);
    paprl_core::server::serve(router.add_service(svc), listener, health, SERVICE, shutdown).await?;
    Ok(())
}

pub async fn main_with(args: RegistryArgs) -> Result<(), RegistryError> {
    let (listener, local) = args.server.start().await.map_err(|e| RegistryError::Internal(e.to_string()))?;
    tracing::info!(listen = %local, store = %args.store, token = args.token.is_some(), "paprl-registry serving");
    run(listener, args, paprl_core::server::shutdown_signal()).await
}
