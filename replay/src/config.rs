//! Typed configuration of a replay table: capacity, sampler, remover and rate limiter.

use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};

/// How items are drawn.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum SamplerConfig {
    /// Every item equally likely (the default).
    #[default]
    Uniform,
    /// Proportional to `priority^alpha` (Schaul et al. 2016), with importance weights
    /// `(N·P(i))^(−beta)` normalised to a maximum of 1 within the batch. New items get the largest
    /// priority seen so far.
    Prioritized {
        /// Priority exponent α (0: uniform).
        alpha: f64,
        /// Importance-sampling exponent β (0: no correction).
        beta: f64,
    },
}

impl SamplerConfig {
    /// The prioritized sampler with the defaults of docs/ALGORITHM.md (α = 0.6, β = 0.4).
    pub fn prioritized() -> Self {
        SamplerConfig::Prioritized { alpha: 0.6, beta: 0.4 }
    }

    /// `uniform` or `prioritized`.
    pub fn name(&self) -> &'static str {
        match self {
            SamplerConfig::Uniform => "uniform",
            SamplerConfig::Prioritized { .. } => "prioritized",
        }
    }
}

impl std::str::FromStr for SamplerConfig {
    type Err = String;

    /// `uniform`, or `prioritized` with the defaults of [`SamplerConfig::prioritized`].
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "uniform" => Ok(SamplerConfig::Uniform),
            "prioritized" => Ok(SamplerConfig::prioritized()),
            _ => Err(format!("{s:?}: expected uniform or prioritized")),
        }
    }
}

/// Reverb's rate limiting: no sample before `min_size_to_sample` items, and, with a
/// `samples_per_insert` ratio, `samples_per_insert × inserts − samples` kept within
/// `[SPI·min_size − error_buffer, SPI·min_size + error_buffer]`. Inserts and samples are admitted item
/// by item; a call that would leave the band waits.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RateLimiterConfig {
    /// Samples wait until the table holds this many items (docs/ALGORITHM.md: learning starts at 1,000).
    pub min_size_to_sample: u64,
    /// Target samples per inserted item; `None` (0 in a file) limits nothing beyond the minimum size.
    #[serde(serialize_with = "ratio_out", deserialize_with = "ratio_in")]
    pub samples_per_insert: Option<f64>,
    /// Half-width of the allowed band around the target, in samples.
    pub error_buffer: f64,
}

impl Default for RateLimiterConfig {
    fn default() -> Self {
        // Acme's D4PG: error buffer = min size × 0.1 × samples per insert.
        Self { min_size_to_sample: 1000, samples_per_insert: Some(8.0), error_buffer: 800.0 }
    }
}

fn ratio_out<S: serde::Serializer>(v: &Option<f64>, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_f64(v.unwrap_or(0.0))
}

fn ratio_in<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Option<f64>, D::Error> {
    let v = f64::deserialize(d)?;
    Ok((v != 0.0).then_some(v))
}

impl RateLimiterConfig {
    /// The same limiter with its band widened, if needed, so that waiting for whole batches of
    /// `batch` samples cannot deadlock (2 × error buffer ≥ samples per insert + batch).
    pub fn with_band_at_least(mut self, batch: usize) -> Self {
        if let Some(spi) = self.samples_per_insert {
            self.error_buffer = self.error_buffer.max(0.5 * (spi + batch as f64));
        }
        self
    }

    /// Only a minimum size, no ratio.
    pub fn min_size(min_size_to_sample: u64) -> Self {
        Self { min_size_to_sample, samples_per_insert: None, error_buffer: 0.0 }
    }

    /// A ratio with Acme's error buffer of `min_size × 0.1 × samples_per_insert` (at least
    /// `samples_per_insert + 1`, the narrowest band that cannot deadlock).
    pub fn ratio(min_size_to_sample: u64, samples_per_insert: f64) -> Self {
        let error_buffer = (min_size_to_sample as f64 * 0.1 * samples_per_insert).max(samples_per_insert + 1.0);
        Self { min_size_to_sample, samples_per_insert: Some(samples_per_insert), error_buffer }
    }
}

