//! The N-step writer: one agent's decision stream → transitions
//! `(o_t, u_t, R = Σ_{k<n} γ^k r_{t+k}, d = γ^n or 0, o_{t+n})` with n ≤ N (docs/ALGORITHM.md).
//!
//! A termination inside the window gives d = 0 to every open window and cuts them; a truncation (exit,
//! time limit, being hit) flushes every open window with its bootstrap discount γ^n.

use genepi_proto::Transitions;
use genepi_proto::transitions::TransitionRef;
use genepi_sim::{End, OBS_DIM, Observation};

/// One pending decision.
#[derive(Debug, Clone, Copy)]
struct Entry {
    obs: Observation,
    action: f32,
    reward: f32,
    version: u64,
}

/// One decision of an agent and its outcome.
#[derive(Debug, Clone, Copy)]
pub struct Decision<'a> {
    /// o_t.
    pub obs: &'a Observation,
    /// u_t (with its exploration noise).
    pub action: f32,
    /// Version of the policy that chose u_t.
    pub version: u64,
    /// r_t.
    pub reward: f32,
    /// How the decision ended.
    pub end: End,
    /// o_{t+1}.
    pub next_obs: &'a Observation,
}

/// The writer of one agent.
#[derive(Debug, Clone)]
pub struct NStepWriter {
    agent: u32,
    n: usize,
    gamma: f32,
    /// Ring of the last decisions not yet written (at most `n`).
    window: Vec<Entry>,
    head: usize,
    len: usize,
}

impl NStepWriter {
    /// A writer for `agent` with horizon `n` (≥ 1) and discount `gamma`.
    pub fn new(agent: u32, n: usize, gamma: f32) -> Self {
        let n = n.max(1);
        let blank = Entry { obs: [0.0; OBS_DIM], action: 0.0, reward: 0.0, version: 0 };
        Self { agent, n, gamma, window: vec![blank; n], head: 0, len: 0 }
    }

    /// Decisions waiting for their window to fill.
    pub fn pending(&self) -> usize {
        self.len
    }

    fn entry(&self, k: usize) -> &Entry {
        &self.window[(self.head + k) % self.n]
    }

    /// Writes the transition of the oldest pending decision, looking `len` decisions ahead, with
    /// discount `gamma^len` (or 0), and drops it from the window.
    fn emit_oldest(&mut self, next_obs: &Observation, terminal: bool, out: &mut Transitions) {
        let mut ret = 0.0f32;
        let mut g = 1.0f32;
        for k in 0..self.len {
            ret += g * self.entry(k).reward;
            g *= self.gamma;
        }
        let e = *self.entry(0);
        let discount = if terminal { 0.0 } else { g };
        out.push(TransitionRef {
            observation: &e.obs,
            action: std::slice::from_ref(&e.action),
            reward: ret,
            discount,
            next_observation: next_obs,
            agent_id: self.agent,
            policy_version: e.version,
        })
        .expect("the writer's rows have the road's dimensions");
        self.head = (self.head + 1) % self.n;
        self.len -= 1;
    }

    /// Adds a decision with its outcome; writes every transition it completes into `out`. Returns how
    /// many were written.
    pub fn push(&mut self, d: Decision<'_>, out: &mut Transitions) -> usize {
        let Decision { obs, action, version, reward, end, next_obs } = d;
        let slot = (self.head + self.len) % self.n;
        self.window[slot] = Entry { obs: *obs, action, reward, version };
        self.len += 1;
        let mut written = 0;
        match end {
            End::Continue => {
                if self.len == self.n {
                    self.emit_oldest(next_obs, false, out);
                    written = 1;
                }
            }
            End::Terminated | End::Truncated => {
                let terminal = end == End::Terminated;
                while self.len > 0 {
                    self.emit_oldest(next_obs, terminal, out);
                    written += 1;
                }
                self.head = 0;
            }
        }
        written
    }

