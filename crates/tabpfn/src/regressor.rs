//! The TabPFN v2 regressor: ensemble configuration from `random_state`, per-member
//! preprocessing, model calls, bar-distribution post-processing (spec section 3).
//!
//! Behaviour follows `TabPFNRegressor` of tabpfn 2.2.1 with its defaults
//! (`n_estimators=8`, `softmax_temperature=0.9`, `average_before_softmax=False`,
//! fingerprint feature on, feature shuffling, target transforms `[None, "safepower"]`).
//! [`FittedEnsemble`] holds everything `fit` computes and can be used without a model
//! (member inputs out, member logits in), which is how the golden tests check it.
//!
//! Not ported: categorical-feature inference (the official code treats columns with < 4
//! distinct values as categorical when there are more than 100 train rows; here every
//! column is numerical — [`official_categorical_columns`] tells when that matters), string columns, sample subsampling, the CPU 1000-row limit.
//!
//! `fit` runs every member's preprocessing once and keeps the preprocessed train rows
//! (already cast to `f32`), so repeated `predict` calls only transform the test rows and
//! call the model; each member's model call goes through one function
//! (`TabPfnRegressor::member_logits`) that receives the member's cached train block.

use std::sync::Arc;

use crate::error::{check_finite, Error, Result};
use crate::model::TabPfnModel;
use crate::numpy_rng::NumpyGenerator;
use crate::preprocess::{FeatureTransform, FittedMember, Matrix, MemberSpec};

/// Quantile levels reported by [`RegressorOutput::quantiles`] (tabpfn's default list).
pub const QUANTILES: [f64; 9] = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9];

/// `REGRESSION_NAN_BORDER_LIMIT_UPPER/LOWER`.
const BORDER_LIMIT: f64 = 1e3;

/// Regressor hyperparameters (tabpfn names in parentheses).
#[derive(Clone, Debug, PartialEq)]
pub struct RegressorConfig {
    /// Ensemble size (`n_estimators`), default 8.
    pub n_estimators: usize,
    /// Logits are divided by this before the softmax (`softmax_temperature`), default 0.9.
    pub softmax_temperature: f32,
    /// Seed of the ensemble configuration (`random_state`), default 0.
    pub random_state: u64,
    /// Append the salted row-hash feature (`FINGERPRINT_FEATURE`), default true.
    pub fingerprint: bool,
    /// Threads for `predict` (not an official setting): the ensemble members run in
    /// parallel, each member's computation is unchanged, so the result does not depend
    /// on it. Default 1.
    pub n_threads: usize,
    /// Which feature transforms the members use (not an official setting): the official
    /// ensemble (default), or only "safepower" members (cheaper: r + 1 model features instead of
    /// about 2r + 5; what the shipped tfms3 PFN runs).
    pub members: MemberKinds,
}

/// The members' feature transforms (see [`RegressorConfig::members`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum MemberKinds {
    /// `EnsembleConfig.generate_for_regression` of tabpfn 2.2.1: quantile + SVD and safepower
    /// members, each with and without the target power transform.
    #[default]
    Official,
    /// Only safepower members, alternating without / with the target power transform; the
    /// seeds are drawn exactly as the official ensemble draws them.
    SafePower,
}

impl Default for RegressorConfig {
    /// The defaults of `tabpfn.regressor.TabPFNRegressor.__init__` (tabpfn 2.2.1).
    fn default() -> Self {
        RegressorConfig {
            n_estimators: 8,
            softmax_temperature: 0.9,
            random_state: 0,
            fingerprint: true,
            n_threads: 1,
            members: MemberKinds::Official,
        }
    }
}

/// Predictions for a batch of rows.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RegressorOutput {
    /// Mean of the predictive bar distribution (with half-normal tails).
    pub mean: Vec<f64>,
    /// Median (= the 0.5 quantile).
    pub median: Vec<f64>,
    /// Quantiles at [`QUANTILES`] per row.
    pub quantiles: Vec<[f64; 9]>,
}

/// The ensemble members for `n` estimators and a seed, exactly as
/// `EnsembleConfig.generate_for_regression` + `fit_preprocessing` draw them.
///
/// Port of `tabpfn.preprocessing.EnsembleConfig.generate_for_regression` and of the seeds drawn in
/// `tabpfn.preprocessing.fit_preprocessing` (`tabpfn.utils.infer_random_state`) (tabpfn 2.2.1).
pub fn ensemble_members(n: usize, random_state: u64, fingerprint: bool) -> Vec<MemberSpec> {
    const MAXINT: i64 = (1 << 31) - 1;
    let mut rng = NumpyGenerator::new(random_state);
    let _static_seed = rng.integers(0, MAXINT);
    let _start = rng.integers(0, 1000);
    // feature-shift offsets: drawn (and so consumed) but unused with "shuffle".
    let _shifts = rng.choice_without_replacement(n, n);
    let combos = [
        (FeatureTransform::QuantileUniSvd, false),
        (FeatureTransform::QuantileUniSvd, true),
        (FeatureTransform::SafePower, false),
        (FeatureTransform::SafePower, true),
    ];
    let mut cfgs = Vec::with_capacity(n);
    for c in combos.iter() {
        for _ in 0..n / combos.len() {
            cfgs.push(*c);
        }
    }
    let left = n - cfgs.len();
    cfgs.extend_from_slice(&combos[..left]);
    // fit_preprocessing: infer_random_state(rng) draws one more integer, then the seeds.
    let _ = rng.integers(0, MAXINT);
    let seeds = rng.integers_n(0, MAXINT, n);
    cfgs.into_iter()
        .zip(seeds)
        .map(|((transform, target_power), seed)| MemberSpec { seed: seed as u64, transform, target_power, fingerprint })
        .collect()
}

