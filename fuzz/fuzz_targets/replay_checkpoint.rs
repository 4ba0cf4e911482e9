//! The replay checkpoint reader on arbitrary bytes: refuses or restores, never panics; a restored
//! table keeps its accounting.
#![no_main]

use genepi_replay::{RateLimiterConfig, TableConfig, checkpoint};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let cfg = TableConfig { capacity: 64, rate_limiter: RateLimiterConfig::min_size(1), ..Default::default() };
    if let Ok(t) = checkpoint::decode(data, &cfg, std::path::Path::new("fuzz.replay")) {
        let i = t.info();
        assert!(i.size <= cfg.capacity);
        assert_eq!(t.items().0.len(), i.size);
    }
});
