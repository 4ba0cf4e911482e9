//! Which genepi made a file: the crate version and the git commit it was built from, written into run
//! folders (`config.toml`, `summary.json`), policy files and ONNX exports.
//!
//! The commit is set once per process by the `genepi` binary ([`set_commit`], from the root package's
//! `build.rs`), not compiled into this crate: a commit then rebuilds only the binary, not this crate and
//! everything above it. A program that does not set it (a test, a library user) records `unknown`.

use serde::{Deserialize, Serialize};
use std::sync::OnceLock;

/// The workspace version, e.g. `0.1.0`.
pub const VERSION: &str = env!("CARGO_PKG_VERSION");

/// What [`commit`] says when no commit was set.
pub const UNKNOWN: &str = "unknown";

static COMMIT: OnceLock<&'static str> = OnceLock::new();
static DESCRIPTION: OnceLock<String> = OnceLock::new();

/// Records this process's git commit (40 hex digits, or [`UNKNOWN`]); the first call wins. Returns
/// false when a different commit was already set.
pub fn set_commit(commit: &'static str) -> bool {
    let commit = if commit.trim().is_empty() { UNKNOWN } else { commit.trim() };
    *COMMIT.get_or_init(|| commit) == commit
}

/// The git commit of the running program, or [`UNKNOWN`] when it did not say.
pub fn commit() -> &'static str {
    COMMIT.get().copied().unwrap_or(UNKNOWN)
}

/// `0.1.0 (commit 16e59ad…)` for a commit.
pub fn describe(commit: &str) -> String {
    format!("{VERSION} (commit {commit})")
}

/// [`describe`] of this process's [`commit`]: what `genepi --version` prints. Fixed at its first call.
pub fn description() -> &'static str {
    DESCRIPTION.get_or_init(|| describe(commit()))
}

/// The build, as files record it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct BuildInfo {
    /// [`VERSION`] of the build that wrote the file.
    pub genepi_version: String,
    /// [`commit`] of that build.
    pub git_commit: String,
}

impl BuildInfo {
    /// This build.
    pub fn current() -> Self {
        Self { genepi_version: VERSION.to_owned(), git_commit: commit().to_owned() }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_first_commit_set_wins_and_the_description_names_it() {
        assert!(set_commit("0123abc"));
        assert!(set_commit(" 0123abc "));
        assert!(!set_commit("fedcba9"));
        assert_eq!(commit(), "0123abc");
        assert_eq!(description(), format!("{VERSION} (commit 0123abc)"));
        assert_eq!(BuildInfo::current().git_commit, "0123abc");
    }
}
