//! A prior over search rounds: synthetic regression tasks `(z, J)` shaped like the ones a
//! TFM-S3 round hands its surrogate.
//!
//! Inputs are drawn the way a round draws them (`tfms3::search::sampler`): the context is
//! z = 0 and GaussianSample(0, K - 1), the queries GaussianSample around the best context
//! point, all projected onto the trust ball. Units: the trust radius is 1 (the regressor
//! standardizes its inputs, so only shapes matter).
//!
//! The latent return f(z) is a random sum of
//! * a GP draw with a random kernel (RBF, Matérn-3/2 or Matérn-5/2) and ARD lengthscales,
//! * a linear trend,
//! * a quadratic (a random low-rank form: a ridge, a bowl or a saddle),
//!
//! and the observed return is `a + b (f + noise)`: a random affine scaling, with noise that is
//! homo- or heteroscedastic, Gaussian or heavy-tailed (Student-t), plus, in some tasks, rare
//! catastrophic outliers: a few rollouts that fall far below the others, as one episode of a
//! chaotic closed loop can return 400 where its neighbours return 3000.
//!
//! Every choice is drawn per task from `PriorConfig`'s ranges; `Task::f` keeps the noise-free
//! latent so that evaluations can score against it.

use tfms3::rng::Rng;
use tfms3::search::gp::cholesky;
use tfms3::search::sampler::{initial_context, GaussianSampler};

/// The prior's ranges. Defaults: the paper's round (K = 16 context points of 15 dims, N =
/// 256 candidates, sigma / r_local = 0.5) widened to the sizes the shipped model supports.
#[derive(Clone, Debug, PartialEq)]
pub struct PriorConfig {
    /// Input dimensions r, drawn uniformly in `[dims.0, dims.1]`.
    pub dims: (usize, usize),
    /// Context rows, drawn uniformly in `[context.0, context.1]`.
    pub context: (usize, usize),
    /// Query rows.
    pub queries: usize,
    /// Sampler std in units of the trust radius (the paper: 0.005 / 0.01).
    pub sigma: f64,
    /// GP lengthscales, log-uniform in this range (units of the trust radius).
    pub lengthscale: (f64, f64),
    /// Probability that a component is present: GP, linear trend, quadratic.
    pub p_gp: f64,
    /// Probability of the linear trend.
    pub p_linear: f64,
    /// Probability of the quadratic.
    pub p_quadratic: f64,
    /// Noise std relative to the latent's std, log-uniform in this range.
    pub noise: (f64, f64),
    /// Probability of heteroscedastic noise (std varies along a random direction).
    pub p_hetero: f64,
    /// Probability of Student-t noise (degrees of freedom uniform in 2..=6).
    pub p_heavy: f64,
    /// Probability that a task has catastrophic outliers.
    pub p_outliers: f64,
    /// Fraction of a task's rows that are outliers, uniform in this range.
    pub outlier_fraction: (f64, f64),
    /// How far outliers fall, in units of the clean returns' std, uniform in this range.
    pub outlier_drop: (f64, f64),
}

impl Default for PriorConfig {
    fn default() -> Self {
        PriorConfig {
            dims: (1, 32),
            context: (8, 64),
            queries: 256,
            sigma: 0.5,
            lengthscale: (0.3, 10.0),
            p_gp: 0.8,
            p_linear: 0.6,
            p_quadratic: 0.4,
            // Calibrated against real pools (docs/pfn-prior-calibration.md): a single episode of
            // HalfCheetah at 100k steps follows its 4-episode mean with Spearman 0.08 and has a
            // few returns 9 standard deviations below the rest, so the prior reaches far noisier
            // landscapes (noise up to 5x the latent's std) and deeper, more frequent drops
            // than a smooth-regression prior would.
            noise: (0.05, 5.0),
            p_hetero: 0.3,
            p_heavy: 0.4,
            p_outliers: 0.5,
            outlier_fraction: (0.01, 0.08),
            outlier_drop: (3.0, 12.0),
        }
    }
}

