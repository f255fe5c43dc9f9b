//! The learner's search state and how a round meets the agent: the gradient history G,
//! the search RNG, the due flag, the surrogates, the rollouts J(theta) through the env,
//! applying the result, the held-out check and the round log. The algorithm itself is
//! `search_round` (Algorithm 2); when rounds happen is `schedule`; the loop that calls
//! them is `crate::learner` (Algorithm 1).
//!
//! Decisions documented here:
//! * J(theta) = mean return of `episodes_per_candidate` deterministic episodes. With
//!   `common_seed` on (default) every candidate of a round uses the same reset seeds
//!   (common random numbers), drawn fresh per round from the search RNG; off, each
//!   rollout draws its own seeds.
//! * Applying theta*: the actor takes theta*. The target actor and the actor's Adam
//!   moments are kept: ||theta* - theta_base|| <= trust_radius (0.01 by default) is tiny
//!   compared with the parameters, the target network keeps averaging towards the new
//!   actor at rate tau (as it would after a large gradient step), and resetting the
//!   moments would make the next Adam steps behave like the first ones (full-size steps of
//!   lr in every coordinate), a bigger disturbance than the jump itself.
//! * The gradient history is kept across a round (it is refilled long before the next
//!   round: M = 10000 env steps are 5000 actor updates, Q = 64).
//! * A failing callback aborts the round: the actor and the search RNG stay as before the
//!   round; `search_env_steps` counts the steps that were spent.
//! * Measurements change nothing they measure. The held-out check (`holdout_episodes`) and
//!   the pool diagnostic (`diag_every`) draw their reset seeds from streams of their own,
//!   keyed by the round index (nothing to save in a checkpoint, no draw from the search
//!   RNG), and count their steps in counters of their own (`holdout_env_steps`,
//!   `diagnostic_env_steps`). With `accept = best` training is therefore bit-identical with
//!   them on or off. With `accept = validated` the check decides whether the actor takes
//!   theta*: it is part of the method, and its steps count in `search_env_steps`.
//! * `search_to_replay` (off by default, as in the paper) stores the K + T search rollouts'
//!   transitions in the replay buffer: real experience the paper discards. They are not
//!   training steps (`env_steps` does not count them); held-out and diagnostic episodes
//!   are never stored.

use crate::agent::Agent;
use crate::config::{json_string, Accept, Choice, Config, SurrogateKind, Variant};
use crate::env::Env;
use crate::error::{Error, ErrorKind, Result};
use crate::rng::Rng;
use crate::rollout::{self, Envs};
use crate::search::search_round::run_round_batched;
use crate::search::{GpSurrogate, GradientHistory, RoundOutcome, SearchParams, Subspace, SubspaceMethod};
use crate::ser::{Reader, Writer};
use crate::surrogate::Surrogate;
use std::io::Write as _;
use std::time::Instant;

/// What the round log adds to a `RoundOutcome`: the round's reset seed (the first of its common
/// seeds), every singular value of G (the basis' energy: `energy_fraction`), the diagnostic.
pub(crate) struct RoundExtra {
    pub(crate) round_seed: u64,
    pub(crate) singular_values: Vec<f64>,
    pub(crate) diagnostic: Option<String>,
    /// The first reset seed of the held-out check (None when it is off).
    pub(crate) holdout_seed: Option<u64>,
    /// Held-out steps of this round outside the search budget (accept = best).
    pub(crate) holdout_env_steps: u64,
    /// A measurement-only round (`crate::search::measure`): its index and its log object.
    pub(crate) measure: Option<Measure>,
}

/// What the log line of a measurement-only round adds: the index it is logged under (`round`)
/// and the `measure` object (`{"kind": "probe" | "design", ...}`).
pub(crate) struct Measure {
    pub(crate) index: u64,
    pub(crate) json: String,
}

