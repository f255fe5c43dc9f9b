//! A Gaussian-process surrogate (the "classical BO" comparator of TabPFN), name "gp".
//!
//! Model, on standardized data (inputs per dimension to mean 0 / std 1, targets to mean 0 /
//! std 1; a dimension with zero spread gets scale 1):
//!
//! * kernel: ARD Matérn-5/2, k(x, x') = sf2 (1 + sqrt5 r + 5 r^2 / 3) exp(-sqrt5 r),
//!   r^2 = sum_d (x_d - x'_d)^2 / l_d^2;
//! * likelihood: Gaussian noise with variance sn2; zero prior mean (the target mean);
//! * hyperparameters p = (ln l_1..ln l_dim, ln sf2, ln sn2) maximize the log marginal
//!   likelihood, with analytic gradients, by L-BFGS (memory 8, Armijo backtracking) from
//!   three fixed starting points (deterministic; the best optimum wins). The box bounds
//!   (standardized units) l_d in [1e-2, 1e3], sf2 in [1e-3, 1e2], sn2 in [1e-6, 2] are
//!   enforced by optimizing unconstrained u with p = lo + (hi - lo) * sigmoid(u), p in log
//!   space. No hyperpriors (plain type-II maximum likelihood).
//! * Cholesky of K + sn2 I with an escalating jitter (0, then 1e-10, 1e-8, 1e-6 times the
//!   mean diagonal) if it is not numerically positive definite (duplicate points).
//!
//! `predict` returns the posterior mean and the posterior standard deviation of the
//! *latent* function (observation noise excluded), both in the original units of the
//! targets. Constant targets (all equal, including a single point): the model is the
//! constant, with std 0 everywhere.

// `!(x > 0.0)` is deliberate throughout: it is also true for NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use crate::error::{check_finite, Error, Result};
use crate::surrogate::{Prediction, Surrogate};

const SQRT5: f64 = 2.236_067_977_499_79;
const LN_LS: (f64, f64) = (-4.605_170_185_988_091, 6.907_755_278_982_137); // ln 1e-2, ln 1e3
const LN_SF2: (f64, f64) = (-6.907_755_278_982_137, 4.605_170_185_988_091); // ln 1e-3, ln 1e2
const LN_SN2: (f64, f64) = (-13.815_510_557_964_274, std::f64::consts::LN_2); // ln 1e-6, ln 2

/// Optimizer settings.
#[derive(Clone, Debug, PartialEq)]
pub struct GpOptions {
    /// L-BFGS iterations per start.
    pub max_iters: usize,
    /// Stop when the largest |gradient| entry (w.r.t. the unconstrained parameters) is below.
    pub grad_tol: f64,
}

impl Default for GpOptions {
    fn default() -> Self {
        GpOptions { max_iters: 100, grad_tol: 1e-6 }
    }
}

/// Fitted hyperparameters in the original units of z and of the returns.
#[derive(Clone, Debug, PartialEq)]
pub struct GpHyperparameters {
    /// ARD length scale per input dimension (original z units).
    pub length_scales: Vec<f64>,
    /// Signal variance (return units squared).
    pub signal_variance: f64,
    /// Noise variance (return units squared).
    pub noise_variance: f64,
    /// Log marginal likelihood of the standardized targets at the optimum.
    pub log_marginal_likelihood: f64,
}

#[derive(Clone, Debug)]
struct Fitted {
    dim: usize,
    n: usize,
    x: Vec<f64>, // standardized, n x dim
    x_mean: Vec<f64>,
    x_scale: Vec<f64>,
    y_mean: f64,
    y_scale: f64,
    constant: bool,
    inv_ls2: Vec<f64>,
    sf2: f64,
    l: Vec<f64>, // Cholesky factor, n x n row-major lower
    alpha: Vec<f64>,
    hyp: Option<GpHyperparameters>,
}

