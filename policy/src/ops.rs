//! Fused CPU ops with their own backward passes, for the two categorical reductions of D4PG:
//! the critic's expected value `Q = Σ softmax(l)·z` and the cross-entropy `−Σ m·log_softmax(l)`.
//!
//! Each replaces a chain of softmax, product and sum tensors (and their backward graph) with one op;
//! candle's own `softmax_last_dim` has no backward pass, so it cannot carry the actor's gradient.

use crate::error::Result;
use candle_core::{CpuStorage, CustomOp1, CustomOp2, CustomOp3, Layout, Shape, Tensor};

fn f32s<'a>(s: &'a CpuStorage, l: &Layout, op: &str) -> candle_core::Result<&'a [f32]> {
    match (s, l.contiguous_offsets()) {
        (CpuStorage::F32(v), Some((a, b))) => Ok(&v[a..b]),
        _ => candle_core::bail!("{op}: expects contiguous f32 tensors"),
    }
}

fn rows(l: &Layout, n: usize, op: &str) -> candle_core::Result<usize> {
    match l.dims() {
        [b, k] if *k == n => Ok(*b),
        d => candle_core::bail!("{op}: expects [batch, {n}], got {d:?}"),
    }
}

/// Softmax of one row into `out`; returns log Σ exp.
pub fn softmax_row(l: &[f32], out: &mut [f32]) -> f32 {
    let max = l.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let mut sum = 0.0;
    for (o, &x) in out.iter_mut().zip(l) {
        *o = (x - max).exp();
        sum += *o;
    }
    let inv = 1.0 / sum;
    for o in out.iter_mut() {
        *o *= inv;
    }
    max + sum.ln()
}

/// `−Σ_j m_j · log_softmax(l)_j` of one row, given `lse = log Σ_j exp(l_j)`.
pub fn cross_entropy_row(l: &[f32], m: &[f32], lse: f32) -> f32 {
    l.iter().zip(m).map(|(x, mj)| mj * (lse - x)).sum()
}

/// Turns `p = softmax(l)` of one row into `g · ∂CE/∂l = g · (p_j Σm − m_j)`, in place.
pub fn cross_entropy_grad_in_place(p: &mut [f32], m: &[f32], g: f32) {
    let mass: f32 = m.iter().sum();
    for (pj, mj) in p.iter_mut().zip(m) {
        *pj = g * (*pj * mass - mj);
    }
}

/// Turns `p = softmax(l)` of one row, whose expectation over `atoms` is `q`, into
/// `g · ∂q/∂l = g · p_j (z_j − q)`, in place.
pub fn expectation_grad_in_place(p: &mut [f32], atoms: &[f32], q: f32, g: f32) {
    for (pj, z) in p.iter_mut().zip(atoms) {
        *pj *= g * (z - q);
    }
}

/// `q_b = Σ_j softmax(l_b)_j · z_j`.
struct Expectation {
    atoms: Vec<f32>,
}

impl CustomOp1 for Expectation {
    fn name(&self) -> &'static str {
        "categorical-expectation"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let n = self.atoms.len();
        let b = rows(l, n, self.name())?;
        let logits = f32s(s, l, self.name())?;
        let mut p = vec![0.0; n];
        let q: Vec<f32> = logits
            .chunks_exact(n)
            .map(|row| {
                softmax_row(row, &mut p);
                p.iter().zip(&self.atoms).map(|(a, z)| a * z).sum()
            })
            .collect();
        Ok((CpuStorage::F32(q), Shape::from(b)))
    }

    fn bwd(&self, arg: &Tensor, res: &Tensor, grad_res: &Tensor) -> candle_core::Result<Option<Tensor>> {
        // ∂q/∂l_j = p_j (z_j − q)
        let op = SoftmaxGrad::Expectation(self.atoms.clone());
        Ok(Some(arg.contiguous()?.apply_op3_no_bwd(&res.contiguous()?, &grad_res.contiguous()?, &op)?))
    }
}

/// `loss_b = −Σ_j m_bj · log_softmax(l_b)_j`; no gradient to the target `m`.
struct CrossEntropy;

