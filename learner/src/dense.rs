//! The D2RL network's forward and backward passes on plain `f32` slices, for the fused learner step
//! (`fused.rs`): every buffer preallocated in a [`Tape`] and reused, products written straight
//! into place by [`genepi_kernels::matmul`], bias and ReLU fused into one pass over each output, and
//! the dense connection `[h, x]` never concatenated at run time (each layer writes its output into the
//! left columns of a buffer whose right columns already hold the input).
//!
//! Same network as `genepi_policy::network::DenseNet`: `h1 = act(x·W1 + b1)`,
//! `h_k = act([h_{k−1}, x]·W_k + b_k)`, `out = h_L·W_o + b_o`, weights `[in, out]`; `act` is ReLU, or the
//! monotone actor's mixed units ([`Shape::mixed`]).
//!
//! Parameters come as slices in *layer order*: `W1, b1, W2, b2, …, W_L, b_L, W_o, b_o`.

use genepi_kernels::{View, matmul};
use genepi_policy::ops::{mixed_passes, unit_groups};
use std::ops::Range;

/// The sizes of one D2RL network.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shape {
    /// Input features.
    pub input: usize,
    /// Units per hidden layer.
    pub hidden: usize,
    /// Hidden layers (≥ 1).
    pub layers: usize,
    /// Outputs.
    pub output: usize,
    /// Hidden units use the monotone actor's mixed activations (`genepi_policy::ops::Activation::Mixed`)
    /// instead of ReLU.
    pub mixed: bool,
}

impl Shape {
    /// Inputs of hidden layer `k` (0-based): `x` for the first, `[h, x]` after.
    fn fan_in(&self, k: usize) -> usize {
        if k == 0 { self.input } else { self.hidden + self.input }
    }

    /// Width of the tape's buffer `z[k]`: the input of layer `k`, and for `k = layers` the last hidden
    /// layer alone (the output layer reads no `x`).
    fn width(&self, k: usize) -> usize {
        if k < self.layers { self.fan_in(k) } else { self.hidden }
    }

    /// Element counts of the parameters in layer order.
    pub fn param_lens(&self) -> Vec<usize> {
        let mut lens: Vec<usize> = (0..self.layers).flat_map(|k| [self.fan_in(k) * self.hidden, self.hidden]).collect();
        lens.extend([self.hidden * self.output, self.output]);
        lens
    }
}

/// What a forward pass keeps for its backward pass, and the backward pass's scratch; reused step after
/// step (buffers only grow).
#[derive(Debug, Default, Clone)]
pub struct Tape {
    /// `z[0] = x`; `z[k] = [h_k, x]` for `1 ≤ k < L`; `z[L] = h_L`.
    z: Vec<Vec<f32>>,
    /// `[rows, output]`: the network's output.
    pub out: Vec<f32>,
    rows: usize,
    /// Gradient with respect to a hidden layer's output, two alternating buffers.
    d: [Vec<f32>; 2],
}

/// The first `n` floats of `buf`, grown (never shrunk) to hold them.
pub(crate) fn fit(buf: &mut Vec<f32>, n: usize) -> &mut [f32] {
    if buf.len() < n {
        buf.resize(n, 0.0);
    }
    &mut buf[..n]
}

/// A hidden layer's activation, or none (the output layer).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Act {
    None,
    Relu,
    Mixed,
}

/// `y = act(y + b)` over the first `b.len()` columns of each row of a buffer with rows `stride` apart.
fn add_bias(y: &mut [f32], rows: usize, stride: usize, b: &[f32], act: Act) {
    let n = b.len();
    pulp::Arch::new().dispatch(|| {
        for row in y.chunks_mut(stride).take(rows) {
            match act {
                Act::None => row[..n].iter_mut().zip(b).for_each(|(v, &bj)| *v += bj),
                Act::Relu => row[..n].iter_mut().zip(b).for_each(|(v, &bj)| *v = (*v + bj).max(0.0)),
                Act::Mixed => {
                    let [convex, concave, saturated] = unit_groups(n);
                    let (row, b) = (&mut row[..n], b);
                    row[convex.clone()].iter_mut().zip(&b[convex]).for_each(|(v, &bj)| *v = (*v + bj).max(0.0));
                    row[concave.clone()].iter_mut().zip(&b[concave]).for_each(|(v, &bj)| *v = (*v + bj).min(0.0));
                    row[saturated.clone()]
                        .iter_mut()
                        .zip(&b[saturated])
                        .for_each(|(v, &bj)| *v = (*v + bj).clamp(-1.0, 1.0));
                }
            }
        }
    })
}

/// `out (+)= Σ_rows g` for `g` `[rows, n]`.
fn column_sum(g: &[f32], n: usize, out: &mut [f32], accumulate: bool) {
    pulp::Arch::new().dispatch(|| {
        if !accumulate {
            out.fill(0.0);
        }
        for row in g.chunks_exact(n) {
            for (o, &v) in out.iter_mut().zip(row) {
                *o += v;
            }
        }
    })
}

