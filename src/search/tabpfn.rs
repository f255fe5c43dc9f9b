//! The TabPFN v2 regressor (crate `tabpfn-v2`, a pure-Rust port of tabpfn 2.2.1) as the
//! search's [`Surrogate`], and the mapping of that crate's errors onto tfms3's.

use crate::error::{Error, Result};
use crate::surrogate::{Prediction, Surrogate};
use tabpfn_v2::{ErrorKind, TabPfnRegressor};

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

impl Surrogate for TabPfnRegressor {
    fn name(&self) -> &'static str {
        "tabpfn"
    }

    fn fit(&mut self, z: &[f64], y: &[f64], dim: usize) -> Result<()> {
        Ok(TabPfnRegressor::fit(self, z, y, dim)?)
    }

    /// Mean, and a spread `(q90 - q10) / 2.563` (the 10-90 % range of a normal is
    /// 2.563 standard deviations).
    fn predict(&mut self, z: &[f64]) -> Result<Prediction> {
        let o = TabPfnRegressor::predict(self, z)?;
        let std = o.quantiles.iter().map(|q| (q[8] - q[0]) / 2.563).collect();
        Ok(Prediction { mean: o.mean, std: Some(std) })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::error::tfms3_status;

    #[test]
    fn errors_keep_kind_and_message() {
        let e: Error = tabpfn_v2::TabPfnModel::load(std::path::Path::new("/nonexistent/x.ckpt")).err().unwrap().into();
        assert_eq!(e.status, tfms3_status::TFMS3_NOT_FOUND);
        assert_eq!(e.message, "TabPFN checkpoint '/nonexistent/x.ckpt' not found");
        let e: Error = tabpfn_v2::TabPfnModel::from_bytes(b"not a zip").err().unwrap().into();
        assert_eq!(e.status, tfms3_status::TFMS3_CORRUPT_FILE);
    }
}
