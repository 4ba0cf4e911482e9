//! Columnar batches of N-step transitions and their wire form.
//!
//! A [`Transitions`] value always holds `len()` complete rows: every constructor and conversion checks
//! lengths, dimensions and values, and names the offending field when it refuses.

use crate::pb;

/// Why a wire batch was refused: the field and the problem.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{field}: {problem}")]
pub struct WireError {
    /// The message field at fault, e.g. `observation` or `discount[3]`.
    pub field: String,
    /// What is wrong with it.
    pub problem: String,
}

impl WireError {
    /// A refusal of `field` because of `problem`.
    pub fn new(field: impl Into<String>, problem: impl Into<String>) -> Self {
        Self { field: field.into(), problem: problem.into() }
    }
}

impl From<WireError> for tonic::Status {
    fn from(e: WireError) -> Self {
        tonic::Status::invalid_argument(e.to_string())
    }
}

/// A batch of N-step transitions `(o, u, R, d, o')`, column by column.
///
/// Shapes (with `n = len()`): `observation`, `next_observation`: `[n, observation_dim]`; `action`:
/// `[n, action_dim]`; `reward`, `discount`, `agent_id`, `policy_version`: `[n]`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Transitions {
    /// Floats per observation.
    pub observation_dim: usize,
    /// Floats per action.
    pub action_dim: usize,
    /// `o_t`, row-major.
    pub observation: Vec<f32>,
    /// `u_t`, row-major.
    pub action: Vec<f32>,
    /// N-step discounted reward.
    pub reward: Vec<f32>,
    /// `gamma^n`, or 0 after a termination.
    pub discount: Vec<f32>,
    /// `o_{t+n}`, row-major.
    pub next_observation: Vec<f32>,
    /// The agent that made the decisions.
    pub agent_id: Vec<u32>,
    /// The policy version that chose `u_t`.
    pub policy_version: Vec<u64>,
}

/// One transition borrowed from a [`Transitions`] batch, or to be pushed into one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TransitionRef<'a> {
    /// `o_t`.
    pub observation: &'a [f32],
    /// `u_t`.
    pub action: &'a [f32],
    /// N-step discounted reward.
    pub reward: f32,
    /// `gamma^n`, or 0 after a termination.
    pub discount: f32,
    /// `o_{t+n}`.
    pub next_observation: &'a [f32],
    /// The agent.
    pub agent_id: u32,
    /// The policy version.
    pub policy_version: u64,
}

impl Transitions {
    /// An empty batch with room for `capacity` transitions.
    pub fn with_capacity(observation_dim: usize, action_dim: usize, capacity: usize) -> Self {
        Self {
            observation_dim,
            action_dim,
            observation: Vec::with_capacity(capacity * observation_dim),
            action: Vec::with_capacity(capacity * action_dim),
            reward: Vec::with_capacity(capacity),
            discount: Vec::with_capacity(capacity),
            next_observation: Vec::with_capacity(capacity * observation_dim),
            agent_id: Vec::with_capacity(capacity),
            policy_version: Vec::with_capacity(capacity),
        }
    }

    /// Number of transitions.
    pub fn len(&self) -> usize {
        self.reward.len()
    }

    /// True when the batch holds no transition.
    pub fn is_empty(&self) -> bool {
        self.reward.is_empty()
    }

    /// Removes every transition, keeping the allocations.
    pub fn clear(&mut self) {
        self.observation.clear();
        self.action.clear();
        self.reward.clear();
        self.discount.clear();
        self.next_observation.clear();
        self.agent_id.clear();
        self.policy_version.clear();
    }

