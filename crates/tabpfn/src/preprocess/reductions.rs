//! numpy-style reductions: pairwise sums in numpy's order, so that column statistics
//! match the official pipeline to the bit.

/// numpy's pairwise summation of a contiguous 1-d float64 array (`np.sum`, `np.mean`).
///
/// Port of numpy's C `DOUBLE_pairwise_sum` (`@TYPE@_pairwise_sum`,
/// numpy/_core/src/umath/loops_utils.h.src), the inner loop of `numpy.add.reduce` (numpy).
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
///
/// Port of `numpy.var` (`numpy._core._methods._var` in numpy 2.x) on a 1-d float64 array (numpy).
pub(super) fn np_var_1d(x: &[f64]) -> f64 {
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
///
/// Reproduces `numpy.sum(X, axis=0)` on a Fortran-ordered float64 array (numpy).
pub(super) fn col_sum(col: &[f64]) -> f64 {
    pairwise_sum(col)
}

/// sklearn `_is_constant_feature(var, mean, n)`.
///
/// Port of `sklearn.preprocessing._data._is_constant_feature` (scikit-learn 1.2-1.6, as tabpfn 2.2.1
/// requires).
pub(super) fn is_constant_feature(var: f64, mean: f64, n: f64) -> bool {
    let eps = f64::EPSILON;
    let ub = n * eps * var + (n * mean * eps) * (n * mean * eps);
    var <= ub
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
}
