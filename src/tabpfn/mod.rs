//! TabPFN v2 regressor in pure Rust: checkpoint + forward (`model`), the official
//! preprocessing pipeline (`preprocess`, `numpy_rng`), the ensemble regressor
//! (`regressor`) and where the weights come from (`weights`).
//! See /work/shared/docs/tabpfn-v2-spec.md for the reference behaviour.

pub mod model;
pub mod numpy_rng;
pub mod preprocess;
pub mod regressor;
pub mod weights;
