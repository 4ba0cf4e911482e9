//! `genepi status URL`: one JSON object with what a learner (`Learner.Status`) or a replay shard
//! (`Replay.Info`) reports, for operators and scripts (the container fault tests read it).

use crate::access::ClientAccess;
use anyhow::{Result, anyhow};
use genepi_proto::Milestone;
use genepi_proto::pb::{InfoRequest, StatusRequest, learner_client::LearnerClient, replay_client::ReplayClient};
use serde_json::{Value, json};
use std::time::Duration;

/// Flags of `genepi status`.
#[derive(clap::Args, Debug, Clone)]
pub struct StatusArgs {
    /// The server (`http://host:port`, or `https://` with `--tls-ca`): a learner or a replay shard.
    pub url: String,
    /// Seconds to wait for the answer.
    #[arg(long, default_value_t = 5.0)]
    pub timeout_s: f64,
    /// Token (needed when the server was started with `--token-all`) and TLS.
    #[command(flatten)]
    pub access: ClientAccess,
}

/// Prints the learner's status, or, when the server is a replay shard, its tables.
pub fn run(args: &StatusArgs) -> Result<()> {
    if !(args.timeout_s.is_finite() && args.timeout_s > 0.0) {
        return Err(anyhow!("--timeout-s must be a positive number of seconds, got {}", args.timeout_s));
    }
    let timeout = Duration::from_secs_f64(args.timeout_s);
    let args = &StatusArgs { url: crate::flags::with_scheme(&args.url), ..args.clone() };
    let rt = genepi_run::runtime::current_thread()?;
    let v = rt.block_on(async {
        let peer = args.access.options()?.peer(&args.url).map_err(|e| anyhow!(e))?;
        let late = || anyhow!("{}: no answer within {} s", args.url, args.timeout_s);
        let mut learner = LearnerClient::with_interceptor(peer.channel.clone(), peer.token.clone());
        match tokio::time::timeout(timeout, learner.status(StatusRequest {})).await.map_err(|_| late())? {
            Ok(s) => return Ok::<Value, anyhow::Error>(learner_json(&s.into_inner())),
            Err(e) if e.code() != tonic::Code::Unimplemented => return Err(anyhow!("{}: {}", args.url, e.message())),
            Err(_) => {}
        }
        let mut replay = ReplayClient::with_interceptor(peer.channel, peer.token);
        let info = tokio::time::timeout(timeout, replay.info(InfoRequest {}))
            .await
            .map_err(|_| late())?
            .map_err(|e| anyhow!("{}: {}", args.url, e.message()))?;
        Ok(replay_json(&info.into_inner()))
    })?;
    println!("{v}");
    Ok(())
}

fn learner_json(s: &genepi_proto::pb::StatusResponse) -> Value {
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

fn replay_json(info: &genepi_proto::pb::InfoResponse) -> Value {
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
