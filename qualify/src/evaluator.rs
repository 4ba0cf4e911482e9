//! The [`Evaluator`]: noise-free rounds on fixed evaluation seeds, the convergence criterion and the
//! discrimination checks of docs/ROAD.md. It writes nothing to replay.

use crate::drive_test::{DriveTestConfig, DriveTestReport, drive_test};
use crate::error::{Error, Result};
use genepi_actor::layout::build_segments;
use genepi_actor::{PolicyDriver, rollout};
use genepi_policy::PolicySet;
use genepi_proto::Milestone;
use genepi_sim::scenario::{HETEROGENEITY_RISK, free_road};
use genepi_sim::{Scenario, Segment, SegmentConfig};
use serde::{Deserialize, Serialize};

/// Shortest pause between evaluation rounds, s.
pub const MIN_EVERY_S: f64 = 0.5;

/// Evaluation settings (docs/ROAD.md, "What converged means").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EvalConfig {
    /// Evaluation seeds, never used for training (training segments draw 64-bit hashed seeds).
    pub seeds: Vec<u64>,
    /// Seconds of wall time between the end of one round and the start of the next.
    pub every_s: f64,
    /// A round passes when every episode is collision-free with a mean agent score at least this.
    pub pass_score: f32,
    /// Run the discrimination checks at every round once converged.
    pub discrimination: bool,
    /// Heterogeneity episodes per discrimination check (the first evaluation seeds); every one must pass.
    pub discrimination_seeds: usize,
    /// Run the driving test once converged (probes every round, closed-loop cases once discriminating):
    /// qualification (docs/ROAD.md).
    pub qualification: bool,
    /// Heterogeneity: decisions with a leader ahead over which each follower's ER is averaged.
    pub risk_window_decisions: usize,
    /// Heterogeneity: a follower's mean ER must lie in [δ − below, δ + above].
    pub risk_band_below: f32,
    /// See `risk_band_below`.
    pub risk_band_above: f32,
    /// Free road: desired-speed factors of the single agent.
    pub free_road_factors: Vec<f64>,
    /// Free road: accepted risk of the single agent.
    pub free_road_risk: f64,
    /// Free road: entry speed, m/s.
    pub free_road_initial_speed: f64,
    /// Free road: the settled speed is the mean over this last part of the trip, s.
    pub settle_s: f32,
    /// Free road: the slope of settled speed on v* must lie in [min, max].
    pub slope_min: f32,
    /// See `slope_min`.
    pub slope_max: f32,
}

impl Default for EvalConfig {
    fn default() -> Self {
        Self {
            seeds: vec![9_000_001, 9_000_002, 9_000_003, 9_000_004, 9_000_005],
            every_s: 5.0,
            pass_score: 0.9,
            discrimination: true,
            discrimination_seeds: 3,
            qualification: true,
            risk_window_decisions: 60,
            risk_band_below: 0.3,
            risk_band_above: 0.1,
            free_road_factors: vec![0.94, 0.97, 1.00, 1.03, 1.06],
            free_road_risk: 1.5,
            free_road_initial_speed: 30.0,
            settle_s: 20.0,
            slope_min: 0.8,
            slope_max: 1.2,
        }
    }
}

impl EvalConfig {
    /// Refuses settings that cannot evaluate.
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &str, problem: &str| Err(Error::Config { field: field.into(), problem: problem.into() });
        if self.seeds.is_empty() {
            return bad("seeds", "needs at least one evaluation seed");
        }
        // Back-to-back rounds would take the evaluator's core from the actors and flood the learner.
        if !(self.every_s.is_finite() && self.every_s >= MIN_EVERY_S) {
            return bad("every_s", &format!("{} must be at least {MIN_EVERY_S} s", self.every_s));
        }
        if self.free_road_factors.len() < 2 {
            return bad("free_road_factors", "needs at least two desired speeds to fit a slope");
        }
        if self.discrimination_seeds == 0 {
            return bad("discrimination_seeds", "must be at least 1");
        }
        if self.risk_window_decisions == 0 {
            return bad("risk_window_decisions", "must be at least 1");
        }
        Ok(())
    }
}

