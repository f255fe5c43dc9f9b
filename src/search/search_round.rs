//! One search round: Algorithm 2 of the paper, generic over the rollout so that it needs no
//! agent and no environment.
//!
//! ```text
//! context  <- GaussianSample-based initial points (point 0 is z = 0)     [n_init rollouts]
//! for n = 1..n_guided:
//!     fit the surrogate on the context
//!     z_c   <- argmax_{(z, y) in context} y            (first on ties)
//!     Z_e   <- GaussianSample(z_c, N)
//!     z*    <- argmax_{z in Z_e} predicted mean        (first on ties)
//!     y*    <- J(theta_base + A z*)                                         [1 rollout]
//!     context <- context U {(z*, y*)}
//! z_best <- argmax over the whole context; theta* = theta_base + A z_best
//! ```
//!
//! Variants, all with the same rollout budget K + T (32 with the paper's K = T = 16):
//!
//! | variant  | initial context (z = 0 included)  | guided rollouts |
//! |----------|-----------------------------------|-----------------|
//! | tfms3    | K                                 | T               |
//! | oneshot  | K + T - 1                         | 1               |
//! | random   | K + T (no surrogate)              | 0               |
//! | td3      | no search: returns theta_base, 0 rollouts            |
//!
//! `oneshot` is the paper's one-shot ablation (screen once with the surrogate, roll out its
//! single best prediction). To keep the budget identical to tfms3 its initial context has
//! K + T - 1 points (not K), then one guided rollout. (If K + T = 1 it is just z = 0.)
//! `random` is random search: K + T points from the initial-context sampler (z = 0 and
//! GaussianSample(0, K + T - 1)), best kept.
//!
//! Returns: a rollout's non-finite return is an error (`ErrorKind::NonFinite`), never a
//! candidate; a rollout that fails aborts the round with its error unchanged (the caller's
//! parameters are untouched: the round only returns theta*, it never writes the actor).
//!
//! Common random numbers: `rollout` receives only the parameters. Evaluating every
//! candidate of a round on the same reset seed(s) (`common_seed`), averaging over
//! `episodes_per_candidate` episodes, and the held-out re-evaluation (`holdout_episodes`)
//! are the caller's: it builds the closure for the round with the seeds it wants, and fills
//! the `holdout_*` / `accepted` fields of the outcome afterwards.

use crate::config::{json_string, Choice, Config, Variant};
use crate::error::{Error, Result};
use crate::rng::Rng;
use crate::search::sampler::{initial_context, GaussianSampler};
use crate::search::subspace::Subspace;
use crate::surrogate::Surrogate;
use std::fmt::Write as _;
use std::time::Instant;

/// The search hyperparameters of one round.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SearchParams {
    /// Which algorithm the round runs (`tfms3`, `oneshot`, `random`; `td3` runs none).
    pub variant: Variant,
    /// K: initial context size, z = 0 included.
    pub context_size: usize,
    /// T: surrogate-guided iterations.
    pub inner_iters: usize,
    /// N: candidates screened per iteration.
    pub candidates: usize,
    /// r_local.
    pub trust_radius: f64,
    /// sigma.
    pub sample_sigma: f64,
}

impl Default for SearchParams {
    fn default() -> Self {
        SearchParams::from_config(&Config::default())
    }
}

impl SearchParams {
    /// The search keys of a config (`variant`, `context_size`, `inner_iters`, `candidates`,
    /// `trust_radius`, `sample_sigma`).
    pub fn from_config(c: &Config) -> Self {
        SearchParams {
            variant: c.variant,
            context_size: c.context_size as usize,
            inner_iters: c.inner_iters as usize,
            candidates: c.candidates as usize,
            trust_radius: c.trust_radius,
            sample_sigma: c.sample_sigma,
        }
    }

    /// Check the values (the same rules as the config's).
    pub fn validate(&self) -> Result<()> {
        if self.context_size == 0 {
            return Err(Error::invalid("context_size must be >= 1 (it includes the center z = 0)"));
        }
        if self.candidates == 0 {
            return Err(Error::invalid("candidates must be >= 1"));
        }
        if self.context_size.checked_add(self.inner_iters).is_none() {
            return Err(Error::invalid("context_size + inner_iters overflows"));
        }
        GaussianSampler::new(self.sample_sigma, self.trust_radius)?;
        Ok(())
    }

    /// Rollouts per round: K + T for every searching variant, 0 for td3.
    pub fn budget(&self) -> usize {
        if self.variant == Variant::Td3 {
            0
        } else {
            self.context_size + self.inner_iters
        }
    }