/// Columns that the official `TabPFNRegressor` would infer as categorical
/// (`infer_categorical_features`: more than 100 train rows and fewer than 4 distinct values,
/// NaN counting as one). This port does not implement the categorical path (ordinal
/// encoding, column reordering, per-member one-hot / shuffled ordinal encoding) and treats
/// such columns as numerical; a non-empty result means its predictions deviate from the
/// official package on this data.
///
/// Port of `tabpfn.utils.infer_categorical_features` with the regressor's defaults (tabpfn 2.2.1).
pub fn official_categorical_columns(x: &[f64], n_rows: usize, n_features: usize) -> Vec<usize> {
    if n_rows <= 100 || n_features == 0 || x.len() != n_rows * n_features {
        return Vec::new();
    }
    (0..n_features)
        .filter(|&j| {
            let mut seen: Vec<u64> = Vec::with_capacity(4);
            for i in 0..n_rows {
                let v = x[i * n_features + j];
                // one key for every NaN, +0 and -0 equal
                let key = if v.is_nan() {
                    u64::MAX
                } else if v == 0.0 {
                    0
                } else {
                    v.to_bits()
                };
                if !seen.contains(&key) {
                    seen.push(key);
                    if seen.len() >= 4 {
                        return false;
                    }
                }
            }
            true
        })
        .collect()
}

/// Bucket borders of a member after the inverse target transform, with the logit mask
/// of buckets that touch a repaired border (`transform_borders_one`).
#[derive(Clone, Debug, PartialEq)]
pub struct MemberBorders {
    /// The bucket borders in the original target space.
    pub borders: Vec<f64>,
    /// Buckets whose logits are cancelled (set to -inf) because they touch a repaired
    /// border; `None` when no border needed repair.
    pub cancel: Option<Vec<bool>>,
}

/// `transform_borders_one` with `repair_nan_borders_after_transform=True`, for a
/// monotone transform given as a closure.
///
/// Port of `tabpfn.utils.transform_borders_one` (with `tabpfn.utils._cancel_nan_borders` and
/// `tabpfn.utils._repair_borders`) (tabpfn 2.2.1).
pub fn transform_borders(z_borders: &[f32], inverse: impl Fn(f64) -> f64) -> MemberBorders {
    let mut b: Vec<f64> = z_borders.iter().map(|&v| inverse(v as f64)).collect();
    let n = b.len();
    let broken: Vec<bool> = b.iter().map(|&v| !v.is_finite() || !(-BORDER_LIMIT..=BORDER_LIMIT).contains(&v)).collect();
    let mut cancel: Option<Vec<bool>> = None;
    if broken.iter().any(|&x| x) && n >= 2 {
        // _cancel_nan_borders: broken runs touching either end
        if broken[0] {
            if let Some(first_good) = broken.iter().position(|&x| !x) {
                let g = b[first_good];
                for v in b.iter_mut().take(first_good) {
                    *v = g;
                }
                b[0] = b[1] - 1.0;
            }
        }
        if broken[n - 1] {
            if let Some(last_good) = broken.iter().rposition(|&x| !x) {
                let g = b[last_good];
                for v in b.iter_mut().skip(last_good + 1) {
                    *v = g;
                }
                b[n - 1] = b[n - 2] + 1.0;
            }
        }
        cancel = Some((0..n - 1).map(|k| broken[k] || broken[k + 1]).collect());
    }
    // _repair_borders
    if n >= 2 {
        if b[n - 1].is_nan() {
            let largest = b.iter().copied().filter(|v| !v.is_nan()).fold(f64::NEG_INFINITY, f64::max);
            for v in b.iter_mut() {
                if v.is_nan() {
                    *v = largest;
                }
            }
            b[n - 1] *= 2.0;
        }
        if b[n - 1] - b[n - 2] < 1e-6 {
            b[n - 1] *= 1.1;
        }
        if b[0] == b[1] {
            b[0] -= (b[0] * 0.1).abs();
        }
    }
    // descending check (strictly reversed order): flip borders and mask.
    if n >= 2 && b.windows(2).all(|w| w[0] > w[1]) {
        b.reverse();
        if let Some(c) = cancel.as_mut() {
            c.reverse();
        }
    }
    MemberBorders { borders: b, cancel }
}

#[cfg(test)] // used by the unit tests only
/// Softmax of one logit row (entries at −inf get probability 0).
///
/// Reproduces `torch.softmax(logits, dim=-1)` (torch 2.x, CPU), in f64.
fn softmax(logits: &[f64]) -> Vec<f64> {
    let m = logits.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if !m.is_finite() {
        return vec![f64::NAN; logits.len()];
    }
    let e: Vec<f64> = logits.iter().map(|&l| (l - m).exp()).collect();
    let s: f64 = e.iter().sum();
    e.into_iter().map(|v| v / s).collect()
}

/// Where each target border `to[j]` falls in the source borders `frm`: the bucket and
/// the clamped share of it to the left (`_cdf` of tabpfn, precomputed once per member
/// because the borders do not depend on the row).
#[derive(Clone, Debug, PartialEq)]
pub struct TranslationPlan {
    /// (bucket, share) per target border; `None` = cdf fixed at 0 (t <= frm[0]) or 1
    /// (t >= frm[last]) given by `fixed`.
    slots: Vec<Option<(usize, f64)>>,
    fixed: Vec<f64>,
}