impl CustomOp2 for CrossEntropy {
    fn name(&self) -> &'static str {
        "softmax-cross-entropy"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let n = *l1.dims().last().unwrap_or(&0);
        let b = rows(l1, n, self.name())?;
        if l2.dims() != l1.dims() {
            candle_core::bail!("{}: target {:?} vs logits {:?}", self.name(), l2.dims(), l1.dims());
        }
        let (logits, target) = (f32s(s1, l1, self.name())?, f32s(s2, l2, self.name())?);
        let loss: Vec<f32> = logits
            .chunks_exact(n)
            .zip(target.chunks_exact(n))
            .map(|(l, m)| {
                let max = l.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                cross_entropy_row(l, m, max + l.iter().map(|x| (x - max).exp()).sum::<f32>().ln())
            })
            .collect();
        Ok((CpuStorage::F32(loss), Shape::from(b)))
    }

    fn bwd(
        &self,
        logits: &Tensor,
        target: &Tensor,
        _res: &Tensor,
        grad_res: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        // ∂loss/∂l_j = softmax(l)_j · Σm − m_j
        let g = logits.contiguous()?.apply_op3_no_bwd(
            &target.contiguous()?,
            &grad_res.contiguous()?,
            &SoftmaxGrad::CrossEntropy,
        )?;
        Ok((Some(g), None))
    }
}

/// The backward pass of both reductions, one op: each logits row's softmax, turned in place into the
/// row's gradient times the row's incoming gradient `g` (the third argument, `[batch]`).
enum SoftmaxGrad {
    /// Of [`Expectation`] over these atoms; the second argument is its result `q`, `[batch]`.
    Expectation(Vec<f32>),
    /// Of [`CrossEntropy`]; the second argument is the target, `[batch, atoms]`.
    CrossEntropy,
}

impl CustomOp3 for SoftmaxGrad {
    fn name(&self) -> &'static str {
        match self {
            Self::Expectation(_) => "categorical-expectation-grad",
            Self::CrossEntropy => "softmax-cross-entropy-grad",
        }
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let name = self.name();
        // Logits per row, and values of the second argument per row.
        let (n, per_row) = match self {
            Self::Expectation(atoms) => (atoms.len(), 1),
            Self::CrossEntropy => {
                let n = *l1.dims().last().unwrap_or(&0);
                (n, n)
            }
        };
        let b = rows(l1, n, name)?;
        let (logits, second, g) = (f32s(s1, l1, name)?, f32s(s2, l2, name)?, f32s(s3, l3, name)?);
        if second.len() != b * per_row || g.len() != b {
            candle_core::bail!("{name}: {b} rows of {n} logits, but {} values and {} gradients", second.len(), g.len());
        }
        let mut out = vec![0.0; b * n];
        for (r, (row, o)) in logits.chunks_exact(n).zip(out.chunks_exact_mut(n)).enumerate() {
            softmax_row(row, o);
            match self {
                Self::Expectation(atoms) => expectation_grad_in_place(o, atoms, second[r], g[r]),
                Self::CrossEntropy => cross_entropy_grad_in_place(o, &second[r * n..(r + 1) * n], g[r]),
            }
        }
        Ok((CpuStorage::F32(out), Shape::from((b, n))))
    }
}

/// logits: `[batch, atoms]` → `Σ_j softmax(logits)_j · atoms_j`, `[batch]`, differentiable in `logits`.
pub fn expectation(logits: &Tensor, atoms: &[f32]) -> Result<Tensor> {
    Ok(logits.contiguous()?.apply_op1(Expectation { atoms: atoms.to_vec() })?)
}

/// logits, target: `[batch, atoms]` → `−Σ_j target_j · log_softmax(logits)_j`, `[batch]`,
/// differentiable in `logits` only.
pub fn cross_entropy(logits: &Tensor, target: &Tensor) -> Result<Tensor> {
    Ok(logits.contiguous()?.apply_op2(&target.detach().contiguous()?, CrossEntropy)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{D, Device, Var};
    use candle_nn::ops::{log_softmax, softmax};

    fn close(a: &Tensor, b: &Tensor) -> bool {
        let d: f32 = (a - b).unwrap().abs().unwrap().max_all().unwrap().to_scalar().unwrap();
        d < 1e-5
    }

    #[test]
    fn match_the_composite_ops_in_value_and_gradient() {
        let dev = Device::Cpu;
        let atoms: Vec<f32> = (0..7).map(|i| -3.0 + i as f32).collect();
        let z = Tensor::new(atoms.as_slice(), &dev).unwrap();
        let l = Var::from_tensor(&(Tensor::randn(0f32, 2.0, (5, 7), &dev).unwrap())).unwrap();
        let m = softmax(&Tensor::randn(0f32, 1.0, (5, 7), &dev).unwrap(), D::Minus1).unwrap();
        let w = Tensor::new(&[1.0f32, -2.0, 0.5, 3.0, 0.1], &dev).unwrap();

        let q = expectation(l.as_tensor(), &atoms).unwrap();
        let q_ref = softmax(l.as_tensor(), D::Minus1).unwrap().broadcast_mul(&z).unwrap().sum(D::Minus1).unwrap();
        assert!(close(&q, &q_ref));
        let g = (&q * &w).unwrap().sum_all().unwrap().backward().unwrap();
        let g_ref = (&q_ref * &w).unwrap().sum_all().unwrap().backward().unwrap();
        assert!(close(g.get(l.as_tensor()).unwrap(), g_ref.get(l.as_tensor()).unwrap()));

        let ce = cross_entropy(l.as_tensor(), &m).unwrap();
        let ce_ref = (m.clone() * log_softmax(l.as_tensor(), D::Minus1).unwrap())
            .unwrap()
            .sum(D::Minus1)
            .unwrap()
            .neg()
            .unwrap();
        assert!(close(&ce, &ce_ref));
        let g = (&ce * &w).unwrap().sum_all().unwrap().backward().unwrap();
        let g_ref = (&ce_ref * &w).unwrap().sum_all().unwrap().backward().unwrap();
        assert!(close(g.get(l.as_tensor()).unwrap(), g_ref.get(l.as_tensor()).unwrap()));
    }
}

/// An activation fused into [`bias_act`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Activation {
    /// `max(x, 0)`.
    Relu,
    /// Identity.
    Linear,
    /// The monotone actor's mix (Runje & Shankaranarayana, ICML 2023): the units of a layer in three
    /// groups ([`unit_kind`]), convex `max(x, 0)`, concave `min(x, 0)` and saturated `clamp(x, −1, 1)`,
    /// so that a network with non-negative weights is not limited to convex functions.
    Mixed,
}