/// Where the candidates' reset seeds come from (see the module notes on common random numbers).
#[derive(Clone, Copy)]
pub(crate) struct CandidateSeeds {
    /// The round's common reset seed.
    pub(crate) round_seed: u64,
    /// The first fresh reset seed (common seeds off).
    pub(crate) fresh_seed: u64,
    /// Episodes averaged into one J.
    pub(crate) episodes: u64,
    /// Every candidate on `round_seed, round_seed + 1, ...`.
    pub(crate) common: bool,
}

/// The first reset seed of round `round_index`'s held-out check (a stream of its own).
pub(crate) fn holdout_seed_of(cfg: &Config, round_index: u64) -> u64 {
    const HOLDOUT_STREAM: u64 = 0x686f_6c64_6f75_7421; // "holdout!"
    Rng::stream(cfg.seed ^ HOLDOUT_STREAM, round_index).next_u64() >> 1
}

/// The mean return of each of `thetas` over the same `h` reset seeds `seed, seed + 1, ...`
/// (nothing stored), and the env steps of every finished episode (also after a failure).
pub(crate) fn mean_returns(agent: &Agent, envs: &mut Envs<'_, '_>, thetas: &[&[f32]], h: u64, seed: u64) -> (Result<Vec<f64>>, u64) {
    let jobs: Vec<(usize, u64)> = (0..thetas.len()).flat_map(|k| (0..h).map(move |e| (k, seed.wrapping_add(e)))).collect();
    let batch = rollout::collect(envs.run(&agent.td3, thetas, &jobs, false));
    let means = batch.episodes.map(|eps| {
        (0..thetas.len()).map(|k| eps[k * h as usize..(k + 1) * h as usize].iter().map(|e| e.ret).sum::<f64>() / h as f64).collect()
    });
    (means, batch.steps)
}

/// Algorithm 2 with the agent's rollouts as J: each candidate's mean return over
/// `seeds.episodes` episodes, their transitions into the replay buffer when `store`. Returns
/// the outcome (or the first error) and the env steps spent, also on failure.
#[allow(clippy::too_many_arguments)]
pub(crate) fn search_with_rollouts(
    agent: &mut Agent,
    envs: &mut Envs<'_, '_>,
    params: &SearchParams,
    basis: &Subspace,
    theta_base: &[f32],
    sur: Option<&mut dyn Surrogate>,
    rng: &mut Rng,
    seeds: CandidateSeeds,
    store: bool,
) -> (Result<RoundOutcome>, u64) {
    let CandidateSeeds { round_seed, mut fresh_seed, episodes, common } = seeds;
    let mut spent = 0u64;
    let result = {
        let spent = &mut spent;
        let mut rollouts = |thetas: &[Vec<f32>]| -> Result<Vec<f64>> {
            // Each candidate's `episodes` reset seeds, in candidate order as in a
            // one-at-a-time round.
            let mut jobs = Vec::with_capacity(thetas.len() * episodes as usize);
            for k in 0..thetas.len() {
                let base = if common {
                    round_seed
                } else {
                    let s = fresh_seed;
                    fresh_seed = fresh_seed.wrapping_add(episodes);
                    s
                };
                jobs.extend((0..episodes).map(|e| (k, base.wrapping_add(e))));
            }
            let views: Vec<&[f32]> = thetas.iter().map(|t| t.as_slice()).collect();
            let batch = rollout::collect(envs.run(&agent.td3, &views, &jobs, store));
            *spent += batch.steps;
            let eps = batch.episodes?;
            let mut means = vec![0.0; thetas.len()];
            for (&(k, _), ep) in jobs.iter().zip(&eps) {
                means[k] += ep.ret;
                agent.store_transitions(&ep.transitions);
            }
            Ok(means.into_iter().map(|t| t / episodes as f64).collect())
        };
        run_round_batched(params, basis, theta_base, sur, rng, &mut rollouts)
    };
    (result, spent)
}

