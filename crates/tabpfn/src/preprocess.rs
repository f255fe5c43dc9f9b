//! The per-ensemble-member preprocessing of the TabPFN v2 regressor (tabpfn 2.2.1,
//! `EnsembleConfig.to_pipeline`, spec section 3.2), written from the behaviour of the
//! official package (numpy / scipy / scikit-learn semantics), all in `f64`:
//!
//! 1. [`constant_feature_mask`] — drop columns constant over the train rows;
//! 2. the feature reshaping, one of
//!    * [`FeatureTransform::QuantileUniSvd`]: `[original ; QuantileTransformer(uniform) ;
//!      TruncatedSVD(safe-StandardScaler(with_mean=False)(those))]`,
//!    * [`FeatureTransform::SafePower`]: Yeo-Johnson (λ by scipy `fminbound`) then a safe
//!      StandardScaler;
//! 3. (categorical encoding: no-op, all features are numerical here);
//! 4. [`fingerprint_hash`] feature (sha256 of the row bytes, salted);
//! 5. column shuffle by `default_rng(seed).permutation`.
//!
//! and the target transforms (identity or the same Yeo-Johnson + scaler pipeline on the
//! z-scored target, with its inverse for the bucket borders).
//!
//! Floating-point order follows numpy: the official pipeline hands Fortran-ordered arrays
//! to its scikit-learn steps, so every column statistic (scaler mean / variance, imputer
//! mean, the PowerTransformer constant check) is numpy's pairwise sum of a contiguous
//! column; 1-d reductions (`np.var` in the Yeo-Johnson likelihood) are pairwise too.
//!
//! Bit-exactness against tabpfn 2.2.1 (tests/tabpfn_regressor.rs):
//! * where numpy evaluates log1p / expm1 / exp / log / power with libm (a CPU without
//!   AVX-512, or `NPY_DISABLE_CPU_FEATURES="X86_V4 AVX512_ICL AVX512_SPR"`), everything
//!   except the SVD columns is bit-identical: original and quantile columns, the
//!   Yeo-Johnson members (same λ to the bit), the transformed targets, and so the
//!   fingerprint of the Yeo-Johnson members;
//! * on an AVX-512 CPU numpy uses SIMD (SVML) kernels for those functions, which differ
//!   from libm in the last bit for ~5-10 % of inputs; near the flat optimum Brent's
//!   comparisons then flip and λ agrees to ~1e-7 only, the values to ~2e-8, and no
//!   fingerprint value of a Yeo-Johnson member is reproduced;
//! * the SVD features are not ARPACK's (`svds` with a random start vector, implicit
//!   restarts, OpenBLAS kernels: within ~3e-14 of the exact values, not reproducible bit
//!   for bit) but the exact values correctly rounded ([`TruncSvd`]: faer SVD refined in
//!   double-double). The fingerprint adds an integer salt < 2^16 before hashing, which
//!   absorbs most of ARPACK's noise: ~0.2 % of the quantile+SVD members' rows get a
//!   different fingerprint (4 of 2048 test rows on e2e_search, none on e2e_nan).
//!   The hash itself is bit-exact given identical inputs.

use crate::error::{Error, Result};
use crate::tabpfn::numpy_rng::NumpyGenerator;
use sha2::{Digest, Sha256};

/// A dense row-major `f64` matrix.
#[derive(Clone, Debug, PartialEq)]
pub struct Matrix {
    pub rows: usize,
    pub cols: usize,
    pub data: Vec<f64>,
}

impl Matrix {
    /// Wrap row-major data; errors if the length does not match.
    pub fn new(rows: usize, cols: usize, data: Vec<f64>) -> Result<Self> {
        if rows.checked_mul(cols) != Some(data.len()) {
            return Err(Error::dim(format!("matrix {rows}x{cols} needs {} values, got {}", rows * cols, data.len())));
        }
        Ok(Matrix { rows, cols, data })
    }
    fn zeros(rows: usize, cols: usize) -> Self {
        Matrix { rows, cols, data: vec![0.0; rows * cols] }
    }
    #[inline]
    pub fn at(&self, i: usize, j: usize) -> f64 {
        self.data[i * self.cols + j]
    }
    #[inline]
    fn set(&mut self, i: usize, j: usize, v: f64) {
        self.data[i * self.cols + j] = v;
    }
    /// One column as a vector.
    pub fn col(&self, j: usize) -> Vec<f64> {
        (0..self.rows).map(|i| self.at(i, j)).collect()
    }
    /// Row `i` as a slice.
    pub fn row(&self, i: usize) -> &[f64] {
        &self.data[i * self.cols..(i + 1) * self.cols]
    }
    /// The columns `idx` in that order.
    pub fn select_cols(&self, idx: &[usize]) -> Matrix {
        let mut out = Matrix::zeros(self.rows, idx.len());
        for i in 0..self.rows {
            for (k, &j) in idx.iter().enumerate() {
                out.set(i, k, self.at(i, j));
            }
        }
        out
    }
    /// `[self | other]` (same row count).
    pub fn hstack(&self, other: &Matrix) -> Matrix {
        debug_assert_eq!(self.rows, other.rows);
        let cols = self.cols + other.cols;
        let mut data = Vec::with_capacity(self.rows * cols);
        for i in 0..self.rows {
            data.extend_from_slice(self.row(i));
            data.extend_from_slice(other.row(i));
        }
        Matrix { rows: self.rows, cols, data }
    }
    /// Cast to `f32` (the model input precision).
    pub fn to_f32(&self) -> Vec<f32> {
        self.data.iter().map(|&v| v as f32).collect()
    }
}

// ---------------------------------------------------------------------------------
// numpy-style reductions

/// numpy's pairwise summation of a contiguous 1-d float64 array (`np.sum`, `np.mean`).
pub fn pairwise_sum(a: &[f64]) -> f64 {
    let n = a.len();
    if n < 8 {
        let mut r = 0.0;
        for &v in a {
            r += v;
        }
        r
    } else if n <= 128 {
        let mut r = [0.0f64; 8];
        r.copy_from_slice(&a[..8]);
        let mut i = 8;
        while i < n - (n % 8) {
            for j in 0..8 {
                r[j] += a[i + j];
            }
            i += 8;
        }
        let mut res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
        while i < n {
            res += a[i];
            i += 1;
        }
        res
    } else {
        let mut n2 = n / 2;
        n2 -= n2 % 8;
        pairwise_sum(&a[..n2]) + pairwise_sum(&a[n2..])
    }
}

/// `np.var(x)` (ddof 0) of a 1-d array: two-pass with pairwise sums.
fn np_var_1d(x: &[f64]) -> f64 {
    let n = x.len() as f64;
    let mean = pairwise_sum(x) / n;
    let d: Vec<f64> = x.iter().map(|v| (v - mean) * (v - mean)).collect();
    pairwise_sum(&d) / n
}

/// Column sum as numpy computes an axis-0 reduction of the matrices the official pipeline
/// hands to its scikit-learn steps: those arrays are Fortran-ordered (the `ColumnTransformer`
/// output, observed for every step and every golden case), so each column is contiguous and
/// numpy sums it with its pairwise summation. (A C-ordered array would be summed row after
/// row, i.e. sequentially per column — a different rounding.)
fn col_sum(col: &[f64]) -> f64 {
    pairwise_sum(col)
}

/// sklearn `_is_constant_feature(var, mean, n)`.
fn is_constant_feature(var: f64, mean: f64, n: f64) -> bool {
    let eps = f64::EPSILON;
    let ub = n * eps * var + (n * mean * eps) * (n * mean * eps);
    var <= ub
}

