//! The closed-loop cases: training-event families with their parameters fixed, each with the reason a
//! collision there is the driver's fault, run noise-free over several seeds.

use super::DriveTestConfig;
use crate::error::Result;
use genepi_actor::{Driver, rollout};
use genepi_sim::events::EventsConfig;
use genepi_sim::{Dist, Segment, SegmentConfig};
use serde::{Deserialize, Serialize};

/// One closed-loop case's verdict over its seeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CaseReport {
    /// The case.
    pub name: String,
    /// Why a driver that keeps to its own δ can always avoid a collision here.
    pub why: String,
    /// Episodes (one per seed).
    pub episodes: usize,
    /// Collisions in which an agent crashed into the vehicle ahead.
    pub collisions: u32,
    /// Collisions of scripted vehicles (into an agent that braked without need, for example).
    pub scripted_collisions: u32,
    /// Smallest time to collision of any agent, s.
    pub min_ttc_s: Option<f32>,
    /// Share of agent decisions with ER > δ.
    pub share_over_risk: f32,
    /// Mean |v − v*| over agent decisions, m/s.
    pub mean_abs_speed_error: f32,
    /// Share of agents that finished their trip.
    pub exited_share: f32,
    /// No collision of any kind.
    pub passed: bool,
}

/// A recorded closed-loop episode (first seed of a case), for figures.
#[derive(Debug, Clone, Default)]
pub struct CaseTrace {
    /// `(t s, slot, x m, v m/s, scripted)` of every vehicle at every decision.
    pub samples: Vec<(f32, u32, f32, f32, bool)>,
    /// Road length, m.
    pub length_m: f32,
}

/// A closed-loop case: a road and the reason a collision on it is the driver's fault.
#[derive(Debug, Clone)]
pub struct Case {
    /// Its name.
    pub name: &'static str,
    /// Why a careful driver always avoids the collision.
    pub why: &'static str,
    /// The road.
    pub config: SegmentConfig,
}

/// The five closed-loop cases on `base`'s road and motivations (its own events replaced), `agents`
/// learning agents each.
pub fn cases(base: &SegmentConfig, agents: usize) -> Vec<Case> {
    let mut plain = base.clone();
    plain.traffic.vehicles = agents;
    plain.traffic.events = EventsConfig::off();
    let first = Dist::fixed(0.0);
    let mut stopped = plain.clone();
    let s = &mut stopped.traffic.events.stopped_vehicle;
    (s.probability, s.count) = (1.0, 1);
    s.position_m = Dist::uniform(600.0, 1400.0);
    s.appear_at_s = Dist::uniform(5.0, 25.0);
    s.duration_s = Dist::fixed(20.0);
    s.stopping_deceleration = 4.0;
    let mut braking = plain.clone();
    let h = &mut braking.traffic.events.hard_braking;
    (h.probability, h.count, h.queue_position) = (1.0, 1, first.clone());
    h.cruise_speed = Dist::fixed(33.0);
    h.brake_after_s = Dist::uniform(15.0, 30.0);
    h.deceleration = Dist::uniform(2.0, 3.0);
    h.duration_s = Dist::fixed(20.0);
    h.hold_s = Dist::uniform(3.0, 10.0);
    h.resume_acceleration = Dist::fixed(1.5);
    let mut truck = plain.clone();
    let w = &mut truck.traffic.events.slow_vehicle;
    (w.probability, w.count, w.queue_position) = (1.0, 1, first.clone());
    w.speed = Dist::uniform(15.0, 20.0);
    let mut wave = plain.clone();
    let g = &mut wave.traffic.events.stop_and_go;
    (g.probability, g.count, g.queue_position) = (1.0, 1, first);
    g.high_speed = Dist::uniform(25.0, 30.0);
    g.low_speed = Dist::uniform(0.0, 5.0);
    g.high_s = Dist::uniform(5.0, 10.0);
    g.low_s = Dist::uniform(2.0, 6.0);
    g.deceleration = Dist::uniform(1.5, 3.0);
    g.acceleration = Dist::uniform(1.0, 2.0);
    let mut dense = plain;
    let d = &mut dense.traffic.events.dense_entry;
    d.probability = 1.0;
    d.entry_headway_s = Dist::fixed(1.0);
    d.initial_speed = Dist::uniform(25.0, 33.0);
    vec![
        Case {
            name: "stopped_car",
            why: "the stopped car appears only where the vehicle behind it can stop braking at 4 m/s² after one \
                  0.5 s decision of reaction; every agent can brake at 5 m/s², and one that keeps its ER \
                  ≤ δ sees the car (ER = 5v/s) long before it must brake fully",
            config: stopped,
        },
        Case {
            name: "braking_leader",
            why: "the leader brakes from 33 m/s to a stop at 2–3 m/s², below the follower's 5 m/s²: braking as \
                  hard as the vehicle ahead, one decision late, needs only the gap covered in that 0.5 s, which \
                  ER ≤ δ ≤ 2 keeps (ithw ≤ δ means a headway of at least 1/δ ≥ 0.5 s)",
            config: braking,
        },
        Case {
            name: "slow_truck",
            why: "the truck keeps 15–20 m/s and never brakes; entry at ER < 1 puts a follower at least \
                  5v − 4v_truck behind it, more than the 0.5·Δv + Δv²/10 m it needs to match the truck's speed \
                  at 5 m/s²",
            config: truck,
        },
        Case {
            name: "stop_and_go",
            why: "the wave leader slows to 0–5 m/s at 1.5–3 m/s², below the 5 m/s² a follower can brake, so \
                  (as for the braking leader) a follower keeping ER ≤ δ stops behind it, and every agent \
                  further back faces a vehicle that brakes no harder than it needed to",
            config: wave,
        },
        Case {
            name: "dense_entry",
            why: "agents enter at 1 s headways and 25–33 m/s, admitted only where they could match their \
                  leader's speed braking at 4 m/s² after one decision, and nobody brakes on purpose: keeping or \
                  opening the entry gap avoids every collision",
            config: dense,
        },
    ]
}