    /// (initial context rollouts, surrogate-guided rollouts) of the variant.
    pub fn split(&self) -> (usize, usize) {
        let b = self.context_size + self.inner_iters;
        match self.variant {
            Variant::Tfms3 => (self.context_size, self.inner_iters),
            Variant::Oneshot => {
                if b <= 1 {
                    (b, 0)
                } else {
                    (b - 1, 1)
                }
            }
            Variant::Random => (b, 0),
            Variant::Td3 => (0, 0),
        }
    }

    /// Whether the variant needs a surrogate.
    pub fn needs_surrogate(&self) -> bool {
        self.split().1 > 0
    }
}

/// One surrogate-guided iteration.
#[derive(Clone, Debug, PartialEq)]
pub struct IterationRecord {
    /// Center z_c (best context point when the candidates were drawn).
    pub center: Vec<f64>,
    /// The chosen candidate z*.
    pub z: Vec<f64>,
    /// Its predicted return (surrogate mean).
    pub predicted: f64,
    /// Its predictive std, if the surrogate gives one.
    pub predicted_std: Option<f64>,
    /// Its actual return y*.
    pub actual: f64,
    /// y* - y0 (y0 = best return of the initial context).
    pub delta_y: f64,
}

/// The candidates one guided iteration screened, with the surrogate's predictions: kept for the
/// first guided iteration of a round (the pool diagnostic rolls them out; the offline analyses
/// refit surrogates on the same context).
#[derive(Clone, Debug, PartialEq)]
pub struct Screened {
    /// Which guided iteration (0 = the first, conditioned on the initial context).
    pub iteration: usize,
    /// Size of the context the surrogate was fitted on (its first rows of `context_z`).
    pub context_rows: usize,
    /// The N candidates, row-major (N x rank).
    pub candidates: Vec<f64>,
    /// Predicted mean per candidate.
    pub mean: Vec<f64>,
    /// Predictive spread per candidate, when the surrogate gives one.
    pub std: Option<Vec<f64>>,
}

/// Wall time of a round, in seconds.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RoundTimes {
    /// In the rollout closure (and forming theta_base + A z).
    pub rollouts_s: f64,
    /// Fitting the surrogate and predicting the candidates (and sampling them).
    pub surrogate_s: f64,
    /// Computing the basis (copied from `Subspace::seconds()`).
    pub svd_s: f64,
    /// The whole `run_round` call plus `svd_s`.
    pub total_s: f64,
}

/// Everything a round produced (for the agent and the log).
#[derive(Clone, Debug, PartialEq)]
pub struct RoundOutcome {
    /// The round's variant.
    pub variant: Variant,
    /// Surrogate name, when one was used.
    pub surrogate: Option<&'static str>,
    /// Dimension of z (the basis' r_eff).
    pub rank: usize,
    /// Requested r.
    pub requested_rank: usize,
    /// Fraction of ||G||_F^2 the basis captures.
    pub energy_fraction: f64,
    /// Rollouts performed (== `SearchParams::budget()` on success).
    pub rollouts: usize,
    /// Return of the base policy (the z = 0 rollout); None for td3.
    pub base_return: Option<f64>,
    /// Best return of the initial context, y0; None for td3.
    pub y0: Option<f64>,
    /// Best return of the whole context; None for td3.
    pub y_best: Option<f64>,
    /// Index of the best point in the context (0 = z = 0 = the base policy).
    pub best_index: Option<usize>,
    /// z_best (all zeros for td3).
    pub z_best: Vec<f64>,
    /// theta* = theta_base + A z_best.
    pub theta_star: Vec<f32>,
    /// Every evaluated z, row-major (rollouts x rank), in rollout order.
    pub context_z: Vec<f64>,
    /// Their returns, in rollout order (the first `initial` are the initial context).
    pub context_y: Vec<f64>,
    /// Size of the initial context.
    pub initial: usize,
    /// The guided iterations.
    pub iterations: Vec<IterationRecord>,
    /// Wall time split.
    pub times: RoundTimes,
    /// Held-out mean return of theta_base on fresh seeds (the agent fills it when measured).
    pub holdout_base: Option<f64>,
    /// Held-out mean return of theta* on the same fresh seeds (filled by the agent).
    pub holdout_best: Option<f64>,
    /// Whether the agent took theta* (filled by the agent, e.g. by the `accept` rule).
    pub accepted: Option<bool>,
    /// Environment steps the round spent, held-out checks included (filled by the agent).
    pub env_steps: u64,
    /// The first guided iteration's screened candidates and predictions (None without one).
    pub screened: Option<Screened>,
}

