//! Errors of the simulator.

/// What the simulator refuses.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Error {
    /// A configuration value that cannot drive a road.
    #[error("invalid config: {field}: {problem}")]
    Config {
        /// Dotted path of the field, e.g. `road.length_m`.
        field: String,
        /// What is wrong with it.
        problem: String,
    },
    /// An action that is not a number.
    #[error("action for vehicle {vehicle} is NaN")]
    NanAction {
        /// The agent slot whose action was NaN.
        vehicle: usize,
    },
    /// An action slice whose length is not the number of agents.
    #[error("expected {expected} actions (one per agent slot), got {got}")]
    ActionCount {
        /// Agents on the segment.
        expected: usize,
        /// Actions given.
        got: usize,
    },
    /// A scenario name that is not shipped.
    #[error("unknown scenario {0:?} (expected default, paper, heterogeneity, genericity, idm or queue)")]
    UnknownScenario(String),
}

impl Error {
    /// A refusal of config field `field`.
    pub fn config(field: impl Into<String>, problem: impl Into<String>) -> Self {
        Error::Config { field: field.into(), problem: problem.into() }
    }
}

/// Result with the simulator's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;
