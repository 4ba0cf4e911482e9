//! Episode reports on their way to the learner: the bounded [`ReportQueue`] between the acting thread
//! and the reporter task, the task itself ([`report_loop`]), and the one `ReportEpisodes` call that
//! actors and the evaluator make.

use crate::parameters::learner_client;
use crate::stats::ActorStats;
use genepi_proto::access::Peer;
use genepi_proto::pb;
use std::collections::VecDeque;
use std::sync::atomic::Ordering;
use std::sync::{Mutex, MutexGuard, PoisonError};
use std::time::Duration;

/// How long one `ReportEpisodes` call may take.
const REPORT_TIMEOUT: Duration = Duration::from_secs(10);

/// How often the reporter sends what has finished.
const REPORT_EVERY: Duration = Duration::from_secs(1);

/// Sends `reports` to the learner in one `ReportEpisodes` call.
pub async fn send_reports(channel: &Peer, reports: Vec<pb::EpisodeReport>) -> std::result::Result<(), tonic::Status> {
    let mut c = learner_client(channel);
    let mut req = tonic::Request::new(tokio_stream::iter(reports));
    req.set_timeout(REPORT_TIMEOUT);
    c.report_episodes(req).await.map(|_| ())
}

/// Episode reports waiting for the learner, oldest first, at most `cap` of them: past the bound the
/// oldest are dropped, and every call that drops says how many (the caller counts them).
#[derive(Debug)]
pub struct ReportQueue {
    queue: Mutex<VecDeque<pb::EpisodeReport>>,
    cap: usize,
}

impl ReportQueue {
    /// An empty queue of at most `cap` reports.
    pub fn new(cap: usize) -> Self {
        Self { queue: Mutex::default(), cap }
    }

    fn lock(&self) -> MutexGuard<'_, VecDeque<pb::EpisodeReport>> {
        self.queue.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// Drops the oldest reports beyond the bound; returns how many.
    fn trim(&self, q: &mut VecDeque<pb::EpisodeReport>) -> u64 {
        let over = q.len().saturating_sub(self.cap);
        q.drain(..over);
        over as u64
    }

    /// Queues `report` behind the others; returns how many of the oldest were dropped to keep the bound.
    #[must_use]
    pub fn push(&self, report: pb::EpisodeReport) -> u64 {
        let mut q = self.lock();
        q.push_back(report);
        self.trim(&mut q)
    }

    /// Takes every queued report, oldest first.
    pub fn take_all(&self) -> Vec<pb::EpisodeReport> {
        self.lock().drain(..).collect()
    }

    /// Puts `reports` (taken, then not delivered) back ahead of those queued since, in their order;
    /// returns how many of the oldest were dropped to keep the bound.
    #[must_use]
    pub fn put_back(&self, reports: Vec<pb::EpisodeReport>) -> u64 {
        let mut q = self.lock();
        for r in reports.into_iter().rev() {
            q.push_front(r);
        }
        self.trim(&mut q)
    }

    /// Reports queued.
    pub fn len(&self) -> usize {
        self.lock().len()
    }

    /// Whether none is queued.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// Sends the queued episodes, with a line of the decisions made since the last delivered report, once
/// a second as `source`, until `stop` turns true; then sends once more (the flush) and returns.
/// Episodes that did not get through go back to the queue; the decision count goes with the next
/// line. It reads `stats`' decisions and policy version, and counts the reports sent and dropped. With
/// `account` (the writer id and the shards' addresses) each line carries the writer's account.
pub async fn report_loop(
    queue: &ReportQueue,
    learner: &Peer,
    source: &str,
    stats: &ActorStats,
    account: Option<(String, Vec<String>)>,
    mut stop: tokio::sync::watch::Receiver<bool>,
) {
    let (mut reported_decisions, mut reported_enveloped) = (0u64, 0u64);
    loop {
        let done = tokio::select! {
            _ = tokio::time::sleep(REPORT_EVERY) => false,
            _ = stop.wait_for(|s| *s) => true,
        };
        let decisions = stats.decisions.load(Ordering::Relaxed);
        let enveloped = stats.enveloped.load(Ordering::Relaxed);
        let mut batch = queue.take_all();
        let episodes = batch.len() as u64;
        batch.push(pb::EpisodeReport {
            source: source.to_owned(),
            policy_version: stats.policy_version.load(Ordering::Relaxed),
            decisions: decisions - reported_decisions,
            enveloped: enveloped.saturating_sub(reported_enveloped),
            account: account.as_ref().map(|(writer, shards)| stats.account.to_proto(writer, shards)),
            ..Default::default()
        });
        match send_reports(learner, batch.clone()).await {
            Ok(()) => {
                (reported_decisions, reported_enveloped) = (decisions, enveloped);
                stats.reports_sent.fetch_add(episodes, Ordering::Relaxed);
            }
            Err(_) => {
                // Keep the episodes (bounded), not the decision count line.
                batch.pop();
                stats.reports_dropped.fetch_add(queue.put_back(batch), Ordering::Relaxed);
            }
        }
        if done {
            return;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn report(n: u64) -> pb::EpisodeReport {
        pb::EpisodeReport { decisions: n, ..Default::default() }
    }

    fn decisions(q: &ReportQueue) -> Vec<u64> {
        let all = q.take_all();
        let d = all.iter().map(|r| r.decisions).collect();
        assert_eq!(q.put_back(all), 0);
        d
    }

    #[test]
    fn the_bound_drops_the_oldest_and_counts_them() {
        let q = ReportQueue::new(3);
        let dropped: u64 = (0..5).map(|n| q.push(report(n))).sum();
        assert_eq!((dropped, decisions(&q)), (2, vec![2, 3, 4]));
        // Taken reports that did not get through go back ahead of the newer ones; the oldest go first.
        let taken = q.take_all();
        assert!(q.is_empty());
        assert_eq!(q.push(report(5)), 0);
        assert_eq!(q.put_back(taken), 1);
        assert_eq!(decisions(&q), [3, 4, 5]);
        assert_eq!(q.len(), 3);
    }
}
