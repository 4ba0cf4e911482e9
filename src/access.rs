//! Command-line flags for access control and TLS, shared by every role.

use genepi_proto::access::{ClientOptions, ServerOptions};
use std::path::PathBuf;

/// How a server role accepts calls.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct ServerAccess {
    /// Bearer token required for calls that write or control (Insert, Sample, Checkpoint,
    /// Parameters, ReportEpisodes, ...).
    #[arg(long, env = "GENEPI_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// Require the token on every genepi call, Act and Describe included (health stays open).
    #[arg(long, env = "GENEPI_TOKEN_ALL")]
    pub token_all: bool,
    /// TLS certificate (PEM) to serve with.
    #[arg(long, env = "GENEPI_TLS_CERT", requires = "tls_key")]
    pub tls_cert: Option<PathBuf>,
    /// TLS private key (PEM).
    #[arg(long, env = "GENEPI_TLS_KEY", requires = "tls_cert")]
    pub tls_key: Option<PathBuf>,
}

impl ServerAccess {
    /// The server options.
    pub fn options(&self) -> ServerOptions {
        ServerOptions {
            token: self.token.clone(),
            token_all: self.token_all,
            tls_cert: self.tls_cert.clone(),
            tls_key: self.tls_key.clone(),
        }
    }
}

/// How a client role calls its servers.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct ClientAccess {
    /// Bearer token presented on every call.
    #[arg(long, env = "GENEPI_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// CA certificate (PEM) that `https://` servers are verified with.
    #[arg(long, env = "GENEPI_TLS_CA")]
    pub tls_ca: Option<PathBuf>,
}

impl ClientAccess {
    /// The client options.
    pub fn options(&self) -> ClientOptions {
        ClientOptions { token: self.token.clone(), tls_ca: self.tls_ca.clone() }
    }
}