/// The GP surrogate. Re-fitted from scratch by every `fit`.
#[derive(Clone, Debug, Default)]
pub struct GpSurrogate {
    /// The hyperparameter optimizer's settings.
    pub options: GpOptions,
    fitted: Option<Fitted>,
}

impl GpSurrogate {
    /// A GP with the default optimizer settings.
    pub fn new() -> Self {
        Self::default()
    }

    /// The hyperparameters of the last fit (`None` before a fit, or for constant targets).
    pub fn hyperparameters(&self) -> Option<&GpHyperparameters> {
        self.fitted.as_ref().and_then(|f| f.hyp.as_ref())
    }
}

fn matern52(r: f64) -> f64 {
    (1.0 + SQRT5 * r + 5.0 / 3.0 * r * r) * (-SQRT5 * r).exp()
}

/// In-place Cholesky of the row-major lower triangle of `a` (n x n); the upper triangle
/// is zeroed. False if not positive definite. (Also used by tfms3-pfn's prior.)
pub fn cholesky(a: &mut [f64], n: usize) -> bool {
    for j in 0..n {
        let mut d = a[j * n + j];
        for k in 0..j {
            d -= a[j * n + k] * a[j * n + k];
        }
        if !(d > 0.0) || !d.is_finite() {
            return false;
        }
        let d = d.sqrt();
        a[j * n + j] = d;
        for i in j + 1..n {
            let mut s = a[i * n + j];
            for k in 0..j {
                s -= a[i * n + k] * a[j * n + k];
            }
            a[i * n + j] = s / d;
        }
        for k in j + 1..n {
            a[j * n + k] = 0.0;
        }
    }
    true
}

/// Solve L x = b in place (L lower, row-major).
fn solve_lower(l: &[f64], n: usize, b: &mut [f64]) {
    for i in 0..n {
        let mut s = b[i];
        for k in 0..i {
            s -= l[i * n + k] * b[k];
        }
        b[i] = s / l[i * n + i];
    }
}

/// Solve L^T x = b in place.
fn solve_upper_t(l: &[f64], n: usize, b: &mut [f64]) {
    for i in (0..n).rev() {
        let mut s = b[i];
        for k in i + 1..n {
            s -= l[k * n + i] * b[k];
        }
        b[i] = s / l[i * n + i];
    }
}

/// Everything needed to evaluate the LML of standardized data for one hyperparameter vector.
struct Problem<'a> {
    y: &'a [f64],
    n: usize,
    dim: usize,
    /// (x_a - x_b)^2 per dimension for every pair a > b (pair index a(a-1)/2 + b).
    sq: Vec<f64>,
}

impl<'a> Problem<'a> {
    fn new(x: &[f64], y: &'a [f64], n: usize, dim: usize) -> Self {
        let mut sq = Vec::with_capacity(n * n.saturating_sub(1) / 2 * dim);
        for a in 0..n {
            for b in 0..a {
                for d in 0..dim {
                    let t = x[a * dim + d] - x[b * dim + d];
                    sq.push(t * t);
                }
            }
        }
        Problem { y, n, dim, sq }
    }
}

struct Factor {
    l: Vec<f64>,
    alpha: Vec<f64>,
    lml: f64,
    /// Scaled distance r of every pair a > b.
    r: Vec<f64>,
}

