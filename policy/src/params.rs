//! Named network parameters: candle `Var`s in a map sorted by name, initialised from a seed, and
//! (de)serialised as safetensors.

use crate::error::{Error, Result};
use candle_core::{DType, Device, Tensor, Var};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use std::collections::{BTreeMap, HashMap};

/// Parameters by name (`actor.l1.weight`, …), in sorted order.
#[derive(Debug, Clone)]
pub struct Params {
    vars: BTreeMap<String, Var>,
    device: Device,
}

impl Params {
    /// No parameters yet, on `device`.
    pub fn new(device: &Device) -> Self {
        Self { vars: BTreeMap::new(), device: device.clone() }
    }

    /// The device.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// Adds `name` with `shape`, drawn uniformly from `[−bound, bound]` by `rng`.
    pub fn add_uniform(&mut self, name: &str, shape: &[usize], bound: f32, rng: &mut ChaCha8Rng) -> Result<Var> {
        let n: usize = shape.iter().product();
        let values: Vec<f32> =
            if bound > 0.0 { (0..n).map(|_| rng.random_range(-bound..=bound)).collect() } else { vec![0.0; n] };
        let var = Var::from_tensor(&Tensor::from_vec(values, shape, &self.device)?)?;
        if self.vars.insert(name.to_owned(), var.clone()).is_some() {
            return Err(Error::Config { field: name.into(), problem: "parameter defined twice".into() });
        }
        Ok(var)
    }

    /// The parameter `name`.
    pub fn get(&self, name: &str) -> Result<&Var> {
        self.vars.get(name).ok_or_else(|| Error::Mismatch(format!("no parameter {name:?}")))
    }

    /// Every parameter, sorted by name.
    pub fn iter(&self) -> impl Iterator<Item = (&String, &Var)> {
        self.vars.iter()
    }

    /// The parameters whose name starts with `prefix`, sorted by name.
    pub fn with_prefix<'a>(&'a self, prefix: &'a str) -> impl Iterator<Item = (&'a String, &'a Var)> + 'a {
        self.vars.range(prefix.to_owned()..).take_while(move |(k, _)| k.starts_with(prefix))
    }

    /// The parameters whose name starts with `prefix`, sharing their storage.
    pub fn subset(&self, prefix: &str) -> Params {
        let vars = self.with_prefix(prefix).map(|(k, v)| (k.clone(), v.clone())).collect();
        Params { vars, device: self.device.clone() }
    }

    /// Number of scalar parameters.
    pub fn count(&self) -> usize {
        self.vars.values().map(|v| v.elem_count()).sum()
    }

    /// A copy with its own storage.
    pub fn deep_clone(&self) -> Result<Params> {
        let mut vars = BTreeMap::new();
        for (k, v) in &self.vars {
            vars.insert(k.clone(), Var::from_tensor(&v.as_tensor().copy()?)?);
        }
        Ok(Params { vars, device: self.device.clone() })
    }

    /// Overwrites every parameter with `other`'s value of the same name (in place: networks built on
    /// these parameters see the new values). Names and shapes must match.
    pub fn copy_from(&self, other: &Params) -> Result<()> {
        if self.vars.len() != other.vars.len() {
            return Err(Error::Mismatch(format!("{} parameters vs {}", self.vars.len(), other.vars.len())));
        }
        for (k, v) in &self.vars {
            v.set(other.get(k)?.as_tensor())?;
        }
        Ok(())
    }

    /// Soft update `θ ← (1 − τ)·θ + τ·θ_other`.
    pub fn blend_from(&self, other: &Params, tau: f64) -> Result<()> {
        for (k, v) in &self.vars {
            let o = other.get(k)?.as_tensor();
            v.set(&((v.as_tensor() * (1.0 - tau))? + (o * tau)?)?)?;
        }
        Ok(())
    }

    /// Overwrites parameters from named tensors: every parameter must be present under
    /// `rename(name)` with the same shape. Extra tensors are an error too.
    pub fn load(&self, tensors: &HashMap<String, Tensor>, rename: impl Fn(&str) -> String) -> Result<()> {
        let mut used = 0;
        for (k, v) in &self.vars {
            let key = rename(k);
            let t = tensors.get(&key).ok_or_else(|| Error::Mismatch(format!("missing tensor {key:?}")))?;
            if t.dims() != v.dims() {
                return Err(Error::Mismatch(format!("{key:?} has shape {:?}, expected {:?}", t.dims(), v.dims())));
            }
            v.set(&t.to_dtype(DType::F32)?.to_device(&self.device)?)?;
            used += 1;
        }
        if used != tensors.len() {
            let mut extra: Vec<&String> =
                tensors.keys().filter(|k| !self.vars.keys().any(|n| &rename(n) == *k)).collect();
            extra.sort();
            return Err(Error::Mismatch(format!("unexpected tensors {extra:?}")));
        }
        Ok(())
    }
}

