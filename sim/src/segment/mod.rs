//! A single-lane road segment: the entry queue, kinematics with sub-steps, collisions, exits, episode
//! ends, rewards and observations.
//!
//! Vehicles never overtake, so the road is a list of vehicle slots ordered front to back; the leader of
//! `road[k]` is `road[k - 1]`. Slots `0..agents()` are learning agents; the slots after them hold the
//! scripted vehicles of training events (`events`), which act by their own plan and never appear in
//! [`Segment::active`], the actions or the outcomes. Per-slot state lives in flat vectors allocated once:
//! [`Segment::step`] allocates nothing.

use crate::config::SegmentConfig;
use crate::error::{Error, Result};
use crate::idm::Idm;
use crate::metrics::{AgentAccumulator, EpisodeMetrics, SegmentAccumulator};
use crate::observation::{DriverState, LEADERS, Leader, OBS_DIM, Observation, ZONES, zone_speeds};
use crate::script::{Script, ScriptKind};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

mod flow;
pub mod outcome;

pub use outcome::{End, Outcome, StepInfo, VehicleView};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Status {
    Queued,
    Active,
    Gone,
}

const KEEP: u8 = 0;
const CRASHED: u8 = 1;
const HIT: u8 = 2;

/// One road segment and its agents.
#[derive(Debug, Clone)]
pub struct Segment {
    cfg: SegmentConfig,
    rng: ChaCha8Rng,
    /// Draws of the training events, apart from `rng` so that a road without events draws exactly what
    /// it always did.
    events_rng: ChaCha8Rng,
    /// Learning agents (slots `0..n_agents`); scripted vehicles follow.
    n_agents: usize,
    /// Scripted vehicles of this episode, slot `n_agents + k` driven by `scripts[k]`.
    scripts: Vec<Script>,
    /// This episode's entry settings (dense entry changes them).
    entry_max_risk: f32,
    entry_min_gap: f32,
    /// This episode has dense, slow entries.
    dense: bool,
    /// Entry order of this episode: agent slots and queued scripted slots.
    order: Vec<u32>,
    /// Stopped-vehicle slots still to appear.
    pending: Vec<u32>,
    /// Agent slots on the road, front to back (`road` without scripted vehicles).
    acting: Vec<u32>,
    /// Agents queued or on the road.
    agents_left: usize,
    /// Closing speed of a crashing vehicle at impact, m/s.
    impact: Vec<f32>,
    /// Keeps scripted vehicles off the vehicle ahead (its interaction term).
    idm: Idm,
    status: Vec<Status>,
    /// Front position, m.
    x: Vec<f32>,
    v: Vec<f32>,
    acc: Vec<f32>,
    desired: Vec<f32>,
    delta: Vec<f32>,
    v_init: Vec<f32>,
    h_entry: Vec<f32>,
    /// The driver state of the last evaluation of each vehicle.
    state: Vec<DriverState>,
    obs: Vec<Observation>,
    er: Vec<Option<f32>>,
    removing: Vec<u8>,
    /// Vehicle slots on the road, front to back.
    road: Vec<u32>,
    /// Index into `order` of the next vehicle to enter.
    pub(crate) queue_next: usize,
    outcomes: Vec<Outcome>,
    pub(crate) agents: Vec<AgentAccumulator>,
    pub(crate) totals: SegmentAccumulator,
    decision: u32,
    blocked: u32,
    standstill: u32,
    episode: u64,
    last_episode: Option<EpisodeMetrics>,
    blocked_limit: u32,
    standstill_limit: u32,
}

const EMPTY_STATE: DriverState = DriverState {
    speed: 0.0,
    desired_speed: 0.0,
    risk_threshold: 0.0,
    zone_speeds: [None; ZONES],
    leaders: [None; LEADERS],
    speed_limit: 1.0,
};

