//! Errors of the acting side, one variant per kind of failure: what the caller can do about each
//! differs (fix a config value, fix a credential, look at a crashed thread).

/// What acting can fail with.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The road refused.
    #[error(transparent)]
    Sim(#[from] genepi_sim::Error),
    /// The policy failed.
    #[error(transparent)]
    Policy(#[from] genepi_policy::Error),
    /// A configuration value that cannot work.
    #[error("invalid actor config: {field}: {problem}")]
    Config {
        /// The field.
        field: String,
        /// What is wrong.
        problem: String,
    },
    /// A peer refused this client's credentials (no token, a wrong one, or one of another role):
    /// retrying cannot help.
    #[error("the {peer} refused this client's credentials: {message}")]
    Refused {
        /// Who refused (`learner`).
        peer: String,
        /// What it said.
        message: String,
    },
    /// A thread or task of this process failed: it could not start, its thread pool could not be built,
    /// it panicked, or it was cancelled.
    #[error("thread {name}: {problem}")]
    Thread {
        /// The thread or task (`actor-0`, `evaluator round`).
        name: String,
        /// What happened to it.
        problem: String,
    },
    /// A driver answered something that is not an action.
    #[error("driver {driver}: {problem}")]
    Driver {
        /// The driver's name.
        driver: String,
        /// What it answered.
        problem: String,
    },
}

impl Error {
    /// A failure of thread or task `name`.
    pub fn thread(name: impl Into<String>, problem: impl ToString) -> Self {
        Error::Thread { name: name.into(), problem: problem.to_string() }
    }
}

/// Result with the actor [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;
