//! PLACEHOLDER — replaced at merge by the tabpfn-model branch's real checkpoint loader and
//! forward pass. Only the interface the regressor codes against lives here; every call
//! returns an error "model not merged yet".

use crate::error::{Error, Result};

/// Architecture hyperparameters read from the checkpoint (placeholder: empty).
#[derive(Clone, Debug, Default)]
pub struct TabPfnConfig {}

/// A loaded TabPFN v2 model (placeholder: cannot be constructed).
pub struct TabPfnModel {
    pub config: TabPfnConfig,
    borders: Vec<f32>,
}

impl TabPfnModel {
    /// Load a checkpoint (placeholder: always an error).
    pub fn load(path: &std::path::Path) -> Result<TabPfnModel> {
        Err(Error::state(format!("model not merged yet (cannot load {})", path.display())))
    }
    /// z-space borders, len num_buckets+1.
    pub fn borders(&self) -> &[f32] {
        &self.borders
    }
    /// Number of output buckets.
    pub fn num_buckets(&self) -> usize {
        self.borders.len().saturating_sub(1)
    }
    /// x_train n_train x F row-major f32, y_train n_train, x_test n_test x F; returns
    /// logits n_test x num_buckets (before temperature).
    pub fn forward(&self, _x_train: &[f32], _y_train: &[f32], _x_test: &[f32], _n_features: usize) -> Result<Vec<f32>> {
        Err(Error::state("model not merged yet"))
    }
}
