//! `tfms3_env`: the host's environment as C callbacks, and `CEnv`, which implements the
//! core's `Env` trait over them for the length of one call.

use crate::env::{Env, StepOut};
use crate::error::{check_finite, Error, ErrorKind, Result};
use std::os::raw::{c_int, c_void};

/// `reset(user, seed, obs_out)`: start an episode with the given seed and write the
/// first observation (`obs_dim` doubles) to `obs_out`. Return 0 on success.
pub type tfms3_reset_fn = Option<unsafe extern "C" fn(user: *mut c_void, seed: u64, obs_out: *mut f64) -> c_int>;

/// `step(user, action, obs_out, reward_out, terminated_out, truncated_out)`: apply
/// `action` (`act_dim` doubles), write the next observation, the reward and the two
/// episode-end flags. `terminated` = a terminal state (no bootstrapping), `truncated` =
/// a time limit (bootstrapped). Return 0 on success.
pub type tfms3_step_fn = Option<
    unsafe extern "C" fn(
        user: *mut c_void,
        action: *const f64,
        obs_out: *mut f64,
        reward_out: *mut f64,
        terminated_out: *mut bool,
        truncated_out: *mut bool,
    ) -> c_int,
>;

/// An environment provided by the host. The library never frees `user` and never keeps
/// a pointer to this struct beyond the call it was passed to.
#[repr(C)]
#[derive(Clone, Copy)]
pub struct tfms3_env {
    /// Opaque host pointer passed back to every callback.
    pub user: *mut c_void,
    /// Observation dimension (must equal the agent's).
    pub obs_dim: u32,
    /// Action dimension (must equal the agent's).
    pub act_dim: u32,
    /// Lower action bounds (`act_dim` doubles), or NULL to skip the bounds check.
    pub act_low: *const f64,
    /// Upper action bounds (`act_dim` doubles), or NULL to skip the bounds check.
    pub act_high: *const f64,
    /// Reset callback (required).
    pub reset: tfms3_reset_fn,
    /// Step callback (required).
    pub step: tfms3_step_fn,
}

/// A validated `tfms3_env` borrowed for one call.
pub struct CEnv<'a> {
    env: &'a tfms3_env,
    reset: unsafe extern "C" fn(*mut c_void, u64, *mut f64) -> c_int,
    step: unsafe extern "C" fn(*mut c_void, *const f64, *mut f64, *mut f64, *mut bool, *mut bool) -> c_int,
}

impl<'a> CEnv<'a> {
    /// Check the struct against the agent's dimensions and bounds.
    pub fn new(env: &'a tfms3_env, obs_dim: usize, act_low: &[f64], act_high: &[f64]) -> Result<Self> {
        let (reset, step) = match (env.reset, env.step) {
            (Some(r), Some(s)) => (r, s),
            _ => return Err(Error::new(ErrorKind::NullPointer, "env.reset or env.step is NULL")),
        };
        if env.obs_dim as usize != obs_dim || env.act_dim as usize != act_low.len() {
            return Err(Error::dim(format!(
                "env has obs_dim {} / act_dim {}, the agent {} / {}",
                env.obs_dim,
                env.act_dim,
                obs_dim,
                act_low.len()
            )));
        }
        let n = act_low.len();
        if !env.act_low.is_null() && !env.act_high.is_null() {
            // SAFETY: the header requires act_dim readable doubles when non-NULL.
            let lo = unsafe { std::slice::from_raw_parts(env.act_low, n) };
            let hi = unsafe { std::slice::from_raw_parts(env.act_high, n) };
            check_finite(lo, "env.act_low")?;
            check_finite(hi, "env.act_high")?;
            if lo != act_low || hi != act_high {
                return Err(Error::invalid("env action bounds differ from the agent's"));
            }
        }
        Ok(CEnv { env, reset, step })
    }
}

