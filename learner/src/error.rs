//! Errors of the learner.

/// What a learner step or its setup can fail with.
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
}

/// Result with the learner [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;
