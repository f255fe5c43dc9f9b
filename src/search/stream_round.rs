//! A streaming round in progress (`search_mode = stream`): its machine, the candidate being
//! evaluated and the returns so far. The learner's search state holds one; `stream` runs it.
//! A leaf module (it names no search state), so that the state can hold a round and `stream`
//! can extend the state without the two importing each other.

use crate::rng::Rng;
use crate::search::search_round::RoundMachine;
use std::time::Instant;

/// A round in progress on the stream.
pub struct StreamRound {
    /// The round's number (1 = the first round of the run).
    pub index: u64,
    pub(super) machine: RoundMachine,
    pub(super) theta: Vec<f32>,
    /// The search RNG after the round's seed draws (the machine's input, for checkpoints).
    pub(super) rng_start: Rng,
    pub(super) round_seed: u64,
    pub(super) basis_crc: u32,
    /// The configuration the round started with (`Config::to_text`): a checkpoint whose
    /// config differs (edited in mid-round) cannot go on with this round.
    pub(super) cfg_text: String,
    pub(super) singular_values: Vec<f64>,
    /// J of every candidate evaluated so far.
    pub(super) ys: Vec<f64>,
    /// Evaluations (episodes or windows) of the current candidate finished so far.
    pub evals_done: u32,
    pub(super) sum: f64,
    /// Return and length of the evaluation in progress.
    pub ret: f64,
    pub len: u64,
    /// Environment steps the round has taken.
    pub steps: u64,
    pub(super) t0: Instant,
}

impl StreamRound {
    /// Index of the candidate being evaluated (0-based).
    pub fn candidate(&self) -> usize {
        self.ys.len()
    }
    /// Candidates in the round (K + T).
    pub fn candidates(&self) -> usize {
        self.machine.budget()
    }
    /// The current candidate's actor parameters theta_base + A z_i.
    pub fn theta(&self) -> &[f32] {
        &self.theta
    }
    /// Discard the evaluation in progress (it is repeated).
    pub fn restart_evaluation(&mut self) {
        self.ret = 0.0;
        self.len = 0;
    }
}
