//! Evaluation of screening surrogates on held-out tasks: how well a model fitted on a
//! context ranks the candidates it is asked about.
//!
//! Per task (a context of (z, y) rows and a test set of candidates with their true returns):
//! * **Spearman**: rank correlation of the predicted means with the true returns;
//! * **top-1 percentile**: where the true return of the argmax prediction (the pick a round
//!   rolls out) falls among the test returns, 0 = the worst, 100 = the best (a random pick
//!   averages 50);
//! * **NLL**: mean negative log density of the true returns, in units of the context's
//!   return std (so tasks of any scale average), for models with a predictive distribution.
//!
//! Methods: the PFN (any TabPFN v2 checkpoint through the regressor), tfms3's GP, a ridge
//! regression (leave-one-out choice of the penalty), a random pick.

use crate::prior::{sample_task, PriorConfig};
use std::sync::Arc;
use tabpfn_v2::{RegressorConfig, TabPfnModel, TabPfnRegressor};
use tfms3::rng::Rng;
use tfms3::search::GpSurrogate;
use tfms3::surrogate::Surrogate;

/// One evaluation task.
#[derive(Clone, Debug)]
pub struct EvalTask {
    /// Input dimension.
    pub dim: usize,
    /// Context rows (n x dim) and returns.
    pub x_ctx: Vec<f64>,
    /// The context's returns (n).
    pub y_ctx: Vec<f64>,
    /// Test rows (m x dim) and true returns.
    pub x_test: Vec<f64>,
    /// The test rows' true returns (m).
    pub y_test: Vec<f64>,
    /// Optional second target for the same test rows (e.g. the noise-free latent of a prior task).
    pub y_test_alt: Option<Vec<f64>>,
}

/// A method's predictions for one task: means and, where it has one, log densities of the
/// true test returns.
pub struct Predicted {
    /// Predicted mean return per test row.
    pub mean: Vec<f64>,
    /// Log density of each test row's true return, for methods with a predictive
    /// distribution.
    pub log_density: Option<Vec<f64>>,
}

/// A screening method under evaluation.
pub trait Method {
    /// The name in reports.
    fn name(&self) -> String;
    /// Fit on the task's context and predict its test rows.
    fn predict(&mut self, task: &EvalTask) -> Result<Predicted, String>;
}

/// A TabPFN v2 checkpoint (the shipped PFN, the official weights, a random full-size model).
pub struct PfnMethod {
    /// The name in reports.
    pub label: String,
    /// The loaded checkpoint.
    pub model: Arc<TabPfnModel>,
    /// The regressor's ensemble settings.
    pub cfg: RegressorConfig,
}

impl Method for PfnMethod {
    fn name(&self) -> String {
        self.label.clone()
    }
    fn predict(&mut self, t: &EvalTask) -> Result<Predicted, String> {
        let mut r = TabPfnRegressor::new(self.model.clone(), self.cfg.clone());
        r.fit(&t.x_ctx, &t.y_ctx, t.dim).map_err(|e| e.to_string())?;
        let mean = r.predict(&t.x_test).map_err(|e| e.to_string())?.mean;
        let log_density = r.predict_log_density(&t.x_test, &t.y_test).ok();
        Ok(Predicted { mean, log_density })
    }
}

/// tfms3's GP surrogate (ARD Matérn-5/2, marginal likelihood), Gaussian predictive density
/// with its noise variance included.
pub struct GpMethod(pub GpSurrogate);

fn gaussian_log_density(y: f64, m: f64, s: f64) -> f64 {
    let s = s.max(1e-12);
    -0.5 * ((y - m) / s).powi(2) - s.ln() - 0.5 * (2.0 * std::f64::consts::PI).ln()
}

impl Method for GpMethod {
    fn name(&self) -> String {
        "gp".into()
    }
    fn predict(&mut self, t: &EvalTask) -> Result<Predicted, String> {
        self.0.fit(&t.x_ctx, &t.y_ctx, t.dim).map_err(|e| e.message)?;
        let p = self.0.predict(&t.x_test).map_err(|e| e.message)?;
        let log_density = p.std.as_ref().map(|s| t.y_test.iter().zip(&p.mean).zip(s).map(|((&y, &m), &s)| gaussian_log_density(y, m, s)).collect());
        Ok(Predicted { mean: p.mean, log_density })
    }
}

/// Ridge regression on the context-standardized inputs with an intercept; the penalty is
/// chosen from a log grid by the closed-form leave-one-out error, the predictive density is
/// Gaussian with the leave-one-out residual std.
pub struct RidgeMethod;

