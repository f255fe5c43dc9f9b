//! The TabPFN v2 regressor as the search's surrogate: which checkpoint a config selects,
//! and the `Surrogate` impl (fit on the context, predict the candidates).

use crate::config::Config;
use crate::error::Result;
use crate::surrogate::{Prediction, Surrogate};
use std::sync::Arc;

pub use crate::tabpfn::regressor::TabPfnRegressor as Regressor;

/// Load the checkpoint `cfg` selects (`tabpfn_model`, else the usual lookup) into a
/// regressor with the config's ensemble size and threads. Loaded once per learner (about
/// 44 MB for the official weights); it is re-fitted on the context at every iteration.
/// random_state = 0 as in the official defaults.
pub fn load_regressor(cfg: &Config) -> Result<Regressor> {
    let explicit = cfg.tabpfn_model_path().map(std::path::PathBuf::from);
    let path = crate::tabpfn::weights::resolve_model_path(explicit.as_deref())?;
    let model = Arc::new(crate::tabpfn::model::TabPfnModel::load(&path)?);
    let rc = crate::tabpfn::regressor::RegressorConfig {
        n_estimators: cfg.tabpfn_n_estimators as usize,
        n_threads: cfg.tabpfn_threads as usize,
        ..Default::default()
    };
    Ok(Regressor::new(model, rc))
}

impl Surrogate for Regressor {
    fn name(&self) -> &'static str {
        "tabpfn"
    }

    fn fit(&mut self, z: &[f64], y: &[f64], dim: usize) -> Result<()> {
        Regressor::fit(self, z, y, dim)
    }

    /// Mean, and a spread `(q90 - q10) / 2.563` (the 10-90 % range of a normal is
    /// 2.563 standard deviations).
    fn predict(&mut self, z: &[f64]) -> Result<Prediction> {
        let o = Regressor::predict(self, z)?;
        let std = o.quantiles.iter().map(|q| (q[8] - q[0]) / 2.563).collect();
        Ok(Prediction { mean: o.mean, std: Some(std) })
    }
}
