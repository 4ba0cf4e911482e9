//! What a segment reports: each agent's [`Outcome`] of a step and how its decision [`End`]ed, the
//! step's [`StepInfo`], and the [`VehicleView`]s a trajectory recorder reads.

use crate::observation::{OBS_DIM, Observation};
use crate::script::ScriptKind;

/// How an agent's decision ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum End {
    /// Still on the road: the next observation is where it acts next.
    Continue,
    /// Crashed into its leader: no bootstrap (discount 0).
    Terminated,
    /// Left the road by exit, by being hit, or by the end of the episode: bootstrap from the next
    /// observation.
    Truncated,
}

/// What one agent slot got from one [`Segment::step`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Outcome {
    /// The agent was on the road and its action was applied. When false, the other fields mean nothing.
    pub acted: bool,
    /// Reward of the decision.
    pub reward: f32,
    /// How the decision ended.
    pub end: End,
    /// Observation after the decision (for a truncation: the state to bootstrap from).
    pub next_observation: Observation,
}

impl Outcome {
    /// What a slot that did not act gets.
    pub(crate) const NONE: Outcome =
        Outcome { acted: false, reward: 0.0, end: End::Continue, next_observation: [0.0; OBS_DIM] };
}

/// Summary of one [`Segment::step`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StepInfo {
    /// Agents whose action was applied.
    pub acted: usize,
    /// The episode ended in this step; its metrics are in [`Segment::last_episode`] and the segment has
    /// already reset (its first vehicle is on the road).
    pub episode_ended: bool,
}

/// A vehicle on the road, as a trajectory recorder sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleView {
    /// Agent slot.
    pub agent: u32,
    /// Position of its front, m from the entry.
    pub x: f32,
    /// Speed, m/s.
    pub speed: f32,
    /// Acceleration commanded for the last decision, m/s².
    pub acceleration: f32,
    /// Evaluated risk towards its leader; `None` without one.
    pub evaluated_risk: Option<f32>,
    /// v*, m/s.
    pub desired_speed: f32,
    /// δ (0 for a scripted vehicle).
    pub risk_threshold: f32,
    /// `Some(kind)` for a scripted, non-learning vehicle of a training event (its `agent` is a slot after
    /// the agents').
    pub scripted: Option<ScriptKind>,
}
