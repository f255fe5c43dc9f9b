//! The C ABI. Every exported function is wrapped in a panic boundary, validates its
//! pointers and sizes, and reports failures as a `tfms3_status` with a per-thread message
//! (`tfms3_last_error_message`).
//!
//! Ownership: `tfms3_agent_new` / `tfms3_load` return a handle the caller frees with
//! `tfms3_agent_free`. The library never keeps a pointer passed to it beyond the call.
//! Threading: an agent is single-threaded (do not call into one agent from two threads at
//! once); distinct agents are independent and may be used from different threads.

use crate::agent::{tfms3_episode_info, tfms3_stats, Agent};
use crate::config::{tfms3_config, Config};
use crate::env::{tfms3_env, CEnv, Env};
use crate::error::{tfms3_status, Error, Result};
use std::cell::RefCell;
use std::ffi::{c_char, c_int, c_void, CStr, CString};
use std::panic::{catch_unwind, AssertUnwindSafe};

pub mod search;

/// An agent: TD3 networks, optimizers, replay buffer, search state. Opaque.
pub struct tfms3_agent {
    pub(crate) inner: Agent,
    pub(crate) search: crate::agent_search::SearchState,
}

thread_local! {
    static LAST_ERROR: RefCell<CString> = RefCell::new(CString::new("no error").unwrap());
}

pub(crate) fn set_error(msg: &str) {
    let clean: String = msg.chars().filter(|&c| c != '\0').collect();
    LAST_ERROR.with(|e| *e.borrow_mut() = CString::new(clean).unwrap());
}

/// Run `f` inside a panic boundary and turn its result into a status.
pub(crate) fn guard(f: impl FnOnce() -> Result<()>) -> tfms3_status {
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(Ok(())) => tfms3_status::TFMS3_OK,
        Ok(Err(e)) => {
            set_error(&e.message);
            e.status
        }
        Err(p) => {
            let msg = p
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| p.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "unknown panic".into());
            set_error(&format!("internal error (panic caught at the C boundary): {msg}"));
            tfms3_status::TFMS3_PANIC
        }
    }
}

pub(crate) fn null(what: &str) -> Error {
    Error::new(tfms3_status::TFMS3_NULL_POINTER, format!("{what} is NULL"))
}

pub(crate) unsafe fn agent_mut<'a>(a: *mut tfms3_agent) -> Result<&'a mut tfms3_agent> {
    a.as_mut().ok_or_else(|| null("agent"))
}
pub(crate) unsafe fn agent_ref<'a>(a: *const tfms3_agent) -> Result<&'a tfms3_agent> {
    a.as_ref().ok_or_else(|| null("agent"))
}
pub(crate) unsafe fn cstr<'a>(p: *const c_char, what: &str) -> Result<&'a str> {
    if p.is_null() {
        return Err(null(what));
    }
    CStr::from_ptr(p).to_str().map_err(|_| Error::invalid(format!("{what} is not valid UTF-8")))
}
pub(crate) unsafe fn slice<'a, T>(p: *const T, n: usize, what: &str) -> Result<&'a [T]> {
    if p.is_null() {
        return Err(null(what));
    }
    Ok(std::slice::from_raw_parts(p, n))
}
pub(crate) unsafe fn slice_mut<'a, T>(p: *mut T, n: usize, what: &str) -> Result<&'a mut [T]> {
    if p.is_null() {
        return Err(null(what));
    }
    Ok(std::slice::from_raw_parts_mut(p, n))
}
pub(crate) unsafe fn env_ref<'a>(env: *const tfms3_env, agent: &Agent) -> Result<CEnv<'a>> {
    let e = env.as_ref().ok_or_else(|| null("env"))?;
    CEnv::new(e, agent.obs_dim, &agent.act_low, &agent.act_high)
}

/// Copy `s` into a caller buffer as a NUL-terminated string. `needed_out` (may be NULL)
/// receives the size needed including the NUL. A buffer too small gives
/// `TFMS3_INVALID_ARGUMENT` and writes nothing.
pub(crate) unsafe fn write_str(s: &str, buf: *mut c_char, len: usize, needed_out: *mut usize) -> Result<()> {
    if !needed_out.is_null() {
        *needed_out = s.len() + 1;
    }
    if buf.is_null() {
        return Err(null("buf"));
    }
    if len < s.len() + 1 {
        return Err(Error::invalid(format!("buffer of {len} bytes is too small, {} needed", s.len() + 1)));
    }
    std::ptr::copy_nonoverlapping(s.as_ptr() as *const c_char, buf, s.len());
    *buf.add(s.len()) = 0;
    Ok(())
}