/// One table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TableConfig {
    /// Its name (what Insert and Sample address).
    pub name: String,
    /// Items it holds; the oldest is removed first beyond this.
    pub capacity: usize,
    /// Floats per observation.
    pub observation_dim: usize,
    /// Floats per action.
    pub action_dim: usize,
    /// How items are drawn.
    pub sampler: SamplerConfig,
    /// Remove an item once it has been sampled this many times.
    pub max_times_sampled: Option<u32>,
    /// Rate limiting.
    pub rate_limiter: RateLimiterConfig,
}

impl Default for TableConfig {
    fn default() -> Self {
        Self {
            name: "shared".to_owned(),
            capacity: 50_000,
            observation_dim: 11,
            action_dim: 1,
            sampler: SamplerConfig::Uniform,
            max_times_sampled: None,
            rate_limiter: RateLimiterConfig::default(),
        }
    }
}

/// Longest table name, bytes.
pub const MAX_TABLE_NAME: usize = 64;

/// A table name names a checkpoint file, so it must be a plain file name: ASCII letters, digits,
/// `-`, `_` and `.`, not starting with `.`, at most [`MAX_TABLE_NAME`] bytes.
pub fn check_table_name(name: &str) -> Result<()> {
    if name.is_empty() {
        return Err(Error::config("name", "must not be empty"));
    }
    if name.len() > MAX_TABLE_NAME {
        return Err(Error::config("name", format!("{:?} is {} bytes, at most {MAX_TABLE_NAME}", name, name.len())));
    }
    if name.starts_with('.') || !name.bytes().all(|b| b.is_ascii_alphanumeric() || b"-_.".contains(&b)) {
        return Err(Error::config(
            "name",
            format!("{name:?} may hold only ASCII letters, digits, '-', '_' and '.', and not start with '.'"),
        ));
    }
    Ok(())
}

impl TableConfig {
    /// Bytes the table takes once full: its columns, keys, counters, priorities, FIFO, sampler
    /// indices and (prioritized) sum tree.
    pub fn memory_bytes(&self) -> u64 {
        let floats = 2 * self.observation_dim + self.action_dim + 2;
        // agent u32, version u64, key u64, times u32, priority f64, live bool, free u32, fifo 16,
        // members u32, member_pos u32.
        let per_item = 4 * floats as u64 + 4 + 8 + 8 + 4 + 8 + 1 + 4 + 16 + 4 + 4;
        let tree = match self.sampler {
            // Up to twice the next power of two of f64 nodes.
            SamplerConfig::Prioritized { .. } => 32,
            SamplerConfig::Uniform => 0,
        };
        self.capacity as u64 * (per_item + tree)
    }

