//! TD3 (Fujimoto, van Hoof, Meger 2018), following the reference implementation
//! (`sfujim/TD3`, `TD3.py`, main branch):
//!
//! * actor `obs -> 256 -> 256 -> act`, ReLU, tanh scaled to the action bounds;
//! * twin critics `concat(obs, act) -> 256 -> 256 -> 1`, kept in ONE flat vector
//!   `[Q1 | Q2]` (Fujimoto's `Critic` module holds both), with one Adam;
//! * critic target `y = r + not_done * gamma * min(Q1', Q2')(s', clip(pi'(s') + eps))`,
//!   `eps = clip(N(0, policy_noise), -noise_clip, noise_clip)` in units of the action scale;
//! * loss `mse(Q1, y) + mse(Q2, y)`; every `policy_delay` critic updates an actor update
//!   (maximise `Q1(s, pi(s))`) and a Polyak update of both targets.
//!
//! `not_done` is `1 - terminated`: truncation bootstraps, termination does not.

use crate::adam::{Adam, Spare};
use crate::config::Config;
use crate::error::{Error, Result};
use crate::join::{both, Join, Pair, WorkerSlot};
use crate::nn::{Mlp, OutAct, Tape};
use crate::replay_buffer::Batch;
use crate::rng::Rng;

#[derive(Clone, Debug)]
pub struct Td3 {
    pub obs_dim: usize,
    pub act_dim: usize,
    /// Action bounds and their midpoint / half range (the "action scale").
    pub act_low: Vec<f32>,
    pub act_high: Vec<f32>,
    pub act_mid: Vec<f32>,
    pub act_half: Vec<f32>,
    pub gamma: f32,
    pub tau: f32,
    pub policy_noise: f64,
    pub noise_clip: f64,
    pub policy_delay: u64,
    /// Threads of the update (`threads`): 2 runs the twin critics side by side and splits the
    /// actor's products (batch rows, weight gradient beside delta) between the threads; the
    /// search round borrows the same worker for the subspace basis ([`Td3::join`]).
    pub threads: u32,

    pub actor_net: Mlp,
    /// Shape of one critic; `critic` holds two of them back to back.
    pub critic_net: Mlp,
    /// The actor's flat parameter vector: the paper's theta (dimension D).
    pub actor: Vec<f32>,
    pub actor_target: Vec<f32>,
    pub critic: Vec<f32>,
    pub critic_target: Vec<f32>,
    pub actor_opt: Adam,
    pub critic_opt: Adam,
    /// Critic updates done so far (Fujimoto's `total_it`).
    pub total_it: u64,
    /// Gradient of the actor loss at the last actor update (same layout as `actor`).
    pub actor_grad: Vec<f32>,
    critic_grad: Vec<f32>,
    /// What the last update replaced, so that [`Td3::undo_update`] restores it exactly.
    prev: Prev,
    ws: Workspace,
    /// The second thread of `threads = 2`, started at the first update.
    worker: WorkerSlot,
}

/// The values the last update swapped out (the update wrote its results into these vectors
/// and swapped them in: no copy), and the counters before it.
#[derive(Clone, Debug, Default)]
struct Prev {
    critic: Spare,
    actor: Spare,
    actor_target: Vec<f32>,
    critic_target: Vec<f32>,
    actor_grad: Vec<f32>,
    total_it: u64,
    /// What the last update changed: nothing (none yet, or undone), the critics, or all.
    done: Done,
}

#[derive(Clone, Copy, Debug, Default, PartialEq)]
enum Done {
    #[default]
    Nothing,
    Critics,
    All,
}

/// Largest |gradient| an update applies. It makes the update's result provably finite:
/// with |g| <= G_MAX, (1 - b2) g^2 <= 1e33 and the second moment v' = b2 v + (1 - b2) g^2
/// stays finite, the first moment is a convex combination of finite values, and an Adam
/// step moves a weight by at most lr (1 - b1) / sqrt(1 - b2) ~ 3.2 lr (lr <= 1), so finite
/// weights stay finite, and so do the Polyak targets (convex combinations of them). An
/// update whose loss or gradients fail this is not applied: a NaN action or an inf moment
/// can then only come from a state that was never finite, which no loader accepts.
const G_MAX: f32 = 1e18;

