//! Plumbing every PaPRL server shares: the flags every server takes ([`ServerFlags`]), binding
//! the listen address (port 0 logs and optionally writes the bound port), the standard health
//! and reflection services, serving until shutdown with health NOT_SERVING while draining, the
//! shutdown signal, and tracing set-up for the binaries.

use crate::error::CoreError;
use std::future::Future;
use std::io::IsTerminal;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use tokio::net::TcpListener;
use tonic::transport::server::TcpIncoming;

/// The flags every server binary takes, flattened into each one's clap struct. Each binary sets
/// its own default listen address with `mut_arg("listen", …)`.
#[derive(clap::Args, Debug, Clone, PartialEq)]
pub struct ServerFlags {
    /// Address to listen on (HOST:PORT); port 0 picks a free port, and the bound address is logged.
    #[arg(long, env = "PAPRL_LISTEN")]
    pub listen: Option<String>,
    /// Write the bound host:port to this file once listening (atomically).
    #[arg(long, env = "PAPRL_PORT_FILE")]
    pub port_file: Option<PathBuf>,
    /// The one seed of the process: every random draw derives from it.
    #[arg(long, env = "PAPRL_SEED", default_value_t = 0)]
    pub seed: u64,
    /// `--tls-cert`, `--tls-key`, `--tls-ca`, `--tls-require-client-cert`.
    #[command(flatten)]
    pub tls: crate::tls::TlsFlags,
}

impl ServerFlags {
    /// Flags for a server started in code (tests, in-process harnesses): port 0 on loopback.
    pub fn ephemeral(seed: u64) -> Self {
        ServerFlags { listen: Some("127.0.0.1:0".into()), port_file: None, seed, tls: Default::default() }
    }

    /// The listen address (each binary's clap default fills it; loopback port 0 otherwise).
    pub fn listen(&self) -> &str {
        self.listen.as_deref().unwrap_or("127.0.0.1:0")
    }

    /// Binds the listen address and writes the port file; the error names the address.
    pub async fn bind(&self) -> std::io::Result<(TcpListener, SocketAddr)> {
        bind(self.listen(), self.port_file.as_deref())
            .await
            .map_err(|e| std::io::Error::new(e.kind(), format!("listening on {}: {e}", self.listen())))
    }

    /// What every server process does first: tracing, then [`bind`](Self::bind).
    pub async fn start(&self) -> std::io::Result<(TcpListener, SocketAddr)> {
        init_tracing();
        self.bind().await
    }
}

/// A secret flag value (a bearer token): its `Debug` and `Display` never show it, so logging a
/// resolved configuration cannot leak it. [`Secret::expose`] is the one way to read it.
#[derive(Clone, PartialEq, Eq)]
pub struct Secret(String);

impl Secret {
    pub fn expose(&self) -> &str {
        &self.0
    }
}

impl std::fmt::Debug for Secret {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("<redacted>")
    }
}

impl std::fmt::Display for Secret {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("<redacted>")
    }
}

impl std::str::FromStr for Secret {
    type Err = std::convert::Infallible;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Ok(Secret(s.to_string()))
    }
}

/// `path` with `suffix` appended to its file name (`runs/a.1` + `.png` → `runs/a.1.png`), where
/// `Path::with_extension` would replace what follows the last dot (`runs/a.png`).
pub fn with_suffix(path: &Path, suffix: &str) -> PathBuf {
    let mut s = path.as_os_str().to_owned();
    s.push(suffix);
    s.into()
}

/// Binds `addr` and, if `port_file` is given, writes the bound `host:port` there atomically
/// (write to a temp file, then rename) so that a reader never sees a partial address.
pub async fn bind(addr: &str, port_file: Option<&Path>) -> std::io::Result<(TcpListener, SocketAddr)> {
    let listener = TcpListener::bind(addr).await?;
    let local = listener.local_addr()?;
    if let Some(path) = port_file {
        let tmp = with_suffix(path, ".tmp");
        std::fs::write(&tmp, local.to_string())?;
        std::fs::rename(&tmp, path)?;
    }
    Ok((listener, local))
}

/// The response stream of a server-streaming RPC.
pub type BoxStream<T> = std::pin::Pin<Box<dyn tokio_stream::Stream<Item = Result<T, tonic::Status>> + Send + 'static>>;

/// The incoming stream tonic serves from, every accepted connection with `TCP_NODELAY` set.
///
/// tonic applies `Server::tcp_nodelay` only to listeners it binds itself and ignores it for a
/// listener handed to `serve_with_incoming` (ours: bound first, for port 0 and the port file).
/// Without it Nagle's algorithm may hold a small segment while an earlier one is unacknowledged:
/// a unary reply goes out in one write (so it cost those nothing measurable), but a streamed
/// reply, or one hyper writes in pieces, would wait on the peer's ACK.
pub fn incoming(listener: TcpListener) -> TcpIncoming {
    TcpIncoming::from(listener).with_nodelay(Some(true))
}

