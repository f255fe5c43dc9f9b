//! The agent side of the TFM-S3 search: the gradient-history hook, the rollouts J(theta)
//! through the env callbacks, the surrogate choice, applying the result, the held-out
//! check and the round log. The algorithm itself is `search::search_round`.
//!
//! Decisions documented here:
//! * J(theta) = mean return of `episodes_per_candidate` deterministic episodes. With
//!   `common_seed` on (default) every candidate of a round uses the same reset seeds
//!   (common random numbers), drawn fresh per round from the agent's search RNG; off, each
//!   rollout draws its own seeds.
//! * Applying theta*: the actor takes theta*. The target actor and the actor's Adam
//!   moments are kept: ||theta* - theta_base|| <= trust_radius (0.01 by default) is tiny
//!   compared with the parameters, the target network keeps averaging towards the new
//!   actor at rate tau (as it would after a large gradient step), and resetting the
//!   moments would make the next Adam steps behave like the first ones (full-size steps of
//!   lr in every coordinate), a bigger disturbance than the jump itself.
//! * The gradient history is kept across a round (it is refilled long before the next
//!   round: M = 10000 env steps are 5000 actor updates, Q = 64).
//! * A failing callback aborts the round: the actor and every RNG stay as before the round;
//!   `search_env_steps` counts the steps that were spent.

use crate::agent::Agent;
use crate::config::{TFMS3_ACCEPT_VALIDATED, TFMS3_SURROGATE_GP, TFMS3_SURROGATE_TABPFN, TFMS3_VARIANT_TD3};
use crate::env::Env;
use crate::error::{tfms3_status, Error, Result};
use crate::ffi::search::tfms3_search_result;
use crate::search::{run_round, GpSurrogate, GradientHistory, RoundOutcome, SearchParams, Subspace, SubspaceMethod};
use crate::ser::{Reader, Writer};
use crate::surrogate::Surrogate;
use std::io::Write as _;
use std::time::Instant;

/// The gradient history an agent with this config keeps (None for plain TD3).
pub fn new_history(agent_dim: usize, cfg: &crate::config::Config) -> Option<GradientHistory> {
    if cfg.variant == TFMS3_VARIANT_TD3 {
        return None;
    }
    GradientHistory::new(agent_dim, cfg.grad_window as usize, cfg.grad_stride).ok()
}

/// Search state saved in checkpoints: the gradient history.
pub fn write_state(agent: &Agent, w: &mut Writer) {
    match &agent.grad_history {
        None => w.u8(0),
        Some(h) => {
            w.u8(1);
            let mut b = Vec::new();
            h.write_to(&mut b);
            w.bytes(&b);
        }
    }
}

pub fn read_state(agent: &mut Agent, r: &mut Reader) -> Result<()> {
    agent.grad_history = if r.bool()? {
        let mut b = r.bytes()?;
        let h = GradientHistory::read_from(&mut b).map_err(|e| Error::corrupt(format!("checkpoint: {}", e.message)))?;
        if h.dim() != agent.td3.actor_dim() || h.window() != agent.cfg.grad_window as usize {
            return Err(Error::corrupt("checkpoint: gradient history does not match the actor / grad_window"));
        }
        Some(h)
    } else {
        None
    };
    Ok(())
}

/// Per-agent search state that is not part of the checkpoint (log destination, the
/// surrogates, which are re-conditioned from scratch every iteration).
#[derive(Default)]
pub struct SearchState {
    pub log_path: Option<std::path::PathBuf>,
    gp: GpSurrogate,
    tabpfn: Option<tabpfn_v2::TabPfnRegressor>,
}

impl SearchState {
    pub fn new(_agent: &Agent) -> SearchState {
        SearchState::default()
    }

