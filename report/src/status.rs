//! What `genepi status` prints: a learner's `Learner.Status` or a replay shard's `Replay.Info` as one
//! JSON object, for operators and scripts (the container fault tests read it).

use genepi_proto::Milestone;
use genepi_proto::pb::{InfoResponse, StatusResponse};
use serde_json::{Value, json};

/// A learner's status; each milestone under its name (`null`: not judged yet).
pub fn learner_json(s: &StatusResponse) -> Value {
    let eval = s.latest_evaluation.as_ref().map(|e| {
        let mut v = json!({
            "policy_version": e.policy_version,
            "learner_step": e.learner_step,
            "mean_score": e.mean_score,
            "worst_score": e.worst_score,
            "collisions": e.collisions,
        });
        with_milestones(
            &mut v,
            [(Milestone::Discriminated, json!(e.discriminated)), (Milestone::Qualified, json!(e.qualified))],
        );
        v
    });
    let mut v = json!({
        "server": "learner",
        "learner_step": s.learner_step,
        "policy_version": s.policy_version,
        "steps_per_second": s.steps_per_second,
        "elapsed_s": s.elapsed_s,
        "decisions": s.decisions,
        "shards": s.shards.iter().map(|h| json!({
            "address": h.address,
            "reachable": h.reachable,
            "size": h.size,
            "inserted": h.inserted,
            "sampled": h.sampled,
        })).collect::<Vec<_>>(),
        "latest_evaluation": eval,
    });
    with_milestones(
        &mut v,
        [(Milestone::Converged, json!(s.converged)), (Milestone::Discriminated, json!(s.discriminated))],
    );
    v
}

/// Adds whether each milestone was reached (`null`: not judged) to the JSON object `v`, under the
/// milestone's name.
fn with_milestones<const N: usize>(v: &mut Value, reached: [(Milestone, Value); N]) {
    if let Some(map) = v.as_object_mut() {
        for (m, r) in reached {
            map.insert(m.name().to_owned(), r);
        }
    }
}

/// A shard's tables, and the items it holds in all.
pub fn replay_json(info: &InfoResponse) -> Value {
    let tables: Vec<Value> = info
        .tables
        .iter()
        .map(|t| {
            json!({
                "name": t.name,
                "capacity": t.capacity,
                "size": t.size,
                "inserted": t.inserted,
                "sampled": t.sampled,
                "removed": t.removed,
                "sampler": t.sampler,
                "rejected_batches": t.rejected_batches,
                "duplicates": t.duplicates,
            })
        })
        .collect();
    let items: u64 = info.tables.iter().map(|t| t.size).sum();
    json!({ "server": "replay", "items": items, "tables": tables })
}
