//! The agent handle and the C functions of Algorithm 1: lifetime, training (library-driven
//! and co-simulation), acting, evaluation, checkpoints and the actor's parameters. Each
//! wraps one `Learner` method.

use super::config::{config_ref, tfms3_config};
use super::env::{env_ref, tfms3_env};
use super::{cstr, guard, guard_or_default, out_ref, slice, slice_mut, tfms3_status, write_str};
use crate::agent::{EpisodeInfo, Stats};
use crate::config::Config;
use crate::error::{Error, Result};
use crate::learner::Learner;
use std::cell::UnsafeCell;
use std::ffi::{c_char, c_int, c_void};
use std::sync::atomic::{AtomicBool, Ordering};

/// An agent: TD3 networks, optimizers, replay buffer, search state. Opaque.
///
/// Every call holds the agent's in-use flag for its duration: a second call while one runs
/// (another thread, or a callback calling back into the same agent) gets `TFMS3_BUSY` and
/// changes nothing, instead of racing on the agent. The learner sits in an `UnsafeCell`
/// so that no `&mut` to it exists before the flag is held.
pub struct tfms3_agent {
    busy: AtomicBool,
    learner: UnsafeCell<Learner>,
}

impl tfms3_agent {
    pub(crate) fn new(learner: Learner) -> tfms3_agent {
        tfms3_agent { busy: AtomicBool::new(false), learner: UnsafeCell::new(learner) }
    }
}

/// The agent, held for one call (the flag is released on drop, panics included).
pub(crate) struct Held<'a> {
    busy: &'a AtomicBool,
    pub(crate) learner: &'a mut Learner,
}

impl Drop for Held<'_> {
    fn drop(&mut self) {
        self.busy.store(false, Ordering::Release);
    }
}

pub(crate) unsafe fn hold<'a>(a: *const tfms3_agent) -> Result<Held<'a>> {
    let a = a.as_ref().ok_or_else(|| Error::null("agent"))?;
    if a.busy.compare_exchange(false, true, Ordering::Acquire, Ordering::Relaxed).is_err() {
        return Err(Error::busy(
            "the agent is already in a call (from another thread, or from one of its own callbacks): \
             nothing was done; an agent takes one call at a time",
        ));
    }
    Ok(Held { busy: &a.busy, learner: &mut *a.learner.get() })
}

pub(crate) unsafe fn agent_mut<'a>(a: *mut tfms3_agent) -> Result<Held<'a>> {
    hold(a)
}
pub(crate) unsafe fn agent_ref<'a>(a: *const tfms3_agent) -> Result<Held<'a>> {
    hold(a)
}

/// Counters, reported everywhere progress is reported.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct tfms3_stats {
    /// Training transitions taken (and stored).
    pub env_steps: u64,
    /// Environment steps spent in search rollouts (with `accept = validated`, the held-out
    /// checks that decide the rounds included).
    pub search_env_steps: u64,
    /// Finished training episodes.
    pub episodes: u64,
    /// TD3 iterations (critic updates) done.
    pub updates: u64,
    /// Actor updates done.
    pub actor_updates: u64,
    /// Search rounds completed.
    pub search_rounds: u64,
    /// Return of the last finished training episode (0 before the first).
    pub last_episode_return: f64,
    /// Length of the last finished training episode.
    pub last_episode_length: u64,
    /// Environment steps spent by the pool diagnostic (`diag_every`): outside
    /// `search_env_steps` and every budget.
    pub diagnostic_env_steps: u64,
    /// Environment steps of the held-out check (`holdout_episodes`) while it only measures
    /// (`accept = best`): outside `search_env_steps` and every budget. With
    /// `accept = validated` the check decides the round and its steps are search steps.
    pub holdout_env_steps: u64,
}

/// Information about one finished training episode.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct tfms3_episode_info {
    /// Training env steps after the episode's last transition.
    pub env_step: u64,
    /// Index of the episode (1 = first).
    pub episode: u64,
    /// Undiscounted return.
    pub episode_return: f64,
    /// Number of transitions.
    pub length: u64,
    /// Whether it ended by termination (else by truncation or a search round).
    pub terminated: bool,
    /// Environment steps spent in search rollouts so far.
    pub search_env_steps: u64,
    /// Search rounds completed so far.
    pub search_rounds: u64,
}

