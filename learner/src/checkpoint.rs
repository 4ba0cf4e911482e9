//! Learner checkpoints: everything needed to continue a run (online and target networks, Adam
//! moments and step counts, learner step, policy version), as one safetensors file with one JSON
//! metadata entry, written atomically (temporary file, fsync, rename).
//!
//! The learner draws no random numbers of its own (sampling happens in the replay tables, whose state
//! their own checkpoints keep), so no RNG state is needed here.

use crate::config::LearnerConfig;
use crate::error::{Error, Result};
use crate::learner::{Learner, LearnerCounters};
use genepi_policy::{NetworkConfig, Sharing, TrainingInfo};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

const FORMAT: &str = "genepi.learner.v1";
const META_KEY: &str = "genepi";

/// The file name of the learner checkpoint in a checkpoint directory.
pub fn path_in(dir: &Path) -> PathBuf {
    dir.join("learner.safetensors")
}

#[derive(Debug, Clone, Serialize, Deserialize)]
struct Header {
    format: String,
    version: u64,
    sharing: Sharing,
    agents: usize,
    network: NetworkConfig,
    counters: LearnerCounters,
    /// What the policies train on (road figures, observation layout, envelope): what `genepi serve` and
    /// `eval` of the checkpoint need (absent in checkpoints of older builds).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    training: Option<TrainingInfo>,
}

/// Writes `learner` (the policy version it published last, and what it trains on) to `path` atomically.
pub fn save(
    learner: &Learner,
    agents: usize,
    version: u64,
    training: Option<&TrainingInfo>,
    path: &Path,
) -> Result<()> {
    let (tensors, counters) = learner.state()?;
    let header = Header {
        format: FORMAT.into(),
        version,
        sharing: learner.sharing(),
        agents,
        network: learner.network().clone(),
        counters,
        training: training.cloned(),
    };
    let mut meta = BTreeMap::new();
    meta.insert(
        META_KEY.to_owned(),
        serde_json::to_string(&header).map_err(|e| Error::internal("checkpoint header", e))?,
    );
    let tensors: BTreeMap<String, candle_core::Tensor> = tensors.into_iter().collect();
    // With a checksum over metadata and tensors, checked at load.
    let bytes = genepi_policy::params::to_safetensors(&tensors, &meta)?;
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(Error::io(dir))?;
    }
    let tmp = path.with_extension("tmp");
    {
        let mut f = std::fs::File::create(&tmp).map_err(Error::io(&tmp))?;
        f.write_all(&bytes).map_err(Error::io(&tmp))?;
        f.sync_all().map_err(Error::io(&tmp))?;
    }
    std::fs::rename(&tmp, path).map_err(Error::io(path))?;
    Ok(())
}

/// What a checkpoint must have been written for to be restored into a run: its networks, sharing and
/// agents.
#[derive(Debug, Clone, PartialEq)]
pub struct Expected {
    /// The run's networks.
    pub network: NetworkConfig,
    /// Its sharing.
    pub sharing: Sharing,
    /// Its agents.
    pub agents: usize,
}

/// Reads a checkpoint into a fresh learner built from `cfg`; it must have been written for what
/// `expected` says. Returns the learner and the policy version to continue from.
pub fn load(path: &Path, cfg: LearnerConfig, expected: &Expected) -> Result<(Learner, u64)> {
    let bytes = std::fs::read(path).map_err(Error::io(path))?;
    decode(&bytes, path, cfg, expected)
}

/// [`load`] of bytes read from `path` (named in errors).
pub fn decode(bytes: &[u8], path: &Path, cfg: LearnerConfig, expected: &Expected) -> Result<(Learner, u64)> {
    // Checksum and finiteness of every tensor checked here: a corrupt or diverged checkpoint loads nothing.
    let (tensors, meta) = genepi_policy::params::from_safetensors(bytes, &candle_core::Device::Cpu)
        .map_err(|e| bad(path, e.to_string()))?;
    let json = meta.get(META_KEY).ok_or_else(|| bad(path, "not a learner checkpoint".into()))?;
    let h: Header = serde_json::from_str(json).map_err(|e| bad(path, format!("bad metadata: {e}")))?;
    if h.format != FORMAT {
        return Err(bad(path, format!("format {:?}, expected {FORMAT:?}", h.format)));
    }
    let Expected { network, sharing, agents } = expected;
    if h.sharing != *sharing || h.agents != *agents || h.network != *network {
        return Err(bad(
            path,
            format!(
                "written for {} {} agents with other networks or sharing; this run has {agents} {sharing}",
                h.agents, h.sharing
            ),
        ));
    }
    restore(&tensors, &meta, h, path, cfg)
}

