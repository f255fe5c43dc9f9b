//! Streaming search (`search_mode = stream`): a search round on the live stream of
//! `tfms3_step`, for hosts with one plant that cannot be cloned or reset at will (an FMI
//! co-simulation, a robot, a simulator owned by another tool).
//!
//! ```text
//! round due (schedule)         -> wait for the end of the training episode
//!                                 (stream_window = W > 0: start at once)
//! begin                        -> G's basis, theta_base, the round's RNG: as in rollout mode,
//!                                 so the candidates are the same
//! for each candidate i < K + T: act with theta_base + A z_i, deterministically, for
//!                                 episodes_per_candidate episodes (or W-step windows);
//!                                 J(z_i) = mean return; the surrogate proposes z_{i+1} at
//!                                 the boundary (fit + predict there)
//! end                          -> theta* (best J) into the actor, log line, training resumes
//! ```
//!
//! Rules, each a key with its default:
//! * the actor stays fixed during a round (theta_base is what the candidates perturb);
//! * `stream_critic_updates` (off): the critics keep training on the stream, or all updates
//!   pause (as in rollout mode, where a round happens between two training steps);
//! * `stream_store` (on): candidate transitions are real experience and go into the replay
//!   buffer (rollout mode's `search_to_replay` is off by default, as in the paper);
//! * candidate steps are search steps (`search_env_steps`), not training steps, so the
//!   schedule, the budget and the accounting are those of rollout mode.
//!
//! Windows (`stream_window` = W): for long or continuing tasks a candidate is evaluated on W
//! consecutive steps from wherever the plant is, not from a reset: J is a partial return, its
//! start state is the previous candidate's end state (more noise, and a transient that the
//! candidate did not cause), and it does not see the end of an episode. A window ends after W
//! steps or at a termination (a fall ends it, with the return so far); a truncation does not
//! end it (the window continues in the next episode).
//!
//! `tfms3_episode_reset` during a candidate evaluation discards that evaluation; it is
//! repeated. Checkpoints hold a round in progress by its inputs and the returns reported so
//! far: the machine is deterministic, so loading replays them (refitting the surrogate) and
//! goes on exactly where it was. The basis is recomputed from the gradient history (unchanged
//! during a round: the actor is not updated) and checked against a checksum.

use crate::agent::Agent;
use crate::config::{Choice, Config};
use crate::error::{Error, ErrorKind, Result};
use crate::rng::Rng;
use crate::search::search_round::RoundMachine;
use crate::search::state::{RoundExtra, RoundStart};
use crate::search::stream_round::StreamRound;
use crate::search::{RoundOutcome, SearchParams, SearchState, Subspace, SubspaceMethod};
use crate::ser::{Reader, Writer};
use std::time::Instant;

fn basis_crc(b: &Subspace) -> u32 {
    let mut h = crc32fast::Hasher::new();
    for v in b.basis() {
        h.update(&v.to_le_bytes());
    }
    h.finalize()
}

impl SearchState {
    /// Begin a streaming round now. Ok(false) when it cannot run yet (too few gradient
    /// snapshots): the due flag is cleared and the skip logged, as in rollout mode.
    pub fn begin_stream_round(&mut self, agent: &Agent) -> Result<bool> {
        let st = match self.start_round(agent) {
            Ok(s) => s,
            Err(e) if e.kind == ErrorKind::InvalidState => {
                self.due = false;
                self.log_skip(agent, &e.message);
                return Ok(false);
            }
            Err(e) => return Err(e),
        };
        let RoundStart { basis, params, theta_base, rng, round_seed, fresh_seed: _, t0 } = st;
        let sr = self.stream_machine(agent, &params, basis, &theta_base, rng, round_seed, &[], t0)?;
        self.stream = Some(sr);
        self.due = false;
        Ok(true)
    }

    /// A machine at the start of its round, the first `ys` replayed, positioned on the next
    /// candidate.
    #[allow(clippy::too_many_arguments)]
    fn stream_machine(
        &mut self,
        agent: &Agent,
        params: &SearchParams,
        basis: Subspace,
        theta_base: &[f32],
        rng: Rng,
        round_seed: u64,
        ys: &[f64],
        t0: Instant,
    ) -> Result<StreamRound> {
        let cfg = agent.cfg.clone();
        let basis_crc = basis_crc(&basis);
        let singular_values = basis.all_singular_values().to_vec();
        let mut machine = RoundMachine::new(params, basis, theta_base, rng.clone())?;
        let needs = params.needs_surrogate();
        for &y in ys {
            let sur = if needs { Some(self.surrogate_for(&cfg)?) } else { None };
            machine.next_candidate(sur)?.ok_or_else(|| Error::corrupt("stream round: more returns than candidates"))?;
            machine.report(y)?;
        }
        let sur = if needs { Some(self.surrogate_for(&cfg)?) } else { None };
        let theta = machine
            .next_candidate(sur)?
            .ok_or_else(|| Error::corrupt("stream round: no candidate left to evaluate"))?
            .to_vec();
        Ok(StreamRound {
            index: agent.stats.search_rounds + 1,
            machine,
            theta,
            rng_start: rng,
            round_seed,
            basis_crc,
            cfg_text: cfg.to_text(),
            singular_values,
            ys: ys.to_vec(),
            evals_done: 0,
            sum: 0.0,
            ret: 0.0,
            len: 0,
            steps: 0,
            t0,
        })
    }