// ---------------------------------------------------------------------------------
// step 1: constant features

/// Indices of the columns that are *not* constant over the rows of `x`
/// (`(X[0:1] == X).mean(0) < 1`; a NaN makes a column non-constant). Errors if every
/// column is constant, as the official code does.
pub fn constant_feature_mask(x: &Matrix) -> Result<Vec<usize>> {
    let keep: Vec<usize> = (0..x.cols).filter(|&j| (0..x.rows).any(|i| !(x.at(i, j) == x.at(0, j)))).collect();
    if keep.is_empty() {
        return Err(Error::invalid("all features are constant over the training rows; TabPFN cannot predict"));
    }
    Ok(keep)
}

// ---------------------------------------------------------------------------------
// quantile transformer (uniform output)

/// `np.linspace(0, 1, n)`.
fn linspace01(n: usize) -> Vec<f64> {
    if n == 1 {
        return vec![0.0];
    }
    let step = 1.0 / (n - 1) as f64;
    let mut v: Vec<f64> = (0..n).map(|i| i as f64 * step).collect();
    v[n - 1] = 1.0;
    v
}

/// `np.nanpercentile(col, q * 100)` with the default linear method, for sorted-ascending
/// evaluation points `q` in [0, 1] (already divided back by 100 as numpy does).
fn nanquantiles_linear(col: &[f64], q: &[f64]) -> Vec<f64> {
    let mut v: Vec<f64> = col.iter().copied().filter(|x| !x.is_nan()).collect();
    if v.is_empty() {
        return vec![f64::NAN; q.len()];
    }
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    let n = v.len();
    q.iter()
        .map(|&qq| {
            let virt = (n - 1) as f64 * qq;
            let prev = virt.floor();
            if virt >= (n - 1) as f64 {
                return v[n - 1];
            }
            if virt < 0.0 {
                return v[0];
            }
            let gamma = virt - prev;
            let a = v[prev as usize];
            let b = v[prev as usize + 1];
            let diff = b - a;
            if gamma >= 0.5 {
                b - diff * (1.0 - gamma)
            } else {
                a + diff * gamma
            }
        })
        .collect()
}

/// `np.interp(x, xp, fp)` (xp ascending, NaN passes through).
fn np_interp(x: f64, xp: &[f64], fp: &[f64]) -> f64 {
    let n = xp.len();
    if x.is_nan() {
        return x;
    }
    if n == 1 {
        return fp[0];
    }
    if x > xp[n - 1] {
        return fp[n - 1];
    }
    if x < xp[0] {
        return fp[0];
    }
    // largest j with xp[j] <= x (xp containing NaN, e.g. the quantiles of an all-NaN
    // train column, gives no such j: the result is undefined, return NaN)
    let pp = xp.partition_point(|&v| v <= x);
    if pp == 0 || xp.iter().any(|v| v.is_nan()) {
        return f64::NAN;
    }
    let j = pp - 1;
    if j == n - 1 {
        return fp[j];
    }
    if xp[j] == x {
        return fp[j];
    }
    let slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j]);
    let mut r = slope * (x - xp[j]) + fp[j];
    if r.is_nan() {
        r = slope * (x - xp[j + 1]) + fp[j + 1];
        if r.is_nan() && fp[j] == fp[j + 1] {
            r = fp[j];
        }
    }
    r
}

/// sklearn `QuantileTransformer(output_distribution="uniform")` as configured by
/// TabPFN's `AdaptiveQuantileTransformer(n_quantiles=max(n//5, 2))`.
#[derive(Clone, Debug)]
pub struct QuantileUniform {
    references: Vec<f64>,
    /// quantiles[col][k]
    quantiles: Vec<Vec<f64>>,
}

impl QuantileUniform {
    /// Fit on the train rows; `user_n_quantiles` is `max(n_train // 5, 2)` in TabPFN.
    pub fn fit(x: &Matrix, user_n_quantiles: usize) -> Self {
        let nq = user_n_quantiles.min(x.rows).min(20000).max(1);
        let references = linspace01(nq);
        let q: Vec<f64> = references.iter().map(|r| (r * 100.0) / 100.0).collect();
        let quantiles = (0..x.cols)
            .map(|j| {
                let mut qs = nanquantiles_linear(&x.col(j), &q);
                for k in 1..qs.len() {
                    // np.maximum.accumulate (NaN propagates)
                    let (prev, cur) = (qs[k - 1], qs[k]);
                    qs[k] = if prev.is_nan() || cur.is_nan() { f64::NAN } else { prev.max(cur) };
                }
                qs
            })
            .collect();
        QuantileUniform { references, quantiles }
    }

    /// Transform rows (train or test).
    pub fn transform(&self, x: &Matrix) -> Matrix {
        let mut out = x.clone();
        let rref: Vec<f64> = self.references.iter().rev().map(|v| -v).collect();
        for (j, q) in self.quantiles.iter().enumerate() {
            let nq: Vec<f64> = q.iter().rev().map(|v| -v).collect();
            let lo = q[0];
            let hi = q[q.len() - 1];
            for i in 0..x.rows {
                let v = x.at(i, j);
                let t = if v.is_nan() {
                    v
                } else if v == lo {
                    0.0
                } else if v == hi {
                    1.0
                } else {
                    0.5 * (np_interp(v, q, &self.references) - np_interp(-v, &nq, &rref))
                };
                out.set(i, j, t);
            }
        }
        out
    }
}

// ---------------------------------------------------------------------------------
// safe standard scaler

/// TabPFN's "safe" StandardScaler pipeline: inf→NaN, mean imputation, sklearn
/// `StandardScaler` (optionally without centring), inf→NaN, mean imputation.
#[derive(Clone, Debug)]
pub struct SafeStandardScaler {
    with_mean: bool,
    impute_pre: Vec<f64>,
    mean: Vec<f64>,
    scale: Vec<f64>,
    impute_post: Vec<f64>,
}

fn inf_to_nan(m: &mut Matrix) {
    for v in m.data.iter_mut() {
        if v.is_infinite() {
            *v = f64::NAN;
        }
    }
}

/// SimpleImputer(strategy="mean", keep_empty_features=True) statistics: a masked mean,
/// i.e. the column with its NaNs replaced by 0 summed as [`col_sum`] does, times 1.0, divided
/// by the count of non-NaN values (0 for an all-NaN column).
fn impute_stats(m: &Matrix) -> Vec<f64> {
    (0..m.cols)
        .map(|j| {
            let mut c = 0usize;
            let filled: Vec<f64> = (0..m.rows)
                .map(|i| {
                    let v = m.at(i, j);
                    if v.is_nan() {
                        0.0
                    } else {
                        c += 1;
                        v
                    }
                })
                .collect();
            if c == 0 {
                0.0
            } else {
                col_sum(&filled) * 1.0 / c as f64
            }
        })
        .collect()
}

fn impute_apply(m: &mut Matrix, stats: &[f64]) {
    for i in 0..m.rows {
        for (j, &s) in stats.iter().enumerate() {
            if m.at(i, j).is_nan() {
                m.set(i, j, s);
            }
        }
    }
}