impl TranslationPlan {
    /// Plan for translating from borders `frm` to borders `to`.
    ///
    /// Port of the row-independent part of `tabpfn.utils._cdf` (`tabpfn.utils._map_to_bucket_ix`, the clamped
    /// bucket share) (tabpfn 2.2.1).
    pub fn new(frm: &[f64], to: &[f64]) -> Self {
        let nb = frm.len() - 1;
        let mut slots = Vec::with_capacity(to.len());
        let mut fixed = Vec::with_capacity(to.len());
        for &t in to {
            if t <= frm[0] {
                slots.push(None);
                fixed.push(0.0);
                continue;
            }
            if t >= frm[nb] {
                slots.push(None);
                fixed.push(1.0);
                continue;
            }
            // torch.searchsorted (left) - 1, clamped
            let b = (frm.partition_point(|&v| v < t) as isize - 1).clamp(0, nb as isize - 1) as usize;
            let w = frm[b + 1] - frm[b];
            let mut share = (t - frm[b]) / w;
            if share.is_nan() {
                share = 1.0;
            }
            slots.push(Some((b, share.clamp(0.0, 1.0))));
            fixed.push(0.0);
        }
        TranslationPlan { slots, fixed }
    }

    #[cfg(test)] // used by the unit tests only
    /// Bucket probabilities on the target borders given logits on the source borders
    /// (`translate_probs_across_borders`). `so_far` is scratch space of len num_buckets.
    ///
    /// Port of `tabpfn.utils.translate_probs_across_borders` (tabpfn 2.2.1).
    pub fn apply(&self, logits: &[f64], so_far: &mut Vec<f64>) -> Vec<f64> {
        let p = softmax(logits);
        let mut out = vec![0.0; self.slots.len().saturating_sub(1)];
        self.accumulate(&p, so_far, &mut out);
        out
    }

    /// Adds the translated bucket probabilities of the source-bucket probabilities `p`
    /// to `out` (len = target buckets). `so_far` is scratch space.
    ///
    /// Port of `tabpfn.utils._cdf` + `tabpfn.utils.translate_probs_across_borders` on probabilities, summed as
    /// the `torch.stack(...).mean(dim=0)` of `TabPFNRegressor.predict` (tabpfn 2.2.1).
    pub fn accumulate<T: Copy + Into<f64>>(&self, p: &[T], so_far: &mut Vec<f64>, out: &mut [f64]) {
        so_far.clear();
        let mut acc = 0.0;
        for &v in p {
            so_far.push(acc);
            acc += v.into();
        }
        let n = self.slots.len();
        let mut prev = 0.0; // cdf[0] is set to 0
        for (j, o) in (1..n).zip(out.iter_mut()) {
            let c = if j == n - 1 {
                1.0
            } else {
                match self.slots[j] {
                    Some((b, share)) => (so_far[b] + p[b].into() * share).clamp(0.0, 1.0),
                    None => self.fixed[j],
                }
            };
            *o += (c - prev).max(0.0);
            prev = c;
        }
    }
}

#[cfg(test)] // used by the unit tests only
/// `translate_probs_across_borders(logits, frm, to)`: probabilities of the buckets `to`
/// under the bar distribution (`logits`, borders `frm`).
///
/// Port of `tabpfn.utils.translate_probs_across_borders` (tabpfn 2.2.1).
pub fn translate_probs_across_borders(logits: &[f64], frm: &[f64], to: &[f64]) -> Vec<f64> {
    TranslationPlan::new(frm, to).apply(logits, &mut Vec::new())
}

/// `HalfNormal(1).icdf(0.5)` = sqrt(2)·erfinv(0.5).
const HALFNORMAL_MEDIAN: f64 = 0.674_489_750_196_081_7;

/// Mean of the full-support bar distribution with probabilities `p` over `borders`
/// (half-normal tails on the outer buckets).
///
/// Port of `tabpfn.architectures.base.bar_distribution.FullSupportBarDistribution.mean` (with
/// `halfnormal_with_p_weight_before`) (tabpfn 2.2.1).
pub fn bar_mean(p: &[f64], borders: &[f64]) -> f64 {
    let nb = p.len();
    let c = (2.0 / std::f64::consts::PI).sqrt() / HALFNORMAL_MEDIAN;
    let mut s = 0.0;
    for k in 0..nb {
        let w = borders[k + 1] - borders[k];
        let m = if k == 0 && nb > 1 {
            borders[1] - w * c
        } else if k == nb - 1 && nb > 1 {
            borders[nb - 1] + w * c
        } else {
            borders[k] + w / 2.0
        };
        s += p[k] * m;
    }
    s
}

#[cfg(test)] // the unit tests' reference; `combine` works on cumulative sums
/// Quantile `q` of the bar distribution (`BarDistribution.icdf`, plain bars).
///
/// Port of `tabpfn.architectures.base.bar_distribution.BarDistribution.icdf` (tabpfn 2.2.1).
pub fn bar_icdf(p: &[f64], borders: &[f64], q: f64) -> f64 {
    let mut cum = Vec::with_capacity(p.len());
    let mut acc = 0.0;
    for &v in p {
        acc += v;
        cum.push(acc);
    }
    bar_icdf_cum(p, &cum, borders, q)
}

/// [`bar_icdf`] with the cumulative sums of `p` precomputed.
///
/// Port of `tabpfn.architectures.base.bar_distribution.BarDistribution.icdf` (tabpfn 2.2.1).
fn bar_icdf_cum(p: &[f64], cum: &[f64], borders: &[f64], q: f64) -> f64 {
    let nb = p.len();
    let idx = cum.partition_point(|&c| c < q).min(nb - 1);
    let before = if idx == 0 { 0.0 } else { cum[idx - 1] };
    let rest = q - before;
    let (l, r) = (borders[idx], borders[idx + 1]);
    l + (r - l) * rest / p[idx]
}

