//! The monotone actor's weight constraints (docs/ALGORITHM.md, "The monotone actor").
//!
//! A D2RL actor whose every path from a monotone input to the output has weights of a fixed sign is
//! monotone in that input, whatever the weights' sizes, because every activation on the path ([`Mixed`],
//! tanh, the action scaling) is non-decreasing (Runje & Shankaranarayana, ICML 2023, "constrained
//! monotonic networks"). The rows of each weight matrix `[in, out]` that carry a monotone input keep the
//! input's sign (`s·W ≥ 0`); the rows that carry a hidden unit and the output layer are non-negative;
//! the rows of the free inputs (v*, δ) and every bias are unconstrained, so the motivations shape every
//! layer (D2RL's dense re-injection included) without touching the guarantee. The learner keeps the
//! signs by projecting after each update (clamping a weight that crossed zero back to 0, as input-convex
//! networks do, Amos et al. 2017); a policy file that breaks one is refused.
//!
//! [`Mixed`]: crate::ops::Activation::Mixed

use crate::config::NetworkConfig;

/// The sign each row of one weight matrix `[rows, cols]` (row-major) must keep: `signs[r]` is `1`
/// (≥ 0), `-1` (≤ 0) or `0` (free).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RowSigns {
    /// One per row.
    pub signs: Vec<i8>,
    /// Columns per row.
    pub cols: usize,
}

impl RowSigns {
    /// Clamps every constrained entry that has the wrong sign to 0, in place.
    pub fn project(&self, w: &mut [f32]) {
        for (row, &s) in w.chunks_exact_mut(self.cols).zip(&self.signs) {
            match s {
                1 => row.iter_mut().for_each(|x| *x = x.max(0.0)),
                -1 => row.iter_mut().for_each(|x| *x = x.min(0.0)),
                _ => {}
            }
        }
    }

    /// Gives every constrained entry its row's sign (`s·|w|`), in place: a fresh draw made monotone.
    pub fn orient(&self, w: &mut [f32]) {
        for (row, &s) in w.chunks_exact_mut(self.cols).zip(&self.signs) {
            if s != 0 {
                row.iter_mut().for_each(|x| *x = f32::from(s) * x.abs());
            }
        }
    }

    /// The first entry with the wrong sign, as `(row, column, value)`.
    pub fn violation(&self, w: &[f32]) -> Option<(usize, usize, f32)> {
        for (r, (row, &s)) in w.chunks_exact(self.cols).zip(&self.signs).enumerate() {
            if let Some(c) = row.iter().position(|&x| f32::from(s) * x < 0.0) {
                return Some((r, c, row[c]));
            }
        }
        None
    }
}