/// Solve the symmetric positive-definite system `a x = b` (Cholesky), `a` n x n row-major.
fn spd_solve(a: &[f64], b: &[f64], n: usize) -> Option<Vec<f64>> {
    let mut l = a.to_vec();
    if !tfms3::search::gp::cholesky(&mut l, n) {
        return None;
    }
    let mut y = b.to_vec();
    for i in 0..n {
        for k in 0..i {
            y[i] -= l[i * n + k] * y[k];
        }
        y[i] /= l[i * n + i];
    }
    for i in (0..n).rev() {
        for k in i + 1..n {
            y[i] -= l[k * n + i] * y[k];
        }
        y[i] /= l[i * n + i];
    }
    Some(y)
}

impl Method for RidgeMethod {
    fn name(&self) -> String {
        "ridge".into()
    }
    fn predict(&mut self, t: &EvalTask) -> Result<Predicted, String> {
        let (d, n) = (t.dim, t.y_ctx.len());
        let col = |x: &[f64], j: usize| -> Vec<f64> { x.chunks_exact(d).map(|r| r[j]).collect() };
        let (mut mu, mut sd) = (vec![0.0; d], vec![1.0; d]);
        for j in 0..d {
            let c = col(&t.x_ctx, j);
            mu[j] = c.iter().sum::<f64>() / n as f64;
            let v = c.iter().map(|v| (v - mu[j]).powi(2)).sum::<f64>() / n as f64;
            sd[j] = if v > 0.0 { v.sqrt() } else { 1.0 };
        }
        let ym = t.y_ctx.iter().sum::<f64>() / n as f64;
        let std = |x: &[f64]| -> Vec<f64> { x.chunks_exact(d).flat_map(|r| r.iter().enumerate().map(|(j, v)| (v - mu[j]) / sd[j]).collect::<Vec<_>>()).collect() };
        let xs = std(&t.x_ctx);
        let yc: Vec<f64> = t.y_ctx.iter().map(|v| v - ym).collect();
        // Dual form (n x n): K = X X^T, alpha = (K + lambda I)^-1 y; LOO residual e_i = alpha_i / [(K + lambda I)^-1]_ii.
        let mut k = vec![0.0; n * n];
        for i in 0..n {
            for j in 0..n {
                k[i * n + j] = (0..d).map(|c| xs[i * d + c] * xs[j * d + c]).sum();
            }
        }
        let mut best: Option<(f64, Vec<f64>, f64)> = None;
        for e in -3..=4 {
            let lambda = 10f64.powi(e) * d as f64;
            let mut a = k.clone();
            for i in 0..n {
                a[i * n + i] += lambda + 1.0 / n as f64; // + 1/n: the intercept's residual centring
            }
            let Some(alpha) = spd_solve(&a, &yc, n) else { continue };
            let mut inv_diag = vec![0.0; n];
            for i in 0..n {
                let mut ei = vec![0.0; n];
                ei[i] = 1.0;
                inv_diag[i] = spd_solve(&a, &ei, n).map_or(f64::NAN, |c| c[i]);
            }
            let loo: f64 = alpha.iter().zip(&inv_diag).map(|(a, g)| (a / g).powi(2)).sum::<f64>() / n as f64;
            if loo.is_finite() && best.as_ref().is_none_or(|b| loo < b.0) {
                best = Some((loo, alpha, lambda));
            }
        }
        let (loo, alpha, _) = best.ok_or("ridge: no penalty gave a solvable system")?;
        let xt = std(&t.x_test);
        let mean: Vec<f64> = xt
            .chunks_exact(d)
            .map(|row| {
                ym + (0..n).map(|i| alpha[i] * (0..d).map(|c| row[c] * xs[i * d + c]).sum::<f64>()).sum::<f64>()
            })
            .collect();
        let s = loo.sqrt();
        let log_density = Some(t.y_test.iter().zip(&mean).map(|(&y, &m)| gaussian_log_density(y, m, s)).collect());
        Ok(Predicted { mean, log_density })
    }
}

/// A uniformly random score per candidate (its own RNG).
pub struct RandomMethod(pub Rng);

impl Method for RandomMethod {
    fn name(&self) -> String {
        "random".into()
    }
    fn predict(&mut self, t: &EvalTask) -> Result<Predicted, String> {
        Ok(Predicted { mean: t.y_test.iter().map(|_| self.0.uniform()).collect(), log_density: None })
    }
}

