//! Compiles `genepi/v1/*.proto` with `protox` (no `protoc` needed) and keeps the file descriptor set for
//! server reflection.

use prost::Message;
use std::{env, fs, path::PathBuf};

const PROTOS: &[&str] =
    &["genepi/v1/transitions.proto", "genepi/v1/replay.proto", "genepi/v1/learner.proto", "genepi/v1/policy.proto"];

fn main() -> Result<(), Box<dyn std::error::Error>> {
    for proto in PROTOS {
        println!("cargo:rerun-if-changed={proto}");
    }
    let fds = protox::compile(PROTOS, ["."])?;
    let out = PathBuf::from(env::var_os("OUT_DIR").ok_or("OUT_DIR is not set")?);
    fs::write(out.join("genepi_descriptor.bin"), fds.encode_to_vec())?;
    tonic_prost_build::configure().bytes(".genepi.v1.PolicySnapshot.weights").compile_fds(fds)?;
    Ok(())
}
