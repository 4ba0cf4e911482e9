//! Replay: where actors' transitions wait for the learner.
//!
//! A [`Table`] is a fixed-capacity columnar store with a sampler (uniform or prioritized), FIFO
//! removal, an optional `max_times_sampled` remover and a rate limiter with Reverb's semantics. It is
//! a plain library type, usable in-process from threads and tasks, and checkpointed atomically.
//!
//! # Layout
//! - [`config`]: table, sampler and rate-limiter configs, with `validate()` (deadlocks refused).
//! - [`table`]: [`Table`], [`SampledBatch`], [`TableInfo`].
//! - [`limiter`]: the rate limiter's counters and admission rules.
//! - [`sum_tree`]: the prioritized sampler's tree.
//! - [`checkpoint`]: the versioned, checksummed checkpoint format.
//! - [`error`]: [`Error`] and its mapping to gRPC status codes.

pub mod checkpoint;
pub mod config;
pub mod error;
pub mod limiter;
pub mod sum_tree;
pub mod table;

pub use config::{RateLimiterConfig, SamplerConfig, TableConfig};
pub use error::{Error, Result};
pub use limiter::RateLimiter;
pub use table::{SampledBatch, Table, TableInfo};

#[cfg(test)]
mod tests;
