//! The TD3 agent: networks, replay buffer, exploration and the counters, as the pieces the
//! training loop (Algorithm 1, src/learner.rs) puts together: act, store, update.
//! The agent knows nothing about the search; the search uses its rollouts.
//!
//! Exploration (Fujimoto's `main.py`): while `env_steps < start_steps` actions are
//! uniform in the bounds, afterwards `pi(s) + N(0, expl_noise * scale)` clipped to the
//! bounds; after storing transition number `m` (counted from 1) one TD3 iteration runs
//! when `m > start_steps`.

use crate::config::Config;
use crate::env::Env;
use crate::error::{check_finite, Error, Result};
use crate::nn::{to_f32, Tape};
use crate::replay_buffer::{Batch, ReplayBuffer};
use crate::rng::Rng;
use crate::td3::Td3;

/// Counters, reported everywhere progress is reported (the C ABI's `tfms3_stats`
/// documents each): training transitions taken and stored, env steps spent in search
/// rollouts (held-out checks that decide a round included), finished episodes, TD3
/// iterations, actor updates, completed search rounds, the return and length of the last
/// finished episode, and the steps of the measurements outside every budget.
/// Grouped here by topic; the C struct keeps its historical order.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Stats {
    // Training.
    /// Training environment steps (transitions stored in the replay buffer).
    pub env_steps: u64,
    /// TD3 iterations (critic updates).
    pub updates: u64,
    /// Actor (and target network) updates: every `policy_delay`-th iteration.
    pub actor_updates: u64,
    // Episodes.
    /// Finished training episodes.
    pub episodes: u64,
    /// Return of the last finished training episode.
    pub last_episode_return: f64,
    /// Length in steps of the last finished training episode.
    pub last_episode_length: u64,
    // Search.
    /// Completed search rounds.
    pub search_rounds: u64,
    /// Environment steps of the search rounds' rollouts (held-out checks that decide a
    /// round included).
    pub search_env_steps: u64,
    // Measurements (outside every budget).
    /// Steps of the pool diagnostic (`diag_every`), outside every budget.
    pub diagnostic_env_steps: u64,
    /// Held-out check steps while the check only measures (`accept = best`); with
    /// `accept = validated` the check decides the round, so its steps are search steps.
    pub holdout_env_steps: u64,
}

/// What [`Agent::undo`] restores.
pub(crate) struct Undo {
    episode: Option<Episode>,
    stats: Stats,
    rng_train: Rng,
    buffer: crate::replay_buffer::PushUndo,
}

/// The episode in progress.
#[derive(Clone, Debug, PartialEq)]
pub struct Episode {
    /// The current observation (f32, as stored in the buffer).
    pub obs: Vec<f32>,
    /// The action returned for `obs` and not yet answered (co-simulation mode).
    pub action: Vec<f32>,
    /// Return so far.
    pub ret: f64,
    /// Steps so far.
    pub len: u64,
}

/// One finished training episode: its return and length, whether it ended by termination
/// (else by truncation or a search round), and the counters after its last transition
/// (`stats.episodes` is its index, 1 = first).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct EpisodeInfo {
    /// The episode's undiscounted return.
    pub episode_return: f64,
    /// Its length in steps.
    pub length: u64,
    /// Whether it ended in a terminal state (else by truncation or a search round).
    pub terminated: bool,
    /// The counters after its last transition.
    pub stats: Stats,
    /// A streaming search's candidate episode (not a training episode: `stats.episodes`
    /// does not count it).
    pub candidate: bool,
}

/// The TD3 agent: networks and optimizers, replay buffer, exploration, counters and the
/// episode in progress. [`crate::Learner`] adds the search state; its fields are public so
/// that tests can inspect the state, which is not a stable API.
#[derive(Clone, Debug)]
pub struct Agent {
    /// The configuration it was created with (validated).
    pub cfg: Config,
    /// Observation length.
    pub obs_dim: usize,
    /// Action length.
    pub act_dim: usize,
    /// Lower action bounds.
    pub act_low: Vec<f64>,
    /// Upper action bounds.
    pub act_high: Vec<f64>,
    /// Actor, twin critics, their targets and Adam states.
    pub td3: Td3,
    /// The replay buffer.
    pub buffer: ReplayBuffer,
    /// Exploration noise and the initial random actions.
    pub rng_act: Rng,
    /// Mini-batch sampling and target policy noise.
    pub rng_train: Rng,
    /// The counters.
    pub stats: Stats,
    /// The episode in progress, if any.
    pub episode: Option<Episode>,
    /// Episodes started in library-driven mode (their reset seeds are `seed + 1000003 * k`).
    pub episodes_started: u64,
    batch: Batch,
    /// The replay slot that made the last update fail: removed once the call is undone.
    quarantine: Option<usize>,
    /// The actor's deterministic action for an observation, from the last `check_policy`, for
    /// the `explore` that follows it in the same call (the check's forward is then the only
    /// one). Cleared by `forget_checked` at every entry that may change the actor in between.
    checked: Option<(Vec<f32>, Vec<f32>)>,
    tape: Tape,
}