/// `mean(y)`, `std(y, ddof=0) + 1e-20` and the z-scored target, as `TabPFNRegressor.fit`.
///
/// Port of the `np.mean(y)`, `np.std(y)` z-scoring in `tabpfn.regressor.TabPFNRegressor.fit` (tabpfn
/// 2.2.1).
pub fn standardize_target(y: &[f64]) -> (f64, f64, Vec<f64>) {
    let n = y.len() as f64;
    let mean = pairwise_mean(y);
    let d: Vec<f64> = y.iter().map(|v| (v - mean) * (v - mean)).collect();
    let std = (crate::preprocess::pairwise_sum(&d) / n).sqrt() + 1e-20;
    let yz = y.iter().map(|v| (v - mean) / std).collect();
    (mean, std, yz)
}

enum FitState {
    /// `np.unique(y).size == 1`: every prediction is this value.
    Constant(f64),
    Members {
        members: Vec<FittedMemberCache>,
        z_borders: Vec<f64>,
        raw_borders: Vec<f64>,
    },
}

/// A fitted member with its model-ready train block and bucket borders.
struct FittedMemberCache {
    member: FittedMember,
    x_train_f32: Vec<f32>,
    y_train_f32: Vec<f32>,
    borders: MemberBorders,
    plan: TranslationPlan,
}

/// Everything `fit` computes, independent of the model weights (only the model's z-space
/// borders enter): the members' fitted pipelines, their preprocessed train blocks, their
/// bucket borders and the raw-space borders of the output distribution. Reused by every
/// `predict`.
pub struct FittedEnsemble {
    n_features: usize,
    state: FitState,
}

impl FittedEnsemble {
    /// Fit the ensemble preprocessing on `n = y.len()` rows (`x` row-major `n x
    /// n_features`, NaN = missing, inf rejected; `y` finite), for a model with the
    /// z-space bucket borders `z_borders`.
    ///
    /// Port of `tabpfn.regressor.TabPFNRegressor.fit` (tabpfn 2.2.1) (constant target,
    /// `_initialize_dataset_preprocessing`, `fit_preprocessing` through
    /// `InferenceEngineCachePreprocessing.prepare`) plus the per-member borders of `TabPFNRegressor.forward`.
    // negated comparisons are deliberate: they reject NaN too
    #[allow(clippy::neg_cmp_op_on_partial_ord)]
    pub fn fit(x: &[f64], y: &[f64], n_features: usize, cfg: &RegressorConfig, z_borders: &[f32]) -> Result<Self> {
        if cfg.n_estimators == 0 {
            return Err(Error::invalid("n_estimators must be at least 1"));
        }
        if !(cfg.softmax_temperature > 0.0) || !cfg.softmax_temperature.is_finite() {
            return Err(Error::invalid("softmax_temperature must be a positive finite number"));
        }
        if n_features == 0 {
            return Err(Error::dim("n_features must be at least 1"));
        }
        let n = y.len();
        if n == 0 {
            return Err(Error::dim("at least one training row is needed"));
        }
        if x.len() != n * n_features {
            return Err(Error::dim(format!(
                "x has {} values, expected {n} rows x {n_features} features = {}",
                x.len(),
                n * n_features
            )));
        }
        check_finite(y, "y")?;
        if let Some(i) = x.iter().position(|v| v.is_infinite()) {
            return Err(Error::non_finite(format!("x[{i}] is infinite (NaN marks a missing value; inf is not allowed)")));
        }
        if y.iter().all(|&v| v == y[0]) {
            return Ok(FittedEnsemble { n_features, state: FitState::Constant(y[0]) });
        }
        let nzb = z_borders.len();
        if nzb < 2
            || z_borders.iter().any(|v| !v.is_finite())
            || z_borders.windows(2).any(|w| !(w[1] >= w[0]))
            || !(z_borders[1] > z_borders[0])
            || !(z_borders[nzb - 1] > z_borders[nzb - 2])
        {
            return Err(Error::corrupt(format!(
                "model borders must be >= 2 finite non-decreasing values with positive outer \
                 bucket widths (got {nzb} values)"
            )));
        }
        let xm = Matrix::new(n, n_features, x.to_vec())?;
        let (mean, std, yz) = standardize_target(y);
        // raw-space borders, computed in f32 as torch does (borders * std + mean)
        let (std32, mean32) = (std as f32, mean as f32);
        let raw_borders: Vec<f64> = z_borders.iter().map(|&b| (b * std32 + mean32) as f64).collect();
        let mut specs = ensemble_members(cfg.n_estimators, cfg.random_state, cfg.fingerprint);
        if cfg.members == MemberKinds::SafePower {
            for (i, s) in specs.iter_mut().enumerate() {
                s.transform = FeatureTransform::SafePower;
                s.target_power = i % 2 == 1;
            }
        }
        let mut members = Vec::with_capacity(specs.len());
        for spec in &specs {
            let member = FittedMember::fit(&xm, &yz, spec)?;
            let borders = match &member.target {
                None => MemberBorders { borders: z_borders.iter().map(|&v| v as f64).collect(), cancel: None },
                Some(_) => transform_borders(z_borders, |z| member.inverse_target(z)),
            };
            let x_train_f32 = member.x_train.to_f32();
            let y_train_f32 = member.y_train.iter().map(|&v| v as f32).collect();
            let zb64: Vec<f64> = z_borders.iter().map(|&v| v as f64).collect();
            let plan = TranslationPlan::new(&borders.borders, &zb64);
            members.push(FittedMemberCache { member, x_train_f32, y_train_f32, borders, plan });
        }
        let z_borders = z_borders.iter().map(|&v| v as f64).collect();
        Ok(FittedEnsemble { n_features, state: FitState::Members { members, z_borders, raw_borders } })
    }

