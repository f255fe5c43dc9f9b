//! Training batches: prior tasks as the model sees them at inference.
//!
//! At inference the regressor (`tabpfn_v2::TabPfnRegressor`, as the official package) does not
//! hand raw `(z, J)` to the transformer: it z-scores the returns with the context's mean and
//! std, then each ensemble member reshapes the features (Yeo-Johnson "safepower", or quantile +
//! SVD), appends the fingerprint feature, shuffles the columns and optionally power-transforms
//! the target. A PFN trained on raw tasks would be asked about inputs it never saw. So every
//! training task goes through exactly that member pipeline (`FittedMember`, the same code the
//! regressor runs), and the loss scores the test rows' targets in the member's target space,
//! where the model's bucket borders live.
//!
//! A batch shares its shapes (the transformer batches datasets of equal size): one input
//! dimension, one context size and one member transform per batch, drawn per step. A
//! curriculum widens the prior over the first [`BatchConfig::ramp_steps`] steps: few
//! dimensions, smooth and nearly noise-free landscapes first, the full prior at the end. A
//! transformer PFN sits on a long loss plateau before in-context learning sets in
//! (../shared/docs/pfn-training-probe.md); easy tasks first shorten it.
//!
//! An optional linear phase ([`LinearPhase`]) comes before that curriculum: nearly noise-free
//! linear landscapes only, the one task family on which the probe saw the plateau end (after
//! about 2,000 steps), and afterwards a share of linear batches for the rest of the run. At
//! the paper's radius a round's landscape is close to linear plus noise (ridge regression is
//! the best screen of the real pools, docs/pfn-evaluation.md), so the share also belongs in
//! the prior itself.
//!
//! Everything is a function of `(seed, step)`: a resumed run draws the same batches.

use crate::prior::{sample_task, PriorConfig};
use tabpfn_v2::internals::{standardize_target, FeatureTransform, FittedMember, Matrix, MemberSpec};
use tfms3::rng::Rng;

/// The batch sampler's settings (the prior's own ranges are a [`PriorConfig`]).
#[derive(Clone, Debug, PartialEq)]
pub struct BatchConfig {
    /// Datasets per batch.
    pub batch_size: usize,
    /// Test (query) rows per dataset, scored by the loss.
    pub n_test: usize,
    /// Probability that a batch uses the quantile + SVD member transform (else "safepower").
    /// Both are what the official regressor's default ensemble runs; the shipped model's
    /// inference runs safepower members (cheaper: F = r + 1 instead of about 2r + 5).
    pub p_quantile: f64,
    /// The search's default subspace dimension, drawn with probability `p_default_dim` once the
    /// curriculum allows it.
    pub default_dim: usize,
    /// The probability of drawing `default_dim`.
    pub p_default_dim: f64,
    /// Steps over which the curriculum widens the prior to `PriorConfig`'s full ranges.
    pub ramp_steps: u64,
}

impl Default for BatchConfig {
    fn default() -> Self {
        BatchConfig { batch_size: 16, n_test: 64, p_quantile: 0.2, default_dim: 15, p_default_dim: 0.3, ramp_steps: 4000 }
    }
}

/// One batch in the model's layout (f32, row-major, batch-first):
/// `x_train` `(batch, n_train, n_features)`, `y_train` `(batch, n_train)`,
/// `x_test` `(batch, n_test, n_features)`, `y_test` `(batch, n_test)`.
#[derive(Clone, Debug, PartialEq)]
pub struct ModelBatch {
    /// Tasks in the batch.
    pub batch: usize,
    /// Train (context) rows per task.
    pub n_train: usize,
    /// Test rows per task.
    pub n_test: usize,
    /// Features per row after the member pipeline.
    pub n_features: usize,
    /// The tasks' input dimension r (before the member pipeline).
    pub dim: usize,
    /// `(batch, n_train, n_features)`.
    pub x_train: Vec<f32>,
    /// `(batch, n_train)`.
    pub y_train: Vec<f32>,
    /// `(batch, n_test, n_features)`.
    pub x_test: Vec<f32>,
    /// `(batch, n_test)`.
    pub y_test: Vec<f32>,
}