/// One evaluation round.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RoundResult {
    /// Mean over seeds of the mean agent score.
    pub mean_score: f32,
    /// Worst agent score of any seed.
    pub worst_score: f32,
    /// Collisions over every seed.
    pub collisions: u32,
    /// Every seed's episode collision-free with a mean score ≥ the bar.
    pub passed: bool,
    /// Agent decisions the round took.
    pub decisions: u64,
    /// Per seed: the mean agent score of its episode.
    pub seed_mean_score: Vec<f32>,
    /// Per seed: the collisions of its episode.
    pub seed_collisions: Vec<u32>,
}

/// The discrimination checks.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Discrimination {
    /// Heterogeneity: each follower's δ.
    pub follower_risk_threshold: Vec<f32>,
    /// Heterogeneity: each follower's mean ER over its last decisions with a leader (`None`: it never
    /// had one), averaged over the seeds.
    pub follower_mean_risk: Vec<Option<f32>>,
    /// The same per seed (`follower_mean_risk_per_seed[s][k]`).
    pub follower_mean_risk_per_seed: Vec<Vec<Option<f32>>>,
    /// Every follower's mean ER lies in its band, in every seed's episode.
    pub in_band: bool,
    /// The followers' mean ERs are ordered as their δ, in every seed's episode.
    pub ordered: bool,
    /// Free road: desired speeds, m/s.
    pub free_road_desired: Vec<f32>,
    /// Free road: settled speeds, m/s (`None`: it never finished its trip).
    pub free_road_speed: Vec<Option<f32>>,
    /// Least-squares slope of settled speed on desired speed.
    pub slope: Option<f32>,
    /// Both checks pass.
    pub passed: bool,
}

/// Evaluates policies on the training scenario.
#[derive(Debug, Clone)]
pub struct Evaluator {
    cfg: EvalConfig,
    drive: DriveTestConfig,
    segment: SegmentConfig,
    agents: usize,
    max_per_segment: usize,
}

impl Evaluator {
    /// An evaluator of a run of `agents` agents on segments like `segment` (at most `max_per_segment`
    /// vehicles each, as in training).
    pub fn new(cfg: EvalConfig, segment: SegmentConfig, agents: usize, max_per_segment: usize) -> Result<Self> {
        cfg.validate()?;
        segment.validate()?;
        Ok(Self { cfg, drive: DriveTestConfig::default(), segment, agents, max_per_segment })
    }

    /// The same evaluator with another driving test battery.
    pub fn with_drive_test(mut self, drive: DriveTestConfig) -> Result<Self> {
        drive.validate()?;
        self.drive = drive;
        Ok(self)
    }

    /// The driving test battery.
    pub fn drive_test_config(&self) -> &DriveTestConfig {
        &self.drive
    }

    /// The config.
    pub fn config(&self) -> &EvalConfig {
        &self.cfg
    }

    /// The training scenario's segments for evaluation seed `seed`, with their agent offsets.
    pub fn segments(&self, seed: u64) -> Result<(Vec<Segment>, Vec<u32>)> {
        // Convergence is the paper's criterion, judged on the paper's traffic; the events are the
        // driving test's business (a follower stuck behind a slow truck cannot score 0.9).
        Ok(build_segments(self.agents, self.max_per_segment, 0, seed, |size| {
            Scenario::Paper.config(&self.segment, size)
        })?)
    }

    /// One noise-free round over every evaluation seed, all segments batched together.
    pub fn round(&self, policy: &PolicySet) -> Result<RoundResult> {
        let mut segs = Vec::new();
        let mut offsets = Vec::new();
        let mut seed_of = Vec::new();
        for (k, &seed) in self.cfg.seeds.iter().enumerate() {
            let (s, o) = self.segments(seed)?;
            seed_of.extend(std::iter::repeat_n(k, s.len()));
            segs.extend(s);
            offsets.extend(o);
        }
        let episodes = rollout(&mut segs, &offsets, &mut PolicyDriver::new(policy), |_, _| {})?;
        let n_seeds = self.cfg.seeds.len();
        let (mut sums, mut counts, mut collisions) =
            (vec![0.0f64; n_seeds], vec![0usize; n_seeds], vec![0u32; n_seeds]);
        let mut worst = f32::INFINITY;
        let mut decisions = 0;
        for (m, &k) in episodes.iter().zip(&seed_of) {
            for a in &m.agents {
                sums[k] += a.score as f64;
                counts[k] += 1;
                worst = worst.min(a.score);
            }
            collisions[k] += m.segment.collisions;
            decisions += m.segment.agent_decisions;
        }
        let means: Vec<f32> = sums.iter().zip(&counts).map(|(s, &c)| (s / c.max(1) as f64) as f32).collect();
        let passed = Milestone::converges(&means, &collisions, self.cfg.pass_score);
        Ok(RoundResult {
            mean_score: means.iter().sum::<f32>() / n_seeds as f32,
            worst_score: worst,
            collisions: collisions.iter().sum(),
            passed,
            decisions,
            seed_mean_score: means,
            seed_collisions: collisions,
        })
    }