/// What `start_round` hands to a round.
pub(crate) struct RoundStart {
    pub(crate) basis: Subspace,
    pub(crate) params: SearchParams,
    pub(crate) theta_base: Vec<f32>,
    /// The search RNG after the round's two seed draws (the candidates come from it).
    pub(crate) rng: Rng,
    /// The round's common reset seed (rollout mode).
    pub(crate) round_seed: u64,
    /// The first fresh reset seed (rollout mode, common_seed off).
    pub(crate) fresh_seed: u64,
    pub(crate) t0: Instant,
}

/// The search half of a learner. Saved in checkpoints: the RNG, the due flag and the
/// gradient history; the log destination and the surrogates (re-conditioned from scratch
/// at every iteration) are not.
pub struct SearchState {
    /// Search candidates, the round's reset seeds and the held-out seeds.
    pub rng: Rng,
    /// Set when a search round became due and has not run yet.
    pub due: bool,
    /// The last Q actor gradients (None for variant td3: recording costs nothing then).
    pub grad_history: Option<GradientHistory>,
    /// Where each round appends its JSON line (None: no log).
    pub log_path: Option<std::path::PathBuf>,
    gp: GpSurrogate,
    tabpfn: Option<crate::search::tabpfn::TabpfnSurrogate>,
    /// The streaming round in progress (`search_mode = stream`), saved in checkpoints.
    pub stream: Option<crate::search::stream_round::StreamRound>,
}

impl SearchState {
    /// The search state of an agent with this config and actor dimension.
    pub fn new(cfg: &Config, actor_dim: usize) -> SearchState {
        // A td3 run records G only for its measurement rounds (recording changes no weight).
        let grad_history = if cfg.variant == Variant::Td3 && !cfg.measures() {
            None
        } else {
            GradientHistory::new(actor_dim, cfg.grad_window as usize, cfg.grad_stride).ok()
        };
        SearchState {
            rng: Rng::stream(cfg.seed, 4),
            due: false,
            grad_history,
            log_path: None,
            gp: GpSurrogate::default(),
            tabpfn: None,
            stream: None,
        }
    }

    /// Record the gradient of the last actor update (Algorithm 1's snapshot).
    pub fn record_gradient(&mut self, grad: &[f32]) {
        if let Some(h) = self.grad_history.as_mut() {
            // Same dimension by construction: push cannot fail.
            let _ = h.push(grad);
        }
    }

    /// Checkpoint part: the gradient history (the RNG and the due flag are written by the
    /// checkpoint itself, at their historical places in the format).
    pub fn write_history(&self, w: &mut Writer) {
        match &self.grad_history {
            None => w.u8(0),
            Some(h) => {
                w.u8(1);
                let mut b = Vec::new();
                h.write_to(&mut b);
                w.bytes(&b);
            }
        }
    }

    pub(crate) fn read_history(&mut self, r: &mut Reader, actor_dim: usize, cfg: &Config) -> Result<()> {
        self.grad_history = if r.bool()? {
            let mut b = r.bytes()?;
            let h = GradientHistory::read_from(&mut b).map_err(|e| Error::corrupt(format!("checkpoint: {}", e.message)))?;
            if h.dim() != actor_dim || h.window() != cfg.grad_window as usize || h.stride() != cfg.grad_stride {
                return Err(Error::corrupt("checkpoint: gradient history does not match the actor / grad_window / grad_stride"));
            }
            Some(h)
        } else {
            None
        };
        Ok(())
    }

    /// Load the configured surrogate's weights now (at agent creation), so that a surrogate
    /// that cannot load fails there and not at the first round, 150k steps later. Nothing to
    /// load for the GP or for variants without a surrogate.
    pub fn prepare_surrogate(&mut self, cfg: &Config) -> Result<()> {
        let needs = SearchParams::from_config(cfg).needs_surrogate() || cfg.measures();
        // The round designs' pfn picker is the shipped PFN when the config's surrogate is gp.
        let mut pc;
        let cfg = if cfg.surrogate == SurrogateKind::Gp && !cfg.design_steps.is_empty() {
            pc = cfg.clone();
            pc.surrogate = SurrogateKind::Pfn;
            &pc
        } else {
            cfg
        };
        if needs && cfg.surrogate != SurrogateKind::Gp && self.tabpfn.is_none() {
            self.tabpfn = Some(crate::search::tabpfn::TabpfnSurrogate::load(cfg).map_err(|e| {
                Error::new(
                    e.kind,
                    format!(
                        "surrogate = {}: {} (or set surrogate = pfn for the PFN shipped with tfms3, or gp)",
                        cfg.surrogate.name(),
                        e.message
                    ),
                )
            })?);
        }
        Ok(())
    }

