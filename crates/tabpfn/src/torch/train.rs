//! What the PFN trainer needs, on tch (feature `tch`): the regressor's loss, the optimizer
//! schedule, one optimizer step with gradient clipping, and the hook a prior plugs into.
//!
//! * [`bar_distribution_nll`]: the per-sample negative log-likelihood of the
//!   `FullSupportBarDistribution` of tabpfn 2.2.1 (bar distribution with half-normal tails);
//! * [`Schedule`]: linear warmup, then cosine decay from `lr_max` to `lr_min`;
//! * [`train_step`]: zero grads, backward, global L2 norm, clipping, AdamW step;
//! * [`Prior`] / [`Batch`]: the data-loader hook (one batch of synthetic datasets per step);
//! * [`TrainConfig`]: the hyperparameters with their defaults, and the AdamW they build.
//!
//! A trainer reads top to bottom:
//!
//! ```ignore
//! let cfg = TrainConfig::default();
//! let mut opt = cfg.optimizer(&vs)?;
//! let sched = cfg.schedule();
//! for step in 0..cfg.total_steps {
//!     opt.set_lr(sched.lr(step));
//!     let b = prior.sample(step);
//!     let logits = model.forward(&b.x_train, &b.y_train, &b.x_test);   // (B, n_test, nb)
//!     let loss = bar_distribution_nll(&logits, &b.y_test, &borders).mean(Kind::Float);
//!     let grad_norm = train_step(&mut opt, &loss, cfg.clip_grad_norm);
//! }
//! ```

use tch::{nn, nn::OptimizerConfig, Kind, Tensor};

/// Per-sample negative log-likelihood of the target under the bar distribution with
/// half-normal tails (`FullSupportBarDistribution.forward` of tabpfn 2.2.1,
/// `tabpfn.architectures.base.bar_distribution`).
///
/// Shapes: `logits` `(..., nb)` (any leading shape, e.g. batch x test rows), `y` with the same
/// number of elements as the leading shape (it is reshaped to it, as the official `view`),
/// `borders` `(nb + 1)` strictly increasing (the `criterion.borders` of the checkpoint), on the
/// device of `logits`. Returns the loss with the leading shape, in `logits`' float kind, differentiable
/// with respect to `logits`.
///
/// The density: bucket `b = searchsorted(borders, y) - 1` clamped to `0..nb` (so targets below
/// `borders[0]` fall into the first bucket, above `borders[nb]` into the last, `y == borders[i]` into
/// bucket `i - 1`), density `softmax(logits)[b] / width[b]` inside the inner buckets; in the first
/// and last bucket the mass `softmax(logits)[b]` is spread as a half-normal that puts half of its
/// mass within the bucket's width: `HalfNormal(s)` with `s = width / HalfNormal(1).icdf(0.5)`, of
/// `borders[1] - y` (first bucket) or `y - borders[nb - 1]` (last bucket), clamped to `>= 1e-8`.
/// NaN targets are ignored: their loss is 0 (and so is their gradient), as with the official
/// `ignore_nan_targets=True`. No label smoothing (the official loss has none). Not reproduced:
/// the official forward's running `losses_per_bucket` statistic (a side effect, unused at inference).
pub fn bar_distribution_nll(logits: &Tensor, y: &Tensor, borders: &Tensor) -> Tensor {
    let nb = logits.size().last().copied().expect("logits must have a last (bucket) dimension");
    assert!(nb > 1, "bar distribution needs at least 2 buckets");
    assert_eq!(borders.size(), [nb + 1], "borders must be (num_buckets + 1)");
    let lead = &logits.size()[..logits.dim() - 1];
    let kind = logits.kind();
    let borders = borders.to_kind(kind).contiguous();
    let y = y.to_kind(kind).reshape(lead);
    // ignore_init: NaN targets are replaced by borders[0] and their loss set to 0 at the end
    let ignore = y.isnan();
    let b0 = borders.get(0);
    let y = y.where_self(&ignore.logical_not(), &b0);
    // map_to_bucket_idx + clamp_
    let bucket = (y.searchsorted(&borders, false, false, "left", None::<Tensor>) - 1).clamp(0, nb - 1);
    let widths = borders.narrow(0, 1, nb) - borders.narrow(0, 0, nb);
    // compute_scaled_log_probs, gathered at the target bucket
    let scaled = logits.log_softmax(-1, kind) - widths.log();
    let mut log_p = scaled.gather(-1, &bucket.unsqueeze(-1), false).squeeze_dim(-1);
    // halfnormal_with_p_weight_before(width, 0.5): s = width / (sqrt(2) erfinv(0.5))
    let icdf_half = Tensor::scalar_tensor(0.5, (kind, logits.device())).erfinv() * std::f64::consts::SQRT_2;
    let half_normal_log_prob = |x: &Tensor, width: &Tensor| {
        let s = width / &icdf_half;
        // Normal(0, s).log_prob(x) + log(2)
        -(x * x) / (&s * &s * 2.0) - s.log() - (2.0 * std::f64::consts::PI).sqrt().ln() + std::f64::consts::LN_2
    };
    let (w_first, w_last) = (widths.get(0), widths.get(nb - 1));
    let left = half_normal_log_prob(&(borders.get(1) - &y).clamp_min(1e-8), &w_first) + w_first.log();
    let right = half_normal_log_prob(&(&y - borders.get(nb - 1)).clamp_min(1e-8), &w_last) + w_last.log();
    let zero = Tensor::zeros_like(&log_p);
    log_p = log_p + left.where_self(&bucket.eq(0), &zero) + right.where_self(&bucket.eq(nb - 1), &zero);
    (-log_p).where_self(&ignore.logical_not(), &zero)
}