impl SafeStandardScaler {
    /// Fit on train rows and return the transformed train rows.
    pub fn fit_transform(x: &Matrix, with_mean: bool) -> (Self, Matrix) {
        let mut m = x.clone();
        inf_to_nan(&mut m);
        let impute_pre = impute_stats(&m);
        impute_apply(&mut m, &impute_pre);
        // sklearn _incremental_mean_and_var from an empty state.
        let n = m.rows as f64;
        let mut mean = Vec::with_capacity(m.cols);
        let mut scale = Vec::with_capacity(m.cols);
        for j in 0..m.cols {
            let col = m.col(j);
            let sum = col_sum(&col);
            let mu = sum / n;
            let t = sum / n;
            let temp: Vec<f64> = col.iter().map(|v| v - t).collect();
            let correction = col_sum(&temp);
            let sq: Vec<f64> = temp.iter().map(|v| v * v).collect();
            let unnorm = col_sum(&sq) - correction * correction / n;
            let var = unnorm / n;
            let mut s = var.sqrt();
            if is_constant_feature(var, mu, n) || s == 0.0 {
                s = 1.0;
            }
            mean.push(mu);
            scale.push(s);
        }
        let mut sc = SafeStandardScaler { with_mean, impute_pre, mean, scale, impute_post: Vec::new() };
        let mut out = sc.scale_only(&m);
        inf_to_nan(&mut out);
        sc.impute_post = impute_stats(&out);
        impute_apply(&mut out, &sc.impute_post);
        (sc, out)
    }

    fn scale_only(&self, m: &Matrix) -> Matrix {
        let mut out = m.clone();
        for i in 0..m.rows {
            for j in 0..m.cols {
                let mut v = m.at(i, j);
                if self.with_mean {
                    v -= self.mean[j];
                }
                v /= self.scale[j];
                out.set(i, j, v);
            }
        }
        out
    }

    /// Transform new rows with the fitted statistics.
    pub fn transform(&self, x: &Matrix) -> Matrix {
        let mut m = x.clone();
        inf_to_nan(&mut m);
        impute_apply(&mut m, &self.impute_pre);
        let mut out = self.scale_only(&m);
        inf_to_nan(&mut out);
        impute_apply(&mut out, &self.impute_post);
        out
    }

    /// Inverse of the scaler (the imputation / inf steps are identity in the inverse,
    /// as in TabPFN).
    pub fn inverse_value(&self, j: usize, v: f64) -> f64 {
        let mut v = v * self.scale[j];
        if self.with_mean {
            v += self.mean[j];
        }
        v
    }
}

// ---------------------------------------------------------------------------------
// Yeo-Johnson

/// Yeo-Johnson transform of one value (tabpfn `_yeojohnson_transform`).
pub fn yeo_johnson(x: f64, lmbda: f64) -> f64 {
    let eps = f64::EPSILON;
    if x >= 0.0 {
        if lmbda.abs() < eps {
            x.ln_1p()
        } else {
            (lmbda * x.ln_1p()).exp_m1() / lmbda
        }
    } else if (lmbda - 2.0).abs() > eps {
        -((2.0 - lmbda) * (-x).ln_1p()).exp_m1() / (2.0 - lmbda)
    } else {
        -(-x).ln_1p()
    }
}

/// Inverse Yeo-Johnson (tabpfn `_yeojohnson_inverse_transform`).
pub fn yeo_johnson_inverse(x: f64, lmbda: f64) -> f64 {
    let eps = f64::EPSILON;
    if x >= 0.0 {
        if lmbda.abs() < eps {
            x.exp_m1()
        } else {
            ((x * lmbda + 1.0).ln() / lmbda).exp_m1()
        }
    } else if (lmbda - 2.0).abs() > eps {
        -((-(2.0 - lmbda) * x + 1.0).ln() / (2.0 - lmbda)).exp_m1()
    } else {
        -(-x).exp_m1()
    }
}

/// Negative Yeo-Johnson log-likelihood (scipy `_yeojohnson_llf`, inf mapped as in
/// tabpfn's `_neg_llf`).
fn yj_neg_llf(lmbda: f64, data: &[f64], sum_sign_log1p: f64) -> f64 {
    let n = data.len();
    if n == 0 {
        return f64::NAN;
    }
    let trans: Vec<f64> = data.iter().map(|&x| yeo_johnson(x, lmbda)).collect();
    let var = np_var_1d(&trans);
    let mut llf =
        if var < f64::MIN_POSITIVE { f64::INFINITY } else { (-(n as f64) / 2.0) * var.ln() + (lmbda - 1.0) * sum_sign_log1p };
    if llf.is_infinite() {
        llf = f64::NEG_INFINITY;
    }
    -llf
}

/// scipy `optimize.fminbound(func, x1, x2, xtol)` (`_minimize_scalar_bounded`, Brent's
/// method with golden-section fallback, maxfun 500), ported from its documented
/// algorithm. Returns the final `xf`.
pub fn fminbound(mut func: impl FnMut(f64) -> f64, x1: f64, x2: f64, xatol: f64) -> f64 {
    let maxfun = 500usize;
    let sqrt_eps = (2.2e-16f64).sqrt();
    let golden_mean = 0.5 * (3.0 - 5.0f64.sqrt());
    let (mut a, mut b) = (x1, x2);
    let mut fulc = a + golden_mean * (b - a);
    let mut nfc = fulc;
    let mut xf = fulc;
    let mut rat = 0.0f64;
    let mut e = 0.0f64;
    let mut x = xf;
    let mut fx = func(x);
    let mut num = 1usize;
    let mut ffulc = fx;
    let mut fnfc = fx;
    let mut xm = 0.5 * (a + b);
    let mut tol1 = sqrt_eps * xf.abs() + xatol / 3.0;
    let mut tol2 = 2.0 * tol1;
    let sign = |v: f64| -> f64 {
        if v > 0.0 {
            1.0
        } else if v < 0.0 {
            -1.0
        } else if v == 0.0 {
            0.0
        } else {
            f64::NAN
        }
    };
    while (xf - xm).abs() > (tol2 - 0.5 * (b - a)) {
        let mut golden = true;
        if e.abs() > tol1 {
            golden = false;
            let mut r = (xf - nfc) * (fx - ffulc);
            let mut q = (xf - fulc) * (fx - fnfc);
            let mut p = (xf - fulc) * q - (xf - nfc) * r;
            q = 2.0 * (q - r);
            if q > 0.0 {
                p = -p;
            }
            q = q.abs();
            r = e;
            e = rat;
            if p.abs() < (0.5 * q * r).abs() && p > q * (a - xf) && p < q * (b - xf) {
                rat = (p + 0.0) / q;
                x = xf + rat;
                if (x - a) < tol2 || (b - x) < tol2 {
                    let si = sign(xm - xf) + if xm - xf == 0.0 { 1.0 } else { 0.0 };
                    rat = tol1 * si;
                }
            } else {
                golden = true;
            }
        }
        if golden {
            e = if xf >= xm { a - xf } else { b - xf };
            rat = golden_mean * e;
        }
        let si = sign(rat) + if rat == 0.0 { 1.0 } else { 0.0 };
        x = xf + si * rat.abs().max(tol1);
        let fu = func(x);
        num += 1;
        if fu <= fx {
            if x >= xf {
                a = xf;
            } else {
                b = xf;
            }
            fulc = nfc;
            ffulc = fnfc;
            nfc = xf;
            fnfc = fx;
            xf = x;
            fx = fu;
        } else {
            if x < xf {
                a = x;
            } else {
                b = x;
            }
            if fu <= fnfc || nfc == xf {
                fulc = nfc;
                ffulc = fnfc;
                nfc = x;
                fnfc = fu;
            } else if fu <= ffulc || fulc == xf || fulc == nfc {
                fulc = x;
                ffulc = fu;
            }
        }
        xm = 0.5 * (a + b);
        tol1 = sqrt_eps * xf.abs() + xatol / 3.0;
        tol2 = 2.0 * tol1;
        if num >= maxfun {
            break;
        }
    }
    xf
}

