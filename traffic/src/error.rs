//! Errors of the traffic measurements.

/// What a measurement can fail with.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The lane or road refused its config.
    #[error(transparent)]
    Sim(#[from] genepi_sim::Error),
    /// The driver failed (the policy, or a rollout of the road).
    #[error(transparent)]
    Driver(#[from] genepi_actor::Error),
    /// A file of measurements that cannot be read (another model's, for comparison).
    #[error("{}: {problem}", path.display())]
    File {
        /// The file.
        path: std::path::PathBuf,
        /// What is wrong with it.
        problem: String,
    },
    /// A measurement setting that cannot work.
    #[error("invalid traffic config: {field}: {problem}")]
    Config {
        /// Dotted path of the field, e.g. `diagram.densities_per_km`.
        field: String,
        /// What is wrong with it.
        problem: String,
    },
}

impl Error {
    /// A refusal of setting `field`.
    pub fn config(field: impl Into<String>, problem: impl Into<String>) -> Self {
        Error::Config { field: field.into(), problem: problem.into() }
    }
}

/// Result with the traffic [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;