/// The index of the first value that is NaN or beyond `limit` in magnitude. The scan is a
/// branch-free fold (it vectorizes): it costs a small fraction of the products that made
/// the values.
fn first_bad(v: &[f32], limit: f32) -> Option<usize> {
    // `within` is false for NaN as for a value beyond the limit.
    let within = |x: &f32| x.abs() <= limit;
    let bad = v.iter().fold(false, |acc, x| acc | !within(x));
    if bad {
        v.iter().position(|x| !within(x))
    } else {
        None
    }
}

/// Why an update is refused: what would not be finite, and the batch's most extreme
/// inputs (the transitions that caused it are among them).
fn refused(what: String, b: &Batch) -> Error {
    let max_abs = |v: &[f32]| v.iter().fold(0f32, |m, x| if x.abs() > m || x.is_nan() { x.abs() } else { m });
    Error::non_finite(format!(
        "the TD3 update would make {what}; it was not applied. The sampled batch's largest inputs: \
         |reward| {:e}, |obs| {:e}, |next obs| {:e} (an input that large overflows the networks' 32-bit arithmetic)",
        max_abs(&b.reward),
        max_abs(&b.obs),
        max_abs(&b.next_obs)
    ))
}

#[derive(Clone, Debug, Default)]
struct Workspace {
    tape_a: Tape,
    tape_q1: Tape,
    tape_q2: Tape,
    x: Vec<f32>,
    a: Vec<f32>,
    y: Vec<f32>,
    dq: Vec<f32>,
    /// Q2's loss gradient (Q1's is `dq`): its own buffer, so that the critics can run apart.
    dq2: Vec<f32>,
    dx: Vec<f32>,
    da: Vec<f32>,
}

/// Write `[obs | act]` rows into `x`.
fn concat_rows(x: &mut Vec<f32>, obs: &[f32], act: &[f32], n: usize, od: usize, ad: usize) {
    x.clear();
    for i in 0..n {
        x.extend_from_slice(&obs[i * od..(i + 1) * od]);
        x.extend_from_slice(&act[i * ad..(i + 1) * ad]);
    }
}

impl Td3 {
    pub fn new(cfg: &Config, obs_dim: usize, act_dim: usize, low: &[f64], high: &[f64], rng: &mut Rng) -> Td3 {
        let hidden: Vec<usize> = cfg.hidden_sizes.iter().map(|&h| h as usize).collect();
        let mut a_sizes = vec![obs_dim];
        a_sizes.extend(&hidden);
        a_sizes.push(act_dim);
        let mut c_sizes = vec![obs_dim + act_dim];
        c_sizes.extend(&hidden);
        c_sizes.push(1);
        let actor_net = Mlp::new(&a_sizes, OutAct::Tanh);
        let critic_net = Mlp::new(&c_sizes, OutAct::Identity);
        let mut actor = vec![0.0; actor_net.n_params];
        actor_net.init(&mut actor, rng);
        let nc = critic_net.n_params;
        let mut critic = vec![0.0; 2 * nc];
        critic_net.init(&mut critic[..nc], rng);
        critic_net.init(&mut critic[nc..], rng);
        let act_low: Vec<f32> = low.iter().map(|&v| v as f32).collect();
        let act_high: Vec<f32> = high.iter().map(|&v| v as f32).collect();
        let act_mid = low.iter().zip(high).map(|(l, h)| (0.5 * (l + h)) as f32).collect();
        let act_half = low.iter().zip(high).map(|(l, h)| (0.5 * (h - l)) as f32).collect();
        Td3 {
            obs_dim,
            act_dim,
            act_low,
            act_high,
            act_mid,
            act_half,
            gamma: cfg.gamma as f32,
            tau: cfg.tau as f32,
            policy_noise: cfg.policy_noise,
            noise_clip: cfg.noise_clip,
            policy_delay: cfg.policy_delay as u64,
            threads: cfg.threads,
            actor_target: actor.clone(),
            critic_target: critic.clone(),
            actor_opt: Adam::new(actor.len(), cfg.lr_actor),
            critic_opt: Adam::new(critic.len(), cfg.lr_critic),
            actor_grad: vec![0.0; actor.len()],
            critic_grad: vec![0.0; critic.len()],
            prev: Prev::default(),
            actor,
            critic,
            actor_net,
            critic_net,
            total_it: 0,
            ws: Workspace::default(),
            worker: WorkerSlot::default(),
        }
    }