/// Optimal Yeo-Johnson λ for one column (NaNs removed first), as tabpfn's
/// `SafePowerTransformer._yeo_johnson_optimize`.
pub fn yeo_johnson_lambda(col: &[f64]) -> Result<f64> {
    let x: Vec<f64> = col.iter().copied().filter(|v| !v.is_nan()).collect();
    if x.is_empty() {
        // scipy returns the empty input unchanged and lambda None; sklearn then stores
        // NaN. Use NaN too (the column then becomes all-NaN and is imputed later).
        return Ok(f64::NAN);
    }
    if x.iter().any(|v| !v.is_finite()) {
        return Err(Error::non_finite("Yeo-Johnson input must be finite"));
    }
    if x.iter().all(|&v| v == 0.0) {
        return Ok(1.0);
    }
    let maxabs = x.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let log1p_max = (20.0 * maxabs).ln_1p();
    let log_eps = f64::EPSILON.ln();
    let log_tiny = (f64::MIN_POSITIVE.ln() - log_eps) / 2.0;
    let log_max = (f64::MAX.ln() + log_eps) / 2.0;
    let mut lb = log_tiny / log1p_max;
    let mut ub = log_max / log1p_max;
    if x.iter().all(|&v| v < 0.0) {
        let (l, u) = (2.0 - ub, 2.0 - lb);
        lb = l;
        ub = u;
    } else if x.iter().any(|&v| v < 0.0) {
        let (l, u) = ((2.0 - ub).max(lb), (2.0 - lb).min(ub));
        lb = l;
        ub = u;
    }
    let sl: Vec<f64> = x
        .iter()
        .map(|&v| {
            let s = if v > 0.0 {
                1.0
            } else if v < 0.0 {
                -1.0
            } else {
                0.0
            };
            s * v.abs().ln_1p()
        })
        .collect();
    let sum_sl = pairwise_sum(&sl);
    Ok(fminbound(|l| yj_neg_llf(l, &x, sum_sl), lb, ub, 1.48e-8))
}

/// tabpfn's "safepower" transform: `SafePowerTransformer(standardize=False)` followed by
/// the safe StandardScaler.
#[derive(Clone, Debug)]
pub struct SafePower {
    lambdas: Vec<f64>,
    scaler: SafeStandardScaler,
}

impl SafePower {
    /// Fit on the train rows and return the transformed train rows.
    pub fn fit_transform(x: &Matrix) -> Result<(Self, Matrix)> {
        let n = x.rows as f64;
        let mut lambdas = Vec::with_capacity(x.cols);
        for j in 0..x.cols {
            let col = x.col(j);
            // sklearn PowerTransformer: constant features (np.mean / np.var) keep λ = 1.
            let mean = col_sum(&col) / n;
            let d: Vec<f64> = col.iter().map(|v| (v - mean) * (v - mean)).collect();
            let var = col_sum(&d) / n;
            if is_constant_feature(var, mean, n) {
                lambdas.push(1.0);
            } else {
                lambdas.push(yeo_johnson_lambda(&col)?);
            }
        }
        let yj = Self::apply_yj(&lambdas, x);
        let (scaler, out) = SafeStandardScaler::fit_transform(&yj, true);
        Ok((SafePower { lambdas, scaler }, out))
    }

    fn apply_yj(lambdas: &[f64], x: &Matrix) -> Matrix {
        let mut out = x.clone();
        for i in 0..x.rows {
            for (j, &l) in lambdas.iter().enumerate() {
                let v = x.at(i, j);
                out.set(i, j, if v.is_nan() { f64::NAN } else { yeo_johnson(v, l) });
            }
        }
        out
    }

    /// Transform new rows.
    pub fn transform(&self, x: &Matrix) -> Matrix {
        self.scaler.transform(&Self::apply_yj(&self.lambdas, x))
    }

    /// Inverse transform of one value of column `j` (scaler inverse, then YJ inverse).
    pub fn inverse_value(&self, j: usize, v: f64) -> f64 {
        yeo_johnson_inverse(self.scaler.inverse_value(j, v), self.lambdas[j])
    }

    /// The fitted λ per column.
    pub fn lambdas(&self) -> &[f64] {
        &self.lambdas
    }
}

// ---------------------------------------------------------------------------------
// truncated SVD

/// `TruncatedSVD(n_components=k)` on the safe-scaled (no centring) input, with
/// sklearn's `svd_flip(u_based_decision=False)` sign rule.
///
/// The official code runs ARPACK (Lanczos from a random start vector), whose result is
/// within a few 1e-14 of the exact SVD but not reproducible bit for bit. What we can do is
/// be as close as possible to the exact values: a faer SVD gives an approximate
/// eigenbasis of the Gram matrix (`XᵀX` or `XXᵀ`, the smaller one), which is refined to
/// double-double precision ([`dd`], Ogita-Aishima iterative refinement of a symmetric
/// eigendecomposition); the features `X v_c` and the test products are then evaluated in
/// double-double and rounded once, i.e. (nearly always) correctly rounded. This matters
/// because the fingerprint hashes these values: the closer they are, the fewer rows get
/// another hash. Above [`SVD_REFINE_MAX_DIM`] the plain faer result is used.
#[derive(Clone, Debug)]
pub struct TruncSvd {
    scaler: SafeStandardScaler,
    /// components, `cols x k` (column c = right singular vector c), double-double
    v: Vec<dd::Dd>,
    k: usize,
}

/// Largest Gram dimension `min(rows, cols)` refined to double-double (cost ~ 6 d³
/// compensated multiply-adds plus `rows·cols·d` for the Gram matrix; measured ~1 ms at
/// d = 30, ~30 ms at d = 96 on one core).
pub const SVD_REFINE_MAX_DIM: usize = 96;

impl TruncSvd {
    /// Fit on train rows; returns the train output `U Σ` (= `X V`).
    pub fn fit_transform(x: &Matrix, k: usize) -> Result<(Self, Matrix)> {
        let (scaler, xs) = SafeStandardScaler::fit_transform(x, false);
        let k = k.min(xs.rows.min(xs.cols));
        let v = Self::components(&xs, k)?;
        let svd = TruncSvd { scaler, v, k };
        let train = project(&svd.v, k, &xs);
        Ok((svd, train))
    }