impl Env for CEnv<'_> {
    fn obs_dim(&self) -> usize {
        self.env.obs_dim as usize
    }
    fn act_dim(&self) -> usize {
        self.env.act_dim as usize
    }
    fn reset(&mut self, seed: u64, obs: &mut [f64]) -> Result<()> {
        debug_assert_eq!(obs.len(), self.obs_dim());
        // SAFETY: obs has obs_dim slots; the callback contract is documented in the header.
        let rc = unsafe { (self.reset)(self.env.user, seed, obs.as_mut_ptr()) };
        if rc != 0 {
            return Err(Error::callback(format!("env reset callback returned {rc}")));
        }
        check_finite(obs, "observation from env reset")
    }
    fn step(&mut self, action: &[f64], obs: &mut [f64]) -> Result<StepOut> {
        debug_assert_eq!(obs.len(), self.obs_dim());
        debug_assert_eq!(action.len(), self.act_dim());
        let mut out = StepOut::default();
        // SAFETY: as above; the flags are written through valid pointers to bools.
        let rc = unsafe {
            (self.step)(
                self.env.user,
                action.as_ptr(),
                obs.as_mut_ptr(),
                &mut out.reward,
                &mut out.terminated,
                &mut out.truncated,
            )
        };
        if rc != 0 {
            return Err(Error::callback(format!("env step callback returned {rc}")));
        }
        check_finite(obs, "observation from env step")?;
        crate::error::check_finite_scalar(out.reward, "reward from env step")?;
        Ok(out)
    }
}

/// The env argument of a call, checked against the agent.
pub(crate) unsafe fn env_ref<'a>(env: *const tfms3_env, agent: &crate::agent::Agent) -> Result<CEnv<'a>> {
    let e = env.as_ref().ok_or_else(|| Error::null("env"))?;
    CEnv::new(e, agent.obs_dim, &agent.act_low, &agent.act_high)
}

// SAFETY: a `CEnv` is only a view of the host's callbacks and `user` pointer. The parallel
// rollout calls (`tfms3_search_round_parallel`, `tfms3_train_parallel`) move each instance to
// one library thread for the length of the call; their documented contract makes the host
// responsible for callbacks of distinct instances running concurrently. The one shared use
// this allows (instances stepped from library threads) is exercised by tests/c/test_threads.c
// (four C instances, also under ThreadSanitizer) and tests/parallel_rollouts.rs (the C ABI's
// parallel round from Rust, each instance seen on its own thread).
unsafe impl Send for CEnv<'_> {}

/// Most env instances one parallel call takes (a thread each).
pub const TFMS3_MAX_PARALLEL_ENVS: usize = 1024;

/// The `envs[0..n]` argument of a parallel call, each checked against the agent. Refuses
/// NULL, n = 0, n > [`TFMS3_MAX_PARALLEL_ENVS`], and two instances with the same non-NULL `user`
/// pointer (one host object cannot be stepped from two threads at once).
pub(crate) unsafe fn envs_ref<'a>(envs: *const tfms3_env, n: usize, agent: &crate::agent::Agent) -> Result<Vec<CEnv<'a>>> {
    if envs.is_null() {
        return Err(Error::null("envs"));
    }
    if n == 0 || n > TFMS3_MAX_PARALLEL_ENVS {
        return Err(Error::invalid(format!("n_envs = {n}: give 1 to {TFMS3_MAX_PARALLEL_ENVS} env instances")));
    }
    // SAFETY: the caller passes n readable structs.
    let all = std::slice::from_raw_parts(envs, n);
    let mut users: Vec<usize> = all.iter().map(|e| e.user as usize).filter(|&u| u != 0).collect();
    users.sort_unstable();
    if users.windows(2).any(|w| w[0] == w[1]) {
        return Err(Error::invalid(
            "two env instances share one user pointer: each instance is stepped from its own thread, give each its own state",
        ));
    }
    all.iter()
        .enumerate()
        .map(|(i, e)| {
            CEnv::new(e, agent.obs_dim, &agent.act_low, &agent.act_high).map_err(|mut err| {
                err.message = format!("envs[{i}]: {}", err.message);
                err
            })
        })
        .collect()
}

/// The checked instances as the learner takes them (each moved to one library thread).
pub(crate) fn send_views<'a, 'b>(owned: &'a mut [CEnv<'b>]) -> Vec<&'a mut (dyn Env + Send + 'b)> {
    owned.iter_mut().map(|e| e as &mut (dyn Env + Send)).collect()
}
