//! Scripted vehicles at run time: which training events an episode draws ([`EpisodeEvents`]), each
//! scripted vehicle's speed plan ([`Script`]: cruise, brake, hold, resume) and the tracking acceleration
//! that follows it. The families and their chances are configured in [`crate::events`].

use crate::dist::Dist;
use crate::events::EventsConfig;
use rand::Rng;
use serde::{Deserialize, Serialize};

/// What a scripted vehicle is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ScriptKind {
    /// A vehicle that brakes hard now and then.
    HardBraking,
    /// A vehicle standing on the lane for a while.
    Stopped,
    /// A slow vehicle.
    Slow,
    /// A stop-and-go wave leader.
    StopAndGo,
}

impl ScriptKind {
    /// Its name in metrics and recordings.
    pub fn name(self) -> &'static str {
        match self {
            ScriptKind::HardBraking => "hard_braking",
            ScriptKind::Stopped => "stopped_vehicle",
            ScriptKind::Slow => "slow_vehicle",
            ScriptKind::StopAndGo => "stop_and_go",
        }
    }
}

/// The speed plan of one scripted vehicle in one episode: a target speed and the rates to reach it,
/// changed at phase ends. Its parameters are drawn when the episode starts (and, for the repeating
/// families, again at each cycle) from the events' own random stream.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Script {
    pub kind: ScriptKind,
    /// Entry (or appearance) speed, m/s.
    pub initial_speed: f32,
    /// Queue position as a fraction (queued kinds).
    pub queue_position: f32,
    /// Stopped vehicles: front position and earliest appearance time.
    pub position_m: f32,
    pub appear_at_s: f32,
    /// Target speed of the current phase, m/s.
    pub target: f32,
    /// Largest acceleration and deceleration towards the target, m/s² (both positive).
    pub accel: f32,
    pub decel: f32,
    /// Episode time at which the current phase ends, s.
    pub phase_end_s: f32,
    /// Phase counter (meaning per kind).
    pub phase: u8,
    /// The cruise (or high) speed, m/s.
    pub cruise: f32,
}

impl Script {
    /// The plan's first phase for a vehicle entering (or appearing) at time `now_s`.
    pub fn start(&mut self, cfg: &EventsConfig, now_s: f32, rng: &mut impl Rng) {
        self.phase = 0;
        match self.kind {
            ScriptKind::HardBraking => {
                self.target = self.cruise;
                (self.accel, self.decel) = (1.0, 3.0);
                self.phase_end_s = now_s + draw(&cfg.hard_braking.brake_after_s, rng);
            }
            ScriptKind::Stopped => {
                self.target = 0.0;
                (self.accel, self.decel) = (0.0, 5.0);
                self.phase_end_s = now_s + draw(&cfg.stopped_vehicle.duration_s, rng);
            }
            ScriptKind::Slow => {
                self.target = self.cruise;
                (self.accel, self.decel) = (1.0, 3.0);
                self.phase_end_s = f32::INFINITY;
            }
            ScriptKind::StopAndGo => {
                self.target = self.cruise;
                (self.accel, self.decel) = (1.0, 3.0);
                self.phase_end_s = now_s + draw(&cfg.stop_and_go.high_s, rng);
            }
        }
    }

