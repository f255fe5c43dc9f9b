//! The member pipeline: one ensemble member's feature and target preprocessing, fitted on
//! the train rows and applied to test rows.

use super::constant::constant_feature_mask;
use super::fingerprint::{append_col, fingerprint_test, fingerprint_train};
use super::quantile::QuantileUniform;
use super::svd::TruncSvd;
use super::yeo_johnson::SafePower;
use super::Matrix;
use crate::error::{Error, Result};
use crate::numpy_rng::NumpyGenerator;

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
    /// The member's feature reshaping.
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
    /// The configuration it was fitted with.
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
    ///
    /// Port of `tabpfn.preprocessing.fit_preprocessing_one` (tabpfn 2.2.1): the pipeline of
    /// `EnsembleConfig.to_pipeline` fitted by
    /// `tabpfn.preprocessors.preprocessing_helpers.SequentialFeatureTransformer.fit_transform`
    /// (`RemoveConstantFeaturesStep`, `ReshapeFeatureDistributionsStep`, `AddFingerprintFeaturesStep._fit`
    /// salt, `ShuffleFeaturesStep._fit` permutation), then `transform_labels_one` for the target.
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
    ///
    /// Port of the `ColumnTransformer` that
    /// `tabpfn.preprocessors.reshape_feature_distribution_step.ReshapeFeatureDistributionsStep._set_transformer_and_cat_ix`
    /// builds ("original" passthrough + "feat_transform") (tabpfn 2.2.1).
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
    ///
    /// Port of `tabpfn.preprocessors.preprocessing_helpers.SequentialFeatureTransformer.transform` (tabpfn
    /// 2.2.1).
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

    /// The member's target transform applied to more z-scored targets (e.g. the test rows'
    /// targets of a training task, to score the model in the space it predicts in): the fitted
    /// "safepower" pipeline, or the identity.
    pub fn transform_target(&self, y_z: &[f64]) -> Vec<f64> {
        match &self.target {
            Some(sp) => sp.transform(&Matrix { rows: y_z.len(), cols: 1, data: y_z.to_vec() }).data,
            None => y_z.to_vec(),
        }
    }

    /// The member's bucket borders in the z-space of the ensemble (inverse target
    /// transform of the model's borders); `None` for the identity target transform.
    ///
    /// Port of `target_transform.inverse_transform` as `tabpfn.utils.transform_borders_one` calls it
    /// (`sklearn.pipeline.Pipeline.inverse_transform` of the "safepower" pipeline) (tabpfn 2.2.1).
    pub fn inverse_target(&self, z: f64) -> f64 {
        match &self.target {
            Some(sp) => sp.inverse_value(0, z),
            None => z,
        }
    }
}
