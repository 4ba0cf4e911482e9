//! Matrix products of strided `f32` views written straight into caller-owned buffers, for the
//! learner's fused D2RL passes (learner `dense`): no output allocation, no zero fill, transposes and
//! column blocks as strides, optional accumulation into the destination.
//!
//! The products run on the `gemm` crate (the kernels candle's CPU matmul uses, AVX-512 when the CPU
//! has it) on the calling thread. [`matmul`] checks every index the call can touch before it hands
//! the pointers to `gemm`; this is the workspace's only `unsafe` block.
//!
//! # Layout
//! - [`View`]: a read-only strided matrix over a slice (row-major, a column block, a transpose).
//! - [`matmul`]: `dst (+)= a · b` into a row-major destination with its own row stride.

/// A read-only `rows × cols` matrix over a slice: element `(i, j)` is `data[i·rs + j·cs]`.
#[derive(Debug, Clone, Copy)]
pub struct View<'a> {
    data: &'a [f32],
    rows: usize,
    cols: usize,
    rs: usize,
    cs: usize,
}

impl<'a> View<'a> {
    /// The row-major `rows × cols` matrix whose rows start `stride` floats apart (`stride ≥ cols`: the
    /// first `cols` columns of a wider matrix).
    pub fn rows(data: &'a [f32], rows: usize, cols: usize, stride: usize) -> Self {
        Self { data, rows, cols, rs: stride, cs: 1 }
    }

    /// The contiguous row-major `rows × cols` matrix.
    pub fn dense(data: &'a [f32], rows: usize, cols: usize) -> Self {
        Self::rows(data, rows, cols, cols)
    }

    /// The transpose (no copy).
    pub fn t(self) -> Self {
        Self { data: self.data, rows: self.cols, cols: self.rows, rs: self.cs, cs: self.rs }
    }

    /// Rows.
    pub fn n_rows(&self) -> usize {
        self.rows
    }

    /// Columns.
    pub fn n_cols(&self) -> usize {
        self.cols
    }

    /// Element `(i, j)`.
    pub fn get(&self, i: usize, j: usize) -> f32 {
        self.data[i * self.rs + j * self.cs]
    }

    /// Whether every element's index lies inside `data`.
    fn in_bounds(&self) -> bool {
        self.rows == 0 || self.cols == 0 || (self.rows - 1) * self.rs + (self.cols - 1) * self.cs < self.data.len()
    }
}

/// `dst = a · b` (or `dst += a · b` when `accumulate`), `dst` row-major `a.rows × b.cols` with rows
/// `dst_stride` floats apart (columns beyond `b.cols` untouched), on the calling thread.
///
/// # Panics
/// When the shapes do not chain (`a.cols ≠ b.rows`), a view reaches past its slice, or `dst` is too
/// short: a caller's shape bug, checked before any memory is touched.
pub fn matmul(dst: &mut [f32], dst_stride: usize, a: View<'_>, b: View<'_>, accumulate: bool) {
    let (m, k, n) = (a.rows, a.cols, b.cols);
    assert_eq!(b.rows, k, "matmul: {m}×{k} · {}×{n}", b.rows);
    assert!(a.in_bounds() && b.in_bounds(), "matmul: an operand view reaches past its data");
    assert!(n <= dst_stride || m <= 1, "matmul: destination stride {dst_stride} below {n} columns");
    if m == 0 || n == 0 {
        return;
    }
    assert!((m - 1) * dst_stride + n <= dst.len(), "matmul: destination of {} floats for {m}×{n}", dst.len());
    if k == 0 {
        if !accumulate {
            for row in dst.chunks_mut(dst_stride).take(m) {
                row[..n].fill(0.0);
            }
        }
        return;
    }
    // SAFETY: every index gemm reads is `i·rs + j·cs` for i < rows, j < cols of `a` and `b`, checked
    // above to lie inside their slices; every index it writes is `i·dst_stride + j` with i < m, j < n,
    // checked to lie inside `dst`, which is borrowed mutably (no alias with `a` or `b`). Parallelism
    // None: gemm runs on this thread and returns before the borrows end.
    #[allow(unsafe_code)]
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            dst_stride as isize,
            accumulate,
            a.data.as_ptr(),
            a.cs as isize,
            a.rs as isize,
            b.data.as_ptr(),
            b.cs as isize,
            b.rs as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn naive(a: View<'_>, b: View<'_>) -> Vec<f32> {
        let mut out = vec![0.0; a.n_rows() * b.n_cols()];
        for i in 0..a.n_rows() {
            for j in 0..b.n_cols() {
                out[i * b.n_cols() + j] = (0..a.n_cols()).map(|p| a.get(i, p) * b.get(p, j)).sum();
            }
        }
        out
    }

    fn values(n: usize, seed: u32) -> Vec<f32> {
        (0..n)
            .map(|i| ((i as u32).wrapping_mul(2_654_435_761).wrapping_add(seed) % 1000) as f32 / 500.0 - 1.0)
            .collect()
    }

    #[test]
    fn products_of_blocks_and_transposes_match_the_definition() {
        let x = values(7 * 9, 1);
        let w = values(9 * 5, 2);
        // First 6 columns of a 7×9 matrix, times rows 3..9 of a 9×5 matrix.
        let a = View::rows(&x, 7, 6, 9);
        let b = View::dense(&w[3 * 5..], 6, 5);
        let mut dst = vec![f32::NAN; 7 * 8];
        matmul(&mut dst, 8, a, b, false);
        let want = naive(a, b);
        for i in 0..7 {
            for j in 0..5 {
                assert!((dst[i * 8 + j] - want[i * 5 + j]).abs() < 1e-5);
            }
            assert!(dst[i * 8 + 5..i * 8 + 8].iter().all(|v| v.is_nan()), "columns past n are untouched");
        }
        // Transposed operands and accumulation: dst = aᵀ·b + dst.
        let at = View::dense(&x, 7, 9).t();
        let b = View::dense(&w[..7 * 5], 7, 5);
        let mut acc = vec![1.0; 9 * 5];
        matmul(&mut acc, 5, at, b, true);
        let want = naive(at, b);
        assert!(acc.iter().zip(&want).all(|(g, w)| (g - (w + 1.0)).abs() < 1e-5));
    }

    #[test]
    #[should_panic(expected = "reaches past")]
    fn a_view_past_its_slice_is_refused_before_any_access() {
        let x = vec![0.0; 10];
        let mut dst = vec![0.0; 4];
        matmul(&mut dst, 2, View::dense(&x, 2, 6), View::dense(&x, 6, 2), false);
    }
}