    /// Number of raw input features.
    pub fn n_features(&self) -> usize {
        self.n_features
    }

    /// The constant prediction when the train target was constant.
    pub fn constant(&self) -> Option<f64> {
        match self.state {
            FitState::Constant(c) => Some(c),
            _ => None,
        }
    }

    /// The fitted members (empty for a constant target).
    pub fn members(&self) -> Vec<&FittedMember> {
        match &self.state {
            FitState::Members { members, .. } => members.iter().map(|m| &m.member).collect(),
            _ => Vec::new(),
        }
    }

    /// The members' bucket borders (empty for a constant target).
    pub fn member_borders(&self) -> Vec<&MemberBorders> {
        match &self.state {
            FitState::Members { members, .. } => members.iter().map(|m| &m.borders).collect(),
            _ => Vec::new(),
        }
    }

    /// Model-ready train block of member `i`: (x_train `n x F` f32, y_train f32, F).
    pub fn member_train(&self, i: usize) -> Option<(&[f32], &[f32], usize)> {
        match &self.state {
            FitState::Members { members, .. } => {
                members.get(i).map(|m| (m.x_train_f32.as_slice(), m.y_train_f32.as_slice(), m.member.n_features()))
            }
            _ => None,
        }
    }

    /// Check raw test rows; returns the row count.
    ///
    /// Part of `tabpfn.utils.validate_X_predict` (shape; NaN allowed) (tabpfn 2.2.1).
    fn check_test(&self, x: &[f64]) -> Result<usize> {
        let f = self.n_features;
        if !x.len().is_multiple_of(f) {
            return Err(Error::dim(format!("x has {} values, not a multiple of {f} features", x.len())));
        }
        if let Some(i) = x.iter().position(|v| v.is_infinite()) {
            return Err(Error::non_finite(format!("x[{i}] is infinite (NaN marks a missing value; inf is not allowed)")));
        }
        Ok(x.len() / f)
    }

    /// Preprocess raw test rows for member `i` (model-ready `n_test x F` f32).
    ///
    /// Port of the `preprocessor.transform(X).X` of
    /// `tabpfn.inference.InferenceEngineCachePreprocessing.iter_outputs` (tabpfn 2.2.1).
    pub fn member_test(&self, i: usize, x: &[f64]) -> Result<Vec<f32>> {
        let n_test = self.check_test(x)?;
        let m = match &self.state {
            FitState::Members { members, .. } => members.get(i).ok_or_else(|| Error::invalid(format!("no member {i}")))?,
            _ => return Err(Error::state("constant target: there are no members")),
        };
        let xm = Matrix::new(n_test, self.n_features, x.to_vec())?;
        Ok(m.member.transform(&xm)?.to_f32())
    }

    /// Combine per-member raw model logits (`member_logits[i]` is `n_test x num_buckets`,
    /// before the temperature) into the predictive distribution and its summaries.
    ///
    /// Port of `tabpfn.regressor.TabPFNRegressor.predict(output_type="main")` after the model calls
    /// (temperature and logit cancel mask of `TabPFNRegressor.forward`, border translation, ensemble mean,
    /// `_logits_to_output`, `_handle_constant_target`) (tabpfn 2.2.1).
    pub fn combine(&self, member_logits: &[Vec<f32>], n_test: usize, softmax_temperature: f32) -> Result<RegressorOutput> {
        if let FitState::Constant(c) = &self.state {
            let c = *c;
            return Ok(RegressorOutput { mean: vec![c; n_test], median: vec![c; n_test], quantiles: vec![[c; 9]; n_test] });
        }
        let (mut probs, raw_borders) = self.probabilities(member_logits, n_test, softmax_temperature)?;
        let nb = raw_borders.len() - 1;
        let mut scratch = Vec::with_capacity(nb);
        let mut out = RegressorOutput::default();
        for p in probs.chunks_exact_mut(nb) {
            out.mean.push(bar_mean(p, raw_borders));
            scratch.clear();
            let mut acc = 0.0;
            for &v in p.iter() {
                acc += v;
                scratch.push(acc);
            }
            let mut qs = [0.0; 9];
            for (k, &q) in QUANTILES.iter().enumerate() {
                qs[k] = bar_icdf_cum(p, &scratch, raw_borders, q);
            }
            out.median.push(bar_icdf_cum(p, &scratch, raw_borders, 0.5));
            out.quantiles.push(qs);
        }
        Ok(out)
    }