    /// Refuses settings that cannot work, including limiters that can only deadlock.
    pub fn validate(&self) -> Result<()> {
        check_table_name(&self.name)?;
        if self.capacity == 0 {
            return Err(Error::config("capacity", "must be at least 1"));
        }
        if self.capacity > u32::MAX as usize {
            return Err(Error::config("capacity", format!("{} is above {}", self.capacity, u32::MAX)));
        }
        if self.observation_dim == 0 {
            return Err(Error::config("observation_dim", "must be at least 1"));
        }
        if self.action_dim == 0 {
            return Err(Error::config("action_dim", "must be at least 1"));
        }
        if let SamplerConfig::Prioritized { alpha, beta } = self.sampler {
            if !(alpha.is_finite() && alpha >= 0.0) {
                return Err(Error::config("sampler.alpha", format!("{alpha} must be a number ≥ 0")));
            }
            if !(beta.is_finite() && (0.0..=1.0).contains(&beta)) {
                return Err(Error::config("sampler.beta", format!("{beta} must be in [0, 1]")));
            }
        }
        if self.max_times_sampled == Some(0) {
            return Err(Error::config("max_times_sampled", "must be at least 1 (or absent)"));
        }
        let rl = &self.rate_limiter;
        if rl.min_size_to_sample == 0 {
            return Err(Error::config("rate_limiter.min_size_to_sample", "must be at least 1"));
        }
        if rl.min_size_to_sample > self.capacity as u64 {
            return Err(Error::config(
                "rate_limiter.min_size_to_sample",
                format!(
                    "{} is above the capacity {}: samples would wait forever",
                    rl.min_size_to_sample, self.capacity
                ),
            ));
        }
        if let Some(spi) = rl.samples_per_insert {
            if !(spi.is_finite() && spi > 0.0) {
                return Err(Error::config(
                    "rate_limiter.samples_per_insert",
                    format!("{spi} must be a positive number"),
                ));
            }
            if !(rl.error_buffer.is_finite() && rl.error_buffer >= 0.0) {
                return Err(Error::config("rate_limiter.error_buffer", format!("{} must be ≥ 0", rl.error_buffer)));
            }
            // Both blocked needs diff > max_diff − SPI and diff < min_diff + 1: impossible iff
            // max_diff − min_diff = 2·error_buffer ≥ SPI + 1.
            if 2.0 * rl.error_buffer < spi + 1.0 {
                return Err(Error::config(
                    "rate_limiter.error_buffer",
                    format!(
                        "{} gives a band of {} samples, narrower than samples_per_insert + 1 = {}: inserts and \
                         samples could both wait forever",
                        rl.error_buffer,
                        2.0 * rl.error_buffer,
                        spi + 1.0
                    ),
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn samplers_parse_by_name_with_their_defaults() {
        assert_eq!("uniform".parse::<SamplerConfig>().unwrap(), SamplerConfig::Uniform);
        assert_eq!("prioritized".parse::<SamplerConfig>().unwrap(), SamplerConfig::prioritized());
        assert!("fifo".parse::<SamplerConfig>().unwrap_err().contains("expected uniform or prioritized"));
        for s in [SamplerConfig::Uniform, SamplerConfig::prioritized()] {
            assert_eq!(s.name().parse::<SamplerConfig>().unwrap(), s);
        }
    }

    fn field_of(c: &TableConfig) -> String {
        match c.validate() {
            Err(Error::Config { field, .. }) => field,
            other => panic!("expected a config error, got {other:?}"),
        }
    }

    #[test]
    fn deadlocking_and_impossible_settings_are_refused() {
        TableConfig::default().validate().unwrap();
        let mut c = TableConfig::default();
        c.rate_limiter.error_buffer = 4.0; // band 8 < SPI + 1 = 9
        assert_eq!(field_of(&c), "rate_limiter.error_buffer");
        c.rate_limiter.error_buffer = 4.5;
        c.validate().unwrap();
        let mut c = TableConfig::default();
        c.rate_limiter.min_size_to_sample = 60_000;
        assert_eq!(field_of(&c), "rate_limiter.min_size_to_sample");
        let mut c = TableConfig::default();
        c.rate_limiter.samples_per_insert = Some(0.0);
        assert_eq!(field_of(&c), "rate_limiter.samples_per_insert");
        let c = TableConfig { capacity: 0, ..Default::default() };
        assert_eq!(field_of(&c), "capacity");
        let mut c = TableConfig { sampler: SamplerConfig::Prioritized { alpha: 0.6, beta: 1.5 }, ..Default::default() };
        assert_eq!(field_of(&c), "sampler.beta");
        c.sampler = SamplerConfig::prioritized();
        c.max_times_sampled = Some(0);
        assert_eq!(field_of(&c), "max_times_sampled");
        assert!(RateLimiterConfig::ratio(10, 8.0).error_buffer >= 9.0);
        // 0 in a file means no ratio, and survives a round trip.
        let r: RateLimiterConfig = toml::from_str("samples_per_insert = 0.0").unwrap();
        assert_eq!(r.samples_per_insert, None);
        let back: RateLimiterConfig = toml::from_str(&toml::to_string(&r).unwrap()).unwrap();
        assert_eq!(back, r);
    }
}
