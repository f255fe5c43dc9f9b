//! The prior-fitted network (PFN) that ships with tfms3.
//!
//! * [`prior`]: synthetic regression tasks shaped like search rounds (the z of a round's
//!   context and candidates, returns from random local landscapes with the noise of chaotic
//!   closed loops).
//! * [`batch`]: those tasks through the regressor's own member preprocessing, batched in the
//!   model's layout, with the curriculum and the bucket borders.
//! * [`eval`]: screening metrics (Spearman, top-1 percentile, NLL) of the PFN, the GP, ridge
//!   and a random pick on held-out prior tasks and on real candidate pools.
//! * `train` (feature `tch`): the trainer (AdamW with its own, saved moments, so that a run
//!   resumes exactly; checkpoints in the official TabPFN format).

#![warn(missing_docs)]

pub mod batch;
pub mod eval;
pub mod prior;
#[cfg(feature = "tch")]
pub mod train;
