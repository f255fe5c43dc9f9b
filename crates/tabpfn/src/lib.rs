//! TabPFN v2 regressor in pure Rust: the `torch.save` checkpoint loader (`checkpoint`,
//! `pickle`), the `PerFeatureTransformer` forward pass (`model`, with `torch_randn` for
//! the feature positional embedding), the official preprocessing pipeline (`preprocess`,
//! `numpy_rng`), the ensemble regressor (`regressor`) and where the weights come from
//! (`weights`). See /work/shared/docs/tabpfn-v2-spec.md for the reference behaviour.

pub mod checkpoint;
mod gemm;
pub mod model;
pub mod numpy_rng;
pub mod pickle;
pub mod preprocess;
pub mod regressor;
pub mod torch_randn;
pub mod weights;

pub use model::{TabPfnConfig, TabPfnModel};