impl Segment {
    /// A segment with fresh draws from `seed`; its first vehicle is already on the road.
    pub fn new(cfg: SegmentConfig, seed: u64) -> Result<Self> {
        cfg.validate()?;
        let agents = cfg.traffic.vehicles;
        let n = agents + cfg.traffic.events.max_scripted();
        let decision_s = cfg.road.decision_interval_s;
        let limit = |s: f32| (s / decision_s).ceil().max(1.0) as u32;
        let mut seg = Segment {
            blocked_limit: limit(cfg.episode.entry_blocked_limit_s),
            standstill_limit: limit(cfg.episode.standstill_limit_s),
            entry_max_risk: cfg.traffic.entry_max_risk,
            entry_min_gap: 0.0,
            dense: false,
            cfg,
            rng: ChaCha8Rng::seed_from_u64(seed),
            events_rng: ChaCha8Rng::seed_from_u64(seed ^ 0xE7E7_5EED_0000_0001),
            n_agents: agents,
            scripts: Vec::with_capacity(n - agents),
            order: Vec::with_capacity(n),
            pending: Vec::with_capacity(n - agents),
            acting: Vec::with_capacity(agents),
            agents_left: 0,
            impact: vec![0.0; n],
            idm: Idm::default(),
            status: vec![Status::Queued; n],
            x: vec![0.0; n],
            v: vec![0.0; n],
            acc: vec![0.0; n],
            desired: vec![0.0; n],
            delta: vec![0.0; n],
            v_init: vec![0.0; n],
            h_entry: vec![0.0; n],
            state: vec![EMPTY_STATE; n],
            obs: vec![[0.0; OBS_DIM]; n],
            er: vec![None; n],
            removing: vec![KEEP; n],
            road: Vec::with_capacity(n),
            queue_next: 0,
            outcomes: vec![Outcome::NONE; agents],
            agents: vec![AgentAccumulator::new(); agents],
            totals: SegmentAccumulator::default(),
            decision: 0,
            blocked: 0,
            standstill: 0,
            episode: 0,
            last_episode: None,
        };
        seg.start_episode();
        Ok(seg)
    }

    /// The configuration.
    pub fn config(&self) -> &SegmentConfig {
        &self.cfg
    }

    /// Agent slots (the length of every per-agent slice).
    pub fn agents(&self) -> usize {
        self.n_agents
    }

    /// Episodes started so far minus one: 0 during the first episode.
    pub fn episode(&self) -> u64 {
        self.episode
    }

    /// Decisions made in the current episode.
    pub fn decision(&self) -> u32 {
        self.decision
    }

    /// Seconds since the current episode started.
    pub fn time_s(&self) -> f32 {
        self.decision as f32 * self.cfg.road.decision_interval_s
    }

    /// Agent slots on the road, front to back: these act in the next step.
    pub fn active(&self) -> &[u32] {
        &self.acting
    }

    /// Whether agent slot `i` is on the road.
    pub fn is_active(&self, i: usize) -> bool {
        self.status[i] == Status::Active
    }

    /// The current observation of every agent slot (meaningful for active slots).
    pub fn observations(&self) -> &[Observation] {
        &self.obs[..self.n_agents]
    }

