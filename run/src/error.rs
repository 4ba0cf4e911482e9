//! Errors of the assembly layer, by kind, each with the field, file, flag or role it concerns.

use std::path::PathBuf;
use std::time::Duration;

/// What assembling, training, launching or measuring a run can fail with.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A run config value that cannot work (the sections of other crates refuse theirs with their own
    /// errors, carried below).
    #[error("invalid config: {field}: {problem}")]
    Config {
        /// The dotted field, e.g. `run.agents`.
        field: String,
        /// What is wrong with it.
        problem: String,
    },
    /// A run config that cannot be read as TOML of the config's shape.
    #[error("config{}: {problem}", path.as_ref().map(|p| format!(" {}", p.display())).unwrap_or_default())]
    ConfigText {
        /// The file, when it came from one.
        path: Option<PathBuf>,
        /// What the parser said.
        problem: String,
    },
    /// A run folder that cannot be written into or resumed, with the flag that named it.
    #[error("{flag} {}: {problem}", path.display())]
    Folder {
        /// `--out` or `--resume`.
        flag: &'static str,
        /// The folder.
        path: PathBuf,
        /// What is wrong.
        problem: String,
    },
    /// A flag value that cannot work.
    #[error("{flag}: {problem}")]
    Flag {
        /// The flag, with its value when that helps (`--metrics-base-port 65530`).
        flag: String,
        /// What is wrong.
        problem: String,
    },
    /// A token or TLS option that cannot work (the message names the flag).
    #[error("{0}")]
    Access(String),
    /// A file or folder that could not be read or written.
    #[error("{what} {}: {source}", path.display())]
    Io {
        /// What was being done (`creating run folder`, `writing`).
        what: &'static str,
        /// The file or folder.
        path: PathBuf,
        /// What the system said.
        #[source]
        source: std::io::Error,
    },
    /// The system refused something that is not a file: a runtime, a listener, a child process.
    #[error("{what}: {source}")]
    System {
        /// What was being done (`starting the genepi-io runtime`, `binding --metrics-listen 0.0.0.0:9100`).
        what: String,
        /// What the system said.
        #[source]
        source: std::io::Error,
    },
    /// A role (a shard, the learner, an actor, the evaluator, a launched process) that failed.
    #[error("{role}: {source}")]
    Role {
        /// Which one (`shard 0`, `the learner`, `an actor`).
        role: String,
        /// Its own error.
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    /// A role that did not stop when asked.
    #[error("{role} did not stop within {within:?}")]
    Stuck {
        /// Which one.
        role: String,
        /// How long it was given.
        within: Duration,
    },
    /// A role's task or process that ended without its own answer (panicked, cancelled, exited with a
    /// failure status, stopped before it started).
    #[error("{role}: {problem}")]
    Ended {
        /// Which one.
        role: String,
        /// How it ended.
        problem: String,
    },
    /// A server that answered a health check with anything but serving, or not at all.
    #[error("{target}: {problem}")]
    Unhealthy {
        /// The URL asked.
        target: String,
        /// Its answer, or that none came.
        problem: String,
    },
    /// `launch` was interrupted (SIGINT or SIGTERM) before the learner stopped by its own rule.
    #[error("interrupted")]
    Interrupted,
    /// The road refused its config.
    #[error(transparent)]
    Sim(#[from] genepi_sim::Error),
    /// The networks failed or refused their config.
    #[error(transparent)]
    Policy(#[from] genepi_policy::Error),
    /// The learner failed or refused its config.
    #[error(transparent)]
    Learner(#[from] genepi_learner::Error),
    /// The replay failed or refused its config.
    #[error(transparent)]
    Replay(#[from] genepi_replay::Error),
    /// The actor failed or refused its config.
    #[error(transparent)]
    Actor(#[from] genepi_actor::Error),
    /// The evaluator or the driving test failed or refused its config.
    #[error(transparent)]
    Qualify(#[from] genepi_qualify::Error),
    /// A measurement's thread pool could not start.
    #[error("thread pool: {0}")]
    ThreadPool(#[from] rayon::ThreadPoolBuildError),
    /// A tensor operation of a measurement failed.
    #[error("tensor: {0}")]
    Candle(#[from] candle_core::Error),
}

impl Error {
    /// A refusal of run config field `field`.
    pub fn config(field: impl Into<String>, problem: impl Into<String>) -> Self {
        Error::Config { field: field.into(), problem: problem.into() }
    }

    /// An I/O failure while `what` on `path`.
    pub fn io(what: &'static str, path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> Self {
        let path = path.into();
        move |source| Error::Io { what, path, source }
    }

    /// A system failure while `what`.
    pub fn system(what: impl Into<String>) -> impl FnOnce(std::io::Error) -> Self {
        let what = what.into();
        move |source| Error::System { what, source }
    }

    /// The failure of role `role`.
    pub fn role(role: impl Into<String>, source: impl std::error::Error + Send + Sync + 'static) -> Self {
        Error::Role { role: role.into(), source: Box::new(source) }
    }
}

/// Result with the assembly layer's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;
