//! The quantile transformer with uniform output (scikit-learn `QuantileTransformer`).

use super::Matrix;

/// `np.linspace(0, 1, n)`.
///
/// Port of `numpy.linspace(0, 1, n)` (numpy).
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
///
/// Port of `numpy.nanpercentile` (`method="linear"`, `numpy.lib._function_base_impl._lerp` in numpy 2.x)
/// (numpy).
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
///
/// Port of `numpy.interp` (numpy).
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
    ///
    /// Port of `tabpfn.preprocessors.adaptive_quantile_transformer.AdaptiveQuantileTransformer.fit` (tabpfn
    /// 2.2.1) and `sklearn.preprocessing.QuantileTransformer._dense_fit` (scikit-learn 1.2-1.6, as tabpfn 2.2.1
    /// requires).
    pub fn fit(x: &Matrix, user_n_quantiles: usize) -> Self {
        let nq = user_n_quantiles.min(x.rows).clamp(1, 20000);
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
    ///
    /// Port of `sklearn.preprocessing.QuantileTransformer.transform` (`_transform_col`, uniform output)
    /// (scikit-learn 1.2-1.6, as tabpfn 2.2.1 requires).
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interp_matches_numpy_rules() {
        let xp = [0.0, 1.0, 1.0, 3.0];
        let fp = [0.0, 0.2, 0.4, 1.0];
        assert_eq!(np_interp(-1.0, &xp, &fp), 0.0);
        assert_eq!(np_interp(5.0, &xp, &fp), 1.0);
        assert_eq!(np_interp(1.0, &xp, &fp), 0.4);
        assert!((np_interp(2.0, &xp, &fp) - 0.7).abs() < 1e-15);
    }
}
