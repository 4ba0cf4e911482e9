//! Noise-free episodes with full recording and the readings `genepi eval` prints: trajectories, metrics,
//! the heterogeneity and queue readings, and the human-driver (IDM) reference.

use crate::error::{Error, Result};
use crate::evaluator::ordered_as;
use genepi_actor::{Driver, IdmDriver, PolicyDriver, rollout};
use genepi_policy::PolicySet;
use genepi_sim::{Dist, EpisodeMetrics, Idm, Scenario, ScriptKind, Segment, SegmentConfig};
use serde::Serialize;

/// `road` as `set` was trained on it: its speed limit (which scales the observation), acceleration of
/// an action of +1, decision interval and observation layout.
pub fn policy_road(mut road: SegmentConfig, set: &PolicySet) -> SegmentConfig {
    if let Some(t) = &set.training {
        road.road.speed_limit = t.speed_limit;
        road.road.max_acceleration = t.max_acceleration;
        road.road.decision_interval_s = t.decision_interval_s;
    }
    road.observation.layout = set.layout();
    road
}

/// One vehicle at one decision.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Sample {
    /// Seconds since the episode started.
    pub t: f32,
    /// Agent slot.
    pub agent: u32,
    /// Front position, m.
    pub x: f32,
    /// Speed, m/s.
    pub v: f32,
    /// Acceleration commanded for the last decision, m/s².
    pub a: f32,
    /// Evaluated risk towards its leader; `None` without one.
    pub er: Option<f32>,
    /// δ.
    pub delta: f32,
    /// v*, m/s (a scripted vehicle's cruise speed).
    pub desired: f32,
    /// The family of a scripted vehicle of a training event (not an agent); `None` for an agent.
    pub scripted: Option<ScriptKind>,
}

/// A recorded episode.
#[derive(Debug, Clone)]
pub struct Episode {
    /// Its seed.
    pub seed: u64,
    /// Every vehicle at every decision of the episode.
    pub samples: Vec<Sample>,
    /// Its metrics.
    pub metrics: EpisodeMetrics,
}

/// Drives one episode of `cfg` from `seed` with `driver` (the one rollout: a batched decision per step, as
/// the evaluator decides) and records every vehicle at every decision.
pub fn run_episode(cfg: &SegmentConfig, seed: u64, driver: &mut dyn Driver) -> Result<Episode> {
    let mut segments = [Segment::new(cfg.clone(), seed)?];
    let mut samples: Vec<Sample> = samples_of(&segments[0]).collect();
    let mut metrics = rollout(&mut segments, &[0], driver, |_, seg| samples.extend(samples_of(seg)))?;
    Ok(Episode { seed, samples, metrics: metrics.remove(0) })
}

/// The episodes `genepi eval` reads on a scenario of the road.
#[derive(Debug, Clone)]
pub struct Evaluation {
    /// The scenario's road as driven.
    pub cfg: SegmentConfig,
    /// The policy's episodes, one per seed.
    pub policy: Vec<Episode>,
    /// IDM's on the same seeds, where the scenario compares the two (`idm`, `queue`); else none.
    pub idm: Vec<Episode>,
    /// The policy's decisions, and the share of them the safety envelope lowered.
    pub decisions: u64,
    /// See [`Evaluation::decisions`].
    pub envelope_share: f32,
}