    /// Appends one transition; its slices must have this batch's dimensions.
    pub fn push(&mut self, t: TransitionRef<'_>) -> Result<(), WireError> {
        check_len("observation", t.observation.len(), self.observation_dim)?;
        check_len("action", t.action.len(), self.action_dim)?;
        check_len("next_observation", t.next_observation.len(), self.observation_dim)?;
        self.observation.extend_from_slice(t.observation);
        self.action.extend_from_slice(t.action);
        self.reward.push(t.reward);
        self.discount.push(t.discount);
        self.next_observation.extend_from_slice(t.next_observation);
        self.agent_id.push(t.agent_id);
        self.policy_version.push(t.policy_version);
        Ok(())
    }

    /// Appends every transition of `other`, which must have this batch's dimensions.
    pub fn append(&mut self, other: &Transitions) -> Result<(), WireError> {
        if (other.observation_dim, other.action_dim) != (self.observation_dim, self.action_dim) {
            return Err(WireError::new(
                "observation_dim",
                format!(
                    "cannot append a {}×{} batch to a {}×{} one",
                    other.observation_dim, other.action_dim, self.observation_dim, self.action_dim
                ),
            ));
        }
        self.observation.extend_from_slice(&other.observation);
        self.action.extend_from_slice(&other.action);
        self.reward.extend_from_slice(&other.reward);
        self.discount.extend_from_slice(&other.discount);
        self.next_observation.extend_from_slice(&other.next_observation);
        self.agent_id.extend_from_slice(&other.agent_id);
        self.policy_version.extend_from_slice(&other.policy_version);
        Ok(())
    }

    /// Drops the first `n` transitions (all of them when `n` ≥ the length).
    pub fn drop_front(&mut self, n: usize) {
        let n = n.min(self.len());
        let (o, a) = (self.observation_dim, self.action_dim);
        self.observation.drain(..n * o);
        self.action.drain(..n * a);
        self.reward.drain(..n);
        self.discount.drain(..n);
        self.next_observation.drain(..n * o);
        self.agent_id.drain(..n);
        self.policy_version.drain(..n);
    }

    /// Transition `i`, borrowed.
    pub fn get(&self, i: usize) -> Option<TransitionRef<'_>> {
        if i >= self.len() {
            return None;
        }
        let (o, a) = (self.observation_dim, self.action_dim);
        Some(TransitionRef {
            observation: &self.observation[i * o..(i + 1) * o],
            action: &self.action[i * a..(i + 1) * a],
            reward: self.reward[i],
            discount: self.discount[i],
            next_observation: &self.next_observation[i * o..(i + 1) * o],
            agent_id: self.agent_id[i],
            policy_version: self.policy_version[i],
        })
    }

    /// Checks that every column has the length its dimensions imply and that every value is usable:
    /// finite numbers, discounts in [0, 1], non-zero dimensions.
    pub fn validate(&self) -> Result<(), WireError> {
        if self.observation_dim == 0 {
            return Err(WireError::new("observation_dim", "must be at least 1"));
        }
        if self.action_dim == 0 {
            return Err(WireError::new("action_dim", "must be at least 1"));
        }
        let n = self.reward.len();
        check_len("observation", self.observation.len(), n * self.observation_dim)?;
        check_len("action", self.action.len(), n * self.action_dim)?;
        check_len("discount", self.discount.len(), n)?;
        check_len("next_observation", self.next_observation.len(), n * self.observation_dim)?;
        check_len("agent_id", self.agent_id.len(), n)?;
        check_len("policy_version", self.policy_version.len(), n)?;
        check_finite("observation", &self.observation)?;
        check_finite("action", &self.action)?;
        check_finite("reward", &self.reward)?;
        check_finite("next_observation", &self.next_observation)?;
        for (i, d) in self.discount.iter().enumerate() {
            if !(0.0..=1.0).contains(d) {
                return Err(WireError::new(format!("discount[{i}]"), format!("{d} is outside [0, 1]")));
            }
        }
        Ok(())
    }

    /// The wire form of this batch, for `table` (a copy of its columns; `From` moves them).
    pub fn to_proto(&self, table: &str) -> pb::TransitionBatch {
        pb::TransitionBatch { table: table.to_owned(), ..self.clone().into() }
    }
}

