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

use crate::agent::{Agent, Episode, EpisodeInfo, Stats};
use crate::nn::to_f32;
use crate::config::{Config, SearchMode, Variant};
use crate::env::Env;
use crate::error::{Error, Result};
use crate::rollout::Envs;
use crate::search::{schedule, RoundOutcome, SearchState};

/// TD3 and its search state: everything a checkpoint holds.
pub struct Learner {
    /// TD3: networks, buffer, exploration, counters (public for white-box tests; not a
    /// stable API).
    pub agent: Agent,
    /// The search state: gradient history, RNG, due flag, surrogates, log (public for
    /// white-box tests; not a stable API).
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

    /// Whether the networks (actor, critics, their targets) and the optimizers' moments are
    /// finite. Inputs are checked at every boundary, so this only fails after an internal
    /// overflow; `checkpoint::save` refuses such a state, and debug builds check it after
    /// every update.
    pub fn check_state(&self) -> Result<()> {
        let t = &self.agent.td3;
        for (name, v) in [
            ("actor", &t.actor),
            ("actor target", &t.actor_target),
            ("critic", &t.critic),
            ("critic target", &t.critic_target),
            ("actor Adam m", &t.actor_opt.m),
            ("actor Adam v", &t.actor_opt.v),
            ("critic Adam m", &t.critic_opt.m),
            ("critic Adam v", &t.critic_opt.v),
        ] {
            if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                return Err(Error::non_finite(format!(
                    "the agent's {name}[{i}] is {} after {} updates: its state is no longer finite",
                    v[i], self.agent.stats.updates
                )));
            }
        }
        Ok(())
    }

    /// The configuration the learner was created with.
    pub fn config(&self) -> &Config {
        &self.agent.cfg
    }

    /// The counters (steps, updates, episodes, rounds).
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
    ///
    /// A transition whose update (loss, gradients) or next action would not be finite is
    /// refused (NonFinite) and changes nothing: the store and the update are undone.
    fn transition(&mut self, next_obs: &[f32], reward: f64, terminated: bool, truncated: bool) -> Result<Option<EpisodeInfo>> {
        let undo = self.agent.undo_point();
        self.agent.store(next_obs, reward, terminated);
        let checked = self.agent.update().and_then(|actor_updated| {
            if !(terminated || truncated) {
                self.agent.check_policy(None, next_obs)?;
            }
            Ok(actor_updated)
        });
        match checked {
            Ok(true) => self.search.record_gradient(&self.agent.td3.actor_grad),
            Ok(false) => {}
            Err(e) => {
                self.agent.undo(undo);
                return Err(e);
            }
        }
        // Debug builds check the state after every update (an internal overflow is a bug to
        // see at the update that caused it); release builds check it before every save.
        if cfg!(debug_assertions) {
            self.check_state()?;
        }
        let cfg = &self.agent.cfg;
        if cfg.variant != Variant::Td3 && schedule::is_due(self.agent.stats.env_steps, cfg.search_start, cfg.search_period) {
            self.search.due = true;
        }
        Ok((terminated || truncated).then(|| self.agent.end_episode(terminated)))
    }

    /// Library-driven training for `n_steps` transitions (Algorithm 1). `on_episode` is
    /// called after each finished episode; returning false stops early (reported as
    /// `ErrorKind::Interrupted`). Rounds that fall due run at once through `env`.
    pub fn train(&mut self, env: &mut dyn Env, n_steps: u64, on_episode: &mut dyn FnMut(&EpisodeInfo) -> bool) -> Result<()> {
        self.train_impl(env, None, n_steps, on_episode)
    }

    /// [`train`](Self::train) with the search rounds' rollouts on `search_envs`, several at
    /// once (`crate::rollout`); the results are the same as `train`'s whatever their number.
    /// `env` (training) may be one of them: it is not stepped during a round. With
    /// `search_mode = stream` the rounds run on `env`'s stream and `search_envs` are not used
    /// (but still checked), so a host may always pass them.
    pub fn train_parallel(
        &mut self,
        env: &mut dyn Env,
        search_envs: &mut [&mut (dyn Env + Send)],
        n_steps: u64,
        on_episode: &mut dyn FnMut(&EpisodeInfo) -> bool,
    ) -> Result<()> {
        Envs::Many(&mut *search_envs).check(&|e| self.agent.check_env(e))?;
        self.train_impl(env, Some(search_envs), n_steps, on_episode)
    }

    fn train_impl(
        &mut self,
        env: &mut dyn Env,
        mut search_envs: Option<&mut [&mut (dyn Env + Send)]>,
        n_steps: u64,
        on_episode: &mut dyn FnMut(&EpisodeInfo) -> bool,
    ) -> Result<()> {
        self.agent.check_env(env)?;
        self.agent.forget_checked();
        if self.agent.cfg.search_mode == SearchMode::Stream {
            return self.train_stream(env, n_steps, on_episode);
        }
        let mut obs64 = vec![0.0f64; self.agent.obs_dim];
        let mut act64 = vec![0.0f64; self.agent.act_dim];
        for _ in 0..n_steps {
            if self.agent.episode.is_none() {
                let k = self.agent.episodes_started;
                env.reset(self.agent.cfg.seed.wrapping_add(1_000_003u64.wrapping_mul(k)), &mut obs64)?;
                crate::error::check_finite(&obs64, "observation from env reset")?;
                let o = to_f32(&obs64);
                self.agent.check_policy(None, &o)?;
                self.agent.episodes_started += 1;
                self.agent.begin_episode(o);
            }
            // Act. The action is drawn from a copy of the RNG so that a failing env step
            // leaves the agent exactly as it was.
            let obs = self.agent.episode.as_ref().unwrap().obs.clone();
            let saved_rng = self.agent.rng_act.clone();
            let a = self.agent.explore(&obs);
            for (d, s) in act64.iter_mut().zip(&a) {
                *d = *s as f64;
            }
            // The env's outputs pass the same finite-as-f32 rule as tfms3_step's inputs.
            let out = match env.step(&act64, &mut obs64).and_then(|o| {
                crate::error::check_finite(&obs64, "observation from env step")?;
                crate::error::check_finite_scalar(o.reward, "reward from env step")?;
                Ok(o)
            }) {
                Ok(o) => o,
                Err(e) => {
                    self.agent.rng_act = saved_rng;
                    return Err(e);
                }
            };
            self.agent.episode.as_mut().unwrap().action = a;
            // Store, update, snapshot, schedule.
            let done = self.transition(&to_f32(&obs64), out.reward, out.terminated, out.truncated)?;
            let mut ended = done.map(|info| info.length);
            let mut keep_going = done.is_none_or(|info| on_episode(&info));
            // Round.
            if self.search.due {
                // The search's rollouts reset the env: the training episode in progress ends
                // here (its transitions stay stored) and a new one starts after the round.
                if self.agent.episode.is_some() {
                    let info = self.agent.end_episode(false);
                    ended = Some(info.length);
                    keep_going &= on_episode(&info);
                }
                let mut envs = match search_envs.as_deref_mut() {
                    Some(many) => Envs::Many(many),
                    None => Envs::One(&mut *env),
                };
                self.agent.forget_checked(); // the round may change the actor
                self.search.run_due_round(&mut self.agent, &mut envs)?;
            }
            // Measurements (probe rounds, round designs) due within the episode that just ended:
            // only between episodes, so that training goes on exactly as without them. (Not
            // mid-episode even with search envs: a host may pass the training env among them, as
            // tfms3-mujoco does, and the next training step would then start from the rollouts'
            // state.)
            if self.agent.cfg.measures() {
                let last = self.agent.stats.env_steps;
                if let Some(len) = ended {
                    let first = (last + 1).saturating_sub(len);
                    let mut envs = match search_envs.as_deref_mut() {
                        Some(many) => Envs::Many(many),
                        None => Envs::One(&mut *env),
                    };
                    self.search.measure_after_episode(&mut self.agent, &mut envs, first, last)?;
                }
            }
            if !keep_going {
                return Err(Error::interrupted("stopped by the episode callback"));
            }
        }
        Ok(())
    }

    /// Library-driven training in stream mode: `env` is driven as one live stream through
    /// `step`, exactly as a co-simulation host would (one reset per episode, never a reset of
    /// the library's own), so rounds happen on the stream. `n_steps` counts training steps;
    /// candidate steps come on top. `on_episode` sees training episodes only.
    fn train_stream(&mut self, env: &mut dyn Env, n_steps: u64, on_episode: &mut dyn FnMut(&EpisodeInfo) -> bool) -> Result<()> {
        let target = self.agent.stats.env_steps.saturating_add(n_steps);
        let mut obs64 = vec![0.0f64; self.agent.obs_dim];
        let mut act = vec![0.0f64; self.agent.act_dim];
        if let Some(ep) = &self.agent.episode {
            // Continue the episode in progress (its last action is the one to apply).
            for (d, s) in act.iter_mut().zip(&ep.action) {
                *d = *s as f64;
            }
        }
        while self.agent.stats.env_steps < target {
            if self.agent.episode.is_none() {
                let k = self.agent.episodes_started;
                env.reset(self.agent.cfg.seed.wrapping_add(1_000_003u64.wrapping_mul(k)), &mut obs64)?;
                self.agent.episodes_started += 1;
                self.step(&obs64, 0.0, false, false, &mut act)?;
                continue;
            }
            let out = env.step(&act, &mut obs64)?;
            if let Some(info) = self.step(&obs64, out.reward, out.terminated, out.truncated, &mut act)? {
                if !info.candidate && !on_episode(&info) {
                    return Err(Error::interrupted("stopped by the episode callback"));
                }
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
        self.agent.forget_checked();
        self.agent.check_obs(obs)?;
        self.agent.check_action_len(action_out.len())?;
        crate::error::check_finite_scalar(reward, "reward")?;
        let o = to_f32(obs);
        if self.agent.episode.is_none() && (terminated || truncated) {
            return Err(Error::invalid(
                "the first call of an episode passes the reset observation with terminated = truncated = false",
            ));
        }
        if self.search.stream.is_some() {
            return self.stream_step(o, reward, terminated, truncated, action_out);
        }
        if self.agent.episode.is_none() {
            self.agent.check_policy(None, &o)?;
            let a = self.agent.explore(&o);
            write_action(action_out, &a);
            self.agent.episode = Some(Episode { obs: o, action: a, ret: 0.0, len: 0 });
            return Ok(None);
        }
        let done = self.transition(&o, reward, terminated, truncated)?;
        // Streaming search: a due round begins at the end of the training episode (windows:
        // at once), and the next action is then the first candidate's.
        let stream = self.agent.cfg.search_mode == SearchMode::Stream;
        if stream && self.search.due && (done.is_some() || self.agent.cfg.stream_window > 0) {
            self.search.begin_stream_round(&self.agent)?;
        }
        if done.is_some() {
            action_out.fill(0.0);
        } else if let Some(sr) = &self.search.stream {
            let a = self.agent.act_params(sr.theta(), &o);
            write_action(action_out, &a);
            self.agent.episode.as_mut().unwrap().action = a;
        } else {
            let a = self.agent.explore(&o);
            write_action(action_out, &a);
            self.agent.episode.as_mut().unwrap().action = a;
        }
        Ok(done)
    }

    /// `step` while a streaming round is in progress (`crate::search::stream`): the
    /// candidate acts deterministically, its transitions are search steps, an ended
    /// evaluation reports J and moves to the next candidate, the last one ends the round.
    fn stream_step(
        &mut self,
        o: Vec<f32>,
        reward: f64,
        terminated: bool,
        truncated: bool,
        action_out: &mut [f64],
    ) -> Result<Option<EpisodeInfo>> {
        let theta = self.search.stream.as_ref().unwrap().theta().to_vec();
        if self.agent.episode.is_none() {
            // The reset observation of a candidate episode.
            self.agent.check_policy(Some(&theta), &o)?;
            let a = self.agent.act_params(&theta, &o);
            write_action(action_out, &a);
            self.agent.episode = Some(Episode { obs: o, action: a, ret: 0.0, len: 0 });
            return Ok(None);
        }
        let cfg = &self.agent.cfg;
        let (push, critic, window) = (cfg.stream_store, cfg.stream_critic_updates, cfg.stream_window);
        let ended = terminated || truncated;
        // Checked before anything changes: the candidate's action at `o` (its theta is the same
        // unless this step ends its evaluation), then the critics' update (undone with the store).
        if !ended {
            self.agent.check_policy(Some(&theta), &o)?;
        }
        let undo = self.agent.undo_point();
        self.agent.store_search(&o, reward, terminated, push);
        if critic {
            if let Err(e) = self.agent.critic_update() {
                self.agent.undo(undo);
                return Err(e);
            }
        }
        let sr = self.search.stream.as_mut().unwrap();
        sr.ret += reward;
        sr.len += 1;
        sr.steps += 1;
        let evaluated = if window > 0 { sr.len >= window || terminated } else { ended };
        let mut round_over = false;
        if evaluated {
            round_over = self.search.stream_evaluation_done(&mut self.agent)?.is_some();
        }
        let info = if ended {
            let ep = self.agent.episode.take().unwrap();
            action_out.fill(0.0);
            Some(EpisodeInfo { episode_return: ep.ret, length: ep.len, terminated, stats: self.agent.stats, candidate: true })
        } else {
            let a = match (&self.search.stream, round_over) {
                (Some(sr), false) => {
                    let theta = sr.theta().to_vec();
                    self.agent.act_params(&theta, &o)
                }
                // Window mode: the round ended mid-episode, training resumes on this step.
                _ => self.agent.explore(&o),
            };
            write_action(action_out, &a);
            self.agent.episode.as_mut().unwrap().action = a;
            None
        };
        Ok(info)
    }

    /// Where a co-simulation stream is: None while training, else (round number, candidate
    /// index, candidates in the round, return of the evaluation in progress).
    pub fn stream_position(&self) -> Option<(u64, usize, usize, f64)> {
        self.search.stream.as_ref().map(|sr| (sr.index, sr.candidate(), sr.candidates(), sr.ret))
    }

    /// Run one search round now (co-simulation mode, or on request) with rollouts in `env`.
    pub fn search_round(&mut self, env: &mut dyn Env) -> Result<RoundOutcome> {
        self.search.run_round(&mut self.agent, env)
    }

    /// [`search_round`](Self::search_round) with its rollouts on several env instances at
    /// once (`crate::rollout`: one library thread per env). The round's result, every
    /// candidate's return and the counters are the same as `search_round`'s on one env.
    pub fn search_round_parallel(&mut self, envs: &mut [&mut (dyn Env + Send)]) -> Result<RoundOutcome> {
        self.search.run_round_on(&mut self.agent, &mut Envs::Many(envs))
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

    /// Abandon the episode in progress (nothing more is stored). During a streaming round the
    /// candidate's evaluation in progress is discarded and repeated.
    pub fn reset_episode(&mut self) {
        if let Some(sr) = self.search.stream.as_mut() {
            sr.restart_evaluation();
        }
        self.agent.reset_episode()
    }
}

fn write_action(out: &mut [f64], a: &[f32]) {
    for (d, s) in out.iter_mut().zip(a) {
        *d = *s as f64;
    }
}