/// `g = 0` wherever the layer's activation was flat at its output `y` (rows `stride` apart, the first
/// `h` columns): for ReLU where `y` is 0, for the mixed units outside each one's linear region.
fn activation_mask(g: &mut [f32], h: usize, y: &[f32], stride: usize, mixed_units: bool) {
    pulp::Arch::new().dispatch(|| {
        for (g_row, y_row) in g.chunks_exact_mut(h).zip(y.chunks(stride)) {
            if mixed_units {
                for (kind, range) in unit_groups(h).into_iter().enumerate() {
                    for (g, &y) in g_row[range.clone()].iter_mut().zip(&y_row[range]) {
                        *g = if mixed_passes(kind, y) { *g } else { 0.0 };
                    }
                }
            } else {
                for (g, &y) in g_row.iter_mut().zip(&y_row[..h]) {
                    *g = if y > 0.0 { *g } else { 0.0 };
                }
            }
        }
    })
}

/// Runs the network on `rows` inputs `x` (`[rows, input]`, row-major), keeping what
/// [`backward`] needs in `tape`; the output is `tape.out[..rows·output]`.
pub fn forward(s: &Shape, w: &[&[f32]], x: &[f32], rows: usize, tape: &mut Tape) {
    let (h, i, l) = (s.hidden, s.input, s.layers);
    debug_assert_eq!(w.len(), 2 * l + 2);
    debug_assert_eq!(x.len(), rows * i);
    tape.rows = rows;
    tape.z.resize_with(l + 1, Vec::new);
    fit(&mut tape.z[0], rows * i).copy_from_slice(x);
    for k in 1..l {
        let width = s.width(k);
        for (dst, src) in fit(&mut tape.z[k], rows * width).chunks_exact_mut(width).zip(x.chunks_exact(i)) {
            dst[h..].copy_from_slice(src);
        }
    }
    fit(&mut tape.z[l], rows * h);
    for k in 0..l {
        let (done, next) = tape.z.split_at_mut(k + 1);
        let (input, output) = (&done[k], &mut next[0]);
        let (fan_in, width) = (s.fan_in(k), s.width(k + 1));
        matmul(output, width, View::rows(input, rows, fan_in, s.width(k)), View::dense(w[2 * k], fan_in, h), false);
        add_bias(output, rows, width, w[2 * k + 1], if s.mixed { Act::Mixed } else { Act::Relu });
    }
    let o = s.output;
    let out = fit(&mut tape.out, rows * o);
    matmul(out, o, View::dense(&tape.z[l], rows, h), View::dense(w[2 * l], h, o), false);
    add_bias(out, rows, o, w[2 * l + 1], Act::None);
}

/// Where [`backward`] puts the parameters' gradients.
pub struct Grads<'a> {
    /// One buffer per parameter in layer order, of [`Shape::param_lens`] sizes.
    pub bufs: &'a mut [Vec<f32>],
    /// Add to what the buffers hold instead of overwriting it.
    pub accumulate: bool,
}

/// Back-propagates `g_out` (`[rows, output]`, the loss's gradient with respect to the output of the
/// last [`forward`] on `tape`): parameter gradients into `grads` when given, and the gradient with
/// respect to the input columns `cols` into `dx` (`[rows, cols.len()]`, overwritten) when given. What
/// is not asked for is not computed.
pub fn backward(
    s: &Shape,
    w: &[&[f32]],
    tape: &mut Tape,
    g_out: &[f32],
    mut grads: Option<Grads<'_>>,
    mut dx: Option<(&mut [f32], Range<usize>)>,
) {
    let (h, l, o, rows) = (s.hidden, s.layers, s.output, tape.rows);
    debug_assert_eq!(g_out.len(), rows * o);
    if let Some(g) = grads.as_mut() {
        let (acc, bufs) = (g.accumulate, &mut *g.bufs);
        matmul(&mut bufs[2 * l], o, View::dense(&tape.z[l], rows, h).t(), View::dense(g_out, rows, o), acc);
        column_sum(g_out, o, &mut bufs[2 * l + 1], acc);
    }
    let [d_a, d_b] = &mut tape.d;
    let (mut cur, mut next) = (fit(d_a, rows * h), fit(d_b, rows * h));
    // dh_L = g_out · W_oᵀ
    matmul(cur, h, View::dense(g_out, rows, o), View::dense(w[2 * l], h, o).t(), false);
    for k in (0..l).rev() {
        activation_mask(cur, h, &tape.z[k + 1], s.width(k + 1), s.mixed);
        let fan_in = s.fan_in(k);
        if let Some(g) = grads.as_mut() {
            let (acc, bufs) = (g.accumulate, &mut *g.bufs);
            let z = View::rows(&tape.z[k], rows, fan_in, s.width(k)).t();
            matmul(&mut bufs[2 * k], h, z, View::dense(cur, rows, h), acc);
            column_sum(cur, h, &mut bufs[2 * k + 1], acc);
        }
        let w_k = w[2 * k];
        if let Some((dx, cols)) = dx.as_mut() {
            // The input's rows of W_k: after the h rows for every layer but the first.
            let first = if k == 0 { 0 } else { h } + cols.start;
            let block = View::dense(&w_k[first * h..(first + cols.len()) * h], cols.len(), h).t();
            matmul(dx, cols.len(), View::dense(cur, rows, h), block, k != l - 1);
        }
        if k > 0 {
            matmul(next, h, View::dense(cur, rows, h), View::dense(&w_k[..h * h], h, h).t(), false);
            std::mem::swap(&mut cur, &mut next);
        }
    }
}