    /// The ensemble's predictive probabilities (`n_test x nb`, each row normalized) over the
    /// raw-space borders (also returned), from per-member raw logits.
    fn probabilities<'a>(&'a self, member_logits: &[Vec<f32>], n_test: usize, softmax_temperature: f32) -> Result<(Vec<f64>, &'a [f64])> {
        let (members, z_borders, raw_borders) = match &self.state {
            FitState::Constant(_) => return Err(Error::state("constant target: there are no members")),
            FitState::Members { members, z_borders, raw_borders } => (members, z_borders, raw_borders),
        };
        if member_logits.len() != members.len() {
            return Err(Error::dim(format!("{} member logit blocks for {} members", member_logits.len(), members.len())));
        }
        let nb = z_borders.len() - 1;
        // Per member and row: softmax(logits / T) in f32 (as the official torch code),
        // with cancelled buckets at probability 0, translated onto the model's borders
        // and summed over the members in f64.
        let mut probs = vec![0.0f64; n_test * nb];
        let mut row = vec![0f32; nb];
        let mut scratch = Vec::with_capacity(nb);
        for (m, logits) in members.iter().zip(member_logits) {
            if logits.len() != n_test * nb {
                return Err(Error::dim(format!("model returned {} logits, expected {n_test} x {nb}", logits.len())));
            }
            for (r, src) in logits.chunks_exact(nb).enumerate() {
                for (d, &v) in row.iter_mut().zip(src) {
                    *d = v / softmax_temperature;
                }
                if let Some(c) = &m.borders.cancel {
                    for (v, &cm) in row.iter_mut().zip(c) {
                        if cm {
                            *v = f32::NEG_INFINITY;
                        }
                    }
                }
                let acc = &mut probs[r * nb..(r + 1) * nb];
                if !row.iter().copied().fold(f32::NEG_INFINITY, f32::max).is_finite() {
                    acc.fill(f64::NAN); // softmax of all -inf / NaN / +inf logits
                    continue;
                }
                crate::simd::softmax_rows(&mut row, nb);
                if let Some(c) = &m.borders.cancel {
                    for (v, &cm) in row.iter_mut().zip(c) {
                        if cm {
                            *v = 0.0;
                        }
                    }
                }
                m.plan.accumulate(&row, &mut scratch, acc);
            }
        }
        for p in probs.chunks_exact_mut(nb) {
            // The official code takes logits = log(mean of the member probabilities) and
            // the bar distribution softmax(logits), which is the mean renormalized.
            let s: f64 = p.iter().sum();
            for v in p.iter_mut() {
                *v /= s;
            }
        }
        Ok((probs, raw_borders))
    }
}

/// One model call's inputs, in the layout of [`TabPfnModel::forward`].
#[derive(Clone, Copy, Debug)]
pub struct ForwardInput<'a> {
    /// `n_train x n_features`, row-major.
    pub x_train: &'a [f32],
    /// `n_train` targets.
    pub y_train: &'a [f32],
    /// `n_test x n_features`, row-major.
    pub x_test: &'a [f32],
    /// Features per row.
    pub n_features: usize,
}

/// A model backend the regressor runs its members on: the pure-Rust [`TabPfnModel`] or
/// (feature `tch`) `tabpfn_v2::torch::model::TchModel`. Both compute the same
/// `PerFeatureTransformer` forward with the same input/output layout.
pub trait Forward: Send + Sync {
    /// Decoder logits (`n_test x num_buckets` row-major) for one problem; see
    /// [`TabPfnModel::forward`] for the layout and the errors.
    fn forward(&self, x_train: &[f32], y_train: &[f32], x_test: &[f32], n_features: usize) -> Result<Vec<f32>>;
    /// `criterion.borders` (z-space bucket edges, `num_buckets + 1` values).
    fn borders(&self) -> &[f32];
    /// Number of output buckets.
    fn num_buckets(&self) -> usize;
    /// Floating-point operations of one forward (see [`TabPfnModel::forward_flops`]).
    fn forward_flops(&self, n_train: usize, n_test: usize, n_features: usize) -> f64;
    /// Several problems at once (one result per input, in order). Default: one by one.
    fn forward_many(&self, inputs: &[ForwardInput<'_>]) -> Result<Vec<Vec<f32>>> {
        inputs.iter().map(|p| self.forward(p.x_train, p.y_train, p.x_test, p.n_features)).collect()
    }
    /// Whether `predict` should hand all members to [`forward_many`](Self::forward_many) in
    /// one call (on the calling thread, whatever `n_threads` says) instead of calling
    /// [`forward`](Self::forward) per member. Default false (the pure-Rust path).
    fn prefers_batches(&self) -> bool {
        false
    }
}

impl Forward for TabPfnModel {
    fn forward(&self, x_train: &[f32], y_train: &[f32], x_test: &[f32], n_features: usize) -> Result<Vec<f32>> {
        TabPfnModel::forward(self, x_train, y_train, x_test, n_features)
    }
    fn borders(&self) -> &[f32] {
        TabPfnModel::borders(self)
    }
    fn num_buckets(&self) -> usize {
        TabPfnModel::num_buckets(self)
    }
    fn forward_flops(&self, n_train: usize, n_test: usize, n_features: usize) -> f64 {
        TabPfnModel::forward_flops(self, n_train, n_test, n_features)
    }
}

/// TabPFN v2 regressor over a shared model.
pub struct TabPfnRegressor {
    model: Arc<dyn Forward>,
    cfg: RegressorConfig,
    fitted: Option<FittedEnsemble>,
}

impl TabPfnRegressor {
    /// New unfitted regressor.
    ///
    /// Port of `tabpfn.regressor.TabPFNRegressor.__init__` (tabpfn 2.2.1).
    pub fn new(model: Arc<TabPfnModel>, cfg: RegressorConfig) -> Self {
        Self::with_forward(model, cfg)
    }

    /// New unfitted regressor on any [`Forward`] backend (e.g. the libtorch model).
    pub fn with_forward(model: Arc<dyn Forward>, cfg: RegressorConfig) -> Self {
        TabPfnRegressor { model, cfg, fitted: None }
    }

    /// The configuration.
    pub fn config(&self) -> &RegressorConfig {
        &self.cfg
    }

    /// The fitted ensemble, after `fit`.
    pub fn ensemble(&self) -> Option<&FittedEnsemble> {
        self.fitted.as_ref()
    }

    /// Fit on `n = y.len()` rows: `x` is `n x n_features` row-major (NaN allowed = missing),
    /// `y` finite. Runs every member's preprocessing once; nothing is sent to the model.
    ///
    /// Port of `tabpfn.regressor.TabPFNRegressor.fit` (tabpfn 2.2.1).
    pub fn fit(&mut self, x: &[f64], y: &[f64], n_features: usize) -> Result<()> {
        self.fitted = None;
        let nb = self.model.num_buckets();
        let zb = self.model.borders();
        if nb == 0 || zb.len() != nb + 1 {
            return Err(Error::corrupt(format!("model has {} borders for {nb} buckets", zb.len())));
        }
        self.fitted = Some(FittedEnsemble::fit(x, y, n_features, &self.cfg, zb)?);
        Ok(())
    }

