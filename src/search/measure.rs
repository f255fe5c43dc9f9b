//! Measurements that change nothing they measure: a td3 trial's probe rounds, the round
//! designs at fixed steps, and the ground-truth pool diagnostic with its signal floor.
//!
//! Why they exist: the paper's claims about the surrogate (its ranking of a round's pool, the
//! percentile of its pick) are made at particular steps of training; to test them on TD3 as
//! well as on TFM-S3, and to tell a surrogate that ranks badly from a return landscape that
//! cannot be ranked, a run needs rounds whose result is never applied.
//!
//! * **Probe rounds** (`probe_every = k`, variant td3): every k-th round of the schedule, a
//!   full tfms3 round (the config's K, T, N, radius, surrogate) on the current actor, with its
//!   held-out check and, where `diag_every` divides its index, the pool diagnostic. It is logged
//!   like a round with `"measure": {"kind": "probe"}` and `"accepted": false`; theta* is never
//!   applied.
//! * **Round designs** (`design_steps`): after each of those steps, every design (trust radius
//!   x `design_radii` with sample_sigma scaled alike, x `design_episodes`, x the pickers pfn /
//!   gp / random) runs one round from the same theta_base and basis, on the same common reset
//!   seed, and theta* is re-evaluated on the same `holdout_episodes` fresh seeds as theta_base:
//!   a paired comparison of what each design buys per rollout step. The pfn picker is the
//!   config's TabPFN-architecture surrogate (`tabpfn` / `pfn`; `pfn` when the config's is gp).
//! * **Signal floor** (`diag_floor = P`, in every pool diagnostic): theta_base on P fresh
//!   seeds (the spread the environment's reset gives), and P perturbations z of norm 1e-6 and
//!   of 1e-4 in the round's subspace on the round's seed (common random numbers: the spread
//!   the closed loop's chaos alone gives, with nothing to rank). Each perturbation's realized
//!   norm ||theta - theta_base|| after rounding to f32 is logged beside it: at 1e-6 most
//!   coordinates of a 1e5-dimensional actor do not move at all.
//!
//! The rules that keep training unchanged: every seed and candidate comes from a stream of its
//! own (keyed by the round index or the design step, so nothing is added to checkpoints); no
//! transition is stored; every step counts in `diagnostic_env_steps` (held-out steps of a probe
//! included), never in `search_env_steps`; the surrogates keep no state across fits. They run
//! (library-driven training, `tfms3_train*`) only between training episodes, at the end of the
//! episode their step fell in: the next training episode starts from a fresh reset whatever the
//! rollouts did, also when the training env is one of the search envs (tfms3-mujoco passes it as
//! the first). So a step in a run's last, unfinished episode is not measured; on tasks without
//! early termination (HalfCheetah) and at round steps (a round ends the episode) nothing waits.

use crate::agent::Agent;
use crate::config::{json_string, SurrogateKind, Variant};
use crate::error::Result;
use crate::rng::Rng;
use crate::rollout::Envs;
use crate::search::pool_diagnostic::diagnostic;
use crate::search::search_round::num;
use crate::search::state::{holdout_seed_of, mean_returns, search_with_rollouts, CandidateSeeds, Measure, RoundExtra};
use crate::search::{schedule, SearchParams, SearchState, Subspace, SubspaceMethod};
use crate::surrogate::Surrogate;
use std::time::Instant;

const PROBE_STREAM: u64 = 0x7072_6f62_6572_6f64; // "proberod"
const DESIGN_STREAM: u64 = 0x6465_7369_676e_7321; // "designs!"

/// The pickers a round design compares, at the same rollout budget K + T.
const PICKERS: [&str; 3] = ["pfn", "gp", "random"];