/// The metadata key of a file's checksum.
pub const CHECKSUM_KEY: &str = "genepi.crc32";

/// CRC-32 over every metadata entry but the checksum and every tensor's name, dtype, shape and bytes,
/// in name order.
fn checksum<'a>(
    metadata: impl Iterator<Item = (&'a String, &'a String)>,
    tensors: &mut [(String, safetensors::tensor::TensorView<'_>)],
) -> u32 {
    let mut h = crc32fast::Hasher::new();
    let mut meta: Vec<_> = metadata.filter(|(k, _)| k.as_str() != CHECKSUM_KEY).collect();
    meta.sort();
    for (k, v) in meta {
        h.update(k.as_bytes());
        h.update(&[0]);
        h.update(v.as_bytes());
        h.update(&[0]);
    }
    tensors.sort_by(|a, b| a.0.cmp(&b.0));
    for (name, view) in tensors.iter() {
        h.update(name.as_bytes());
        h.update(format!("{:?}{:?}", view.dtype(), view.shape()).as_bytes());
        h.update(view.data());
    }
    h.finalize()
}

/// Serialises named tensors with string metadata as safetensors bytes, with a checksum over both
/// ([`CHECKSUM_KEY`]) that [`from_safetensors`] verifies.
pub fn to_safetensors(tensors: &BTreeMap<String, Tensor>, metadata: &BTreeMap<String, String>) -> Result<Vec<u8>> {
    let mut meta: HashMap<String, String> = metadata.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
    let data: Vec<(&String, &Tensor)> = tensors.iter().collect();
    let unsigned = safetensors::tensor::serialize(data.clone(), Some(meta.clone()))?;
    let st = safetensors::SafeTensors::deserialize(&unsigned)?;
    let mut views = st.tensors();
    meta.insert(CHECKSUM_KEY.to_owned(), format!("{:08x}", checksum(metadata.iter(), &mut views)));
    canonical_header(safetensors::tensor::serialize(data, Some(meta))?)
}

/// The same file with its JSON header's keys in sorted order: safetensors writes metadata from a hash
/// map, so that a file with several metadata entries would otherwise differ from write to write. The
/// data offsets are relative to the data, and the sorted header has the same length, so only the
/// header's bytes change.
fn canonical_header(mut bytes: Vec<u8>) -> Result<Vec<u8>> {
    let bad = |m: &str| Error::Weights(format!("serialised safetensors: {m}"));
    let n = u64::from_le_bytes(bytes.get(..8).ok_or_else(|| bad("too short"))?.try_into().expect("8 bytes")) as usize;
    let header = bytes.get(8..8 + n).ok_or_else(|| bad("header out of range"))?;
    // serde_json's map is ordered by key.
    let value: serde_json::Value = serde_json::from_slice(header).map_err(|e| bad(&e.to_string()))?;
    let sorted = serde_json::to_vec(&value).map_err(|e| bad(&e.to_string()))?;
    if sorted.len() > n {
        return Err(bad("the sorted header is longer"));
    }
    bytes[8..8 + sorted.len()].copy_from_slice(&sorted);
    bytes[8 + sorted.len()..8 + n].fill(b' ');
    Ok(bytes)
}

/// Reads safetensors bytes into named tensors on `device`, with their metadata. Refuses a file whose
/// checksum (when it has one; files of older versions do not) does not match, and any tensor with a
/// value that is not a finite number: a corrupt or diverged file loads nothing.
pub fn from_safetensors(bytes: &[u8], device: &Device) -> Result<(HashMap<String, Tensor>, BTreeMap<String, String>)> {
    let st = safetensors::SafeTensors::deserialize(bytes)
        .map_err(|e| Error::Weights(format!("not a readable safetensors file ({e})")))?;
    let (_, header) = safetensors::SafeTensors::read_metadata(bytes)?;
    let metadata: BTreeMap<String, String> = header.metadata().clone().unwrap_or_default().into_iter().collect();
    if let Some(want) = metadata.get(CHECKSUM_KEY) {
        let got = format!("{:08x}", checksum(metadata.iter(), &mut st.tensors()));
        if &got != want {
            return Err(Error::Weights(format!(
                "checksum mismatch (file says {want}, contents give {got}): the file is corrupt"
            )));
        }
    }
    let tensors = candle_core::safetensors::load_buffer(bytes, device)?;
    let mut names: Vec<&String> = tensors.keys().collect();
    names.sort();
    for name in names {
        let t = &tensors[name];
        let finite = match t.dtype() {
            candle_core::DType::F32 => t.flatten_all()?.to_vec1::<f32>()?.iter().all(|v| v.is_finite()),
            candle_core::DType::F64 => t.flatten_all()?.to_vec1::<f64>()?.iter().all(|v| v.is_finite()),
            _ => true,
        };
        if !finite {
            return Err(Error::Weights(format!("tensor {name:?} holds NaN or infinite values")));
        }
    }
    Ok((tensors, metadata))
}