    /// The weights the TabPFN-architecture surrogate runs on (None for the GP / no surrogate).
    pub fn weights(&self) -> Option<&crate::search::tabpfn::WeightsInfo> {
        self.tabpfn.as_ref().map(|t| &t.weights)
    }

    pub(crate) fn surrogate_for(&mut self, cfg: &Config) -> Result<&mut dyn Surrogate> {
        self.surrogate(cfg)
    }

    /// Log a round that could not run (too few snapshots), as `{"env_step", "skipped"}`.
    pub(crate) fn log_skip(&self, agent: &Agent, why: &str) {
        let line = format!("{{\"env_step\":{},\"skipped\":{}}}\n", agent.stats.env_steps, json_string(why));
        let _ = self.append_log(&line);
    }

    fn surrogate(&mut self, cfg: &Config) -> Result<&mut dyn Surrogate> {
        match cfg.surrogate {
            SurrogateKind::Gp => Ok(&mut self.gp),
            SurrogateKind::Tabpfn | SurrogateKind::Pfn => {
                self.prepare_surrogate(cfg)?;
                Ok(self.tabpfn.as_mut().expect("prepared"))
            }
        }
    }

    /// What every round starts from (both modes): the checks, the basis of G, theta_base and
    /// the search RNG after the round's seed draws. Changes nothing but the due flag (cleared
    /// when the round cannot run yet).
    pub(crate) fn start_round(&mut self, agent: &Agent) -> Result<RoundStart> {
        let cfg = &agent.cfg;
        if cfg.variant == Variant::Td3 {
            return Err(Error::state("variant td3 has no search round (set variant to tfms3, oneshot or random)"));
        }
        let q = cfg.grad_window as usize;
        let have = self.grad_history.as_ref().map_or(0, |h| h.len());
        if have < q {
            // Not possible at this step: the due flag is cleared (the next due step sets it).
            self.due = false;
            return Err(Error::state(format!(
                "a search round needs grad_window = {q} actor-gradient snapshots, {have} recorded so far \
                 (actor updates start after start_steps = {} env steps, one every policy_delay = {} updates)",
                cfg.start_steps, cfg.policy_delay
            )));
        }
        if cfg.accept == Accept::Validated && cfg.holdout_episodes == 0 {
            return Err(Error::invalid("accept = validated needs holdout_episodes > 0"));
        }
        let t0 = Instant::now();
        let basis = Subspace::from_history_join(
            self.grad_history.as_ref().unwrap(),
            cfg.subspace_rank as usize,
            SubspaceMethod::Gram,
            &agent.td3.join(),
        )?;
        let mut rng = self.rng.clone();
        let round_seed = rng.next_u64() >> 1;
        let fresh_seed = rng.next_u64() >> 1;
        Ok(RoundStart {
            basis,
            params: SearchParams::from_config(cfg),
            theta_base: agent.td3.actor.clone(),
            rng,
            round_seed,
            fresh_seed,
            t0,
        })
    }