fn argmax(v: &[f64]) -> Option<usize> {
    let mut best: Option<usize> = None;
    for (i, &x) in v.iter().enumerate() {
        if best.is_none_or(|b| x > v[b]) {
            best = Some(i);
        }
    }
    best
}

/// Run one round (see the module docs). `rollout(theta)` returns J(theta). The round is a
/// [`RoundMachine`] driven to its end with the closure as J: the streaming mode drives the same
/// machine one candidate per episode of the live environment, so both modes search the same way.
pub fn run_round(
    params: &SearchParams,
    basis: &Subspace,
    theta_base: &[f32],
    surrogate: Option<&mut dyn Surrogate>,
    rng: &mut Rng,
    rollout: &mut dyn FnMut(&[f32]) -> Result<f64>,
) -> Result<RoundOutcome> {
    // In order, stopping at the first failing rollout or non-finite return (no rollout after it).
    let mut n = 0usize;
    run_round_batched(params, basis, theta_base, surrogate, rng, &mut |thetas: &[Vec<f32>]| {
        thetas
            .iter()
            .map(|t| {
                let y = rollout(t)?;
                if !y.is_finite() {
                    return Err(non_finite_return(n, y));
                }
                n += 1;
                Ok(y)
            })
            .collect()
    })
}

/// The error of rollout `n` of a round returning the non-finite `y`.
fn non_finite_return(n: usize, y: f64) -> Error {
    Error::non_finite(format!("search round: rollout {n} returned {y} (must be finite)"))
}

/// J of a batch of candidates' parameters, in order (see [`run_round_batched`]).
pub type BatchRollout<'a> = dyn FnMut(&[Vec<f32>]) -> Result<Vec<f64>> + 'a;

/// [`run_round`] with J evaluated a batch at a time: `rollouts(thetas)` returns J of each, in
/// order (or the error of the first that failed). The initial context needs no surrogate, so
/// its candidates come as one batch; each guided candidate is a batch of one (it depends on
/// the J before it). The round is the same as `run_round`'s for the same J.
pub fn run_round_batched(
    params: &SearchParams,
    basis: &Subspace,
    theta_base: &[f32],
    mut surrogate: Option<&mut dyn Surrogate>,
    rng: &mut Rng,
    rollouts: &mut BatchRollout<'_>,
) -> Result<RoundOutcome> {
    if params.needs_surrogate() && surrogate.is_none() {
        return Err(Error::invalid(format!("search round: variant {} needs a surrogate", params.variant.name())));
    }
    let mut m = RoundMachine::new(params, basis.clone(), theta_base, rng.clone())?;
    let mut evaluate = |m: &mut RoundMachine, thetas: &[Vec<f32>]| -> Result<Vec<f64>> {
        let t = Instant::now();
        let ys = rollouts(thetas);
        m.out.times.rollouts_s += t.elapsed().as_secs_f64();
        let ys = ys?;
        if ys.len() != thetas.len() {
            return Err(Error::dim(format!("search round: {} returns for {} candidates", ys.len(), thetas.len())));
        }
        Ok(ys)
    };
    loop {
        let init = m.initial_batch()?;
        if !init.is_empty() {
            for y in evaluate(&mut m, &init)? {
                m.next_candidate(None)?;
                m.report(y)?;
            }
            continue;
        }
        // A fresh reborrow each time (`as_deref_mut` would tie it to the whole loop).
        let sur: Option<&mut dyn Surrogate> = match surrogate {
            Some(ref mut s) => Some(&mut **s),
            None => None,
        };
        let theta = match m.next_candidate(sur)? {
            Some(theta) => theta.to_vec(),
            None => break,
        };
        let y = evaluate(&mut m, std::slice::from_ref(&theta))?[0];
        m.report(y)?;
    }
    let (out, r) = m.finish()?;
    *rng = r;
    Ok(out)
}

/// A guided candidate chosen and not yet evaluated.
#[derive(Clone, Debug)]
struct Pending {
    center: Vec<f64>,
    z: Vec<f64>,
    predicted: f64,
    predicted_std: Option<f64>,
}

