//! Noise-free evaluation episodes with full recording, for `genepi eval`: trajectories, metrics, the
//! heterogeneity and genericity readings, and the human-driver (IDM) reference.

use anyhow::{Context, Result};
use genepi_actor::evaluator::ordered_as;
use genepi_actor::{DecisionBatch, Driver};
use genepi_sim::{EpisodeMetrics, Segment, SegmentConfig};
use serde::Serialize;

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
    /// A scripted vehicle of a training event (not an agent).
    pub scripted: bool,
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

/// Drives one episode of `cfg` from `seed` with `driver` (one batched decision per step, as the
/// evaluator decides) and records it.
pub fn run_episode(cfg: &SegmentConfig, seed: u64, driver: &mut dyn Driver) -> Result<Episode> {
    let mut seg = Segment::new(cfg.clone(), seed)?;
    let mut actions = vec![vec![0.0f32; seg.agents()]];
    let mut samples = Vec::new();
    let mut batch = DecisionBatch::new();
    loop {
        let t = seg.time_s();
        samples.extend(seg.vehicles().map(|v| Sample {
            t,
            agent: v.agent,
            x: v.x,
            v: v.speed,
            a: v.acceleration,
            er: v.evaluated_risk,
            delta: v.risk_threshold,
            desired: v.desired_speed,
            scripted: v.scripted.is_some(),
        }));
        batch.gather(std::slice::from_ref(&seg), &[0], |_| true, |seg, slot| *seg.driver_state(slot));
        batch.decide(|states, ids, out| driver.act(states, ids, out))?;
        batch.scatter(&mut actions);
        if seg.step(&actions[0])?.episode_ended {
            let metrics = seg.last_episode().cloned().context("a finished episode without metrics")?;
            return Ok(Episode { seed, samples, metrics });
        }
    }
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
    for s in ep.samples.iter().filter(|s| !s.scripted) {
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
/// one rule ([`genepi_actor::evaluator::ordered_as`]: higher δ, higher risk; equal δs are not ordered).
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