impl From<&Stats> for tfms3_stats {
    fn from(s: &Stats) -> Self {
        tfms3_stats {
            env_steps: s.env_steps,
            search_env_steps: s.search_env_steps,
            episodes: s.episodes,
            updates: s.updates,
            actor_updates: s.actor_updates,
            search_rounds: s.search_rounds,
            last_episode_return: s.last_episode_return,
            last_episode_length: s.last_episode_length,
            diagnostic_env_steps: s.diagnostic_env_steps,
            holdout_env_steps: s.holdout_env_steps,
        }
    }
}

impl From<&EpisodeInfo> for tfms3_episode_info {
    fn from(e: &EpisodeInfo) -> Self {
        tfms3_episode_info {
            env_step: e.stats.env_steps,
            episode: e.stats.episodes,
            episode_return: e.episode_return,
            length: e.length,
            terminated: e.terminated,
            search_env_steps: e.stats.search_env_steps,
            search_rounds: e.stats.search_rounds,
        }
    }
}

// ------------------------------------------------------------------------------------
// Agent lifetime
// ------------------------------------------------------------------------------------

/// Create an agent for observations of `obs_dim` doubles and actions of `act_dim` doubles
/// in `[act_low[i], act_high[i]]` (finite, low < high). `cfg` is copied (NULL = defaults):
/// the agent does not see later changes to it, and it may be freed at once.
/// On success `*agent_out` receives a handle to free with `tfms3_agent_free`.
///
/// # Safety
/// `cfg` a valid config or NULL; `act_low`/`act_high` readable for `act_dim` doubles;
/// `agent_out` writable.
#[no_mangle]
pub unsafe extern "C" fn tfms3_agent_new(
    cfg: *const tfms3_config,
    obs_dim: u32,
    act_dim: u32,
    act_low: *const f64,
    act_high: *const f64,
    agent_out: *mut *mut tfms3_agent,
) -> tfms3_status {
    guard(|| {
        if agent_out.is_null() {
            return Err(Error::null("agent_out"));
        }
        *agent_out = std::ptr::null_mut();
        let c = if cfg.is_null() { Config::default() } else { config_ref(cfg)?.clone() };
        let lo = slice(act_low, act_dim as usize, "act_low")?;
        let hi = slice(act_high, act_dim as usize, "act_high")?;
        let learner = Learner::new(&c, obs_dim as usize, act_dim as usize, lo, hi)?;
        *agent_out = Box::into_raw(Box::new(tfms3_agent::new(learner)));
        Ok(())
    })
}

/// Free an agent. NULL is a no-op.
///
/// # Safety
/// `agent` must come from `tfms3_agent_new` / `tfms3_load` and not be used afterwards.
#[no_mangle]
pub unsafe extern "C" fn tfms3_agent_free(agent: *mut tfms3_agent) {
    if !agent.is_null() {
        guard_or_default(|| {
            // Freeing an agent that is in a call (from inside one of its callbacks, or while
            // another thread uses it) is refused: it stays valid, free it after the call.
            match hold(agent) {
                Ok(held) => {
                    std::mem::forget(held);
                    drop(Box::from_raw(agent))
                }
                Err(e) => super::set_error(&format!("tfms3_agent_free refused: {}", e.message)),
            }
        });
    }
}

/// The agent's configuration (as used) as a new config in `*cfg_out`, to free with
/// `tfms3_config_free`; on failure `*cfg_out` is set to NULL. Changing it does not change
/// the agent.
///
/// # Safety
/// `agent` valid; `cfg_out` writable.
#[no_mangle]
pub unsafe extern "C" fn tfms3_agent_config(agent: *const tfms3_agent, cfg_out: *mut *mut tfms3_config) -> tfms3_status {
    guard(|| {
        if !cfg_out.is_null() {
            *cfg_out = std::ptr::null_mut();
        }
        let c = agent_ref(agent)?.learner.config().clone();
        super::config::give(c, cfg_out)
    })
}

/// Which weights the agent's TabPFN-architecture surrogate runs on, as one JSON object
/// (NUL-terminated) in `buf`: `{"surrogate":"pfn","source":"shipped","path":"embedded:models/...",
/// "sha256":"..."}` (`source` "official" with the checkpoint's path when the official weights
/// were found), or `null` when the agent has no such surrogate (`surrogate = gp`, variants
/// `td3` / `random`). The weights are loaded by `tfms3_agent_new`, so this is what every
/// round will use. `needed_out` (may be NULL) receives the size needed; call with
/// `buf_len = 0` to ask.
///
/// # Safety
/// `agent` valid; `buf` writable for `buf_len` bytes (may be NULL when `buf_len` is 0).
#[no_mangle]
pub unsafe extern "C" fn tfms3_surrogate_weights(
    agent: *const tfms3_agent,
    buf: *mut c_char,
    buf_len: usize,
    needed_out: *mut usize,
) -> tfms3_status {
    guard(|| {
        let a = agent_ref(agent)?;
        let s = match a.learner.search.weights() {
            None => "null".to_string(),
            Some(w) => {
                let mut j = w.to_json();
                j.insert_str(1, &format!("\"surrogate\":\"{}\",", w.surrogate_name()));
                j
            }
        };
        if buf_len == 0 && !needed_out.is_null() {
            *needed_out = s.len() + 1;
            return Ok(());
        }
        write_str(&s, buf, buf_len, needed_out)
    })
}

