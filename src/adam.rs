//! Adam with PyTorch semantics (`torch.optim.Adam`, no weight decay, no amsgrad):
//! betas (0.9, 0.999), eps 1e-8, bias correction, eps added after the bias-corrected sqrt.

use crate::join::{Join, Seq};

#[derive(Clone, Debug, PartialEq)]
pub struct Adam {
    pub lr: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    /// Number of steps taken (PyTorch's `state["step"]`).
    pub t: u64,
    /// First moments, same layout as the parameters.
    pub m: Vec<f32>,
    /// Second moments.
    pub v: Vec<f32>,
}

impl Adam {
    pub fn new(n: usize, lr: f64) -> Adam {
        Adam { lr, beta1: 0.9, beta2: 0.999, eps: 1e-8, t: 0, m: vec![0.0; n], v: vec![0.0; n] }
    }

    /// One step: `params -= lr/bc1 * m / (sqrt(v)/sqrt(bc2) + eps)`.
    pub fn step(&mut self, params: &mut [f32], grad: &[f32]) {
        self.step_join(params, grad, &Seq);
    }

    /// [`Adam::step`] with the parameters in two halves run through `join` (elementwise,
    /// so the same bits).
    pub fn step_join(&mut self, params: &mut [f32], grad: &[f32], join: &impl Join) {
        assert_eq!(params.len(), self.m.len());
        assert_eq!(grad.len(), self.m.len());
        self.t += 1;
        let k = self.coeffs();
        let h = params.len() / 2;
        let (p0, p1) = params.split_at_mut(h);
        let (g0, g1) = grad.split_at(h);
        let (m0, m1) = self.m.split_at_mut(h);
        let (v0, v1) = self.v.split_at_mut(h);
        join.join(|| k.apply(p0, g0, m0, v0), || k.apply(p1, g1, m1, v1));
    }

    /// [`Adam::step_join`] that keeps what it replaces: the new parameters and moments are
    /// written into the `spare` vectors (the same arithmetic, element by element, so the same
    /// bits) and swapped in, so that `spare` then holds the old ones and
    /// [`Adam::undo_swap`] restores them exactly, at no cost (no copy).
    pub fn step_swap(&mut self, params: &mut Vec<f32>, grad: &[f32], spare: &mut Spare, join: &impl Join) {
        let n = params.len();
        assert_eq!(grad.len(), n);
        assert_eq!(self.m.len(), n);
        for v in [&mut spare.p, &mut spare.m, &mut spare.v] {
            v.resize(n, 0.0);
        }
        self.t += 1;
        let k = self.coeffs();
        let h = n / 2;
        let (p0, p1) = params.split_at(h);
        let (g0, g1) = grad.split_at(h);
        let (m0, m1) = self.m.split_at(h);
        let (v0, v1) = self.v.split_at(h);
        let (q0, q1) = spare.p.split_at_mut(h);
        let (n0, n1) = spare.m.split_at_mut(h);
        let (w0, w1) = spare.v.split_at_mut(h);
        join.join(|| k.apply_to(p0, g0, m0, v0, q0, n0, w0), || k.apply_to(p1, g1, m1, v1, q1, n1, w1));
        std::mem::swap(params, &mut spare.p);
        std::mem::swap(&mut self.m, &mut spare.m);
        std::mem::swap(&mut self.v, &mut spare.v);
    }

    /// Undo the last [`Adam::step_swap`] with the same `params` and `spare`.
    pub fn undo_swap(&mut self, params: &mut Vec<f32>, spare: &mut Spare) {
        std::mem::swap(params, &mut spare.p);
        std::mem::swap(&mut self.m, &mut spare.m);
        std::mem::swap(&mut self.v, &mut spare.v);
        self.t -= 1;
    }

    fn coeffs(&self) -> Coeffs {
        Coeffs {
            b1: self.beta1 as f32,
            b2: self.beta2 as f32,
            step_size: (self.lr / (1.0 - self.beta1.powi(self.t as i32))) as f32,
            bc2_sqrt: (1.0 - self.beta2.powi(self.t as i32)).sqrt() as f32,
            eps: self.eps as f32,
        }
    }

    /// Forget the moments and the step count (a fresh optimizer state).
    pub fn reset(&mut self) {
        self.t = 0;
        self.m.fill(0.0);
        self.v.fill(0.0);
    }
}

