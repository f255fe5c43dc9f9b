//! Multi-layer perceptrons whose parameters live in ONE contiguous f32 vector.
//!
//! Layout of the flat vector, layer after layer: the weight `W_l` (out x in, row-major,
//! like PyTorch's `nn.Linear.weight`) then the bias `b_l` (out). Gradients use the same
//! layout, so `theta_base + A z` and "copy the last actor gradient" are plain vector
//! operations. Layers are views (offsets) into the vector.
//!
//! Batches are row-major `batch x features`. Forward keeps the activations on a `Tape`;
//! backward writes exact parameter gradients and, when asked, the input gradient.
//! The matrix products go through faer's GEMM on one thread.

use crate::rng::Rng;
use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};

/// Activation after the last layer (hidden layers are always ReLU).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OutAct {
    Identity,
    Tanh,
}

/// Offsets of one layer inside the flat parameter vector.
#[derive(Clone, Copy, Debug)]
pub struct LayerView {
    pub n_in: usize,
    pub n_out: usize,
    pub w: usize,
    pub b: usize,
}

/// Shape of an MLP; the parameters themselves are a `&[f32]` owned by the caller.
#[derive(Clone, Debug)]
pub struct Mlp {
    pub sizes: Vec<usize>,
    pub layers: Vec<LayerView>,
    pub n_params: usize,
    pub out_act: OutAct,
}

/// Activations of one forward pass (what backward needs).
#[derive(Clone, Debug, Default)]
pub struct Tape {
    pub batch: usize,
    /// `acts[0]` is the input, `acts[l]` the output of layer l (after its activation).
    pub acts: Vec<Vec<f32>>,
    /// Scratch for backward: the current delta and the previous layer's.
    d0: Vec<f32>,
    d1: Vec<f32>,
}

/// `C (m x n) = A' B'` (or `C += ...`) where all buffers are row-major and `A'` is A or
/// A^T as given. One thread.
#[allow(clippy::too_many_arguments)]
pub fn gemm(
    c: &mut [f32],
    m: usize,
    n: usize,
    a: &[f32],
    a_rows: usize,
    a_cols: usize,
    trans_a: bool,
    b: &[f32],
    b_rows: usize,
    b_cols: usize,
    trans_b: bool,
    accumulate: bool,
) {
    let a = MatRef::from_row_major_slice(&a[..a_rows * a_cols], a_rows, a_cols);
    let a = if trans_a { a.transpose() } else { a };
    let b = MatRef::from_row_major_slice(&b[..b_rows * b_cols], b_rows, b_cols);
    let b = if trans_b { b.transpose() } else { b };
    let c = MatMut::from_row_major_slice_mut(&mut c[..m * n], m, n);
    let acc = if accumulate { Accum::Add } else { Accum::Replace };
    matmul(c, acc, a, b, 1.0f32, Par::Seq);
}

/// `out[j] = sum_i m[i, j]` for a row-major matrix with `cols` columns (8 rows at a time
/// so the compiler keeps the partial sums in vector registers).
fn col_sums(m: &[f32], cols: usize, out: &mut [f32]) {
    out.fill(0.0);
    let mut rows = m.chunks_exact(cols * 8);
    for block in &mut rows {
        for j in 0..cols {
            let mut s = 0.0f32;
            for r in 0..8 {
                s += block[r * cols + j];
            }
            out[j] += s;
        }
    }
    for row in rows.remainder().chunks_exact(cols) {
        for (o, v) in out.iter_mut().zip(row) {
            *o += v;
        }
    }
}

/// Zero the entries of `d` whose ReLU output `a` is not positive (branch-free).
fn relu_mask(d: &mut [f32], a: &[f32]) {
    for (p, x) in d.iter_mut().zip(a) {
        *p = if *x > 0.0 { *p } else { 0.0 };
    }
}

impl Mlp {
    /// An MLP `sizes[0] -> sizes[1] -> ... -> sizes[last]`, ReLU between layers.
    pub fn new(sizes: &[usize], out_act: OutAct) -> Mlp {
        assert!(sizes.len() >= 2);
        let mut layers = Vec::new();
        let mut off = 0;
        for w in sizes.windows(2) {
            let (n_in, n_out) = (w[0], w[1]);
            let lw = off;
            off += n_in * n_out;
            let lb = off;
            off += n_out;
            layers.push(LayerView { n_in, n_out, w: lw, b: lb });
        }
        Mlp { sizes: sizes.to_vec(), layers, n_params: off, out_act }
    }

