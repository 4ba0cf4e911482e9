//! Errors of judging policies, one variant per kind of failure.

/// What evaluating or testing a driver can fail with.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// Driving failed: a driver's call, a rollout, the learner's parameter stream, a thread.
    #[error(transparent)]
    Acting(#[from] genepi_actor::Error),
    /// The road refused.
    #[error(transparent)]
    Sim(#[from] genepi_sim::Error),
    /// The policy failed.
    #[error(transparent)]
    Policy(#[from] genepi_policy::Error),
    /// A configuration value that cannot judge.
    #[error("invalid evaluation config: {field}: {problem}")]
    Config {
        /// The field.
        field: String,
        /// What is wrong.
        problem: String,
    },
    /// The evaluator's thread failed: it could not start, it panicked, or it ended without an answer.
    #[error("thread {name}: {problem}")]
    Thread {
        /// The thread or its work (`evaluator round`).
        name: String,
        /// What happened to it.
        problem: String,
    },
}

impl Error {
    /// A failure of thread or work `name`.
    pub fn thread(name: impl Into<String>, problem: impl ToString) -> Self {
        Error::Thread { name: name.into(), problem: problem.to_string() }
    }
}

/// Result with the judging [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;
