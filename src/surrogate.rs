//! The surrogate interface of the search round: condition on a context of (z, return)
//! pairs, predict the returns of N candidates.
//!
//! Implementations: the Gaussian process in `search::gp` (the "classical BO" comparator)
//! and the TabPFN v2 regressor of the `tabpfn-v2` crate in `search::tabpfn`. The search chooses one by the
//! `surrogate` config key.

use crate::error::Result;

/// Predictions for a batch of candidates.
#[derive(Clone, Debug, Default)]
pub struct Prediction {
    /// Predicted return per candidate.
    pub mean: Vec<f64>,
    /// Predictive spread per candidate (standard deviation, or an equivalent such as
    /// (q90 - q10) / 2.563 for a quantile model), when the model has one.
    pub std: Option<Vec<f64>>,
}

/// A regression model re-conditioned from scratch at every search iteration.
pub trait Surrogate {
    /// Short name written into the search log ("gp", "tabpfn").
    fn name(&self) -> &'static str;

    /// Condition on `n` context points: `z` is `n x dim` row-major, `y` has `n` returns.
    fn fit(&mut self, z: &[f64], y: &[f64], dim: usize) -> Result<()>;

    /// Predict for `m` candidates, `z` is `m x dim` row-major (same `dim` as in `fit`).
    fn predict(&mut self, z: &[f64]) -> Result<Prediction>;
}