/// The router every PaPRL server serves: tonic's, with [`oversize_is_resource_exhausted`] on
/// every response.
pub type Router = tonic::transport::server::Router<
    tower::layer::util::Stack<
        tower::util::MapResponseLayer<fn(HttpResponse) -> HttpResponse>,
        tower::layer::util::Identity,
    >,
>;
type HttpResponse = http::Response<tonic::body::Body>;

/// tonic refuses a request message past a service's `max_decoding_message_size` with
/// OUT_OF_RANGE; gRPC's own servers (and the spec's status-code table) say RESOURCE_EXHAUSTED,
/// which is what clients retry on differently and what our docs promise. This rewrites that one
/// refusal's code (a trailers-only answer, so its status is in the headers) and names the flag.
pub fn oversize_is_resource_exhausted(mut resp: HttpResponse) -> HttpResponse {
    let h = resp.headers_mut();
    let message = h.get("grpc-message").and_then(|m| m.to_str().ok()).unwrap_or_default();
    if h.get("grpc-status").is_some_and(|v| v == "11") && message.contains("decoded%20message%20length%20too%20large") {
        let rewritten = format!("{message}%20(the%20server's%20--max-message-bytes)");
        if let Ok(v) = http::HeaderValue::from_str(&rewritten) {
            h.insert("grpc-message", v);
        }
        h.insert("grpc-status", http::HeaderValue::from_static("8"));
    }
    resp
}

/// A tonic router that already serves health (SERVING for `service_name` and for the whole
/// server) and reflection v1 + v1alpha over every `paprl.v1` and `grpc.health.v1` type, so that
/// grpcurl, grpc_health_probe and Python's grpcio-reflection work unchanged. Add the
/// service itself with `.add_service(..)`.
pub async fn router_with_standard_services(service_name: &str) -> (Router, tonic_health::server::HealthReporter) {
    match router_with_tls(service_name, &crate::tls::TlsFlags::default()).await {
        Ok(r) => r,
        // Without TLS flags there is nothing that can fail.
        Err(e) => unreachable!("plaintext router: {e}"),
    }
}

/// [`router_with_standard_services`] serving TLS as `tls` says (plaintext without a certificate).
/// Fails when a certificate, key or CA file cannot be read or used; the message names the flag.
pub async fn router_with_tls(
    service_name: &str,
    tls: &crate::tls::TlsFlags,
) -> Result<(Router, tonic_health::server::HealthReporter), CoreError> {
    let (reporter, health) = tonic_health::server::health_reporter();
    reporter.set_service_status(service_name, tonic_health::ServingStatus::Serving).await;
    reporter.set_service_status("", tonic_health::ServingStatus::Serving).await;
    // The descriptor sets are compiled into the binary; failing to parse them is a build
    // defect, never something a request can cause.
    let reflection_v1 = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(paprl_proto::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .build_v1()
        .expect("embedded descriptor set is valid");
    let reflection_v1alpha = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(paprl_proto::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .build_v1alpha()
        .expect("embedded descriptor set is valid");
    let oversize: fn(HttpResponse) -> HttpResponse = oversize_is_resource_exhausted;
    let mut builder = tonic::transport::Server::builder();
    if let Some(cfg) = tls.server_config()? {
        builder = builder
            .tls_config(cfg)
            .map_err(|e| CoreError::Tls(format!("TLS (--tls-cert, --tls-key, --tls-ca): {e}")))?;
    }
    let router = builder
        .layer(tower::util::MapResponseLayer::new(oversize))
        .add_service(health)
        .add_service(reflection_v1)
        .add_service(reflection_v1alpha);
    Ok((router, reporter))
}

/// Serves `router` on `listener` until `shutdown` resolves. Health turns NOT_SERVING (for
/// `service_name` and the whole server) as soon as the drain starts, so a load balancer or probe
/// stops sending new work while in-flight calls finish.
pub async fn serve(
    router: Router,
    listener: TcpListener,
    health: tonic_health::server::HealthReporter,
    service_name: &'static str,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<(), tonic::transport::Error> {
    let signal = async move {
        shutdown.await;
        health.set_service_status(service_name, tonic_health::ServingStatus::NotServing).await;
        health.set_service_status("", tonic_health::ServingStatus::NotServing).await;
        tracing::info!(service = service_name, "draining: health is NOT_SERVING");
    };
    router.serve_with_incoming_shutdown(incoming(listener), signal).await
}

/// Resolves on SIGTERM or ctrl-c.
pub async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => tracing::info!("ctrl-c received, shutting down"),
        _ = term => tracing::info!("SIGTERM received, shutting down"),
    }
}

/// Tracing for binaries: `RUST_LOG` filter (default `info`), logs to stderr, with colours only
/// when stderr is a terminal (log files and container logs stay plain text).
pub fn init_tracing() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .try_init();
}

/// An address a server will dial, checked: `host:port`, or `http://host:port` /
/// `https://host:port` (one trailing `/` allowed), the port in 1..=65535, the host a DNS name or
/// an IP address (IPv6 in brackets).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct DialAddr {
    pub https: bool,
    pub host: String,
    pub port: u16,
}

pub use crate::text::{ECHO_MAX, echo};

