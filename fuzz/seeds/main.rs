//! Writes the seed inputs of the fuzz targets into `fuzz/corpus/<target>/`: one well-formed input of
//! each kind a target reads, from which libFuzzer mutates (docs/BENCHMARKS.md, "Reliability").
//!
//! `cargo run --release --manifest-path fuzz/Cargo.toml --bin seeds`

use genepi_policy::{NetworkConfig, PolicySet, Sharing};
use genepi_proto::pb;
use genepi_replay::RateLimiterConfig;
use prost::Message;
use std::path::{Path, PathBuf};

#[path = "../../tests/it/transitions.rs"]
mod transitions;

type Result<T> = std::result::Result<T, Box<dyn std::error::Error>>;


/// One input of the `requests` target: its kind byte, then the message.
fn request(kind: u8, message: impl Message) -> Vec<u8> {
    [vec![kind], message.encode_to_vec()].concat()
}

fn seeds(scratch: &Path) -> Result<Vec<(&'static str, &'static str, Vec<u8>)>> {
    let mut out = Vec::new();
    let mut b = transitions::transitions(4, 0).to_proto("shared");
    (b.writer, b.sequence, b.offset) = ("actor-0#1".into(), 3, 0);
    out.push(("requests", "insert", request(0, b)));
    let up = pb::UpdatePrioritiesRequest { table: "shared".into(), key: vec![0, 1], priority: vec![0.0, 2.5] };
    out.push(("requests", "priorities", request(1, up)));
    let ev = pb::EvaluationReport {
        mean_score: 0.95,
        seed_mean_score: vec![0.95; 5],
        seed_collisions: vec![0; 5],
        follower_mean_risk: vec![0.5, f32::NAN],
        milestones: vec![genepi_proto::Milestone::Converged.name().into()],
        milestone_policy: vec![1],
        ..Default::default()
    };
    let r = pb::EpisodeReport { source: "evaluator".into(), evaluation: Some(ev), decisions: 3, ..Default::default() };
    out.push(("requests", "report", request(2, r)));
    let d = pb::DriverState {
        speed: 20.0,
        desired_speed: 30.0,
        risk_threshold: 1.5,
        zone_speeds: vec![25.0, 30.0],
        leaders: vec![pb::Leader { gap: 15.0, speed: 0.0 }, pb::Leader { gap: 40.0, speed: 10.0 }],
        speed_limit: Some(36.11),
    };
    out.push(("requests", "act", request(3, pb::ActRequest { drivers: vec![d; 2] })));
    // observe: two counts (zones, leaders) as raw bits, then speed, desired speed, δ, four zones, two
    // leaders' gap and speed, the speed limit.
    let floats = [
        f32::from_bits(2),
        f32::from_bits(2),
        20.0,
        30.0,
        1.5,
        25.0,
        30.0,
        0.0,
        0.0,
        15.0,
        0.0,
        40.0,
        10.0,
        0.0,
        36.11,
    ];
    out.push(("observe", "follower", floats.iter().flat_map(|f| f.to_le_bytes()).collect()));
    let small = NetworkConfig { hidden: 8, layers: 2, atoms: 5, ..Default::default() };
    let set = PolicySet::init(&small, Sharing::Shared, 2, 1, &candle_core::Device::Cpu)?;
    out.push(("policy_file", "small", set.to_bytes()?));
    let l = genepi_learner::learner::Learner::new(Default::default(), small, Sharing::Shared, 1, 1)?;
    let path = scratch.join("learner.safetensors");
    genepi_learner::checkpoint::save(&l, 1, 2, None, &path)?;
    out.push(("learner_checkpoint", "small", std::fs::read(&path)?));
    let cfg =
        genepi_replay::TableConfig { capacity: 64, rate_limiter: RateLimiterConfig::min_size(1), ..Default::default() };
    let t = genepi_replay::Table::new(cfg, 1)?;
    t.insert(&transitions::transitions(10, 0), None)?;
    let path = scratch.join("table.replay");
    genepi_replay::checkpoint::write(&t, &path)?;
    out.push(("replay_checkpoint", "ten-items", std::fs::read(&path)?));
    Ok(out)
}

fn main() -> Result<()> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("corpus");
    let scratch: PathBuf = std::env::temp_dir().join(format!("genepi-fuzz-seeds-{}", std::process::id()));
    std::fs::create_dir_all(&scratch)?;
    let made = seeds(&scratch);
    std::fs::remove_dir_all(&scratch)?;
    for (target, name, bytes) in made? {
        let dir = root.join(target);
        std::fs::create_dir_all(&dir)?;
        std::fs::write(dir.join(name), &bytes)?;
        println!("{}: {} bytes", dir.join(name).display(), bytes.len());
    }
    Ok(())
}