/// Noise-free episodes of `scenario` on `road` (the road `set` was trained on: [`policy_road`]), one per
/// seed of `seeds`, with `agents` agents (default 10, the queue scenario's own 20) and, for the
/// heterogeneity and genericity rows, the accepted risks `risk_thresholds` front vehicle first instead
/// of the scenario's; the policy drives each, and IDM with `idm` too where the scenario compares them.
pub fn evaluate(
    set: &PolicySet,
    road: &SegmentConfig,
    idm: &Idm,
    scenario: Scenario,
    agents: Option<usize>,
    risk_thresholds: Option<&[f64]>,
    seeds: &[u64],
) -> Result<Evaluation> {
    let refuse = |field: &str, problem: &str| Error::Config { field: field.into(), problem: problem.into() };
    if seeds.is_empty() {
        return Err(refuse("episodes", "must be at least 1"));
    }
    let agents = agents.unwrap_or(if scenario == Scenario::Queue { genepi_sim::scenario::QUEUE_AGENTS } else { 10 });
    let mut cfg = scenario.config(road, agents);
    if let Some(d) = risk_thresholds {
        if !matches!(scenario, Scenario::Heterogeneity | Scenario::Genericity) {
            return Err(refuse("risk_thresholds", "only for the heterogeneity and genericity scenarios"));
        }
        cfg.motivation.risk_threshold = Dist::PerAgent { values: d.to_vec() };
    }
    cfg.validate()?;
    let mut driver = PolicyDriver::new(set);
    let policy = seeds.iter().map(|&s| run_episode(&cfg, s, &mut driver)).collect::<Result<_>>()?;
    let mut reference = IdmDriver { idm: idm.clone(), max_acceleration: cfg.road.max_acceleration };
    let idm = if matches!(scenario, Scenario::Idm | Scenario::Queue) {
        seeds.iter().map(|&s| run_episode(&cfg, s, &mut reference)).collect::<Result<_>>()?
    } else {
        Vec::new()
    };
    Ok(Evaluation { cfg, policy, idm, decisions: driver.decisions, envelope_share: driver.envelope_share() })
}

/// Columns of an episode recording (`genepi eval`'s `trajectories.csv`).
pub const SAMPLE_COLUMNS: &str = "driver,seed,t,agent,x,v,a,er,delta,desired_speed,scripted";

/// Writes the recordings of `runs` (a driver's name and its episode) as CSV with [`SAMPLE_COLUMNS`].
pub fn samples_csv(runs: &[(&str, &Episode)], w: &mut dyn std::io::Write) -> std::io::Result<()> {
    writeln!(w, "{SAMPLE_COLUMNS}")?;
    for (driver, ep) in runs {
        for s in &ep.samples {
            let er = s.er.map_or(String::new(), |e| format!("{e:.4}"));
            writeln!(
                w,
                "{driver},{},{:.1},{},{:.3},{:.3},{:.3},{er},{:.3},{:.3},{}",
                ep.seed,
                s.t,
                s.agent,
                s.x,
                s.v,
                s.a,
                s.delta,
                s.desired,
                s.scripted.is_some() as u8
            )?;
        }
    }
    Ok(())
}

/// Columns of one episode's recording (`genepi sim --csv`): units in the names, a scripted vehicle's
/// family named.
pub const EPISODE_COLUMNS: &str =
    "time_s,vehicle,x_m,speed_mps,acceleration_mps2,evaluated_risk,risk_threshold,desired_speed_mps,scripted";

/// Writes the recording of `ep` as CSV with [`EPISODE_COLUMNS`].
pub fn episode_csv(ep: &Episode, w: &mut dyn std::io::Write) -> std::io::Result<()> {
    writeln!(w, "{EPISODE_COLUMNS}")?;
    for s in &ep.samples {
        let er = s.er.map_or(String::new(), |e| format!("{e:.4}"));
        let kind = s.scripted.map_or("", |k| k.name());
        writeln!(
            w,
            "{:.1},{},{:.3},{:.3},{:.3},{er},{:.3},{:.3},{kind}",
            s.t, s.agent, s.x, s.v, s.a, s.delta, s.desired
        )?;
    }
    Ok(())
}

/// Every vehicle of `seg` now.
fn samples_of(seg: &Segment) -> impl Iterator<Item = Sample> + '_ {
    let t = seg.time_s();
    seg.vehicles().map(move |v| Sample {
        t,
        agent: v.agent,
        x: v.x,
        v: v.speed,
        a: v.acceleration,
        er: v.evaluated_risk,
        delta: v.risk_threshold,
        desired: v.desired_speed,
        scripted: v.scripted,
    })
}

/// An agent's reading: its δ and its mean ER over its last `window` decisions with a leader ahead.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RiskReading {
    /// Agent slot.
    pub agent: u32,
    /// δ.
    pub delta: f32,
    /// v*, m/s.
    pub desired: f32,
    /// Mean ER once caught up; `None` if it never had a leader.
    pub mean_risk: Option<f32>,
    /// Highest ER over its decisions with a leader (the approach); `None` if it never had one.
    pub peak_risk: Option<f32>,
    /// Decisions with a leader.
    pub with_leader: usize,
}

