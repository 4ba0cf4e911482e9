//! What every genepi gRPC server and client shares: message limits, server reflection, health.

use crate::FILE_DESCRIPTOR_SET;

/// Largest message a genepi server or client sends or accepts (tonic's default is 4 MiB, too small for
/// parameter snapshots of per-agent policy sets and for large transition batches).
pub const MAX_MESSAGE_BYTES: usize = 64 << 20;

/// The v1 reflection service over every `genepi.v1` file (and the health service).
pub fn reflection() -> Result<
    tonic_reflection::server::v1::ServerReflectionServer<impl tonic_reflection::server::v1::ServerReflection>,
    tonic_reflection::server::Error,
> {
    tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .build_v1()
}

pub use tonic_health::server::{HealthReporter, health_reporter};
