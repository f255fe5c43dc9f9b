//! Rollouts: deterministic episodes of a given actor, one after another on one environment or
//! concurrently on several.
//!
//! A search round's J(theta), its held-out check and its pool diagnostic are lists of
//! *jobs*, each one episode of the actor `thetas[k]` from reset seed `seed`. A job's result
//! depends on nothing but `(theta, seed)` (the actor is deterministic and the host's reset
//! fully determines the episode), so the jobs of a list can run on several env instances at
//! once and every result is bit-identical to running them in order on one.
//!
//! With several envs (`Envs::Many`), jobs run on the library's own scoped threads, one per
//! env (at most one per job): each thread owns one env for the whole list and takes the next
//! job in index order. After a job fails, no thread starts a new one; the jobs already
//! started finish. The list's error is the one of the *lowest-index* failing job, the same as
//! in order, and so are the transitions kept for the replay buffer (those of the jobs before
//! it, in job order). Only the counters can differ from an in-order run after a failure:
//! they include the jobs that ran concurrently with or after the failing one.

use crate::env::Env;
use crate::error::{check_finite, check_finite_scalar, Result};
use crate::nn::Tape;
use crate::td3::Td3;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Mutex;

/// One stored transition `(obs, action, reward, next_obs, terminated)`.
pub(crate) type Transition = (Vec<f32>, Vec<f32>, f32, Vec<f32>, bool);

/// One finished episode of a job.
#[derive(Debug, Default)]
pub(crate) struct EpisodeResult {
    /// Undiscounted return.
    pub ret: f64,
    /// Environment steps it took.
    pub steps: u64,
    /// Its transitions (only when asked to keep them).
    pub transitions: Vec<Transition>,
}

/// The environments a list of jobs may use.
pub enum Envs<'a, 'b> {
    /// One env, jobs in order on the calling thread.
    One(&'a mut dyn Env),
    /// Several env instances of the same task, used concurrently (see the module docs).
    Many(&'a mut [&'b mut (dyn Env + Send)]),
}

impl Envs<'_, '_> {
    /// How many jobs can run at once.
    pub fn len(&self) -> usize {
        match self {
            Envs::One(_) => 1,
            Envs::Many(v) => v.len(),
        }
    }

    /// Never true (an `Envs` holds at least one env once checked by `check`).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Check every env against the agent's dimensions (`check` is `Agent::check_env`).
    pub(crate) fn check(&self, check: &dyn Fn(&dyn Env) -> Result<()>) -> Result<()> {
        match self {
            Envs::One(e) => check(&**e),
            Envs::Many(v) => {
                if v.is_empty() {
                    return Err(crate::error::Error::invalid("parallel rollouts need at least one env instance"));
                }
                v.iter().try_for_each(|e| check(&**e))
            }
        }
    }

    /// Run `jobs` (`(index into thetas, reset seed)`); element i of the result is job i's
    /// episode, `None` for a job not started because an earlier one failed.
    pub(crate) fn run(
        &mut self,
        td3: &Td3,
        thetas: &[&[f32]],
        jobs: &[(usize, u64)],
        keep: bool,
    ) -> Vec<Option<Result<EpisodeResult>>> {
        match self {
            Envs::One(env) => {
                let mut tape = Tape::default();
                let mut out = Vec::with_capacity(jobs.len());
                for &(k, seed) in jobs {
                    let r = episode(td3, &mut **env, thetas[k], seed, keep, &mut tape);
                    let failed = r.is_err();
                    out.push(Some(r));
                    if failed {
                        break;
                    }
                }
                out.resize_with(jobs.len(), || None);
                out
            }
            Envs::Many(envs) if envs.len() == 1 || jobs.len() <= 1 => Envs::One(&mut *envs[0]).run(td3, thetas, jobs, keep),
            Envs::Many(envs) => {
                let next = AtomicUsize::new(0);
                let stop = AtomicBool::new(false);
                let slots: Vec<Mutex<Option<Result<EpisodeResult>>>> = (0..jobs.len()).map(|_| Mutex::new(None)).collect();
                let workers = envs.len().min(jobs.len());
                std::thread::scope(|s| {
                    let mut handles = Vec::with_capacity(workers);
                    for env in envs.iter_mut().take(workers) {
                        let (next, stop, slots) = (&next, &stop, &slots);
                        handles.push(s.spawn(move || {
                            let mut tape = Tape::default();
                            while !stop.load(Ordering::Acquire) {
                                let i = next.fetch_add(1, Ordering::AcqRel);
                                let Some(&(k, seed)) = jobs.get(i) else { break };
                                let r = episode(td3, &mut **env, thetas[k], seed, keep, &mut tape);
                                if r.is_err() {
                                    stop.store(true, Ordering::Release);
                                }
                                *slots[i].lock().unwrap_or_else(|p| p.into_inner()) = Some(r);
                            }
                        }));
                    }
                    // Joined one by one (pthread_join), not only at the scope's end: that is the
                    // synchronisation a host's ThreadSanitizer sees between its callbacks on our
                    // threads and its own code after the call. A panic is re-raised here.
                    for h in handles {
                        if let Err(p) = h.join() {
                            std::panic::resume_unwind(p);
                        }
                    }
                });
                slots.into_iter().map(|m| m.into_inner().unwrap_or_else(|p| p.into_inner())).collect()
            }
        }
    }
}

