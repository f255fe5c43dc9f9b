//! The prior-fitted network (PFN) that ships with tfms3.
//!
//! * [`prior`]: synthetic regression tasks shaped like search rounds (the z of a round's
//!   context and candidates, returns from random local landscapes with the noise of chaotic
//!   closed loops).

pub mod prior;
