//! The TFM-S3 search (Section III of the paper, Algorithms 1-2):
//!
//! * `gradient_history` ([`GradientHistory`]): ring buffer of the last Q actor-gradient snapshots (G);
//! * `subspace` ([`Subspace`]): the orthonormal basis A of G's top-r left singular vectors, theta_base + A z;
//! * [`sampler`]: GaussianSample(z_s, P) and the initial context (z = 0 first);
//! * [`gp`]: a Gaussian-process [`crate::surrogate::Surrogate`] (ARD Matérn-5/2);
//! * [`tabpfn`]: the TabPFN v2 regressor (crate `tabpfn-v2`) as a [`crate::surrogate::Surrogate`];
//! * `search_round` ([`run_round`]): one round of Algorithm 2 over a rollout closure, its variants and log
//!   (needs no agent and no environment);
//! * [`schedule`]: when rounds happen (Algorithm 1);
//! * `state` ([`SearchState`]): the learner's search state, and a round run against the agent's rollouts;
//! * `measure`: rounds that only measure (a td3 trial's probe rounds, the round designs at fixed
//!   steps); they never change training;
//! * `pool_diagnostic`: the ground truth of a round's screened pool and its signal floor (a leaf
//!   that the state's rounds and the measurement rounds both call);
//! * `stream`: a round on the live `tfms3_step` stream (`search_mode = stream`), one
//!   candidate per episode, for hosts with a single plant; `stream_round` holds the round in
//!   progress (a leaf, so that `state` holds one without importing `stream`).

// Public: the GP (and its Cholesky factorization, which crates/pfn's prior and baselines
// share), the sampler, the schedule and the TabPFN surrogate with its input limits. The
// other modules are reached through the re-exports below.
pub mod gp;
mod gradient_history;
pub(crate) mod measure;
pub mod sampler;
pub(crate) mod pool_diagnostic;
pub mod schedule;
mod search_round;
mod state;
pub(crate) mod stream;
pub(crate) mod stream_round;
mod subspace;
pub mod tabpfn;
pub(crate) mod tabpfn_limits;

pub use gp::GpSurrogate;
pub use gradient_history::GradientHistory;
pub use sampler::GaussianSampler;
pub use search_round::{run_round, IterationRecord, RoundOutcome, RoundTimes, SearchParams};
pub use state::SearchState;
pub use subspace::{Subspace, SubspaceMethod};
