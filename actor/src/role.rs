//! The actor process: it blocks on a first parameter fetch, then follows the learner's parameter
//! stream ([`crate::parameters`]), sends its transitions to the replay shards in batches
//! ([`crate::outbox`]) and reports its finished episodes ([`crate::reporter`]). When the learner or a
//! shard goes away it keeps driving with the parameters it has, reconnects with backoff, and bounds
//! what it holds meanwhile, counting what it drops.

use crate::actor::{Actor, ActorConfig};
use crate::error::{Error, Result};
use crate::outbox::{Outbox, SenderStats, send_loop};
use crate::parameters::{ParameterSlot, subscribe};
use crate::reporter::{ReportQueue, report_loop};
use crate::stats::ActorStats;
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

/// How long a stopping actor waits for its reporter's last send.
const REPORT_FLUSH: Duration = Duration::from_secs(5);
/// How long a stopping actor sends what its outbox still holds (well inside the 60 s grace periods of
/// deploy/ and `genepi launch`).
const SEND_FLUSH: Duration = Duration::from_secs(10);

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
    // It stops on its own watch: at shutdown it first sends what the outbox holds.
    let writer = format!("{}#{:x}", cfg.id, unix_ms() ^ (u64::from(std::process::id()) << 40));
    let shards: Vec<String> = replay.shards().iter().map(|s| s.addr().to_owned()).collect();
    let (sender_stop, sender_stop_rx) = tokio::sync::watch::channel(false);
    let mut sender = {
        let (outbox, stats, replay, writer) = (outbox.clone(), stats.clone(), replay.clone(), writer.clone());
        tokio::spawn(async move {
            let counters = SenderStats {
                sent: &stats.transitions_sent,
                dropped: &stats.transitions_dropped,
                pending: &stats.pending_batches,
                account: &stats.account,
            };
            send_loop(&outbox, &replay, &writer, |k| sharing.table_name(k), counters, sender_stop_rx).await;
        })
    };

    // Reporter: episodes, decisions and the writer's account once a second (see `reporter`).
    let reporter = {
        let (reports, stats, learner, stop, id) =
            (reports.clone(), stats.clone(), learner.clone(), stop_rx.clone(), cfg.id.clone());
        let account = Some((writer.clone(), shards));
        tokio::spawn(async move { report_loop(&reports, &learner, &id, &stats, account, stop).await })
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
    // 1. The stop flag ends the acting loop after its current step (its last, short batches go to the
    //    outbox), and the notify wakes it where it waits for room in the outbox: once stopped it queues
    //    without waiting (`Outbox::put`), so it cannot hang on a replay that no longer takes batches.
    stopped.store(true, Ordering::Release);
    outbox.space.notify_all();
    // 2. The thread is joined off the runtime (its last step may take a while) ...
    let result = tokio::task::spawn_blocking(move || thread.join()).await;
    // 3. ... then the sender sends what the outbox holds while some shard takes it, for a bounded time;
    //    what is left is counted: as cut where a shard may hold it (the call in flight, batches pinned
    //    after a call that broke without an answer), else as dropped at shutdown.
    let _ = sender_stop.send(true);
    if tokio::time::timeout(SEND_FLUSH, &mut sender).await.is_err() {
        sender.abort();
        let _ = (&mut sender).await;
    }
    let (cut, left) = outbox.lock().split_transitions();
    let a = &stats.account;
    a.cut_at_shutdown.fetch_add(cut, Ordering::Relaxed);
    a.dropped_shutdown.fetch_add(left, Ordering::Relaxed);
    stats.transitions_dropped.fetch_add(cut + left, Ordering::Relaxed);
    a.complete.store(true, Ordering::Release);
    // 4. The watch stops the parameter follower and the reporter, which sends once more first (the
    //    flush, with the complete account), for a bounded time: an unreachable learner cannot hold
    //    shutdown.
    params.stop();
    let _ = tokio::time::timeout(REPORT_FLUSH, reporter).await;
    params.abort();
    tracing::info!(
        actor = %cfg.id,
        writer = %writer,
        decisions = stats.decisions.load(Ordering::Relaxed),
        generated = a.generated.load(Ordering::Relaxed),
        sent = stats.transitions_sent.load(Ordering::Relaxed),
        dropped = stats.transitions_dropped.load(Ordering::Relaxed),
        dropped_outbox = a.dropped_outbox.load(Ordering::Relaxed),
        dropped_refused = a.dropped_refused.load(Ordering::Relaxed),
        dropped_shutdown = left,
        cut_at_shutdown = cut,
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
        queue_pending(&mut actor, cfg, outbox, stats, stopped, cfg.insert_batch);
    }
    // Stopped: what is left, in shorter batches, so that every transition made is accounted for.
    queue_pending(&mut actor, cfg, outbox, stats, stopped, 1);
    Ok(())
}

/// Puts each policy's pending transitions into the outbox once there are at least `min` of them.
fn queue_pending(
    actor: &mut Actor,
    cfg: &ActorRoleConfig,
    outbox: &Outbox,
    stats: &ActorStats,
    stopped: &AtomicBool,
    min: usize,
) {
    for k in 0..actor.policy().len() {
        let n = actor.pending(k).len();
        if n == 0 || n < min {
            continue;
        }
        stats.account.generated.fetch_add(n as u64, Ordering::Release);
        let (dropped, queued) = outbox.put(k, actor.take_pending(k), cfg.max_buffered_batches, stopped);
        stats.account.dropped_outbox.fetch_add(dropped, Ordering::Relaxed);
        stats.transitions_dropped.fetch_add(dropped, Ordering::Relaxed);
        stats.pending_batches.store(queued as u64, Ordering::Relaxed);
    }
}
