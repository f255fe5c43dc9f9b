//! The TabPFN v2 regressor (crate `tabpfn-v2`, a pure-Rust port of tabpfn 2.2.1) as the
//! search's [`Surrogate`]: which checkpoint a config selects, and the mapping of that
//! crate's errors onto tfms3's.

use crate::config::{Config, Device};
use crate::error::{Error, Result};
use crate::surrogate::{Prediction, Surrogate};
use std::sync::Arc;
use tabpfn_v2::ErrorKind;

pub use tabpfn_v2::TabPfnRegressor as Regressor;

impl From<tabpfn_v2::Error> for Error {
    fn from(e: tabpfn_v2::Error) -> Error {
        let m = e.message().to_owned();
        match e.kind() {
            ErrorKind::InvalidArgument => Error::invalid(m),
            ErrorKind::DimensionMismatch => Error::dim(m),
            ErrorKind::NonFinite => Error::non_finite(m),
            ErrorKind::Io => Error::io(m),
            ErrorKind::Corrupt => Error::corrupt(m),
            ErrorKind::InvalidState => Error::state(m),
            ErrorKind::NotFound => Error::not_found(m),
            // (the kind list is non-exhaustive)
            _ => Error::invalid(m),
        }
    }
}

/// Load the checkpoint `cfg` selects (`tabpfn_model`, else the usual lookup) into a
/// regressor with the config's ensemble size, threads and device. Loaded once per learner
/// (about 44 MB for the official weights); it is re-fitted on the context at every
/// iteration. random_state = 0 as in the official defaults.
pub fn load_regressor(cfg: &Config) -> Result<Regressor> {
    let explicit = cfg.tabpfn_model_path().map(std::path::PathBuf::from);
    let path = tabpfn_v2::weights::resolve_model_path(explicit.as_deref())?;
    let rc = tabpfn_v2::RegressorConfig {
        n_estimators: cfg.tabpfn_n_estimators as usize,
        n_threads: cfg.tabpfn_threads as usize,
        ..Default::default()
    };
    regressor_on(&path, cfg.tabpfn_device, rc)
}

/// A regressor over the checkpoint at `path`, its members' forward on `device`: the
/// pure-Rust forward on `cpu`, libtorch on `cuda:N`.
pub fn regressor_on(path: &std::path::Path, device: Device, rc: tabpfn_v2::RegressorConfig) -> Result<Regressor> {
    match device {
        Device::Cpu => Ok(Regressor::new(Arc::new(tabpfn_v2::TabPfnModel::load(path)?), rc)),
        #[cfg(feature = "tch")]
        Device::Cuda(_) => {
            let dev = tabpfn_v2::torch::device(&device.name())?;
            Ok(Regressor::with_forward(Arc::new(tabpfn_v2::torch::TchModel::load(path, dev)?), rc))
        }
        #[cfg(not(feature = "tch"))]
        Device::Cuda(_) => Err(check_device(device).expect_err("cuda needs the tch feature")),
    }
}

/// Whether `device` can be used by this build on this machine: a clear error at agent
/// creation, not at the first search round.
pub fn check_device(device: Device) -> Result<()> {
    match device {
        Device::Cpu => Ok(()),
        #[cfg(feature = "tch")]
        Device::Cuda(_) => tabpfn_v2::torch::device(&device.name()).map(|_| ()).map_err(|e| {
            Error::invalid(format!("tabpfn_device = {}: {}", device.name(), e.message()))
        }),
        #[cfg(not(feature = "tch"))]
        Device::Cuda(_) => Err(Error::invalid(format!(
            "tabpfn_device = {}: this libtfms3 was built without the `tch` cargo feature (no libtorch), \
             so the TabPFN screening can only run on the cpu; build with `--features tch` \
             (see the README's accelerator section) or set tabpfn_device = cpu",
            device.name()
        ))),
    }
}

impl Surrogate for Regressor {
    fn name(&self) -> &'static str {
        "tabpfn"
    }

    fn fit(&mut self, z: &[f64], y: &[f64], dim: usize) -> Result<()> {
        Ok(Regressor::fit(self, z, y, dim)?)
    }

    /// Mean, and a spread `(q90 - q10) / 2.563` (the 10-90 % range of a normal is
    /// 2.563 standard deviations).
    fn predict(&mut self, z: &[f64]) -> Result<Prediction> {
        let o = Regressor::predict(self, z)?;
        let std = o.quantiles.iter().map(|q| (q[8] - q[0]) / 2.563).collect();
        Ok(Prediction { mean: o.mean, std: Some(std) })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::error::ErrorKind;

    #[test]
    fn errors_keep_kind_and_message() {
        let e: Error = tabpfn_v2::TabPfnModel::load(std::path::Path::new("/nonexistent/x.ckpt")).err().unwrap().into();
        assert_eq!(e.kind, ErrorKind::NotFound);
        assert_eq!(e.message, "TabPFN checkpoint '/nonexistent/x.ckpt' not found");
        let e: Error = tabpfn_v2::TabPfnModel::from_bytes(b"not a zip").err().unwrap().into();
        assert_eq!(e.kind, ErrorKind::CorruptFile);
    }

    #[test]
    fn cuda_is_refused_where_it_cannot_run() {
        assert!(check_device(Device::Cpu).is_ok());
        #[cfg(not(feature = "tch"))]
        assert!(check_device(Device::Cuda(0)).unwrap_err().message.contains("without the `tch` cargo feature"));
        #[cfg(feature = "tch")]
        if tabpfn_v2::torch::device("cuda").is_err() {
            assert!(check_device(Device::Cuda(0)).unwrap_err().message.contains("not available"));
        }
    }
}
