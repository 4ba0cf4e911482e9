//! Errors of the learner, by kind of failure.

use std::path::PathBuf;

/// What a learner step, its setup or its role can fail with.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The networks failed.
    #[error(transparent)]
    Policy(#[from] genepi_policy::Error),
    /// A tensor operation failed.
    #[error("tensor: {0}")]
    Candle(#[from] candle_core::Error),
    /// A configuration value that cannot work.
    #[error("invalid learner config: {field}: {problem}")]
    Config {
        /// The field.
        field: String,
        /// What is wrong.
        problem: String,
    },
    /// A batch that does not fit the networks.
    #[error("batch: {0}")]
    Batch(String),
    /// A file of the run folder or a checkpoint could not be read or written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// What the system said.
        #[source]
        source: std::io::Error,
    },
    /// A learner checkpoint that cannot be used (not one, damaged, or of another run's shape).
    #[error("learner checkpoint {}: {problem}", path.display())]
    Checkpoint {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        problem: String,
    },
    /// A saved policy that cannot drive: not a policy file, damaged, or for other networks or another
    /// observation layout than asked.
    #[error("{}: {problem}", path.display())]
    PolicyFile {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        problem: String,
    },
    /// The services could not be set up or served (TLS material, listener, reflection).
    #[error("learner server: {0}")]
    Server(String),
    /// A thread of the learner could not start, panicked or could not be joined: a bug or an
    /// exhausted machine, not bad input.
    #[error("learner internal failure: {what}: {problem}")]
    Internal {
        /// Which part (`learner thread`, `thread pool`).
        what: &'static str,
        /// What happened.
        problem: String,
    },
}

impl Error {
    /// An I/O failure on `path`.
    pub fn io(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> Self {
        let path = path.into();
        move |source| Error::Io { path, source }
    }

    /// An internal failure of `what`.
    pub fn internal(what: &'static str, problem: impl std::fmt::Display) -> Self {
        Error::Internal { what, problem: problem.to_string() }
    }
}

/// Result with the learner [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;