impl From<Transitions> for pb::TransitionBatch {
    /// The wire form, with an empty table name (set `table` before sending).
    fn from(t: Transitions) -> Self {
        pb::TransitionBatch {
            table: String::new(),
            size: t.len() as u32,
            observation_dim: t.observation_dim as u32,
            action_dim: t.action_dim as u32,
            observation: t.observation,
            action: t.action,
            reward: t.reward,
            discount: t.discount,
            next_observation: t.next_observation,
            agent_id: t.agent_id,
            policy_version: t.policy_version,
            key: Vec::new(),
            probability: Vec::new(),
            weight: Vec::new(),
            writer: String::new(),
            sequence: 0,
            offset: 0,
        }
    }
}

impl TryFrom<pb::TransitionBatch> for Transitions {
    type Error = WireError;

    /// Checks `size` against every column, the dimensions, and every value (see [`Transitions::validate`]).
    /// The sample-only columns (`key`, `probability`, `weight`) are ignored here.
    fn try_from(b: pb::TransitionBatch) -> Result<Self, WireError> {
        let n = b.size as usize;
        check_len("reward", b.reward.len(), n)?;
        let t = Transitions {
            observation_dim: b.observation_dim as usize,
            action_dim: b.action_dim as usize,
            observation: b.observation,
            action: b.action,
            reward: b.reward,
            discount: b.discount,
            next_observation: b.next_observation,
            agent_id: b.agent_id,
            policy_version: b.policy_version,
        };
        t.validate()?;
        Ok(t)
    }
}

/// The sample-only columns of a sampled wire batch, checked against its size.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SampleInfo {
    /// Item keys, for priority updates.
    pub key: Vec<u64>,
    /// Probability with which each item was drawn.
    pub probability: Vec<f64>,
    /// Importance weights, maximum 1.
    pub weight: Vec<f32>,
}

impl SampleInfo {
    /// Splits a sampled wire batch into its transitions and its sampling columns, checking both.
    pub fn split(mut b: pb::TransitionBatch) -> Result<(Transitions, SampleInfo), WireError> {
        let n = b.size as usize;
        let info = SampleInfo {
            key: std::mem::take(&mut b.key),
            probability: std::mem::take(&mut b.probability),
            weight: std::mem::take(&mut b.weight),
        };
        check_len("key", info.key.len(), n)?;
        check_len("probability", info.probability.len(), n)?;
        check_len("weight", info.weight.len(), n)?;
        check_finite("weight", &info.weight)?;
        Ok((Transitions::try_from(b)?, info))
    }
}

fn check_len(field: &str, got: usize, want: usize) -> Result<(), WireError> {
    if got == want { Ok(()) } else { Err(WireError::new(field, format!("has {got} values, expected {want}"))) }
}

