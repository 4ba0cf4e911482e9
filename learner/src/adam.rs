//! Adam without weight decay, with global gradient-norm clipping, fused into one in-place pass per
//! parameter (candle's `AdamW` runs a dozen tensor ops per parameter, hides its moments from
//! checkpoints, and has no clipping).

use crate::error::{Error, Result};
use candle_core::backprop::GradStore;
use candle_core::{CpuStorage, InplaceOp1, Layout, Storage, Tensor, Var};
use genepi_policy::monotone::RowSigns;
use std::cell::RefCell;

/// Adam state of one network's parameters.
#[derive(Debug, Clone)]
pub struct Adam {
    vars: Vec<Var>,
    /// Per parameter, the signs its rows must keep (the monotone actor's weights), restored after
    /// every update by clamping a weight that crossed zero back to 0 (projected gradient descent).
    constraints: Vec<Option<RowSigns>>,
    /// First moments, one vector per parameter (same order as `vars`).
    pub m: Vec<Vec<f32>>,
    /// Second moments.
    pub v: Vec<Vec<f32>>,
    /// Updates applied.
    pub t: u64,
    /// Learning rate.
    pub lr: f64,
    beta1: f64,
    beta2: f64,
    eps: f64,
}

/// Reads a contiguous f32 CPU tensor's values into `f`.
fn with_slice<R>(t: &Tensor, f: impl FnOnce(&[f32]) -> R) -> Result<R> {
    let t = if t.is_contiguous() { t.clone() } else { t.contiguous()? };
    let (storage, layout) = t.storage_and_layout();
    match &*storage {
        Storage::Cpu(CpuStorage::F32(v)) => {
            let start = layout.start_offset();
            Ok(f(&v[start..start + t.elem_count()]))
        }
        _ => Err(Error::internal("Adam", "runs on f32 CPU tensors only")),
    }
}

/// Σx², vectorised, in f64 so that squares of tiny gradients stay normal numbers (subnormal
/// arithmetic is two orders of magnitude slower).
fn sum_squares(xs: &[f32]) -> f64 {
    pulp::Arch::new().dispatch(|| {
        let mut lanes = [0.0f64; 8];
        let chunks = xs.chunks_exact(8);
        let tail = chunks.remainder();
        for c in chunks {
            for (l, &x) in lanes.iter_mut().zip(c) {
                let x = x as f64;
                *l += x * x;
            }
        }
        lanes.iter().sum::<f64>() + tail.iter().map(|&x| (x as f64) * (x as f64)).sum::<f64>()
    })
}

/// Gradients below this magnitude count as zero, and moments below [`MOMENT_FLOOR`] are flushed to
/// zero: otherwise their products decay into subnormal floats, whose arithmetic stalls the CPU (a
/// learner step took 35 % longer). Neither changes an update measurably: weights are ~1e-2.
const GRAD_FLOOR: f32 = 1e-15;
/// See [`GRAD_FLOOR`].
const MOMENT_FLOOR: f32 = 1e-30;

/// Global L2 norm of the gradients of `vars` (missing gradients count as zero).
pub fn grad_norm(vars: &[Var], grads: &GradStore) -> Result<f64> {
    let mut sum = 0.0f64;
    for var in vars {
        if let Some(g) = grads.get(var.as_tensor()) {
            sum += with_slice(g, sum_squares)?;
        }
    }
    Ok(sum.sqrt())
}

/// One Adam update's coefficients.
#[derive(Debug, Clone, Copy)]
struct Coefficients {
    /// Gradient scale from clipping.
    scale: f32,
    beta1: f32,
    beta2: f32,
    /// lr / (1 − β1^t).
    step: f32,
    /// 1 / √(1 − β2^t).
    v_corr: f32,
    eps: f32,
}

/// The update of one parameter in place, vectorised.
fn update(theta: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], c: Coefficients) {
    let Coefficients { scale: s, beta1: b1, beta2: b2, step, v_corr: vc, eps } = c;
    pulp::Arch::new().dispatch(|| {
        for (((t, &g), m), v) in theta.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
            let gi = g * s;
            let gi = if gi.abs() < GRAD_FLOOR { 0.0 } else { gi };
            let mi = b1 * *m + (1.0 - b1) * gi;
            let vi = b2 * *v + (1.0 - b2) * gi * gi;
            let mi = if mi.abs() < MOMENT_FLOOR { 0.0 } else { mi };
            let vi = if vi < MOMENT_FLOOR { 0.0 } else { vi };
            *m = mi;
            *v = vi;
            *t -= step * mi / (vi.sqrt() * vc + eps);
        }
    });
}

/// One parameter's update in place, from its gradient's values.
struct Update<'a> {
    g: &'a [f32],
    m: RefCell<&'a mut [f32]>,
    v: RefCell<&'a mut [f32]>,
    c: Coefficients,
    signs: Option<&'a RowSigns>,
}