    /// Dimension D of the actor's parameter vector theta.
    pub fn actor_dim(&self) -> usize {
        self.actor.len()
    }

    /// Map tanh outputs in [-1, 1] to the action bounds, in place.
    fn scale_actions(&self, a: &mut [f32]) {
        for row in a.chunks_exact_mut(self.act_dim) {
            for ((v, m), h) in row.iter_mut().zip(&self.act_mid).zip(&self.act_half) {
                *v = m + h * *v;
            }
        }
    }

    /// Deterministic action of the actor with parameters `params` (the current actor or a
    /// search candidate) for a single observation.
    pub fn act_with(&self, params: &[f32], obs: &[f32], tape: &mut Tape, out: &mut [f32]) {
        self.actor_net.forward(params, obs, 1, tape);
        out.copy_from_slice(tape.acts.last().unwrap());
        self.scale_actions(out);
    }

    /// This agent's two-way [`Join`] for other work between updates (the search round's
    /// subspace basis): its worker with `threads = 2` once the first update started it, else
    /// the calling thread alone.
    pub(crate) fn join(&self) -> Pair<'_> {
        Pair(self.worker.get(self.threads))
    }

    /// One critic update alone (the streaming search's `stream_critic_updates`: the actor
    /// stays fixed while candidates are evaluated). Not counted in `total_it`, so the actor's
    /// delayed-update phase is unchanged.
    /// Refused (nothing changed but `rng`'s draws) as `train_step`.
    pub fn critic_step(&mut self, b: &Batch, rng: &mut Rng) -> Result<()> {
        let mut ws = std::mem::take(&mut self.ws);
        self.prev.done = Done::Nothing;
        let r = self.update_critics(b, rng, &mut ws);
        self.ws = ws;
        if r.is_ok() {
            self.prev.total_it = self.total_it;
            self.prev.done = Done::Critics;
        }
        r
    }

    /// Undo the last `train_step` or `critic_step` (the state is then bit for bit the one
    /// before it; the caller restores the RNG it drew from). Only the last one, once.
    pub fn undo_update(&mut self) {
        let done = std::mem::take(&mut self.prev.done);
        if done == Done::Nothing {
            return;
        }
        self.critic_opt.undo_swap(&mut self.critic, &mut self.prev.critic);
        if done == Done::All {
            self.actor_opt.undo_swap(&mut self.actor, &mut self.prev.actor);
            std::mem::swap(&mut self.actor_target, &mut self.prev.actor_target);
            std::mem::swap(&mut self.critic_target, &mut self.prev.critic_target);
            std::mem::swap(&mut self.actor_grad, &mut self.prev.actor_grad);
        }
        self.total_it = self.prev.total_it;
    }

    /// The critics' TD3 step: the clipped double-Q target and one Adam step on both critics
    /// (undoable: `prev.critic` keeps what it replaced). Refused before the step when the loss
    /// or a gradient would not be finite (see G_MAX).
    fn update_critics(&mut self, b: &Batch, rng: &mut Rng, ws: &mut Workspace) -> Result<()> {
        let n = b.n;
        let (od, ad) = (self.obs_dim, self.act_dim);
        let nc = self.critic_net.n_params;

        self.worker.start(self.threads);
        let worker = self.worker.get(self.threads);
        let pair = Pair(worker);

        // ---- critic target (no gradients) ----
        self.actor_net.forward_join(&self.actor_target, &b.next_obs, n, &mut ws.tape_a, &pair);
        ws.a.clear();
        ws.a.extend_from_slice(ws.tape_a.acts.last().unwrap());
        self.scale_actions(&mut ws.a);
        for row in ws.a.chunks_exact_mut(ad) {
            for (((x, &half), &lo), &hi) in row.iter_mut().zip(&self.act_half).zip(&self.act_low).zip(&self.act_high) {
                let h = half as f64;
                let eps = (rng.normal() * self.policy_noise * h).clamp(-self.noise_clip * h, self.noise_clip * h);
                *x = (*x + eps as f32).clamp(lo, hi);
            }
        }
        concat_rows(&mut ws.x, &b.next_obs, &ws.a, n, od, ad);
        let net = &self.critic_net;
        let (t1, t2) = self.critic_target.split_at(nc);
        let x = &ws.x;
        both(
            worker,
            || net.forward(t1, x, n, &mut ws.tape_q1),
            || net.forward(t2, x, n, &mut ws.tape_q2),
        );
        ws.y.clear();
        {
            let q1 = ws.tape_q1.acts.last().unwrap();
            let q2 = ws.tape_q2.acts.last().unwrap();
            for i in 0..n {
                let tq = q1[i].min(q2[i]);
                ws.y.push(b.reward[i] + b.not_done[i] * self.gamma * tq);
            }
        }

        // ---- critic update: mse(Q1, y) + mse(Q2, y) ----
        concat_rows(&mut ws.x, &b.obs, &b.act, n, od, ad);
        let scale = 2.0 / n as f32;
        // Each critic: forward, d(mse)/dq, backward into its half of the gradient.
        let step = |params: &[f32], tape: &mut Tape, dq: &mut Vec<f32>, g: &mut [f32], x: &[f32], y: &[f32]| {
            self.critic_net.forward(params, x, n, tape);
            dq.clear();
            let q = tape.acts.last().unwrap();
            dq.extend(q.iter().zip(y).map(|(q, y)| scale * (q - y)));
            self.critic_net.backward(params, tape, dq, Some(g), None);
        };
        let (p1, p2) = self.critic.split_at(nc);
        let (g1, g2) = self.critic_grad.split_at_mut(nc);
        let (x, y) = (&ws.x, &ws.y);
        both(
            worker,
            || step(p1, &mut ws.tape_q1, &mut ws.dq, g1, x, y),
            || step(p2, &mut ws.tape_q2, &mut ws.dq2, g2, x, y),
        );
        // The loss mse(Q1, y) + mse(Q2, y), in f64 from the residuals (dq = scale (q - y)): it
        // must be finite as the f32 the reference computes it in, and so must every gradient.
        let loss: f64 = ws.dq.iter().chain(&ws.dq2).map(|d| (*d as f64 / scale as f64).powi(2)).sum::<f64>() / n as f64;
        if loss.is_nan() || loss > f32::MAX as f64 {
            return Err(refused(format!("the critic loss {loss:e} non-finite"), b));
        }
        if let Some(i) = first_bad(&self.critic_grad, G_MAX) {
            return Err(refused(format!("the critic gradient [{i}] = {:e} non-finite or too large", self.critic_grad[i]), b));
        }
        self.critic_opt.step_swap(&mut self.critic, &self.critic_grad, &mut self.prev.critic, &pair);
        Ok(())
    }

    /// One TD3 training iteration on a sampled batch. Returns true when the actor (and the
    /// targets) were updated; the actor's gradient is then in `self.actor_grad`.
    ///
    /// An update whose loss or gradients would not be finite (or beyond G_MAX) is refused
    /// (NonFinite, naming what and the batch's largest inputs) and changes nothing but `rng`'s
    /// draws (the caller restores them); [`Td3::undo_update`] undoes an applied one.
    pub fn train_step(&mut self, b: &Batch, rng: &mut Rng) -> Result<bool> {
        let mut ws = std::mem::take(&mut self.ws);
        self.prev.done = Done::Nothing;
        let r = self.train_step_ws(b, rng, &mut ws);
        self.ws = ws;
        r
    }

    fn train_step_ws(&mut self, b: &Batch, rng: &mut Rng, ws: &mut Workspace) -> Result<bool> {
        let it = self.total_it + 1;
        self.update_critics(b, rng, ws)?;
        self.prev.total_it = self.total_it;
        self.prev.done = Done::Critics;
        let (n, od, ad, nc) = (b.n, self.obs_dim, self.act_dim, self.critic_net.n_params);
        let actor_updated = it.is_multiple_of(self.policy_delay);
        if actor_updated {
            // ---- actor update: maximise Q1(s, pi(s)) ----
            // With `threads = 2` every product here is split between the threads (rows of the
            // batch, or a layer's weight gradient beside its delta): same bits as one thread.
            let pair = Pair(self.worker.get(self.threads));
            self.actor_net.forward_join(&self.actor, &b.obs, n, &mut ws.tape_a, &pair);
            ws.a.clear();
            ws.a.extend_from_slice(ws.tape_a.acts.last().unwrap());
            self.scale_actions(&mut ws.a);
            concat_rows(&mut ws.x, &b.obs, &ws.a, n, od, ad);
            self.critic_net.forward_join(&self.critic[..nc], &ws.x, n, &mut ws.tape_q1, &pair);
            ws.dq.clear();
            ws.dq.resize(n, -1.0 / n as f32);
            ws.dx.resize(n * (od + ad), 0.0);
            self.critic_net.backward_join(&self.critic[..nc], &mut ws.tape_q1, &ws.dq, None, Some(&mut ws.dx), &pair);
            ws.da.clear();
            for i in 0..n {
                let row = &ws.dx[i * (od + ad) + od..(i + 1) * (od + ad)];
                ws.da.extend(row.iter().zip(&self.act_half).map(|(d, h)| d * h));
            }
            // Into the spare gradient: the actor's last gradient is state (the search's snapshot).
            let g = &mut self.prev.actor_grad;
            g.resize(self.actor.len(), 0.0);
            self.actor_net.backward_join(&self.actor, &mut ws.tape_a, &ws.da, Some(g), None, &pair);
            if let Some(i) = first_bad(g, G_MAX) {
                let v = g[i];
                self.undo_update(); // the critics' step of this iteration
                return Err(refused(format!("the actor gradient [{i}] = {v:e} non-finite or too large"), b));
            }
            std::mem::swap(&mut self.actor_grad, &mut self.prev.actor_grad);
            self.actor_opt.step_swap(&mut self.actor, &self.actor_grad, &mut self.prev.actor, &pair);

            // Both targets, cut into two halves of equal work (the critics are the larger),
            // written into the spares and swapped in (undoable, no copy).
            let tau = self.tau;
            let h = ((self.critic.len() + self.actor.len()) / 2).min(self.critic.len());
            let (pct, pat) = (&mut self.prev.critic_target, &mut self.prev.actor_target);
            pct.resize(self.critic_target.len(), 0.0);
            pat.resize(self.actor_target.len(), 0.0);
            let (nt0, nt1) = pct.split_at_mut(h);
            let (ct0, ct1) = self.critic_target.split_at(h);
            let (c0, c1) = self.critic.split_at(h);
            let (nat, at, a) = (pat, &self.actor_target, &self.actor);
            pair.join(
                || soft_update_to(nt0, ct0, c0, tau),
                || {
                    soft_update_to(nt1, ct1, c1, tau);
                    soft_update_to(nat, at, a, tau);
                },
            );
            std::mem::swap(&mut self.critic_target, &mut self.prev.critic_target);
            std::mem::swap(&mut self.actor_target, &mut self.prev.actor_target);
            self.prev.done = Done::All;
        }
        self.total_it = it;
        Ok(actor_updated)
    }
}

