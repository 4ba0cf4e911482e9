//! The actor process's counters, live: the acting loop, the sender and the reporter write them, metrics
//! read them.

use std::sync::atomic::AtomicU64;

/// What an actor did.
#[derive(Debug, Default)]
pub struct ActorStats {
    /// Agent decisions.
    pub decisions: AtomicU64,
    /// Of those, the ones whose action the safety envelope lowered.
    pub enveloped: AtomicU64,
    /// Transitions stored in replay.
    pub transitions_sent: AtomicU64,
    /// Transitions dropped while replay was unreachable.
    pub transitions_dropped: AtomicU64,
    /// Episode reports delivered.
    pub reports_sent: AtomicU64,
    /// Episode reports dropped while the learner was unreachable.
    pub reports_dropped: AtomicU64,
    /// Policy version it drives with.
    pub policy_version: AtomicU64,
    /// Training episodes finished.
    pub episodes: AtomicU64,
    /// When it last switched to newer parameters (milliseconds since the Unix epoch).
    pub parameters_unix_ms: AtomicU64,
    /// Transition batches waiting for replay.
    pub pending_batches: AtomicU64,
}
