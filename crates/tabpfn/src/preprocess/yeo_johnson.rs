//! The Yeo-Johnson power transform with λ by maximum likelihood (scikit-learn
//! `PowerTransformer(method="yeo-johnson")`, scipy `fminbound`).

use super::reductions::{col_sum, is_constant_feature, np_var_1d, pairwise_sum};
use super::scaler::SafeStandardScaler;
use super::Matrix;
use crate::error::{Error, Result};

/// Yeo-Johnson transform of one value (tabpfn `_yeojohnson_transform`).
///
/// Port of `tabpfn.preprocessors.safe_power_transformer._yeojohnson_transform` (via
/// `SafePowerTransformer._yeo_johnson_transform`) (tabpfn 2.2.1).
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
///
/// Port of `tabpfn.preprocessors.safe_power_transformer._yeojohnson_inverse_transform` (via
/// `SafePowerTransformer._yeo_johnson_inverse_transform`) (tabpfn 2.2.1).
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
///
/// Port of the `_neg_llf` closure of `tabpfn.preprocessors.safe_power_transformer._yeojohnson_normmax` over
/// `tabpfn.preprocessors.safe_power_transformer._yeojohnson_llf` (tabpfn 2.2.1) (itself scipy's
/// `scipy.stats.yeojohnson_llf`).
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
///
/// Port of `scipy.optimize.fminbound` (`scipy.optimize._optimize._minimize_scalar_bounded`; scipy 1.11-1.x,
/// the range tabpfn 2.2.1 requires).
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
///
/// Port of `tabpfn.preprocessors.safe_power_transformer.SafePowerTransformer._yeo_johnson_optimize`
/// (`_yeojohnson` and `_yeojohnson_normmax`) (tabpfn 2.2.1).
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
    ///
    /// Port of `fit_transform` of the "safepower" pipeline of
    /// `tabpfn.preprocessors.reshape_feature_distribution_step._add_safe_standard_to_safe_power_without_standard`
    /// (tabpfn 2.2.1): `sklearn.preprocessing.PowerTransformer._fit(force_transform=True)` (scikit-learn
    /// 1.2-1.6, as tabpfn 2.2.1 requires) with `SafePowerTransformer`'s λ, then the safe `StandardScaler`.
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

    /// Port of `sklearn.preprocessing.PowerTransformer.transform` (`standardize=False`) (scikit-learn 1.2-1.6,
    /// as tabpfn 2.2.1 requires).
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
    ///
    /// Port of `transform` of the "safepower" `sklearn.pipeline.Pipeline` (tabpfn 2.2.1).
    pub fn transform(&self, x: &Matrix) -> Matrix {
        self.scaler.transform(&Self::apply_yj(&self.lambdas, x))
    }

    /// Inverse transform of one value of column `j` (scaler inverse, then YJ inverse).
    ///
    /// Port of `inverse_transform` of the "safepower" `sklearn.pipeline.Pipeline`:
    /// `StandardScaler.inverse_transform`, then `PowerTransformer.inverse_transform` (scikit-learn 1.2-1.6, as
    /// tabpfn 2.2.1 requires).
    pub fn inverse_value(&self, j: usize, v: f64) -> f64 {
        yeo_johnson_inverse(self.scaler.inverse_value(j, v), self.lambdas[j])
    }

    /// The fitted λ per column.
    ///
    /// Counterpart: the `sklearn.preprocessing.PowerTransformer.lambdas_` attribute (scikit-learn 1.2-1.6, as
    /// tabpfn 2.2.1 requires).
    pub fn lambdas(&self) -> &[f64] {
        &self.lambdas
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
}