/// `out = tau * p + (1 - tau) * target`, as PyTorch's `copy_(tau*p + (1-tau)*t)`, into a
/// separate vector (the update keeps the old target for its undo).
fn soft_update_to(out: &mut [f32], target: &[f32], params: &[f32], tau: f32) {
    for ((o, t), p) in out.iter_mut().zip(target).zip(params) {
        *o = tau * p + (1.0 - tau) * *t;
    }
}


#[cfg(test)]
mod tests {
    use super::*;
    use crate::replay_buffer::ReplayBuffer;

    fn small_cfg() -> Config {
        let mut c = Config::default();
        c.set("hidden_sizes", "8,8").unwrap();
        c
    }

    #[test]
    fn critic_target_is_bellman_with_min_and_no_bootstrap_on_termination() {
        let cfg = small_cfg();
        let mut rng = Rng::new(0);
        let mut td3 = Td3::new(&cfg, 2, 1, &[-2.0], &[2.0], &mut rng);
        td3.policy_noise = 0.0;
        let mut buf = ReplayBuffer::new(10, 2, 1);
        buf.push(&[0.1, 0.2], &[0.5], 1.0, &[0.3, 0.4], true);
        buf.push(&[0.1, 0.2], &[0.5], 1.0, &[0.3, 0.4], false);
        let mut batch = Batch::default();
        buf.sample(2, &mut rng, &mut batch);
        // Compute the target independently.
        let nc = td3.critic_net.n_params;
        let mut tape = Tape::default();
        let mut a = [0.0f32];
        td3.act_with(&td3.actor_target.clone(), &[0.3, 0.4], &mut tape, &mut a);
        let x = [0.3, 0.4, a[0]];
        td3.critic_net.forward(&td3.critic_target[..nc], &x, 1, &mut tape);
        let q1 = tape.acts.last().unwrap()[0];
        td3.critic_net.forward(&td3.critic_target[nc..], &x, 1, &mut tape);
        let q2 = tape.acts.last().unwrap()[0];
        let before = td3.critic.clone();
        td3.train_step(&batch, &mut rng).unwrap();
        for i in 0..2 {
            let expect = if batch.not_done[i] == 0.0 { 1.0 } else { 1.0 + 0.99 * q1.min(q2) };
            assert!((td3.ws.y[i] - expect).abs() < 1e-6, "{} vs {expect}", td3.ws.y[i]);
        }
        assert_ne!(before, td3.critic);
    }