/// The sizes an agent may have (also what `tfms3_memory_bytes` accepts, so that it never
/// sizes an agent that `tfms3_agent_new` would refuse).
pub(crate) fn check_dims(obs_dim: usize, act_dim: usize) -> Result<()> {
    if obs_dim == 0 || act_dim == 0 || obs_dim > 1 << 20 || act_dim > 1 << 16 {
        return Err(Error::dim(format!(
            "obs_dim {obs_dim} / act_dim {act_dim} out of range (1 to {} / 1 to {})",
            1u32 << 20,
            1u32 << 16
        )));
    }
    Ok(())
}

impl Agent {
    /// An agent for `cfg` (validated here) with observations of `obs_dim` values and
    /// actions of `act_dim` values in `[low[i], high[i]]` (finite, low < high).
    pub fn new(cfg: &Config, obs_dim: usize, act_dim: usize, low: &[f64], high: &[f64]) -> Result<Agent> {
        cfg.validate()?;
        check_dims(obs_dim, act_dim)?;
        if low.len() != act_dim || high.len() != act_dim {
            return Err(Error::dim("action bounds must have act_dim entries"));
        }
        check_finite(low, "act_low")?;
        check_finite(high, "act_high")?;
        if let Some(i) = (0..act_dim).find(|&i| low[i] >= high[i]) {
            return Err(Error::invalid(format!("act_low[{i}] = {} must be < act_high[{i}] = {}", low[i], high[i])));
        }
        // The actor scales tanh by (high - low) / 2 in f32: that span must be finite too.
        if let Some(i) = (0..act_dim).find(|&i| !crate::error::f32_finite(high[i] - low[i])) {
            return Err(Error::non_finite(format!(
                "act_high[{i}] - act_low[{i}] = {} is not finite as a 32-bit float",
                high[i] - low[i]
            )));
        }
        // Before any allocation: a configuration that cannot fit fails here, with the count.
        crate::memory::check(cfg, obs_dim, act_dim)?;
        let mut rng_init = Rng::stream(cfg.seed, 1);
        let td3 = Td3::new(cfg, obs_dim, act_dim, low, high, &mut rng_init);
        Ok(Agent {
            cfg: cfg.clone(),
            obs_dim,
            act_dim,
            act_low: low.to_vec(),
            act_high: high.to_vec(),
            td3,
            buffer: ReplayBuffer::new(cfg.buffer_size as usize, obs_dim, act_dim),
            rng_act: Rng::stream(cfg.seed, 2),
            rng_train: Rng::stream(cfg.seed, 3),
            stats: Stats::default(),
            episode: None,
            episodes_started: 0,
            batch: Batch::default(),
            quarantine: None,
            checked: None,
            tape: Tape::default(),
        })
    }

    /// Deterministic policy action (no noise, no learning).
    pub fn act(&mut self, obs: &[f64], out: &mut [f64]) -> Result<()> {
        self.check_obs(obs)?;
        self.check_action_len(out.len())?;
        let o = to_f32(obs);
        let mut a = vec![0.0f32; self.act_dim];
        self.td3.act_with(&self.td3.actor, &o, &mut self.tape, &mut a);
        // Never an OK status with a NaN action (an observation of 3e38 overflows the actor).
        if let Some(j) = a.iter().position(|v| !v.is_finite()) {
            return Err(Error::non_finite(format!(
                "the observation makes the policy's action[{j}] {}: too large for the actor's 32-bit arithmetic",
                a[j]
            )));
        }
        for (d, s) in out.iter_mut().zip(&a) {
            *d = *s as f64;
        }
        Ok(())
    }

    pub(crate) fn check_obs(&self, obs: &[f64]) -> Result<()> {
        if obs.len() != self.obs_dim {
            return Err(Error::dim(format!("observation has {} entries, obs_dim is {}", obs.len(), self.obs_dim)));
        }
        check_finite(obs, "observation")
    }

