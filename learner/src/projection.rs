//! The categorical (C51) projection of a target distribution onto the fixed support.

use crate::error::Result;
use candle_core::{CpuStorage, CustomOp3, Layout, Shape, Tensor};
use genepi_policy::Support;

/// The projection as one CPU op: `O(batch × atoms)` work instead of a dense `[batch, atoms, atoms]`
/// weight tensor.
struct Project {
    support: Support,
}

fn f32s<'a>(s: &'a CpuStorage, l: &Layout, what: &str) -> candle_core::Result<&'a [f32]> {
    match (s, l.contiguous_offsets()) {
        (CpuStorage::F32(v), Some((a, b))) => Ok(&v[a..b]),
        _ => candle_core::bail!("projection: {what} must be a contiguous f32 tensor"),
    }
}

impl CustomOp3 for Project {
    fn name(&self) -> &'static str {
        "c51-projection"
    }

    fn cpu_fwd(
        &self,
        r: &CpuStorage,
        rl: &Layout,
        d: &CpuStorage,
        dl: &Layout,
        p: &CpuStorage,
        pl: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (r, d, p) = (f32s(r, rl, "reward")?, f32s(d, dl, "discount")?, f32s(p, pl, "probs")?);
        let n = self.support.n;
        let b = r.len();
        if d.len() != b || p.len() != b * n {
            candle_core::bail!("projection: {b} rewards, {} discounts, {} probabilities", d.len(), p.len());
        }
        let mut out = vec![0.0f32; b * n];
        project_rows(&self.support, r, d, p, &mut out);
        Ok((CpuStorage::F32(out), Shape::from((b, n))))
    }
}

/// The projection's kernel on plain rows: row `b` of `out` (`[batch, atoms]`, overwritten) receives
/// the distribution with probabilities `p[b]` on atoms `r_b + d_b·z_j` projected onto the support (see
/// [`project`]).
pub fn project_rows(support: &Support, r: &[f32], d: &[f32], p: &[f32], out: &mut [f32]) {
    let (n, v_min, v_max, delta) = (support.n, support.v_min, support.v_max, support.delta());
    let last = (n - 1) as f32;
    out.fill(0.0);
    for (row, (probs, m)) in p.chunks_exact(n).zip(out.chunks_exact_mut(n)).enumerate() {
        for (i, &pi) in probs.iter().enumerate() {
            let z = v_min + delta * i as f32;
            let t = (r[row] + d[row] * z).clamp(v_min, v_max);
            let pos = ((t - v_min) / delta).clamp(0.0, last);
            let lo = pos.floor();
            let frac = pos - lo;
            let lo = lo as usize;
            m[lo] += pi * (1.0 - frac);
            if frac > 0.0 {
                m[lo + 1] += pi * frac;
            }
        }
    }
}