/// One round of Algorithm 2 as a state machine: `next_candidate` gives the parameters to
/// evaluate next (screening with the surrogate when a guided candidate is due), `report`
/// takes their J, `finish` returns the outcome once every candidate of the budget has a J.
/// The machine is deterministic given its inputs and the reported returns, so a round in
/// progress is restored by replaying its returns (`crate::search::stream`).
pub struct RoundMachine {
    params: SearchParams,
    sampler: GaussianSampler,
    basis: Subspace,
    theta_base: Vec<f32>,
    rng: Rng,
    /// The initial context's z (n_init x r), drawn at creation.
    ctx: Vec<f64>,
    n_init: usize,
    n_guided: usize,
    pending: Option<Pending>,
    /// Whether the candidate handed out last is waiting for its J.
    awaiting: bool,
    theta: Vec<f32>,
    t_start: Instant,
    out: RoundOutcome,
}

impl RoundMachine {
    /// Validate, and draw the initial context from `rng` (point 0 is z = 0).
    pub fn new(params: &SearchParams, basis: Subspace, theta_base: &[f32], mut rng: Rng) -> Result<RoundMachine> {
        let t_start = Instant::now();
        params.validate()?;
        let d = basis.dim();
        let r = basis.rank();
        if theta_base.len() != d {
            return Err(Error::dim(format!("search round: theta_base has {} values, the basis has dim {d}", theta_base.len())));
        }
        if r == 0 {
            return Err(Error::state("search round: the subspace basis has no direction"));
        }
        let (n_init, n_guided) = params.split();
        let out = RoundOutcome {
            variant: params.variant,
            surrogate: None,
            rank: r,
            requested_rank: basis.requested_rank(),
            energy_fraction: basis.energy_fraction(),
            rollouts: 0,
            base_return: None,
            y0: None,
            y_best: None,
            best_index: None,
            z_best: vec![0.0; r],
            theta_star: theta_base.to_vec(),
            context_z: Vec::new(),
            context_y: Vec::new(),
            initial: n_init,
            iterations: Vec::new(),
            times: RoundTimes { svd_s: basis.seconds(), ..Default::default() },
            holdout_base: None,
            holdout_best: None,
            accepted: None,
            env_steps: 0,
            screened: None,
        };
        let sampler = GaussianSampler::new(params.sample_sigma, params.trust_radius)?;
        // Drawing candidates counts as screening time (`surrogate_s`, added below).
        let ctx = if params.variant != Variant::Td3 { initial_context(&sampler, r, n_init, &mut rng)? } else { Vec::new() };
        let mut m = RoundMachine {
            params: *params,
            sampler,
            basis,
            theta_base: theta_base.to_vec(),
            rng,
            ctx,
            n_init,
            n_guided,
            pending: None,
            awaiting: false,
            theta: vec![0.0; d],
            t_start,
            out,
        };
        m.out.times.surrogate_s += m.t_start.elapsed().as_secs_f64();
        Ok(m)
    }

    /// Candidates per round (K + T; 0 for td3).
    pub fn budget(&self) -> usize {
        self.params.budget()
    }

    /// The parameters of every initial-context candidate not yet handed out, in order (empty
    /// once the guided phase has begun, or while a candidate waits for its J). They need no
    /// surrogate, so a caller may evaluate them together and then give each J to
    /// `next_candidate` + `report` in this order.
    pub fn initial_batch(&self) -> Result<Vec<Vec<f32>>> {
        if self.awaiting || self.params.variant == Variant::Td3 {
            return Ok(Vec::new());
        }
        let r = self.basis.rank();
        (self.out.context_y.len()..self.n_init)
            .map(|i| {
                let mut theta = vec![0.0f32; self.theta_base.len()];
                self.basis.apply(&self.theta_base, &self.ctx[i * r..(i + 1) * r], &mut theta)?;
                Ok(theta)
            })
            .collect()
    }