    pub(crate) fn check_action_len(&self, n: usize) -> Result<()> {
        if n != self.act_dim {
            return Err(Error::dim(format!("action buffer has {n} entries, act_dim is {}", self.act_dim)));
        }
        Ok(())
    }

    /// Start an episode at `obs` (its first action is not chosen yet).
    pub(crate) fn begin_episode(&mut self, obs: Vec<f32>) {
        self.episode = Some(Episode { obs, action: vec![0.0; self.act_dim], ret: 0.0, len: 0 });
    }

    /// The exploration action for `obs` (draws from `rng_act`).
    pub(crate) fn explore(&mut self, obs: &[f32]) -> Vec<f32> {
        let mut a = vec![0.0f32; self.act_dim];
        if self.stats.env_steps < self.cfg.start_steps {
            for ((aj, &lo), &hi) in a.iter_mut().zip(&self.act_low).zip(&self.act_high) {
                *aj = self.rng_act.uniform_range(lo, hi) as f32;
            }
        } else {
            // The forward `check_policy` just made for this observation, if it did (same actor:
            // see `checked`), else a new one: the same bits either way.
            match self.checked.take() {
                Some((o, out)) if o == obs => a.copy_from_slice(&out),
                _ => self.td3.act_with(&self.td3.actor, obs, &mut self.tape, &mut a),
            }
            for ((aj, &lo), &hi) in a.iter_mut().zip(&self.act_low).zip(&self.act_high) {
                let h = 0.5 * (hi - lo);
                let v = *aj as f64 + self.rng_act.normal() * self.cfg.expl_noise * h;
                *aj = v.clamp(lo, hi) as f32;
            }
        }
        a
    }

    /// Store the transition (obs, action) -> (next_obs, reward) of the episode in progress
    /// and count it.
    pub(crate) fn store(&mut self, next_obs: &[f32], reward: f64, terminated: bool) {
        self.advance(next_obs, reward, terminated, true);
        self.stats.env_steps += 1;
    }

    /// A transition of the streaming search's candidate episode: the episode's observation,
    /// return and length move on as in `store`, the replay buffer gets it only with `push`
    /// (`stream_store`), and it counts as a search step, not a training step.
    pub(crate) fn store_search(&mut self, next_obs: &[f32], reward: f64, terminated: bool, push: bool) {
        self.advance(next_obs, reward, terminated, push);
        self.stats.search_env_steps += 1;
    }

    /// The episode in progress moves to `next_obs` (return, length), the transition going
    /// into the replay buffer with `push`.
    fn advance(&mut self, next_obs: &[f32], reward: f64, terminated: bool, push: bool) {
        let ep = self.episode.as_mut().expect("a transition without an episode");
        if push {
            self.buffer.push(&ep.obs, &ep.action, reward as f32, next_obs, terminated);
        }
        ep.ret += reward;
        ep.len += 1;
        ep.obs.clear();
        ep.obs.extend_from_slice(next_obs);
    }

    /// A critic-only TD3 update (`stream_critic_updates`), counted in `updates`. Refused as
    /// `update`.
    pub(crate) fn critic_update(&mut self) -> Result<()> {
        if self.buffer.is_empty() {
            return Ok(());
        }
        let rng = self.rng_train.clone();
        self.buffer.sample(self.cfg.batch_size as usize, &mut self.rng_train, &mut self.batch);
        if let Err(e) = self.td3.critic_step(&self.batch, &mut self.rng_train) {
            return Err(self.refused_update(e, rng));
        }
        self.stats.updates += 1;
        Ok(())
    }

    /// A refused update: the RNG back to `rng` (as before the batch was drawn), and the batch's
    /// transition with the largest inputs marked for removal from the replay buffer: left
    /// there, it would fail every later update that samples it (the agent would be stuck).
    fn refused_update(&mut self, e: Error, rng: Rng) -> Error {
        let (o, size) = (self.obs_dim, self.buffer.len() as u64);
        let mut replay = rng.clone();
        let mut worst = (0usize, -1f32);
        for j in 0..self.batch.n {
            let slot = replay.below(size) as usize; // the draws `sample` made
            let big = |v: &[f32]| v.iter().fold(0f32, |m, x| if x.is_nan() { f32::INFINITY } else { m.max(x.abs()) });
            let score = big(&self.batch.obs[j * o..(j + 1) * o])
                .max(big(&self.batch.next_obs[j * o..(j + 1) * o]))
                .max(big(&self.batch.reward[j..j + 1]));
            if score > worst.1 {
                worst = (slot, score);
            }
        }
        self.rng_train = rng;
        self.quarantine = Some(worst.0);
        let cap = self.buffer.capacity;
        let what = if worst.0 == (self.buffer.ptr + cap - 1) % cap {
            // The transition this call stored (undone with the call): its reward or next
            // observation, or the episode's current observation, which only a reset replaces.
            format!(
                "It is this call's transition (|x| up to {:e}): nothing was stored or changed (if the episode's current \
                 observation is the large one, abandon the episode with tfms3_episode_reset).",
                worst.1
            )
        } else {
            format!(
                "The stored transition with the largest inputs (|x| up to {:e}) is removed from the replay buffer; the \
                 call changed nothing else.",
                worst.1
            )
        };
        Error::new(e.kind, format!("{} {what}", e.message))
    }