// ------------------------------------------------------------------------------------
// Library information and errors
// ------------------------------------------------------------------------------------

/// The library version, e.g. "0.1.0" (static string, never free it).
#[no_mangle]
pub extern "C" fn tfms3_version() -> *const c_char {
    concat!(env!("CARGO_PKG_VERSION"), "\0").as_ptr() as *const c_char
}

/// The message of the last failed call on this thread. The pointer stays valid until the
/// next failing call on the same thread; copy it if you need it longer. Never NULL.
#[no_mangle]
pub extern "C" fn tfms3_last_error_message() -> *const c_char {
    LAST_ERROR.with(|e| e.borrow().as_ptr())
}

/// A short static name for a status value, e.g. "TFMS3_NON_FINITE" (never NULL).
#[no_mangle]
pub extern "C" fn tfms3_status_name(status: c_int) -> *const c_char {
    use tfms3_status::*;
    let all = [
        TFMS3_OK, TFMS3_NULL_POINTER, TFMS3_INVALID_ARGUMENT, TFMS3_DIMENSION_MISMATCH, TFMS3_NON_FINITE,
        TFMS3_CALLBACK_FAILED, TFMS3_IO_ERROR, TFMS3_CORRUPT_FILE, TFMS3_INVALID_STATE, TFMS3_NOT_FOUND,
        TFMS3_PANIC, TFMS3_INTERRUPTED,
    ];
    let Some(status) = all.into_iter().find(|s| *s as c_int == status) else {
        return "TFMS3_UNKNOWN_STATUS\0".as_ptr() as *const c_char;
    };
    let s: &'static str = match status {
        tfms3_status::TFMS3_OK => "TFMS3_OK\0",
        tfms3_status::TFMS3_NULL_POINTER => "TFMS3_NULL_POINTER\0",
        tfms3_status::TFMS3_INVALID_ARGUMENT => "TFMS3_INVALID_ARGUMENT\0",
        tfms3_status::TFMS3_DIMENSION_MISMATCH => "TFMS3_DIMENSION_MISMATCH\0",
        tfms3_status::TFMS3_NON_FINITE => "TFMS3_NON_FINITE\0",
        tfms3_status::TFMS3_CALLBACK_FAILED => "TFMS3_CALLBACK_FAILED\0",
        tfms3_status::TFMS3_IO_ERROR => "TFMS3_IO_ERROR\0",
        tfms3_status::TFMS3_CORRUPT_FILE => "TFMS3_CORRUPT_FILE\0",
        tfms3_status::TFMS3_INVALID_STATE => "TFMS3_INVALID_STATE\0",
        tfms3_status::TFMS3_NOT_FOUND => "TFMS3_NOT_FOUND\0",
        tfms3_status::TFMS3_PANIC => "TFMS3_PANIC\0",
        tfms3_status::TFMS3_INTERRUPTED => "TFMS3_INTERRUPTED\0",
    };
    s.as_ptr() as *const c_char
}

// ------------------------------------------------------------------------------------
// Configuration
// ------------------------------------------------------------------------------------

/// The default configuration: Fujimoto's TD3 defaults and the paper's search defaults.
#[no_mangle]
pub extern "C" fn tfms3_config_default() -> tfms3_config {
    Config::default()
}

/// Set one hyperparameter by name from text, e.g. `("lr_actor", "1e-3")`,
/// `("hidden_sizes", "256,256")`, `("variant", "tfms3")`. Unknown keys and out-of-range
/// values give `TFMS3_INVALID_ARGUMENT` with a message naming the key; `cfg` is then
/// unchanged. The keys are listed in the README and in `tfms3_config`'s field comments.
///
/// # Safety
/// `cfg` must point to a `tfms3_config`; `key` and `value` to NUL-terminated strings.
#[no_mangle]
pub unsafe extern "C" fn tfms3_config_set(cfg: *mut tfms3_config, key: *const c_char, value: *const c_char) -> tfms3_status {
    guard(|| {
        let c = cfg.as_mut().ok_or_else(|| null("cfg"))?;
        let k = cstr(key, "key")?;
        let v = cstr(value, "value")?;
        c.set(k, v)
    })
}