fn bad(path: &Path, m: String) -> Error {
    Error::Checkpoint { path: path.to_path_buf(), problem: m }
}

/// A learner built from `cfg` and the header's networks, restored from a checkpoint's parsed tensors;
/// a checkpoint without a checksum is refused.
fn restore(
    tensors: &std::collections::HashMap<String, candle_core::Tensor>,
    meta: &BTreeMap<String, String>,
    h: Header,
    path: &Path,
    cfg: LearnerConfig,
) -> Result<(Learner, u64)> {
    if !meta.contains_key(genepi_policy::params::CHECKSUM_KEY) {
        return Err(bad(path, "has no checksum (written by an older genepi?): refusing to trust it".into()));
    }
    let mut learner = Learner::new(cfg, h.network, h.sharing, h.agents, 0)?;
    learner.restore(tensors, &h.counters, path)?;
    Ok((learner, h.version))
}

/// The actors' policy set a learner checkpoint holds (with the version it published last), for
/// `genepi eval`, `serve` and `drive-test`; `None` when `bytes` are not a learner checkpoint.
pub fn policy_set(bytes: &[u8], path: &Path) -> Result<Option<genepi_policy::PolicySet>> {
    let Ok((tensors, meta)) = genepi_policy::params::from_safetensors(bytes, &candle_core::Device::Cpu) else {
        return Ok(None);
    };
    // Policy files carry a `genepi` entry too, of another shape.
    let header = meta.get(META_KEY).and_then(|json| serde_json::from_str::<Header>(json).ok());
    let Some(h) = header.filter(|h| h.format == FORMAT) else { return Ok(None) };
    let training = h.training.clone();
    let (learner, version) = restore(&tensors, &meta, h, path, LearnerConfig::default())?;
    let mut set = learner.policy_set()?;
    set.version = version;
    set.training = training;
    Ok(Some(set))
}

