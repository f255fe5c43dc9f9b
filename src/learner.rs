//! The learner: Algorithm 1 of the paper, TD3 with search rounds, in the two modes the
//! C ABI offers (it wraps this type one to one).
//!
//! * Library-driven (`train`): the library calls the host's env callbacks.
//! * Co-simulation (`step`): the host calls once per env transition.
//!
//! Both go through `transition`, so they train identically: the same seed and the same
//! transitions give bit-identical networks. One transition is, in this order:
//!
//! ```text
//! act       a ~ pi(s) + noise                     (agent.explore)
//! store     (s, a, r, s', terminated) -> replay   (agent.store)
//! update    TD3 iteration once m > start_steps    (agent.update)
//! snapshot  actor gradient -> G, every actor update (search.record_gradient)
//! schedule  m = M_start + k M: a round is due     (search::schedule)
//! round     library-driven: run it now; co-simulation: the host calls search_round
//! ```

use crate::agent::{to_f32, Agent, Episode, EpisodeInfo, Stats};
use crate::config::{Config, Variant};
use crate::env::Env;
use crate::error::{Error, Result};
use crate::search::{schedule, RoundOutcome, SearchState};

/// TD3 and its search state: everything a checkpoint holds.
pub struct Learner {
    pub agent: Agent,
    pub search: SearchState,
}

impl Learner {
    /// A learner for observations of `obs_dim` values and actions of `act_dim` values in
    /// `[low[i], high[i]]` (finite, low < high).
    pub fn new(cfg: &Config, obs_dim: usize, act_dim: usize, low: &[f64], high: &[f64]) -> Result<Learner> {
        crate::search::tabpfn::check_device(cfg.tabpfn_device)?;
        let agent = Agent::new(cfg, obs_dim, act_dim, low, high)?;
        let mut search = SearchState::new(cfg, agent.td3.actor_dim());
        search.prepare_surrogate(cfg)?;
        Ok(Learner { agent, search })
    }

    pub fn config(&self) -> &Config {
        &self.agent.cfg
    }

    pub fn stats(&self) -> &Stats {
        &self.agent.stats
    }

    /// Whether a search round is due (co-simulation mode; cleared by a round, run or skipped).
    pub fn search_due(&self) -> bool {
        self.search.due
    }

    /// Store one transition of the episode in progress and do what Algorithm 1 does after
    /// it: the TD3 update, the gradient snapshot and the schedule. Returns the finished
    /// episode's info if this transition ended it.
    fn transition(&mut self, next_obs: &[f32], reward: f64, terminated: bool, truncated: bool) -> Option<EpisodeInfo> {
        self.agent.store(next_obs, reward, terminated);
        if self.agent.update() {
            self.search.record_gradient(&self.agent.td3.actor_grad);
        }
        let cfg = &self.agent.cfg;
        if cfg.variant != Variant::Td3 && schedule::is_due(self.agent.stats.env_steps, cfg.search_start, cfg.search_period) {
            self.search.due = true;
        }
        (terminated || truncated).then(|| self.agent.end_episode(terminated))
    }

    /// Library-driven training for `n_steps` transitions (Algorithm 1). `on_episode` is
    /// called after each finished episode; returning false stops early (reported as
    /// `ErrorKind::Interrupted`). Rounds that fall due run at once through `env`.
    pub fn train(&mut self, env: &mut dyn Env, n_steps: u64, on_episode: &mut dyn FnMut(&EpisodeInfo) -> bool) -> Result<()> {
        self.agent.check_env(env)?;
        let mut obs64 = vec![0.0f64; self.agent.obs_dim];
        let mut act64 = vec![0.0f64; self.agent.act_dim];
        for _ in 0..n_steps {
            if self.agent.episode.is_none() {
                let k = self.agent.episodes_started;
                env.reset(self.agent.cfg.seed.wrapping_add(1_000_003u64.wrapping_mul(k)), &mut obs64)?;
                self.agent.episodes_started += 1;
                self.agent.begin_episode(to_f32(&obs64));
            }
            // Act. The action is drawn from a copy of the RNG so that a failing env step
            // leaves the agent exactly as it was.
            let obs = self.agent.episode.as_ref().unwrap().obs.clone();
            let saved_rng = self.agent.rng_act.clone();
            let a = self.agent.explore(&obs);
            for (d, s) in act64.iter_mut().zip(&a) {
                *d = *s as f64;
            }
            let out = match env.step(&act64, &mut obs64) {
                Ok(o) => o,
                Err(e) => {
                    self.agent.rng_act = saved_rng;
                    return Err(e);
                }
            };
            self.agent.episode.as_mut().unwrap().action = a;
            // Store, update, snapshot, schedule.
            let done = self.transition(&to_f32(&obs64), out.reward, out.terminated, out.truncated);
            let mut keep_going = done.is_none_or(|info| on_episode(&info));
            // Round.
            if self.search.due {
                // The search's rollouts reset the env: the training episode in progress ends
                // here (its transitions stay stored) and a new one starts after the round.
                if self.agent.episode.is_some() {
                    let info = self.agent.end_episode(false);
                    keep_going &= on_episode(&info);
                }
                self.search.run_due_round(&mut self.agent, env)?;
            }
            if !keep_going {
                return Err(Error::interrupted("stopped by the episode callback"));
            }
        }
        Ok(())
    }

    /// Co-simulation step. See `tfms3_step` in the header for the exact protocol.
    /// Validates everything before changing anything.
    pub fn step(
        &mut self,
        obs: &[f64],
        reward: f64,
        terminated: bool,
        truncated: bool,
        action_out: &mut [f64],
    ) -> Result<Option<EpisodeInfo>> {
        self.agent.check_obs(obs)?;
        self.agent.check_action_len(action_out.len())?;
        if !reward.is_finite() {
            return Err(Error::non_finite(format!("reward is {reward} (must be finite)")));
        }
        let o = to_f32(obs);
        if self.agent.episode.is_none() {
            if terminated || truncated {
                return Err(Error::invalid(
                    "the first call of an episode passes the reset observation with terminated = truncated = false",
                ));
            }
            let a = self.agent.explore(&o);
            write_action(action_out, &a);
            self.agent.episode = Some(Episode { obs: o, action: a, ret: 0.0, len: 0 });
            return Ok(None);
        }
        let done = self.transition(&o, reward, terminated, truncated);
        if done.is_some() {
            action_out.fill(0.0);
        } else {
            let a = self.agent.explore(&o);
            write_action(action_out, &a);
            self.agent.episode.as_mut().unwrap().action = a;
        }
        Ok(done)
    }

    /// Run one search round now (co-simulation mode, or on request) with rollouts in `env`.
    pub fn search_round(&mut self, env: &mut dyn Env) -> Result<RoundOutcome> {
        self.search.run_round(&mut self.agent, env)
    }

    /// Deterministic policy action (no noise, no learning).
    pub fn act(&mut self, obs: &[f64], out: &mut [f64]) -> Result<()> {
        self.agent.act(obs, out)
    }

    /// Mean and population std of the deterministic policy's return over `episodes`
    /// episodes with reset seeds `seed, seed + 1, ...`. Changes nothing.
    pub fn evaluate(&mut self, env: &mut dyn Env, episodes: u32, seed: u64) -> Result<(f64, f64)> {
        self.agent.evaluate(env, episodes, seed)
    }

    /// Abandon the episode in progress (nothing is stored).
    pub fn reset_episode(&mut self) {
        self.agent.reset_episode()
    }
}

fn write_action(out: &mut [f64], a: &[f32]) {
    for (d, s) in out.iter_mut().zip(a) {
        *d = *s as f64;
    }
}