    pub fn n_in(&self) -> usize {
        self.sizes[0]
    }
    pub fn n_out(&self) -> usize {
        *self.sizes.last().unwrap()
    }

    /// PyTorch's default `nn.Linear` initialisation: W and b ~ U(-1/sqrt(in), 1/sqrt(in)).
    pub fn init(&self, params: &mut [f32], rng: &mut Rng) {
        for l in &self.layers {
            let bound = 1.0 / (l.n_in as f64).sqrt();
            for p in &mut params[l.w..l.b + l.n_out] {
                *p = rng.uniform_range(-bound, bound) as f32;
            }
        }
    }

    /// Forward pass of `batch` rows of `x` (batch x n_in); the output is `tape.acts.last()`.
    pub fn forward(&self, params: &[f32], x: &[f32], batch: usize, tape: &mut Tape) {
        debug_assert_eq!(params.len(), self.n_params);
        debug_assert_eq!(x.len(), batch * self.n_in());
        let nl = self.layers.len();
        tape.batch = batch;
        tape.acts.resize_with(nl + 1, Vec::new);
        tape.acts[0].clear();
        tape.acts[0].extend_from_slice(x);
        for (i, l) in self.layers.iter().enumerate() {
            let (prev, rest) = tape.acts.split_at_mut(i + 1);
            let input = &prev[i];
            let out = &mut rest[0];
            out.resize(batch * l.n_out, 0.0);
            // out = input W^T
            gemm(out, batch, l.n_out, input, batch, l.n_in, false, &params[l.w..l.b], l.n_out, l.n_in, true, false);
            let bias = &params[l.b..l.b + l.n_out];
            let last = i + 1 == nl;
            for row in out.chunks_exact_mut(l.n_out) {
                if !last {
                    for (o, b) in row.iter_mut().zip(bias) {
                        *o = (*o + b).max(0.0);
                    }
                } else {
                    match self.out_act {
                        OutAct::Identity => {
                            for (o, b) in row.iter_mut().zip(bias) {
                                *o += b;
                            }
                        }
                        OutAct::Tanh => {
                            for (o, b) in row.iter_mut().zip(bias) {
                                *o = (*o + b).tanh();
                            }
                        }
                    }
                }
            }
        }
    }