/// Reads a saved policy to drive or serve with: a policy file (`policy.safetensors`) or a learner
/// checkpoint (`learner.safetensors`, whose actors it holds), checked to drive the road, and to read
/// observation layout `layout` when a server promises one.
pub fn load_policy(path: &Path, layout: Option<genepi_sim::Layout>) -> Result<genepi_policy::PolicySet> {
    let bytes = std::fs::read(path).map_err(Error::io(path))?;
    let refused = |problem: String| Error::PolicyFile { path: path.to_path_buf(), problem };
    let set = match policy_set(&bytes, path)? {
        Some(set) => set,
        None => genepi_policy::PolicySet::from_bytes(&bytes, &candle_core::Device::Cpu)
            .map_err(|e| refused(format!("is not a usable policy: {e}")))?,
    };
    genepi_policy::service::check_servable(&set, layout).map_err(|e| refused(e.to_string()))?;
    Ok(set)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn expect(network: &NetworkConfig, sharing: Sharing, agents: usize) -> Expected {
        Expected { network: network.clone(), sharing, agents }
    }
    use genepi_proto::Transitions;
    use genepi_proto::transitions::TransitionRef;

    fn batch() -> Transitions {
        let mut t = Transitions::with_capacity(11, 1, 16);
        for i in 0..16 {
            let o = [i as f32 * 0.05; 11];
            t.push(TransitionRef {
                observation: &o,
                action: &[0.2],
                reward: 0.5,
                discount: 0.4,
                next_observation: &o,
                agent_id: 0,
                policy_version: 0,
            })
            .unwrap();
        }
        t
    }

    /// Rewrites the checkpoint at `path` with `change` made to its tensors (and a checksum that matches:
    /// the file is intact, its content not).
    fn rewrite(path: &Path, change: impl FnOnce(&mut BTreeMap<String, candle_core::Tensor>)) {
        let bytes = std::fs::read(path).unwrap();
        let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
        let meta: BTreeMap<String, String> = header.metadata().clone().unwrap().into_iter().collect();
        let mut tensors: BTreeMap<String, candle_core::Tensor> =
            candle_core::safetensors::load_buffer(&bytes, &candle_core::Device::Cpu).unwrap().into_iter().collect();
        change(&mut tensors);
        std::fs::write(path, genepi_policy::params::to_safetensors(&tensors, &meta).unwrap()).unwrap();
    }

    /// A folder holding the checkpoint of a default one-agent learner, and the name of one of its
    /// weight tensors.
    fn saved() -> (tempfile::TempDir, String) {
        let dir = tempfile::tempdir().unwrap();
        let path = path_in(dir.path());
        let a = Learner::new(LearnerConfig::default(), NetworkConfig::default(), Sharing::Shared, 1, 5).unwrap();
        save(&a, 1, 3, None, &path).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
        let name = st.names().into_iter().find(|n| n.contains("weight")).unwrap().to_string();
        (dir, name)
    }

    #[test]
    fn a_checkpoint_with_a_nan_weight_is_refused() {
        let (dir, name) = saved();
        let path = path_in(dir.path());
        let (cfg, net) = (LearnerConfig::default(), NetworkConfig::default());
        rewrite(&path, |tensors| {
            let t = &tensors[&name];
            let mut v = t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
            v[0] = f32::NAN;
            let nan = candle_core::Tensor::from_vec(v, t.shape(), t.device()).unwrap();
            tensors.insert(name.clone(), nan);
        });
        let Err(e) = load(&path, cfg, &expect(&net, Sharing::Shared, 1)) else { panic!("NaN refused") };
        assert!(e.to_string().contains("NaN") && e.to_string().contains(&name), "{e}");
    }

    #[test]
    fn a_checkpoint_that_misses_a_tensor_is_refused_naming_its_file() {
        let (dir, name) = saved();
        let path = path_in(dir.path());
        let (cfg, net) = (LearnerConfig::default(), NetworkConfig::default());
        rewrite(&path, |tensors| {
            tensors.remove(&name);
        });
        let Err(e) = load(&path, cfg, &expect(&net, Sharing::Shared, 1)) else {
            panic!("a checkpoint missing {name} refused")
        };
        assert!(matches!(&e, Error::Checkpoint { path: p, .. } if *p == path), "{e:?}");
        assert!(e.to_string().contains("misses") && e.to_string().contains(&name), "{e}");
    }

    #[test]
    fn a_learner_checkpoint_yields_its_policy_set_and_a_policy_file_none() {
        let dir = tempfile::tempdir().unwrap();
        let path = path_in(dir.path());
        let a = Learner::new(LearnerConfig::default(), NetworkConfig::default(), Sharing::Individual, 2, 5).unwrap();
        save(&a, 2, 9, None, &path).unwrap();
        let set = policy_set(&std::fs::read(&path).unwrap(), &path).unwrap().expect("a learner checkpoint");
        assert_eq!((set.version, set.len()), (9, 2));
        let mut want = a.policy_set().unwrap();
        want.version = 9;
        assert_eq!(set.to_bytes().unwrap(), want.to_bytes().unwrap());
        assert!(policy_set(&want.to_bytes().unwrap(), &path).unwrap().is_none(), "a policy file is not one");
        assert!(policy_set(b"garbage", &path).unwrap().is_none());
    }

    #[test]
    fn a_restored_learner_continues_exactly() {
        let dir = tempfile::tempdir().unwrap();
        let path = path_in(dir.path());
        let cfg = LearnerConfig { target_update_period: 3, ..Default::default() };
        let net = NetworkConfig::default();
        let b = batch();
        let mut a = Learner::new(cfg.clone(), net.clone(), Sharing::Individual, 2, 5).unwrap();
        for _ in 0..5 {
            let k = a.next_policy();
            a.step(k, &b, None).unwrap();
        }
        save(&a, 2, 17, None, &path).unwrap();
        let (mut r, version) = load(&path, cfg.clone(), &expect(&net, Sharing::Individual, 2)).unwrap();
        assert_eq!((version, r.steps(), r.next_policy()), (17, 5, a.next_policy()));
        for _ in 0..4 {
            let k = a.next_policy();
            let x = a.step(k, &b, None).unwrap();
            let y = r.step(r.next_policy(), &b, None).unwrap();
            assert_eq!((x.policy, x.critic_loss, x.actor_loss), (y.policy, y.critic_loss, y.actor_loss));
        }
        assert_eq!(a.policy_set().unwrap().to_bytes().unwrap(), r.policy_set().unwrap().to_bytes().unwrap());
        assert!(load(&path, cfg.clone(), &expect(&net, Sharing::Shared, 2)).is_err(), "other sharing");
        // One flipped bit anywhere in the tensor data: refused, naming the checksum.
        let good = std::fs::read(&path).unwrap();
        for at in [good.len() - 1, good.len() / 2, good.len() - 1000] {
            let mut bad = good.clone();
            bad[at] ^= 0x10;
            std::fs::write(&path, &bad).unwrap();
            let Err(e) = load(&path, cfg.clone(), &expect(&net, Sharing::Individual, 2)) else {
                panic!("corrupt file refused")
            };
            assert!(e.to_string().contains("checksum"), "{e}");
        }
    }
}
