//! One batched decision over several segments: gather who acts and what each one is fed, call the
//! policy or driver once for all of them, scatter the actions back to each segment's slots. Training
//! ([`crate::Actor`]), evaluation ([`crate::rollout`]) and `genepi eval` all decide this way.

use crate::driver::Driver;
use crate::error::Result;
use genepi_policy::PolicySet;
use genepi_sim::{EpisodeMetrics, Observation, Segment};

/// The scratch of one batched decision over several segments, reused from decision to decision.
/// Entry `i` of each column is one acting vehicle, segment by segment, front to back.
#[derive(Debug, Clone)]
pub struct DecisionBatch<I> {
    /// Global agent id of each acting vehicle: its segment's offset plus its slot.
    pub ids: Vec<u32>,
    /// Segment and slot of each.
    pub places: Vec<(usize, usize)>,
    /// What each is fed (an observation, a driver state).
    pub inputs: Vec<I>,
    /// The action chosen for each.
    pub actions: Vec<f32>,
    /// `ids` modulo a policy set's agents, when some are beyond it.
    policy_ids: Vec<u32>,
}

impl<I> Default for DecisionBatch<I> {
    fn default() -> Self {
        Self { ids: Vec::new(), places: Vec::new(), inputs: Vec::new(), actions: Vec::new(), policy_ids: Vec::new() }
    }
}

impl<I> DecisionBatch<I> {
    /// An empty batch.
    pub fn new() -> Self {
        Self::default()
    }

    /// Vehicles gathered.
    pub fn len(&self) -> usize {
        self.ids.len()
    }

    /// Whether no vehicle was gathered.
    pub fn is_empty(&self) -> bool {
        self.ids.is_empty()
    }

    /// Gathers the active vehicles of every segment `s` that `live(s)` keeps: global id
    /// `offsets[s] + slot`, input `input(segment, slot)`. The last decision's entries are cleared first.
    pub fn gather(
        &mut self,
        segments: &[Segment],
        offsets: &[u32],
        mut live: impl FnMut(usize) -> bool,
        mut input: impl FnMut(&Segment, usize) -> I,
    ) {
        self.ids.clear();
        self.places.clear();
        self.inputs.clear();
        for (s, seg) in segments.iter().enumerate().filter(|&(s, _)| live(s)) {
            for &slot in seg.active() {
                self.ids.push(offsets[s] + slot);
                self.places.push((s, slot as usize));
                self.inputs.push(input(seg, slot as usize));
            }
        }
    }

    /// One call of `decide(inputs, ids, actions)` for every gathered vehicle (the actions sized first).
    pub fn decide(&mut self, decide: impl FnOnce(&[I], &[u32], &mut [f32]) -> Result<()>) -> Result<()> {
        self.actions.resize(self.ids.len(), 0.0);
        decide(&self.inputs, &self.ids, &mut self.actions)
    }

    /// Writes each vehicle's action into `actions[segment][slot]`.
    pub fn scatter(&self, actions: &mut [Vec<f32>]) {
        for (&(s, slot), &u) in self.places.iter().zip(&self.actions) {
            actions[s][slot] = u;
        }
    }
}

impl DecisionBatch<Observation> {
    /// Gathers every active vehicle of `segments` with its observation (see [`DecisionBatch::gather`]).
    pub fn gather_observations(&mut self, segments: &[Segment], offsets: &[u32]) {
        self.gather(segments, offsets, |_| true, |seg, slot| seg.observations()[slot]);
    }

    /// One forward pass of `policy` for every gathered observation, noise-free. Agent ids are taken
    /// modulo the set's agents (as [`crate::PolicyDriver`] does), so a set trained for fewer agents
    /// drives any number.
    pub fn act(&mut self, policy: &PolicySet) -> Result<()> {
        let n = policy.agents().max(1) as u32;
        let ids = if self.ids.iter().all(|&a| a < n) {
            &self.ids
        } else {
            self.policy_ids.clear();
            self.policy_ids.extend(self.ids.iter().map(|&a| a % n));
            &self.policy_ids
        };
        self.actions.resize(ids.len(), 0.0);
        Ok(policy.act(self.inputs.as_flattened(), ids, &mut self.actions)?)
    }
}

/// Runs `segments` noise-free, one batched call of `driver` per decision over all of them, until each
/// has finished its first episode. `offsets[i]` is the agent id of slot 0 of segment i. After each
/// decision that did not end segment i's episode, `observe(i, segment)` sees the state. Returns each
/// segment's episode metrics.
pub fn rollout(
    segments: &mut [Segment],
    offsets: &[u32],
    driver: &mut dyn Driver,
    mut observe: impl FnMut(usize, &Segment),
) -> Result<Vec<EpisodeMetrics>> {
    let mut done: Vec<Option<EpisodeMetrics>> = vec![None; segments.len()];
    let mut actions: Vec<Vec<f32>> = segments.iter().map(|s| vec![0.0; s.agents()]).collect();
    let mut batch = DecisionBatch::new();
    while done.iter().any(Option::is_none) {
        batch.gather(segments, offsets, |s| done[s].is_none(), |seg, slot| *seg.driver_state(slot));
        batch.decide(|states, ids, out| driver.act(states, ids, out))?;
        batch.scatter(&mut actions);
        for (s, seg) in segments.iter_mut().enumerate() {
            if done[s].is_some() {
                continue;
            }
            if seg.step(&actions[s])?.episode_ended {
                done[s] = seg.last_episode().cloned();
            } else {
                observe(s, seg);
            }
        }
    }
    Ok(done.into_iter().map(|m| m.expect("every segment finished")).collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use genepi_sim::SegmentConfig;

    #[test]
    fn gathers_segment_by_segment_and_scatters_back() {
        let mut cfg = SegmentConfig::default();
        cfg.traffic.vehicles = 3;
        let mut segs: Vec<Segment> = (0..2).map(|s| Segment::new(cfg.clone(), 7 + s).unwrap()).collect();
        for seg in &mut segs {
            for _ in 0..100 {
                if !seg.active().is_empty() {
                    break;
                }
                seg.step(&[0.0; 3]).unwrap();
            }
        }
        let offsets = [0, 3];
        let mut b = DecisionBatch::new();
        b.gather(&segs, &offsets, |_| true, |_, slot| slot);
        let expected: Vec<u32> =
            segs.iter().zip(offsets).flat_map(|(s, o)| s.active().iter().map(move |&slot| o + slot)).collect();
        assert_eq!(b.ids, expected);
        assert!(!b.is_empty() && b.len() == b.inputs.len());
        b.decide(|inputs, ids, out| {
            for (o, (&i, &id)) in out.iter_mut().zip(inputs.iter().zip(ids)) {
                *o = id as f32 + i as f32 / 10.0;
            }
            Ok(())
        })
        .unwrap();
        let mut actions = vec![vec![-9.0; 3]; 2];
        b.scatter(&mut actions);
        for (i, &(s, slot)) in b.places.iter().enumerate() {
            assert_eq!(actions[s][slot], b.actions[i]);
        }
        // A segment left out is gathered from no more.
        b.gather(&segs, &offsets, |s| s == 1, |_, slot| slot);
        assert!(b.places.iter().all(|&(s, _)| s == 1));
    }
}