/// Every agent's [`RiskReading`], in slot order.
pub fn risk_readings(ep: &Episode, window: usize) -> Vec<RiskReading> {
    let n = ep.metrics.agents.len();
    let mut ers: Vec<Vec<f32>> = vec![Vec::new(); n];
    for s in ep.samples.iter().filter(|s| s.scripted.is_none()) {
        if let Some(er) = s.er {
            ers[s.agent as usize].push(er);
        }
    }
    ep.metrics
        .agents
        .iter()
        .zip(&ers)
        .map(|(a, e)| {
            let tail = &e[e.len().saturating_sub(window)..];
            RiskReading {
                agent: a.agent,
                delta: a.risk_threshold,
                desired: a.desired_speed,
                mean_risk: (!tail.is_empty()).then(|| tail.iter().sum::<f32>() / tail.len() as f32),
                peak_risk: e.iter().copied().reduce(f32::max),
                with_leader: e.len(),
            }
        })
        .collect()
}

/// Whether the readings of the agents that had a leader are ordered as their δ, by the evaluator's
/// one rule ([`crate::evaluator::ordered_as`]: higher δ, higher risk; equal δs are not ordered).
pub fn ordered_as_delta(readings: &[RiskReading]) -> bool {
    let (risk, delta): (Vec<Option<f32>>, Vec<f32>) =
        readings.iter().filter(|x| x.mean_risk.is_some()).map(|x| (x.mean_risk, x.delta)).unzip();
    risk.len() >= 2 && ordered_as(&risk, &delta)
}

/// Figures of the human-driver comparison, averaged over episodes and agents.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Reference {
    /// `policy` or `idm`.
    pub driver: String,
    /// Mean speed on the road, m/s.
    pub mean_speed: f32,
    /// Vehicles per hour past the exit.
    pub throughput_per_hour: f32,
    /// Collisions over every episode.
    pub collisions: u32,
    /// Smallest time to collision of any agent, s.
    pub min_ttc_s: Option<f32>,
    /// Share of decisions with ER > δ.
    pub share_over_risk: f32,
    /// Mean |v − v*|, m/s.
    pub mean_abs_speed_error: f32,
    /// Mean agent score.
    pub mean_score: f32,
}

/// The comparison figures of `episodes` driven by `driver`.
pub fn reference(driver: &str, episodes: &[Episode]) -> Reference {
    let k = episodes.len().max(1) as f32;
    let agents: Vec<_> = episodes.iter().flat_map(|e| &e.metrics.agents).collect();
    let weight: f32 = agents.iter().map(|a| a.decisions as f32).sum::<f32>().max(1.0);
    Reference {
        driver: driver.into(),
        mean_speed: episodes.iter().map(|e| e.metrics.segment.mean_speed).sum::<f32>() / k,
        throughput_per_hour: episodes.iter().map(|e| e.metrics.segment.throughput_per_hour).sum::<f32>() / k,
        collisions: episodes.iter().map(|e| e.metrics.segment.collisions).sum(),
        min_ttc_s: agents.iter().filter_map(|a| a.min_ttc_s).reduce(f32::min),
        share_over_risk: agents.iter().map(|a| a.share_over_risk * a.decisions as f32).sum::<f32>() / weight,
        mean_abs_speed_error: agents.iter().map(|a| a.mean_abs_speed_error * a.decisions as f32).sum::<f32>() / weight,
        mean_score: agents.iter().map(|a| a.score).sum::<f32>() / agents.len().max(1) as f32,
    }
}

/// A vehicle's reading in the queue scenario.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct QueueReading {
    /// Agent slot (the head of the queue is scripted and not listed).
    pub agent: u32,
    /// Place in the queue behind its head (1: right behind it).
    pub place: usize,
    /// Bumper-to-bumper gap to the vehicle ahead at the last decision before the head drove off, m.
    pub standstill_gap_m: f32,
    /// Seconds from the vehicle ahead's start to its own (a start: reaching 1 m/s once the head drove
    /// off); `None` when it never started.
    pub start_delay_s: Option<f32>,
}