    #[test]
    fn actor_updates_every_policy_delay_and_targets_follow() {
        let cfg = small_cfg();
        let mut rng = Rng::new(1);
        let mut td3 = Td3::new(&cfg, 3, 2, &[-1.0, 0.0], &[1.0, 4.0], &mut rng);
        let mut buf = ReplayBuffer::new(100, 3, 2);
        for i in 0..50 {
            let f = i as f32 * 0.1;
            buf.push(&[f, -f, 0.5], &[0.1, 2.0], f, &[f + 0.1, -f, 0.4], i % 7 == 0);
        }
        let mut batch = Batch::default();
        let a0 = td3.actor.clone();
        let t0 = td3.actor_target.clone();
        buf.sample(16, &mut rng, &mut batch);
        assert!(!td3.train_step(&batch, &mut rng).unwrap());
        assert_eq!(td3.actor, a0);
        assert_eq!(td3.actor_target, t0);
        assert!(td3.train_step(&batch, &mut rng).unwrap());
        assert_ne!(td3.actor, a0);
        for ((t, old), p) in td3.actor_target.iter().zip(&t0).zip(&td3.actor) {
            let e = 0.005 * p + 0.995 * old;
            assert!((t - e).abs() < 1e-7);
        }
        assert!(td3.actor_grad.iter().any(|&g| g != 0.0));
    }