/// Where [`Adam::step_swap`] writes, and then keeps the values it replaced.
#[derive(Clone, Debug, Default)]
pub struct Spare {
    pub p: Vec<f32>,
    pub m: Vec<f32>,
    pub v: Vec<f32>,
}

/// The scalars of one step.
struct Coeffs {
    b1: f32,
    b2: f32,
    step_size: f32,
    bc2_sqrt: f32,
    eps: f32,
}

impl Coeffs {
    fn apply(&self, params: &mut [f32], grad: &[f32], m: &mut [f32], v: &mut [f32]) {
        let Coeffs { b1, b2, step_size, bc2_sqrt, eps } = *self;
        for (((p, g), m), v) in params.iter_mut().zip(grad).zip(m.iter_mut()).zip(v.iter_mut()) {
            *m = b1 * *m + (1.0 - b1) * g;
            *v = b2 * *v + (1.0 - b2) * g * g;
            let denom = v.sqrt() / bc2_sqrt + eps;
            *p -= step_size * (*m / denom);
        }
    }

    /// `apply` reading (params, m, v) and writing the results to (p_out, m_out, v_out).
    #[allow(clippy::too_many_arguments)]
    fn apply_to(&self, params: &[f32], grad: &[f32], m: &[f32], v: &[f32], p_out: &mut [f32], m_out: &mut [f32], v_out: &mut [f32]) {
        let Coeffs { b1, b2, step_size, bc2_sqrt, eps } = *self;
        for (i, g) in grad.iter().enumerate() {
            let mi = b1 * m[i] + (1.0 - b1) * g;
            let vi = b2 * v[i] + (1.0 - b2) * g * g;
            let denom = vi.sqrt() / bc2_sqrt + eps;
            m_out[i] = mi;
            v_out[i] = vi;
            p_out[i] = params[i] - step_size * (mi / denom);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Reference in f64 written from PyTorch's documented algorithm.
    #[test]
    fn matches_reference_and_minimises_a_quadratic() {
        let mut p = vec![1.0f32, -2.0, 0.5];
        let mut a = Adam::new(3, 0.1);
        let (mut pr, mut m, mut v) = ([1.0f64, -2.0, 0.5], [0.0f64; 3], [0.0f64; 3]);
        for t in 1..=200 {
            let g: Vec<f32> = p.iter().map(|x| 2.0 * x).collect();
            a.step(&mut p, &g);
            for i in 0..3 {
                let gi = 2.0 * pr[i];
                m[i] = 0.9 * m[i] + 0.1 * gi;
                v[i] = 0.999 * v[i] + 0.001 * gi * gi;
                let bc1 = 1.0 - 0.9f64.powi(t);
                let bc2 = 1.0 - 0.999f64.powi(t);
                pr[i] -= 0.1 / bc1 * m[i] / (v[i].sqrt() / bc2.sqrt() + 1e-8);
            }
        }
        for i in 0..3 {
            assert!((p[i] as f64 - pr[i]).abs() < 1e-4, "{} vs {}", p[i], pr[i]);
            assert!(p[i].abs() < 0.05);
        }
        // step_swap: the same bits as step, and undo_swap restores the state before it.
        let (mut p1, mut p2) = (vec![0.3f32, -1.7, 2.5, 0.01, -0.2], vec![0.3f32, -1.7, 2.5, 0.01, -0.2]);
        let (mut a1, mut a2) = (Adam::new(5, 0.05), Adam::new(5, 0.05));
        let mut spare = Spare::default();
        for t in 0..20 {
            let g: Vec<f32> = p1.iter().map(|x| 2.0 * x + 0.1 * t as f32).collect();
            a1.step(&mut p1, &g);
            a2.step_swap(&mut p2, &g, &mut spare, &Seq);
            assert_eq!(p1.iter().map(|x| x.to_bits()).collect::<Vec<_>>(), p2.iter().map(|x| x.to_bits()).collect::<Vec<_>>());
            assert_eq!(a1, a2);
        }
        let (before_p, before_a) = (p2.clone(), a2.clone());
        a2.step_swap(&mut p2, &[1.0; 5], &mut spare, &Seq);
        a2.undo_swap(&mut p2, &mut spare);
        assert_eq!((p2, a2), (before_p, before_a));
        // First step moves every parameter by lr (sign of the gradient).
        let mut q = vec![3.0f32];
        let mut b = Adam::new(1, 0.01);
        b.step(&mut q, &[123.0]);
        assert!((q[0] - 2.99).abs() < 1e-6);
    }
}