/// What a finished list of jobs adds up to: the steps of every episode that finished (also
/// after a failure), and either the episodes in job order or the first failure.
pub(crate) struct Batch {
    /// Steps of every finished episode.
    pub steps: u64,
    /// The episodes (all of them), or the error of the lowest-index failing job.
    pub episodes: Result<Vec<EpisodeResult>>,
}

/// Fold `run`'s per-job results into a [`Batch`].
pub(crate) fn collect(results: Vec<Option<Result<EpisodeResult>>>) -> Batch {
    let mut steps = 0;
    let mut episodes = Vec::with_capacity(results.len());
    let mut first_err = None;
    for r in results {
        match r {
            Some(Ok(e)) => {
                steps += e.steps;
                if first_err.is_none() {
                    episodes.push(e);
                }
            }
            Some(Err(e)) if first_err.is_none() => first_err = Some(e),
            Some(Err(_)) | None => {}
        }
    }
    Batch { steps, episodes: first_err.map_or(Ok(episodes), Err) }
}

/// One deterministic episode of the actor `params` from reset seed `seed`: its return, its
/// steps and, with `keep`, its transitions. Every observation and reward is checked finite
/// (as f32): a non-finite one fails the episode.
pub(crate) fn episode(
    td3: &Td3,
    env: &mut dyn Env,
    params: &[f32],
    seed: u64,
    keep: bool,
    tape: &mut Tape,
) -> Result<EpisodeResult> {
    let (od, ad) = (td3.obs_dim, td3.act_dim);
    let mut obs64 = vec![0.0f64; od];
    let mut o = vec![0.0f32; od];
    let mut a = vec![0.0f32; ad];
    let mut a64 = vec![0.0f64; ad];
    env.reset(seed, &mut obs64)?;
    check_finite(&obs64, "observation from a rollout reset")?;
    let mut out = EpisodeResult::default();
    loop {
        for (d, s) in o.iter_mut().zip(&obs64) {
            *d = *s as f32;
        }
        td3.act_with(params, &o, tape, &mut a);
        // A NaN action is never handed to the host's env (an observation of 3e38, or a
        // candidate far outside the trust region, overflows the actor's arithmetic).
        if let Some(j) = a.iter().position(|v| !v.is_finite()) {
            return Err(crate::error::Error::non_finite(format!(
                "a rollout's action[{j}] is {} (the observation or the parameters overflow the actor's 32-bit arithmetic)",
                a[j]
            )));
        }
        for (d, s) in a64.iter_mut().zip(&a) {
            *d = *s as f64;
        }
        let step = env.step(&a64, &mut obs64)?;
        check_finite(&obs64, "observation from a rollout step")?;
        check_finite_scalar(step.reward, "reward from a rollout step")?;
        out.ret += step.reward;
        out.steps += 1;
        if keep {
            // (finite as f32: checked just above)
            out.transitions.push((o.clone(), a.clone(), step.reward as f32, crate::nn::to_f32(&obs64), step.terminated));
        }
        if step.terminated || step.truncated {
            return Ok(out);
        }
    }
}
