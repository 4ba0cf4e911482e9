//! Vehicles coming and going on a [`Segment`]: exits past the road's end, entries from the queue (the
//! entry rule, dense entries), stopped vehicles appearing where they can be seen, and each episode's
//! start (fresh draws, the training events) and end (its metrics).

use super::{Segment, Status};
use crate::metrics::{AgentAccumulator, SegmentAccumulator};
use crate::observation::{Leader, risk};
use crate::script::{EpisodeEvents, ScriptKind, draw};
use crate::segment::outcome::{End, Outcome};

impl Segment {
    /// Removes the vehicles whose front passed x = L (truncation).
    pub(super) fn remove_exits(&mut self) {
        let length = self.cfg.road.length_m;
        while let Some(&i) = self.road.first() {
            let i = i as usize;
            if self.x[i] < length {
                break;
            }
            if i >= self.n_agents {
                self.status[i] = Status::Gone;
                self.road.remove(0);
                continue;
            }
            let r = self.refresh(0);
            self.record(i, r);
            self.outcomes[i] = Outcome { acted: true, reward: r, end: End::Truncated, next_observation: self.obs[i] };
            let acc = &mut self.agents[i];
            acc.exited = true;
            acc.left_at = Some(self.decision + 1);
            self.totals.exits += 1;
            self.status[i] = Status::Gone;
            self.agents_left -= 1;
            self.road.remove(0);
        }
    }

    /// Lets the next queued vehicle in when the gap behind the last vehicle is at least v_init × h_entry
    /// and its evaluated risk at entry is below the limit.
    pub(super) fn try_entry(&mut self) -> bool {
        let Some(&i) = self.order.get(self.queue_next) else {
            return false;
        };
        let i = i as usize;
        let vi = self.v_init[i];
        if let Some(&j) = self.road.last() {
            let j = j as usize;
            let gap = self.x[j] - self.cfg.road.vehicle_length_m;
            if gap < (vi * self.h_entry[i]).max(self.entry_min_gap) {
                return false;
            }
            if risk(vi, Leader { gap, speed: self.v[j] }).evaluated >= self.entry_max_risk {
                return false;
            }
            if self.dense {
                let (b, vl) = (self.cfg.traffic.events.dense_entry.stopping_deceleration, self.v[j]);
                let dt = self.cfg.road.decision_interval_s;
                if gap < self.entry_min_gap + vi * dt + (vi * vi - vl * vl).max(0.0) / (2.0 * b) {
                    return false;
                }
            }
        }
        self.x[i] = 0.0;
        self.v[i] = vi;
        self.acc[i] = 0.0;
        self.status[i] = Status::Active;
        self.road.push(i as u32);
        self.queue_next += 1;
        if i < self.n_agents {
            self.agents[i].entered_at = Some(self.decision);
        } else {
            let now = self.time_s();
            self.scripts[i - self.n_agents].start(&self.cfg.traffic.events, now, &mut self.events_rng);
        }
        self.refresh(self.road.len() - 1);
        true
    }

    /// Puts the stopped vehicles whose time has come on the lane, each where the vehicle behind it can
    /// still stop (at the family's stopping deceleration, after one decision of reaction) and clear of the
    /// vehicle ahead; one that does not fit yet waits.
    pub(super) fn place_stopped(&mut self) {
        let now = self.time_s();
        let len = self.cfg.road.vehicle_length_m;
        let dt = self.cfg.road.decision_interval_s;
        let b = self.cfg.traffic.events.stopped_vehicle.stopping_deceleration;
        let mut p = 0;
        while p < self.pending.len() {
            let i = self.pending[p] as usize;
            let s = self.scripts[i - self.n_agents];
            if now < s.appear_at_s {
                p += 1;
                continue;
            }
            let x = s.position_m.clamp(len, self.cfg.road.length_m - 2.0 * len);
            let k = self.road.iter().position(|&j| self.x[j as usize] < x).unwrap_or(self.road.len());
            let clear_ahead = k == 0 || self.x[self.road[k - 1] as usize] - len - x >= len;
            let stoppable = self.road.get(k).is_none_or(|&j| {
                let v = self.v[j as usize];
                x - len - self.x[j as usize] >= v * dt + v * v / (2.0 * b) + len
            });
            if !(clear_ahead && stoppable) {
                p += 1;
                continue;
            }
            self.pending.swap_remove(p);
            self.x[i] = x;
            self.v[i] = 0.0;
            self.acc[i] = 0.0;
            self.status[i] = Status::Active;
            self.road.insert(k, i as u32);
            self.scripts[i - self.n_agents].start(&self.cfg.traffic.events, now, &mut self.events_rng);
            // The vehicle behind sees it at once.
            self.refresh(k);
            if k + 1 < self.road.len() {
                self.refresh(k + 1);
                if k + 2 < self.road.len() {
                    self.refresh(k + 2);
                }
            }
        }
    }