/// The agent's dimensions and action bounds. Any output pointer may be NULL;
/// `act_low_out` / `act_high_out` must have room for `act_dim` doubles (call once with
/// them NULL to learn `act_dim`).
///
/// # Safety
/// `agent` valid; outputs writable or NULL.
#[no_mangle]
pub unsafe extern "C" fn tfms3_agent_dims(
    agent: *const tfms3_agent,
    obs_dim_out: *mut u32,
    act_dim_out: *mut u32,
    act_low_out: *mut f64,
    act_high_out: *mut f64,
) -> tfms3_status {
    guard(|| {
        let a = &agent_ref(agent)?.learner.agent;
        if let Some(p) = obs_dim_out.as_mut() {
            *p = a.obs_dim as u32;
        }
        if let Some(p) = act_dim_out.as_mut() {
            *p = a.act_dim as u32;
        }
        if !act_low_out.is_null() {
            slice_mut(act_low_out, a.act_dim, "act_low_out")?.copy_from_slice(&a.act_low);
        }
        if !act_high_out.is_null() {
            slice_mut(act_high_out, a.act_dim, "act_high_out")?.copy_from_slice(&a.act_high);
        }
        Ok(())
    })
}

/// Read the agent's counters.
///
/// # Safety
/// `agent` valid; `stats_out` writable.
#[no_mangle]
pub unsafe extern "C" fn tfms3_agent_stats(agent: *const tfms3_agent, stats_out: *mut tfms3_stats) -> tfms3_status {
    guard(|| {
        let a = agent_ref(agent)?;
        *out_ref(stats_out, "stats_out")? = tfms3_stats::from(a.learner.stats());
        Ok(())
    })
}

// ------------------------------------------------------------------------------------
// Training and acting
// ------------------------------------------------------------------------------------

/// Called after each finished training episode of `tfms3_train`; return 0 to continue,
/// non-zero to stop training (then `tfms3_train` returns `TFMS3_INTERRUPTED`).
pub type tfms3_episode_fn = Option<unsafe extern "C" fn(user: *mut c_void, info: *const tfms3_episode_info) -> c_int>;

/// The host's episode callback as the learner's (NULL: always go on).
///
/// # Safety
/// `on_episode`, when given, must be callable with `user` (the header's contract).
unsafe fn episode_callback(on_episode: tfms3_episode_fn, user: *mut c_void) -> impl FnMut(&EpisodeInfo) -> bool {
    move |info: &EpisodeInfo| match on_episode {
        // SAFETY: the caller's contract for the callback and its user pointer.
        Some(f) => unsafe { f(user, &tfms3_episode_info::from(info)) == 0 },
        None => true,
    }
}

/// Library-driven training: take `n_steps` training env steps through `env`, with the TD3
/// updates and the search rounds that fall due (Algorithm 1). An episode in progress
/// continues across calls (pass the same environment, or call `tfms3_episode_reset`).
/// Episode k (0-based, counted over the agent's life) is reset with seed
/// `seed + 1000003 * k`. A search round resets the env for its rollouts, so the training
/// episode in progress ends there (reported to `on_episode` as not terminated) and a
/// new one starts after the round. `on_episode` may be NULL.
///
/// If a callback fails (`TFMS3_CALLBACK_FAILED`) or an observation/reward is not finite
/// (`TFMS3_NON_FINITE`), the failing transition is not stored and the agent keeps the
/// steps taken before it. The same holds for a transition whose update or next action would
/// not be finite (`TFMS3_NON_FINITE`, as in `tfms3_step`).
///
/// # Safety
/// `agent` and `env` valid; the env callbacks must honour the documented contract.
#[no_mangle]
pub unsafe extern "C" fn tfms3_train(
    agent: *mut tfms3_agent,
    env: *const tfms3_env,
    n_steps: u64,
    on_episode: tfms3_episode_fn,
    on_episode_user: *mut c_void,
) -> tfms3_status {
    guard(|| {
        let a = agent_mut(agent)?;
        let mut e = env_ref(env, &a.learner.agent)?;
        a.learner.train(&mut e, n_steps, &mut episode_callback(on_episode, on_episode_user))
    })
}