    /// `threads = 2` (critics side by side, actor products split) gives the same networks, to the bit, as one
    /// thread, over enough steps for several actor and target updates.
    #[test]
    fn two_threads_are_bit_identical_to_one() {
        let run = |threads: &str| {
            let mut cfg = small_cfg();
            cfg.set("threads", threads).unwrap();
            let mut rng = Rng::new(5);
            let mut td3 = Td3::new(&cfg, 3, 2, &[-1.0, 0.0], &[1.0, 4.0], &mut rng);
            let mut buf = ReplayBuffer::new(200, 3, 2);
            for i in 0..200 {
                let f = (i as f32 * 0.37).sin();
                buf.push(&[f, -f, 0.5 * f], &[0.3 * f, 2.0 + f], f, &[f + 0.1, -f, 0.4], i % 11 == 0);
            }
            let mut batch = Batch::default();
            for _ in 0..40 {
                buf.sample(32, &mut rng, &mut batch);
                td3.train_step(&batch, &mut rng).unwrap();
            }
            td3
        };
        let (one, mut two) = (run("1"), run("2"));
        // A clone starts its own worker and goes on as the original does.
        let mut clone = two.clone();
        let mut rng = Rng::new(9);
        let mut buf = ReplayBuffer::new(50, 3, 2);
        for i in 0..50 {
            buf.push(&[i as f32 * 0.01, 0.2, -0.1], &[0.1, 2.5], 0.5, &[0.0, 0.1, 0.2], false);
        }
        let mut batch = Batch::default();
        buf.sample(32, &mut rng, &mut batch);
        let mut r1 = Rng::new(1);
        let mut r2 = Rng::new(1);
        two.train_step(&batch, &mut r1).unwrap();
        clone.train_step(&batch, &mut r2).unwrap();
        assert_eq!(two.critic, clone.critic);
        let two = run("2");
        assert_eq!(one.threads, 1);
        assert_eq!(two.threads, 2);
        assert_eq!(one.critic, two.critic);
        assert_eq!(one.critic_target, two.critic_target);
        assert_eq!(one.actor, two.actor);
        assert_eq!(one.actor_grad, two.actor_grad);
    }