/// The activation of unit `j` of a layer of `n` in [`Activation::Mixed`]: `0` convex `max(x, 0)` for
/// `j < n/3`, `1` concave `min(x, 0)` up to `2n/3`, `2` saturated `clamp(x, −1, 1)` after (precisely:
/// `⌊3j / n⌋`).
#[inline]
pub fn unit_kind(j: usize, n: usize) -> usize {
    3 * j / n
}

/// The three contiguous unit ranges of a layer of `n` in [`Activation::Mixed`] (convex, concave,
/// saturated): the units `j` with [`unit_kind`] 0, 1 and 2.
pub fn unit_groups(n: usize) -> [std::ops::Range<usize>; 3] {
    let (a, b) = (n.div_ceil(3), (2 * n).div_ceil(3));
    [0..a, a..b, b..n]
}

/// `act(v)` of unit kind `kind` ([`unit_kind`]).
#[inline]
pub fn mixed(kind: usize, v: f32) -> f32 {
    match kind {
        0 => v.max(0.0),
        1 => v.min(0.0),
        _ => v.clamp(-1.0, 1.0),
    }
}

/// Whether a unit of kind `kind` with output `y` passes its gradient (its linear region).
#[inline]
pub fn mixed_passes(kind: usize, y: f32) -> bool {
    match kind {
        0 => y > 0.0,
        1 => y < 0.0,
        _ => y > -1.0 && y < 1.0,
    }
}

/// `y = act(x + b)` row by row.
struct BiasAct(Activation);

impl CustomOp2 for BiasAct {
    fn name(&self) -> &'static str {
        "bias-act"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let n = l2.shape().elem_count();
        let b = rows(l1, n, self.name())?;
        let (x, bias) = (f32s(s1, l1, self.name())?, f32s(s2, l2, self.name())?);
        let mut y = vec![0.0f32; b * n];
        let groups = unit_groups(n);
        for (yr, xr) in y.chunks_exact_mut(n).zip(x.chunks_exact(n)) {
            match self.0 {
                Activation::Relu => yr.iter_mut().zip(xr).zip(bias).for_each(|((y, &x), &b)| *y = (x + b).max(0.0)),
                Activation::Linear => yr.iter_mut().zip(xr).zip(bias).for_each(|((y, &x), &b)| *y = x + b),
                Activation::Mixed => {
                    for (kind, r) in groups.iter().enumerate() {
                        let parts = yr[r.clone()].iter_mut().zip(&xr[r.clone()]).zip(&bias[r.clone()]);
                        parts.for_each(|((y, &x), &b)| *y = mixed(kind, x + b));
                    }
                }
            }
        }
        Ok((CpuStorage::F32(y), Shape::from((b, n))))
    }

    fn bwd(
        &self,
        _x: &Tensor,
        _b: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        let gx = match self.0 {
            Activation::Linear => grad.contiguous()?,
            act => res.contiguous()?.apply_op2_no_bwd(&grad.contiguous()?, &ActGrad(act))?,
        };
        // candle's sum over dim 0 walks the rows with a stride; a row-wise accumulation is ~10× faster.
        let gb = gx.apply_op1_no_bwd(&ColumnSum)?;
        Ok((Some(gx), Some(gb)))
    }
}