    /// The heterogeneity checks on the first `discrimination_seeds` evaluation seeds and the free-road
    /// check (docs/ROAD.md, "Discriminates"), in one batched rollout.
    pub fn discrimination(&self, policy: &PolicySet) -> Result<Discrimination> {
        let seeds = &self.cfg.seeds[..self.cfg.discrimination_seeds.min(self.cfg.seeds.len())];
        let decision_s = self.segment.road.decision_interval_s;
        let het = Scenario::Heterogeneity.config(&self.segment, HETEROGENEITY_RISK.len());
        let n_het = seeds.len();
        // risks[s][slot]: ER of every heterogeneity vehicle with a leader, per seed.
        let mut risks: Vec<Vec<Vec<f32>>> = vec![vec![Vec::new(); het.traffic.vehicles]; n_het];
        let mut segs = seeds.iter().map(|&seed| Segment::new(het.clone(), seed)).collect::<Result<Vec<_>, _>>()?;
        // Free road: one agent per desired speed.
        let factors = &self.cfg.free_road_factors;
        for &f in factors {
            let c = free_road(&self.segment, f, self.cfg.free_road_risk, self.cfg.free_road_initial_speed);
            segs.push(Segment::new(c, seeds[0])?);
        }
        let mut speeds: Vec<Vec<f32>> = vec![Vec::new(); factors.len()];
        let offsets = vec![0u32; segs.len()];
        rollout(&mut segs, &offsets, &mut PolicyDriver::new(policy), |s, seg| {
            for v in seg.vehicles().filter(|v| v.scripted.is_none()) {
                if s < n_het {
                    if let Some(er) = v.evaluated_risk {
                        risks[s][v.agent as usize].push(er);
                    }
                } else {
                    speeds[s - n_het].push(v.speed);
                }
            }
        })?;
        let window = self.cfg.risk_window_decisions;
        let follower_risk_threshold: Vec<f32> = HETEROGENEITY_RISK[1..].iter().map(|&d| d as f32).collect();
        let per_seed: Vec<Vec<Option<f32>>> = risks
            .iter()
            .map(|r| {
                r[1..]
                    .iter()
                    .map(|r| {
                        let tail = &r[r.len().saturating_sub(window)..];
                        (!tail.is_empty()).then(|| tail.iter().sum::<f32>() / tail.len() as f32)
                    })
                    .collect()
            })
            .collect();
        let (lo, hi) = (self.cfg.risk_band_below, self.cfg.risk_band_above);
        let in_band_one = |m: &[Option<f32>]| {
            m.iter().zip(&follower_risk_threshold).all(|(r, &d)| r.is_some_and(|r| r >= d - lo && r <= d + hi))
        };
        let in_band = per_seed.iter().all(|m| in_band_one(m));
        let ordered = per_seed.iter().all(|m| ordered_as(m, &follower_risk_threshold));
        let follower_mean_risk: Vec<Option<f32>> = (0..follower_risk_threshold.len())
            .map(|k| {
                let v: Option<Vec<f32>> = per_seed.iter().map(|m| m[k]).collect();
                v.map(|v| v.iter().sum::<f32>() / v.len() as f32)
            })
            .collect();
        let settle = (self.cfg.settle_s / decision_s).round().max(1.0) as usize;
        let limit = self.segment.road.speed_limit;
        let free_road_desired: Vec<f32> = factors.iter().map(|&f| (f * limit as f64) as f32).collect();
        let free_road_speed: Vec<Option<f32>> = speeds
            .iter()
            .map(|v| {
                let tail = &v[v.len().saturating_sub(settle)..];
                (v.len() >= settle).then(|| tail.iter().sum::<f32>() / tail.len() as f32)
            })
            .collect();
        let slope = regression_slope(&free_road_desired, &free_road_speed);
        let slope_ok = slope.is_some_and(|s| s >= self.cfg.slope_min && s <= self.cfg.slope_max);
        Ok(Discrimination {
            follower_risk_threshold,
            follower_mean_risk,
            follower_mean_risk_per_seed: per_seed,
            in_band,
            ordered,
            free_road_desired,
            free_road_speed,
            slope,
            passed: in_band && ordered && slope_ok,
        })
    }

