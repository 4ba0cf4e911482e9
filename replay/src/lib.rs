//! Replay: where actors' transitions wait for the learner.
//!
//! A [`Table`] is a fixed-capacity columnar store with a sampler (uniform or prioritized), FIFO
//! removal, an optional `max_times_sampled` remover and a rate limiter with Reverb's semantics. It is
//! a plain library type, usable in-process from threads and tasks, and checkpointed atomically. The
//! `Replay` gRPC service serves named tables of one shard; the sharded client spreads inserts over
//! shards and merges their sample streams.
//!
//! # Layout
//! - [`config`]: table, sampler and rate-limiter configs, with `validate()` (deadlocks refused).
//! - [`store`]: [`SampledBatch`], [`TableInfo`] and the store behind a table's lock: columns, sampler, removers,
//!   exactly-once memory, limiter counters.
//! - [`table`]: [`Table`]: the store behind a lock, and the one rule of its waiting calls.
//! - [`limiter`]: the rate limiter's counters and admission rules.
//! - [`sum_tree`]: the prioritized sampler's tree.
//! - [`checkpoint`]: the versioned, checksummed checkpoint format (items, counters, the writers'
//!   exactly-once memory, whether it was the table's final checkpoint).
//! - [`writers`]: the exactly-once memory: rows held per writer and batch, and per writer in all.
//! - [`tables`]: [`TableSet`], a shard's named tables with their restore and checkpoint.
//! - [`service`]: the `Replay` gRPC service over a [`TableSet`]; [`server`]: a shard as a process role
//!   (table declarations, `TableSet::open`, periodic and final checkpoints, health, reflection). The
//!   server uses the service and both use `tables`; nothing points back.
//! - [`client`]: the sharded client of actors and learners; [`status`]: how it reads a shard's answer.
//! - [`error`]: [`Error`] and its mapping to gRPC status codes.

pub mod checkpoint;
pub mod client;
pub mod config;
pub mod error;
pub mod limiter;
pub mod server;
pub mod service;
pub mod status;
pub mod store;
pub mod sum_tree;
pub mod table;
pub mod tables;
pub mod writers;

pub use client::{ClientConfig, Outgoing, Sent, ShardedClient, ShardedSampler};
pub use config::{RateLimiterConfig, SamplerConfig, TableConfig};
pub use error::{Error, Result};
pub use limiter::RateLimiter;
pub use server::{ReplayServerConfig, TableSpec, serve};
pub use store::{SampledBatch, TableInfo};
pub use table::{InsertError, Inserted, Table};
pub use tables::TableSet;
pub use writers::Mark;

#[cfg(test)]
mod tests;