/// `tfms3_train` with the search rounds' rollouts on `n_search_envs` env instances at once
/// (see `tfms3_search_round_parallel` for how, and for the thread-safety rules the callbacks
/// must follow). Training steps go through `env`, which may also be one of `search_envs` (it
/// is not stepped during a round). The run is bit-identical to `tfms3_train` whatever
/// `n_search_envs`. With `search_mode = stream` the rounds run on `env`'s own stream and
/// `search_envs` are not used (still checked), so a host may always pass them.
///
/// # Safety
/// `agent` and `env` valid; `search_envs` points to `n_search_envs` valid env structs.
#[no_mangle]
pub unsafe extern "C" fn tfms3_train_parallel(
    agent: *mut tfms3_agent,
    env: *const tfms3_env,
    search_envs: *const tfms3_env,
    n_search_envs: usize,
    n_steps: u64,
    on_episode: tfms3_episode_fn,
    on_episode_user: *mut c_void,
) -> tfms3_status {
    guard(|| {
        let a = agent_mut(agent)?;
        let mut e = env_ref(env, &a.learner.agent)?;
        let mut owned = super::env::envs_ref(search_envs, n_search_envs, &a.learner.agent)?;
        let mut views = super::env::send_views(&mut owned);
        a.learner.train_parallel(&mut e, &mut views, n_steps, &mut episode_callback(on_episode, on_episode_user))
    })
}

/// What `tfms3_step` reports besides the action.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default)]
pub struct tfms3_step_info {
    /// This call ended the episode (terminated or truncated); `action_out` was zeroed and
    /// the next call must pass the reset observation of a new episode.
    pub episode_done: bool,
    /// A search round is due (Algorithm 1's schedule). `search_mode = rollout`: call
    /// `tfms3_search_round`, typically with a separate env instance; stays set until a round
    /// runs. `search_mode = stream`: nothing to do, the round starts on the stream at the end
    /// of the episode (at once with `stream_window`) and `phase` says so.
    pub search_due: bool,
    /// Training env steps taken so far.
    pub env_steps: u64,
    /// Return of the episode in progress (or of the one that just ended).
    pub episode_return: f64,
    /// Length of the episode in progress (or of the one that just ended).
    pub episode_length: u64,
    /// `TFMS3_PHASE_TRAINING`, or `TFMS3_PHASE_CANDIDATE` while a streaming round
    /// (`search_mode = stream`) evaluates a candidate: the returned action is then that
    /// candidate's, deterministic, without exploration noise.
    pub phase: u32,
    /// The streaming round in progress (1 = the run's first round); 0 while training.
    pub round: u64,
    /// Index of the candidate being evaluated (0-based) of `candidates`; 0 while training.
    pub candidate: u32,
    /// Candidates in the round (K + T); 0 while training.
    pub candidates: u32,
    /// Return of the candidate's evaluation in progress (episode or `stream_window`); 0
    /// while training. On the step that ends an evaluation, these fields already describe
    /// the next candidate (the ended episode's return is `episode_return`).
    pub candidate_return: f64,
}

/// `tfms3_step_info.phase`: training (exploration actions, TD3 updates).
pub const TFMS3_PHASE_TRAINING: u32 = 0;
/// `tfms3_step_info.phase`: a streaming round is evaluating a candidate.
pub const TFMS3_PHASE_CANDIDATE: u32 = 1;