    /// The first `k` (<= min(rows, cols)) right singular vectors of `xs` (`cols x k`,
    /// row-major), sign-flipped as sklearn's `svd_flip(u_based_decision=False)`.
    fn components(xs: &Matrix, k: usize) -> Result<Vec<dd::Dd>> {
        if k > xs.rows.min(xs.cols) {
            return Err(Error::dim(format!("{k} SVD components of a {}x{} matrix", xs.rows, xs.cols)));
        }
        let a = faer::Mat::<f64>::from_fn(xs.rows, xs.cols, |i, j| xs.at(i, j));
        let svd = a.thin_svd().map_err(|e| Error::invalid(format!("SVD did not converge: {e:?}")))?;
        let (n, m) = (xs.rows, xs.cols);
        let d = n.min(m);
        let u = svd.U();
        let vv = svd.V();
        // right singular vectors (m x k, column-major per component) in double-double
        let mut v: Vec<dd::Dd> = vec![dd::Dd::ZERO; m * k];
        let refined = if d <= SVD_REFINE_MAX_DIM { dd::refined_right_vectors(&xs, &u, &vv, k) } else { None };
        match refined {
            Some(r) => v.copy_from_slice(&r),
            None => {
                for c in 0..k {
                    for i in 0..m {
                        v[i * k + c] = dd::Dd::from(vv[(i, c)]);
                    }
                }
            }
        }
        for c in 0..k {
            // sign such that the largest-|.| entry of the component is positive
            let mut best = 0usize;
            let mut bestv = -1.0f64;
            for i in 0..m {
                let a = v[i * k + c].hi.abs();
                if a > bestv {
                    bestv = a;
                    best = i;
                }
            }
            if v[best * k + c].hi < 0.0 {
                for i in 0..m {
                    v[i * k + c] = v[i * k + c].neg();
                }
            }
        }
        Ok(v)
    }

    /// Test output `X_s V`.
    pub fn transform(&self, x: &Matrix) -> Matrix {
        let xs = self.scaler.transform(x);
        project(&self.v, self.k, &xs)
    }
}

/// `X V` for `V` (`cols x k`, double-double), each entry a compensated dot product rounded
/// once.
fn project(v: &[dd::Dd], k: usize, xs: &Matrix) -> Matrix {
    let mut out = Matrix::zeros(xs.rows, k);
    for i in 0..xs.rows {
        let row = xs.row(i);
        for c in 0..k {
            let mut acc = dd::Acc::default();
            for (j, &x) in row.iter().enumerate() {
                acc.add_prod_f64(v[j * k + c], x);
            }
            out.set(i, c, acc.finish().to_f64());
        }
    }
    out
}

/// Double-double arithmetic (a value `hi + lo`, |lo| <= ulp(hi)/2, ~106 significant bits)
/// and the refinement of the truncated SVD in it.
mod dd {
    use super::Matrix;

    #[derive(Clone, Copy, Debug, PartialEq)]
    pub struct Dd {
        pub hi: f64,
        pub lo: f64,
    }

    #[inline]
    fn two_sum(a: f64, b: f64) -> (f64, f64) {
        let s = a + b;
        let bb = s - a;
        (s, (a - (s - bb)) + (b - bb))
    }

    #[inline]
    fn fast_two_sum(a: f64, b: f64) -> (f64, f64) {
        let s = a + b;
        (s, b - (s - a))
    }

    /// Veltkamp split of `a` into two halves of 26 significant bits.
    #[inline]
    fn split(a: f64) -> (f64, f64) {
        let t = 134217729.0 * a; // 2^27 + 1
        let hi = t - (t - a);
        (hi, a - hi)
    }

    /// Dekker's exact product `a b = p + e` (no FMA: without the `fma` target feature
    /// `f64::mul_add` is a library call, ~50x slower here). Exact unless a factor exceeds
    /// ~1e290 (the split would overflow): then the plain product with no error term.
    #[inline]
    fn two_prod(a: f64, b: f64) -> (f64, f64) {
        let p = a * b;
        if a.abs() > 1e290 || b.abs() > 1e290 {
            return (p, 0.0);
        }
        let (ah, al) = split(a);
        let (bh, bl) = split(b);
        (p, ((ah * bh - p) + ah * bl + al * bh) + al * bl)
    }

    impl From<f64> for Dd {
        fn from(v: f64) -> Self {
            Dd { hi: v, lo: 0.0 }
        }
    }

    impl Dd {
        pub const ZERO: Dd = Dd { hi: 0.0, lo: 0.0 };
        pub const ONE: Dd = Dd { hi: 1.0, lo: 0.0 };

        #[inline]
        fn norm(hi: f64, lo: f64) -> Dd {
            let (h, l) = fast_two_sum(hi, lo);
            Dd { hi: h, lo: l }
        }
        #[inline]
        pub fn add(self, b: Dd) -> Dd {
            let (s, e) = two_sum(self.hi, b.hi);
            let (t, f) = two_sum(self.lo, b.lo);
            let (s, e) = fast_two_sum(s, e + t);
            Dd::norm(s, e + f)
        }
        #[inline]
        pub fn neg(self) -> Dd {
            Dd { hi: -self.hi, lo: -self.lo }
        }
        #[inline]
        pub fn sub(self, b: Dd) -> Dd {
            self.add(b.neg())
        }
        #[inline]
        pub fn mul(self, b: Dd) -> Dd {
            let (p, e) = two_prod(self.hi, b.hi);
            Dd::norm(p, e + (self.hi * b.lo + self.lo * b.hi))
        }
        #[inline]
        pub fn mul_f64(self, b: f64) -> Dd {
            let (p, e) = two_prod(self.hi, b);
            Dd::norm(p, e + self.lo * b)
        }
        pub fn div(self, b: Dd) -> Dd {
            let q1 = self.hi / b.hi;
            let r = self.sub(b.mul_f64(q1));
            let q2 = r.hi / b.hi;
            let r = r.sub(b.mul_f64(q2));
            let q3 = r.hi / b.hi;
            Dd::norm(q1, q2).add(Dd::from(q3))
        }
        pub fn sqrt(self) -> Dd {
            if self.hi <= 0.0 {
                return Dd::ZERO;
            }
            let x = self.hi.sqrt();
            let r = self.sub(Dd::from(x).mul_f64(x));
            Dd::norm(x, r.hi / (2.0 * x))
        }
        /// Round to the nearest f64 (`hi`, as the pair is normalized).
        #[inline]
        pub fn to_f64(self) -> f64 {
            self.hi + self.lo
        }
    }

    /// Compensated dot-product accumulator: the exact products of the high parts are
    /// summed with error-free transformations, their errors and the cross terms go into a
    /// plain f64 correction (~2^-106 relative to Σ|a_l b_l|), normalized once at the end.
    #[derive(Clone, Copy, Default)]
    pub struct Acc {
        s: f64,
        c: f64,
    }

    impl Acc {
        #[inline]
        pub fn add_prod(&mut self, a: Dd, b: Dd) {
            let (p, e) = two_prod(a.hi, b.hi);
            let (s, f) = two_sum(self.s, p);
            self.s = s;
            self.c += f + e + (a.hi * b.lo + a.lo * b.hi);
        }
        #[inline]
        pub fn add_prod_f64(&mut self, a: Dd, b: f64) {
            let (p, e) = two_prod(a.hi, b);
            let (s, f) = two_sum(self.s, p);
            self.s = s;
            self.c += f + e + a.lo * b;
        }
        #[inline]
        pub fn finish(self) -> Dd {
            Dd::norm(self.s, self.c)
        }
    }

    /// Refinement steps: the error is roughly squared by each (f64 start ~1e-16).
    const REFINE_STEPS: usize = 2;

    /// Square double-double matrix, row-major.
    struct Sq {
        d: usize,
        a: Vec<Dd>,
    }