    /// The end of every round (both modes): the accept rule, theta* into the actor, the
    /// search RNG, the counters, the due flag and the log line.
    pub(crate) fn commit_round(
        &mut self,
        agent: &mut Agent,
        outcome: &mut RoundOutcome,
        rng: Rng,
        t0: Instant,
        extra: &RoundExtra,
    ) -> Result<()> {
        let accepted = match agent.cfg.accept {
            Accept::Validated => matches!((outcome.holdout_base, outcome.holdout_best), (Some(b), Some(s)) if s > b),
            Accept::Best => true,
        };
        outcome.accepted = Some(accepted);
        // The log line first: if it cannot be written the round fails and changes nothing but
        // the steps it spent (the header's promise for a failed call).
        agent.stats.search_rounds += 1;
        let wall = t0.elapsed().as_secs_f64();
        if let Err(e) = self.log(agent, outcome, wall, extra) {
            agent.stats.search_rounds -= 1;
            return Err(e);
        }
        if accepted {
            agent.td3.actor.copy_from_slice(&outcome.theta_star);
        }
        self.rng = rng;
        self.due = false;
        Ok(())
    }

    /// Run one round now (Algorithm 2 with the agent's rollouts as J).
    pub fn run_round(&mut self, agent: &mut Agent, env: &mut dyn Env) -> Result<RoundOutcome> {
        self.run_round_on(agent, &mut Envs::One(env))
    }

    /// [`run_round`](Self::run_round) with its rollouts on one or several env instances
    /// (`crate::rollout`): the initial context, the episodes of one candidate, the held-out
    /// check and the pool diagnostic run concurrently; every result is the same as on one env.
    pub fn run_round_on(&mut self, agent: &mut Agent, envs: &mut Envs<'_, '_>) -> Result<RoundOutcome> {
        let cfg = agent.cfg.clone();
        if cfg.search_mode == crate::config::SearchMode::Stream {
            return Err(Error::state(
                "search_mode = stream: rounds run on the tfms3_step stream itself (one candidate per episode); \
                 tfms3_search_round needs search_mode = rollout",
            ));
        }
        envs.check(&|e| agent.check_env(e))?;
        let RoundStart { basis, params, theta_base, mut rng, round_seed, fresh_seed, t0 } = self.start_round(agent)?;
        let steps_before = agent.stats.search_env_steps;
        let sur: Option<&mut dyn Surrogate> = if params.needs_surrogate() { Some(self.surrogate(&cfg)?) } else { None };
        let seeds = CandidateSeeds { round_seed, fresh_seed, episodes: cfg.episodes_per_candidate as u64, common: cfg.common_seed };

        // On failure the search RNG and the actor stay as they were; the steps spent count.
        let fail = |agent: &mut Agent, spent: u64, e: Error| {
            agent.stats.search_env_steps = steps_before + spent;
            Err(e)
        };
        let (result, mut spent) =
            search_with_rollouts(agent, envs, &params, &basis, &theta_base, sur, &mut rng, seeds, cfg.search_to_replay);
        let mut outcome = match result {
            Ok(o) => o,
            Err(e) => return fail(agent, spent, e),
        };

        // Held-out check: theta_base and theta* on the same H fresh reset seeds, from a stream
        // of its own keyed by the round index (see the module notes). Its steps are search
        // steps only when it decides the round (accept = validated).
        let round_index = agent.stats.search_rounds + 1;
        let h = cfg.holdout_episodes as u64;
        let mut holdout_seed = None;
        let mut measured = 0u64;
        if h > 0 {
            let hold_seed = holdout_seed_of(&cfg, round_index);
            holdout_seed = Some(hold_seed);
            let (means, steps) = mean_returns(agent, envs, &[&theta_base, &outcome.theta_star], h, hold_seed);
            if cfg.accept == Accept::Validated {
                spent += steps;
            } else {
                measured += steps;
            }
            agent.stats.holdout_env_steps += measured;
            match means {
                Ok(m) => {
                    outcome.holdout_base = Some(m[0]);
                    outcome.holdout_best = Some(m[1]);
                }
                Err(e) => return fail(agent, spent, e),
            }
        }
        // Pool diagnostic (diag_every): the screened candidates' true returns (own stream,
        // own counter: see the module notes).
        let diagnostic = match (&outcome.screened, cfg.diag_every) {
            (Some(sc), k) if k > 0 && round_index.is_multiple_of(k as u64) => {
                match crate::search::pool_diagnostic::diagnostic(agent, envs, &cfg, &basis, &theta_base, sc, round_seed, round_index) {
                    Ok(d) => Some(d),
                    Err(e) => return fail(agent, spent, e),
                }
            }
            _ => None,
        };
        outcome.env_steps = spent;
        agent.stats.search_env_steps = steps_before + spent;
        let extra = RoundExtra {
            round_seed,
            singular_values: basis.all_singular_values().to_vec(),
            diagnostic,
            holdout_seed,
            holdout_env_steps: measured,
            measure: None,
        };
        self.commit_round(agent, &mut outcome, rng, t0, &extra)?;
        Ok(outcome)
    }