impl InplaceOp1 for Update<'_> {
    fn name(&self) -> &'static str {
        "genepi-adam"
    }

    fn cpu_fwd(&self, theta: &mut CpuStorage, tl: &Layout) -> candle_core::Result<()> {
        let CpuStorage::F32(theta) = theta else {
            candle_core::bail!("genepi-adam: f32 tensors only");
        };
        if !tl.is_contiguous() {
            candle_core::bail!("genepi-adam: contiguous tensors only");
        }
        let theta = &mut theta[tl.start_offset()..tl.start_offset() + tl.shape().elem_count()];
        if self.g.len() != theta.len() {
            candle_core::bail!("genepi-adam: {} gradients for {} parameters", self.g.len(), theta.len());
        }
        update(theta, self.g, &mut self.m.borrow_mut()[..], &mut self.v.borrow_mut()[..], self.c);
        if let Some(signs) = self.signs {
            signs.project(theta);
        }
        Ok(())
    }
}

impl Adam {
    /// Adam over `vars` with zero moments.
    pub fn new(vars: Vec<Var>, lr: f64, beta1: f64, beta2: f64, eps: f64) -> Self {
        let m = vars.iter().map(|v| vec![0.0; v.elem_count()]).collect();
        let v = vars.iter().map(|v| vec![0.0; v.elem_count()]).collect();
        let constraints = vec![None; vars.len()];
        Self { vars, constraints, m, v, t: 0, lr, beta1, beta2, eps }
    }

    /// The same optimiser keeping each parameter's row signs after every update (`constraints[k]` for
    /// parameter k; `None`: free).
    pub fn with_constraints(mut self, constraints: Vec<Option<RowSigns>>) -> Result<Self> {
        if constraints.len() != self.vars.len() {
            let problem = format!("{} constraints for {} parameters", constraints.len(), self.vars.len());
            return Err(Error::internal("optimiser", problem));
        }
        for (k, (c, var)) in constraints.iter().zip(&self.vars).enumerate() {
            if let Some(c) = c
                && c.signs.len() * c.cols != var.elem_count()
            {
                let problem =
                    format!("constraint {k} covers {} rows × {} of {}", c.signs.len(), c.cols, var.elem_count());
                return Err(Error::internal("optimiser", problem));
            }
        }
        self.constraints = constraints;
        Ok(self)
    }

    /// The parameters it updates.
    pub fn vars(&self) -> &[Var] {
        &self.vars
    }

    /// The coefficients of the next update for gradients of global norm `norm`; counts the update.
    fn next(&mut self, norm: f64, max_norm: f64) -> Coefficients {
        self.t += 1;
        let t = self.t as i32;
        Coefficients {
            scale: if norm > max_norm { (max_norm / norm) as f32 } else { 1.0 },
            beta1: self.beta1 as f32,
            beta2: self.beta2 as f32,
            step: (self.lr / (1.0 - self.beta1.powi(t))) as f32,
            v_corr: (1.0 / (1.0 - self.beta2.powi(t)).sqrt()) as f32,
            eps: self.eps as f32,
        }
    }

    /// Clips the gradients of its parameters to global norm `max_norm`, then applies one Adam update
    /// in place. Returns the norm before clipping.
    pub fn step(&mut self, grads: &GradStore, max_norm: f64) -> Result<f64> {
        let norm = grad_norm(&self.vars, grads)?;
        let c = self.next(norm, max_norm);
        for (k, var) in self.vars.iter().enumerate() {
            let Some(g) = grads.get(var.as_tensor()) else {
                continue;
            };
            let (m, v, signs) = (&mut self.m[k], &mut self.v[k], self.constraints[k].as_ref());
            with_slice(g, |g| {
                var.as_tensor().inplace_op1(&Update { g, m: RefCell::new(m), v: RefCell::new(v), c, signs })
            })??;
        }
        Ok(norm)
    }