/// Projects the distribution with atoms `R + d·z_j` and probabilities `probs` onto the support: every
/// target atom is clipped to `[v_min, v_max]` and its mass split between its two neighbouring support
/// atoms in proportion to distance (all of it to one atom when it lands exactly on one).
///
/// Equivalently `m_j = Σ_i p_i · max(0, 1 − |b_i − j|)`, where `b_i` is target atom i's position in
/// units of atoms. The result carries no gradient.
///
/// reward: `[batch, 1]`, discount: `[batch, 1]`, probs: `[batch, atoms]` → `[batch, atoms]`.
pub fn project(support: &Support, reward: &Tensor, discount: &Tensor, probs: &Tensor) -> Result<Tensor> {
    let op = Project { support: support.clone() };
    let (r, d, p) = (reward.detach().contiguous()?, discount.detach().contiguous()?, probs.detach().contiguous()?);
    Ok(r.apply_op3_no_bwd(&d, &p, &op)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;
    use genepi_policy::NetworkConfig;

    /// Support {−2, −1, 0, 1, 2}.
    fn support() -> Support {
        let cfg = NetworkConfig { atoms: 5, v_min: -2.0, v_max: 2.0, ..Default::default() };
        Support::new(&cfg, &Device::Cpu).unwrap()
    }

    fn run(r: f32, d: f32, p: [f32; 5]) -> Vec<f32> {
        let dev = Device::Cpu;
        let r = Tensor::new(&[[r]], &dev).unwrap();
        let d = Tensor::new(&[[d]], &dev).unwrap();
        let p = Tensor::new(&[p], &dev).unwrap();
        project(&support(), &r, &d, &p).unwrap().squeeze(0).unwrap().to_vec1().unwrap()
    }

    fn close(a: &[f32], b: &[f32]) -> bool {
        a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-6)
    }

    #[test]
    fn mass_exactly_on_an_atom() {
        // R = 1, d = 1: every atom shifts one up; the top atom's mass stays at the top (clipped).
        let m = run(1.0, 1.0, [0.1, 0.2, 0.3, 0.25, 0.15]);
        assert!(close(&m, &[0.0, 0.1, 0.2, 0.3, 0.4]), "{m:?}");
    }

    #[test]
    fn mass_between_atoms() {
        // R = 0.25, d = 0.5: atom 0 (z = 0) lands on 0.25: 3/4 to z = 0 and 1/4 to z = 1.
        let m = run(0.25, 0.5, [0.0, 0.0, 1.0, 0.0, 0.0]);
        assert!(close(&m, &[0.0, 0.0, 0.75, 0.25, 0.0]), "{m:?}");
        // z = −2 → −0.75: 3/4 to −1, 1/4 to 0; z = 2 → 1.25: 3/4 to 1, 1/4 to 2.
        let m = run(0.25, 0.5, [0.5, 0.0, 0.0, 0.0, 0.5]);
        assert!(close(&m, &[0.0, 0.375, 0.125, 0.375, 0.125]), "{m:?}");
    }

    #[test]
    fn mass_outside_the_support_is_clipped() {
        let m = run(5.0, 1.0, [0.2; 5]);
        assert!(close(&m, &[0.0, 0.0, 0.0, 0.0, 1.0]), "{m:?}");
        let m = run(-9.0, 0.85, [0.2; 5]);
        assert!(close(&m, &[1.0, 0.0, 0.0, 0.0, 0.0]), "{m:?}");
    }

    #[test]
    fn terminal_collapses_onto_the_reward() {
        // d = 0: all mass at R = −0.5, split evenly between −1 and 0.
        let m = run(-0.5, 0.0, [0.3, 0.1, 0.2, 0.1, 0.3]);
        assert!(close(&m, &[0.0, 0.5, 0.5, 0.0, 0.0]), "{m:?}");
        let m = run(-1.0, 0.0, [0.3, 0.1, 0.2, 0.1, 0.3]);
        assert!(close(&m, &[0.0, 1.0, 0.0, 0.0, 0.0]), "{m:?}");
    }

    #[test]
    fn batches_project_row_by_row_and_keep_mass() {
        let dev = Device::Cpu;
        let r = Tensor::new(&[[0.3f32], [-1.7]], &dev).unwrap();
        let d = Tensor::new(&[[0.85f32], [0.0]], &dev).unwrap();
        let p = Tensor::new(&[[0.1f32, 0.2, 0.3, 0.2, 0.2], [0.2; 5]], &dev).unwrap();
        let m = project(&support(), &r, &d, &p).unwrap();
        let sums: Vec<f32> = m.sum(1).unwrap().to_vec1().unwrap();
        assert!(sums.iter().all(|s| (s - 1.0).abs() < 1e-6), "{sums:?}");
        let row1: Vec<f32> = m.get(1).unwrap().to_vec1().unwrap();
        assert!(close(&row1, &[0.7, 0.3, 0.0, 0.0, 0.0]), "{row1:?}");
    }
}