/// Spearman rank correlation (average ranks for ties).
pub fn spearman(a: &[f64], b: &[f64]) -> f64 {
    fn ranks(v: &[f64]) -> Vec<f64> {
        let mut idx: Vec<usize> = (0..v.len()).collect();
        idx.sort_by(|&i, &j| v[i].total_cmp(&v[j]));
        let mut r = vec![0.0; v.len()];
        let mut i = 0;
        while i < idx.len() {
            let mut j = i;
            while j + 1 < idx.len() && v[idx[j + 1]] == v[idx[i]] {
                j += 1;
            }
            for k in i..=j {
                r[idx[k]] = (i + j) as f64 / 2.0;
            }
            i = j + 1;
        }
        r
    }
    let (ra, rb) = (ranks(a), ranks(b));
    let n = a.len() as f64;
    let (ma, mb) = (ra.iter().sum::<f64>() / n, rb.iter().sum::<f64>() / n);
    let cov: f64 = ra.iter().zip(&rb).map(|(x, y)| (x - ma) * (y - mb)).sum();
    let va: f64 = ra.iter().map(|x| (x - ma).powi(2)).sum();
    let vb: f64 = rb.iter().map(|y| (y - mb).powi(2)).sum();
    if va == 0.0 || vb == 0.0 {
        0.0
    } else {
        cov / (va * vb).sqrt()
    }
}

/// Where the true return of the argmax of `pred` ranks among `y`, 0 (worst) .. 100 (best),
/// ties counted half.
pub fn top1_percentile(pred: &[f64], y: &[f64]) -> f64 {
    let pick = pred.iter().enumerate().fold(0, |b, (i, &v)| if v > pred[b] { i } else { b });
    let yp = y[pick];
    let below = y.iter().filter(|&&v| v < yp).count() as f64;
    let ties = y.iter().filter(|&&v| v == yp).count() as f64 - 1.0;
    100.0 * (below + 0.5 * ties) / (y.len() - 1).max(1) as f64
}

/// Per-task scores of one method.
#[derive(Clone, Debug, Default)]
pub struct Scores {
    /// Spearman correlation of the predicted means with the true test returns.
    pub spearman: f64,
    /// The same against the task's second target, if it has one.
    pub spearman_alt: Option<f64>,
    /// Percentile of the predicted best test row's true return ([`top1_percentile`]).
    pub top1: f64,
    /// The same against the second target.
    pub top1_alt: Option<f64>,
    /// NLL per test row in units of the context's return std.
    pub nll: Option<f64>,
    /// Wall-clock seconds of the method's fit and predict.
    pub seconds: f64,
}

/// Run `method` on `t` and score its predictions.
pub fn score(method: &mut dyn Method, t: &EvalTask) -> Result<Scores, String> {
    let t0 = std::time::Instant::now();
    let p = method.predict(t)?;
    let seconds = t0.elapsed().as_secs_f64();
    let n = t.y_ctx.len() as f64;
    let m = t.y_ctx.iter().sum::<f64>() / n;
    let s = (t.y_ctx.iter().map(|v| (v - m).powi(2)).sum::<f64>() / n).sqrt().max(1e-300);
    let nll = p.log_density.as_ref().map(|ld| -ld.iter().sum::<f64>() / ld.len() as f64 - s.ln());
    Ok(Scores {
        spearman: spearman(&p.mean, &t.y_test),
        spearman_alt: t.y_test_alt.as_ref().map(|a| spearman(&p.mean, a)),
        top1: top1_percentile(&p.mean, &t.y_test),
        top1_alt: t.y_test_alt.as_ref().map(|a| top1_percentile(&p.mean, a)),
        nll: nll.filter(|v| v.is_finite()),
        seconds,
    })
}

/// Held-out prior tasks: `n` tasks of `prior` from `seed` (pick a seed the trainer never used:
/// its batches come from `Rng::stream`, these from `Rng::new`), the latent as the second target.
pub fn prior_tasks(prior: &PriorConfig, n: usize, seed: u64) -> Vec<EvalTask> {
    let mut rng = Rng::new(seed);
    (0..n)
        .map(|_| {
            let t = sample_task(prior, &mut rng);
            let (d, c) = (t.dim, t.n_context);
            EvalTask {
                dim: d,
                x_ctx: t.z[..c * d].to_vec(),
                y_ctx: t.y[..c].to_vec(),
                x_test: t.z[c * d..].to_vec(),
                y_test: t.y[c..].to_vec(),
                y_test_alt: Some(t.f[c..].to_vec()),
            }
        })
        .collect()
}

/// Mean and standard error of the scores of many tasks.
pub fn mean_se(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    if v.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let m = v.iter().sum::<f64>() / n;
    let var = if v.len() > 1 { v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0) } else { 0.0 };
    (m, (var / n).sqrt())
}