    /// The state before a transition and its update: [`Agent::undo`] restores it, so that a
    /// call refused after it (an update or an action that would not be finite) changes nothing.
    pub(crate) fn undo_point(&self) -> Undo {
        Undo { episode: self.episode.clone(), stats: self.stats, rng_train: self.rng_train.clone(), buffer: self.buffer.undo_point() }
    }

    /// Back to `u`: the transition stored since, and the update done since (if any), undone.
    pub(crate) fn undo(&mut self, u: Undo) {
        // `updates` counts applied updates only: it says whether one is to be undone.
        if self.stats.updates != u.stats.updates {
            self.td3.undo_update();
        }
        // Always correct: with no push since, it restores the values that are there.
        let pushed = u.buffer.slot();
        self.buffer.undo(u.buffer);
        // The transition that failed an update goes, unless it is the one just undone.
        if let Some(i) = self.quarantine.take() {
            if i != pushed && i < self.buffer.len() {
                self.buffer.remove(i);
            }
        }
        self.episode = u.episode;
        self.stats = u.stats;
        self.rng_train = u.rng_train;
    }

    /// The action the policy (the actor, or `params`) takes at `obs` must be finite: an
    /// observation finite as an f32 can still overflow the actor's 32-bit arithmetic (obs[0] =
    /// 3e38 gave NaN actions with an OK status). Checked before the action is returned, while
    /// the call can still be undone. The uniform actions before `start_steps` need no check.
    pub(crate) fn check_policy(&mut self, params: Option<&[f32]>, obs: &[f32]) -> Result<()> {
        if params.is_none() && self.stats.env_steps < self.cfg.start_steps {
            return Ok(());
        }
        let mut a = [0f32; 8];
        let mut heap = Vec::new();
        let out: &mut [f32] = if self.act_dim <= a.len() {
            &mut a[..self.act_dim]
        } else {
            heap.resize(self.act_dim, 0.0);
            &mut heap
        };
        let p = params.unwrap_or(&self.td3.actor);
        self.td3.act_with(p, obs, &mut self.tape, out);
        self.checked = None;
        // The hidden activations too: a saturated tanh hides an overflow (obs = 3e38 gives a
        // finite action from activations of 1e37), which the critics' updates would meet. Below
        // ACT_MAX, the products of an update stay below its gradient bound (td3.rs, G_MAX).
        const ACT_MAX: f32 = 1e9;
        let acts = &self.tape.acts;
        let hidden = acts[1..acts.len() - 1].iter().flatten().fold(0f32, |m, x| if x.is_nan() { f32::INFINITY } else { m.max(x.abs()) });
        let big = || obs.iter().fold(0f32, |m, x| m.max(x.abs()));
        if let Some(j) = out.iter().position(|v| !v.is_finite()) {
            return Err(Error::non_finite(format!(
                "the observation (largest |obs[i]| = {:e}) makes the policy's action[{j}] {}: an observation that large \
                 overflows the actor's 32-bit arithmetic; nothing was stored or changed",
                big(),
                out[j]
            )));
        }
        if hidden > ACT_MAX {
            return Err(Error::non_finite(format!(
                "the observation (largest |obs[i]| = {:e}) drives the policy's hidden activations to {hidden:e} (more than \
                 {ACT_MAX:e}): an observation that large overflows the networks' 32-bit arithmetic in the updates; nothing \
                 was stored or changed",
                big()
            )));
        }
        if params.is_none() {
            self.checked = Some((obs.to_vec(), out.to_vec()));
        }
        Ok(())
    }