impl Problem<'_> {
    /// Squared scaled distances and kernel matrix pieces for log-parameters `p`.
    fn factor(&self, p: &[f64]) -> Option<Factor> {
        let (n, dim) = (self.n, self.dim);
        let inv_ls2: Vec<f64> = p[..dim].iter().map(|&l| (-2.0 * l).exp()).collect();
        let sf2 = p[dim].exp();
        let sn2 = p[dim + 1].exp();
        let mut k = vec![0.0; n * n];
        let mut rs = Vec::with_capacity(n * n.saturating_sub(1) / 2);
        for a in 0..n {
            for b in 0..a {
                let p = rs.len();
                let r = self.sq[p * dim..(p + 1) * dim].iter().zip(&inv_ls2).map(|(q, w)| q * w).sum::<f64>().sqrt();
                rs.push(r);
                k[a * n + b] = sf2 * matern52(r);
            }
            k[a * n + a] = sf2 + sn2;
        }
        let mean_diag = sf2 + sn2;
        for jitter in [0.0, 1e-10, 1e-8, 1e-6] {
            let mut l = k.clone();
            for i in 0..n {
                l[i * n + i] += jitter * mean_diag;
            }
            if cholesky(&mut l, n) {
                let mut alpha = self.y.to_vec();
                solve_lower(&l, n, &mut alpha);
                let quad: f64 = alpha.iter().map(|v| v * v).sum();
                solve_upper_t(&l, n, &mut alpha);
                let logdet: f64 = (0..n).map(|i| l[i * n + i].ln()).sum::<f64>();
                let lml = -0.5 * quad - logdet - 0.5 * n as f64 * (2.0 * std::f64::consts::PI).ln();
                if lml.is_finite() {
                    return Some(Factor { l, alpha, lml, r: rs });
                }
            }
        }
        None
    }

    /// LML and its gradient w.r.t. the log-parameters `p`.
    fn lml_grad(&self, p: &[f64]) -> Option<(f64, Vec<f64>)> {
        let (n, dim) = (self.n, self.dim);
        let f = self.factor(p)?;
        let inv_ls2: Vec<f64> = p[..dim].iter().map(|&l| (-2.0 * l).exp()).collect();
        let sf2 = p[dim].exp();
        let sn2 = p[dim + 1].exp();
        // K^{-1} = L^{-T} L^{-1}: first M = L^{-1} (lower), then the lower triangle of M^T M.
        let l = &f.l;
        let mut m = vec![0.0; n * n];
        for c in 0..n {
            m[c * n + c] = 1.0 / l[c * n + c];
            for i in c + 1..n {
                let mut s = 0.0;
                for k in c..i {
                    s -= l[i * n + k] * m[k * n + c];
                }
                m[i * n + c] = s / l[i * n + i];
            }
        }
        let mut kinv = vec![0.0; n * n];
        for a in 0..n {
            for b in 0..=a {
                let mut s = 0.0;
                for k in a..n {
                    s += m[k * n + a] * m[k * n + b];
                }
                kinv[a * n + b] = s;
            }
        }
        // W = alpha alpha^T - K^{-1}; dLML/dp = 0.5 sum_ab W_ab dK_ab/dp.
        let mut g = vec![0.0; dim + 2];
        let mut g_sf2 = 0.0;
        let mut g_sn2 = 0.0;
        for a in 0..n {
            let waa = f.alpha[a] * f.alpha[a] - kinv[a * n + a];
            g_sf2 += 0.5 * waa * sf2;
            g_sn2 += 0.5 * waa * sn2;
            for b in 0..a {
                let p = a * (a - 1) / 2 + b;
                let w = f.alpha[a] * f.alpha[b] - kinv[a * n + b];
                let r = f.r[p];
                let ex = (-SQRT5 * r).exp();
                let kab = sf2 * (1.0 + SQRT5 * r + 5.0 / 3.0 * r * r) * ex;
                // Off-diagonal pairs appear twice: 0.5 * 2 = 1.
                g_sf2 += w * kab;
                let c = w * (5.0 / 3.0) * sf2 * (1.0 + SQRT5 * r) * ex;
                for ((gd, q), il) in g[..dim].iter_mut().zip(&self.sq[p * dim..(p + 1) * dim]).zip(&inv_ls2) {
                    *gd += c * q * il;
                }
            }
        }
        g[dim] = g_sf2;
        g[dim + 1] = g_sn2;
        Some((f.lml, g))
    }
}

fn bounds(dim: usize, i: usize) -> (f64, f64) {
    if i < dim {
        LN_LS
    } else if i == dim {
        LN_SF2
    } else {
        LN_SN2
    }
}

