//! [`Backoff`]: the exponential wait between retries that every genepi client and supervisor uses.

use std::time::Duration;

/// Exponential backoff between retries: `initial` after the first failure, doubling with each further
/// one, never more than `max`; a success resets it. [`Backoff::default`] is 100 ms doubling to 5 s
/// (replay shards, the learner's parameter stream); `Backoff::new(500 ms, 10 s)` is a supervisor's
/// restart delay.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Backoff {
    initial: Duration,
    max: Duration,
    failures: u32,
}

/// The first wait of [`Backoff::default`].
pub const DEFAULT_INITIAL: Duration = Duration::from_millis(100);
/// The longest wait of [`Backoff::default`].
pub const DEFAULT_MAX: Duration = Duration::from_secs(5);

impl Default for Backoff {
    fn default() -> Self {
        Self::new(DEFAULT_INITIAL, DEFAULT_MAX)
    }
}

impl Backoff {
    /// Waits of `initial`, doubling per failure up to `max` (a `max` below `initial` caps every wait).
    pub const fn new(initial: Duration, max: Duration) -> Self {
        Self { initial, max, failures: 0 }
    }

    /// The wait before the next retry (and counts the failure).
    pub fn next_wait(&mut self) -> Duration {
        self.failures = self.failures.saturating_add(1);
        self.wait()
    }

    /// The wait the last failure called for (zero before any failure).
    pub fn wait(&self) -> Duration {
        if self.failures == 0 {
            return Duration::ZERO;
        }
        // Doubling stops at the cap (any duration reaches `Duration::MAX` within 128 doublings), so the
        // factor never overflows and a long outage costs no more than a short one.
        let mut wait = self.initial;
        for _ in 1..self.failures.min(128) {
            if wait >= self.max {
                break;
            }
            wait = wait.saturating_mul(2);
        }
        wait.min(self.max)
    }

    /// Failures since the last success.
    pub fn failures(&self) -> u32 {
        self.failures
    }

    /// After a success: the next failure waits the shortest time again.
    pub fn reset(&mut self) {
        self.failures = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn waits(b: &mut Backoff, n: usize) -> Vec<u64> {
        (0..n).map(|_| b.next_wait().as_millis() as u64).collect()
    }

    #[test]
    fn doubles_to_the_cap_and_resets() {
        let mut b = Backoff::default();
        assert_eq!(b.wait(), Duration::ZERO);
        assert_eq!(waits(&mut b, 9), [100, 200, 400, 800, 1600, 3200, 5000, 5000, 5000]);
        assert_eq!(b.failures(), 9);
        b.reset();
        assert_eq!((b.failures(), b.next_wait()), (0, Duration::from_millis(100)));
    }

    #[test]
    fn other_bounds() {
        // A supervisor's restarts: 0.5 s doubling to 10 s.
        let mut b = Backoff::new(Duration::from_millis(500), Duration::from_secs(10));
        assert_eq!(waits(&mut b, 7), [500, 1000, 2000, 4000, 8000, 10_000, 10_000]);
        let mut capped = Backoff::new(Duration::from_secs(3), Duration::from_secs(1));
        assert_eq!(waits(&mut capped, 2), [1000, 1000]);
        // Many failures neither overflow nor take long.
        let mut long = Backoff::new(Duration::from_nanos(1), Duration::MAX);
        for _ in 0..200 {
            long.next_wait();
        }
        assert!(long.wait() >= Duration::from_secs(1 << 40));
    }
}
