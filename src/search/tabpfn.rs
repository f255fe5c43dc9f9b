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

pub use super::tabpfn_limits::{
    check_pretraining_limits, ENV_ALLOW_CPU_LARGE_DATASET, MAX_CPU_SAMPLES, MAX_ESTIMATORS, MAX_NUMBER_OF_FEATURES,
    MAX_NUMBER_OF_SAMPLES, MAX_THREADS,
};

/// The PFN that ships with tfms3 (models/, see its model card), embedded in the library so
/// that every host (a C controller, an FMU, a fresh clone) has a tabular foundation model
/// without any file or download.
pub const SHIPPED_PFN: &[u8] = include_bytes!("../../models/tfms3-pfn-v2.ckpt");
/// Where the embedded bytes come from in the source tree.
pub const SHIPPED_PFN_PATH: &str = "models/tfms3-pfn-v2.ckpt";

/// Which weights a surrogate runs on (for config.json, the progress output and the round log).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct WeightsInfo {
    /// "official" (a tabpfn-v2-regressor checkpoint found on disk) or "shipped" (the embedded PFN).
    pub source: &'static str,
    /// The file path, or `embedded:models/tfms3-pfn-v2.ckpt`.
    pub path: String,
    /// SHA-256 of the checkpoint bytes, hex.
    pub sha256: String,
}

impl WeightsInfo {
    /// The surrogate's name in the logs: "pfn" on the shipped weights, "tabpfn" on official ones.
    pub fn surrogate_name(&self) -> &'static str {
        if self.source == "shipped" {
            "pfn"
        } else {
            "tabpfn"
        }
    }

    /// `{"source":...,"path":...,"sha256":...}`.
    pub fn to_json(&self) -> String {
        format!(
            "{{\"source\":{},\"path\":{},\"sha256\":{}}}",
            crate::config::json_string(self.source),
            crate::config::json_string(&self.path),
            crate::config::json_string(&self.sha256)
        )
    }
}

fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::Digest;
    sha2::Sha256::digest(bytes).iter().map(|b| format!("{b:02x}")).collect()
}

/// The shipped PFN's inference settings: `pfn_n_estimators` members, the config's threads.
fn shipped_regressor(cfg: &Config) -> Result<(Regressor, WeightsInfo)> {
    let rc = tabpfn_v2::RegressorConfig {
        n_estimators: cfg.pfn_n_estimators as usize,
        n_threads: cfg.tabpfn_threads as usize,
        members: tabpfn_v2::MemberKinds::SafePower,
        ..Default::default()
    };
    let info = WeightsInfo { source: "shipped", path: format!("embedded:{SHIPPED_PFN_PATH}"), sha256: sha256_hex(SHIPPED_PFN) };
    let reg = match cfg.tabpfn_device {
        Device::Cpu => Regressor::new(Arc::new(tabpfn_v2::TabPfnModel::from_bytes(SHIPPED_PFN)?), rc),
        #[cfg(feature = "tch")]
        Device::Cuda(_) => {
            let dev = tabpfn_v2::torch::device(&cfg.tabpfn_device.name())?;
            Regressor::with_forward(Arc::new(tabpfn_v2::torch::TchModel::from_bytes(SHIPPED_PFN, dev)?), rc)
        }
        #[cfg(not(feature = "tch"))]
        Device::Cuda(_) => return Err(check_device(cfg.tabpfn_device).expect_err("cuda needs the tch feature")),
    };
    Ok((reg, info))
}