    /// Forget `checked` (the actor may change before the next `explore`: a round, a load, a
    /// host setting the parameters). Called at the start of every call into the learner.
    pub(crate) fn forget_checked(&mut self) {
        self.checked = None;
    }

    /// The deterministic action of the actor `params` for `obs` (no noise).
    pub(crate) fn act_params(&mut self, params: &[f32], obs: &[f32]) -> Vec<f32> {
        let mut a = vec![0.0f32; self.act_dim];
        self.td3.act_with(params, obs, &mut self.tape, &mut a);
        a
    }

    /// The TD3 iteration that is due after the last stored transition, if any. Returns
    /// true when it updated the actor (its gradient is then in `td3.actor_grad`).
    /// Refused (NonFinite, nothing changed) when its loss or gradients would not be finite.
    pub(crate) fn update(&mut self) -> Result<bool> {
        if self.stats.env_steps <= self.cfg.start_steps {
            return Ok(false);
        }
        let rng = self.rng_train.clone();
        self.buffer.sample(self.cfg.batch_size as usize, &mut self.rng_train, &mut self.batch);
        let actor_updated = match self.td3.train_step(&self.batch, &mut self.rng_train) {
            Ok(a) => a,
            Err(e) => return Err(self.refused_update(e, rng)),
        };
        self.stats.updates += 1;
        if actor_updated {
            self.stats.actor_updates += 1;
        }
        Ok(actor_updated)
    }

    /// End the episode in progress and report it.
    pub(crate) fn end_episode(&mut self, terminated: bool) -> EpisodeInfo {
        let ep = self.episode.take().expect("episode");
        self.stats.episodes += 1;
        self.stats.last_episode_return = ep.ret;
        self.stats.last_episode_length = ep.len;
        EpisodeInfo { episode_return: ep.ret, length: ep.len, terminated, stats: self.stats, candidate: false }
    }

    /// Abandon the episode in progress (nothing is stored).
    pub fn reset_episode(&mut self) {
        self.episode = None;
    }

    pub(crate) fn check_env(&self, env: &dyn Env) -> Result<()> {
        if env.obs_dim() != self.obs_dim || env.act_dim() != self.act_dim {
            return Err(Error::dim(format!(
                "env has obs_dim {} / act_dim {}, the agent {} / {}",
                env.obs_dim(),
                env.act_dim(),
                self.obs_dim,
                self.act_dim
            )));
        }
        Ok(())
    }

    /// Return of one deterministic episode of the actor `params` from reset seed `seed`,
    /// and the steps it took. Used by evaluation and by the search's J(theta).
    pub fn rollout(&mut self, env: &mut dyn Env, params: &[f32], seed: u64) -> Result<(f64, u64)> {
        self.rollout_stored(env, params, seed, false)
    }

    /// `rollout`, and with `store` its transitions also go into the replay buffer (the
    /// search's `search_to_replay`). They are checked as training transitions are: a
    /// non-finite observation or reward is an error, and nothing of it is stored. The
    /// counters do not change (these are search steps, counted by the caller).
    pub fn rollout_stored(&mut self, env: &mut dyn Env, params: &[f32], seed: u64, store: bool) -> Result<(f64, u64)> {
        self.check_env(env)?;
        // The episode's transitions are stored only once it has ended without an error.
        let ep = crate::rollout::episode(&self.td3, env, params, seed, store, &mut self.tape)?;
        self.store_transitions(&ep.transitions);
        Ok((ep.ret, ep.steps))
    }

    /// Push finished search episodes' transitions into the replay buffer, in order.
    pub(crate) fn store_transitions(&mut self, kept: &[crate::rollout::Transition]) {
        for (s, act, r, s2, term) in kept {
            self.buffer.push(s, act, *r, s2, *term);
        }
    }

    /// Mean and (population) std of the deterministic policy's return over `episodes`
    /// episodes with reset seeds `seed, seed + 1, ...`. Changes nothing in the agent.
    pub fn evaluate(&mut self, env: &mut dyn Env, episodes: u32, seed: u64) -> Result<(f64, f64)> {
        if episodes == 0 {
            return Err(Error::invalid("episodes must be >= 1"));
        }
        let actor = self.td3.actor.clone();
        let mut rets = Vec::with_capacity(episodes as usize);
        for e in 0..episodes {
            rets.push(self.rollout(env, &actor, seed.wrapping_add(e as u64))?.0);
        }
        Ok(mean_std(&rets))
    }
}

/// Mean and population standard deviation.
pub fn mean_std(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / n;
    (m, var.sqrt())
}