    /// The driving test of `policy` on the training road: the probes, and the closed-loop cases too when
    /// `closed_loop`.
    pub fn driving_test(&self, policy: &PolicySet, closed_loop: bool) -> Result<DriveTestReport> {
        drive_test(&self.drive, &self.segment, &mut PolicyDriver::new(policy), closed_loop, None)
    }
}

/// Sorts `agents` by their motivation δ, lowest first, ties by agent id: the order in which "ordered as
/// δ" reads them. `key` gives an agent's (δ, id).
pub fn sort_by_delta<T>(agents: &mut [T], key: impl Fn(&T) -> (f32, u32)) {
    agents.sort_by(|a, b| {
        let ((da, ia), (db, ib)) = (key(a), key(b));
        da.total_cmp(&db).then(ia.cmp(&ib))
    });
}

/// Whether readings `r[k]` rise with thresholds `delta[k]` (agent k, over the shorter of the two): in
/// δ order ([`sort_by_delta`]) each reading is above the one before, and so is each δ (two agents with
/// one δ cannot be told apart). A missing reading is never ordered.
pub fn ordered_as(r: &[Option<f32>], delta: &[f32]) -> bool {
    let mut order: Vec<usize> = (0..r.len().min(delta.len())).collect();
    sort_by_delta(&mut order, |&k| (delta[k], k as u32));
    order.windows(2).all(|w| match (r[w[0]], r[w[1]]) {
        (Some(a), Some(b)) => b > a && delta[w[1]] > delta[w[0]],
        _ => false,
    })
}

/// Least-squares slope of `y` on `x`; `None` if a `y` is missing or `x` has no spread.
pub fn regression_slope(x: &[f32], y: &[Option<f32>]) -> Option<f32> {
    let ys: Vec<f32> = y.iter().copied().collect::<Option<_>>()?;
    let n = x.len() as f64;
    let mx = x.iter().map(|&v| v as f64).sum::<f64>() / n;
    let my = ys.iter().map(|&v| v as f64).sum::<f64>() / n;
    let sxx: f64 = x.iter().map(|&v| (v as f64 - mx).powi(2)).sum();
    let sxy: f64 = x.iter().zip(&ys).map(|(&a, &b)| (a as f64 - mx) * (b as f64 - my)).sum();
    (sxx > 0.0).then(|| (sxy / sxx) as f32)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slope_by_hand() {
        let x = [1.0, 2.0, 3.0];
        assert_eq!(regression_slope(&x, &[Some(2.0), Some(4.0), Some(6.0)]), Some(2.0));
        assert_eq!(regression_slope(&x, &[Some(1.0), None, Some(3.0)]), None);
        assert_eq!(regression_slope(&[1.0, 1.0], &[Some(1.0), Some(2.0)]), None);
    }

    #[test]
    fn ordered_as_delta_whatever_the_slot_order() {
        let mut agents = [(7u32, 1.8f32), (3, 1.4), (5, 1.8), (1, 2.0)];
        sort_by_delta(&mut agents, |&(id, d)| (d, id));
        assert_eq!(agents.map(|a| a.0), [3, 5, 7, 1], "δ first, then id");
        // The heterogeneity road's followers: δ falls with the slot, so must the readings.
        let delta = [2.0, 1.8, 1.6, 1.4];
        assert!(ordered_as(&[Some(1.9), Some(1.7), Some(1.5), Some(1.3)], &delta));
        assert!(!ordered_as(&[Some(1.9), Some(1.5), Some(1.7), Some(1.3)], &delta));
        assert!(!ordered_as(&[Some(1.9), None, Some(1.5), Some(1.3)], &delta));
        // Slot order does not matter, δ order does; equal δ cannot be ordered.
        assert!(ordered_as(&[Some(1.0), Some(3.0), Some(2.0)], &[1.0, 3.0, 2.0]));
        assert!(!ordered_as(&[Some(1.0), Some(3.0), Some(0.5)], &[1.0, 3.0, 2.0]));
        assert!(!ordered_as(&[Some(1.0), Some(2.0)], &[1.5, 1.5]));
    }
}