impl SearchState {
    /// The probe rounds and round designs due within the training episode that just ended
    /// (env steps `first..=last`), in step order.
    pub(crate) fn measure_after_episode(
        &mut self,
        agent: &mut Agent,
        envs: &mut Envs<'_, '_>,
        first: u64,
        last: u64,
    ) -> Result<()> {
        // Called after every training episode: nothing is allocated unless something is due.
        let cfg = &agent.cfg;
        let probes = cfg.variant == Variant::Td3 && cfg.probe_every > 0;
        let (s, p) = (cfg.search_start, cfg.search_period);
        let probe_due =
            probes && schedule::rounds_due_through(last, s, p) > schedule::rounds_due_through(first.saturating_sub(1), s, p);
        if first > last || (!probe_due && !cfg.design_steps.iter().any(|d| (first..=last).contains(d))) {
            return Ok(());
        }
        let cfg = agent.cfg.clone();
        let mut due: Vec<(u64, Option<u64>)> = Vec::new();
        if probes {
            let before = schedule::rounds_due_through(first.saturating_sub(1), s, p);
            let through = schedule::rounds_due_through(last, s, p);
            for i in (before + 1)..=through {
                if i.is_multiple_of(cfg.probe_every as u64) {
                    // The step round i fell due at: start + (i - 1) * period (start >= 1), or i * period.
                    let at = if s >= 1 { s + (i - 1) * p } else { i * p };
                    due.push((at, Some(i)));
                }
            }
        }
        due.extend(cfg.design_steps.iter().filter(|&&s| (first..=last).contains(&s)).map(|&s| (s, None)));
        due.sort();
        for (at, probe) in due {
            match probe {
                Some(i) => self.probe_round(agent, envs, i)?,
                None => self.designs(agent, envs, at)?,
            }
        }
        Ok(())
    }

    /// The basis of the gradient history now, or None (and a skip line in the log) when it
    /// does not hold Q snapshots yet.
    fn measure_basis(&self, agent: &Agent, what: &str) -> Result<Option<Subspace>> {
        let q = agent.cfg.grad_window as usize;
        let have = self.grad_history.as_ref().map_or(0, |h| h.len());
        if have < q {
            let line = format!(
                "{{\"env_step\":{},\"skipped\":{},\"measure\":{{\"kind\":{}}}}}\n",
                agent.stats.env_steps,
                json_string(&format!("{what}: {have} of grad_window = {q} actor-gradient snapshots recorded")),
                json_string(what)
            );
            self.append_log_line(&line)?;
            return Ok(None);
        }
        let h = self.grad_history.as_ref().expect("have >= q >= 1");
        Subspace::from_history_join(h, agent.cfg.subspace_rank as usize, SubspaceMethod::Gram, &agent.td3.join()).map(Some)
    }

    /// A td3 trial's probe round `index` (see the module docs).
    fn probe_round(&mut self, agent: &mut Agent, envs: &mut Envs<'_, '_>, index: u64) -> Result<()> {
        let t0 = Instant::now();
        let cfg = agent.cfg.clone();
        let Some(basis) = self.measure_basis(agent, "probe")? else { return Ok(()) };
        let mut pc = cfg.clone();
        pc.variant = Variant::Tfms3;
        let params = SearchParams::from_config(&pc);
        let mut rng = Rng::stream(cfg.seed ^ PROBE_STREAM, index);
        let round_seed = rng.next_u64() >> 1;
        let fresh_seed = rng.next_u64() >> 1;
        let theta_base = agent.td3.actor.clone();
        let seeds =
            CandidateSeeds { round_seed, fresh_seed, episodes: cfg.episodes_per_candidate as u64, common: cfg.common_seed };
        let sur = self.surrogate_for(&pc)?;
        let (result, spent) = search_with_rollouts(agent, envs, &params, &basis, &theta_base, Some(sur), &mut rng, seeds, false);
        agent.stats.diagnostic_env_steps += spent;
        let mut outcome = result?;
        let (mut holdout_seed, mut holdout_steps) = (None, 0);
        if cfg.holdout_episodes > 0 {
            let seed = holdout_seed_of(&cfg, index);
            let (means, steps) =
                mean_returns(agent, envs, &[&theta_base, &outcome.theta_star], cfg.holdout_episodes as u64, seed);
            agent.stats.diagnostic_env_steps += steps;
            let m = means?;
            (outcome.holdout_base, outcome.holdout_best) = (Some(m[0]), Some(m[1]));
            (holdout_seed, holdout_steps) = (Some(seed), steps);
        }
        let diagnostic = match &outcome.screened {
            Some(sc) if cfg.diag_every > 0 && index.is_multiple_of(cfg.diag_every as u64) => {
                Some(diagnostic(agent, envs, &cfg, &basis, &theta_base, sc, round_seed, index)?)
            }
            _ => None,
        };
        outcome.accepted = Some(false);
        outcome.env_steps = spent + holdout_steps;
        let extra = RoundExtra {
            round_seed,
            singular_values: basis.all_singular_values().to_vec(),
            diagnostic,
            holdout_seed,
            holdout_env_steps: holdout_steps,
            measure: Some(Measure { index, json: "{\"kind\":\"probe\",\"applied\":false}".into() }),
        };
        self.log(agent, &outcome, t0.elapsed().as_secs_f64(), &extra)
    }

