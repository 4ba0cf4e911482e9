//! Command-line flags for access control and TLS, shared by every role.
//!
//! A server takes one shared token (`--token`, every role) and/or a token per role (`--actor-token`,
//! `--evaluator-token`, `--learner-token`, `--operator-token`), from flags, the environment
//! (`GENEPI_TOKEN`, `GENEPI_ACTOR_TOKEN`, ...) or a TOML file (`--tokens-file`: `actor = "..."`, ...).
//! A client presents one token (`--token`, or `--token-file` holding it).

use anyhow::{Context, Result, anyhow};
use genepi_proto::access::{ClientOptions, Role, ServerOptions};
use std::path::{Path, PathBuf};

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
        let opts = ServerOptions {
            token: self.token.clone(),
            token_all: self.token_all,
            tls_cert: self.tls.tls_cert.clone(),
            tls_key: self.tls.tls_key.clone(),
            ..Default::default()
        };
        opts.tokens().map_err(|e| anyhow!(e))?;
        Ok(opts)
    }
}

/// A `--tokens-file`.
#[derive(serde::Deserialize, Debug, Default)]
#[serde(deny_unknown_fields)]
struct TokensFile {
    token: Option<String>,
    actor: Option<String>,
    evaluator: Option<String>,
    learner: Option<String>,
    operator: Option<String>,
}

fn read_tokens_file(path: &Path) -> Result<TokensFile> {
    let text = std::fs::read_to_string(path).with_context(|| format!("--tokens-file {}", path.display()))?;
    toml::from_str(&text)
        .with_context(|| format!("--tokens-file {}: expected token/actor/evaluator/learner/operator", path.display()))
}

impl ServerAccess {
    /// The server options, every token checked (empty, unsendable or shared between roles: an error
    /// naming the flag).
    pub fn options(&self) -> Result<ServerOptions> {
        let file = match &self.tokens_file {
            Some(p) => read_tokens_file(p)?,
            None => TokensFile::default(),
        };
        let pick = |flag: &Option<String>, f: Option<String>| flag.clone().or(f);
        let mut role_tokens = Vec::new();
        for (role, t) in [
            (Role::Actor, pick(&self.actor_token, file.actor)),
            (Role::Evaluator, pick(&self.evaluator_token, file.evaluator)),
            (Role::Learner, pick(&self.learner_token, file.learner)),
            (Role::Operator, pick(&self.operator_token, file.operator)),
        ] {
            if let Some(t) = t {
                role_tokens.push((role, t));
            }
        }
        let opts = ServerOptions {
            token: pick(&self.token, file.token),
            role_tokens,
            token_all: self.token_all,
            tls_cert: self.tls.tls_cert.clone(),
            tls_key: self.tls.tls_key.clone(),
        };
        opts.tokens().map_err(|e| anyhow!(e))?;
        Ok(opts)
    }

    /// The token this process presents to replay as the learner: its role token, else the shared one.
    pub fn learner_client_token(&self) -> Result<Option<String>> {
        let o = self.options()?;
        Ok(o.role_tokens.iter().find(|(r, _)| *r == Role::Learner).map(|(_, t)| t.clone()).or(o.token))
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
        let token = match (&self.token, &self.token_file) {
            (Some(t), _) => Some(t.clone()),
            (None, Some(p)) => Some(
                std::fs::read_to_string(p).with_context(|| format!("--token-file {}", p.display()))?.trim().to_owned(),
            ),
            (None, None) => None,
        };
        if let Some(t) = &token {
            genepi_proto::access::check_token("--token", t).map_err(|e| anyhow!(e))?;
        }
        Ok(ClientOptions { token, tls_ca: self.tls_ca.clone() })
    }
}