/// One synthetic round.
#[derive(Clone, Debug, PartialEq)]
pub struct Task {
    /// Input dimension r.
    pub dim: usize,
    /// Context rows (the round's initial rollouts).
    pub n_context: usize,
    /// Query rows (candidates to rank).
    pub n_query: usize,
    /// `(n_context + n_query) x dim`, row-major: the context rows first.
    pub z: Vec<f64>,
    /// Observed returns of every row (what a rollout would give).
    pub y: Vec<f64>,
    /// The noise-free latent return of every row, on the same affine scale as `y`.
    pub f: Vec<f64>,
    /// Which rows are outliers.
    pub outlier: Vec<bool>,
}

fn log_uniform(rng: &mut Rng, lo: f64, hi: f64) -> f64 {
    (lo.ln() + rng.uniform() * (hi.ln() - lo.ln())).exp()
}

fn uniform_usize(rng: &mut Rng, lo: usize, hi: usize) -> usize {
    lo + rng.below((hi - lo + 1) as u64) as usize
}

fn std_of(v: &[f64]) -> f64 {
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n;
    (v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / n).sqrt()
}

/// A Student-t draw with `nu` degrees of freedom, scaled to unit variance.
fn student_t(rng: &mut Rng, nu: f64) -> f64 {
    // chi^2_nu as a sum of nu squared normals (nu is a small integer here).
    let chi2: f64 = (0..nu as usize).map(|_| rng.normal().powi(2)).sum();
    let t = rng.normal() / (chi2 / nu).sqrt();
    t * ((nu - 2.0) / nu).sqrt().max(0.3)
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Kernel {
    Rbf,
    Matern32,
    Matern52,
}

impl Kernel {
    fn eval(self, r: f64) -> f64 {
        match self {
            Kernel::Rbf => (-0.5 * r * r).exp(),
            Kernel::Matern32 => {
                let s = 3f64.sqrt() * r;
                (1.0 + s) * (-s).exp()
            }
            Kernel::Matern52 => {
                let s = 5f64.sqrt() * r;
                (1.0 + s + s * s / 3.0) * (-s).exp()
            }
        }
    }
}

/// A zero-mean GP at the rows of `z` (`n x d`) from standard normals `u`: `L u` with
/// `L L^T = K + jitter I`. Row i of L depends only on rows 0..=i, so the values at a leading
/// block of rows are the same whatever rows follow (for the same jitter, which is 1e-6 but
/// for near-singular kernels): drawing the context first and the queries later is a draw
/// of the GP conditioned on the context.
fn gp_values(z: &[f64], n: usize, d: usize, kernel: Kernel, ls: &[f64], u: &[f64]) -> Vec<f64> {
    let mut k = vec![0.0; n * n];
    for i in 0..n {
        for j in 0..=i {
            let r2: f64 = (0..d).map(|c| ((z[i * d + c] - z[j * d + c]) / ls[c]).powi(2)).sum();
            let v = kernel.eval(r2.sqrt());
            k[i * n + j] = v;
            k[j * n + i] = v;
        }
    }
    // The jitter keeps K positive definite for these kernels; near-duplicate rows under long
    // lengthscales may need more.
    let mut jitter = 1e-6;
    loop {
        let mut l = k.clone();
        for i in 0..n {
            l[i * n + i] += jitter;
        }
        if cholesky(&mut l, n) {
            k = l;
            break;
        }
        jitter *= 10.0;
    }
    (0..n).map(|i| (0..=i).map(|p| k[i * n + p] * u[p]).sum()).collect()
}

/// Draw one task.
pub fn sample_task(cfg: &PriorConfig, rng: &mut Rng) -> Task {
    let d = uniform_usize(rng, cfg.dims.0, cfg.dims.1);
    let n_context = uniform_usize(rng, cfg.context.0, cfg.context.1);
    let n_query = cfg.queries;
    let n = n_context + n_query;

    // Inputs, as a round draws them (trust radius 1).
    let sampler = GaussianSampler::new(cfg.sigma, 1.0).expect("sigma > 0");
    let mut z = initial_context(&sampler, d, n_context, rng).expect("valid sizes");

    // The latent landscape, defined on all of R^d; the queries are drawn around the best
    // context point, so they need f at the context first.
    let kernel = [Kernel::Rbf, Kernel::Matern32, Kernel::Matern52][rng.below(3) as usize];
    let ls: Vec<f64> = (0..d).map(|_| log_uniform(rng, cfg.lengthscale.0, cfg.lengthscale.1)).collect();
    let (use_gp, use_lin, mut use_quad) = (rng.uniform() < cfg.p_gp, rng.uniform() < cfg.p_linear, rng.uniform() < cfg.p_quadratic);
    if !(use_gp || use_lin || use_quad) {
        use_quad = true;
    }
    let w_gp = if use_gp { log_uniform(rng, 0.3, 3.0) } else { 0.0 };
    let lin: Vec<f64> = (0..d).map(|_| if use_lin { rng.normal() / (d as f64).sqrt() } else { 0.0 }).collect();
    let w_lin = if use_lin { log_uniform(rng, 0.1, 3.0) } else { 0.0 };
    // Quadratic form sum_k s_k (u_k . z)^2 with 1-3 random directions and signs.
    let n_dirs = 1 + rng.below(3) as usize;
    let dirs: Vec<(f64, Vec<f64>)> = (0..n_dirs)
        .map(|_| {
            let s = if rng.uniform() < 0.7 { -1.0 } else { 1.0 };
            (s * log_uniform(rng, 0.1, 2.0), (0..d).map(|_| rng.normal() / (d as f64).sqrt()).collect())
        })
        .collect();
    let shift: Vec<f64> = (0..d).map(|_| rng.normal() * 0.5).collect();
    let parametric = |row: &[f64]| -> f64 {
        let mut v = w_lin * row.iter().zip(&lin).map(|(a, b)| a * b).sum::<f64>();
        if use_quad {
            for (s, u) in &dirs {
                let p: f64 = row.iter().zip(u).zip(&shift).map(|((a, b), c)| (a - c) * b).sum();
                v += s * p * p;
            }
        }
        v
    };

    // The GP at the context, then the queries around the best context point (as a round
    // centers its candidates), then the GP at the queries given the context.
    let mut u: Vec<f64> = (0..n_context).map(|_| rng.normal()).collect();
    let gp_ctx = if use_gp { gp_values(&z, n_context, d, kernel, &ls, &u) } else { vec![0.0; n_context] };
    let f_ctx: Vec<f64> = z.chunks_exact(d).zip(&gp_ctx).map(|(row, g)| parametric(row) + w_gp * g).collect();
    let best = f_ctx.iter().enumerate().fold(0, |b, (i, &v)| if v > f_ctx[b] { i } else { b });
    let center = z[best * d..(best + 1) * d].to_vec();
    let queries = sampler.sample(&center, n_query, rng).expect("valid sizes");
    z.extend_from_slice(&queries);
    u.extend((0..n_query).map(|_| rng.normal()));
    let gp = if use_gp { gp_values(&z, n, d, kernel, &ls, &u) } else { vec![0.0; n] };
    let mut f: Vec<f64> = z.chunks_exact(d).zip(&gp).map(|(row, g)| parametric(row) + w_gp * g).collect();
    let sf = std_of(&f).max(1e-9);

    // Noise.
    let rel = log_uniform(rng, cfg.noise.0, cfg.noise.1);
    let hetero_dir: Option<Vec<f64>> =
        (rng.uniform() < cfg.p_hetero).then(|| (0..d).map(|_| rng.normal() / (d as f64).sqrt()).collect());
    let nu = (rng.uniform() < cfg.p_heavy).then(|| 2.0 + rng.below(5) as f64);
    let mut y: Vec<f64> = Vec::with_capacity(n);
    for (i, row) in z.chunks_exact(d).enumerate() {
        let mut s = rel * sf;
        if let Some(u) = &hetero_dir {
            let p: f64 = row.iter().zip(u).map(|(a, b)| a * b).sum();
            s *= p.clamp(-3.0, 3.0).exp();
        }
        let e = match nu {
            Some(nu) => student_t(rng, nu),
            None => rng.normal(),
        };
        y.push(f[i] + s * e);
    }

    // Catastrophic outliers: a few rows fall far below the rest.
    let mut outlier = vec![false; n];
    if rng.uniform() < cfg.p_outliers {
        let frac = cfg.outlier_fraction.0 + rng.uniform() * (cfg.outlier_fraction.1 - cfg.outlier_fraction.0);
        let sy = std_of(&y).max(1e-9);
        for i in 0..n {
            if rng.uniform() < frac {
                outlier[i] = true;
                y[i] -= sy * (cfg.outlier_drop.0 + rng.uniform() * (cfg.outlier_drop.1 - cfg.outlier_drop.0));
            }
        }
    }

    // Random affine scaling of returns (returns of real tasks live anywhere: -300 .. 12000).
    let b = log_uniform(rng, 1e-2, 1e3);
    let a = rng.normal() * 10.0 * b;
    for v in y.iter_mut().chain(f.iter_mut()) {
        *v = a + b * *v;
    }
    Task { dim: d, n_context, n_query, z, y, f, outlier }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shapes_ranges_and_determinism() {
        let cfg = PriorConfig::default();
        let mut rng = Rng::new(1);
        let mut dims = std::collections::BTreeSet::new();
        let mut with_outliers = 0;
        for _ in 0..200 {
            let t = sample_task(&cfg, &mut rng);
            assert!((1..=32).contains(&t.dim) && (8..=64).contains(&t.n_context) && t.n_query == 256);
            let n = t.n_context + t.n_query;
            assert_eq!((t.z.len(), t.y.len(), t.f.len(), t.outlier.len()), (n * t.dim, n, n, n));
            assert!(t.z.iter().chain(&t.y).chain(&t.f).all(|v| v.is_finite()));
            // The first context point is the center z = 0; every point lies in its ball.
            assert!(t.z[..t.dim].iter().all(|&v| v == 0.0));
            dims.insert(t.dim);
            with_outliers += t.outlier.iter().any(|&o| o) as usize;
        }
        assert!(dims.len() > 20, "dimensions are spread over the range");
        assert!((60..=140).contains(&with_outliers), "about half of the tasks have outliers: {with_outliers}/200");
        let a = sample_task(&cfg, &mut Rng::new(7));
        let b = sample_task(&cfg, &mut Rng::new(7));
        assert_eq!(a, b);
    }

    #[test]
    fn outliers_fall_below_and_latents_explain_the_clean_rows() {
        let cfg = PriorConfig { p_outliers: 1.0, noise: (0.01, 0.011), p_heavy: 0.0, p_hetero: 0.0, ..Default::default() };
        let mut rng = Rng::new(3);
        for _ in 0..20 {
            let t = sample_task(&cfg, &mut rng);
            let clean: Vec<usize> = (0..t.y.len()).filter(|&i| !t.outlier[i]).collect();
            let resid: Vec<f64> = clean.iter().map(|&i| t.y[i] - t.f[i]).collect();
            let sf = std_of(&clean.iter().map(|&i| t.f[i]).collect::<Vec<_>>());
            assert!(std_of(&resid) < 0.05 * sf + 1e-9, "1% noise: residual {} vs latent {sf}", std_of(&resid));
            for i in (0..t.y.len()).filter(|&i| t.outlier[i]) {
                assert!(t.y[i] < t.f[i], "outliers fall below their latent");
            }
        }
    }

    #[test]
    fn queries_surround_the_best_context_point() {
        let cfg = PriorConfig { dims: (5, 5), ..Default::default() };
        let t = sample_task(&cfg, &mut Rng::new(11));
        let d = t.dim;
        let q = &t.z[t.n_context * d..];
        // Every query lies within the trust radius of one common context point.
        let close_to = |c: usize| q.chunks_exact(d).all(|row| {
            row.iter().zip(&t.z[c * d..(c + 1) * d]).map(|(a, b)| (a - b).powi(2)).sum::<f64>().sqrt() <= 1.0 + 1e-9
        });
        assert!((0..t.n_context).any(close_to));
    }
}
