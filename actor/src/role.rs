//! The actor process: it blocks on a first parameter fetch, then follows the learner's parameter
//! stream ([`crate::parameters`]), sends its transitions to the replay shards in batches
//! ([`crate::outbox`]) and reports its finished episodes ([`crate::reporter`]). When the learner or a
//! shard goes away it keeps driving with the parameters it has, reconnects with backoff, and bounds
//! what it holds meanwhile, counting what it drops.
//!
//! The evaluator process is [`crate::evaluator_role`]; its items are re-exported here, as are the
//! parameter helpers, so that `role::*` paths keep naming every process-level item.

use crate::actor::{Actor, ActorConfig};
use crate::error::{Error, Result};
use crate::outbox::{Outbox, SenderStats, send_loop};
use crate::parameters::subscribe;
use crate::reporter::{ReportQueue, report_loop};
use crate::threads::{on_one_core, panic_message};
use crate::wire::episode_to_proto;
use genepi_policy::PolicySet;
use genepi_proto::access::Peer;
use genepi_proto::pb;
use genepi_replay::ShardedClient;
use genepi_sim::SegmentConfig;
use std::future::Future;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

pub use crate::evaluator_role::{EvaluatorRoleConfig, EvaluatorStats, run_evaluator};
pub use crate::parameters::{ParameterSlot, first_parameters, follow_parameters};
pub use crate::stats::ActorStats;

/// How long a stopping actor waits for its reporter's last send.
const REPORT_FLUSH: Duration = Duration::from_secs(5);

/// Settings of an actor process.
#[derive(Debug, Clone)]
pub struct ActorRoleConfig {
    /// Its name in logs and reports (`actor-0`).
    pub id: String,
    /// Acting settings.
    pub actor: ActorConfig,
    /// What its segments look like.
    pub segment: SegmentConfig,
    /// Global id of its first agent.
    pub first_agent: u32,
    /// Agents it drives.
    pub agents: usize,
    /// Seed of its roads and noise.
    pub seed: u64,
    /// Transitions per insert.
    pub insert_batch: usize,
    /// Batches it holds while replay is unreachable; beyond, the oldest are dropped (and counted).
    pub max_buffered_batches: usize,
    /// Episode reports it holds while the learner is unreachable.
    pub max_buffered_reports: usize,
    /// Its counters, live (for metrics); [`run_actor`] returns them too.
    pub stats: Arc<ActorStats>,
}

/// Transitions an actor gathers per policy before one insert, when nothing says otherwise (the run
/// config's `run.insert_batch` defaults to it).
pub const DEFAULT_INSERT_BATCH: usize = 16;

impl ActorRoleConfig {
    /// An actor for `agents` agents from `first_agent`, with insert and buffer defaults.
    pub fn new(
        id: &str,
        actor: ActorConfig,
        segment: SegmentConfig,
        first_agent: u32,
        agents: usize,
        seed: u64,
    ) -> Self {
        Self {
            id: id.into(),
            actor,
            segment,
            first_agent,
            agents,
            seed,
            insert_batch: DEFAULT_INSERT_BATCH,
            max_buffered_batches: 16,
            max_buffered_reports: 256,
            stats: Arc::default(),
        }
    }
}

/// Milliseconds since the Unix epoch.
pub fn unix_ms() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_millis() as u64)
}

