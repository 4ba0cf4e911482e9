//! Command-line flags for access control and TLS, shared by every role.
//!
//! A server takes one shared token (`--token`, every role) and/or a token per role (`--actor-token`,
//! `--evaluator-token`, `--learner-token`, `--operator-token`), from flags, the environment
//! (`GENEPI_TOKEN`, `GENEPI_ACTOR_TOKEN`, ...) or a TOML file (`--tokens-file`: `actor = "..."`, ...).
//! A client presents one token (`--token`, or `--token-file` holding it).

use anyhow::Result;
use genepi_proto::access::{ClientOptions, ServerOptions};
use genepi_run::access::Tokens;
use std::path::PathBuf;

/// How a server role accepts calls.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct ServerAccess {
    /// A token for every role, required for calls that write or control (Insert, Sample, Checkpoint,
    /// Parameters, ReportEpisodes, ...). Roles' own tokens (below) restrict each to its calls.
    #[arg(long, env = "GENEPI_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// The actors' token: Insert, Parameters, ReportEpisodes (episodes only).
    #[arg(long, env = "GENEPI_ACTOR_TOKEN", hide_env_values = true)]
    pub actor_token: Option<String>,
    /// The evaluator's token: Parameters, ReportEpisodes (evaluation rounds).
    #[arg(long, env = "GENEPI_EVALUATOR_TOKEN", hide_env_values = true)]
    pub evaluator_token: Option<String>,
    /// The learner's token: Sample, UpdatePriorities (a learner also presents it to replay).
    #[arg(long, env = "GENEPI_LEARNER_TOKEN", hide_env_values = true)]
    pub learner_token: Option<String>,
    /// The operator's token: every call, Checkpoint included.
    #[arg(long, env = "GENEPI_OPERATOR_TOKEN", hide_env_values = true)]
    pub operator_token: Option<String>,
    /// TOML file of tokens: `token`, `actor`, `evaluator`, `learner`, `operator` (flags win).
    #[arg(long, env = "GENEPI_TOKENS_FILE")]
    pub tokens_file: Option<PathBuf>,
    /// Require a token on every genepi call, Act and Describe included (health stays open).
    #[arg(long, env = "GENEPI_TOKEN_ALL")]
    pub token_all: bool,
    /// TLS of the server.
    #[command(flatten)]
    pub tls: ServerTls,
}

/// A server's TLS certificate and key.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct ServerTls {
    /// TLS certificate (PEM) to serve with.
    #[arg(long, env = "GENEPI_TLS_CERT", requires = "tls_key")]
    pub tls_cert: Option<PathBuf>,
    /// TLS private key (PEM).
    #[arg(long, env = "GENEPI_TLS_KEY", requires = "tls_cert")]
    pub tls_key: Option<PathBuf>,
}

/// How `genepi serve` accepts calls. It serves only `Policy` (`Act`, `Describe`), open to anyone
/// unless `--token-all`; so it takes one token, and only with `--token-all`.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct PolicyServerAccess {
    /// The token every `Act` and `Describe` call must present (with `--token-all`; health and
    /// reflection stay open).
    #[arg(long, env = "GENEPI_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// Require the token on every `Act` and `Describe` call.
    #[arg(long, env = "GENEPI_TOKEN_ALL")]
    pub token_all: bool,
    /// TLS of the server.
    #[command(flatten)]
    pub tls: ServerTls,
}

impl PolicyServerAccess {
    /// The server options; a token without `--token-all` protects nothing, which is said (a shell
    /// may export `GENEPI_TOKEN` for the other roles).
    pub fn options(&self) -> Result<ServerOptions> {
        if self.token.is_some() && !self.token_all {
            tracing::warn!(
                "--token (GENEPI_TOKEN) alone protects nothing here: `genepi serve` has only Act and Describe, \
                 open unless --token-all"
            );
        }
        let tokens = Tokens { token: self.token.clone(), ..Tokens::default() };
        Ok(tokens.server(self.token_all, self.tls.tls_cert.clone(), self.tls.tls_key.clone())?)
    }
}

impl ServerAccess {
    /// The server options: the flags' tokens over the tokens file's, every one checked.
    pub fn options(&self) -> Result<ServerOptions> {
        let flags = Tokens {
            token: self.token.clone(),
            actor: self.actor_token.clone(),
            evaluator: self.evaluator_token.clone(),
            learner: self.learner_token.clone(),
            operator: self.operator_token.clone(),
        };
        let file = self.tokens_file.as_deref().map(Tokens::read).transpose()?.unwrap_or_default();
        Ok(flags.or(file).server(self.token_all, self.tls.tls_cert.clone(), self.tls.tls_key.clone())?)
    }
}

/// How a client role calls its servers.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct ClientAccess {
    /// Bearer token presented on every call (its role's token, or the shared one).
    #[arg(long, env = "GENEPI_TOKEN", hide_env_values = true, conflicts_with = "token_file")]
    pub token: Option<String>,
    /// File holding the token (surrounding whitespace ignored).
    #[arg(long, env = "GENEPI_TOKEN_FILE")]
    pub token_file: Option<PathBuf>,
    /// CA certificate (PEM) that `https://` servers are verified with.
    #[arg(long, env = "GENEPI_TLS_CA")]
    pub tls_ca: Option<PathBuf>,
}

impl ClientAccess {
    /// The client options.
    pub fn options(&self) -> Result<ClientOptions> {
        Ok(genepi_run::access::client(self.token.as_deref(), self.token_file.as_deref(), self.tls_ca.clone())?)
    }
}