/// The prior at curriculum progress `p` in [0, 1]: at 0 at most 4 dimensions, long
/// lengthscales, little noise, few outliers; at 1 exactly `full`.
pub fn prior_at(full: &PriorConfig, p: f64) -> PriorConfig {
    let p = p.clamp(0.0, 1.0);
    let lerp = |a: f64, b: f64| a + (b - a) * p;
    let max_dim = (4.0 + (full.dims.1 as f64 - 4.0).max(0.0) * p).round() as usize;
    PriorConfig {
        dims: (full.dims.0, max_dim.clamp(full.dims.0, full.dims.1)),
        lengthscale: (lerp(full.lengthscale.0.max(2.0), full.lengthscale.0), full.lengthscale.1),
        noise: (full.noise.0, lerp(full.noise.0.max(0.3).min(full.noise.1), full.noise.1)),
        p_outliers: lerp(full.p_outliers * 0.3, full.p_outliers),
        p_heavy: lerp(full.p_heavy * 0.3, full.p_heavy),
        ..full.clone()
    }
}

/// The linear phase before the curriculum (v2 of the shipped model; v1 ran without one, which
/// the default reproduces exactly).
#[derive(Clone, Debug, PartialEq, Default)]
pub struct LinearPhase {
    /// Steps of linear tasks before the curriculum of [`prior_at`] starts (which then runs
    /// from step `warm_steps`).
    pub warm_steps: u64,
    /// After the warm phase, the probability that a batch is drawn from the linear prior.
    pub p_batch: f64,
}

impl LinearPhase {
    /// Whether there is no linear phase (the default: v1's training).
    pub fn is_off(&self) -> bool {
        self.warm_steps == 0 && self.p_batch == 0.0
    }
}

/// The linear prior at warm-phase progress `p` in [0, 1]: linear trends only, noise 1-10 %
/// of the latent's std (up to 30 % at the end), no outliers or heavy tails; at most 4
/// dimensions at 0, `full`'s largest at 1.
pub fn linear_prior(full: &PriorConfig, p: f64) -> PriorConfig {
    let p = p.clamp(0.0, 1.0);
    let max_dim = (4.0 + (full.dims.1 as f64 - 4.0).max(0.0) * p).round() as usize;
    PriorConfig {
        dims: (full.dims.0, max_dim.clamp(full.dims.0, full.dims.1)),
        p_gp: 0.0,
        p_linear: 1.0,
        p_quadratic: 0.0,
        noise: (0.01, 0.1 + 0.2 * p),
        p_hetero: 0.0,
        p_heavy: 0.0,
        p_outliers: 0.0,
        ..full.clone()
    }
}

/// The curriculum progress of `step`.
pub fn progress(cfg: &BatchConfig, step: u64) -> f64 {
    if cfg.ramp_steps == 0 {
        1.0
    } else {
        (step as f64 / cfg.ramp_steps as f64).min(1.0)
    }
}

/// A task through one member pipeline: (x_train, y_train, x_test, y_test) in model space.
struct Prepared {
    n_features: usize,
    x_train: Vec<f64>,
    y_train: Vec<f64>,
    x_test: Vec<f64>,
    y_test: Vec<f64>,
}

fn prepare(prior: &PriorConfig, transform: FeatureTransform, rng: &mut Rng) -> Option<Prepared> {
    let t = sample_task(prior, rng);
    let (d, n, m) = (t.dim, t.n_context, t.n_query);
    let (mean, std, yz) = standardize_target(&t.y[..n]);
    // Also refuses a NaN std.
    if std.is_nan() || std <= 1e-9 * mean.abs().max(1.0) {
        return None;
    }
    let spec = MemberSpec { seed: rng.below(1 << 31), transform, target_power: rng.uniform() < 0.5, fingerprint: true };
    let ctx = Matrix::new(n, d, t.z[..n * d].to_vec()).ok()?;
    let member = FittedMember::fit(&ctx, &yz, &spec).ok()?;
    let qry = Matrix::new(m, d, t.z[n * d..].to_vec()).ok()?;
    let x_test = member.transform(&qry).ok()?;
    let y_test_z: Vec<f64> = t.y[n..].iter().map(|v| (v - mean) / std).collect();
    let y_test = member.transform_target(&y_test_z);
    let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
    if !(finite(&member.x_train.data) && finite(&member.y_train) && finite(&x_test.data) && finite(&y_test)) {
        return None;
    }
    Some(Prepared { n_features: member.n_features(), x_train: member.x_train.data, y_train: member.y_train, x_test: x_test.data, y_test })
}

