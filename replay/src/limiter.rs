//! Reverb's rate limiter, counted item by item.

use crate::config::RateLimiterConfig;
use serde::{Deserialize, Serialize};

/// Counters of a rate limiter; the band comes from its config.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RateLimiter {
    cfg: RateLimiterConfig,
    /// Items inserted so far.
    pub inserts: u64,
    /// Items sampled so far.
    pub samples: u64,
    /// Insert calls that had to wait.
    pub insert_waits: u64,
    /// Sample calls that had to wait.
    pub sample_waits: u64,
}

impl RateLimiter {
    /// A fresh limiter.
    pub fn new(cfg: RateLimiterConfig) -> Self {
        Self { cfg, inserts: 0, samples: 0, insert_waits: 0, sample_waits: 0 }
    }

    /// Its configuration.
    pub fn config(&self) -> &RateLimiterConfig {
        &self.cfg
    }

    /// Lower edge of the band (−∞ without a ratio).
    pub fn min_diff(&self) -> f64 {
        match self.cfg.samples_per_insert {
            Some(spi) => spi * self.cfg.min_size_to_sample as f64 - self.cfg.error_buffer,
            None => f64::NEG_INFINITY,
        }
    }

    /// Upper edge of the band (+∞ without a ratio).
    pub fn max_diff(&self) -> f64 {
        match self.cfg.samples_per_insert {
            Some(spi) => spi * self.cfg.min_size_to_sample as f64 + self.cfg.error_buffer,
            None => f64::INFINITY,
        }
    }

    /// `samples_per_insert × inserts − samples` (0 without a ratio).
    pub fn diff(&self) -> f64 {
        match self.cfg.samples_per_insert {
            Some(spi) => spi * self.inserts as f64 - self.samples as f64,
            None => 0.0,
        }
    }

    /// Whether one more item may be inserted into a table of `size` items: always below the minimum
    /// size, else while the diff stays at or under the band's top.
    pub fn can_insert(&self, size: usize) -> bool {
        match self.cfg.samples_per_insert {
            None => true,
            Some(spi) => (size as u64) < self.cfg.min_size_to_sample || self.diff() + spi <= self.max_diff(),
        }
    }

    /// Whether one more item may be sampled from a table of `size` items.
    pub fn can_sample(&self, size: usize) -> bool {
        (size as u64) >= self.cfg.min_size_to_sample
            && (self.cfg.samples_per_insert.is_none() || self.diff() - 1.0 >= self.min_diff())
    }

    /// Whether `n` more items may be sampled at once from a table of `size` items.
    pub fn can_sample_n(&self, size: usize, n: usize) -> bool {
        (size as u64) >= self.cfg.min_size_to_sample
            && (self.cfg.samples_per_insert.is_none() || self.diff() - n as f64 >= self.min_diff())
    }

    /// Whether waiting for a whole batch of `n` samples can never deadlock: the band must hold
    /// `samples_per_insert + n`.
    pub fn batch_fits(&self, n: usize) -> bool {
        match self.cfg.samples_per_insert {
            None => true,
            Some(spi) => self.max_diff() - self.min_diff() >= spi + n as f64,
        }
    }

    /// A one-line description of the state, for timeouts and logs.
    pub fn describe(&self, size: usize) -> String {
        format!(
            "size {size}, min size {}, diff {:.1} in [{:.1}, {:.1}]",
            self.cfg.min_size_to_sample,
            self.diff(),
            self.min_diff(),
            self.max_diff()
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn band_edges() {
        // SPI 2, min size 3, error buffer 2: band [4, 8] around 6.
        let mut l = RateLimiter::new(RateLimiterConfig {
            min_size_to_sample: 3,
            samples_per_insert: Some(2.0),
            error_buffer: 2.0,
        });
        assert!(!l.can_sample(0));
        for size in 0..3 {
            assert!(l.can_insert(size), "below the minimum size inserts are free");
            l.inserts += 1;
        }
        assert_eq!(l.diff(), 6.0);
        assert!(l.can_insert(3), "6 + 2 ≤ 8");
        l.inserts += 1; // diff 8
        assert!(!l.can_insert(4), "8 + 2 > 8");
        assert!(l.can_sample(4));
        l.samples += 3; // diff 5
        assert!(l.can_sample(4), "5 − 1 ≥ 4");
        l.samples += 1; // diff 4
        assert!(!l.can_sample(4), "4 − 1 < 4");
        assert!(l.can_insert(4));
    }
}