/// The regressor a config selects, loaded once per learner and re-fitted on the context at
/// every iteration (random_state = 0 as in the official defaults):
///
/// * `surrogate = pfn`: the shipped PFN;
/// * `surrogate = tabpfn`: the official checkpoint when one is found (`tabpfn_model`, else
///   `TFMS3_TABPFN_MODEL`, else the official package's cache), with `tabpfn_n_estimators`
///   members; else the shipped PFN. A path that was given (key or variable) but does not exist
///   is an error, not a fallback: the user asked for those weights.
pub fn load_regressor(cfg: &Config) -> Result<(Regressor, WeightsInfo)> {
    if cfg.surrogate == crate::config::SurrogateKind::Pfn {
        return shipped_regressor(cfg);
    }
    let explicit = cfg.tabpfn_model_path().map(std::path::PathBuf::from);
    let named = explicit.is_some()
        || std::env::var(tabpfn_v2::weights::ENV_MODEL).is_ok_and(|v| !v.trim().is_empty());
    let path = match tabpfn_v2::weights::resolve_model_path(explicit.as_deref()) {
        Ok(p) => p,
        Err(e) if !named && e.kind() == ErrorKind::NotFound => return shipped_regressor(cfg),
        Err(e) => return Err(e.into()),
    };
    // Checked like a tfms3 checkpoint: a FIFO in tabpfn_model must not block agent creation.
    let bytes = crate::files::read_bounded(&path, "TabPFN checkpoint", crate::files::max_read_bytes())?;
    let info = WeightsInfo { source: "official", path: path.display().to_string(), sha256: sha256_hex(&bytes) };
    let rc = tabpfn_v2::RegressorConfig {
        n_estimators: cfg.tabpfn_n_estimators as usize,
        n_threads: cfg.tabpfn_threads as usize,
        ..Default::default()
    };
    let reg = match cfg.tabpfn_device {
        Device::Cpu => Regressor::new(Arc::new(tabpfn_v2::TabPfnModel::from_bytes(&bytes)?), rc),
        _ => regressor_on(&path, cfg.tabpfn_device, rc)?,
    };
    Ok((reg, info))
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

/// A regressor with the weights it runs on: the search's TabPFN-architecture surrogate. Its
/// log name is "tabpfn" on the official weights and "pfn" on the shipped ones.
pub struct TabpfnSurrogate {
    /// The regressor (the model and its ensemble configuration).
    pub regressor: Regressor,
    /// Where its weights came from (source, path, SHA-256).
    pub weights: WeightsInfo,
}

impl TabpfnSurrogate {
    /// The surrogate `cfg` selects (see [`load_regressor`]).
    pub fn load(cfg: &Config) -> Result<TabpfnSurrogate> {
        let (regressor, weights) = load_regressor(cfg)?;
        Ok(TabpfnSurrogate { regressor, weights })
    }
}

impl Surrogate for TabpfnSurrogate {
    fn name(&self) -> &'static str {
        self.weights.surrogate_name()
    }

    fn fit(&mut self, z: &[f64], y: &[f64], dim: usize) -> Result<()> {
        Surrogate::fit(&mut self.regressor, z, y, dim)
    }

    fn predict(&mut self, z: &[f64]) -> Result<Prediction> {
        Surrogate::predict(&mut self.regressor, z)
    }
}

/// Every value of a prediction finite, else NonFinite: the model computes in f32, so targets
/// finite as f64 (even as f32, such as +-3e38) can overflow its normalization and give NaN.
/// The rule of the C ABI, the CLI and the search rounds: never an OK status with a NaN.
pub fn check_output(o: &tabpfn_v2::RegressorOutput) -> Result<()> {
    let bad = |what: &str, i: usize, v: f64| {
        Err(Error::non_finite(format!(
            "TabPFN prediction {what} of row {i} is {v}: the fitted targets are too large in magnitude for the model's 32-bit arithmetic (rescale y)"
        )))
    };
    for (i, (m, md)) in o.mean.iter().zip(&o.median).enumerate() {
        if !m.is_finite() {
            return bad("mean", i, *m);
        }
        if !md.is_finite() {
            return bad("median", i, *md);
        }
    }
    for (i, q) in o.quantiles.iter().enumerate() {
        if let Some(v) = q.iter().find(|v| !v.is_finite()) {
            return bad("quantile", i, *v);
        }
    }
    Ok(())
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
        check_output(&o)?;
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