    /// Drops the pending decisions (the agent's stream ended without an outcome).
    pub fn reset(&mut self) {
        self.head = 0;
        self.len = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn obs(k: f32) -> Observation {
        let mut o = [0.0; OBS_DIM];
        o[0] = k;
        o
    }

    fn close(a: f32, b: f32) -> bool {
        (a - b).abs() < 1e-6
    }

    /// `(o_t index, u_t, version, r_t, end, o_{t+1} index)`.
    fn push(
        w: &mut NStepWriter,
        (o, action, version, reward, end, n): (f32, f32, u64, f32, End, f32),
        out: &mut Transitions,
    ) -> usize {
        w.push(Decision { obs: &obs(o), action, version, reward, end, next_obs: &obs(n) }, out)
    }

    #[test]
    fn full_windows_by_hand() {
        // N = 3, γ = 0.5, rewards 1, 2, 3, 4: the first transition is R = 1 + 0.5·2 + 0.25·3 = 2.75,
        // d = 0.125, next = o_3; the second R = 2 + 1.5 + 1 = 4.5 from o_1 to o_4.
        let mut w = NStepWriter::new(7, 3, 0.5);
        let mut out = Transitions::with_capacity(OBS_DIM, 1, 8);
        for t in 0..4 {
            let n = push(
                &mut w,
                (t as f32, 0.1 * t as f32, 10 + t, (t + 1) as f32, End::Continue, t as f32 + 1.0),
                &mut out,
            );
            assert_eq!(n, usize::from(t >= 2));
        }
        assert_eq!(out.len(), 2);
        let t0 = out.get(0).unwrap();
        assert!(close(t0.reward, 2.75) && close(t0.discount, 0.125));
        assert_eq!((t0.observation[0], t0.next_observation[0], t0.agent_id, t0.policy_version), (0.0, 3.0, 7, 10));
        assert!(close(t0.action[0], 0.0));
        let t1 = out.get(1).unwrap();
        assert!(close(t1.reward, 4.5) && close(t1.discount, 0.125));
        assert_eq!((t1.observation[0], t1.next_observation[0]), (1.0, 4.0));
    }

    #[test]
    fn termination_inside_the_window() {
        // N = 3, γ = 0.5: rewards 1, then −1 with a termination at the second decision.
        let mut w = NStepWriter::new(0, 3, 0.5);
        let mut out = Transitions::with_capacity(OBS_DIM, 1, 4);
        push(&mut w, (0.0, 0.0, 0, 1.0, End::Continue, 1.0), &mut out);
        let n = push(&mut w, (1.0, 0.0, 0, -1.0, End::Terminated, 2.0), &mut out);
        assert_eq!(n, 2);
        let (a, b) = (out.get(0).unwrap(), out.get(1).unwrap());
        assert!(close(a.reward, 1.0 - 0.5) && a.discount == 0.0, "{a:?}");
        assert!(close(b.reward, -1.0) && b.discount == 0.0, "{b:?}");
        assert_eq!(w.pending(), 0);
    }

    #[test]
    fn truncation_flushes_with_bootstrap() {
        // N = 5, γ = 0.85: three decisions then an exit. Windows of 3, 2 and 1 decisions, all
        // bootstrapping from the exit state with γ^3, γ^2, γ.
        let g = 0.85f32;
        let mut w = NStepWriter::new(0, 5, g);
        let mut out = Transitions::with_capacity(OBS_DIM, 1, 4);
        push(&mut w, (0.0, 0.0, 0, 0.5, End::Continue, 1.0), &mut out);
        push(&mut w, (1.0, 0.0, 0, 0.6, End::Continue, 2.0), &mut out);
        assert!(out.is_empty());
        let n = push(&mut w, (2.0, 0.0, 0, 0.7, End::Truncated, 9.0), &mut out);
        assert_eq!(n, 3);
        let want = [(0.5 + g * 0.6 + g * g * 0.7, g.powi(3)), (0.6 + g * 0.7, g * g), (0.7, g)];
        for (k, (r, d)) in want.into_iter().enumerate() {
            let t = out.get(k).unwrap();
            assert!(close(t.reward, r) && close(t.discount, d), "{k}: {t:?}");
            assert_eq!(t.next_observation[0], 9.0);
        }
        // The writer starts afresh: the next decision opens a new window.
        let n = push(&mut w, (20.0, 0.0, 0, 1.0, End::Truncated, 21.0), &mut out);
        assert_eq!(n, 1);
        assert_eq!(out.get(3).unwrap().observation[0], 20.0);
    }

    #[test]
    fn one_step_writer_is_plain_td() {
        let mut w = NStepWriter::new(0, 1, 0.85);
        let mut out = Transitions::with_capacity(OBS_DIM, 1, 2);
        assert_eq!(push(&mut w, (0.0, 0.3, 0, 0.9, End::Continue, 1.0), &mut out), 1);
        let t = out.get(0).unwrap();
        assert!(close(t.reward, 0.9) && close(t.discount, 0.85));
    }
}