/// Co-simulation mode: the host drives the environment, one call per transition.
///
/// * Episode start: pass the reset observation with `reward = 0`, `terminated = truncated
///   = false`. Nothing is stored; `action_out` receives a_0.
/// * Each later call: pass the result of applying the last returned action (next
///   observation, reward, terminated, truncated). The transition is stored, the TD3 update
///   that is due runs, and `action_out` receives the next action.
/// * A call with `terminated` or `truncated` true ends the episode: the transition is
///   stored (terminated: no bootstrap; truncated: bootstrap), `action_out` is zeroed and
///   `info_out->episode_done` is set. The next call starts a new episode (reset obs).
/// * `tfms3_episode_reset` abandons an episode in progress without storing anything.
/// * `search_mode = stream`: when a round is due it runs on this stream (see the README's
///   streaming protocol): for the next K + T candidate evaluations the returned actions are
///   the candidates' (`info_out->phase = TFMS3_PHASE_CANDIDATE`), then the actor takes the
///   best and training resumes. The library never resets or steps an env of its own.
///
/// Bad input (NULL, wrong `obs_dim`/`act_dim`, non-finite obs or reward) gives an error
/// status and changes nothing. `info_out` may be NULL.
///
/// No OK status comes with a non-finite result, and no accepted input makes the agent's
/// state non-finite: a call whose TD3 update would make a loss, a gradient, an Adam moment
/// or a weight non-finite, or whose returned action would not be finite (an observation of
/// 3e38 overflows the actor's 32-bit arithmetic), is refused with `TFMS3_NON_FINITE`, the
/// message naming the input, and is undone (nothing stored, nothing updated). When the update
/// failed on a transition stored earlier, that transition is removed from the replay buffer,
/// so that it cannot fail the next updates.
///
/// # Safety
/// `obs` readable for `obs_dim` doubles; `action_out` writable for `act_dim` doubles.
#[no_mangle]
pub unsafe extern "C" fn tfms3_step(
    agent: *mut tfms3_agent,
    obs: *const f64,
    obs_dim: u32,
    reward: f64,
    terminated: bool,
    truncated: bool,
    action_out: *mut f64,
    act_dim: u32,
    info_out: *mut tfms3_step_info,
) -> tfms3_status {
    guard(|| {
        let a = agent_mut(agent)?;
        let o = slice(obs, obs_dim as usize, "obs")?;
        let out = slice_mut(action_out, act_dim as usize, "action_out")?;
        let done = a.learner.step(o, reward, terminated, truncated, out)?;
        if let Some(info) = info_out.as_mut() {
            let ag = &a.learner.agent;
            let pos = a.learner.stream_position();
            *info = tfms3_step_info {
                episode_done: done.is_some(),
                search_due: a.learner.search_due(),
                env_steps: ag.stats.env_steps,
                episode_return: done.map(|d| d.episode_return).or(ag.episode.as_ref().map(|e| e.ret)).unwrap_or(0.0),
                episode_length: done.map(|d| d.length).or(ag.episode.as_ref().map(|e| e.len)).unwrap_or(0),
                phase: if pos.is_some() { TFMS3_PHASE_CANDIDATE } else { TFMS3_PHASE_TRAINING },
                round: pos.map_or(0, |p| p.0),
                candidate: pos.map_or(0, |p| p.1 as u32),
                candidates: pos.map_or(0, |p| p.2 as u32),
                candidate_return: pos.map_or(0.0, |p| p.3),
            };
        }
        Ok(())
    })
}

/// Abandon the episode in progress (co-simulation or library-driven); nothing is stored.
///
/// # Safety
/// `agent` valid.
#[no_mangle]
pub unsafe extern "C" fn tfms3_episode_reset(agent: *mut tfms3_agent) -> tfms3_status {
    guard(|| {
        agent_mut(agent)?.learner.reset_episode();
        Ok(())
    })
}

/// Deterministic policy action for `obs` (no exploration noise, no learning, nothing stored).
///
/// # Safety
/// `obs` readable for `obs_dim` doubles; `action_out` writable for `act_dim` doubles.
#[no_mangle]
pub unsafe extern "C" fn tfms3_act(
    agent: *mut tfms3_agent,
    obs: *const f64,
    obs_dim: u32,
    action_out: *mut f64,
    act_dim: u32,
) -> tfms3_status {
    guard(|| {
        let a = agent_mut(agent)?;
        let o = slice(obs, obs_dim as usize, "obs")?;
        let out = slice_mut(action_out, act_dim as usize, "action_out")?;
        a.learner.act(o, out)
    })
}

/// Evaluate the deterministic policy for `episodes` episodes with reset seeds `seed`,
/// `seed + 1`, ... Writes the mean and the population std of the returns (either output
/// pointer may be NULL). Nothing in the agent changes; evaluation steps are not counted.
///
/// # Safety
/// `agent` and `env` valid.
#[no_mangle]
pub unsafe extern "C" fn tfms3_evaluate(
    agent: *mut tfms3_agent,
    env: *const tfms3_env,
    episodes: u32,
    seed: u64,
    mean_out: *mut f64,
    std_out: *mut f64,
) -> tfms3_status {
    guard(|| {
        let a = agent_mut(agent)?;
        let mut e = env_ref(env, &a.learner.agent)?;
        let (m, s) = a.learner.evaluate(&mut e, episodes, seed)?;
        if let Some(p) = mean_out.as_mut() {
            *p = m;
        }
        if let Some(p) = std_out.as_mut() {
            *p = s;
        }
        Ok(())
    })
}