    /// Backward pass through the activations on `tape`.
    ///
    /// `d_out` is dL/d(output) (batch x n_out). If `grad` is given, it is overwritten with
    /// dL/d(params). If `d_in` is given, it is overwritten with dL/d(input).
    pub fn backward(
        &self,
        params: &[f32],
        tape: &mut Tape,
        d_out: &[f32],
        mut grad: Option<&mut [f32]>,
        d_in: Option<&mut [f32]>,
    ) {
        let batch = tape.batch;
        let nl = self.layers.len();
        let mut delta = std::mem::take(&mut tape.d0);
        let mut prev = std::mem::take(&mut tape.d1);
        delta.clear();
        delta.extend_from_slice(d_out);
        if self.out_act == OutAct::Tanh {
            for (d, y) in delta.iter_mut().zip(&tape.acts[nl]) {
                *d *= 1.0 - y * y;
            }
        }
        let mut d_in = d_in;
        for i in (0..nl).rev() {
            let l = self.layers[i];
            let input = &tape.acts[i];
            if let Some(g) = grad.as_deref_mut() {
                // dW = delta^T input  (n_out x n_in)
                gemm(&mut g[l.w..l.b], l.n_out, l.n_in, &delta, batch, l.n_out, true, input, batch, l.n_in, false, false);
                col_sums(&delta, l.n_out, &mut g[l.b..l.b + l.n_out]);
            }
            if i == 0 {
                if let Some(dx) = d_in.take() {
                    gemm(dx, batch, l.n_in, &delta, batch, l.n_out, false, &params[l.w..l.b], l.n_out, l.n_in, false, false);
                }
                break;
            }
            // prev = delta W, masked by ReLU of layer i-1's output.
            prev.resize(batch * l.n_in, 0.0);
            gemm(&mut prev, batch, l.n_in, &delta, batch, l.n_out, false, &params[l.w..l.b], l.n_out, l.n_in, false, false);
            relu_mask(&mut prev, input);
            std::mem::swap(&mut delta, &mut prev);
        }
        tape.d0 = delta;
        tape.d1 = prev;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Independent f64 reference: naive loops, written from the math.
    fn forward_f64(mlp: &Mlp, p: &[f64], x: &[f64], batch: usize) -> Vec<f64> {
        let mut cur = x.to_vec();
        for (i, l) in mlp.layers.iter().enumerate() {
            let mut out = vec![0.0; batch * l.n_out];
            for r in 0..batch {
                for o in 0..l.n_out {
                    let mut s = p[l.b + o];
                    for k in 0..l.n_in {
                        s += p[l.w + o * l.n_in + k] * cur[r * l.n_in + k];
                    }
                    out[r * l.n_out + o] = if i + 1 < mlp.layers.len() {
                        s.max(0.0)
                    } else if mlp.out_act == OutAct::Tanh {
                        s.tanh()
                    } else {
                        s
                    };
                }
            }
            cur = out;
        }
        cur
    }

    fn loss_f64(mlp: &Mlp, p: &[f64], x: &[f64], batch: usize, wts: &[f64]) -> f64 {
        forward_f64(mlp, p, x, batch).iter().zip(wts).map(|(a, b)| a * b).sum()
    }

    #[test]
    fn forward_matches_naive_reference() {
        let mut rng = Rng::new(1);
        for act in [OutAct::Identity, OutAct::Tanh] {
            let mlp = Mlp::new(&[5, 7, 6, 3], act);
            let mut p = vec![0.0f32; mlp.n_params];
            mlp.init(&mut p, &mut rng);
            let batch = 4;
            let x: Vec<f32> = (0..batch * 5).map(|_| rng.normal() as f32).collect();
            let mut tape = Tape::default();
            mlp.forward(&p, &x, batch, &mut tape);
            let p64: Vec<f64> = p.iter().map(|&v| v as f64).collect();
            let x64: Vec<f64> = x.iter().map(|&v| v as f64).collect();
            let r = forward_f64(&mlp, &p64, &x64, batch);
            for (a, b) in tape.acts.last().unwrap().iter().zip(&r) {
                assert!((*a as f64 - b).abs() < 1e-5, "{a} vs {b}");
            }
        }
    }

    #[test]
    fn backward_matches_finite_differences_in_f64() {
        let mut rng = Rng::new(7);
        for act in [OutAct::Identity, OutAct::Tanh] {
            let mlp = Mlp::new(&[4, 6, 5, 2], act);
            let mut p = vec![0.0f32; mlp.n_params];
            mlp.init(&mut p, &mut rng);
            let batch = 3;
            let x: Vec<f32> = (0..batch * 4).map(|_| rng.normal() as f32).collect();
            let wts: Vec<f32> = (0..batch * 2).map(|_| rng.normal() as f32).collect();
            let mut tape = Tape::default();
            mlp.forward(&p, &x, batch, &mut tape);
            let mut g = vec![0.0f32; mlp.n_params];
            let mut dx = vec![0.0f32; batch * 4];
            mlp.backward(&p, &mut tape, &wts, Some(&mut g), Some(&mut dx));

            let p64: Vec<f64> = p.iter().map(|&v| v as f64).collect();
            let x64: Vec<f64> = x.iter().map(|&v| v as f64).collect();
            let w64: Vec<f64> = wts.iter().map(|&v| v as f64).collect();
            let h = 1e-6;
            for i in 0..mlp.n_params {
                let mut pp = p64.clone();
                pp[i] += h;
                let lp = loss_f64(&mlp, &pp, &x64, batch, &w64);
                pp[i] -= 2.0 * h;
                let lm = loss_f64(&mlp, &pp, &x64, batch, &w64);
                let fd = (lp - lm) / (2.0 * h);
                assert!((fd - g[i] as f64).abs() < 1e-4 * (1.0 + fd.abs()), "param {i}: fd {fd} vs {}", g[i]);
            }
            for i in 0..x.len() {
                let mut xx = x64.clone();
                xx[i] += h;
                let lp = loss_f64(&mlp, &p64, &xx, batch, &w64);
                xx[i] -= 2.0 * h;
                let lm = loss_f64(&mlp, &p64, &xx, batch, &w64);
                let fd = (lp - lm) / (2.0 * h);
                assert!((fd - dx[i] as f64).abs() < 1e-4 * (1.0 + fd.abs()), "input {i}: fd {fd} vs {}", dx[i]);
            }
        }
    }

    #[test]
    fn layout_is_pytorch_linear() {
        let mlp = Mlp::new(&[3, 4, 2], OutAct::Identity);
        assert_eq!(mlp.n_params, 3 * 4 + 4 + 4 * 2 + 2);
        assert_eq!(mlp.layers[0].w, 0);
        assert_eq!(mlp.layers[0].b, 12);
        assert_eq!(mlp.layers[1].w, 16);
        assert_eq!(mlp.layers[1].b, 24);
    }
}
