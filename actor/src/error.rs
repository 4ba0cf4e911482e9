//! Errors of the acting side.

/// What acting or evaluating can fail with.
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
}

/// Result with the actor [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;