/// The queue of `ep` (the queue scenario): the vehicles standing (below 0.1 m/s) in one line behind the
/// standing scripted vehicle at the last decision before that one drove off (reached 1 m/s), front to
/// back, each with its gap to the vehicle ahead then and its start delay behind it. `vehicle_length_m`
/// turns fronts into gaps. Empty when the head never drove off.
pub fn queue_readings(ep: &Episode, vehicle_length_m: f32) -> Vec<QueueReading> {
    use std::collections::BTreeMap;
    // Samples by decision (milliseconds), each decision's vehicles front to back.
    let mut at: BTreeMap<u32, Vec<&Sample>> = BTreeMap::new();
    for s in &ep.samples {
        at.entry((s.t * 1000.0).round() as u32).or_default().push(s);
    }
    for vs in at.values_mut() {
        vs.sort_by(|a, b| b.x.total_cmp(&a.x));
    }
    let head_stands = |vs: &[&Sample]| vs.iter().any(|s| s.scripted.is_some() && s.v < 0.1);
    let Some((&t0, _)) = at.iter().skip_while(|(_, vs)| !head_stands(vs)).find(|(_, vs)| !head_stands(vs)) else {
        return Vec::new();
    };
    let Some((_, before)) = at.range(..t0).next_back() else { return Vec::new() };
    let Some(head) = before.iter().position(|s| s.scripted.is_some() && s.v < 0.1) else { return Vec::new() };
    let queue: Vec<&Sample> = before[head..].iter().take_while(|s| s.v < 0.1).copied().collect();
    let start = |key: (bool, u32)| {
        at.range(t0..).find_map(|(&t, vs)| {
            vs.iter().any(|s| (s.scripted.is_some(), s.agent) == key && s.v >= 1.0).then_some(t as f32 / 1000.0)
        })
    };
    let starts: Vec<Option<f32>> = queue.iter().map(|s| start((s.scripted.is_some(), s.agent))).collect();
    queue
        .iter()
        .enumerate()
        .skip(1)
        .map(|(place, s)| QueueReading {
            agent: s.agent,
            place,
            standstill_gap_m: queue[place - 1].x - vehicle_length_m - s.x,
            start_delay_s: match (starts[place], starts[place - 1]) {
                (Some(mine), Some(ahead)) => Some(mine - ahead),
                _ => None,
            },
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use genepi_policy::{NetworkConfig, Sharing};

    #[test]
    fn evaluate_drives_idm_beside_the_policy_where_the_scenario_compares_them() {
        let set = PolicySet::init(&NetworkConfig::default(), Sharing::Shared, 1, 3, &candle_core::Device::Cpu).unwrap();
        let road = policy_road(SegmentConfig::default(), &set);
        let idm = Idm::default();
        let e = evaluate(&set, &road, &idm, Scenario::Idm, Some(3), None, &[1, 2]).unwrap();
        assert_eq!((e.policy.len(), e.idm.len(), e.cfg.traffic.vehicles), (2, 2, 3));
        assert_eq!((e.policy[1].seed, e.idm[1].seed), (2, 2));
        assert!(e.decisions > 0);
        let risks = [1.5, 2.8, 2.6, 2.4, 2.2];
        let h = evaluate(&set, &road, &idm, Scenario::Heterogeneity, None, Some(&risks), &[1]).unwrap();
        assert!(h.idm.is_empty(), "the heterogeneity scenario reads the policy alone");
        assert_eq!(h.cfg.motivation.risk_threshold, Dist::PerAgent { values: risks.to_vec() });
        let q = evaluate(&set, &road, &idm, Scenario::Queue, None, None, &[1]).unwrap();
        assert_eq!(q.cfg.traffic.vehicles, genepi_sim::scenario::QUEUE_AGENTS);
        let refused = evaluate(&set, &road, &idm, Scenario::Idm, None, Some(&risks), &[1]).unwrap_err();
        assert!(refused.to_string().contains("risk_thresholds"), "{refused}");
        assert!(evaluate(&set, &road, &idm, Scenario::Idm, None, None, &[]).is_err());
    }
}