    /// Every round design once, after env step `step` (see the module docs): one log line per
    /// design, `"measure": {"kind": "design", ...}`.
    fn designs(&mut self, agent: &mut Agent, envs: &mut Envs<'_, '_>, step: u64) -> Result<()> {
        let cfg = agent.cfg.clone();
        let Some(basis) = self.measure_basis(agent, "design")? else { return Ok(()) };
        let theta_base = agent.td3.actor.clone();
        let mut seeds_rng = Rng::stream(cfg.seed ^ DESIGN_STREAM, step);
        let round_seed = seeds_rng.next_u64() >> 1;
        let hold_seed = seeds_rng.next_u64() >> 1;
        let h = cfg.holdout_episodes as u64;
        // theta_base on the held-out seeds once: every design's theta* meets the same episodes.
        let (base, steps) = mean_returns(agent, envs, &[&theta_base], h, hold_seed);
        agent.stats.diagnostic_env_steps += steps;
        let holdout_base = base?[0];
        let mut index = 0u64;
        for &scale in &cfg.design_radii {
            for &episodes in &cfg.design_episodes {
                for picker in PICKERS {
                    index += 1;
                    let t0 = Instant::now();
                    let mut dc = cfg.clone();
                    dc.trust_radius = cfg.trust_radius * scale as f64;
                    dc.sample_sigma = cfg.sample_sigma * scale as f64;
                    dc.episodes_per_candidate = episodes as u32;
                    dc.variant = if picker == "random" { Variant::Random } else { Variant::Tfms3 };
                    dc.surrogate = match (picker, cfg.surrogate) {
                        ("gp", _) => SurrogateKind::Gp,
                        (_, SurrogateKind::Gp) => SurrogateKind::Pfn,
                        (_, s) => s,
                    };
                    let params = SearchParams::from_config(&dc);
                    params.validate()?;
                    let mut rng = Rng::stream(cfg.seed ^ DESIGN_STREAM ^ step.rotate_left(17), index);
                    let seeds = CandidateSeeds { round_seed, fresh_seed: rng.next_u64() >> 1, episodes, common: true };
                    let sur: Option<&mut dyn Surrogate> =
                        if params.needs_surrogate() { Some(self.surrogate_for(&dc)?) } else { None };
                    let (result, spent) =
                        search_with_rollouts(agent, envs, &params, &basis, &theta_base, sur, &mut rng, seeds, false);
                    agent.stats.diagnostic_env_steps += spent;
                    let mut outcome = result?;
                    let (best, hsteps) = mean_returns(agent, envs, &[&outcome.theta_star], h, hold_seed);
                    agent.stats.diagnostic_env_steps += hsteps;
                    outcome.holdout_base = Some(holdout_base);
                    outcome.holdout_best = Some(best?[0]);
                    outcome.accepted = Some(false);
                    outcome.env_steps = spent + hsteps;
                    let gain = outcome.holdout_best.unwrap() - holdout_base;
                    let json = format!(
                        "{{\"kind\":\"design\",\"step\":{step},\"design\":{index},\"radius_scale\":{scale},\"trust_radius\":{},\
                         \"sample_sigma\":{},\"episodes_per_candidate\":{episodes},\"picker\":{},\"rollout_steps\":{spent},\
                         \"holdout_gain\":{},\"gain_per_1k_steps\":{},\"applied\":false}}",
                        num(dc.trust_radius),
                        num(dc.sample_sigma),
                        json_string(picker),
                        num(gain),
                        num(if spent > 0 { gain * 1000.0 / spent as f64 } else { f64::NAN }),
                    );
                    let extra = RoundExtra {
                        round_seed,
                        singular_values: basis.all_singular_values().to_vec(),
                        diagnostic: None,
                        holdout_seed: Some(hold_seed),
                        holdout_env_steps: hsteps,
                        measure: Some(Measure { index, json }),
                    };
                    self.log(agent, &outcome, t0.elapsed().as_secs_f64(), &extra)?;
                }
            }
        }
        Ok(())
    }
}