    /// The parameters theta_base + A z of the next candidate to evaluate, or None when the
    /// round is complete. A guided candidate fits the surrogate on the context and screens N
    /// candidates first. Calling it again before `report` returns the same candidate.
    pub fn next_candidate(&mut self, surrogate: Option<&mut dyn Surrogate>) -> Result<Option<&[f32]>> {
        if self.awaiting {
            return Ok(Some(&self.theta));
        }
        let r = self.basis.rank();
        let i = self.out.context_y.len();
        if self.params.variant == Variant::Td3 || i >= self.n_init + self.n_guided {
            return Ok(None);
        }
        let z: Vec<f64> = if i < self.n_init {
            self.ctx[i * r..(i + 1) * r].to_vec()
        } else {
            let sur = match surrogate {
                Some(s) => s,
                None => {
                    return Err(Error::invalid(format!("search round: variant {} needs a surrogate", self.params.variant.name())))
                }
            };
            self.out.surrogate = Some(sur.name());
            let t = Instant::now();
            sur.fit(&self.out.context_z, &self.out.context_y, r)?;
            let c = argmax(&self.out.context_y).expect("context is not empty");
            let center = self.out.context_z[c * r..(c + 1) * r].to_vec();
            let mut cand = Vec::with_capacity(self.params.candidates * r);
            self.sampler.sample_into(&center, self.params.candidates, &mut self.rng, &mut cand)?;
            let pred = sur.predict(&cand)?;
            self.out.times.surrogate_s += t.elapsed().as_secs_f64();
            if pred.mean.len() != self.params.candidates {
                return Err(Error::dim(format!(
                    "search round: surrogate '{}' returned {} predictions for {} candidates",
                    sur.name(),
                    pred.mean.len(),
                    self.params.candidates
                )));
            }
            crate::error::check_finite(&pred.mean, "surrogate prediction")?;
            let k = argmax(&pred.mean).expect("candidates >= 1");
            let z = cand[k * r..(k + 1) * r].to_vec();
            let predicted_std = pred.std.as_ref().and_then(|s| s.get(k).copied());
            let predicted = pred.mean[k];
            if self.out.screened.is_none() {
                self.out.screened = Some(Screened {
                    iteration: self.out.iterations.len(),
                    context_rows: self.out.context_y.len(),
                    candidates: cand,
                    mean: pred.mean,
                    std: pred.std,
                });
            }
            self.pending = Some(Pending { center, z: z.clone(), predicted, predicted_std });
            z
        };
        let t = Instant::now();
        self.basis.apply(&self.theta_base, &z, &mut self.theta)?;
        self.out.times.rollouts_s += t.elapsed().as_secs_f64();
        self.out.context_z.extend_from_slice(&z);
        self.awaiting = true;
        Ok(Some(&self.theta))
    }

    /// J of the candidate `next_candidate` handed out last. A non-finite J is an error (the
    /// candidate stays pending).
    pub fn report(&mut self, y: f64) -> Result<()> {
        if !self.awaiting {
            return Err(Error::state("search round: report without a candidate waiting for its return"));
        }
        let n = self.out.context_y.len();
        if !y.is_finite() {
            return Err(non_finite_return(n, y));
        }
        self.awaiting = false;
        self.out.rollouts += 1;
        self.out.context_y.push(y);
        if n + 1 == self.n_init {
            self.out.base_return = self.out.context_y.first().copied();
            self.out.y0 = Some(self.out.context_y.iter().cloned().fold(f64::NEG_INFINITY, f64::max));
        }
        if let Some(p) = self.pending.take() {
            let y0 = self.out.y0.expect("the initial context comes first");
            self.out.iterations.push(IterationRecord {
                center: p.center,
                z: p.z,
                predicted: p.predicted,
                predicted_std: p.predicted_std,
                actual: y,
                delta_y: y - y0,
            });
        }
        Ok(())
    }

    /// The outcome (best of the whole context) and the RNG after the round.
    pub fn finish(mut self) -> Result<(RoundOutcome, Rng)> {
        if self.params.variant != Variant::Td3 {
            if self.awaiting || self.out.context_y.len() < self.n_init + self.n_guided {
                return Err(Error::state(format!(
                    "search round: finished with {} of {} candidates evaluated",
                    self.out.context_y.len(),
                    self.n_init + self.n_guided
                )));
            }
            let r = self.basis.rank();
            let b = argmax(&self.out.context_y).expect("context is not empty");
            self.out.best_index = Some(b);
            self.out.y_best = Some(self.out.context_y[b]);
            self.out.z_best = self.out.context_z[b * r..(b + 1) * r].to_vec();
            self.basis.apply(&self.theta_base, &self.out.z_best, &mut self.out.theta_star)?;
        }
        self.out.times.total_s = self.t_start.elapsed().as_secs_f64() + self.out.times.svd_s;
        Ok((self.out, self.rng))
    }
}

pub(crate) fn num(x: f64) -> String {
    if x.is_finite() {
        format!("{x:?}")
    } else {
        "null".into()
    }
}

pub(crate) fn opt(x: Option<f64>) -> String {
    x.map_or_else(|| "null".into(), num)
}

pub(crate) fn arr(v: &[f64]) -> String {
    let mut s = String::from("[");
    for (i, x) in v.iter().enumerate() {
        if i > 0 {
            s.push(',');
        }
        s.push_str(&num(*x));
    }
    s.push(']');
    s
}