    /// Append one line (with its newline) to the round log, if there is one.
    pub(crate) fn append_log_line(&self, line: &str) -> Result<()> {
        self.append_log(line)
    }

    fn append_log(&self, line: &str) -> Result<()> {
        let Some(path) = &self.log_path else { return Ok(()) };
        // Never a FIFO (a reader-less one would block the round's end forever) or a device.
        let mut f = crate::files::open_append(path, "search log")?;
        f.write_all(line.as_bytes()).map_err(|e| Error::io(format!("search log {}: {e}", path.display())))
    }

    pub(crate) fn log(&self, agent: &Agent, outcome: &RoundOutcome, wall: f64, extra: &RoundExtra) -> Result<()> {
        if self.log_path.is_none() {
            return Ok(());
        }
        let mut line = outcome.to_json_line(agent.stats.env_steps);
        if line.ends_with('}') {
            line.pop();
            line.push_str(&format!(
                ",\"round\":{},\"round_env_steps\":{},\"train_env_steps\":{},\"search_env_steps\":{},\
                 \"episodes_per_candidate\":{},\"common_seed\":{},\"wall_s\":{wall:?},\"round_seed\":{},\
                 \"singular_values\":[{}],\"diagnostic_env_steps\":{},\"holdout_seed\":{},\"holdout_episodes\":{},\
                 \"round_holdout_env_steps\":{},\"holdout_env_steps\":{},\"accept\":{},\"search_to_replay\":{},\"search_mode\":{},\
                 \"weights\":{},\"diagnostic\":{},\"measure\":{}}}",
                extra.measure.as_ref().map_or(agent.stats.search_rounds, |m| m.index),
                outcome.env_steps,
                agent.stats.env_steps,
                agent.stats.search_env_steps,
                agent.cfg.episodes_per_candidate,
                agent.cfg.common_seed,
                extra.round_seed,
                extra.singular_values.iter().map(|v| format!("{v:?}")).collect::<Vec<_>>().join(","),
                agent.stats.diagnostic_env_steps,
                extra.holdout_seed.map_or_else(|| "null".to_string(), |s| s.to_string()),
                agent.cfg.holdout_episodes,
                extra.holdout_env_steps,
                agent.stats.holdout_env_steps,
                json_string(agent.cfg.accept.name()),
                agent.cfg.search_to_replay,
                json_string(agent.cfg.search_mode.name()),
                self.weights().map_or_else(|| "null".to_string(), |w| w.to_json()),
                extra.diagnostic.as_deref().unwrap_or("null"),
                extra.measure.as_ref().map_or_else(|| "null".to_string(), |m| m.json.clone()),
            ));
        }
        line.push('\n');
        self.append_log(&line)
    }

    /// Run the round that is due (library-driven mode). Too few gradient snapshots: the
    /// round is skipped (logged), training goes on.
    pub fn run_due_round(&mut self, agent: &mut Agent, envs: &mut Envs<'_, '_>) -> Result<()> {
        match self.run_round_on(agent, envs) {
            Ok(_) => Ok(()),
            Err(e) if e.kind == ErrorKind::InvalidState => {
                self.due = false;
                let line = format!("{{\"env_step\":{},\"skipped\":{}}}\n", agent.stats.env_steps, json_string(&e.message));
                let _ = self.append_log(&line);
                Ok(())
            }
            Err(e) => Err(e),
        }
    }
}
