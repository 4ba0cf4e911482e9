//! The learner checkpoint reader on arbitrary bytes: refuses or restores, never panics.
#![no_main]

use genepi_learner::checkpoint;
use genepi_learner::config::LearnerConfig;
use genepi_policy::{NetworkConfig, Sharing};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    // A small network keeps each accepted input cheap.
    let network = NetworkConfig { hidden: 8, layers: 2, atoms: 5, ..Default::default() };
    let expected = checkpoint::Expected { network, sharing: Sharing::Shared, agents: 1 };
    let _ = checkpoint::decode(data, std::path::Path::new("fuzz.safetensors"), LearnerConfig::default(), &expected);
});