    impl Sq {
        fn zeros(d: usize) -> Sq {
            Sq { d, a: vec![Dd::ZERO; d * d] }
        }
        #[inline]
        fn at(&self, i: usize, j: usize) -> Dd {
            self.a[i * self.d + j]
        }
        fn transpose(&self) -> Sq {
            let d = self.d;
            let mut out = Sq::zeros(d);
            for i in 0..d {
                for j in 0..d {
                    out.a[j * d + i] = self.at(i, j);
                }
            }
            out
        }
        /// selfᵀ · b; `symmetric`: the result is known to be symmetric, compute one half.
        fn t_mul(&self, b: &Sq, symmetric: bool) -> Sq {
            let d = self.d;
            let (at, bt) = (self.transpose(), b.transpose());
            let mut out = Sq::zeros(d);
            for i in 0..d {
                let ra = &at.a[i * d..(i + 1) * d];
                for j in (if symmetric { i } else { 0 })..d {
                    let rb = &bt.a[j * d..(j + 1) * d];
                    let mut acc = Acc::default();
                    for l in 0..d {
                        acc.add_prod(ra[l], rb[l]);
                    }
                    out.a[i * d + j] = acc.finish();
                    if symmetric {
                        out.a[j * d + i] = out.a[i * d + j];
                    }
                }
            }
            out
        }
        /// self · b
        fn mul(&self, b: &Sq) -> Sq {
            let d = self.d;
            let bt = b.transpose();
            let mut out = Sq::zeros(d);
            for i in 0..d {
                let ra = &self.a[i * d..(i + 1) * d];
                for j in 0..d {
                    let rb = &bt.a[j * d..(j + 1) * d];
                    let mut acc = Acc::default();
                    for l in 0..d {
                        acc.add_prod(ra[l], rb[l]);
                    }
                    out.a[i * d + j] = acc.finish();
                }
            }
            out
        }
    }

    /// One Ogita-Aishima refinement step of an approximate eigenbasis `x` (columns) of the
    /// symmetric matrix `a`: with R = I - XᵀX and S = XᵀAX, λ_i = s_ii / (1 - r_ii),
    /// E_ii = r_ii / 2, E_ij = (s_ij + λ_j r_ij) / (λ_j - λ_i) for separated eigenvalues
    /// (else r_ij / 2: only re-orthogonalize inside a cluster), and X ← X + X E.
    /// Returns the new basis and the eigenvalue estimates.
    fn refine_step(a: &Sq, x: &Sq) -> (Sq, Vec<Dd>) {
        let d = a.d;
        let xtx = x.t_mul(x, true);
        let s = x.t_mul(&a.mul(x), true);
        let mut r = Sq::zeros(d);
        for i in 0..d {
            for j in 0..d {
                let id = if i == j { Dd::ONE } else { Dd::ZERO };
                r.a[i * d + j] = id.sub(xtx.at(i, j));
            }
        }
        let lam: Vec<Dd> = (0..d).map(|i| s.at(i, i).div(Dd::ONE.sub(r.at(i, i)))).collect();
        // cluster threshold δ = 2 (‖S - diag(λ)‖ + ‖A‖ ‖R‖) (Frobenius norms, in f64)
        let fro = |m: &Sq, diag: Option<&[Dd]>| -> f64 {
            let mut t = 0.0f64;
            for i in 0..d {
                for j in 0..d {
                    let mut v = m.at(i, j).to_f64();
                    if let (Some(l), true) = (diag, i == j) {
                        v -= l[i].to_f64();
                    }
                    t += v * v;
                }
            }
            t.sqrt()
        };
        let delta = 2.0 * (fro(&s, Some(&lam)) + fro(a, None) * fro(&r, None));
        let half = Dd::from(0.5);
        let mut e = Sq::zeros(d);
        for i in 0..d {
            for j in 0..d {
                e.a[i * d + j] = if i == j {
                    r.at(i, i).mul(half)
                } else {
                    let gap = lam[j].sub(lam[i]);
                    if gap.hi.abs() > delta {
                        s.at(i, j).add(lam[j].mul(r.at(i, j))).div(gap)
                    } else {
                        r.at(i, j).mul(half)
                    }
                };
            }
        }
        let xe = x.mul(&e);
        let mut out = Sq::zeros(d);
        for q in 0..d * d {
            out.a[q] = x.a[q].add(xe.a[q]);
        }
        (out, lam)
    }

    /// The first `k` right singular vectors of `xs` (rows x cols), refined to double-double
    /// from faer's thin SVD (`u`, `v`), as `cols x k` row-major; `None` if the refinement
    /// cannot be trusted (non-finite values, or a wanted singular value that is not
    /// positive), in which case the caller keeps faer's vectors.
    pub fn refined_right_vectors(xs: &Matrix, u: &faer::MatRef<'_, f64>, v: &faer::MatRef<'_, f64>, k: usize) -> Option<Vec<Dd>> {
        let (n, m) = (xs.rows, xs.cols);
        let tall = n >= m;
        let d = n.min(m);
        // Gram matrix of the smaller side, exact products summed in double-double
        let mut g = Sq::zeros(d);
        for i in 0..d {
            for j in i..d {
                let mut acc = Acc::default();
                if tall {
                    for r in 0..n {
                        acc.add_prod_f64(Dd::from(xs.at(r, i)), xs.at(r, j));
                    }
                } else {
                    for c in 0..m {
                        acc.add_prod_f64(Dd::from(xs.at(i, c)), xs.at(j, c));
                    }
                }
                g.a[i * d + j] = acc.finish();
                g.a[j * d + i] = g.a[i * d + j];
            }
        }
        // initial eigenbasis: V (tall) or U (wide), d x d
        let mut x = Sq::zeros(d);
        for i in 0..d {
            for j in 0..d {
                x.a[i * d + j] = Dd::from(if tall { v[(i, j)] } else { u[(i, j)] });
            }
        }
        let mut lam = Vec::new();
        for _ in 0..REFINE_STEPS {
            let (nx, l) = refine_step(&g, &x);
            x = nx;
            lam = l;
        }
        if x.a.iter().any(|e| !e.hi.is_finite()) {
            return None;
        }
        // components in descending eigenvalue order (faer's order, kept unless refined
        // eigenvalues disagree)
        let mut order: Vec<usize> = (0..d).collect();
        order.sort_by(|&a, &b| lam[b].hi.partial_cmp(&lam[a].hi).unwrap_or(std::cmp::Ordering::Equal));
        let mut out = vec![Dd::ZERO; m * k];
        for (c, &src) in order.iter().take(k).enumerate() {
            if tall {
                for i in 0..m {
                    out[i * k + c] = x.at(i, src);
                }
            } else {
                // v_c = Xᵀ u_c / σ_c
                let sigma = lam[src].sqrt();
                if !(sigma.hi > 0.0) || !sigma.hi.is_finite() {
                    return None;
                }
                for i in 0..m {
                    let mut acc = Acc::default();
                    for r in 0..n {
                        acc.add_prod_f64(x.at(r, src), xs.at(r, i));
                    }
                    out[i * k + c] = acc.finish().div(sigma);
                }
            }
        }
        Some(out)
    }
}

// ---------------------------------------------------------------------------------
// fingerprint

/// tabpfn `_float_hash_arr`: `int(sha256(row.tobytes()).hexdigest(), 16) % 10**12 / 10**12`
/// over the float64 little-endian bytes of `row`.
pub fn fingerprint_hash(row: &[f64]) -> f64 {
    let mut h = Sha256::new();
    for v in row {
        h.update(v.to_le_bytes());
    }
    let digest = h.finalize();
    const M: u128 = 1_000_000_000_000;
    let mut r: u128 = 0;
    for &b in digest.iter() {
        r = (r * 256 + b as u128) % M;
    }
    r as f64 / 1e12
}