fn sigmoid(u: f64) -> f64 {
    1.0 / (1.0 + (-u).exp())
}

fn to_p(u: &[f64], dim: usize) -> Vec<f64> {
    u.iter().enumerate().map(|(i, &ui)| {
        let (lo, hi) = bounds(dim, i);
        lo + (hi - lo) * sigmoid(ui)
    }).collect()
}

fn to_u(p: &[f64], dim: usize) -> Vec<f64> {
    p.iter().enumerate().map(|(i, &pi)| {
        let (lo, hi) = bounds(dim, i);
        let t = ((pi - lo) / (hi - lo)).clamp(1e-9, 1.0 - 1e-9);
        (t / (1.0 - t)).ln()
    }).collect()
}

/// Negative LML and its gradient w.r.t. u (None where the kernel matrix fails).
fn objective(prob: &Problem, u: &[f64]) -> Option<(f64, Vec<f64>)> {
    let dim = prob.dim;
    let p = to_p(u, dim);
    let (lml, gp) = prob.lml_grad(&p)?;
    let g = u.iter().enumerate().map(|(i, &ui)| {
        let (lo, hi) = bounds(dim, i);
        let s = sigmoid(ui);
        -gp[i] * (hi - lo) * s * (1.0 - s)
    }).collect();
    Some((-lml, g))
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// L-BFGS minimization of `objective` from u0. Returns (u, f).
fn lbfgs(prob: &Problem, u0: Vec<f64>, opts: &GpOptions) -> Option<(Vec<f64>, f64)> {
    const MEM: usize = 8;
    let (mut f, mut g) = objective(prob, &u0)?;
    let mut u = u0;
    let mut hist: Vec<(Vec<f64>, Vec<f64>, f64)> = Vec::new(); // (s, y, 1/y.s)
    for _ in 0..opts.max_iters {
        if g.iter().fold(0.0f64, |m, v| m.max(v.abs())) < opts.grad_tol {
            break;
        }
        // Two-loop recursion: d = -H g.
        let mut q = g.clone();
        let mut alphas = Vec::with_capacity(hist.len());
        for (s, y, rho) in hist.iter().rev() {
            let a = rho * dot(s, &q);
            q.iter_mut().zip(y).for_each(|(qi, yi)| *qi -= a * yi);
            alphas.push(a);
        }
        let gamma = match hist.last() {
            Some((s, y, _)) => dot(s, y) / dot(y, y),
            None => 1.0 / g.iter().map(|v| v * v).sum::<f64>().sqrt().max(1e-12),
        };
        q.iter_mut().for_each(|v| *v *= gamma);
        for ((s, y, rho), a) in hist.iter().zip(alphas.iter().rev()) {
            let b = rho * dot(y, &q);
            q.iter_mut().zip(s).for_each(|(qi, si)| *qi += (a - b) * si);
        }
        let mut d: Vec<f64> = q.iter().map(|v| -v).collect();
        let mut slope = dot(&g, &d);
        if !(slope < 0.0) {
            // Not a descent direction: restart from steepest descent.
            hist.clear();
            let gn = g.iter().map(|v| v * v).sum::<f64>().sqrt().max(1e-12);
            d = g.iter().map(|v| -v / gn).collect();
            slope = dot(&g, &d);
        }
        // Armijo backtracking.
        let mut step = 1.0;
        let mut accepted = None;
        for _ in 0..30 {
            let un: Vec<f64> = u.iter().zip(&d).map(|(a, b)| a + step * b).collect();
            if let Some((fn_, gn)) = objective(prob, &un) {
                if fn_ <= f + 1e-4 * step * slope {
                    accepted = Some((un, fn_, gn));
                    break;
                }
            }
            step *= 0.5;
        }
        let Some((un, fn_, gn)) = accepted else { break };
        let s: Vec<f64> = un.iter().zip(&u).map(|(a, b)| a - b).collect();
        let y: Vec<f64> = gn.iter().zip(&g).map(|(a, b)| a - b).collect();
        let ys = dot(&y, &s);
        let df = f - fn_;
        u = un;
        g = gn;
        f = fn_;
        if ys > 1e-12 {
            if hist.len() == MEM {
                hist.remove(0);
            }
            hist.push((s, y, 1.0 / ys));
        }
        if df.abs() <= 1e-10 * f.abs().max(1.0) {
            break;
        }
    }
    Some((u, f))
}

impl Surrogate for GpSurrogate {
    fn name(&self) -> &'static str {
        "gp"
    }

    fn fit(&mut self, z: &[f64], y: &[f64], dim: usize) -> Result<()> {
        self.fitted = None;
        let n = y.len();
        if dim == 0 {
            return Err(Error::invalid("gp: input dimension must be >= 1"));
        }
        if n == 0 {
            return Err(Error::invalid("gp: no context points"));
        }
        if n.checked_mul(dim) != Some(z.len()) {
            return Err(Error::dim(format!("gp: z has {} values, expected {n} x {dim}", z.len())));
        }
        check_finite(z, "gp context z")?;
        check_finite(y, "gp context y")?;
        // Standardize inputs.
        let mut x_mean = vec![0.0; dim];
        let mut x_scale = vec![0.0; dim];
        for d in 0..dim {
            let m = (0..n).map(|i| z[i * dim + d]).sum::<f64>() / n as f64;
            let v = (0..n).map(|i| (z[i * dim + d] - m).powi(2)).sum::<f64>() / n as f64;
            x_mean[d] = m;
            x_scale[d] = if v.sqrt() > 0.0 && v.is_finite() { v.sqrt() } else { 1.0 };
        }
        let x: Vec<f64> = (0..n * dim).map(|k| (z[k] - x_mean[k % dim]) / x_scale[k % dim]).collect();
        // Standardize targets.
        let y_mean = y.iter().sum::<f64>() / n as f64;
        let y_var = y.iter().map(|v| (v - y_mean).powi(2)).sum::<f64>() / n as f64;
        let y_min = y.iter().cloned().fold(f64::INFINITY, f64::min);
        let y_max = y.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        let constant = y_max == y_min || !(y_var.sqrt() > 0.0);
        let mut fitted = Fitted {
            dim,
            n,
            x,
            x_mean,
            x_scale,
            y_mean,
            y_scale: if constant { 1.0 } else { y_var.sqrt() },
            constant,
            inv_ls2: vec![],
            sf2: 0.0,
            l: vec![],
            alpha: vec![],
            hyp: None,
        };
        if constant {
            fitted.y_mean = y[0];
            self.fitted = Some(fitted);
            return Ok(());
        }
        let ys: Vec<f64> = y.iter().map(|v| (v - y_mean) / fitted.y_scale).collect();
        let prob = Problem::new(&fitted.x, &ys, n, dim);
        // Starting points: length scales scaled with sqrt(dim) (typical distance between
        // standardized points), three noise levels.
        let sd = (dim as f64).sqrt();
        let starts = [(sd, 1.0, 0.1), (0.5 * sd, 1.0, 0.01), (2.0 * sd, 0.5, 0.5)];
        let mut best: Option<(Vec<f64>, f64)> = None;
        for (ls, sf2, sn2) in starts {
            let mut p0 = vec![f64::ln(ls); dim];
            p0.push(f64::ln(sf2));
            p0.push(f64::ln(sn2));
            if let Some((u, f)) = lbfgs(&prob, to_u(&p0, dim), &self.options) {
                if best.as_ref().is_none_or(|(_, bf)| f < *bf) {
                    best = Some((u, f));
                }
            }
        }
        let (u, _) = best.ok_or_else(|| Error::non_finite("gp: kernel matrix is not positive definite at any start"))?;
        let p = to_p(&u, dim);
        let fac = prob.factor(&p).ok_or_else(|| Error::non_finite("gp: final Cholesky failed"))?;
        fitted.inv_ls2 = p[..dim].iter().map(|&l| (-2.0 * l).exp()).collect();
        fitted.sf2 = p[dim].exp();
        let ysc2 = fitted.y_scale * fitted.y_scale;
        fitted.hyp = Some(GpHyperparameters {
            length_scales: p[..dim].iter().zip(&fitted.x_scale).map(|(&l, s)| l.exp() * s).collect(),
            signal_variance: fitted.sf2 * ysc2,
            noise_variance: p[dim + 1].exp() * ysc2,
            log_marginal_likelihood: fac.lml,
        });
        fitted.l = fac.l;
        fitted.alpha = fac.alpha;
        self.fitted = Some(fitted);
        Ok(())
    }

    fn predict(&mut self, z: &[f64]) -> Result<Prediction> {
        let f = self.fitted.as_ref().ok_or_else(|| Error::state("gp: predict called before a successful fit"))?;
        let dim = f.dim;
        if !z.len().is_multiple_of(dim) {
            return Err(Error::dim(format!("gp: candidates have {} values, not a multiple of dim {dim}", z.len())));
        }
        check_finite(z, "gp candidates z")?;
        let m = z.len() / dim;
        if f.constant {
            return Ok(Prediction { mean: vec![f.y_mean; m], std: Some(vec![0.0; m]) });
        }
        let n = f.n;
        let mut mean = Vec::with_capacity(m);
        let mut std = Vec::with_capacity(m);
        let mut ks = vec![0.0; n];
        let mut xs = vec![0.0; dim];
        for c in 0..m {
            for d in 0..dim {
                xs[d] = (z[c * dim + d] - f.x_mean[d]) / f.x_scale[d];
            }
            for (i, k) in ks.iter_mut().enumerate() {
                let xi = &f.x[i * dim..(i + 1) * dim];
                let r2: f64 = xi.iter().zip(&xs).zip(&f.inv_ls2).map(|((a, b), w)| (a - b) * (a - b) * w).sum();
                *k = f.sf2 * matern52(r2.sqrt());
            }
            let mu = dot(&ks, &f.alpha);
            solve_lower(&f.l, n, &mut ks);
            let var = (f.sf2 - ks.iter().map(|v| v * v).sum::<f64>()).max(0.0);
            mean.push(f.y_mean + f.y_scale * mu);
            std.push(f.y_scale * var.sqrt());
        }
        Ok(Prediction { mean, std: Some(std) })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    fn rand_points(n: usize, dim: usize, lo: f64, hi: f64, rng: &mut Rng) -> Vec<f64> {
        (0..n * dim).map(|_| rng.uniform_range(lo, hi)).collect()
    }

    fn fsmooth(x: &[f64]) -> f64 {
        (3.0 * x[0]).sin() + 0.5 * x[1] * x[1]
    }

    #[test]
    fn analytic_gradient_matches_finite_differences() {
        let mut rng = Rng::new(1);
        let (n, dim) = (12, 3);
        let x = rand_points(n, dim, -1.0, 1.0, &mut rng);
        let y: Vec<f64> = (0..n).map(|i| rng.normal() + x[i * dim]).collect();
        let prob = Problem::new(&x, &y, n, dim);
        let p = vec![0.3, -0.2, 0.5, 0.1, -2.0];
        let (_, g) = prob.lml_grad(&p).unwrap();
        for i in 0..p.len() {
            let h = 1e-6;
            let mut pp = p.clone();
            pp[i] += h;
            let fp = prob.factor(&pp).unwrap().lml;
            pp[i] -= 2.0 * h;
            let fm = prob.factor(&pp).unwrap().lml;
            let fd = (fp - fm) / (2.0 * h);
            assert!((fd - g[i]).abs() < 1e-5 * (1.0 + fd.abs()), "param {i}: fd {fd} vs analytic {}", g[i]);
        }
    }

    #[test]
    fn recovers_a_smooth_function() {
        let mut rng = Rng::new(2);
        let (n, dim) = (40, 2);
        let x = rand_points(n, dim, -1.0, 1.0, &mut rng);
        let y: Vec<f64> = x.chunks(dim).map(fsmooth).collect();
        let mut gp = GpSurrogate::new();
        gp.fit(&x, &y, dim).unwrap();
        let xt = rand_points(200, dim, -0.9, 0.9, &mut rng);
        let yt: Vec<f64> = xt.chunks(dim).map(fsmooth).collect();
        let p = gp.predict(&xt).unwrap();
        let rmse = (p.mean.iter().zip(&yt).map(|(a, b)| (a - b).powi(2)).sum::<f64>() / 200.0).sqrt();
        let m = yt.iter().sum::<f64>() / 200.0;
        let sd = (yt.iter().map(|v| (v - m).powi(2)).sum::<f64>() / 200.0).sqrt();
        assert!(rmse < 0.1 * sd, "rmse {rmse} vs std {sd}");
        let h = gp.hyperparameters().unwrap();
        assert!(h.noise_variance < 1e-3 * h.signal_variance, "{h:?}");
    }

    #[test]
    fn mean_interpolates_noise_free_data_and_std_grows_away() {
        let mut rng = Rng::new(3);
        let (n, dim) = (20, 2);
        let x = rand_points(n, dim, 0.0, 1.0, &mut rng);
        let y: Vec<f64> = x.chunks(dim).map(fsmooth).collect();
        let mut gp = GpSurrogate::new();
        gp.fit(&x, &y, dim).unwrap();
        let p = gp.predict(&x).unwrap();
        let range = y.iter().cloned().fold(f64::MIN, f64::max) - y.iter().cloned().fold(f64::MAX, f64::min);
        for (a, b) in p.mean.iter().zip(&y) {
            assert!((a - b).abs() < 1e-2 * range, "{a} vs {b}");
        }
        let s_train = p.std.unwrap();
        let max_train = s_train.iter().cloned().fold(0.0, f64::max);
        // Walk away from the data along a ray: std increases and exceeds the training std.
        let ray: Vec<f64> = (0..8).flat_map(|k| { let t = 1.0 + 0.5 * k as f64; [t, t] }).collect();
        let s_ray = gp.predict(&ray).unwrap().std.unwrap();
        for w in s_ray.windows(2) {
            assert!(w[1] >= w[0] - 1e-9, "{s_ray:?}");
        }
        assert!(s_ray[7] > 10.0 * max_train, "{} vs {max_train}", s_ray[7]);
        // Far away the std tends to the prior std sqrt(signal variance).
        let sf = gp.hyperparameters().unwrap().signal_variance.sqrt();
        let far = gp.predict(&[1e3, 1e3]).unwrap();
        assert!((far.std.unwrap()[0] - sf).abs() < 1e-6 * sf);
    }

    #[test]
    fn affine_target_transform_is_equivariant() {
        let mut rng = Rng::new(4);
        let (n, dim) = (15, 3);
        let x = rand_points(n, dim, -0.01, 0.01, &mut rng); // the search's scale of z
        let y: Vec<f64> = x.chunks(dim).map(|v| v[0] * 100.0 - (v[1] * 100.0).powi(2) + 0.1 * rng.normal()).collect();
        let y2: Vec<f64> = y.iter().map(|v| 5000.0 + 300.0 * v).collect();
        let xt = rand_points(30, dim, -0.01, 0.01, &mut rng);
        let mut a = GpSurrogate::new();
        let mut b = GpSurrogate::new();
        a.fit(&x, &y, dim).unwrap();
        b.fit(&x, &y2, dim).unwrap();
        let pa = a.predict(&xt).unwrap();
        let pb = b.predict(&xt).unwrap();
        for i in 0..30 {
            assert!((pb.mean[i] - (5000.0 + 300.0 * pa.mean[i])).abs() < 1e-5 * 300.0, "{i}");
            assert!((pb.std.as_ref().unwrap()[i] - 300.0 * pa.std.as_ref().unwrap()[i]).abs() < 1e-5 * 300.0);
        }
    }

    #[test]
    fn duplicates_and_constant_targets() {
        // Duplicate inputs with different targets: the noise absorbs them.
        let x = vec![0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0, 0.5, 0.2];
        let y = vec![1.0, 1.2, 3.0, 3.2, 2.0];
        let mut gp = GpSurrogate::new();
        gp.fit(&x, &y, 2).unwrap();
        let p = gp.predict(&[0.0, 0.0, 1.0, 1.0]).unwrap();
        assert!(p.mean.iter().all(|v| v.is_finite()));
        assert!((p.mean[0] - 1.1).abs() < 0.15, "{:?}", p.mean);
        assert!((p.mean[1] - 3.1).abs() < 0.15, "{:?}", p.mean);
        // Exact duplicates, same targets.
        let x = vec![0.3; 8];
        gp.fit(&x, &[1.0, 1.0, 2.0, 2.0], 2).unwrap();
        assert!(gp.predict(&[0.3, 0.3]).unwrap().mean[0].is_finite());
        // Constant targets.
        gp.fit(&[0.0, 1.0, 2.0], &[7.5, 7.5, 7.5], 1).unwrap();
        let p = gp.predict(&[0.5, 10.0]).unwrap();
        assert_eq!(p.mean, vec![7.5, 7.5]);
        assert_eq!(p.std.unwrap(), vec![0.0, 0.0]);
        assert!(gp.hyperparameters().is_none());
        // A single point.
        gp.fit(&[0.1, 0.2], &[3.0], 2).unwrap();
        assert_eq!(gp.predict(&[5.0, 5.0]).unwrap().mean, vec![3.0]);
    }

    #[test]
    fn bad_input_is_an_error() {
        let mut gp = GpSurrogate::new();
        assert_eq!(gp.predict(&[0.0]).unwrap_err().kind, crate::error::ErrorKind::InvalidState);
        assert!(gp.fit(&[], &[], 2).is_err());
        assert!(gp.fit(&[0.0, 1.0, 2.0], &[1.0, 2.0], 2).is_err());
        assert!(gp.fit(&[0.0, 1.0], &[1.0, 2.0], 0).is_err());
        assert!(gp.fit(&[0.0, f64::NAN], &[1.0, 2.0], 1).is_err());
        assert!(gp.fit(&[0.0, 1.0], &[1.0, f64::INFINITY], 1).is_err());
        gp.fit(&[0.0, 1.0, 2.0, 3.0], &[1.0, 2.0], 2).unwrap();
        assert!(gp.predict(&[0.0, 1.0, 2.0]).is_err());
        assert!(gp.predict(&[0.0, f64::NAN]).is_err());
        assert_eq!(gp.predict(&[]).unwrap().mean.len(), 0);
        // A failed fit leaves no stale model behind.
        assert!(gp.fit(&[0.0], &[f64::NAN], 1).is_err());
        assert!(gp.predict(&[0.0]).is_err());
        assert_eq!(gp.name(), "gp");
    }

    #[test]
    fn fit_is_deterministic() {
        let mut rng = Rng::new(5);
        let x = rand_points(16, 15, -0.01, 0.01, &mut rng);
        let y: Vec<f64> = (0..16).map(|_| rng.normal()).collect();
        let xt = rand_points(10, 15, -0.01, 0.01, &mut rng);
        let mut a = GpSurrogate::new();
        a.fit(&x, &y, 15).unwrap();
        let pa = a.predict(&xt).unwrap();
        let mut b = GpSurrogate::new();
        b.fit(&x, &y, 15).unwrap();
        let pb = b.predict(&xt).unwrap();
        assert_eq!(pa.mean, pb.mean);
        assert_eq!(pa.std, pb.std);
    }
}