// ------------------------------------------------------------------------------------
// Checkpoints and parameters
// ------------------------------------------------------------------------------------

/// Save the full training state (networks, targets, optimizer moments, replay buffer, RNG
/// states, counters, the episode in progress, the search state) to `path`, atomically
/// (temp file + rename), with a format version and a CRC32 checksum. `path` must name a
/// regular file or a new file in an existing directory: a FIFO, device or directory there is
/// `TFMS3_INVALID_ARGUMENT` and is left as it is (never renamed over).
///
/// # Safety
/// `agent` valid; `path` NUL-terminated.
#[no_mangle]
pub unsafe extern "C" fn tfms3_save(agent: *const tfms3_agent, path: *const c_char) -> tfms3_status {
    guard(|| {
        let a = agent_ref(agent)?;
        let p = cstr(path, "path")?;
        crate::checkpoint::save(a.learner, std::path::Path::new(p))
    })
}

/// Load a checkpoint written by `tfms3_save` into a new agent (`*agent_out`). Continuing
/// from it gives bit-identical results to never having stopped. A missing file gives
/// `TFMS3_NOT_FOUND`, a corrupt or truncated one `TFMS3_CORRUPT_FILE`; a FIFO, device or
/// directory, or a file larger than this process may allocate, `TFMS3_INVALID_ARGUMENT`.
///
/// # Safety
/// `path` NUL-terminated; `agent_out` writable.
#[no_mangle]
pub unsafe extern "C" fn tfms3_load(path: *const c_char, agent_out: *mut *mut tfms3_agent) -> tfms3_status {
    guard(|| {
        if agent_out.is_null() {
            return Err(Error::null("agent_out"));
        }
        *agent_out = std::ptr::null_mut();
        let p = cstr(path, "path")?;
        let learner = crate::checkpoint::load(std::path::Path::new(p))?;
        *agent_out = Box::into_raw(Box::new(tfms3_agent::new(learner)));
        Ok(())
    })
}

/// Number of actor parameters D (the dimension of theta).
///
/// # Safety
/// `agent` valid or NULL (returns 0). Also 0 while the agent is in another call (then
/// `tfms3_last_error_message` says so).
#[no_mangle]
pub unsafe extern "C" fn tfms3_actor_param_count(agent: *const tfms3_agent) -> u64 {
    guard_or_default(|| match hold(agent) {
        Ok(a) => a.learner.agent.td3.actor.len() as u64,
        Err(e) => {
            super::set_error(&e.message);
            0
        }
    })
}

/// Copy the actor's flat parameter vector (layer by layer: W (out x in, row-major), b)
/// into `out` (`len` must equal `tfms3_actor_param_count`).
///
/// # Safety
/// `out` writable for `len` floats.
#[no_mangle]
pub unsafe extern "C" fn tfms3_get_actor_params(agent: *const tfms3_agent, out: *mut f32, len: u64) -> tfms3_status {
    guard(|| {
        let a = agent_ref(agent)?;
        let n = a.learner.agent.td3.actor.len();
        if len != n as u64 {
            return Err(Error::dim(format!("len is {len}, the actor has {n} parameters")));
        }
        slice_mut(out, n, "out")?.copy_from_slice(&a.learner.agent.td3.actor);
        Ok(())
    })
}

/// Replace the actor's parameters (e.g. a policy trained elsewhere). The target actor and
/// the optimizer state are left as they are. Non-finite values are refused.
///
/// # Safety
/// `params` readable for `len` floats.
#[no_mangle]
pub unsafe extern "C" fn tfms3_set_actor_params(agent: *mut tfms3_agent, params: *const f32, len: u64) -> tfms3_status {
    guard(|| {
        let a = agent_mut(agent)?;
        let n = a.learner.agent.td3.actor.len();
        if len != n as u64 {
            return Err(Error::dim(format!("len is {len}, the actor has {n} parameters")));
        }
        let p = slice(params, n, "params")?;
        if let Some(i) = p.iter().position(|v| !v.is_finite()) {
            return Err(Error::non_finite(format!("params[{i}] is {}", p[i])));
        }
        a.learner.agent.td3.actor.copy_from_slice(p);
        Ok(())
    })
}