    /// One evaluation (episode or window) of the current candidate has ended (its return is
    /// in `ret`). After `episodes_per_candidate` of them the candidate's J is reported and the
    /// surrogate proposes the next; after the last candidate the round ends (theta*, log).
    /// Returns Some(outcome) when the round ended. A failure abandons the round (the actor
    /// stays theta_base; the steps spent stay counted).
    pub fn stream_evaluation_done(&mut self, agent: &mut Agent) -> Result<Option<RoundOutcome>> {
        let mut sr = self.stream.take().expect("a stream round in progress");
        sr.sum += sr.ret;
        sr.evals_done += 1;
        sr.restart_evaluation();
        let e = agent.cfg.episodes_per_candidate;
        if sr.evals_done < e {
            self.stream = Some(sr);
            return Ok(None);
        }
        let j = sr.sum / e as f64;
        sr.sum = 0.0;
        sr.evals_done = 0;
        sr.machine.report(j)?;
        sr.ys.push(j);
        let cfg = agent.cfg.clone();
        let sur = if SearchParams::from_config(&cfg).needs_surrogate() { Some(self.surrogate_for(&cfg)?) } else { None };
        if let Some(theta) = sr.machine.next_candidate(sur)? {
            sr.theta = theta.to_vec();
            self.stream = Some(sr);
            return Ok(None);
        }
        let StreamRound { machine, round_seed, singular_values, steps, t0, .. } = sr;
        let (mut outcome, rng) = machine.finish()?;
        outcome.env_steps = steps;
        let extra = RoundExtra { round_seed, singular_values, diagnostic: None, holdout_seed: None, holdout_env_steps: 0, measure: None };
        self.commit_round(agent, &mut outcome, rng, t0, &extra)?;
        Ok(Some(outcome))
    }

    /// Checkpoint part (format version 4; 5 adds the round's configuration): the round in
    /// progress, if any.
    pub fn write_stream(&self, w: &mut Writer) {
        match &self.stream {
            None => w.u8(0),
            Some(sr) => {
                w.u8(1);
                w.u64(sr.index);
                w.u64(sr.round_seed);
                let mut b = Vec::new();
                sr.rng_start.write_to(&mut b);
                w.bytes(&b);
                w.u32(sr.basis_crc);
                w.f64s(&sr.ys);
                w.u32(sr.evals_done);
                w.f64(sr.sum);
                w.f64(sr.ret);
                w.u64(sr.len);
                w.u64(sr.steps);
                w.str(&sr.cfg_text);
            }
        }
    }

    /// Read `write_stream`'s part and rebuild the round by replaying its returns.
    /// Everything is checked against the rest of the file: the counters, the returns (finite
    /// and within the surrogates' 32-bit range), the mode, and (version 5) the round's
    /// configuration against the checkpoint's, naming the first key that differs.
    pub fn read_stream(&mut self, r: &mut Reader, agent: &Agent, cfg: &Config, version: u32) -> Result<()> {
        self.stream = None;
        if !r.bool()? {
            return Ok(());
        }
        let bad = |m: &str| Error::corrupt(format!("checkpoint: stream round: {m}"));
        let index = r.u64()?;
        let round_seed = r.u64()?;
        let mut b = r.bytes()?;
        let rng = Rng::read_from(&mut b)?;
        let crc = r.u32()?;
        let ys = r.f64s()?;
        let evals_done = r.u32()?;
        let sum = r.f64()?;
        let ret = r.f64()?;
        let len = r.u64()?;
        let steps = r.u64()?;
        let round_cfg = if version >= 5 { Some(r.str()?) } else { None };
        if cfg.search_mode != crate::config::SearchMode::Stream {
            return Err(bad(&format!(
                "a stream round in progress, but the checkpoint's search_mode is {}",
                cfg.search_mode.name()
            )));
        }
        if let Some(text) = &round_cfg {
            let mut started = Config::default();
            for line in text.lines() {
                started.set_pair(line).map_err(|e| bad(&format!("its configuration: {}", e.message)))?;
            }
            for k in crate::config::KEYS {
                let (a, b) = (started.get(k.name)?, cfg.get(k.name)?);
                if a != b {
                    return Err(bad(&format!(
                        "the round started with {} = {a}, the checkpoint's configuration has {b}: it cannot go on",
                        k.name
                    )));
                }
            }
        }
        let params = SearchParams::from_config(cfg);
        if index != agent.stats.search_rounds + 1 || ys.len() >= params.budget() || evals_done >= cfg.episodes_per_candidate {
            return Err(bad("counters out of range"));
        }
        // The surrogates fit the returns as 32-bit floats: a return beyond that range (1e308 is
        // finite) would only fail the round later.
        let in_range = |v: f64| crate::error::f32_finite(v);
        if !(ys.iter().all(|y| in_range(*y)) && in_range(sum) && in_range(ret)) {
            return Err(bad("a return that is not finite as a 32-bit float (|x| <= 3.4e38)"));
        }
        if steps > agent.stats.search_env_steps {
            return Err(bad("more round steps than search steps"));
        }
        let hist = self.grad_history.as_ref().ok_or_else(|| bad("no gradient history"))?;
        let basis = Subspace::from_history_join(hist, cfg.subspace_rank as usize, SubspaceMethod::Gram, &agent.td3.join())?;
        if basis_crc(&basis) != crc {
            return Err(Error::corrupt(
                "checkpoint: stream round: the subspace recomputed from the gradient history differs from the one \
                 the round started with (a checkpoint from another build or CPU path?)",
            ));
        }
        let theta_base = agent.td3.actor.clone();
        let mut sr = self.stream_machine(agent, &params, basis, &theta_base, rng, round_seed, &ys, Instant::now())?;
        sr.index = index;
        sr.evals_done = evals_done;
        sr.sum = sum;
        sr.ret = ret;
        sr.len = len;
        sr.steps = steps;
        self.stream = Some(sr);
        Ok(())
    }
}