/// Runs an actor until `shutdown`: returns its counters.
pub async fn run_actor(
    cfg: ActorRoleConfig,
    learner: Peer,
    replay: ShardedClient,
    shutdown: impl Future<Output = ()> + Send,
) -> Result<Arc<ActorStats>> {
    let stats = cfg.stats.clone();
    tokio::pin!(shutdown);
    let Some((first, params)) = subscribe(&learner, &cfg.id, shutdown.as_mut()).await? else { return Ok(stats) };
    let (slot, stop_rx) = (params.slot.clone(), params.stop.clone());
    tracing::info!(actor = %cfg.id, version = first.version, agents = cfg.agents, "first parameters received; driving");
    let sharing = first.sharing();
    let outbox = Arc::new(Outbox::new());
    let reports = Arc::new(ReportQueue::new(cfg.max_buffered_reports));
    let stopped = Arc::new(AtomicBool::new(false));

    // Sender: oldest batch first, each transition stored once (see `outbox`). The writer id is new
    // with every start, so that a restarted actor's sequence numbers are never mistaken for resends.
    let sender = {
        let (outbox, stats, replay, stop) = (outbox.clone(), stats.clone(), replay.clone(), stop_rx.clone());
        let writer = format!("{}#{:x}", cfg.id, unix_ms() ^ (u64::from(std::process::id()) << 40));
        tokio::spawn(async move {
            let counters = SenderStats {
                sent: &stats.transitions_sent,
                dropped: &stats.transitions_dropped,
                pending: &stats.pending_batches,
            };
            send_loop(&outbox, &replay, &writer, |k| sharing.table_name(k), counters, stop).await;
        })
    };

    // Reporter: episodes and decisions once a second (see `reporter`).
    let reporter = {
        let (reports, stats, learner, stop, id) =
            (reports.clone(), stats.clone(), learner.clone(), stop_rx.clone(), cfg.id.clone());
        tokio::spawn(async move { report_loop(&reports, &learner, &id, &stats, stop).await })
    };

    // The acting thread, on one core.
    let thread = {
        let (cfg, outbox, reports, stats, slot, stopped) =
            (cfg.clone(), outbox.clone(), reports.clone(), stats.clone(), slot.clone(), stopped.clone());
        let name = cfg.id.clone();
        std::thread::Builder::new()
            .name(name.clone())
            .spawn(move || {
                on_one_core(&cfg.id, || acting_loop(&cfg, first, &slot, &outbox, &reports, &stats, &stopped))
            })
            .map_err(|e| Error::thread(name, format!("could not start: {e}")))?
    };

    shutdown.await;
    // The order matters:
    // 1. The stop flag ends the acting loop after its current step, and the notify wakes it where it
    //    waits for room in the outbox: once stopped it drops the oldest batch instead of waiting
    //    (`Outbox::put`), so it cannot hang on a replay that no longer takes batches.
    stopped.store(true, Ordering::Release);
    outbox.space.notify_all();
    // 2. The watch stops the sender between calls, the parameter follower, and the reporter, which
    //    sends once more first (the flush). It runs while the thread finishes its last step: episodes of
    //    that step may miss the flush.
    params.stop();
    // 3. The thread is joined off the runtime (its last step may take a while) ...
    let result = tokio::task::spawn_blocking(move || thread.join()).await;
    // 4. ... and the flush gets a bounded time, so that an unreachable learner cannot hold shutdown.
    let _ = tokio::time::timeout(REPORT_FLUSH, reporter).await;
    // 5. The sender and follower are aborted, and only then is what is left in the outbox counted as
    //    dropped: a sender still running could settle a batch as sent after it was counted. (A call cut
    //    in flight leaves its batches in the outbox: counted dropped, though the shard may hold them.)
    sender.abort();
    params.abort();
    let dropped_now = outbox.lock().transitions();
    stats.transitions_dropped.fetch_add(dropped_now, Ordering::Relaxed);
    tracing::info!(
        actor = %cfg.id,
        decisions = stats.decisions.load(Ordering::Relaxed),
        sent = stats.transitions_sent.load(Ordering::Relaxed),
        dropped = stats.transitions_dropped.load(Ordering::Relaxed),
        reports_dropped = stats.reports_dropped.load(Ordering::Relaxed),
        "actor stopped"
    );
    match result {
        Ok(Ok(r)) => r.map(|_| stats),
        Ok(Err(panic)) => Err(Error::thread(&cfg.id, panic_message(panic.as_ref()))),
        Err(join) => Err(Error::thread(&cfg.id, format!("could not be joined: {join}"))),
    }
}

/// The acting thread: steps the actor with the newest parameters until `stopped`, queueing finished
/// episodes for the reporter and full transition batches for the sender.
fn acting_loop(
    cfg: &ActorRoleConfig,
    first: PolicySet,
    slot: &ParameterSlot,
    outbox: &Outbox,
    reports: &ReportQueue,
    stats: &ActorStats,
    stopped: &AtomicBool,
) -> Result<()> {
    let mut actor = Actor::new(cfg.actor.clone(), &cfg.segment, cfg.first_agent, cfg.agents, first, cfg.seed)?;
    stats.policy_version.store(actor.policy().version, Ordering::Relaxed);
    stats.parameters_unix_ms.store(unix_ms(), Ordering::Relaxed);
    while !stopped.load(Ordering::Acquire) {
        if slot.version() != actor.policy().version {
            actor.set_policy(slot.latest().as_ref().clone())?;
            stats.policy_version.store(actor.policy().version, Ordering::Relaxed);
            stats.parameters_unix_ms.store(unix_ms(), Ordering::Relaxed);
        }
        let made = actor.step()?;
        stats.decisions.fetch_add(made as u64, Ordering::Relaxed);
        stats.enveloped.store(actor.enveloped(), Ordering::Relaxed);
        for m in actor.take_episodes() {
            stats.episodes.fetch_add(1, Ordering::Relaxed);
            let dropped = reports.push(pb::EpisodeReport {
                source: cfg.id.clone(),
                policy_version: actor.policy().version,
                episode: Some(episode_to_proto(&m)),
                ..Default::default()
            });
            stats.reports_dropped.fetch_add(dropped, Ordering::Relaxed);
        }
        for k in 0..actor.policy().len() {
            if actor.pending(k).len() < cfg.insert_batch {
                continue;
            }
            let (dropped, queued) = outbox.put(k, actor.take_pending(k), cfg.max_buffered_batches, stopped);
            stats.transitions_dropped.fetch_add(dropped, Ordering::Relaxed);
            stats.pending_batches.store(queued as u64, Ordering::Relaxed);
        }
    }
    Ok(())
}
