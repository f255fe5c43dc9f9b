//! The environment as the library sees it: the host owns it, the library calls it for
//! library-driven training, evaluation and search rollouts. The C ABI's `tfms3_env`
//! (callbacks + user pointer) implements this trait in src/ffi/env.rs; tests implement it
//! directly.

use crate::error::Result;

/// One transition returned by `Env::step`.
#[derive(Clone, Copy, Debug, Default)]
pub struct StepOut {
    /// The transition's reward.
    pub reward: f64,
    /// A terminal state (no bootstrapping).
    pub terminated: bool,
    /// A time limit (bootstrapped).
    pub truncated: bool,
}

/// An environment the host implements (fixed observation and action lengths). An error
/// returned by `reset` or `step` aborts the call that made it, which reports it.
pub trait Env {
    /// Length of an observation.
    fn obs_dim(&self) -> usize;
    /// Length of an action.
    fn act_dim(&self) -> usize;
    /// Start an episode with reset seed `seed`; write the first observation.
    fn reset(&mut self, seed: u64, obs: &mut [f64]) -> Result<()>;
    /// Apply `action`; write the next observation.
    fn step(&mut self, action: &[f64], obs: &mut [f64]) -> Result<StepOut>;
}