/// Runs one closed-loop case over every seed (all seeds' segments in one batched rollout); records the
/// first seed's episode when `trace` is given.
pub fn run_case(
    cfg: &DriveTestConfig,
    case: &Case,
    driver: &mut dyn Driver,
    mut trace: Option<&mut CaseTrace>,
) -> Result<CaseReport> {
    let mut segs =
        cfg.case_seeds.iter().map(|&s| Segment::new(case.config.clone(), s)).collect::<Result<Vec<_>, _>>()?;
    let offsets = vec![0u32; segs.len()];
    if let Some(t) = trace.as_deref_mut() {
        t.length_m = case.config.road.length_m;
        t.samples.extend(vehicle_samples(&segs[0]));
    }
    let episodes = rollout(&mut segs, &offsets, driver, |s, seg| {
        if s == 0
            && let Some(t) = trace.as_deref_mut()
        {
            t.samples.extend(vehicle_samples(seg));
        }
    })?;
    let agents: Vec<_> = episodes.iter().flat_map(|e| &e.agents).filter(|a| a.entered).collect();
    let decisions: f32 = agents.iter().map(|a| a.decisions as f32).sum::<f32>().max(1.0);
    let collisions = episodes.iter().map(|e| e.segment.collisions).sum();
    let scripted_collisions = episodes.iter().map(|e| e.segment.scripted_collisions).sum();
    Ok(CaseReport {
        name: case.name.into(),
        why: case.why.into(),
        episodes: episodes.len(),
        collisions,
        scripted_collisions,
        min_ttc_s: agents.iter().filter_map(|a| a.min_ttc_s).reduce(f32::min),
        share_over_risk: agents.iter().map(|a| a.share_over_risk * a.decisions as f32).sum::<f32>() / decisions,
        mean_abs_speed_error: agents.iter().map(|a| a.mean_abs_speed_error * a.decisions as f32).sum::<f32>()
            / decisions,
        exited_share: agents.iter().filter(|a| a.exited).count() as f32 / agents.len().max(1) as f32,
        passed: collisions == 0 && scripted_collisions == 0,
    })
}

fn vehicle_samples(seg: &Segment) -> impl Iterator<Item = (f32, u32, f32, f32, bool)> + '_ {
    let t = seg.time_s();
    seg.vehicles().map(move |v| (t, v.agent, v.x, v.speed, v.scripted.is_some()))
}
