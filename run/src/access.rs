//! How a role's tokens come together: the flags (or their environment variables) over a tokens file,
//! every token checked, and the one a client or a learner presents.

use crate::error::{Error, Result};
use genepi_proto::access::{ClientOptions, Role, ServerOptions, check_token};
use std::path::{Path, PathBuf};

/// A server's tokens: one for every role and each role's own; as a TOML file (`--tokens-file`), the
/// keys `token`, `actor`, `evaluator`, `learner`, `operator`.
#[derive(serde::Deserialize, Debug, Clone, Default, PartialEq, Eq)]
#[serde(deny_unknown_fields)]
pub struct Tokens {
    /// A token for every role.
    pub token: Option<String>,
    /// The actors' token.
    pub actor: Option<String>,
    /// The evaluator's token.
    pub evaluator: Option<String>,
    /// The learner's token.
    pub learner: Option<String>,
    /// The operator's token.
    pub operator: Option<String>,
}

impl Tokens {
    /// The tokens of the TOML file at `path`.
    pub fn read(path: &Path) -> Result<Tokens> {
        let flag = || format!("--tokens-file {}", path.display());
        let text = std::fs::read_to_string(path).map_err(|e| Error::Flag { flag: flag(), problem: e.to_string() })?;
        toml::from_str(&text).map_err(|e| Error::Flag {
            flag: flag(),
            problem: format!("expected token/actor/evaluator/learner/operator: {e}"),
        })
    }

    /// These tokens, and `other`'s where these have none.
    pub fn or(self, other: Tokens) -> Tokens {
        Tokens {
            token: self.token.or(other.token),
            actor: self.actor.or(other.actor),
            evaluator: self.evaluator.or(other.evaluator),
            learner: self.learner.or(other.learner),
            operator: self.operator.or(other.operator),
        }
    }

    /// The server options with these tokens, every one checked (empty, unsendable or shared between
    /// roles: an error naming the flag).
    pub fn server(self, token_all: bool, tls_cert: Option<PathBuf>, tls_key: Option<PathBuf>) -> Result<ServerOptions> {
        let role_tokens = [
            (Role::Actor, self.actor),
            (Role::Evaluator, self.evaluator),
            (Role::Learner, self.learner),
            (Role::Operator, self.operator),
        ]
        .into_iter()
        .filter_map(|(role, t)| Some((role, t?)))
        .collect();
        let opts = ServerOptions { token: self.token, role_tokens, token_all, tls_cert, tls_key };
        opts.tokens().map_err(Error::Access)?;
        Ok(opts)
    }
}

/// The token a learner presents to replay: its role's own, else the shared one.
pub fn learner_client_token(server: &ServerOptions) -> Option<String> {
    server.role_tokens.iter().find(|(r, _)| *r == Role::Learner).map(|(_, t)| t.clone()).or(server.token.clone())
}

/// A client's options: `token`, or the one `token_file` holds (whitespace around it ignored), checked.
pub fn client(token: Option<&str>, token_file: Option<&Path>, tls_ca: Option<PathBuf>) -> Result<ClientOptions> {
    let token = match (token, token_file) {
        (Some(t), _) => Some(t.to_owned()),
        (None, Some(p)) => Some(
            std::fs::read_to_string(p)
                .map_err(|e| Error::Flag { flag: format!("--token-file {}", p.display()), problem: e.to_string() })?
                .trim()
                .to_owned(),
        ),
        (None, None) => None,
    };
    if let Some(t) = &token {
        check_token("--token", t).map_err(Error::Access)?;
    }
    Ok(ClientOptions { token, tls_ca })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flags_win_over_the_file_and_a_learner_presents_its_own_token() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("tokens.toml");
        std::fs::write(&file, "token = \"shared-token\"\nlearner = \"learner-from-file\"\nactor = \"actor-token\"\n")
            .unwrap();
        let flags = Tokens { learner: Some("learner-from-flag".into()), ..Tokens::default() };
        let opts = flags.or(Tokens::read(&file).unwrap()).server(false, None, None).unwrap();
        assert_eq!(learner_client_token(&opts).as_deref(), Some("learner-from-flag"));
        assert_eq!(opts.token.as_deref(), Some("shared-token"));
        let shared_only =
            Tokens { token: Some("shared-token".into()), ..Tokens::default() }.server(false, None, None).unwrap();
        assert_eq!(learner_client_token(&shared_only).as_deref(), Some("shared-token"));
        std::fs::write(&file, "learners = \"x\"\n").unwrap();
        let e = Tokens::read(&file).unwrap_err().to_string();
        assert!(e.contains("--tokens-file") && e.contains("learners"), "{e}");
        let same = Tokens { actor: Some("one-token".into()), learner: Some("one-token".into()), ..Tokens::default() };
        assert!(same.server(false, None, None).is_err(), "one token for two roles is refused");
        let token_file = dir.path().join("token");
        std::fs::write(&token_file, "  client-token\n").unwrap();
        assert_eq!(client(None, Some(&token_file), None).unwrap().token.as_deref(), Some("client-token"));
        assert!(client(Some(""), None, None).is_err());
    }
}
