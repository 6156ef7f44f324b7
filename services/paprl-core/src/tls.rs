//! TLS for every PaPRL process (rustls through tonic): the flags, the server side (present a
//! certificate; with `--tls-require-client-cert`, accept only clients whose certificate chains to
//! `--tls-ca`), and the client side (verify the server against `--tls-ca`, and present this
//! process's certificate so that servers requiring one admit it). One identity per process serves
//! both ways, which is what a world of peers (the env dials agents, agents dial the env) needs.

use std::path::{Path, PathBuf};

use tonic::transport::{Certificate, ClientTlsConfig, Endpoint, Identity, ServerTlsConfig};

use crate::error::CoreError;

/// The TLS flags every PaPRL process takes (flattened into each one's clap struct).
#[derive(clap::Args, Debug, Clone, Default, PartialEq)]
pub struct TlsFlags {
    /// This process's certificate chain (PEM). Its servers serve TLS with it; its clients
    /// present it to servers that require client certificates.
    #[arg(long, env = "PAPRL_TLS_CERT", requires = "tls_key", value_name = "PEM")]
    pub tls_cert: Option<PathBuf>,
    /// The private key of --tls-cert (PEM).
    #[arg(long, env = "PAPRL_TLS_KEY", requires = "tls_cert", value_name = "PEM")]
    pub tls_key: Option<PathBuf>,
    /// The CA (PEM) that servers this process dials must chain to; with it, this process dials
    /// over TLS (`https://`).
    #[arg(long, env = "PAPRL_TLS_CA", value_name = "PEM")]
    pub tls_ca: Option<PathBuf>,
    /// Mutual TLS: serve only clients presenting a certificate that chains to --tls-ca.
    #[arg(long, env = "PAPRL_TLS_REQUIRE_CLIENT_CERT", requires_all = ["tls_cert", "tls_ca"])]
    pub tls_require_client_cert: bool,
}

fn read(flag: &str, path: &Path) -> Result<Vec<u8>, CoreError> {
    std::fs::read(path).map_err(|e| CoreError::Tls(format!("{flag} {}: {e}", path.display())))
}

impl TlsFlags {
    fn identity(&self) -> Result<Option<Identity>, CoreError> {
        match (&self.tls_cert, &self.tls_key) {
            (Some(c), Some(k)) => Ok(Some(Identity::from_pem(read("--tls-cert", c)?, read("--tls-key", k)?))),
            _ => Ok(None),
        }
    }

    /// What this process's servers serve with (`None`: plaintext).
    pub fn server_config(&self) -> Result<Option<ServerTlsConfig>, CoreError> {
        let Some(identity) = self.identity()? else { return Ok(None) };
        let mut cfg = ServerTlsConfig::new().identity(identity);
        if self.tls_require_client_cert
            && let Some(ca) = &self.tls_ca
        {
            cfg = cfg.client_ca_root(Certificate::from_pem(read("--tls-ca", ca)?));
        }
        Ok(Some(cfg))
    }

    /// What this process's clients dial with (`None`: plaintext).
    pub fn client_config(&self) -> Result<Option<ClientTlsConfig>, CoreError> {
        let Some(ca) = &self.tls_ca else { return Ok(None) };
        let mut cfg = ClientTlsConfig::new().ca_certificate(Certificate::from_pem(read("--tls-ca", ca)?));
        if let Some(identity) = self.identity()? {
            cfg = cfg.identity(identity);
        }
        Ok(Some(cfg))
    }

    /// What this process dials with, its files read once (a process that dials often, like the
    /// environment at every Join, keeps one).
    pub fn dialer(&self) -> Result<Dialer, CoreError> {
        Ok(Dialer { tls: self.client_config()? })
    }

    /// An endpoint for `addr`; see [`Dialer::endpoint`]. Reads the files each time.
    pub fn endpoint(&self, addr: &str) -> Result<Endpoint, CoreError> {
        self.dialer()?.endpoint(addr)
    }
}

/// A process's client side of TLS, ready to dial (plaintext when it has no CA).
#[derive(Clone, Debug, Default)]
pub struct Dialer {
    tls: Option<ClientTlsConfig>,
}

impl Dialer {
    /// A dialer with this client configuration (`None`: plaintext).
    pub fn new(tls: Option<ClientTlsConfig>) -> Dialer {
        Dialer { tls }
    }

    /// An endpoint for `addr` (`host:port` or a URI): `https://` and verified against --tls-ca
    /// when this process dials TLS, `http://` otherwise.
    pub fn endpoint(&self, addr: &str) -> Result<Endpoint, CoreError> {
        let uri = match (self.tls.is_some(), addr.split_once("://")) {
            (true, None) => format!("https://{addr}"),
            (true, Some(("http", rest))) => format!("https://{rest}"),
            _ => to_uri(addr),
        };
        let ep = Endpoint::from_shared(uri)
            .map_err(|e| CoreError::Address(format!("{addr:?} is not a valid address ({e}); expected host:port")))?;
        match &self.tls {
            Some(cfg) => ep.tls_config(cfg.clone()).map_err(|e| CoreError::Tls(format!("TLS for {addr}: {e}"))),
            None => Ok(ep),
        }
    }
}

/// Normalises an agent address to a URI tonic can dial (`host:port` → `http://host:port`).
pub fn to_uri(endpoint: &str) -> String {
    if endpoint.starts_with("http://") || endpoint.starts_with("https://") {
        endpoint.to_string()
    } else {
        format!("http://{endpoint}")
    }
}
