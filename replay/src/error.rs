//! Errors of the replay tables and service.

use std::time::Duration;

/// What a table or the service refuses.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A configuration that cannot work, named by field.
    #[error("invalid replay config: {field}: {problem}")]
    Config {
        /// Dotted path of the field.
        field: String,
        /// What is wrong.
        problem: String,
    },
    /// A batch or request that is not acceptable, named by field; nothing of it was stored.
    #[error("{field}: {problem}")]
    InvalidArgument {
        /// The field at fault.
        field: String,
        /// What is wrong.
        problem: String,
    },
    /// No table of that name.
    #[error("no table named {0:?}")]
    UnknownTable(String),
    /// The rate limiter kept the call waiting past its timeout.
    #[error("{op} waited {waited:?} on the rate limiter of table {table:?} ({state}); {done} of {wanted} done")]
    Timeout {
        /// `insert` or `sample`.
        op: &'static str,
        /// The table.
        table: String,
        /// How long it waited.
        waited: Duration,
        /// Limiter state when it gave up.
        state: String,
        /// Items inserted or sampled before giving up.
        done: usize,
        /// Items asked for.
        wanted: usize,
    },
    /// No replay shard could be reached.
    #[error("replay unavailable: {0}")]
    Unavailable(String),
    /// The table was closed while the call waited.
    #[error("table {0:?} is closed")]
    Closed(String),
    /// A shard refused the client's credentials (no token, or a wrong one).
    #[error("replay refused the credentials: {0}")]
    Refused(String),
    /// A checkpoint whose content cannot be read (corrupt, truncated, another table's, another format),
    /// or a checkpoint asked of a shard without a checkpoint directory; a refused checkpoint loads
    /// nothing.
    #[error("checkpoint {path}: {problem}")]
    Checkpoint {
        /// The file.
        path: String,
        /// What is wrong.
        problem: String,
    },
    /// Reading or writing a file failed (a checkpoint: the disk, not its content).
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: std::path::PathBuf,
        /// What the file system said.
        source: std::io::Error,
    },
    /// A shard answered with a refusal that no other variant names (its gRPC code and message).
    #[error("{code:?}: {message}")]
    Rejected {
        /// The status code of the answer.
        code: tonic::Code,
        /// Its message.
        message: String,
    },
    /// The server's transport failed (binding, accepting, serving connections).
    #[error("replay transport: {0}")]
    Transport(String),
    /// A failure inside the shard that no input caused (a task that panicked or was cancelled).
    #[error("replay internal error: {0}")]
    Internal(String),
}

impl Error {
    /// A refusal of input field `field`.
    pub fn invalid(field: impl Into<String>, problem: impl Into<String>) -> Self {
        Error::InvalidArgument { field: field.into(), problem: problem.into() }
    }

    /// A refusal of config field `field`.
    pub fn config(field: impl Into<String>, problem: impl Into<String>) -> Self {
        Error::Config { field: field.into(), problem: problem.into() }
    }
}

impl From<genepi_proto::WireError> for Error {
    fn from(e: genepi_proto::WireError) -> Self {
        Error::InvalidArgument { field: e.field, problem: e.problem }
    }
}

impl From<Error> for tonic::Status {
    fn from(e: Error) -> Self {
        use tonic::Status;
        let msg = e.to_string();
        match e {
            Error::InvalidArgument { .. } | Error::Config { .. } => Status::invalid_argument(msg),
            Error::UnknownTable(_) => Status::not_found(msg),
            Error::Timeout { .. } => Status::deadline_exceeded(msg),
            Error::Closed(_) | Error::Unavailable(_) => Status::unavailable(msg),
            Error::Checkpoint { .. } | Error::Io { .. } | Error::Internal(_) => Status::internal(msg),
            Error::Refused(_) => Status::unauthenticated(msg),
            Error::Rejected { code, .. } => Status::new(code, msg),
            Error::Transport(_) => Status::unavailable(msg),
        }
    }
}

/// Result with the replay [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;