/// The batch of training step `step` under `seed` (a pure function of its arguments).
pub fn sample_batch(cfg: &BatchConfig, full: &PriorConfig, linear: &LinearPhase, seed: u64, step: u64) -> ModelBatch {
    let mut rng = Rng::stream(seed ^ 0x5046_4e5f_6261_7463, step);
    let prior = if step < linear.warm_steps {
        linear_prior(full, step as f64 / linear.warm_steps as f64)
    // Only a run with a linear share draws this coin: without one the stream is v1's.
    } else if linear.p_batch > 0.0 && rng.uniform() < linear.p_batch {
        linear_prior(full, 1.0)
    } else {
        prior_at(full, progress(cfg, step - linear.warm_steps))
    };
    sample_batch_at(cfg, &prior, rng)
}

/// A batch from `prior` (no curriculum), drawn with `rng`.
pub fn sample_batch_at(cfg: &BatchConfig, prior: &PriorConfig, mut rng: Rng) -> ModelBatch {
    let (lo, hi) = prior.dims;
    let dim = if (lo..=hi).contains(&cfg.default_dim) && rng.uniform() < cfg.p_default_dim {
        cfg.default_dim
    } else {
        lo + rng.below((hi - lo + 1) as u64) as usize
    };
    let n_train = prior.context.0 + rng.below((prior.context.1 - prior.context.0 + 1) as u64) as usize;
    let transform = if rng.uniform() < cfg.p_quantile { FeatureTransform::QuantileUniSvd } else { FeatureTransform::SafePower };
    let task_prior = PriorConfig { dims: (dim, dim), context: (n_train, n_train), queries: cfg.n_test, ..prior.clone() };
    let mut tasks: Vec<Prepared> = Vec::with_capacity(cfg.batch_size);
    let mut tries = 0;
    while tasks.len() < cfg.batch_size {
        tries += 1;
        assert!(tries < 100 * cfg.batch_size + 100, "the prior keeps producing unusable tasks");
        if let Some(p) = prepare(&task_prior, transform, &mut rng) {
            // A member drops constant columns, which would change the width: keep the batch's.
            if tasks.first().is_none_or(|f| f.n_features == p.n_features) {
                tasks.push(p);
            }
        }
    }
    let f = tasks[0].n_features;
    let cat = |sel: fn(&Prepared) -> &Vec<f64>| -> Vec<f32> { tasks.iter().flat_map(|t| sel(t).iter().map(|&v| v as f32)).collect() };
    ModelBatch {
        batch: cfg.batch_size,
        n_train,
        n_test: cfg.n_test,
        n_features: f,
        dim,
        x_train: cat(|t| &t.x_train),
        y_train: cat(|t| &t.y_train),
        x_test: cat(|t| &t.x_test),
        y_test: cat(|t| &t.y_test),
    }
}

