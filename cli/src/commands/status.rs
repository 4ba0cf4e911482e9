//! `genepi status URL`: one JSON object with what a learner (`Learner.Status`) or a replay shard
//! (`Replay.Info`) reports, for operators and scripts (the container fault tests read it).

use crate::access::ClientAccess;
use anyhow::{Result, anyhow};
use genepi_proto::pb::{InfoRequest, StatusRequest, learner_client::LearnerClient, replay_client::ReplayClient};
use genepi_report::status::{learner_json, replay_json};
use serde_json::Value;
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
    let args = &StatusArgs { url: genepi_run::health::with_scheme(&args.url), ..args.clone() };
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
