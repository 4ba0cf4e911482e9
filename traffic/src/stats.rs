//! Small statistics over measured samples.

use serde::Serialize;

/// Quantiles and mean of a sample.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Quantiles {
    /// Values.
    pub count: usize,
    /// Mean.
    pub mean: f32,
    /// 5th percentile.
    pub p5: f32,
    /// 25th percentile.
    pub p25: f32,
    /// Median.
    pub p50: f32,
    /// 75th percentile.
    pub p75: f32,
    /// 95th percentile.
    pub p95: f32,
}

impl Quantiles {
    /// The quantiles of the finite values of `values` (linear interpolation between order statistics);
    /// `None` without one.
    pub fn of(values: &[f32]) -> Option<Quantiles> {
        let mut v: Vec<f32> = values.iter().copied().filter(|x| x.is_finite()).collect();
        if v.is_empty() {
            return None;
        }
        v.sort_by(f32::total_cmp);
        let q = |p: f32| {
            let at = p * (v.len() - 1) as f32;
            let (lo, hi) = (at.floor() as usize, at.ceil() as usize);
            v[lo] + (at - lo as f32) * (v[hi] - v[lo])
        };
        let mean = (v.iter().map(|&x| x as f64).sum::<f64>() / v.len() as f64) as f32;
        Some(Quantiles { count: v.len(), mean, p5: q(0.05), p25: q(0.25), p50: q(0.5), p75: q(0.75), p95: q(0.95) })
    }
}

/// The share of `values` for which `keep` holds (0 for none).
pub fn share(values: &[f32], keep: impl Fn(f32) -> bool) -> f32 {
    values.iter().filter(|&&x| keep(x)).count() as f32 / values.len().max(1) as f32
}

/// Root of the sum of squares.
pub fn l2(values: impl Iterator<Item = f32>) -> f32 {
    values.map(|x| (x as f64).powi(2)).sum::<f64>().sqrt() as f32
}

/// Shares of `values` in `bins` equal bins over `[lo, hi)` (values outside are left out of every bin but
/// counted in the total): `(bin centre, share)`.
pub fn histogram(values: &[f32], lo: f32, hi: f32, bins: usize) -> Vec<(f32, f32)> {
    let width = (hi - lo) / bins as f32;
    let mut counts = vec![0usize; bins];
    for &x in values {
        let b = ((x - lo) / width).floor();
        if b >= 0.0 && (b as usize) < bins {
            counts[b as usize] += 1;
        }
    }
    let total = values.len().max(1) as f32;
    counts.iter().enumerate().map(|(b, &c)| (lo + (b as f32 + 0.5) * width, c as f32 / total)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_interpolate_and_skip_non_finite_values() {
        let q = Quantiles::of(&[4.0, 1.0, f32::NAN, 3.0, 2.0, 5.0]).unwrap();
        assert_eq!((q.count, q.p50, q.mean), (5, 3.0, 3.0));
        assert!((q.p25 - 2.0).abs() < 1e-6 && (q.p95 - 4.8).abs() < 1e-6);
        assert!(Quantiles::of(&[f32::NAN]).is_none());
        assert_eq!(share(&[1.0, 2.0, 3.0, 4.0], |x| x > 2.5), 0.5);
        assert!((l2([3.0, 4.0].into_iter()) - 5.0).abs() < 1e-6);
        let h = histogram(&[0.1, 0.2, 1.5, 9.0], 0.0, 2.0, 2);
        assert_eq!(h, vec![(0.5, 0.5), (1.5, 0.25)]);
    }
}