    pub(super) fn rebuild_acting(&mut self) {
        self.acting.clear();
        let n = self.n_agents as u32;
        self.acting.extend(self.road.iter().copied().filter(|&i| i < n));
    }

    pub(super) fn finish_episode(&mut self) {
        let decision_s = self.cfg.road.decision_interval_s;
        let mut m = self.last_episode.take().unwrap_or_default();
        m.episode = self.episode;
        m.agents.clear();
        for i in 0..self.agents() {
            m.agents.push(self.agents[i].finish(i as u32, self.desired[i], self.delta[i], decision_s, self.decision));
        }
        m.segment = self.totals.finish(self.decision, decision_s);
        self.last_episode = Some(m);
    }

    /// Fresh draws for every slot, everyone queued, the first vehicle on the road.
    pub(super) fn start_episode(&mut self) {
        let limit = self.cfg.road.speed_limit as f64;
        let (t, m) = (&self.cfg.traffic, &self.cfg.motivation);
        for i in 0..self.agents() {
            self.desired[i] = (limit * m.desired_speed_factor.sample(i, &mut self.rng)) as f32;
            self.delta[i] = m.risk_threshold.sample(i, &mut self.rng) as f32;
            self.v_init[i] = t.initial_speed.sample(i, &mut self.rng) as f32;
            self.h_entry[i] = t.entry_headway_s.sample(i, &mut self.rng) as f32;
            self.status[i] = Status::Queued;
            self.er[i] = None;
            self.acc[i] = 0.0;
            self.agents[i] = AgentAccumulator::new();
        }
        self.draw_events();
        self.road.clear();
        self.acting.clear();
        self.agents_left = self.n_agents;
        self.queue_next = 0;
        self.decision = 0;
        self.blocked = 0;
        self.standstill = 0;
        self.totals = SegmentAccumulator::default();
        self.try_entry();
        self.place_stopped();
        self.rebuild_acting();
    }

    /// This episode's training events: scripted vehicles into the queue (or waiting to appear) and, for a
    /// dense entry, the agents' entry draws replaced. Draws only from `events_rng`.
    pub(super) fn draw_events(&mut self) {
        let n = self.n_agents;
        self.order.clear();
        self.order.extend(0..n as u32);
        self.pending.clear();
        for s in &mut self.status[n..] {
            *s = Status::Gone;
        }
        self.entry_max_risk = self.cfg.traffic.entry_max_risk;
        self.entry_min_gap = 0.0;
        self.dense = false;
        let events = &self.cfg.traffic.events;
        let drawn = EpisodeEvents::draw(events, &mut self.events_rng);
        self.scripts.clear();
        self.scripts.extend(drawn.scripts);
        if drawn.dense_entry {
            let d = &events.dense_entry;
            for i in 0..n {
                self.v_init[i] = draw(&d.initial_speed, &mut self.events_rng);
                self.h_entry[i] = draw(&d.entry_headway_s, &mut self.events_rng);
            }
            self.entry_max_risk = d.entry_max_risk;
            self.entry_min_gap = d.min_gap_m;
            self.dense = true;
        }
        let headway =
            if drawn.dense_entry { &events.dense_entry.entry_headway_s } else { &self.cfg.traffic.entry_headway_s };
        for k in 0..self.scripts.len() {
            let i = n + k;
            let s = self.scripts[k];
            self.er[i] = None;
            self.acc[i] = 0.0;
            self.status[i] = Status::Queued;
            if s.kind == ScriptKind::Stopped {
                self.pending.push(i as u32);
                continue;
            }
            self.v_init[i] = s.initial_speed;
            self.h_entry[i] = draw(headway, &mut self.events_rng);
            let at = (s.queue_position * self.order.len() as f32).round() as usize;
            self.order.insert(at.min(self.order.len()), i as u32);
        }
    }
}