/// Learning-rate schedule: linear warmup to `lr_max` over `warmup_steps`, then a cosine decay to
/// `lr_min` at `total_steps` (held there afterwards).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Schedule {
    pub warmup_steps: u64,
    pub total_steps: u64,
    pub lr_max: f64,
    pub lr_min: f64,
}

impl Schedule {
    /// The learning rate of step `step` (0-based): `lr_max * (step + 1) / warmup_steps` during the
    /// warmup (so the first step already learns and step `warmup_steps - 1` runs at `lr_max`), then
    /// `lr_min + (lr_max - lr_min) (1 + cos(pi p)) / 2` with `p = (step - warmup) / (total - warmup)`
    /// clamped to `[0, 1]`.
    pub fn lr(&self, step: u64) -> f64 {
        if step < self.warmup_steps {
            return self.lr_max * (step + 1) as f64 / self.warmup_steps as f64;
        }
        let span = self.total_steps.saturating_sub(self.warmup_steps).max(1) as f64;
        let p = ((step - self.warmup_steps) as f64 / span).min(1.0);
        self.lr_min + 0.5 * (self.lr_max - self.lr_min) * (1.0 + (std::f64::consts::PI * p).cos())
    }
}

/// Global L2 norm of the gradients of `opt`'s trainable variables (those without a gradient
/// are skipped), as `torch.nn.utils.clip_grad_norm_` computes it.
pub fn grad_norm(opt: &nn::Optimizer) -> f64 {
    tch::no_grad(|| {
        let sq: f64 = opt
            .trainable_variables()
            .iter()
            .map(|v| v.grad())
            .filter(|g| g.defined())
            .map(|g| g.to_kind(Kind::Double).square().sum(Kind::Double).double_value(&[]))
            .sum();
        sq.sqrt()
    })
}

/// One optimizer step on `loss` (a scalar): zero the gradients, backward, measure the global L2
/// gradient norm, scale the gradients by `clip / (norm + 1e-6)` if that is below 1 (as
/// `torch.nn.utils.clip_grad_norm_`; `clip <= 0` disables clipping), step. Returns the norm
/// before clipping. A non-finite norm skips the update (the gradients are zeroed, the
/// parameters untouched) and is returned as is, so the trainer can count such steps.
pub fn train_step(opt: &mut nn::Optimizer, loss: &Tensor, clip: f64) -> f64 {
    opt.zero_grad(); // before backward: registers the variables with the optimizer
    loss.backward();
    let norm = grad_norm(opt);
    if !norm.is_finite() {
        opt.zero_grad();
        return norm;
    }
    if clip > 0.0 {
        let coef = clip / (norm + 1e-6);
        if coef < 1.0 {
            tch::no_grad(|| {
                for v in opt.trainable_variables() {
                    let mut g = v.grad();
                    if g.defined() {
                        let _ = g.g_mul_scalar_(coef);
                    }
                }
            });
        }
    }
    opt.step();
    norm
}

