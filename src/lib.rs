//! tfms3: TD3 with Tabular-Foundation-Model-guided Subspace Search (TFM-S3), as a Rust
//! library with a C ABI. See README.md for the map of the code.
#![allow(non_camel_case_types)]

pub mod config;
pub mod env;
pub mod error;
pub mod surrogate;
pub mod tabpfn;

pub use config::Config;
pub use error::{Error, Result};