    /// Scripted vehicles of the current episode (on the road, queued, to appear or gone).
    pub fn scripted(&self) -> impl Iterator<Item = ScriptKind> + '_ {
        self.scripts.iter().map(|s| s.kind)
    }

    /// Whether the current episode uses dense, slow entries.
    pub fn dense_entry(&self) -> bool {
        self.dense
    }

    /// The current driver state of slot `i` (meaningful when active; scripted slots follow the agents').
    pub fn driver_state(&self, i: usize) -> &DriverState {
        &self.state[i]
    }

    /// Desired speed and accepted risk of slot `i` this episode.
    pub fn motivation(&self, i: usize) -> (f32, f32) {
        (self.desired[i], self.delta[i])
    }

    /// What every slot got from the last step.
    pub fn outcomes(&self) -> &[Outcome] {
        &self.outcomes
    }

    /// Metrics of the last finished episode.
    pub fn last_episode(&self) -> Option<&EpisodeMetrics> {
        self.last_episode.as_ref()
    }

    /// Vehicles on the road, front to back, scripted ones included (marked).
    pub fn vehicles(&self) -> impl Iterator<Item = VehicleView> + '_ {
        self.road.iter().map(|&i| {
            let i = i as usize;
            let script = self.script(i);
            VehicleView {
                agent: i as u32,
                x: self.x[i],
                speed: self.v[i],
                acceleration: self.acc[i],
                evaluated_risk: self.er[i],
                desired_speed: script.map_or(self.desired[i], |s| s.cruise),
                risk_threshold: if script.is_some() { 0.0 } else { self.delta[i] },
                scripted: script.map(|s| s.kind),
            }
        })
    }

    #[inline]
    fn script(&self, i: usize) -> Option<&Script> {
        i.checked_sub(self.n_agents).map(|k| &self.scripts[k])
    }

    /// The acceleration of scripted slot `i`: its plan's tracking term, kept off the vehicle ahead by the
    /// IDM interaction term, within the road's acceleration limit.
    #[inline]
    fn scripted_acceleration(&self, i: usize) -> f32 {
        let s = &self.scripts[i - self.n_agents];
        let v = self.v[i];
        let mut a = s.tracking(v, self.cfg.road.decision_interval_s);
        if let Some(l) = self.state[i].leaders[0] {
            a -= self.idm.max_acceleration * self.idm.interaction(v, l);
        }
        let max_a = self.cfg.road.max_acceleration;
        a.clamp(-max_a, max_a)
    }

    /// Applies one action per agent slot (`actions[i]` for slot `i`; slots off the road are ignored)
    /// for one decision interval. Actions outside [−1, 1] are clamped and counted; a NaN action of an
    /// active slot is refused before anything moves.
    pub fn step(&mut self, actions: &[f32]) -> Result<StepInfo> {
        let n = self.agents();
        if actions.len() != n {
            return Err(Error::ActionCount { expected: n, got: actions.len() });
        }
        if let Some(&i) = self.acting.iter().find(|&&i| actions[i as usize].is_nan()) {
            return Err(Error::NanAction { vehicle: i as usize });
        }
        self.outcomes.fill(Outcome::NONE);
        let max_a = self.cfg.road.max_acceleration;
        if !self.scripts.is_empty() {
            let now = self.time_s();
            for k in 0..self.road.len() {
                let i = self.road[k] as usize;
                if i >= self.n_agents {
                    let v = self.v[i];
                    self.scripts[i - self.n_agents].advance(&self.cfg.traffic.events, now, v, &mut self.events_rng);
                    self.acc[i] = self.scripted_acceleration(i);
                }
            }
        }
        for &i in &self.acting {
            let i = i as usize;
            let mut u = actions[i];
            if !(-1.0..=1.0).contains(&u) {
                u = u.clamp(-1.0, 1.0);
                self.agents[i].clamped += 1;
                self.totals.clamped += 1;
            }
            self.acc[i] = u * max_a;
            self.outcomes[i].acted = true;
        }
        let acted = self.acting.len();
        self.totals.agent_decisions += acted as u64;

        let dt = self.cfg.substep_s();
        let v_max = self.cfg.road.max_speed;
        for _ in 0..self.cfg.road.substeps {
            for &i in &self.road {
                let i = i as usize;
                let (a, v0) = (self.acc[i], self.v[i]);
                let v1 = v0 + a * dt;
                if v1 < 0.0 {
                    self.x[i] += v0 * v0 / (-2.0 * a);
                    self.v[i] = 0.0;
                } else {
                    self.x[i] += v0 * dt + 0.5 * a * dt * dt;
                    self.v[i] = v1.min(v_max);
                }
            }
            self.resolve_collisions();
            self.remove_exits();
            if self.road.is_empty() {
                break;
            }
        }

        let standing = self.cfg.episode.standstill_speed;
        let mut all_standing = true;
        let mut any_agent = false;
        for k in 0..self.road.len() {
            let i = self.road[k] as usize;
            let r = self.refresh(k);
            if i >= self.n_agents {
                continue;
            }
            self.record(i, r);
            all_standing &= self.v[i] < standing;
            any_agent = true;
            self.outcomes[i] = Outcome { acted: true, reward: r, end: End::Continue, next_observation: self.obs[i] };
        }
        self.decision += 1;
        self.standstill = if any_agent && all_standing { self.standstill + 1 } else { 0 };

        let waiting = self.queue_next < self.order.len();
        let entered = self.try_entry();
        self.blocked = if waiting && !entered { self.blocked + 1 } else { 0 };
        if !self.pending.is_empty() {
            self.place_stopped();
        }
        self.rebuild_acting();

        let ended = self.agents_left == 0
            || self.decision >= self.cfg.episode.max_decisions
            || self.blocked >= self.blocked_limit
            || self.standstill >= self.standstill_limit;
        if ended {
            for &i in &self.acting {
                let o = &mut self.outcomes[i as usize];
                if o.acted {
                    o.end = End::Truncated;
                }
            }
            self.finish_episode();
            self.episode += 1;
            self.start_episode();
        }
        Ok(StepInfo { acted, episode_ended: ended })
    }

    /// Rebuilds the driver state, observation and risk of `road[k]`; returns its reward.
    #[inline]
    fn refresh(&mut self, k: usize) -> f32 {
        let i = self.road[k] as usize;
        let d = self.build_state(k);
        self.state[i] = d;
        self.obs[i] = self.cfg.observation.layout.observe(&d);
        self.er[i] = d.risk().map(|r| r.evaluated);
        d.reward()
    }

    #[inline]
    fn build_state(&self, k: usize) -> DriverState {
        let road = &self.cfg.road;
        let len = road.vehicle_length_m;
        let i = self.road[k] as usize;
        let (xe, ve) = (self.x[i], self.v[i]);
        let mut leaders = [None; LEADERS];
        if k >= 1 {
            let l1 = self.road[k - 1] as usize;
            leaders[0] = Some(Leader { gap: self.x[l1] - len - xe, speed: self.v[l1] });
            if k >= 2 {
                let l2 = self.road[k - 2] as usize;
                leaders[1] = Some(Leader { gap: self.x[l2] - len - self.x[l1], speed: self.v[l2] });
            }
        }
        let ahead = (0..k).rev().map(|m| {
            let j = self.road[m] as usize;
            (self.x[j] - len - xe, self.v[j])
        });
        let zone_speeds = zone_speeds(self.cfg.observation.layout, road.zone_geometry(), ve, ahead);
        DriverState {
            speed: ve,
            desired_speed: self.desired[i],
            risk_threshold: self.delta[i],
            zone_speeds,
            leaders,
            speed_limit: road.speed_limit,
        }
    }

    /// Adds a finished decision of slot `i` (state already refreshed) to the metrics.
    #[inline]
    fn record(&mut self, i: usize, r: f32) {
        let d = &self.state[i];
        let leader = d.leaders[0].map(|l| (l.gap, l.speed, self.er[i].unwrap_or(0.0)));
        self.agents[i].record(d.speed, d.desired_speed, d.risk_threshold, r, leader);
        self.totals.speed_sum += d.speed as f64;
        self.totals.speed_count += 1;
    }

    /// Finds every follower whose front passed its leader's rear in this sub-step: the follower crashed
    /// (r = −1, termination), its leader was hit (truncation); both leave the road.
    fn resolve_collisions(&mut self) {
        let len = self.cfg.road.vehicle_length_m;
        let mut pairs = 0;
        for k in 1..self.road.len() {
            let (f, r) = (self.road[k - 1] as usize, self.road[k] as usize);
            if self.x[f] - len - self.x[r] < 0.0 {
                self.removing[r] = CRASHED;
                self.impact[r] = self.v[r] - self.v[f];
                if self.removing[f] == KEEP {
                    self.removing[f] = HIT;
                }
                if r < self.n_agents {
                    self.totals.collisions += 1;
                } else {
                    self.totals.scripted_collisions += 1;
                }
                pairs += 1;
            }
        }
        if pairs == 0 {
            return;
        }
        let left_at = self.decision + 1;
        for k in 0..self.road.len() {
            let i = self.road[k] as usize;
            let mark = self.removing[i];
            if mark == KEEP || i >= self.n_agents {
                continue;
            }
            let r = self.refresh(k);
            let (reward, end) = if mark == CRASHED {
                (self.cfg.reward.collision(self.impact[i]), End::Terminated)
            } else {
                (r, End::Truncated)
            };
            self.record(i, reward);
            self.outcomes[i] = Outcome { acted: true, reward, end, next_observation: self.obs[i] };
            let acc = &mut self.agents[i];
            acc.collided = true;
            acc.left_at = Some(left_at);
        }
        let (removing, status, agents) = (&mut self.removing, &mut self.status, self.n_agents);
        let mut gone = 0;
        self.road.retain(|&i| {
            let i = i as usize;
            if removing[i] == KEEP {
                return true;
            }
            removing[i] = KEEP;
            status[i] = Status::Gone;
            gone += (i < agents) as usize;
            false
        });
        self.agents_left -= gone;
    }

    /// Test support: puts `(slot, x, v)` vehicles on the road (front first) and refreshes them.
    #[cfg(test)]
    pub(crate) fn test_place(&mut self, vehicles: &[(u32, f32, f32)]) {
        for s in &mut self.status {
            *s = Status::Gone;
        }
        self.road.clear();
        for &(i, x, v) in vehicles {
            self.x[i as usize] = x;
            self.v[i as usize] = v;
            self.status[i as usize] = Status::Active;
            self.agents[i as usize].entered_at = Some(self.decision);
            self.road.push(i);
        }
        self.queue_next = self.order.len();
        self.pending.clear();
        self.agents_left = vehicles.len();
        for k in 0..self.road.len() {
            self.refresh(k);
        }
        self.rebuild_acting();
    }
}