    /// The same at the paper's sizes (256 x 256, batch 256, HalfCheetah's dimensions), where
    /// every product of the actor update is split between the threads.
    #[test]
    fn two_threads_are_bit_identical_to_one_at_full_size() {
        let run = |threads: &str| {
            let mut cfg = Config::default();
            cfg.set("threads", threads).unwrap();
            let mut rng = Rng::new(11);
            let (od, ad) = (17, 6);
            let mut td3 = Td3::new(&cfg, od, ad, &[-1.0; 6], &[1.0; 6], &mut rng);
            let mut buf = ReplayBuffer::new(1000, od, ad);
            for i in 0..1000 {
                let o: Vec<f32> = (0..od).map(|j| ((i * 7 + j) as f32 * 0.13).sin()).collect();
                let a: Vec<f32> = (0..ad).map(|j| ((i + 3 * j) as f32 * 0.29).cos()).collect();
                let o2: Vec<f32> = o.iter().map(|v| 0.9 * v + 0.05).collect();
                buf.push(&o, &a, o[0] - a[1], &o2, i % 97 == 0);
            }
            let mut batch = Batch::default();
            for _ in 0..6 {
                buf.sample(256, &mut rng, &mut batch);
                td3.train_step(&batch, &mut rng).unwrap();
            }
            td3
        };
        let (one, two) = (run("1"), run("2"));
        assert_eq!(one.total_it, 6);
        assert_eq!(one.critic, two.critic);
        assert_eq!(one.actor, two.actor);
        assert_eq!(one.actor_grad, two.actor_grad);
        assert_eq!(one.actor_target, two.actor_target);
    }

    #[test]
    fn actions_respect_bounds() {
        let cfg = small_cfg();
        let mut rng = Rng::new(2);
        let mut td3 = Td3::new(&cfg, 1, 2, &[-1.0, 2.0], &[1.0, 6.0], &mut rng);
        for p in td3.actor.iter_mut() {
            *p *= 50.0;
        }
        let mut tape = Tape::default();
        let mut a = [0.0f32; 2];
        for x in [-100.0f32, 0.0, 100.0] {
            td3.act_with(&td3.actor.clone(), &[x], &mut tape, &mut a);
            assert!((-1.0..=1.0).contains(&a[0]) && (2.0..=6.0).contains(&a[1]), "{a:?}");
        }
    }

    /// The actor gradient equals a finite-difference of the actor loss in f64.
    #[test]
    fn actor_gradient_matches_finite_differences() {
        let cfg = small_cfg();
        let mut rng = Rng::new(3);
        let mut td3 = Td3::new(&cfg, 2, 1, &[-1.0], &[3.0], &mut rng);
        td3.actor_opt.lr = 0.0; // keep the actor fixed
        td3.critic_opt.lr = 0.0;
        let mut buf = ReplayBuffer::new(10, 2, 1);
        buf.push(&[0.3, -0.7], &[0.0], 0.0, &[0.0, 0.0], false);
        buf.push(&[-0.2, 0.5], &[0.0], 0.0, &[0.0, 0.0], false);
        let mut batch = Batch::default();
        buf.sample(4, &mut rng, &mut batch);
        td3.train_step(&batch, &mut rng).unwrap();
        td3.train_step(&batch, &mut rng).unwrap();
        let g = td3.actor_grad.clone();
        let nc = td3.critic_net.n_params;
        let loss = |actor: &[f32]| -> f64 {
            let mut tape = Tape::default();
            let mut s = 0.0;
            for i in 0..batch.n {
                let mut a = [0.0f32];
                td3.act_with(actor, &batch.obs[i * 2..i * 2 + 2], &mut tape, &mut a);
                let x = [batch.obs[i * 2], batch.obs[i * 2 + 1], a[0]];
                td3.critic_net.forward(&td3.critic[..nc], &x, 1, &mut tape);
                s -= tape.acts.last().unwrap()[0] as f64;
            }
            s / batch.n as f64
        };
        let h = 1e-2f32;
        let mut checked = 0;
        for i in (0..td3.actor.len()).step_by(5) {
            let mut p = td3.actor.clone();
            p[i] += h;
            let lp = loss(&p);
            p[i] -= 2.0 * h;
            let lm = loss(&p);
            let fd = (lp - lm) / (2.0 * h as f64);
            assert!((fd - g[i] as f64).abs() < 2e-3 * (1.0 + fd.abs()), "param {i}: {fd} vs {}", g[i]);
            checked += 1;
        }
        assert!(checked > 5);
    }
}