    fn surrogate(&mut self, agent: &Agent) -> Result<&mut dyn Surrogate> {
        match agent.cfg.surrogate {
            TFMS3_SURROGATE_GP => Ok(&mut self.gp),
            TFMS3_SURROGATE_TABPFN => {
                if self.tabpfn.is_none() {
                    // Loaded once per agent (about 44 MB); the regressor is re-fitted on the
                    // context at every iteration. random_state = 0 as in the official defaults.
                    let explicit = agent.cfg.tabpfn_model_path().map(std::path::PathBuf::from);
                    let path = tabpfn_v2::weights::resolve_model_path(explicit.as_deref())?;
                    let model = std::sync::Arc::new(tabpfn_v2::TabPfnModel::load(&path)?);
                    let rc = tabpfn_v2::RegressorConfig {
                        n_estimators: agent.cfg.tabpfn_n_estimators as usize,
                        n_threads: agent.cfg.tabpfn_threads as usize,
                        ..Default::default()
                    };
                    self.tabpfn = Some(tabpfn_v2::TabPfnRegressor::new(model, rc));
                }
                Ok(self.tabpfn.as_mut().unwrap())
            }
            s => Err(Error::invalid(format!("surrogate: unknown value {s}"))),
        }
    }

    /// Run one round now (co-simulation mode, or on request).
    pub fn run_round(&mut self, agent: &mut Agent, env: &mut dyn Env) -> Result<tfms3_search_result> {
        let cfg = agent.cfg;
        if cfg.variant == TFMS3_VARIANT_TD3 {
            return Err(Error::state("variant td3 has no search round (set variant to tfms3, oneshot or random)"));
        }
        let q = cfg.grad_window as usize;
        let have = agent.grad_history.as_ref().map_or(0, |h| h.len());
        if have < q {
            // Not possible at this step: the due flag is cleared (the next due step sets it).
            agent.search_due = false;
            return Err(Error::state(format!(
                "a search round needs grad_window = {q} actor-gradient snapshots, {have} recorded so far \
                 (actor updates start after start_steps = {} env steps, one every policy_delay = {} updates)",
                cfg.start_steps, cfg.policy_delay
            )));
        }
        if cfg.accept == TFMS3_ACCEPT_VALIDATED && cfg.holdout_episodes == 0 {
            return Err(Error::invalid("accept = validated needs holdout_episodes > 0"));
        }
        let t0 = Instant::now();
        let basis = Subspace::from_history(agent.grad_history.as_ref().unwrap(), cfg.subspace_rank as usize, SubspaceMethod::Gram)?;
        let params = SearchParams::from_config(&cfg);
        let theta_base = agent.td3.actor.clone();
        let saved_rng = agent.rng_search.clone();
        let mut rng = agent.rng_search.clone();
        let episodes = cfg.episodes_per_candidate as u64;
        let round_seed = rng.next_u64() >> 1;
        let mut fresh_seed = rng.next_u64() >> 1;
        let common = cfg.common_seed != 0;
        let steps_before = agent.stats.search_env_steps;
        let needs_surrogate = params.needs_surrogate();
        let sur: Option<&mut dyn Surrogate> = if needs_surrogate { Some(self.surrogate(agent)?) } else { None };

        let mut spent = 0u64;
        let result = {
            let agent_ref: &mut Agent = agent;
            let mut rollout = |theta: &[f32]| -> Result<f64> {
                let base = if common {
                    round_seed
                } else {
                    let s = fresh_seed;
                    fresh_seed = fresh_seed.wrapping_add(episodes);
                    s
                };
                let mut total = 0.0;
                for e in 0..episodes {
                    let (ret, steps) = agent_ref.rollout(env, theta, base.wrapping_add(e))?;
                    spent += steps;
                    total += ret;
                }
                Ok(total / episodes as f64)
            };
            run_round(&params, &basis, &theta_base, sur, &mut rng, &mut rollout)
        };
        let mut outcome = match result {
            Ok(o) => o,
            Err(e) => {
                agent.stats.search_env_steps = steps_before + spent;
                agent.rng_search = saved_rng;
                return Err(e);
            }
        };

        // Held-out check: theta_base and theta* on the same H fresh reset seeds.
        let h = cfg.holdout_episodes as u64;
        if h > 0 {
            let hold_seed = rng.next_u64() >> 1;
            let mut mean = |agent: &mut Agent, theta: &[f32], spent: &mut u64| -> Result<f64> {
                let mut s = 0.0;
                for e in 0..h {
                    let (ret, steps) = agent.rollout(env, theta, hold_seed.wrapping_add(e))?;
                    *spent += steps;
                    s += ret;
                }
                Ok(s / h as f64)
            };
            let hb = mean(agent, &theta_base, &mut spent);
            let hs = hb.and_then(|hb| Ok((hb, mean(agent, &outcome.theta_star.clone(), &mut spent)?)));
            match hs {
                Ok((hb, hs)) => {
                    outcome.holdout_base = Some(hb);
                    outcome.holdout_best = Some(hs);
                }
                Err(e) => {
                    agent.stats.search_env_steps = steps_before + spent;
                    agent.rng_search = saved_rng;
                    return Err(e);
                }
            }
        }
        let accepted = if cfg.accept == TFMS3_ACCEPT_VALIDATED {
            match (outcome.holdout_base, outcome.holdout_best) {
                (Some(b), Some(s)) => s > b,
                _ => false,
            }
        } else {
            true
        };
        outcome.accepted = Some(accepted);
        if accepted {
            agent.td3.actor.copy_from_slice(&outcome.theta_star);
        }
        agent.rng_search = rng;
        agent.stats.search_env_steps = steps_before + spent;
        agent.stats.search_rounds += 1;
        agent.search_due = false;
        let wall = t0.elapsed().as_secs_f64();
        self.log(agent, &outcome, spent, wall)?;
        Ok(tfms3_search_result {
            base_return: outcome.base_return.unwrap_or(f64::NAN),
            y0: outcome.y0.unwrap_or(f64::NAN),
            best_return: outcome.y_best.unwrap_or(f64::NAN),
            accepted,
            rollouts: outcome.rollouts as u32,
            env_steps: spent,
            holdout_base: outcome.holdout_base.unwrap_or(f64::NAN),
            holdout_best: outcome.holdout_best.unwrap_or(f64::NAN),
            rank: outcome.rank as u32,
        })
    }