/// Fingerprint column of train rows (collision handling by counting up).
pub fn fingerprint_train(x: &Matrix, salt: f64) -> Vec<f64> {
    let mut seen = std::collections::HashSet::new();
    let mut out = Vec::with_capacity(x.rows);
    for i in 0..x.rows {
        let salted: Vec<f64> = x.row(i).iter().map(|v| v + salt).collect();
        let mut h = fingerprint_hash(&salted);
        let all_nan = salted.iter().all(|v| v.is_nan());
        let mut add = 0.0;
        while seen.contains(&h.to_bits()) && !all_nan {
            add += 1.0;
            let r: Vec<f64> = salted.iter().map(|v| v + add).collect();
            h = fingerprint_hash(&r);
        }
        seen.insert(h.to_bits());
        out.push(h);
    }
    out
}

/// Fingerprint column of test rows: `hash((row + salt) + salt)` (the salt is added twice
/// in tabpfn 2.2.1's test branch).
pub fn fingerprint_test(x: &Matrix, salt: f64) -> Vec<f64> {
    (0..x.rows)
        .map(|i| {
            let r: Vec<f64> = x.row(i).iter().map(|v| (v + salt) + salt).collect();
            fingerprint_hash(&r)
        })
        .collect()
}

fn append_col(x: &Matrix, c: &[f64]) -> Matrix {
    let cm = Matrix { rows: x.rows, cols: 1, data: c.to_vec() };
    x.hstack(&cm)
}

// ---------------------------------------------------------------------------------
// the member pipeline

/// `ReshapeFeatureDistributionsStep.APPEND_TO_ORIGINAL_THRESHOLD`.
const APPEND_TO_ORIGINAL_THRESHOLD: usize = 500;

/// Which feature reshaping a member uses (`PreprocessorConfig` of the default regressor).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FeatureTransform {
    /// "quantile_uni" + original columns (when < 500 features) + global "svd".
    QuantileUniSvd,
    /// "safepower", no original columns, no global transformer.
    SafePower,
}

/// Configuration of one ensemble member.
#[derive(Clone, Debug, PartialEq)]
pub struct MemberSpec {
    /// Integer seed drawn for the member (`random_state` of every step).
    pub seed: u64,
    pub transform: FeatureTransform,
    /// `true`: target transform "safepower"; `false`: identity.
    pub target_power: bool,
    /// Append the fingerprint feature.
    pub fingerprint: bool,
}

#[derive(Clone, Debug)]
enum Reshape {
    Quantile { qt: QuantileUniform, svd: Option<TruncSvd> },
    Power(SafePower),
}

/// Where one of a member's output columns comes from (see [`FittedMember::column_sources`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ColumnSource {
    /// Non-constant input column `j` (index among the kept columns), unchanged.
    Original(usize),
    /// Quantile transform of kept column `j`.
    Quantile(usize),
    /// Truncated-SVD component `c`.
    Svd(usize),
    /// Yeo-Johnson + scaler of kept column `j`.
    YeoJohnson(usize),
    /// The salted-hash fingerprint feature.
    Fingerprint,
}

/// A member's fitted pipeline plus its preprocessed train data.
#[derive(Clone, Debug)]
pub struct FittedMember {
    pub spec: MemberSpec,
    keep: Vec<usize>,
    reshape: Reshape,
    salt: Option<f64>,
    perm: Vec<usize>,
    /// Preprocessed train rows (model input, before the f32 cast).
    pub x_train: Matrix,
    /// Transformed (z-scored, then optionally power-transformed) train target.
    pub y_train: Vec<f64>,
    /// The fitted target transform, if any.
    pub target: Option<SafePower>,
}

impl FittedMember {
    /// Fit the member's pipeline on `x` (train rows) and the z-scored target `y_z`.
    pub fn fit(x: &Matrix, y_z: &[f64], spec: &MemberSpec) -> Result<Self> {
        if y_z.len() != x.rows {
            return Err(Error::dim(format!("{} targets for {} rows", y_z.len(), x.rows)));
        }
        let keep = constant_feature_mask(x)?;
        let xk = x.select_cols(&keep);
        let f = xk.cols;
        let n = xk.rows;
        let (reshape, mut xt) = match spec.transform {
            FeatureTransform::QuantileUniSvd => {
                let qt = QuantileUniform::fit(&xk, (n / 5).max(2));
                let cat = Self::quantile_block(&xk, &qt);
                if f >= 2 {
                    let k = (n / 10 + 1).min(f / 2).max(1);
                    let (svd, comp) = TruncSvd::fit_transform(&cat, k)?;
                    let out = cat.hstack(&comp);
                    (Reshape::Quantile { qt, svd: Some(svd) }, out)
                } else {
                    (Reshape::Quantile { qt, svd: None }, cat)
                }
            }
            FeatureTransform::SafePower => {
                let (sp, out) = SafePower::fit_transform(&xk)?;
                (Reshape::Power(sp), out)
            }
        };
        let salt = if spec.fingerprint {
            let s = NumpyGenerator::new(spec.seed).integers(0, 1 << 16) as f64;
            let h = fingerprint_train(&xt, s);
            xt = append_col(&xt, &h);
            Some(s)
        } else {
            None
        };
        let perm = NumpyGenerator::new(spec.seed).permutation(xt.cols);
        let x_train = xt.select_cols(&perm);
        let (target, y_train) = if spec.target_power {
            let ym = Matrix { rows: n, cols: 1, data: y_z.to_vec() };
            let (sp, yt) = SafePower::fit_transform(&ym)?;
            (Some(sp), yt.data)
        } else {
            (None, y_z.to_vec())
        };
        Ok(FittedMember { spec: spec.clone(), keep, reshape, salt, perm, x_train, y_train, target })
    }

    /// `[original ; quantile]` columns; the original columns are only kept
    /// (`append_to_original="auto"`) when there are fewer than 500 features.
    fn quantile_block(xk: &Matrix, qt: &QuantileUniform) -> Matrix {
        let q = qt.transform(xk);
        if xk.cols < APPEND_TO_ORIGINAL_THRESHOLD {
            xk.hstack(&q)
        } else {
            q
        }
    }

    /// Output column holding the fingerprint feature, if any.
    pub fn fingerprint_column(&self) -> Option<usize> {
        self.salt?;
        let last = self.perm.len() - 1;
        self.perm.iter().position(|&p| p == last)
    }

    /// The source of every output column, in output (shuffled) order.
    pub fn column_sources(&self) -> Vec<ColumnSource> {
        let f = self.keep.len();
        let mut pre: Vec<ColumnSource> = match &self.reshape {
            Reshape::Quantile { svd, .. } => {
                let mut v = Vec::new();
                if f < APPEND_TO_ORIGINAL_THRESHOLD {
                    v.extend((0..f).map(ColumnSource::Original));
                }
                v.extend((0..f).map(ColumnSource::Quantile));
                if let Some(s) = svd {
                    v.extend((0..s.k).map(ColumnSource::Svd));
                }
                v
            }
            Reshape::Power(_) => (0..f).map(ColumnSource::YeoJohnson).collect(),
        };
        if self.salt.is_some() {
            pre.push(ColumnSource::Fingerprint);
        }
        self.perm.iter().map(|&p| pre[p]).collect()
    }

    /// The fingerprint salt (`default_rng(seed).integers(0, 2**16)`), if any.
    pub fn salt(&self) -> Option<f64> {
        self.salt
    }

    /// Number of model input columns.
    pub fn n_features(&self) -> usize {
        self.x_train.cols
    }

