//! The TabPFN v2 model on libtorch (feature `tch`): the same `PerFeatureTransformer` as the
//! pure-Rust forward, on tch tensors, on CPU or CUDA, with autograd for training.
//!
//! * [`device`]: `cpu` | `cuda` | `cuda:N` as a tch device, with a clear error when CUDA is
//!   not there;
//! * `model`: the module tree with the official state-dict names, loaded from the same
//!   checkpoints as [`crate::TabPfnModel`], and its forward;
//! * [`train`]: what the PFN trainer needs (bar-distribution loss, AdamW with warmup and a
//!   cosine schedule, gradient clipping, the prior hook).

pub mod train;

use crate::{Error, ErrorKind, Result};

pub mod model;
pub use model::TchModel;

/// Parse a device name: `cpu`, `cuda` (= `cuda:0`) or `cuda:N`. CUDA must be available
/// with at least N + 1 devices.
pub fn device(name: &str) -> Result<tch::Device> {
    let name = name.trim();
    if name == "cpu" {
        return Ok(tch::Device::Cpu);
    }
    let index = match name.strip_prefix("cuda") {
        Some("") => 0,
        Some(rest) => rest
            .strip_prefix(':')
            .and_then(|n| n.parse::<usize>().ok())
            .ok_or_else(|| Error::new(ErrorKind::InvalidArgument, format!("device '{name}': expected cpu, cuda or cuda:N")))?,
        None => return Err(Error::new(ErrorKind::InvalidArgument, format!("device '{name}': expected cpu, cuda or cuda:N"))),
    };
    if !tch::Cuda::is_available() {
        return Err(Error::new(
            ErrorKind::InvalidArgument,
            format!("device '{name}': CUDA is not available (no GPU, or libtorch was linked without TCH_LINK_CUDA=1)"),
        ));
    }
    let n = tch::Cuda::device_count() as usize;
    if index >= n {
        return Err(Error::new(ErrorKind::InvalidArgument, format!("device '{name}': only {n} CUDA device(s)")));
    }
    Ok(tch::Device::Cuda(index))
}

#[cfg(test)]
mod tests {
    #[test]
    fn device_names() {
        assert_eq!(super::device("cpu").unwrap(), tch::Device::Cpu);
        for bad in ["gpu", "cuda:x", "cuda0", ""] {
            assert!(super::device(bad).unwrap_err().message().contains("expected"), "{bad}");
        }
        if !tch::Cuda::is_available() {
            assert!(super::device("cuda").unwrap_err().message().contains("not available"));
        }
    }
}