/// `[batch, n]` → `[n]`: Σ over rows.
struct ColumnSum;

impl CustomOp1 for ColumnSum {
    fn name(&self) -> &'static str {
        "column-sum"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let n = *l.dims().last().unwrap_or(&0);
        let _ = rows(l, n, self.name())?;
        let x = f32s(s, l, self.name())?;
        let mut out = vec![0.0f32; n];
        for row in x.chunks_exact(n) {
            for (o, &v) in out.iter_mut().zip(row) {
                *o += v;
            }
        }
        Ok((CpuStorage::F32(out), Shape::from(n)))
    }
}

/// `g` where the activation that gave `y` is in its linear region, else 0.
struct ActGrad(Activation);

impl CustomOp2 for ActGrad {
    fn name(&self) -> &'static str {
        "activation-grad"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (y, g) = (f32s(s1, l1, self.name())?, f32s(s2, l2, self.name())?);
        if y.len() != g.len() {
            candle_core::bail!("activation-grad: {} outputs, {} gradients", y.len(), g.len());
        }
        let n = (*l1.dims().last().unwrap_or(&1)).max(1);
        let passes = |i: usize, y: f32| match self.0 {
            Activation::Mixed => mixed_passes(unit_kind(i % n, n), y),
            _ => y > 0.0,
        };
        let out: Vec<f32> =
            y.iter().zip(g).enumerate().map(|(i, (&y, &g))| if passes(i, y) { g } else { 0.0 }).collect();
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }
}

/// x: `[batch, n]`, bias: `[n]` → `act(x + bias)`, `[batch, n]`, differentiable in both (one op
/// instead of a broadcast add and an activation, and one backward op instead of five).
pub fn bias_act(x: &Tensor, bias: &Tensor, act: Activation) -> Result<Tensor> {
    Ok(x.contiguous()?.apply_op2(&bias.contiguous()?, BiasAct(act))?)
}

#[cfg(test)]
mod fused_tests {
    use super::*;
    use candle_core::{Device, Var};

    #[test]
    fn unit_groups_are_the_unit_kinds() {
        for n in 1..40 {
            for (kind, range) in unit_groups(n).into_iter().enumerate() {
                assert!(range.clone().all(|j| unit_kind(j, n) == kind), "n {n}, kind {kind}: {range:?}");
            }
            assert_eq!(unit_groups(n)[2].end, n);
        }
    }

    #[test]
    fn bias_act_matches_the_composite_ops() {
        let dev = Device::Cpu;
        let x = Var::from_tensor(&(Tensor::randn(0f32, 1.0, (6, 5), &dev).unwrap() * 2.0).unwrap()).unwrap();
        let b = Var::from_tensor(&Tensor::randn(0f32, 1.0, 5, &dev).unwrap()).unwrap();
        let w = Tensor::randn(0f32, 1.0, (6, 5), &dev).unwrap();
        let pre = x.as_tensor().broadcast_add(b.as_tensor()).unwrap();
        // Columns 0 (convex), 1–2 (concave: ⌊3j/5⌋ = 0, 1, 1, 2, 2) and 3–4 (saturated), by composite ops.
        let cols: Vec<Tensor> = (0..5)
            .map(|j| {
                let c = pre.narrow(1, j, 1).unwrap();
                match unit_kind(j, 5) {
                    0 => c.relu().unwrap(),
                    1 => c.neg().unwrap().relu().unwrap().neg().unwrap(),
                    _ => c.clamp(-1f32, 1f32).unwrap(),
                }
            })
            .collect();
        let mixed_reference = Tensor::cat(&cols, 1).unwrap();
        for (act, reference) in [
            (Activation::Relu, pre.relu().unwrap()),
            (Activation::Linear, pre.clone()),
            (Activation::Mixed, mixed_reference),
        ] {
            let y = bias_act(x.as_tensor(), b.as_tensor(), act).unwrap();
            let d: f32 = (&y - &reference).unwrap().abs().unwrap().max_all().unwrap().to_scalar().unwrap();
            assert!(d < 1e-6);
            let g = (&y * &w).unwrap().sum_all().unwrap().backward().unwrap();
            let r = (&reference * &w).unwrap().sum_all().unwrap().backward().unwrap();
            for v in [&x, &b] {
                let d: f32 = (g.get(v.as_tensor()).unwrap() - r.get(v.as_tensor()).unwrap())
                    .unwrap()
                    .abs()
                    .unwrap()
                    .max_all()
                    .unwrap()
                    .to_scalar()
                    .unwrap();
                assert!(d < 1e-5, "{act:?}");
            }
        }
    }
}
