//! The scenarios the project ships (docs/ROAD.md): a scenario turns a base segment config into the one to run.

use crate::config::SegmentConfig;
use crate::dist::Dist;
use crate::error::Error;
use crate::events::EventsConfig;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// A shipped scenario.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Scenario {
    /// N agents, motivations from the configured distributions, the configured training events.
    Default,
    /// The paper's plain road: the default without training events (Table 2 as the paper ran it).
    Paper,
    /// Paper Figure 7: a 6 km road, 5 agents, each preferring a higher speed than the one ahead;
    /// δ = 1.5 for the leader and 2.0, 1.8, 1.6, 1.4 for the followers.
    Heterogeneity,
    /// Paper Figure 8: the heterogeneity road and speeds, with accepted risks drawn from U[2, 3]
    /// instead of the trained U[1, 2] (followers must catch up for their risk to show).
    Genericity,
    /// The default road driven by IDM vehicles (the human-driver reference).
    Idm,
    /// A standing queue and its discharge: a vehicle stands at 1.2 km from the start for 150 s while 20
    /// agents (by default) arrive and queue behind it, then drives off at 1.5 m/s² to 25 m/s; the
    /// standstill gaps and each follower's start delay behind the vehicle ahead are its readings.
    Queue,
}

/// Heterogeneity, genericity and free-road checks run on the plain road: events would hide the
/// motivations they read.
fn plain(c: &mut SegmentConfig) {
    c.traffic.events = EventsConfig::off();
}

/// Desired-speed factors of the heterogeneity scenario, front vehicle first: limit × (0.9 + 0.04·k).
pub const HETEROGENEITY_SPEED_FACTORS: [f64; 5] = [0.90, 0.94, 0.98, 1.02, 1.06];
/// Accepted risks of the heterogeneity scenario, front vehicle first.
pub const HETEROGENEITY_RISK: [f64; 5] = [1.5, 2.0, 1.8, 1.6, 1.4];
/// The queue scenario: where the head of the queue stands (m from the entry) and for how long (s).
pub const QUEUE_POSITION_M: f64 = 1200.0;
/// See [`QUEUE_POSITION_M`].
pub const QUEUE_STANDS_S: f64 = 150.0;
/// Agents of the queue scenario unless `--agents` says otherwise.
pub const QUEUE_AGENTS: usize = 20;

/// Road length of the heterogeneity scenario (2 km is too short for followers to catch up), m.
pub const HETEROGENEITY_LENGTH_M: f32 = 6000.0;

impl Scenario {
    /// Every shipped scenario.
    pub const ALL: [Scenario; 6] = [
        Scenario::Default,
        Scenario::Paper,
        Scenario::Heterogeneity,
        Scenario::Genericity,
        Scenario::Idm,
        Scenario::Queue,
    ];

    /// Its name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Scenario::Default => "default",
            Scenario::Paper => "paper",
            Scenario::Heterogeneity => "heterogeneity",
            Scenario::Genericity => "genericity",
            Scenario::Idm => "idm",
            Scenario::Queue => "queue",
        }
    }

    /// Whether IDM drives it rather than a policy.
    pub fn is_idm(self) -> bool {
        self == Scenario::Idm
    }

    /// The config this scenario runs, derived from `base` (the training road), with `vehicles` agents
    /// (the heterogeneity and genericity scenarios always have 5).
    pub fn config(self, base: &SegmentConfig, vehicles: usize) -> SegmentConfig {
        let mut c = base.clone();
        c.traffic.vehicles = vehicles;
        match self {
            Scenario::Default | Scenario::Idm => {}
            Scenario::Paper => plain(&mut c),
            Scenario::Heterogeneity | Scenario::Genericity => {
                plain(&mut c);
                c.road.length_m = HETEROGENEITY_LENGTH_M;
                c.traffic.vehicles = HETEROGENEITY_RISK.len();
                c.motivation.desired_speed_factor = Dist::PerAgent { values: HETEROGENEITY_SPEED_FACTORS.to_vec() };
                c.motivation.risk_threshold = if self == Scenario::Genericity {
                    Dist::uniform(2.0, 3.0)
                } else {
                    Dist::PerAgent { values: HETEROGENEITY_RISK.to_vec() }
                };
            }
            Scenario::Queue => {
                plain(&mut c);
                let s = &mut c.traffic.events.stopped_vehicle;
                (s.probability, s.count) = (1.0, 1);
                s.position_m = Dist::fixed(QUEUE_POSITION_M);
                s.appear_at_s = Dist::fixed(0.0);
                s.duration_s = Dist::fixed(QUEUE_STANDS_S);
                s.resume_speed = Dist::fixed(25.0);
                s.resume_acceleration = Dist::fixed(1.5);
                // Nobody stands for the whole episode's standstill limit: the queue forms and waits.
                c.episode.standstill_limit_s = c.episode.standstill_limit_s.max(QUEUE_STANDS_S as f32 + 60.0);
                c.episode.max_decisions = c.episode.max_decisions.max(1200);
            }
        }
        c
    }
}

/// A single agent on the `base` road with fixed motivations: the free-road discrimination check.
pub fn free_road(
    base: &SegmentConfig,
    desired_speed_factor: f64,
    risk_threshold: f64,
    initial_speed: f64,
) -> SegmentConfig {
    let mut c = base.clone();
    plain(&mut c);
    c.traffic.vehicles = 1;
    c.traffic.initial_speed = Dist::fixed(initial_speed);
    c.motivation.desired_speed_factor = Dist::fixed(desired_speed_factor);
    c.motivation.risk_threshold = Dist::fixed(risk_threshold);
    c
}

impl fmt::Display for Scenario {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Scenario {
    type Err = Error;

    fn from_str(s: &str) -> Result<Self, Error> {
        Scenario::ALL.into_iter().find(|c| c.name() == s).ok_or_else(|| Error::UnknownScenario(s.to_owned()))
    }
}