    /// One member's raw logits for its preprocessed test rows. The member's train block is
    /// the cached one from `fit` (the same for every predict call, so a model that caches
    /// its train-row representation can key on it).
    ///
    /// Port of the model call of `tabpfn.inference.InferenceEngineCachePreprocessing._call_model` (tabpfn
    /// 2.2.1).
    fn member_logits(&self, ens: &FittedEnsemble, i: usize, x_test: &[f32]) -> Result<Vec<f32>> {
        let (xtr, ytr, f) = ens.member_train(i).ok_or_else(|| Error::invalid(format!("no member {i}")))?;
        self.model.forward(xtr, ytr, x_test, f)
    }

    /// Floating-point operations of the model calls of one `predict` of `n_test` rows
    /// (see [`TabPfnModel::forward_flops`]); `None` before `fit`.
    pub fn predict_flops(&self, n_test: usize) -> Option<f64> {
        let ens = self.fitted.as_ref()?;
        Some(
            (0..ens.members().len())
                .filter_map(|i| ens.member_train(i))
                .map(|(_, y, f)| self.model.forward_flops(y.len(), n_test, f))
                .sum(),
        )
    }

    /// Predict for `m = x.len() / n_features` rows.
    ///
    /// Port of `tabpfn.regressor.TabPFNRegressor.predict(output_type="main")` (mean, median, quantiles) (tabpfn
    /// 2.2.1).
    pub fn predict(&self, x: &[f64]) -> Result<RegressorOutput> {
        let ens = self.fitted.as_ref().ok_or_else(|| Error::state("predict called before fit"))?;
        let n_test = ens.check_test(x)?;
        if n_test == 0 {
            return Ok(RegressorOutput::default());
        }
        if ens.constant().is_some() {
            return ens.combine(&[], n_test, self.cfg.softmax_temperature);
        }
        let logits = finite_logits(self.all_member_logits(ens, x)?)?;
        ens.combine(&logits, n_test, self.cfg.softmax_temperature)
    }

    /// Log density of `y[i]` under the predictive distribution of row `i` of `x` (the
    /// ensemble's bar distribution in raw target units, half-normal tails), e.g. for a
    /// held-out negative log-likelihood. A constant train target has no density: error.
    pub fn predict_log_density(&self, x: &[f64], y: &[f64]) -> Result<Vec<f64>> {
        let ens = self.fitted.as_ref().ok_or_else(|| Error::state("predict called before fit"))?;
        let n_test = ens.check_test(x)?;
        if y.len() != n_test {
            return Err(Error::dim(format!("{} targets for {n_test} rows", y.len())));
        }
        if ens.constant().is_some() {
            return Err(Error::state("the train target was constant: the prediction is a point mass"));
        }
        let logits = finite_logits(self.all_member_logits(ens, x)?)?;
        let (probs, borders) = ens.probabilities(&logits, n_test, self.cfg.softmax_temperature)?;
        let nb = borders.len() - 1;
        Ok(probs.chunks_exact(nb).zip(y).map(|(p, &v)| bar_log_density(p, borders, v)).collect())
    }