/// One batch of synthetic datasets drawn from a prior. Shapes (float32, on the training device):
/// * `x_train`: (batch, n_train, n_features), `y_train`: (batch, n_train);
/// * `x_test`: (batch, n_test, n_features), `y_test`: (batch, n_test).
///
/// All datasets of a batch share `n_train`, `n_test` and `n_features` (a prior that wants fewer
/// features in some datasets pads them with NaN or zeros, as the PFN priors do). NaN in `x` is
/// allowed (the model's NaN handling); NaN in `y_test` marks rows without a loss. Batch-first; a
/// row-first model (the official `PerFeatureTransformer` takes (rows, batch, features)) transposes.
#[derive(Debug)]
pub struct Batch {
    pub x_train: Tensor,
    pub y_train: Tensor,
    pub x_test: Tensor,
    pub y_test: Tensor,
}

impl Batch {
    /// (batch, n_train, n_test, n_features), after checking that the four shapes agree.
    pub fn dims(&self) -> (i64, i64, i64, i64) {
        let (a, b) = (self.x_train.size(), self.x_test.size());
        assert!(a.len() == 3 && b.len() == 3, "x_train / x_test must be (batch, rows, features)");
        assert_eq!(self.y_train.size(), [a[0], a[1]], "y_train must be (batch, n_train)");
        assert_eq!(self.y_test.size(), [b[0], b[1]], "y_test must be (batch, n_test)");
        assert!(a[0] == b[0] && a[2] == b[2], "x_train and x_test must share batch and features");
        (a[0], a[1], b[1], a[2])
    }
}

/// The data-loader hook: the trainer asks for one batch per optimizer step. `step` lets a prior
/// follow a curriculum (e.g. more rows later) and be reproducible (seed its RNG from it).
pub trait Prior {
    fn sample(&mut self, step: u64) -> Batch;
}

/// The trainer's hyperparameters, with defaults for a small PFN.
#[derive(Clone, Debug, PartialEq)]
pub struct TrainConfig {
    /// Optimizer steps (one prior batch each).
    pub total_steps: u64,
    /// Linear warmup steps.
    pub warmup_steps: u64,
    /// Peak and final learning rate of the cosine schedule.
    pub lr_max: f64,
    pub lr_min: f64,
    /// AdamW decoupled weight decay, betas, eps.
    pub weight_decay: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    /// Global L2 gradient-norm clip (<= 0: off).
    pub clip_grad_norm: f64,
    /// Datasets per batch.
    pub batch_size: usize,
    /// Seed of the weights and of the prior.
    pub seed: u64,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            total_steps: 100_000,
            warmup_steps: 1_000,
            lr_max: 3e-4,
            lr_min: 1e-6,
            weight_decay: 0.01,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            clip_grad_norm: 1.0,
            batch_size: 64,
            seed: 0,
        }
    }
}

impl TrainConfig {
    pub fn schedule(&self) -> Schedule {
        Schedule { warmup_steps: self.warmup_steps, total_steps: self.total_steps, lr_max: self.lr_max, lr_min: self.lr_min }
    }

    /// AdamW over the trainable variables of `vs`, at the schedule's first learning rate.
    pub fn optimizer(&self, vs: &nn::VarStore) -> Result<nn::Optimizer, tch::TchError> {
        nn::AdamW { beta1: self.beta1, beta2: self.beta2, wd: self.weight_decay, eps: self.eps, amsgrad: false }
            .build(vs, self.schedule().lr(0))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schedule_values() {
        let s = Schedule { warmup_steps: 10, total_steps: 110, lr_max: 1e-3, lr_min: 1e-5 };
        assert!((s.lr(0) - 1e-4).abs() < 1e-15);
        assert!((s.lr(4) - 5e-4).abs() < 1e-15);
        assert_eq!(s.lr(9), 1e-3);
        assert_eq!(s.lr(10), 1e-3);
        assert!((s.lr(60) - (1e-5 + 0.5 * (1e-3 - 1e-5))).abs() < 1e-15, "half way: mean of max and min");
        assert!((s.lr(110) - 1e-5).abs() < 1e-15);
        assert_eq!(s.lr(500), s.lr(110));
        for t in 10..110 {
            assert!(s.lr(t + 1) <= s.lr(t), "monotone decay at {t}");
        }
        let no_warmup = Schedule { warmup_steps: 0, total_steps: 4, lr_max: 1.0, lr_min: 0.0 };
        assert_eq!(no_warmup.lr(0), 1.0);
        assert!((no_warmup.lr(2) - 0.5).abs() < 1e-12);
    }
}
