//! TensorBoard event files in the run folder (`events.out.tfevents.<time>.<host>`), so that
//! `tensorboard --logdir runs/` shows a run's losses, evaluation scores, episode returns and rates.
//!
//! The format is TensorFlow's: a file of TFRecords, each `u64 length (LE) · u32 masked CRC-32C of the
//! length · the bytes · u32 masked CRC-32C of the bytes`, whose bytes are `tensorflow.Event` protocol
//! buffers (`tensorflow/core/util/event.proto`: `wall_time` 1, `step` 2, `file_version` 3, `summary`
//! 5; `tensorflow/core/framework/summary.proto`: `Summary.value` 1, `Value.tag` 1, `Value.simple_value`
//! 2). The first record names the version, `brain.Event:2`, as TensorFlow's writers do. Every write is
//! flushed: a killed learner leaves readable events.

use prost::Message;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

#[derive(Clone, PartialEq, prost::Message)]
struct Event {
    #[prost(double, tag = "1")]
    wall_time: f64,
    #[prost(int64, tag = "2")]
    step: i64,
    #[prost(oneof = "What", tags = "3, 5")]
    what: Option<What>,
}

#[derive(Clone, PartialEq, prost::Oneof)]
enum What {
    #[prost(string, tag = "3")]
    FileVersion(String),
    #[prost(message, tag = "5")]
    Summary(Summary),
}

#[derive(Clone, PartialEq, prost::Message)]
struct Summary {
    #[prost(message, repeated, tag = "1")]
    value: Vec<Value>,
}

#[derive(Clone, PartialEq, prost::Message)]
struct Value {
    #[prost(string, tag = "1")]
    tag: String,
    /// In a oneof upstream: written even when 0, which `optional` does.
    #[prost(float, optional, tag = "2")]
    simple_value: Option<f32>,
}

/// CRC-32C (Castagnoli, reflected polynomial 0x82F63B78), bit by bit over a 256-entry table.
fn crc32c(data: &[u8]) -> u32 {
    const fn table() -> [u32; 256] {
        let mut t = [0u32; 256];
        let mut i = 0;
        while i < 256 {
            let mut c = i as u32;
            let mut k = 0;
            while k < 8 {
                c = if c & 1 != 0 { 0x82F6_3B78 ^ (c >> 1) } else { c >> 1 };
                k += 1;
            }
            t[i] = c;
            i += 1;
        }
        t
    }
    const TABLE: [u32; 256] = table();
    !data.iter().fold(!0u32, |c, &b| TABLE[((c ^ b as u32) & 0xff) as usize] ^ (c >> 8))
}

/// The TFRecord checksum: the CRC rotated right by 15 bits plus a constant.
fn masked_crc(data: &[u8]) -> u32 {
    let c = crc32c(data);
    c.rotate_right(15).wrapping_add(0xa282_ead8)
}

/// One TFRecord around `data`.
fn record(data: &[u8]) -> Vec<u8> {
    let len = (data.len() as u64).to_le_bytes();
    let mut r = Vec::with_capacity(data.len() + 16);
    r.extend_from_slice(&len);
    r.extend_from_slice(&masked_crc(&len).to_le_bytes());
    r.extend_from_slice(data);
    r.extend_from_slice(&masked_crc(data).to_le_bytes());
    r
}

fn now_s() -> f64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_secs_f64()).unwrap_or(0.0)
}

/// An open event file.
#[derive(Debug)]
pub struct EventWriter {
    out: std::fs::File,
    path: PathBuf,
}

