//! tfms3: TD3 with Tabular-Foundation-Model-guided Subspace Search (TFM-S3), as a Rust
//! library with a C ABI. See README.md for the map of the code.
//!
//! The Rust API: [`Learner`] (Algorithm 1: TD3 + search rounds), [`Config`] (every
//! hyperparameter, one key table), the [`env::Env`] trait the host implements, and the
//! search parts in [`search`]. The C ABI (src/ffi) wraps `Learner` one to one; its
//! `tfms3_*` types exist only there.

#![warn(missing_docs)]

// The public Rust API: the learner and its configuration, the environment trait, errors,
// checkpoints, the search parts (subspace, sampler, surrogates, a round of Algorithm 2) and
// the deterministic RNG they draw from (crates/pfn draws its prior tasks with it).
pub mod checkpoint;
pub mod config;
pub mod env;
pub mod error;
pub mod rng;
pub mod rollout;
pub mod search;
pub mod surrogate;

// Implementation details. Their types stay reachable through `Learner`'s fields (the
// white-box tests in tests/ inspect networks, optimizer moments and the buffer), but their
// paths are not part of the API.
mod adam;
mod agent;
mod files;
mod join;
mod learner;
mod memory;
mod nn;
mod replay_buffer;
mod ser;
mod td3;

/// The C ABI (`tfms3_*`, the header include/tfms3.h is generated from this module).
///
/// Not part of the Rust API: public only so that the tests of the C ABI in tests/ can call
/// it from Rust and the `tfms3` CLI can share its argument checks; it may change in any
/// release. The `#[no_mangle] extern "C"` functions are exported from the cdylib and the
/// staticlib whatever the module's visibility.
#[doc(hidden)]
pub mod ffi;

pub use agent::{Agent, EpisodeInfo, Stats};
pub use config::Config;
pub use env::{Env, StepOut};
pub use error::{Error, ErrorKind, Result};
pub use learner::Learner;

/// Not part of the supported API: internal helpers that the `tfms3` CLI and the white-box
/// tests in tests/ use (the same arrangement as `tabpfn_v2::internals`). They may change in
/// any release.
#[doc(hidden)]
pub mod internals {
    pub use crate::error::check_regular_file;
    pub use crate::files::check_writable;
    pub use crate::memory::bytes_needed;
}
