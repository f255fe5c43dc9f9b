//! Multi-layer perceptrons whose parameters live in ONE contiguous f32 vector.
//!
//! Layout of the flat vector, layer after layer: the weight `W_l` (out x in, row-major,
//! like PyTorch's `nn.Linear.weight`) then the bias `b_l` (out). Gradients use the same
//! layout, so `theta_base + A z` and "copy the last actor gradient" are plain vector
//! operations. Layers are views (offsets) into the vector.
//!
//! Batches are row-major `batch x features`. Forward keeps the activations on a `Tape`;
//! backward writes exact parameter gradients and, when asked, the input gradient.
//! The matrix products go through faer's GEMM on one thread. A caller with a second thread
//! (TD3's `threads = 2`) passes a [`Join`]: forward and the input gradient then split the
//! batch rows in two halves, and backward computes a layer's weight gradient beside the
//! delta it hands to the layer below. Each output element is still the same product with
//! the same summation order, so the bits do not depend on the split (tested).

use crate::join::{Join, Seq};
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
    /// Scratch for backward: the current delta and the previous layer's, one pair per half
    /// of the rows (the second pair is used only when the rows are split).
    d: [Vec<f32>; 4],
}

/// Row halves below this batch size are not worth a hand-off to another thread.
const MIN_SPLIT_ROWS: usize = 16;

/// Split every buffer of `bufs` (row-major, `widths[l]` columns) after row `h`.
fn split_rows<'a>(bufs: &'a mut [Vec<f32>], widths: &[usize], h: usize) -> (Vec<&'a mut [f32]>, Vec<&'a mut [f32]>) {
    bufs.iter_mut().zip(widths).map(|(b, &w)| b.split_at_mut(h * w)).unzip()
}