    /// [`Adam::step`] with the gradients as slices, one per parameter in the order of
    /// [`Adam::vars`], each of its parameter's length.
    pub fn step_slices(&mut self, grads: &[&[f32]], max_norm: f64) -> Result<f64> {
        if grads.len() != self.vars.len() {
            return Err(Error::internal(
                "Adam",
                format!("{} gradients for {} parameters", grads.len(), self.vars.len()),
            ));
        }
        let norm = grads.iter().map(|g| sum_squares(g)).sum::<f64>().sqrt();
        let c = self.next(norm, max_norm);
        for (k, (var, g)) in self.vars.iter().zip(grads).enumerate() {
            let signs = self.constraints[k].as_ref();
            let op = Update { g, m: RefCell::new(&mut self.m[k]), v: RefCell::new(&mut self.v[k]), c, signs };
            var.as_tensor().inplace_op1(&op)?;
        }
        Ok(norm)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn matches_the_adam_formula_and_clips() {
        let dev = Device::Cpu;
        let w = Var::from_tensor(&Tensor::new(&[1.0f32, -2.0], &dev).unwrap()).unwrap();
        let mut adam = Adam::new(vec![w.clone()], 0.1, 0.9, 0.999, 1e-8);
        // loss = 3·w0 + 4·w1: gradient (3, 4), norm 5.
        let loss = (w.as_tensor() * &Tensor::new(&[3.0f32, 4.0], &dev).unwrap()).unwrap().sum_all().unwrap();
        let grads = loss.backward().unwrap();
        let norm = adam.step(&grads, 1.0).unwrap();
        assert!((norm - 5.0).abs() < 1e-6);
        // Clipped to norm 1: g = (0.6, 0.8). First Adam step moves each weight by −lr·sign(g).
        let after: Vec<f32> = w.as_tensor().to_vec1().unwrap();
        assert!((after[0] - 0.9).abs() < 1e-5 && (after[1] + 2.1).abs() < 1e-5, "{after:?}");
        assert!((adam.m[0][0] - 0.06).abs() < 1e-6 && (adam.v[0][1] - 0.00064).abs() < 1e-8);
        // Second step without clipping: m = 0.9·0.06 + 0.1·3, v = 0.999·0.00036 + 0.001·9.
        let grads = loss.backward().unwrap();
        adam.step(&grads, 100.0).unwrap();
        let (m, v) = (0.9 * 0.06 + 0.1 * 3.0, 0.999 * 0.00036 + 0.001 * 9.0);
        let (mh, vh) = (m / (1.0 - 0.81), v / (1.0 - 0.999f64.powi(2)));
        let want = 0.9 - 0.1 * mh / (vh.sqrt() + 1e-8);
        let got = w.as_tensor().to_vec1::<f32>().unwrap()[0] as f64;
        assert!((got - want).abs() < 1e-5, "{got} vs {want}");
    }

    #[test]
    fn slices_update_exactly_as_tensors_do() {
        let dev = Device::Cpu;
        let init = [0.5f32, -1.0, 2.0];
        let (a, b) = (Var::new(&init, &dev).unwrap(), Var::new(&init, &dev).unwrap());
        let (mut oa, mut ob) =
            (Adam::new(vec![a.clone()], 0.01, 0.9, 0.999, 1e-8), Adam::new(vec![b.clone()], 0.01, 0.9, 0.999, 1e-8));
        let g = [3.0f32, -4.0, 12.0];
        let loss = (a.as_tensor() * &Tensor::new(&g, &dev).unwrap()).unwrap().sum_all().unwrap();
        for _ in 0..3 {
            let na = oa.step(&loss.backward().unwrap(), 5.0).unwrap();
            let nb = ob.step_slices(&[&g], 5.0).unwrap();
            assert!((na - 13.0).abs() < 1e-9 && (nb - 13.0).abs() < 1e-9);
        }
        assert_eq!(a.as_tensor().to_vec1::<f32>().unwrap(), b.as_tensor().to_vec1::<f32>().unwrap());
        assert_eq!((&oa.m, &oa.v, oa.t), (&ob.m, &ob.v, ob.t));
        assert!(ob.step_slices(&[], 5.0).is_err(), "a missing gradient is refused");
    }

    #[test]
    fn constrained_rows_keep_their_signs() {
        let dev = Device::Cpu;
        let w = Var::new(&[[0.001f32, -0.001], [0.001, 0.5]], &dev).unwrap();
        let signs = RowSigns { signs: vec![1, -1], cols: 2 };
        let mut adam = Adam::new(vec![w.clone()], 0.1, 0.9, 0.999, 1e-8).with_constraints(vec![Some(signs)]).unwrap();
        // A gradient that pushes row 0 down and row 1 up: the first step moves every weight by 0.1.
        adam.step_slices(&[&[1.0, 1.0, -1.0, 1.0]], 100.0).unwrap();
        let after: Vec<Vec<f32>> = w.as_tensor().to_vec2().unwrap();
        assert_eq!(after[0], [0.0, 0.0], "row 0 is kept ≥ 0");
        assert_eq!(after[1][0], 0.0, "row 1 is kept ≤ 0");
        assert!((after[1][1] - 0.0).abs() < 1e-6, "0.5 − 0.1 = 0.4 clamped to 0: {after:?}");
        let bad = RowSigns { signs: vec![1], cols: 2 };
        assert!(Adam::new(vec![w], 0.1, 0.9, 0.999, 1e-8).with_constraints(vec![Some(bad)]).is_err());
    }
}