impl DialAddr {
    pub fn parse(s: &str) -> Result<DialAddr, CoreError> {
        let (https, rest) = match s.split_once("://") {
            Some(("http", rest)) => (false, rest),
            Some(("https", rest)) => (true, rest),
            Some((scheme, _)) => {
                return Err(CoreError::Address(format!(
                    "scheme {} is not supported; expected host:port, http://host:port or https://host:port",
                    echo(scheme)
                )));
            }
            None => (false, s),
        };
        let rest = rest.strip_suffix('/').unwrap_or(rest);
        if rest.contains(['/', '?', '#', '@', ' ']) {
            return Err(CoreError::Address("expected host:port with no path, query or user".into()));
        }
        let Some((host, port)) = rest.rsplit_once(':') else {
            return Err(CoreError::Address("has no port; expected host:port".into()));
        };
        let port = match port.parse::<u16>() {
            Ok(p) if p > 0 => p,
            _ => return Err(CoreError::Address(format!("port {} is not in 1..=65535", echo(port)))),
        };
        let host_ok = if let Some(inner) = host.strip_prefix('[').and_then(|h| h.strip_suffix(']')) {
            inner.parse::<std::net::Ipv6Addr>().is_ok()
        } else {
            !host.is_empty()
                && host.len() <= 253
                && host.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'.' || b == b'-' || b == b'_')
        };
        if !host_ok {
            return Err(CoreError::Address(format!("host {} is not a DNS name or an IP address", echo(host))));
        }
        Ok(DialAddr { https, host: host.to_string(), port })
    }

    /// The URI tonic dials.
    pub fn uri(&self) -> String {
        format!("{}://{}:{}", if self.https { "https" } else { "http" }, self.host, self.port)
    }

    /// Whether this names `own` (a server's bound address): the same port on a loopback, an
    /// unspecified or that very IP, or on `localhost`.
    pub fn is_own(&self, own: SocketAddr) -> bool {
        if self.port != own.port() {
            return false;
        }
        let host = self.host.trim_start_matches('[').trim_end_matches(']');
        match host.parse::<std::net::IpAddr>() {
            Ok(ip) => ip == own.ip() || ip.is_loopback() || ip.is_unspecified(),
            Err(_) => host.eq_ignore_ascii_case("localhost"),
        }
    }
}

/// Asks `channel`'s gRPC health service whether `service` is SERVING, within `deadline`.
pub async fn check_health(
    channel: tonic::transport::Channel,
    service: &str,
    deadline: std::time::Duration,
) -> Result<(), CoreError> {
    use tonic_health::pb::health_check_response::ServingStatus;
    let mut client = tonic_health::pb::health_client::HealthClient::new(channel);
    let req = tonic::Request::new(tonic_health::pb::HealthCheckRequest { service: service.to_string() });
    let late = || CoreError::Health(format!("did not answer the health check within {} ms", deadline.as_millis()));
    match tokio::time::timeout(deadline, client.check(req)).await {
        Err(_) => Err(late()),
        Ok(Err(s)) if matches!(s.code(), tonic::Code::DeadlineExceeded | tonic::Code::Cancelled) => Err(late()),
        Ok(Err(s)) => {
            Err(CoreError::Health(format!("health check for {service} failed: {}: {}", s.code(), echo(s.message()))))
        }
        Ok(Ok(r)) => match r.into_inner().status() {
            ServingStatus::Serving => Ok(()),
            other => Err(CoreError::Health(format!("{service} is {}", other.as_str_name()))),
        },
    }
}

pub use crate::tls::to_uri;

/// Keeps candle's matrix products on one thread (it reads `RAYON_NUM_THREADS` on every call):
/// the nets are small, so threads only add overhead, and one thread keeps timings honest.
/// Call first thing in `main`, before any other thread exists; an explicit setting wins.
pub fn single_threaded_math() {
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        // SAFETY: called at the start of main, before the runtime or any other thread starts,
        // so nothing can read the environment concurrently.
        unsafe { std::env::set_var("RAYON_NUM_THREADS", "1") };
    }
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use tokio_stream::StreamExt;

    use super::*;

    /// The connection tonic serves must not wait on Nagle: a listener we bound ourselves gets
    /// none of `Server::tcp_nodelay`, so `incoming` sets it on every accepted socket.
    #[tokio::test]
    async fn every_accepted_connection_has_nodelay_set() {
        let (listener, addr) = bind("127.0.0.1:0", None).await.expect("bind loopback");
        let mut incoming = incoming(listener);
        // Two connections: the option is set on each accepted socket, not only the first.
        for _ in 0..2 {
            let client = tokio::net::TcpStream::connect(addr).await.expect("connect");
            let accepted = tokio::time::timeout(Duration::from_secs(10), incoming.next())
                .await
                .expect("a connection accepted within 10 s")
                .expect("the listener stream goes on")
                .expect("accept succeeds");
            assert!(accepted.nodelay().expect("read TCP_NODELAY"), "accepted socket without TCP_NODELAY");
            drop(client);
        }
    }
}