/// f64 observations (the environment's) as the f32 the networks and the replay buffer use.
pub(crate) fn to_f32(v: &[f64]) -> Vec<f32> {
    v.iter().map(|&x| x as f32).collect()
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
        self.forward_join(params, x, batch, tape, &Seq);
    }

    /// [`Mlp::forward`] with the batch rows in two halves run through `join`.
    pub fn forward_join(&self, params: &[f32], x: &[f32], batch: usize, tape: &mut Tape, join: &impl Join) {
        debug_assert_eq!(params.len(), self.n_params);
        debug_assert_eq!(x.len(), batch * self.n_in());
        let nl = self.layers.len();
        tape.batch = batch;
        tape.acts.resize_with(nl + 1, Vec::new);
        tape.acts[0].clear();
        tape.acts[0].extend_from_slice(x);
        for (a, &w) in tape.acts.iter_mut().zip(&self.sizes).skip(1) {
            a.resize(batch * w, 0.0);
        }
        let h = batch / 2;
        if h < MIN_SPLIT_ROWS {
            let mut all: Vec<&mut [f32]> = tape.acts.iter_mut().map(|a| &mut a[..]).collect();
            return self.forward_rows(params, &mut all, batch);
        }
        let (mut top, mut bottom) = split_rows(&mut tape.acts, &self.sizes, h);
        join.join(|| self.forward_rows(params, &mut top, h), || self.forward_rows(params, &mut bottom, batch - h));
    }

    /// Forward of `rows` rows: `acts[0]` holds their input, `acts[l]` receives layer l's
    /// output (`rows x sizes[l]`, sized by the caller).
    fn forward_rows(&self, params: &[f32], acts: &mut [&mut [f32]], rows: usize) {
        let nl = self.layers.len();
        for (i, l) in self.layers.iter().enumerate() {
            let (prev, rest) = acts.split_at_mut(i + 1);
            let input = &*prev[i];
            let out = &mut *rest[0];
            // out = input W^T
            gemm(out, rows, l.n_out, input, rows, l.n_in, false, &params[l.w..l.b], l.n_out, l.n_in, true, false);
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
    pub fn backward(&self, params: &[f32], tape: &mut Tape, d_out: &[f32], grad: Option<&mut [f32]>, d_in: Option<&mut [f32]>) {
        self.backward_join(params, tape, d_out, grad, d_in, &Seq);
    }

    /// [`Mlp::backward`] on two threads through `join`: with `grad`, each layer's weight
    /// gradient beside the delta for the layer below; without (the input gradient only,
    /// every row independent), the batch rows in two halves.
    pub fn backward_join(
        &self,
        params: &[f32],
        tape: &mut Tape,
        d_out: &[f32],
        grad: Option<&mut [f32]>,
        d_in: Option<&mut [f32]>,
        join: &impl Join,
    ) {
        let batch = tape.batch;
        let Tape { acts, d: [d0, d1, d2, d3], .. } = tape;
        let acts: Vec<&[f32]> = acts.iter().map(|a| &a[..]).collect();
        let h = batch / 2;
        match (grad, d_in) {
            (None, Some(dx)) if h >= MIN_SPLIT_ROWS => {
                let no = self.n_out();
                let (top, bottom): (Vec<&[f32]>, Vec<&[f32]>) =
                    acts.iter().zip(&self.sizes).map(|(a, &w)| a.split_at(h * w)).unzip();
                let (dx_top, dx_bottom) = dx.split_at_mut(h * self.n_in());
                let (do_top, do_bottom) = d_out.split_at(h * no);
                join.join(
                    || self.backward_rows(params, &top, h, do_top, None, Some(dx_top), d0, d1, &Seq),
                    || self.backward_rows(params, &bottom, batch - h, do_bottom, None, Some(dx_bottom), d2, d3, &Seq),
                );
            }
            (grad, d_in) => self.backward_rows(params, &acts, batch, d_out, grad, d_in, d0, d1, join),
        }
    }

    /// Backward through `rows` rows whose activations are `acts`; `delta` and `prev` are
    /// scratch. `join` pairs each layer's weight gradient with the delta for the layer below.
    #[allow(clippy::too_many_arguments)]
    fn backward_rows(
        &self,
        params: &[f32],
        acts: &[&[f32]],
        rows: usize,
        d_out: &[f32],
        mut grad: Option<&mut [f32]>,
        mut d_in: Option<&mut [f32]>,
        delta: &mut Vec<f32>,
        prev: &mut Vec<f32>,
        join: &impl Join,
    ) {
        let nl = self.layers.len();
        delta.clear();
        delta.extend_from_slice(d_out);
        if self.out_act == OutAct::Tanh {
            for (d, y) in delta.iter_mut().zip(acts[nl]) {
                *d *= 1.0 - y * y;
            }
        }
        for i in (0..nl).rev() {
            let l = self.layers[i];
            let input = acts[i];
            let w = &params[l.w..l.b];
            let g = grad.as_deref_mut().map(|g| &mut g[l.w..l.b + l.n_out]);
            let delta_ref: &[f32] = delta;
            // dW = delta^T input (n_out x n_in), db = column sums of delta.
            let weight_grad = move || {
                if let Some(g) = g {
                    let (gw, gb) = g.split_at_mut(l.n_in * l.n_out);
                    gemm(gw, l.n_out, l.n_in, delta_ref, rows, l.n_out, true, input, rows, l.n_in, false, false);
                    col_sums(delta_ref, l.n_out, gb);
                }
            };
            if i == 0 {
                let dx = d_in.take();
                join.join(weight_grad, move || {
                    if let Some(dx) = dx {
                        gemm(dx, rows, l.n_in, delta_ref, rows, l.n_out, false, w, l.n_out, l.n_in, false, false);
                    }
                });
                break;
            }
            // prev = delta W, masked by ReLU of layer i-1's output.
            prev.resize(rows * l.n_in, 0.0);
            let p: &mut [f32] = prev;
            join.join(weight_grad, move || {
                gemm(p, rows, l.n_in, delta_ref, rows, l.n_out, false, w, l.n_out, l.n_in, false, false);
                relu_mask(p, input);
            });
            std::mem::swap(delta, prev);
        }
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

    use crate::join::Reversed;

    /// Forward, the input gradient and the parameter gradient give the same bits with the
    /// rows split (odd batch included) as in one piece.
    #[test]
    fn split_passes_are_bit_identical() {
        let mut rng = Rng::new(4);
        for (act, batch) in [(OutAct::Tanh, 67), (OutAct::Identity, 64), (OutAct::Tanh, 20)] {
            let mlp = Mlp::new(&[9, 40, 33, 4], act);
            let mut p = vec![0.0f32; mlp.n_params];
            mlp.init(&mut p, &mut rng);
            let x: Vec<f32> = (0..batch * 9).map(|_| rng.normal() as f32).collect();
            let d: Vec<f32> = (0..batch * 4).map(|_| rng.normal() as f32).collect();
            let pass = |split: bool| {
                let mut tape = Tape::default();
                let (mut g, mut dx, mut dx2) = (vec![0.0f32; mlp.n_params], vec![0.0f32; batch * 9], vec![0.0f32; batch * 9]);
                if split {
                    mlp.forward_join(&p, &x, batch, &mut tape, &Reversed);
                    mlp.backward_join(&p, &mut tape, &d, None, Some(&mut dx), &Reversed);
                    mlp.backward_join(&p, &mut tape, &d, Some(&mut g), Some(&mut dx2), &Reversed);
                } else {
                    mlp.forward(&p, &x, batch, &mut tape);
                    mlp.backward(&p, &mut tape, &d, None, Some(&mut dx));
                    mlp.backward(&p, &mut tape, &d, Some(&mut g), Some(&mut dx2));
                }
                (tape.acts.last().unwrap().clone(), g, dx, dx2)
            };
            let (a, b) = (pass(false), pass(true));
            assert_eq!(a, b, "batch {batch}");
            assert_eq!(a.2, a.3);
            assert!(a.1.iter().any(|&v| v != 0.0));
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