fn check_finite(field: &str, values: &[f32]) -> Result<(), WireError> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(i) => Err(WireError::new(format!("{field}[{i}]"), format!("{} is not finite", values[i]))),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(n: usize) -> Transitions {
        let mut t = Transitions::with_capacity(3, 1, n);
        for i in 0..n {
            let f = i as f32;
            t.push(TransitionRef {
                observation: &[f, f + 0.5, -f],
                action: &[0.25 - 0.1 * f],
                reward: 0.5 * f,
                discount: if i % 2 == 0 { 0.85 } else { 0.0 },
                next_observation: &[f + 1.0, f, 2.0 * f],
                agent_id: i as u32 % 4,
                policy_version: 7 + i as u64,
            })
            .unwrap();
        }
        t
    }

    #[test]
    fn round_trip_through_the_wire() {
        let t = sample(5);
        let wire = t.to_proto("shared");
        assert_eq!(wire.table, "shared");
        assert_eq!(wire.size, 5);
        let back = Transitions::try_from(wire).unwrap();
        assert_eq!(back, t);
        let back2 = Transitions::try_from(pb::TransitionBatch::from(t.clone())).unwrap();
        assert_eq!(back2, t);
        assert_eq!(back.get(3).unwrap().agent_id, 3);
        assert_eq!(back.get(3).unwrap().next_observation, &[4.0, 3.0, 6.0]);
        assert!(back.get(5).is_none());
    }

    #[test]
    fn wrong_lengths_are_refused_with_the_field_name() {
        type Damage = fn(&mut pb::TransitionBatch);
        let fields: [(&str, Damage); 7] = [
            ("observation", |b| {
                b.observation.pop();
            }),
            ("action", |b| b.action.push(0.0)),
            ("reward", |b| {
                b.reward.pop();
            }),
            ("discount", |b| {
                b.discount.pop();
            }),
            ("next_observation", |b| b.next_observation.push(1.0)),
            ("agent_id", |b| {
                b.agent_id.pop();
            }),
            ("policy_version", |b| b.policy_version.push(1)),
        ];
        for (field, damage) in fields {
            let mut wire = sample(4).to_proto("t");
            damage(&mut wire);
            let err = Transitions::try_from(wire).unwrap_err();
            assert_eq!(err.field, field, "{err}");
        }
        let mut wire = sample(4).to_proto("t");
        wire.size = 5;
        assert_eq!(Transitions::try_from(wire).unwrap_err().field, "reward");
    }

    #[test]
    fn bad_values_and_dimensions_are_refused() {
        let mut wire = sample(4).to_proto("t");
        wire.observation[5] = f32::NAN;
        let err = Transitions::try_from(wire).unwrap_err();
        assert_eq!(err.field, "observation[5]");

        let mut wire = sample(4).to_proto("t");
        wire.discount[2] = 1.5;
        let err = Transitions::try_from(wire).unwrap_err();
        assert_eq!(err.field, "discount[2]");
        assert!(err.problem.contains("outside [0, 1]"), "{err}");

        let mut wire = sample(4).to_proto("t");
        wire.reward[1] = f32::INFINITY;
        assert_eq!(Transitions::try_from(wire).unwrap_err().field, "reward[1]");

        let mut wire = sample(0).to_proto("t");
        wire.observation_dim = 0;
        assert_eq!(Transitions::try_from(wire).unwrap_err().field, "observation_dim");

        let status = tonic::Status::from(WireError::new("action", "has 3 values, expected 4"));
        assert_eq!(status.code(), tonic::Code::InvalidArgument);
        assert!(status.message().contains("action"));
    }

    #[test]
    fn push_checks_dimensions() {
        let mut t = Transitions::with_capacity(3, 1, 1);
        let err = t
            .push(TransitionRef {
                observation: &[1.0, 2.0],
                action: &[0.0],
                reward: 0.0,
                discount: 1.0,
                next_observation: &[0.0; 3],
                agent_id: 0,
                policy_version: 0,
            })
            .unwrap_err();
        assert_eq!(err.field, "observation");
        assert!(t.is_empty());
    }

    #[test]
    fn sampled_batches_split_and_check_their_columns() {
        let t = sample(3);
        let mut wire = t.to_proto("t");
        wire.key = vec![1, 2, 3];
        wire.probability = vec![0.2, 0.3, 0.5];
        wire.weight = vec![1.0, 0.8, 0.6];
        let (back, info) = SampleInfo::split(wire.clone()).unwrap();
        assert_eq!(back, t);
        assert_eq!(info.key, vec![1, 2, 3]);
        wire.weight.pop();
        assert_eq!(SampleInfo::split(wire).unwrap_err().field, "weight");
    }

    #[test]
    fn descriptor_set_names_the_services() {
        let text = String::from_utf8_lossy(crate::FILE_DESCRIPTOR_SET);
        for name in ["Replay", "Learner", "Policy", "DriverState", "ActRequest"] {
            assert!(text.contains(name), "{name} missing from the descriptor set");
        }
    }
}
