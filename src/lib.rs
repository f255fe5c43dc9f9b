//! tfms3: TD3 with Tabular-Foundation-Model-guided Subspace Search (TFM-S3), as a Rust
//! library with a C ABI. See README.md for the map of the code.
//!
//! The Rust API: [`Learner`] (Algorithm 1: TD3 + search rounds), [`Config`] (every
//! hyperparameter, one key table), the [`env::Env`] trait the host implements, and the
//! search parts in [`search`]. The C ABI (src/ffi) wraps `Learner` one to one; its
//! `tfms3_*` types exist only there.

pub mod adam;
pub mod agent;
pub mod checkpoint;
pub mod config;
pub mod env;
pub mod error;
pub mod ffi;
pub mod learner;
pub mod memory;
pub mod nn;
pub mod replay_buffer;
pub mod rng;
pub mod search;
pub mod ser;
pub mod surrogate;
pub mod td3;

pub use agent::Agent;
pub use config::Config;
pub use error::{Error, ErrorKind, Result};
pub use learner::Learner;