impl EventWriter {
    /// A new event file in `dir` (one per learner start: TensorBoard reads every file of a folder, so a
    /// resumed run continues its curves).
    pub fn create(dir: &Path) -> std::io::Result<Self> {
        let host = std::env::var("HOSTNAME")
            .ok()
            .or_else(|| std::fs::read_to_string("/etc/hostname").ok())
            .map(|h| h.trim().replace(['/', '\\'], "_"))
            .filter(|h| !h.is_empty())
            .unwrap_or_else(|| "genepi".into());
        let secs = now_s() as u64;
        let mut path = dir.join(format!("events.out.tfevents.{secs}.{host}"));
        let mut k = 1;
        while path.exists() {
            k += 1;
            path = dir.join(format!("events.out.tfevents.{secs}.{host}.{k}"));
        }
        let out = std::fs::OpenOptions::new().create_new(true).append(true).open(&path)?;
        let mut w = Self { out, path };
        w.write(Event { wall_time: now_s(), step: 0, what: Some(What::FileVersion("brain.Event:2".into())) })?;
        Ok(w)
    }

    /// The file's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Writes scalars at learner step `step` (non-finite values are left out: TensorBoard would draw
    /// them as gaps anyway, and a NaN loss is already in metrics.csv).
    pub fn scalars(&mut self, step: u64, values: &[(&str, f64)]) -> std::io::Result<()> {
        let value: Vec<Value> = values
            .iter()
            .filter(|(_, v)| v.is_finite())
            .map(|&(tag, v)| Value { tag: tag.to_owned(), simple_value: Some(v as f32) })
            .collect();
        if value.is_empty() {
            return Ok(());
        }
        let step = i64::try_from(step).unwrap_or(i64::MAX);
        self.write(Event { wall_time: now_s(), step, what: Some(What::Summary(Summary { value })) })
    }

    fn write(&mut self, e: Event) -> std::io::Result<()> {
        self.out.write_all(&record(&e.encode_to_vec()))?;
        self.out.flush()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32c_matches_the_published_check_values() {
        // RFC 3720 (iSCSI) B.4 and the CRC catalogue's check value of "123456789".
        assert_eq!(crc32c(b"123456789"), 0xE306_9283);
        assert_eq!(crc32c(&[0u8; 32]), 0x8A91_36AA);
        assert_eq!(crc32c(&[0xffu8; 32]), 0x62A8_AB43);
    }

    #[test]
    fn records_read_back_with_their_checksums() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = EventWriter::create(dir.path()).unwrap();
        w.scalars(7, &[("losses/critic", 0.5), ("eval/collisions", 0.0), ("bad", f64::NAN)]).unwrap();
        w.scalars(8, &[("only_nan", f64::NAN)]).unwrap();
        let bytes = std::fs::read(w.path()).unwrap();
        let mut events = Vec::new();
        let mut rest = &bytes[..];
        while !rest.is_empty() {
            let len = u64::from_le_bytes(rest[..8].try_into().unwrap()) as usize;
            assert_eq!(u32::from_le_bytes(rest[8..12].try_into().unwrap()), masked_crc(&rest[..8]));
            let data = &rest[12..12 + len];
            assert_eq!(u32::from_le_bytes(rest[12 + len..16 + len].try_into().unwrap()), masked_crc(data));
            events.push(Event::decode(data).unwrap());
            rest = &rest[16 + len..];
        }
        assert_eq!(events.len(), 2, "the version record and one summary; an all-NaN write is skipped");
        assert_eq!(events[0].what, Some(What::FileVersion("brain.Event:2".into())));
        let Some(What::Summary(s)) = &events[1].what else { panic!("{:?}", events[1]) };
        assert_eq!(events[1].step, 7);
        let tags: Vec<(&str, Option<f32>)> = s.value.iter().map(|v| (v.tag.as_str(), v.simple_value)).collect();
        assert_eq!(tags, [("losses/critic", Some(0.5)), ("eval/collisions", Some(0.0))]);
        // A zero is on the wire (tag 2, fixed32), not dropped as a proto3 default would be.
        assert!(Value { tag: "x".into(), simple_value: Some(0.0) }.encode_to_vec().ends_with(&[0x15, 0, 0, 0, 0]));
    }
}
