//! Which genepi made a file: the crate version and the git commit it was built from (see the crate's
//! `build.rs`), written into run folders (`config.toml`, `summary.json`) and policy files.

use serde::{Deserialize, Serialize};

/// The workspace version, e.g. `0.1.0`.
pub const VERSION: &str = env!("CARGO_PKG_VERSION");

/// The git commit of the build (40 hex digits), or `unknown` when it was built outside a git checkout
/// without `GENEPI_GIT_COMMIT` set.
pub const GIT_COMMIT: &str = env!("GENEPI_GIT_COMMIT");

/// `0.1.0 (commit 16e59ad…)`: what `genepi --version` prints.
pub const DESCRIPTION: &str = concat!(env!("CARGO_PKG_VERSION"), " (commit ", env!("GENEPI_GIT_COMMIT"), ")");

/// The build, as files record it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct BuildInfo {
    /// [`VERSION`] of the build that wrote the file.
    pub genepi_version: String,
    /// [`GIT_COMMIT`] of that build.
    pub git_commit: String,
}

impl BuildInfo {
    /// This build.
    pub fn current() -> Self {
        Self { genepi_version: VERSION.to_owned(), git_commit: GIT_COMMIT.to_owned() }
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_commit_is_a_hash_or_says_unknown() {
        let c = super::GIT_COMMIT;
        assert!(c == "unknown" || (c.len() >= 7 && c.chars().all(|ch| ch.is_ascii_hexdigit())), "{c}");
        assert!(super::DESCRIPTION.starts_with(super::VERSION));
    }
}