impl RoundOutcome {
    /// ||z_best||_2.
    pub fn z_best_norm(&self) -> f64 {
        self.z_best.iter().map(|v| v * v).sum::<f64>().sqrt()
    }

    /// One JSON object on one line (no trailing newline) for the round log:
    /// `env_step`, `variant`, `surrogate`, `rank`, `requested_rank`, `energy_fraction`,
    /// `rollouts`, `base_return` (pre-search, z = 0), `y0`, `y_best`, `best_index`,
    /// `z_best_norm`, `z_best`, `initial_returns` (the initial context's returns),
    /// `iterations` (per guided rollout: `z`, `predicted`, `predicted_std`, `actual`,
    /// `delta_y`, and the `center` its candidates were drawn around), `time_s` {`rollouts`,
    /// `surrogate`, `svd`, `total`}, `holdout_base`, `holdout_best`, `accepted`, `context_z`
    /// (every evaluated z, row-major, rollout order: with `initial_returns` and the iterations'
    /// `actual` this is the whole context). Unknown / not measured values are `null`.
    pub fn to_json_line(&self, env_step: u64) -> String {
        let mut s = String::with_capacity(1024 + 400 * self.iterations.len());
        let _ = write!(
            s,
            "{{\"env_step\":{env_step},\"variant\":{},\"surrogate\":{},\"rank\":{},\"requested_rank\":{},\
             \"energy_fraction\":{},\"rollouts\":{},\"base_return\":{},\"y0\":{},\"y_best\":{},\"best_index\":{},\
             \"z_best_norm\":{},\"z_best\":{},\"initial_returns\":{},\"iterations\":[",
            json_string(self.variant.name()),
            self.surrogate.map_or_else(|| "null".into(), json_string),
            self.rank,
            self.requested_rank,
            num(self.energy_fraction),
            self.rollouts,
            opt(self.base_return),
            opt(self.y0),
            opt(self.y_best),
            self.best_index.map_or_else(|| "null".into(), |b| b.to_string()),
            num(self.z_best_norm()),
            arr(&self.z_best),
            arr(&self.context_y[..self.initial.min(self.context_y.len())]),
        );
        for (i, it) in self.iterations.iter().enumerate() {
            if i > 0 {
                s.push(',');
            }
            let _ = write!(
                s,
                "{{\"center\":{},\"z\":{},\"predicted\":{},\"predicted_std\":{},\"actual\":{},\"delta_y\":{}}}",
                arr(&it.center),
                arr(&it.z),
                num(it.predicted),
                opt(it.predicted_std),
                num(it.actual),
                num(it.delta_y)
            );
        }
        let _ = write!(
            s,
            "],\"time_s\":{{\"rollouts\":{},\"surrogate\":{},\"svd\":{},\"total\":{}}},\
             \"holdout_base\":{},\"holdout_best\":{},\"accepted\":{},\"context_z\":{}}}",
            num(self.times.rollouts_s),
            num(self.times.surrogate_s),
            num(self.times.svd_s),
            num(self.times.total_s),
            opt(self.holdout_base),
            opt(self.holdout_best),
            self.accepted.map_or_else(|| "null".into(), |a| a.to_string()),
            arr(&self.context_z),
        );
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::search::gp::GpSurrogate;
    use crate::search::subspace::SubspaceMethod;

    fn basis(d: usize, q: usize, r: usize, seed: u64) -> Subspace {
        let mut rng = Rng::new(seed);
        let g: Vec<f32> = (0..d * q).map(|_| rng.normal() as f32).collect();
        Subspace::from_matrix(&g, d, q, r, SubspaceMethod::Gram).unwrap()
    }

    fn params(variant: Variant) -> SearchParams {
        SearchParams { variant, context_size: 6, inner_iters: 4, candidates: 32, ..Default::default() }
    }

    #[test]
    fn budgets_and_splits() {
        let p = SearchParams::default();
        assert_eq!((p.context_size, p.inner_iters, p.candidates), (16, 16, 256));
        for (v, split) in [
            (Variant::Tfms3, (16, 16)),
            (Variant::Oneshot, (31, 1)),
            (Variant::Random, (32, 0)),
            (Variant::Td3, (0, 0)),
        ] {
            let q = SearchParams { variant: v, ..p };
            assert_eq!(q.split(), split, "{}", v.name());
            assert_eq!(q.budget(), if v == Variant::Td3 { 0 } else { 32 });
        }
        let tiny = SearchParams { variant: Variant::Oneshot, context_size: 1, inner_iters: 0, ..p };
        assert_eq!(tiny.split(), (1, 0));
        assert!(SearchParams { context_size: 0, ..p }.validate().is_err());
        assert!(SearchParams { candidates: 0, ..p }.validate().is_err());
        assert!(SearchParams { trust_radius: 0.0, ..p }.validate().is_err());
        assert!(SearchParams { sample_sigma: f64::NAN, ..p }.validate().is_err());
    }

    #[test]
    fn td3_is_a_no_op() {
        let b = basis(50, 8, 3, 1);
        let theta: Vec<f32> = (0..50).map(|i| i as f32).collect();
        let mut calls = 0;
        let o = run_round(&params(Variant::Td3), &b, &theta, None, &mut Rng::new(1), &mut |_| {
            calls += 1;
            Ok(0.0)
        })
        .unwrap();
        assert_eq!(calls, 0);
        assert_eq!(o.rollouts, 0);
        assert_eq!(o.theta_star, theta);
        assert_eq!(o.y_best, None);
        let line = o.to_json_line(5);
        assert!(line.contains("\"variant\":\"td3\"") && line.contains("\"y_best\":null"), "{line}");
    }

    #[test]
    fn json_line_writes_null_for_missing_or_non_finite_and_fills_holdout() {
        let b = basis(20, 5, 2, 9);
        let theta = vec![0.0f32; 20];
        let mut o = run_round(&params(Variant::Random), &b, &theta, None, &mut Rng::new(1), &mut |t| {
            Ok(t[0] as f64)
        })
        .unwrap();
        o.iterations.push(IterationRecord {
            center: vec![0.0; 2],
            z: vec![0.0, f64::NAN],
            predicted: f64::INFINITY,
            predicted_std: None,
            actual: 1.0,
            delta_y: 0.5,
        });
        o.holdout_base = Some(10.0);
        o.holdout_best = Some(12.5);
        o.accepted = Some(true);
        let line = o.to_json_line(7);
        assert!(!line.contains("NaN") && !line.contains("inf"), "{line}");
        assert!(line.contains("\"z\":[0.0,null],\"predicted\":null,\"predicted_std\":null,\"actual\":1.0,\"delta_y\":0.5"), "{line}");
        assert!(line.contains("\"holdout_base\":10.0,\"holdout_best\":12.5,\"accepted\":true,\"context_z\":"), "{line}");
        assert!(line.contains("\"center\":[0.0,0.0],\"z\":[0.0,null]"), "{line}");
        assert!(line.contains("\"surrogate\":null"));
        // Balanced brackets.
        let depth = line.chars().fold(0i32, |d, c| match c {
            '{' | '[' => d + 1,
            '}' | ']' => d - 1,
            _ => d,
        });
        assert_eq!(depth, 0);
        assert!(line.starts_with('{') && line.ends_with('}'));
    }

    #[test]
    fn round_records_are_consistent() {
        let (d, r) = (40, 4);
        let b = basis(d, 10, r, 2);
        let theta = vec![0.5f32; d];
        let mut seen: Vec<Vec<f32>> = vec![];
        let mut gp = GpSurrogate::new();
        let o = run_round(&params(Variant::Tfms3), &b, &theta, Some(&mut gp), &mut Rng::new(3), &mut |t| {
            seen.push(t.to_vec());
            Ok(-t.iter().map(|&x| (x as f64 - 0.51).powi(2)).sum::<f64>())
        })
        .unwrap();
        assert_eq!(o.rollouts, 10);
        assert_eq!(seen.len(), 10);
        assert_eq!(seen[0], theta, "the first rollout is the base policy");
        assert_eq!(o.initial, 6);
        assert_eq!(o.context_y.len(), 10);
        assert_eq!(o.context_z.len(), 10 * r);
        assert_eq!(o.iterations.len(), 4);
        assert_eq!(o.base_return, Some(o.context_y[0]));
        let y0 = o.context_y[..6].iter().cloned().fold(f64::MIN, f64::max);
        assert_eq!(o.y0, Some(y0));
        let best = o.context_y.iter().cloned().fold(f64::MIN, f64::max);
        assert_eq!(o.y_best, Some(best));
        assert_eq!(o.context_y[o.best_index.unwrap()], best);
        for (k, it) in o.iterations.iter().enumerate() {
            assert_eq!(it.actual, o.context_y[6 + k]);
            assert_eq!(it.delta_y, it.actual - y0);
            assert_eq!(&o.context_z[(6 + k) * r..(7 + k) * r], &it.z[..]);
            let dist = it.z.iter().zip(&it.center).map(|(a, b)| (a - b).powi(2)).sum::<f64>().sqrt();
            assert!(dist <= 0.01 + 1e-12);
            assert!(it.predicted_std.is_some());
        }
        // theta* is theta_base + A z_best, and it was one of the evaluated parameters.
        let mut expect = vec![0.0f32; d];
        b.apply(&theta, &o.z_best, &mut expect).unwrap();
        assert_eq!(o.theta_star, expect);
        assert_eq!(seen[o.best_index.unwrap()], o.theta_star);
        assert_eq!(o.surrogate, Some("gp"));
        // The log line is one line of JSON-ish text with the fields.
        let line = o.to_json_line(150_000);
        assert!(!line.contains('\n'));
        for key in ["\"env_step\":150000", "\"base_return\":", "\"y0\":", "\"iterations\":[{\"center\":[", "\"delta_y\":", "\"time_s\":{\"rollouts\":", "\"svd\":", "\"holdout_best\":null", "\"surrogate\":\"gp\""] {
            assert!(line.contains(key), "{key} missing in {line}");
        }
        assert_eq!(line.matches("\"predicted\":").count(), 4);
        // The whole context is in the line: every evaluated z, in rollout order.
        assert_eq!(o.context_z.len(), o.rollouts * o.rank);
        assert!(line.contains(&format!("\"context_z\":[{:?},", o.context_z[0])), "{line}");
        // The first guided iteration's screened candidates are kept with their predictions.
        let sc = o.screened.as_ref().expect("a tfms3 round screens");
        assert_eq!((sc.iteration, sc.context_rows), (0, o.initial));
        assert_eq!(sc.candidates.len(), sc.mean.len() * o.rank);
        let best = sc.mean.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        assert_eq!(best, o.iterations[0].predicted, "the first pick is the argmax of the screened predictions");
    }

    #[test]
    fn same_seed_same_round() {
        let b = basis(30, 6, 3, 4);
        let theta = vec![0.0f32; 30];
        let run = |seed| {
            let mut gp = GpSurrogate::new();
            run_round(&params(Variant::Tfms3), &b, &theta, Some(&mut gp), &mut Rng::new(seed), &mut |t| {
                Ok(t.iter().map(|&x| (x as f64).sin()).sum())
            })
            .unwrap()
        };
        let (a, c) = (run(7), run(7));
        assert_eq!(a.context_z, c.context_z);
        assert_eq!(a.context_y, c.context_y);
        assert_ne!(run(8).context_z, a.context_z);
    }

    #[test]
    fn errors() {
        use crate::error::ErrorKind::*;
        let b = basis(20, 5, 2, 5);
        let theta = vec![0.0f32; 20];
        let mut rng = Rng::new(1);
        let e = run_round(&params(Variant::Tfms3), &b, &theta, None, &mut rng, &mut |_| Ok(1.0)).unwrap_err();
        assert_eq!(e.kind, InvalidArgument);
        let e = run_round(&params(Variant::Random), &b, &theta[..3], None, &mut rng, &mut |_| Ok(1.0)).unwrap_err();
        assert_eq!(e.kind, DimensionMismatch);
        // A surrogate that returns the wrong number of predictions.
        struct Bad;
        impl Surrogate for Bad {
            fn name(&self) -> &'static str {
                "bad"
            }
            fn fit(&mut self, _: &[f64], _: &[f64], _: usize) -> Result<()> {
                Ok(())
            }
            fn predict(&mut self, _: &[f64]) -> Result<crate::surrogate::Prediction> {
                Ok(crate::surrogate::Prediction { mean: vec![1.0], std: None })
            }
        }
        let mut bad = Bad;
        let e = run_round(&params(Variant::Tfms3), &b, &theta, Some(&mut bad), &mut rng, &mut |_| Ok(1.0)).unwrap_err();
        assert_eq!(e.kind, DimensionMismatch);
        // A surrogate error propagates.
        struct Failing;
        impl Surrogate for Failing {
            fn name(&self) -> &'static str {
                "failing"
            }
            fn fit(&mut self, _: &[f64], _: &[f64], _: usize) -> Result<()> {
                Err(Error::not_found("model missing"))
            }
            fn predict(&mut self, _: &[f64]) -> Result<crate::surrogate::Prediction> {
                unreachable!()
            }
        }
        let e = run_round(&params(Variant::Oneshot), &b, &theta, Some(&mut Failing), &mut rng, &mut |_| Ok(1.0)).unwrap_err();
        assert_eq!(e.kind, NotFound);
    }
}