/// Bucket borders for `num_buckets` buckets: quantiles of the model-space test targets of
/// `n_batches` batches of the full prior (its own RNG stream, so no training batch is reused).
/// The inner borders are the `i / num_buckets` quantiles; the outer two are the 0.1 % and
/// 99.9 % quantiles, so the half-normal tails of the bar distribution carry the rest. Ties are
/// spread so that the borders strictly increase.
pub fn fit_borders(cfg: &BatchConfig, full: &PriorConfig, seed: u64, n_batches: u64, num_buckets: usize) -> Vec<f32> {
    let mut ys: Vec<f64> = Vec::new();
    for b in 0..n_batches {
        let batch = sample_batch_at(cfg, full, Rng::stream(seed ^ 0x626f_7264_6572_7321, b));
        ys.extend(batch.y_test.iter().map(|&v| v as f64));
    }
    ys.sort_by(|a, b| a.total_cmp(b));
    let q = |p: f64| ys[((ys.len() - 1) as f64 * p).round() as usize];
    let nb = num_buckets;
    let mut borders: Vec<f64> = (0..=nb)
        .map(|i| match i {
            0 => q(0.001),
            i if i == nb => q(0.999),
            i => q(i as f64 / nb as f64),
        })
        .collect();
    for i in 1..=nb {
        if borders[i] <= borders[i - 1] + 1e-4 {
            borders[i] = borders[i - 1] + 1e-4;
        }
    }
    borders.into_iter().map(|v| v as f32).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn batches_are_deterministic_and_shaped() {
        let cfg = BatchConfig { batch_size: 4, n_test: 16, ..Default::default() };
        let prior = PriorConfig::default();
        let off = LinearPhase::default();
        let a = sample_batch(&cfg, &prior, &off, 5, 123);
        assert_eq!(a, sample_batch(&cfg, &prior, &off, 5, 123));
        assert_ne!(a, sample_batch(&cfg, &prior, &off, 5, 124));
        let (b, n, m, f) = (a.batch, a.n_train, a.n_test, a.n_features);
        assert_eq!((a.x_train.len(), a.y_train.len(), a.x_test.len(), a.y_test.len()), (b * n * f, b * n, b * m * f, b * m));
        assert!(a.x_train.iter().chain(&a.y_test).all(|v| v.is_finite()));
        // Early in the curriculum at most 4 dimensions.
        for s in 0..20 {
            assert!(sample_batch(&cfg, &prior, &off, 1, s).dim <= 4);
        }
    }

    #[test]
    fn the_linear_phase_comes_first_then_the_curriculum() {
        let cfg = BatchConfig { batch_size: 2, n_test: 8, ramp_steps: 100, ..Default::default() };
        let full = PriorConfig::default();
        let lin = LinearPhase { warm_steps: 50, p_batch: 0.0 };
        // Warm phase: the linear prior; its dimension ramps from 4.
        assert!((0..10).all(|s| sample_batch(&cfg, &full, &lin, 3, s).dim <= linear_prior(&full, s as f64 / 50.0).dims.1));
        assert_eq!(linear_prior(&full, 0.0).dims.1, 4);
        let p = linear_prior(&full, 0.5);
        assert_eq!((p.p_gp, p.p_linear, p.p_outliers), (0.0, 1.0, 0.0));
        // After it the curriculum starts from its own beginning (at most 4 dimensions again).
        assert!((50..60).all(|s| sample_batch(&cfg, &full, &lin, 3, s).dim <= prior_at(&full, progress(&cfg, s - 50)).dims.1));
        assert!(sample_batch(&cfg, &full, &lin, 3, 50).dim <= 4);
        // With no share and no warm phase the batches are exactly the plain curriculum's.
        let off = LinearPhase::default();
        for s in [0, 70, 500] {
            let rng = Rng::stream(3 ^ 0x5046_4e5f_6261_7463, s);
            assert_eq!(sample_batch(&cfg, &full, &off, 3, s), sample_batch_at(&cfg, &prior_at(&full, progress(&cfg, s)), rng));
        }
        // A share redraws some batches after the warm phase.
        let share = LinearPhase { warm_steps: 0, p_batch: 0.5 };
        assert!((0..40).any(|s| sample_batch(&cfg, &full, &share, 3, 1000 + s) != sample_batch(&cfg, &full, &off, 3, 1000 + s)));
    }

    #[test]
    fn member_pipeline_standardizes_the_context_target() {
        let cfg = BatchConfig { batch_size: 3, n_test: 8, p_quantile: 0.0, ..Default::default() };
        let b = sample_batch_at(&cfg, &PriorConfig { dims: (6, 6), ..Default::default() }, Rng::new(9));
        // safepower members: r columns + the fingerprint feature
        assert_eq!(b.n_features, 7);
        for t in 0..3 {
            let y = &b.y_train[t * b.n_train..(t + 1) * b.n_train];
            let mean = y.iter().map(|&v| v as f64).sum::<f64>() / y.len() as f64;
            assert!(mean.abs() < 1e-3, "context target is z-scored (and power-transformed): mean {mean}");
        }
    }

    #[test]
    fn borders_increase_and_cover_the_targets() {
        let cfg = BatchConfig { batch_size: 4, n_test: 32, ..Default::default() };
        let borders = fit_borders(&cfg, &PriorConfig::default(), 0, 20, 32);
        assert_eq!(borders.len(), 33);
        assert!(borders.windows(2).all(|w| w[1] > w[0]));
        assert!(borders[0] < -1.0 && borders[32] > 1.0, "{borders:?}");
    }
}