/// Write the value of one key as text (NUL-terminated) into `buf` of `buf_len` bytes.
///
/// # Safety
/// `cfg` valid; `key` NUL-terminated; `buf` writable for `buf_len` bytes.
#[no_mangle]
pub unsafe extern "C" fn tfms3_config_get(
    cfg: *const tfms3_config,
    key: *const c_char,
    buf: *mut c_char,
    buf_len: usize,
) -> tfms3_status {
    guard(|| {
        let c = cfg.as_ref().ok_or_else(|| null("cfg"))?;
        let v = c.get(cstr(key, "key")?)?;
        write_str(&v, buf, buf_len, std::ptr::null_mut())
    })
}

/// Write the whole configuration as a JSON object (NUL-terminated) into `buf`.
/// `needed_out` (may be NULL) receives the size needed; call with `buf_len = 0` to ask.
///
/// # Safety
/// `cfg` valid; `buf` writable for `buf_len` bytes (may be NULL when `buf_len` is 0).
#[no_mangle]
pub unsafe extern "C" fn tfms3_config_to_json(
    cfg: *const tfms3_config,
    buf: *mut c_char,
    buf_len: usize,
    needed_out: *mut usize,
) -> tfms3_status {
    guard(|| {
        let c = cfg.as_ref().ok_or_else(|| null("cfg"))?;
        c.validate()?;
        let s = c.to_json();
        if buf_len == 0 && !needed_out.is_null() {
            *needed_out = s.len() + 1;
            return Ok(());
        }
        write_str(&s, buf, buf_len, needed_out)
    })
}

/// Check every field of a configuration (useful after filling the struct by hand).
///
/// # Safety
/// `cfg` must be valid or NULL.
#[no_mangle]
pub unsafe extern "C" fn tfms3_config_validate(cfg: *const tfms3_config) -> tfms3_status {
    guard(|| cfg.as_ref().ok_or_else(|| null("cfg"))?.validate())
}

// ------------------------------------------------------------------------------------
// Agent lifetime
// ------------------------------------------------------------------------------------

/// Create an agent for observations of `obs_dim` doubles and actions of `act_dim` doubles
/// in `[act_low[i], act_high[i]]` (finite, low < high). `cfg` is copied (NULL = defaults).
/// On success `*agent_out` receives a handle to free with `tfms3_agent_free`.
///
/// # Safety
/// `act_low`/`act_high` readable for `act_dim` doubles; `agent_out` writable.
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
            return Err(null("agent_out"));
        }
        *agent_out = std::ptr::null_mut();
        let c = cfg.as_ref().copied().unwrap_or_default();
        let lo = slice(act_low, act_dim as usize, "act_low")?;
        let hi = slice(act_high, act_dim as usize, "act_high")?;
        let inner = Agent::new(&c, obs_dim as usize, act_dim as usize, lo, hi)?;
        let search = crate::agent_search::SearchState::new(&inner);
        *agent_out = Box::into_raw(Box::new(tfms3_agent { inner, search }));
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
        let _ = catch_unwind(AssertUnwindSafe(|| drop(Box::from_raw(agent))));
    }
}

/// Copy the agent's configuration (as used) into `*cfg_out`.
///
/// # Safety
/// `agent` valid; `cfg_out` writable.
#[no_mangle]
pub unsafe extern "C" fn tfms3_agent_config(agent: *const tfms3_agent, cfg_out: *mut tfms3_config) -> tfms3_status {
    guard(|| {
        let a = agent_ref(agent)?;
        let out = cfg_out.as_mut().ok_or_else(|| null("cfg_out"))?;
        *out = a.inner.cfg;
        Ok(())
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
        let a = &agent_ref(agent)?.inner;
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
        let out = stats_out.as_mut().ok_or_else(|| null("stats_out"))?;
        *out = a.inner.stats;
        Ok(())
    })
}

// ------------------------------------------------------------------------------------
// Training and acting
// ------------------------------------------------------------------------------------

/// Called after each finished training episode of `tfms3_train`; return 0 to continue,
/// non-zero to stop training (then `tfms3_train` returns `TFMS3_INTERRUPTED`).
pub type tfms3_episode_fn = Option<unsafe extern "C" fn(user: *mut c_void, info: *const tfms3_episode_info) -> c_int>;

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
/// steps taken before it.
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
        let mut e = env_ref(env, &a.inner)?;
        let mut cb = |info: &tfms3_episode_info| match on_episode {
            Some(f) => f(on_episode_user, info) == 0,
            None => true,
        };
        let search = &mut a.search;
        a.inner.train(&mut e, n_steps, &mut cb, &mut |agent: &mut Agent, env: &mut dyn Env| {
            search.run_due_round(agent, env).map(|_| ())
        })
    })
}