/// The constraints of a monotone actor's weights, by parameter name under the actor's prefix
/// (`l1.weight` … `l<L>.weight`, `out.weight`); empty for an unconstrained actor.
///
/// Layer 1 takes the observation `[obs]`, layer k ≥ 2 takes `[h_{k−1}, obs]`, the output layer `h_L`.
pub fn actor_constraints(cfg: &NetworkConfig) -> Vec<(String, RowSigns)> {
    if !cfg.monotone() {
        return Vec::new();
    }
    let inputs = &cfg.monotone_inputs;
    let h = cfg.hidden;
    let mut out = Vec::with_capacity(cfg.layers + 1);
    for k in 0..cfg.layers {
        let mut signs = if k == 0 { Vec::new() } else { vec![1i8; h] };
        signs.extend_from_slice(inputs);
        out.push((format!("l{}.weight", k + 1), RowSigns { signs, cols: h }));
    }
    out.push(("out.weight".to_owned(), RowSigns { signs: vec![1; h], cols: cfg.action_dim }));
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{PolicySet, Sharing};
    use candle_core::{Device, Tensor};
    use genepi_sim::{DriverState, LEADERS, Leader, SafetyConfig, ZONES};
    use proptest::prelude::*;

    /// A monotone set of `hidden × layers` with its weights scaled by `scale` (signs kept) and its output
    /// layer as large as its hidden ones, so that the answers span the action range.
    fn random_set(hidden: usize, layers: usize, seed: u64, scale: f32, envelope: bool) -> PolicySet {
        let cfg = NetworkConfig { hidden, layers, actor_output_init: 1.0, ..Default::default() };
        let dev = Device::Cpu;
        let set = PolicySet::init(&cfg, Sharing::Shared, 1, seed, &dev).unwrap();
        let mut bytes_set = set.clone();
        bytes_set.training = Some(crate::TrainingInfo::of_road(
            "default",
            &genepi_sim::RoadConfig::default(),
            genepi_sim::Layout::Monotone,
            SafetyConfig { envelope, ..Default::default() },
        ));
        // Scale through the file format, which also checks the signs on the way back in.
        let (tensors, meta) = crate::params::from_safetensors(&bytes_set.to_bytes().unwrap(), &dev).unwrap();
        let scaled = tensors.into_iter().map(|(k, t)| (k, (t * scale as f64).unwrap())).collect();
        let bytes = crate::params::to_safetensors(&scaled, &meta).unwrap();
        PolicySet::from_bytes(&bytes, &dev).unwrap()
    }

    fn act(set: &PolicySet, states: &[DriverState]) -> Vec<f32> {
        let mut out = vec![0.0; states.len()];
        set.act_states(states, &vec![0; states.len()], &mut out, &mut Vec::new()).unwrap();
        out
    }

    fn arb_state() -> impl Strategy<Value = DriverState> {
        (
            (0.0f32..50.0, 20.0f32..45.0, 0.5f32..4.0),
            proptest::collection::vec(proptest::option::of(0.0f32..50.0), ZONES),
            (proptest::option::of((0.0f32..300.0, 0.0f32..50.0)), (0.0f32..300.0, 0.0f32..50.0), any::<bool>()),
        )
            .prop_map(|((speed, desired_speed, risk_threshold), zones, (l1, l2, second))| {
                let mut zone_speeds = [None; ZONES];
                zone_speeds.copy_from_slice(&zones);
                let mut leaders = [None; LEADERS];
                if let Some((gap, speed)) = l1 {
                    leaders[0] = Some(Leader { gap, speed });
                    if second {
                        leaders[1] = Some(Leader { gap: l2.0, speed: l2.1 });
                    }
                }
                DriverState { speed, desired_speed, risk_threshold, zone_speeds, leaders, speed_limit: 36.11 }
            })
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

        /// Wilson & Ward's rational driving constraints hold for any weights the actor can have: a longer
        /// gap or a faster leader (either of the two) never lowers the action, a higher own speed never
        /// raises it; with the safety envelope on as well.
        #[test]
        fn any_monotone_actor_obeys_the_rational_driving_constraints(
            hidden in 1usize..48,
            layers in 1usize..6,
            seed in any::<u64>(),
            scale in 0.2f32..8.0,
            envelope in any::<bool>(),
            states in proptest::collection::vec(arb_state(), 24),
            step in 0.01f32..20.0,
        ) {
            let set = random_set(hidden, layers, seed, scale, envelope);
            for base in &states {
                let mut safer = Vec::new();
                for k in 0..LEADERS {
                    if let Some(l) = base.leaders[k] {
                        let mut s = *base;
                        s.leaders[k] = Some(Leader { gap: l.gap + step, ..l });
                        safer.push(s);
                        s.leaders[k] = Some(Leader { speed: l.speed + step, ..l });
                        safer.push(s);
                    }
                }
                let mut s = *base;
                s.speed = (base.speed - step).max(0.0);
                safer.push(s);
                let a = act(&set, std::slice::from_ref(base))[0];
                for (s, b) in safer.iter().zip(act(&set, &safer)) {
                    prop_assert!(b >= a - 1e-5, "{a} → {b} from {base:?} to {s:?}");
                }
            }
        }
    }

    #[test]
    fn a_file_that_breaks_a_sign_is_refused() {
        let dev = Device::Cpu;
        let set = PolicySet::init(&NetworkConfig::default(), Sharing::Shared, 1, 3, &dev).unwrap();
        let (mut tensors, meta) = crate::params::from_safetensors(&set.to_bytes().unwrap(), &dev).unwrap();
        let name = "policy.0.actor.l2.weight".to_owned();
        let mut w: Vec<f32> = tensors[&name].flatten_all().unwrap().to_vec1().unwrap();
        w[0] = -w[0].abs() - 0.5; // row 0 is hidden unit 0: must be ≥ 0
        tensors.insert(name.clone(), Tensor::from_vec(w, tensors[&name].shape(), &dev).unwrap());
        let bytes = crate::params::to_safetensors(&tensors.into_iter().collect(), &meta).unwrap();
        let e = PolicySet::from_bytes(&bytes, &dev).unwrap_err().to_string();
        assert!(e.contains(&name) && e.contains("[0, 0]") && e.contains("sign 1"), "{e}");
    }

    #[test]
    fn rows_keep_their_signs() {
        let rs = RowSigns { signs: vec![1, -1, 0], cols: 2 };
        let mut w = vec![-1.0, 2.0, -3.0, 4.0, -5.0, 6.0];
        assert_eq!(rs.violation(&w), Some((0, 0, -1.0)));
        let mut oriented = w.clone();
        rs.orient(&mut oriented);
        assert_eq!(oriented, [1.0, 2.0, -3.0, -4.0, -5.0, 6.0]);
        rs.project(&mut w);
        assert_eq!(w, [0.0, 2.0, -3.0, 0.0, -5.0, 6.0]);
        assert_eq!(rs.violation(&w), None);
    }

    #[test]
    fn every_actor_weight_is_covered() {
        let cfg = NetworkConfig { hidden: 8, layers: 3, ..Default::default() };
        let c = actor_constraints(&cfg);
        let names: Vec<&str> = c.iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(names, ["l1.weight", "l2.weight", "l3.weight", "out.weight"]);
        assert_eq!(c[0].1.signs, cfg.monotone_inputs);
        assert_eq!(c[1].1.signs.len(), 8 + 11);
        assert!(c[1].1.signs[..8].iter().all(|&s| s == 1));
        assert!(actor_constraints(&NetworkConfig { monotone_inputs: vec![], ..cfg }).is_empty());
    }
}
