//! Per-agent and per-segment metrics of an episode (docs/ROAD.md), accumulated without allocation.

use serde::{Deserialize, Serialize};

/// One agent over one episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AgentMetrics {
    /// Agent slot.
    pub agent: u32,
    /// Mean reward per decision over its trip; −1 if it never entered or was still on the road at the end.
    pub score: f32,
    /// Seconds from entry to exit (or to the end of the episode).
    pub trip_time_s: f32,
    /// Collisions it was part of (0 or 1: both vehicles leave the road).
    pub collisions: u32,
    /// Mean |v − v*| over its decisions, m/s.
    pub mean_abs_speed_error: f32,
    /// Share of its decisions that ended with ER > δ.
    pub share_over_risk: f32,
    /// Minimum time to collision, s; `None` if it never closed on a leader.
    pub min_ttc_s: Option<f32>,
    /// Mean time headway while it had a leader, s; `None` if it never had one.
    pub mean_thw_s: Option<f32>,
    /// Decisions it made.
    pub decisions: u32,
    /// Its desired speed this episode, m/s.
    pub desired_speed: f32,
    /// Its accepted risk this episode.
    pub risk_threshold: f32,
    /// It entered the road.
    pub entered: bool,
    /// It left past x = L.
    pub exited: bool,
    /// Its actions that were outside [−1, 1] and clamped.
    pub clamped_actions: u32,
}

/// One segment over one episode.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SegmentMetrics {
    /// Mean speed over every vehicle and decision on the road, m/s.
    pub mean_speed: f32,
    /// Vehicles per hour past x = L.
    pub throughput_per_hour: f32,
    /// Collisions in which an agent crashed into the vehicle ahead.
    pub collisions: u32,
    /// Collisions in which a scripted vehicle (a training event) crashed into the vehicle ahead.
    #[serde(default)]
    pub scripted_collisions: u32,
    /// Episode length, s.
    pub duration_s: f32,
    /// Decisions of the segment clock.
    pub decisions: u32,
    /// Actions clamped into [−1, 1].
    pub clamped_actions: u32,
    /// Agent decisions made (one per vehicle on the road per segment decision).
    pub agent_decisions: u64,
}

/// The metrics of a finished episode.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct EpisodeMetrics {
    /// Episode counter of the segment (0 is the first).
    pub episode: u64,
    /// One entry per agent slot, in slot order.
    pub agents: Vec<AgentMetrics>,
    /// The segment.
    pub segment: SegmentMetrics,
}

impl EpisodeMetrics {
    /// Mean agent score.
    pub fn mean_score(&self) -> f32 {
        if self.agents.is_empty() {
            return 0.0;
        }
        self.agents.iter().map(|a| a.score).sum::<f32>() / self.agents.len() as f32
    }

    /// Worst agent score.
    pub fn worst_score(&self) -> f32 {
        self.agents.iter().map(|a| a.score).fold(f32::INFINITY, f32::min)
    }
}

/// Running sums of one agent in the current episode.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct AgentAccumulator {
    pub decisions: u32,
    pub reward_sum: f64,
    pub speed_error_sum: f64,
    pub over_risk: u32,
    pub min_ttc: f32,
    pub thw_sum: f64,
    pub thw_count: u32,
    pub entered_at: Option<u32>,
    pub left_at: Option<u32>,
    pub collided: bool,
    pub exited: bool,
    pub clamped: u32,
}

impl AgentAccumulator {
    pub fn new() -> Self {
        Self { min_ttc: f32::INFINITY, ..Self::default() }
    }

    /// One decision that ended in a state with speed `v`, reward `r`, and the leader's gap and speed.
    #[inline]
    pub fn record(&mut self, v: f32, desired: f32, risk_threshold: f32, r: f32, leader: Option<(f32, f32, f32)>) {
        self.decisions += 1;
        self.reward_sum += r as f64;
        self.speed_error_sum += (v - desired).abs() as f64;
        if let Some((gap, leader_speed, er)) = leader {
            if er > risk_threshold {
                self.over_risk += 1;
            }
            if v > leader_speed {
                self.min_ttc = self.min_ttc.min(gap.max(0.0) / (v - leader_speed));
            }
            if v > 0.0 {
                self.thw_sum += (gap.max(0.0) / v) as f64;
                self.thw_count += 1;
            }
        }
    }

    pub fn finish(&self, agent: u32, desired: f32, risk_threshold: f32, decision_s: f32, end: u32) -> AgentMetrics {
        let n = self.decisions.max(1) as f64;
        let left = self.exited || self.collided;
        let score =
            if self.entered_at.is_some() && left && self.decisions > 0 { (self.reward_sum / n) as f32 } else { -1.0 };
        let trip = match self.entered_at {
            Some(a) => (self.left_at.unwrap_or(end) - a) as f32 * decision_s,
            None => 0.0,
        };
        AgentMetrics {
            agent,
            score,
            trip_time_s: trip,
            collisions: self.collided as u32,
            mean_abs_speed_error: (self.speed_error_sum / n) as f32,
            share_over_risk: (self.over_risk as f64 / n) as f32,
            min_ttc_s: self.min_ttc.is_finite().then_some(self.min_ttc),
            mean_thw_s: (self.thw_count > 0).then(|| (self.thw_sum / self.thw_count as f64) as f32),
            decisions: self.decisions,
            desired_speed: desired,
            risk_threshold,
            entered: self.entered_at.is_some(),
            exited: self.exited,
            clamped_actions: self.clamped,
        }
    }
}

/// Running sums of the segment in the current episode.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct SegmentAccumulator {
    pub speed_sum: f64,
    pub speed_count: u64,
    pub exits: u32,
    pub collisions: u32,
    pub scripted_collisions: u32,
    pub clamped: u32,
    pub agent_decisions: u64,
}

impl SegmentAccumulator {
    pub fn finish(&self, decisions: u32, decision_s: f32) -> SegmentMetrics {
        let duration = decisions as f32 * decision_s;
        SegmentMetrics {
            mean_speed: if self.speed_count > 0 { (self.speed_sum / self.speed_count as f64) as f32 } else { 0.0 },
            throughput_per_hour: if duration > 0.0 { self.exits as f32 * 3600.0 / duration } else { 0.0 },
            collisions: self.collisions,
            scripted_collisions: self.scripted_collisions,
            duration_s: duration,
            decisions,
            clamped_actions: self.clamped,
            agent_decisions: self.agent_decisions,
        }
    }
}
