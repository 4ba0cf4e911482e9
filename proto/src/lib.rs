//! The `genepi.v1` wire.
//!
//! The `.proto` files under `proto/genepi/v1/` define three services: `Replay` (sharded transition
//! storage), `Learner` (versioned parameters out, episode reports in) and `Policy` (accelerations for any
//! client). Code is generated at build time by `protox` and `tonic-prost-build`; no `protoc` is needed.
//!
//! # Layout
//! - [`pb`]: the generated messages, clients and servers.
//! - [`transitions`]: [`Transitions`], the columnar domain batch, and its checked conversions to and
//!   from [`pb::TransitionBatch`].
//! - [`access`]: bearer tokens and TLS for servers and clients.
//! - [`grpc`]: message limits, reflection and health shared by every server.
//! - [`backoff`]: [`Backoff`], the exponential wait between retries of every client and supervisor.
//! - [`milestone`]: [`Milestone`], the milestones of a run and their names.
//! - [`FILE_DESCRIPTOR_SET`]: the encoded descriptors, for server reflection.

pub mod access;
pub mod backoff;
pub mod grpc;
pub mod milestone;
pub mod transitions;

pub use backoff::Backoff;
pub use milestone::Milestone;
pub use transitions::{Transitions, WireError};

/// Generated protobuf messages and tonic services of package `genepi.v1`.
#[allow(missing_docs, clippy::all)]
pub mod pb {
    tonic::include_proto!("genepi.v1");
}

/// The encoded `FileDescriptorSet` of every `genepi.v1` file, for `tonic-reflection`.
pub const FILE_DESCRIPTOR_SET: &[u8] = tonic::include_file_descriptor_set!("genepi_descriptor");
