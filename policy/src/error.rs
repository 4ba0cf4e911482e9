//! Errors of the policy crate.

/// What building, running or loading a network can fail with.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A tensor operation failed.
    #[error("tensor: {0}")]
    Candle(#[from] candle_core::Error),
    /// A configuration value that cannot build a network.
    #[error("invalid network config: {field}: {problem}")]
    Config {
        /// The field.
        field: String,
        /// What is wrong.
        problem: String,
    },
    /// Weights that do not fit the expected networks.
    #[error("weights do not match the network: {0}")]
    Mismatch(String),
    /// Weights that cannot be read.
    #[error("weights: {0}")]
    Weights(String),
    /// A policy that cannot drive the road asked of it (other observation or action sizes, another
    /// observation layout than a server promises).
    #[error("cannot drive this road: {0}")]
    NotServable(String),
    /// An input of the wrong shape or value.
    #[error("{0}")]
    Input(String),
}

impl From<safetensors::SafeTensorError> for Error {
    fn from(e: safetensors::SafeTensorError) -> Self {
        Error::Weights(e.to_string())
    }
}

/// Result with the policy [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;