    /// Every member's raw logits for the test rows `x` (checked by the caller).
    fn all_member_logits(&self, ens: &FittedEnsemble, x: &[f64]) -> Result<Vec<Vec<f32>>> {
        let n_members = ens.members().len();
        if self.model.prefers_batches() {
            let tests: Vec<Vec<f32>> = (0..n_members).map(|i| ens.member_test(i, x)).collect::<Result<_>>()?;
            let mut inputs = Vec::with_capacity(n_members);
            for (i, xt) in tests.iter().enumerate() {
                let (x_train, y_train, n_features) =
                    ens.member_train(i).ok_or_else(|| Error::invalid(format!("no member {i}")))?;
                inputs.push(ForwardInput { x_train, y_train, x_test: xt, n_features });
            }
            return self.model.forward_many(&inputs);
        }
        let member = |i: usize| -> Result<Vec<f32>> {
            let xt = ens.member_test(i, x)?;
            self.member_logits(ens, i, &xt)
        };
        let threads = self.cfg.n_threads.clamp(1, n_members.max(1));
        let logits: Vec<Vec<f32>> = if threads == 1 {
            (0..n_members).map(member).collect::<Result<_>>()?
        } else {
            // Members are taken in order from a shared counter by `threads` workers.
            let next = std::sync::atomic::AtomicUsize::new(0);
            let mut done: Vec<(usize, Result<Vec<f32>>)> = std::thread::scope(|sc| {
                let workers: Vec<_> = (0..threads)
                    .map(|_| {
                        sc.spawn(|| {
                            let mut mine = Vec::new();
                            loop {
                                let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                                if i >= n_members {
                                    break mine;
                                }
                                mine.push((i, member(i)));
                            }
                        })
                    })
                    .collect();
                workers.into_iter().flat_map(|w| w.join().unwrap_or_default()).collect()
            });
            done.sort_by_key(|(i, _)| *i);
            if done.len() != n_members {
                return Err(Error::invalid("a TabPFN worker thread panicked"));
            }
            done.into_iter().map(|(_, r)| r).collect::<Result<_>>()?
        };
        Ok(logits)
    }
}

/// Log density of `y` under the bar distribution `p` over `borders` with half-normal tails
/// (`FullSupportBarDistribution`): inside an inner bucket `p_k / width_k`; in the first / last
/// bucket (and beyond the outer borders) the bucket's mass spread as a half-normal that puts
/// half of it within the bucket's width, as the training loss scores it.
pub fn bar_log_density(p: &[f64], borders: &[f64], y: f64) -> f64 {
    let nb = p.len();
    let k = (borders.partition_point(|&b| b < y).max(1) - 1).min(nb - 1);
    let w = borders[k + 1] - borders[k];
    let tail = |dist: f64| {
        let s = w / HALFNORMAL_MEDIAN;
        let d = dist.max(1e-8);
        (2.0 / (2.0 * std::f64::consts::PI).sqrt() / s).ln() - d * d / (2.0 * s * s)
    };
    if nb > 1 && k == 0 {
        p[0].ln() + tail(borders[1] - y)
    } else if nb > 1 && k == nb - 1 {
        p[nb - 1].ln() + tail(y - borders[nb - 1])
    } else {
        (p[k] / w).ln()
    }
}

/// Port of `numpy.mean` on a 1-d float64 array (numpy).
fn pairwise_mean(y: &[f64]) -> f64 {
    crate::preprocess::pairwise_sum(y) / y.len() as f64
}

/// Non-finite logits (an overflow in the forward, e.g. from train targets of +-1e308 after
/// scaling) are an error, never all-NaN predictions returned as a success.
fn finite_logits(l: Vec<Vec<f32>>) -> Result<Vec<Vec<f32>>> {
    for (m, v) in l.iter().enumerate() {
        if let Some(i) = v.iter().position(|x| !x.is_finite()) {
            return Err(Error::new(
                crate::ErrorKind::NonFinite,
                format!("ensemble member {m}: logit {i} is {} (the forward overflowed; check the inputs' scale)", v[i]),
            ));
        }
    }
    Ok(l)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Members on several threads give exactly the single-thread result.
    #[test]
    fn threads_do_not_change_predictions() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden/regressor/tiny_reg.ckpt");
        let model = Arc::new(TabPfnModel::load(&path).unwrap());
        let (n, f) = (24, 5);
        let x: Vec<f64> = (0..(n + 9) * f).map(|i| ((i * 37 % 101) as f64 * 0.13).sin()).collect();
        let y: Vec<f64> = (0..n).map(|i| (i as f64 * 0.3).cos()).collect();
        let run = |threads: usize| {
            let mut r = TabPfnRegressor::new(model.clone(), RegressorConfig { n_threads: threads, ..RegressorConfig::default() });
            r.fit(&x[..n * f], &y, f).unwrap();
            r.predict(&x[n * f..]).unwrap()
        };
        let one = run(1);
        assert_eq!(one.mean.len(), 9);
        assert_eq!(run(2), one);
        assert_eq!(run(16), one);
    }

    #[test]
    fn default_members_match_official_layout() {
        let m = ensemble_members(8, 0, true);
        let seeds: Vec<u64> = m.iter().map(|s| s.seed).collect();
        assert_eq!(seeds, vec![1167425778, 1202413557, 2008052738, 595598245, 1752032165, 1440696407, 5880883, 846428919]);
        let kinds: Vec<(FeatureTransform, bool)> = m.iter().map(|s| (s.transform, s.target_power)).collect();
        use FeatureTransform::*;
        assert_eq!(
            kinds,
            vec![
                (QuantileUniSvd, false),
                (QuantileUniSvd, false),
                (QuantileUniSvd, true),
                (QuantileUniSvd, true),
                (SafePower, false),
                (SafePower, false),
                (SafePower, true),
                (SafePower, true)
            ]
        );
        let one = ensemble_members(1, 0, false);
        assert_eq!((one[0].transform, one[0].target_power), (QuantileUniSvd, false));
    }

    #[test]
    fn categorical_detection_follows_official_rule() {
        // 101 rows: col 0 has 3 values (+ NaN -> 4: numerical), col 1 has 3 values
        let mut x = Vec::new();
        for i in 0..101 {
            x.push(if i == 0 { f64::NAN } else { (i % 3) as f64 });
            x.push((i % 3) as f64);
            x.push(i as f64);
        }
        assert_eq!(official_categorical_columns(&x, 101, 3), vec![1]);
        assert!(official_categorical_columns(&x[..300], 100, 3).is_empty());
    }

    #[test]
    fn identity_translation_is_softmax() {
        let b = [-2.0, -1.0, 0.0, 1.5, 3.0];
        let l = [0.1, -0.3, 2.0, 0.5];
        let p = translate_probs_across_borders(&l, &b, &b);
        let s = softmax(&l);
        for (a, c) in p.iter().zip(&s) {
            assert!((a - c).abs() < 1e-12);
        }
    }

    #[test]
    fn icdf_and_mean_of_uniform_bars() {
        let b = [0.0, 1.0, 2.0, 3.0, 4.0];
        let p = [0.25; 4];
        assert!((bar_icdf(&p, &b, 0.5) - 2.0).abs() < 1e-12);
        assert!((bar_icdf(&p, &b, 0.1) - 0.4).abs() < 1e-12);
        // symmetric tails: mean stays at the centre
        assert!((bar_mean(&p, &b) - 2.0).abs() < 1e-12);
    }

    #[test]
    fn broken_borders_are_cancelled() {
        let zb: Vec<f32> = vec![-3.0, -1.0, 0.0, 1.0, 3.0];
        let mb = transform_borders(&zb, |z| if z > 2.0 { f64::INFINITY } else { z });
        assert_eq!(mb.cancel, Some(vec![false, false, false, true]));
        assert_eq!(mb.borders[4], 2.0);
        assert!(mb.borders.iter().all(|v| v.is_finite()));
    }
}