/// What `tfms3_step` reports besides the action.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default)]
pub struct tfms3_step_info {
    /// This call ended the episode (terminated or truncated); `action_out` was zeroed and
    /// the next call must pass the reset observation of a new episode.
    pub episode_done: bool,
    /// A search round is due (Algorithm 1's schedule): call `tfms3_search_round`, typically
    /// with a separate env instance. Stays set until a round runs.
    pub search_due: bool,
    /// Training env steps taken so far.
    pub env_steps: u64,
    /// Return of the episode in progress (or of the one that just ended).
    pub episode_return: f64,
    /// Length of the episode in progress (or of the one that just ended).
    pub episode_length: u64,
}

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
///
/// Bad input (NULL, wrong `obs_dim`/`act_dim`, non-finite obs or reward) gives an error
/// status and changes nothing. `info_out` may be NULL.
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
        let done = a.inner.step(o, reward, terminated, truncated, out)?;
        if let Some(info) = info_out.as_mut() {
            let ag = &a.inner;
            *info = tfms3_step_info {
                episode_done: done.is_some(),
                search_due: ag.search_due,
                env_steps: ag.stats.env_steps,
                episode_return: done.map(|d| d.episode_return).or(ag.episode.as_ref().map(|e| e.ret)).unwrap_or(0.0),
                episode_length: done.map(|d| d.length).or(ag.episode.as_ref().map(|e| e.len)).unwrap_or(0),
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
        agent_mut(agent)?.inner.reset_episode();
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
        a.inner.act(o, out)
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
        let mut e = env_ref(env, &a.inner)?;
        let (m, s) = a.inner.evaluate(&mut e, episodes, seed)?;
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
/// (temp file + rename), with a format version and a CRC32 checksum.
///
/// # Safety
/// `agent` valid; `path` NUL-terminated.
#[no_mangle]
pub unsafe extern "C" fn tfms3_save(agent: *const tfms3_agent, path: *const c_char) -> tfms3_status {
    guard(|| {
        let a = agent_ref(agent)?;
        let p = cstr(path, "path")?;
        crate::checkpoint::save(&a.inner, std::path::Path::new(p))
    })
}

/// Load a checkpoint written by `tfms3_save` into a new agent (`*agent_out`). Continuing
/// from it gives bit-identical results to never having stopped. A missing file gives
/// `TFMS3_NOT_FOUND`, a corrupt or truncated one `TFMS3_CORRUPT_FILE`.
///
/// # Safety
/// `path` NUL-terminated; `agent_out` writable.
#[no_mangle]
pub unsafe extern "C" fn tfms3_load(path: *const c_char, agent_out: *mut *mut tfms3_agent) -> tfms3_status {
    guard(|| {
        if agent_out.is_null() {
            return Err(null("agent_out"));
        }
        *agent_out = std::ptr::null_mut();
        let p = cstr(path, "path")?;
        let inner = crate::checkpoint::load(std::path::Path::new(p))?;
        let search = crate::agent_search::SearchState::new(&inner);
        *agent_out = Box::into_raw(Box::new(tfms3_agent { inner, search }));
        Ok(())
    })
}

/// Number of actor parameters D (the dimension of theta).
///
/// # Safety
/// `agent` valid or NULL (returns 0).
#[no_mangle]
pub unsafe extern "C" fn tfms3_actor_param_count(agent: *const tfms3_agent) -> u64 {
    catch_unwind(AssertUnwindSafe(|| agent.as_ref().map(|a| a.inner.td3.actor.len() as u64).unwrap_or(0))).unwrap_or(0)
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
        let n = a.inner.td3.actor.len();
        if len != n as u64 {
            return Err(Error::dim(format!("len is {len}, the actor has {n} parameters")));
        }
        slice_mut(out, n, "out")?.copy_from_slice(&a.inner.td3.actor);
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
        let n = a.inner.td3.actor.len();
        if len != n as u64 {
            return Err(Error::dim(format!("len is {len}, the actor has {n} parameters")));
        }
        let p = slice(params, n, "params")?;
        if let Some(i) = p.iter().position(|v| !v.is_finite()) {
            return Err(Error::non_finite(format!("params[{i}] is {}", p[i])));
        }
        a.inner.td3.actor.copy_from_slice(p);
        Ok(())
    })
}