    /// Preprocess test rows (same column count as the train input).
    pub fn transform(&self, x: &Matrix) -> Result<Matrix> {
        let xk = x.select_cols(&self.keep);
        let mut xt = match &self.reshape {
            Reshape::Quantile { qt, svd } => {
                let cat = Self::quantile_block(&xk, qt);
                match svd {
                    Some(s) => cat.hstack(&s.transform(&cat)),
                    None => cat,
                }
            }
            Reshape::Power(sp) => sp.transform(&xk),
        };
        if let Some(s) = self.salt {
            let h = fingerprint_test(&xt, s);
            xt = append_col(&xt, &h);
        }
        Ok(xt.select_cols(&self.perm))
    }

    /// The member's bucket borders in the z-space of the ensemble (inverse target
    /// transform of the model's borders); `None` for the identity target transform.
    pub fn inverse_target(&self, z: f64) -> f64 {
        match &self.target {
            Some(sp) => sp.inverse_value(0, z),
            None => z,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pairwise_sum_matches_plain_sum_on_integers() {
        let v: Vec<f64> = (0..1000).map(|i| i as f64).collect();
        assert_eq!(pairwise_sum(&v), 499500.0);
        assert_eq!(pairwise_sum(&v[..5]), 10.0);
    }

    #[test]
    fn fminbound_finds_parabola_minimum() {
        let x = fminbound(|x| (x - 1.234).powi(2), -10.0, 10.0, 1e-10);
        assert!((x - 1.234).abs() < 1e-8, "{x}");
    }

    #[test]
    fn yeo_johnson_inverse_roundtrip() {
        for &l in &[-1.5, 0.0, 0.5, 1.0, 2.0, 3.2] {
            for &x in &[-3.0, -0.5, 0.0, 0.7, 4.0] {
                let y = yeo_johnson(x, l);
                assert!((yeo_johnson_inverse(y, l) - x).abs() < 1e-9, "l={l} x={x}");
            }
        }
    }

    #[test]
    fn interp_matches_numpy_rules() {
        let xp = [0.0, 1.0, 1.0, 3.0];
        let fp = [0.0, 0.2, 0.4, 1.0];
        assert_eq!(np_interp(-1.0, &xp, &fp), 0.0);
        assert_eq!(np_interp(5.0, &xp, &fp), 1.0);
        assert_eq!(np_interp(1.0, &xp, &fp), 0.4);
        assert!((np_interp(2.0, &xp, &fp) - 0.7).abs() < 1e-15);
    }

    /// `U diag(σ) Vᵀ` with U, V columns of scaled Hadamard matrices (entries ±1/4, ±1/2:
    /// exactly orthogonal in f64, X exactly representable): the SVD features `X v_c = σ_c u_c`
    /// are known exactly, ±σ_c/4 (tall) or ±σ_c/2 (wide), and the refinement must hit them.
    fn hadamard(n: usize) -> Vec<Vec<f64>> {
        let mut h = vec![vec![1.0]];
        while h.len() < n {
            let m = h.len();
            let mut g = vec![vec![0.0; 2 * m]; 2 * m];
            for i in 0..m {
                for j in 0..m {
                    g[i][j] = h[i][j];
                    g[i][j + m] = h[i][j];
                    g[i + m][j] = h[i][j];
                    g[i + m][j + m] = -h[i][j];
                }
            }
            h = g;
        }
        h
    }

    fn exact_svd_case(tall: bool) -> (Matrix, Vec<f64>, f64) {
        let h16 = hadamard(16);
        let h4 = hadamard(4);
        let sig = [7.0, 5.0, 3.0, 1.5];
        let ucols = [3usize, 6, 9, 14];
        let vperm = [2usize, 0, 3, 1];
        // X (16 x 4) = Σ_c σ_c (h16[:, ucols[c]] / 4) (h4[:, vperm[c]] / 2)ᵀ
        let mut x = Matrix::zeros(16, 4);
        for i in 0..16 {
            for j in 0..4 {
                let v: f64 = (0..4).map(|c| sig[c] * (h16[i][ucols[c]] / 4.0) * (h4[j][vperm[c]] / 2.0)).sum();
                x.set(i, j, v);
            }
        }
        if tall {
            (x, sig.to_vec(), 4.0)
        } else {
            let mut t = Matrix::zeros(4, 16);
            for i in 0..16 {
                for j in 0..4 {
                    t.set(j, i, x.at(i, j));
                }
            }
            (t, sig.to_vec(), 2.0)
        }
    }

    #[test]
    fn svd_features_are_exact_on_a_known_decomposition() {
        for tall in [true, false] {
            let (x, sig, denom) = exact_svd_case(tall);
            let k = 3;
            let v = TruncSvd::components(&x, k).unwrap();
            let f = project(&v, k, &x);
            for c in 0..k {
                for i in 0..x.rows {
                    assert_eq!(f.at(i, c).abs(), sig[c] / denom, "tall {tall} row {i} component {c}");
                }
            }
        }
    }

    #[test]
    fn svd_rank_deficient_and_unrefined_paths_agree_with_faer() {
        // duplicate and zero columns (zero singular values), and a size above the
        // refinement limit: finite, and U Σ = X V with orthonormal V
        let mut rng = NumpyGenerator::new(3);
        let mut mk = |r: usize, c: usize| -> Matrix {
            let data = (0..r * c).map(|_| rng.integers(-1000, 1000) as f64 / 100.0).collect();
            Matrix::new(r, c, data).unwrap()
        };
        let mut a = mk(12, 6);
        for i in 0..12 {
            let v = a.at(i, 0);
            a.set(i, 3, v);
            a.set(i, 5, 0.0);
        }
        let big = mk(SVD_REFINE_MAX_DIM + 4, SVD_REFINE_MAX_DIM + 2);
        assert!(TruncSvd::components(&mk(3, 2), 3).is_err());
        for (x, k) in [(a, 4usize), (big, 5)] {
            let v = TruncSvd::components(&x, k).unwrap();
            let f = project(&v, k, &x);
            assert!(f.data.iter().all(|e| e.is_finite()));
            for c in 0..k {
                for c2 in 0..k {
                    let dot: f64 = (0..x.cols).map(|i| v[i * k + c].to_f64() * v[i * k + c2].to_f64()).sum();
                    let want = if c == c2 { 1.0 } else { 0.0 };
                    assert!((dot - want).abs() < 1e-12, "VᵀV[{c},{c2}] = {dot}");
                }
            }
            // descending singular values: column norms of U Σ
            let norms: Vec<f64> = (0..k).map(|c| (0..x.rows).map(|i| f.at(i, c).powi(2)).sum::<f64>().sqrt()).collect();
            assert!(norms.windows(2).all(|w| w[0] >= w[1] - 1e-9), "{norms:?}");
        }
    }

    #[test]
    fn double_double_basics() {
        use super::dd::Dd;
        let third = Dd::ONE.div(Dd::from(3.0));
        let back = third.mul(Dd::from(3.0)).sub(Dd::ONE);
        assert!(back.to_f64().abs() < 1e-31, "{back:?}");
        let r2 = Dd::from(2.0).sqrt();
        assert!(r2.mul(r2).sub(Dd::from(2.0)).to_f64().abs() < 1e-31);
        assert_eq!(r2.to_f64(), 2f64.sqrt());
    }

    #[test]
    fn all_constant_is_an_error() {
        let x = Matrix::new(3, 2, vec![1.0, 2.0, 1.0, 2.0, 1.0, 2.0]).unwrap();
        assert!(constant_feature_mask(&x).is_err());
    }
}
