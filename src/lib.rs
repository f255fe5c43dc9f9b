//! tfms3: TD3 with Tabular-Foundation-Model-guided Subspace Search (TFM-S3), as a Rust
//! library with a C ABI. See README.md for the map of the code.
#![allow(non_camel_case_types)]

pub mod config;
pub mod env;
pub mod error;
pub mod rng;
pub mod search;
pub mod surrogate;

pub use config::Config;
pub use error::{Error, Result};
