//! The policy file reader on arbitrary bytes: refuses or loads; a loaded set acts with finite actions.
#![no_main]

use genepi_policy::PolicySet;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(set) = PolicySet::from_bytes(data, &candle_core::Device::Cpu) {
        let obs = vec![0.5f32; 11];
        let mut u = vec![0.0f32; 1];
        if set.act(&obs, &[0], &mut u).is_ok() {
            assert!(u[0].is_finite(), "a loaded policy acts finitely");
        }
    }
});
