//! TabPFN's "safe" standard scaler (inf handling, mean imputation, scikit-learn
//! `StandardScaler`).

use super::reductions::{col_sum, is_constant_feature};
use super::Matrix;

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

/// Port of `tabpfn.preprocessors.reshape_feature_distribution_step._inf_to_nan_func` (tabpfn 2.2.1).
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
///
/// Port of `sklearn.impute.SimpleImputer._dense_fit` (`strategy="mean"`, `numpy.ma.mean`) (scikit-learn
/// 1.2-1.6, as tabpfn 2.2.1 requires).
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

/// Port of `sklearn.impute.SimpleImputer.transform` (mean strategy, dense) (scikit-learn 1.2-1.6, as tabpfn
/// 2.2.1 requires).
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
    ///
    /// Port of `fit_transform` of the `sklearn.pipeline.Pipeline` that
    /// `tabpfn.preprocessors.reshape_feature_distribution_step._make_standard_scaler_safe` builds (tabpfn
    /// 2.2.1); the scaler is `sklearn.preprocessing.StandardScaler.partial_fit`
    /// (`sklearn.utils.extmath._incremental_mean_and_var`, `_handle_zeros_in_scale`) (scikit-learn 1.2-1.6, as
    /// tabpfn 2.2.1 requires).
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

    /// Port of `sklearn.preprocessing.StandardScaler.transform` (scikit-learn 1.2-1.6, as tabpfn 2.2.1
    /// requires).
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
    ///
    /// Port of `transform` of the `_make_standard_scaler_safe` `sklearn.pipeline.Pipeline` (tabpfn 2.2.1).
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
    ///
    /// Port of `sklearn.preprocessing.StandardScaler.inverse_transform` (scikit-learn 1.2-1.6, as tabpfn 2.2.1
    /// requires) (the pipeline's `inf_to_nan` / `nan_impute` inverses are tabpfn's `_identity`).
    pub fn inverse_value(&self, j: usize, v: f64) -> f64 {
        let mut v = v * self.scale[j];
        if self.with_mean {
            v += self.mean[j];
        }
        v
    }
}