    /// Moves to the next phase once the current one has ended at time `now_s`; `v` is the current speed.
    pub fn advance(&mut self, cfg: &EventsConfig, now_s: f32, v: f32, rng: &mut impl Rng) {
        if now_s < self.phase_end_s {
            return;
        }
        match self.kind {
            ScriptKind::HardBraking => {
                let h = &cfg.hard_braking;
                if self.phase.is_multiple_of(2) {
                    // Brake for the drawn time, then hold what it reached.
                    let decel = draw(&h.deceleration, rng);
                    let duration = draw(&h.duration_s, rng);
                    self.target = (v - decel * duration).max(0.0);
                    self.decel = decel;
                    self.accel = 0.0;
                    self.phase_end_s = now_s + duration + draw(&h.hold_s, rng);
                } else {
                    self.target = self.cruise;
                    self.accel = draw(&h.resume_acceleration, rng);
                    self.decel = 3.0;
                    let climb = (self.cruise - v).max(0.0) / self.accel.max(1e-3);
                    self.phase_end_s = now_s + climb + draw(&h.brake_after_s, rng);
                }
            }
            ScriptKind::Stopped => {
                let s = &cfg.stopped_vehicle;
                self.target = draw(&s.resume_speed, rng);
                self.accel = draw(&s.resume_acceleration, rng);
                self.decel = 3.0;
                self.phase_end_s = f32::INFINITY;
            }
            ScriptKind::Slow => self.phase_end_s = f32::INFINITY,
            ScriptKind::StopAndGo => {
                let g = &cfg.stop_and_go;
                if self.phase.is_multiple_of(2) {
                    let low = draw(&g.low_speed, rng).min(self.cruise);
                    self.target = low;
                    self.decel = draw(&g.deceleration, rng);
                    self.accel = 0.0;
                    self.phase_end_s = now_s + (v - low).max(0.0) / self.decel + draw(&g.low_s, rng);
                } else {
                    self.target = self.cruise;
                    self.accel = draw(&g.acceleration, rng);
                    self.decel = 3.0;
                    self.phase_end_s = now_s + (self.cruise - v).max(0.0) / self.accel + draw(&g.high_s, rng);
                }
            }
        }
        self.phase = self.phase.wrapping_add(1);
    }

    /// The acceleration that tracks the target within the phase's rates, m/s² (before keeping off the
    /// vehicle ahead); `dt` is the decision interval.
    pub fn tracking(&self, v: f32, dt: f32) -> f32 {
        ((self.target - v) / dt).clamp(-self.decel, self.accel)
    }
}

/// One draw of `d` as f32 (events draw one value at a time, not per agent).
pub(crate) fn draw(d: &Dist, rng: &mut impl Rng) -> f32 {
    d.sample(0, rng) as f32
}

/// This episode's scripted vehicles and entry settings, drawn from the events' random stream.
#[derive(Debug, Clone, Default)]
pub(crate) struct EpisodeEvents {
    pub scripts: Vec<Script>,
    /// Dense entry replaces the entry draws for this episode.
    pub dense_entry: bool,
}

impl EpisodeEvents {
    /// Draws which families happen this episode and their vehicles' parameters.
    pub fn draw<R: Rng>(cfg: &EventsConfig, rng: &mut R) -> Self {
        let mut out = EpisodeEvents::default();
        if cfg.is_off() {
            return out;
        }
        let blank = |kind| Script {
            kind,
            initial_speed: 0.0,
            queue_position: 0.0,
            position_m: 0.0,
            appear_at_s: 0.0,
            target: 0.0,
            accel: 0.0,
            decel: 0.0,
            phase_end_s: f32::INFINITY,
            phase: 0,
            cruise: 0.0,
        };
        // A queued family: `count` vehicles, each entering at its drawn speed (which is also its cruise
        // speed) at a drawn place in the queue.
        let queued = |kind, p: f64, count: u32, queue: &Dist, speed: &Dist, rng: &mut R, out: &mut Vec<Script>| {
            if happens(p, rng) {
                for _ in 0..count {
                    let cruise = draw(speed, rng);
                    let q = draw(queue, rng);
                    out.push(Script { initial_speed: cruise, queue_position: q, cruise, ..blank(kind) });
                }
            }
        };
        let h = &cfg.hard_braking;
        let (p, n) = (h.probability, h.count);
        queued(ScriptKind::HardBraking, p, n, &h.queue_position, &h.cruise_speed, rng, &mut out.scripts);
        let s = &cfg.stopped_vehicle;
        if happens(s.probability, rng) {
            for _ in 0..s.count {
                let position_m = draw(&s.position_m, rng);
                let appear_at_s = draw(&s.appear_at_s, rng);
                out.scripts.push(Script { position_m, appear_at_s, ..blank(ScriptKind::Stopped) });
            }
        }
        let w = &cfg.slow_vehicle;
        queued(ScriptKind::Slow, w.probability, w.count, &w.queue_position, &w.speed, rng, &mut out.scripts);
        let g = &cfg.stop_and_go;
        let (p, n) = (g.probability, g.count);
        queued(ScriptKind::StopAndGo, p, n, &g.queue_position, &g.high_speed, rng, &mut out.scripts);
        out.dense_entry = happens(cfg.dense_entry.probability, rng);
        out
    }
}

fn happens(p: f64, rng: &mut impl Rng) -> bool {
    p > 0.0 && (p >= 1.0 || rng.random_bool(p))
}
