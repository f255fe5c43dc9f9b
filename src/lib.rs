//! tfms3: TD3 with Tabular-Foundation-Model-guided Subspace Search (TFM-S3), as a Rust
//! library with a C ABI. See README.md for the map of the code.
#![allow(non_camel_case_types)]
#![allow(clippy::missing_safety_doc)]

pub mod adam;
pub mod agent;
pub mod agent_search;
pub mod checkpoint;
pub mod config;
pub mod env;
pub mod error;
pub mod ffi;
pub mod nn;
pub mod replay_buffer;
pub mod rng;
pub mod search;
pub mod ser;
pub mod surrogate;
pub mod td3;

pub use agent::Agent;
pub use config::Config;
pub use error::{Error, Result};