    fn log(&self, agent: &Agent, outcome: &RoundOutcome, spent: u64, wall: f64) -> Result<()> {
        let Some(path) = &self.log_path else { return Ok(()) };
        let mut line = outcome.to_json_line(agent.stats.env_steps);
        if line.ends_with('}') {
            line.pop();
            line.push_str(&format!(
                ",\"round\":{},\"round_env_steps\":{spent},\"train_env_steps\":{},\"search_env_steps\":{},\
                 \"episodes_per_candidate\":{},\"common_seed\":{},\"wall_s\":{wall:?}}}",
                agent.stats.search_rounds,
                agent.stats.env_steps,
                agent.stats.search_env_steps,
                agent.cfg.episodes_per_candidate,
                agent.cfg.common_seed != 0
            ));
        }
        line.push('\n');
        let mut f = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .map_err(|e| Error::io(format!("search log {}: {e}", path.display())))?;
        f.write_all(line.as_bytes()).map_err(|e| Error::io(format!("search log {}: {e}", path.display())))
    }

    /// Run the round that is due (library-driven mode). Too few gradient snapshots: the
    /// round is skipped (logged), training goes on.
    pub fn run_due_round(&mut self, agent: &mut Agent, env: &mut dyn Env) -> Result<()> {
        match self.run_round(agent, env) {
            Ok(_) => Ok(()),
            Err(e) if e.status == tfms3_status::TFMS3_INVALID_STATE => {
                agent.search_due = false;
                if let Some(path) = &self.log_path {
                    let line = format!(
                        "{{\"env_step\":{},\"skipped\":{}}}\n",
                        agent.stats.env_steps,
                        crate::config::json_string(&e.message)
                    );
                    let _ = std::fs::OpenOptions::new().create(true).append(true).open(path).and_then(|mut f| f.write_all(line.as_bytes()));
                }
                Ok(())
            }
            Err(e) => Err(e),
        }
    }
}
