//! C ABI of the TFM-S3 search round.

use super::agent::{agent_mut, tfms3_agent};
use super::env::{env_ref, envs_ref, tfms3_env};
use super::{cstr, guard, guard_or_default, tfms3_status};
use crate::search::RoundOutcome;
use std::ffi::c_char;

/// Outcome of one search round.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default)]
pub struct tfms3_search_result {
    /// J(theta_base): return of the center candidate z = 0 (the pre-search policy).
    pub base_return: f64,
    /// y0: best return of the initial context.
    pub y0: f64,
    /// Best evaluated return of the round.
    pub best_return: f64,
    /// Whether the actor took theta* (always with `accept = best`).
    pub accepted: bool,
    /// Rollouts (candidates evaluated) in the round.
    pub rollouts: u32,
    /// Environment steps spent by the round (the held-out check included when it decides the
    /// round, `accept = validated`; measurements are not).
    pub env_steps: u64,
    /// Held-out mean return of theta_base (NaN when `holdout_episodes` = 0).
    pub holdout_base: f64,
    /// Held-out mean return of theta* (NaN when `holdout_episodes` = 0).
    pub holdout_best: f64,
    /// Effective subspace rank used (<= subspace_rank when the gradients are rank deficient).
    pub rank: u32,
}

impl From<&RoundOutcome> for tfms3_search_result {
    /// Values that were not measured are NaN.
    fn from(r: &RoundOutcome) -> Self {
        let nan = |x: Option<f64>| x.unwrap_or(f64::NAN);
        tfms3_search_result {
            base_return: nan(r.base_return),
            y0: nan(r.y0),
            best_return: nan(r.y_best),
            accepted: r.accepted.unwrap_or(false),
            rollouts: r.rollouts as u32,
            env_steps: r.env_steps,
            holdout_base: nan(r.holdout_base),
            holdout_best: nan(r.holdout_best),
            rank: r.rank as u32,
        }
    }
}

/// Append one JSON line per search round to the file at `path` (e.g. `RUN/search.jsonl`).
/// NULL stops logging. `path` must name a regular file or a new file in an existing
/// directory: a FIFO, device or directory is `TFMS3_INVALID_ARGUMENT` (checked here and at
/// every line written), never opened.
///
/// # Safety
/// `agent` valid; `path` NUL-terminated or NULL.
#[no_mangle]
pub unsafe extern "C" fn tfms3_search_log_path(agent: *mut tfms3_agent, path: *const c_char) -> tfms3_status {
    guard(|| {
        let a = agent_mut(agent)?;
        let p: Option<std::path::PathBuf> = if path.is_null() { None } else { Some(cstr(path, "path")?.into()) };
        // Checked now, so that a FIFO or a missing folder is an error here rather than at the
        // end of the first round (the log is opened again, and checked again, at each line).
        if let Some(p) = &p {
            crate::files::check_writable(p, "search log")?;
        }
        a.learner.search.log_path = p;
        Ok(())
    })
}

/// Whether a search round is due (co-simulation mode; the same flag as
/// `tfms3_step_info.search_due`).
///
/// # Safety
/// `agent` valid or NULL (returns false). Also false while the agent is in another call
/// (then `tfms3_last_error_message` says so).
#[no_mangle]
pub unsafe extern "C" fn tfms3_search_due(agent: *const tfms3_agent) -> bool {
    guard_or_default(|| match super::agent::hold(agent) {
        Ok(a) => a.learner.search_due(),
        Err(e) => {
            super::set_error(&e.message);
            false
        }
    })
}

/// Run one TFM-S3 search round (Algorithm 2) now, with rollouts through `env` (typically
/// a separate env instance from the training one). The variant, budget and surrogate come
/// from the agent's configuration. On success the actor takes theta* (subject to
/// `accept`), `search_due` is cleared, and `result_out` (may be NULL) is filled.
///
/// Errors: `TFMS3_INVALID_STATE` when fewer than `grad_window` actor-gradient snapshots
/// exist yet (this also clears `search_due`: the round is skipped) or the variant is `td3`; a failing callback aborts the round with its
/// status, the actor stays as before the round, and the counters show the env steps spent.
///
/// # Safety
/// `agent` and `env` valid; `result_out` writable or NULL.
#[no_mangle]
pub unsafe extern "C" fn tfms3_search_round(
    agent: *mut tfms3_agent,
    env: *const tfms3_env,
    result_out: *mut tfms3_search_result,
) -> tfms3_status {
    guard(|| {
        let a = agent_mut(agent)?;
        let mut e = env_ref(env, &a.learner.agent)?;
        let r = a.learner.search_round(&mut e)?;
        if let Some(out) = result_out.as_mut() {
            *out = tfms3_search_result::from(&r);
        }
        Ok(())
    })
}

/// `tfms3_search_round` with the round's rollouts on `n_envs` env instances at once: the
/// initial context, the episodes of each candidate, the held-out check and the pool
/// diagnostic run on up to `n_envs` library threads, one per instance. Every candidate's
/// return, the round's result and the counters are bit-identical to `tfms3_search_round` on
/// one instance (a rollout depends only on the candidate and its reset seed), whatever
/// `n_envs` and however the threads are scheduled; so is a failing round's status (the
/// first failing rollout in the sequential order), but its counters may then include
/// rollouts that ran concurrently with the failing one.
///
/// Thread-safety rules for the callbacks:
/// - Each instance's callbacks are called from one library thread at a time (not the
///   caller's), and different instances concurrently: instances must not share mutable
///   state without synchronisation (for MuJoCo: one `mjData` each; `mjModel` may be shared
///   read-only). Two instances with the same non-NULL `user` are refused.
/// - Every instance must be the same task: `reset(seed)` alone determines the episode.
/// - Callbacks must not call tfms3 functions on this agent (it is busy).
/// - No callback runs after the call returns.
///
/// Errors: as `tfms3_search_round`; `TFMS3_NULL_POINTER` for NULL `envs`;
/// `TFMS3_INVALID_ARGUMENT` for `n_envs` = 0 or above `TFMS3_MAX_PARALLEL_ENVS`, for shared
/// `user` pointers, or for an instance whose action bounds differ from the agent's;
/// `TFMS3_DIMENSION_MISMATCH` for one of other dimensions (the message names the instance).
///
/// # Safety
/// `agent` valid; `envs` points to `n_envs` valid env structs; `result_out` writable or NULL.
#[no_mangle]
pub unsafe extern "C" fn tfms3_search_round_parallel(
    agent: *mut tfms3_agent,
    envs: *const tfms3_env,
    n_envs: usize,
    result_out: *mut tfms3_search_result,
) -> tfms3_status {
    guard(|| {
        let a = agent_mut(agent)?;
        let mut owned = envs_ref(envs, n_envs, &a.learner.agent)?;
        let mut views = super::env::send_views(&mut owned);
        let r = a.learner.search_round_parallel(&mut views)?;
        if let Some(out) = result_out.as_mut() {
            *out = tfms3_search_result::from(&r);
        }
        Ok(())
    })
}
