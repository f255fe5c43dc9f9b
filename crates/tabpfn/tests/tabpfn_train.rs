//! Training primitives (feature `tch`): the bar-distribution loss against the official
//! `FullSupportBarDistribution` (golden data from tests/golden/train/generate.py), gradient
//! clipping, AdamW + schedule on a toy problem, the prior hook.
#![cfg(feature = "tch")]

#[path = "common/golden.rs"]
mod golden;

use std::path::Path;
use tabpfn_v2::torch::train::{bar_distribution_nll, grad_norm, train_step, Batch, Prior, TrainConfig};
use tch::{nn, nn::Module, Device, Kind, Tensor};

fn f32s(v: &[f64]) -> Vec<f32> {
    v.iter().map(|&x| x as f32).collect()
}

fn to_vec(t: &Tensor) -> Vec<f32> {
    Vec::<f32>::try_from(t.flatten(0, -1)).unwrap()
}

#[test]
fn bar_nll_matches_official() {
    tch::set_num_threads(1);
    let g = golden::load_from(&Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden/train"), "bar_nll.txt");
    let (lg, n_out) = (&g["logits"], g["borders"].cols - 1);
    let logits = Tensor::from_slice(&f32s(&lg.v)).reshape([lg.rows as i64, n_out as i64]);
    let y = Tensor::from_slice(&f32s(&g["y"].v));
    let borders = Tensor::from_slice(&f32s(&g["borders"].v));
    let got = to_vec(&bar_distribution_nll(&logits, &y, &borders));
    let want = f32s(&g["nll"].v);
    let mut worst = 0f64;
    for (i, (a, b)) in got.iter().zip(&want).enumerate() {
        let d = (*a as f64 - *b as f64).abs() / (1.0f64).max(b.abs() as f64);
        assert!(d <= 1e-5, "sample {i} (y {}): ours {a} official {b}", g["y"].v[i]);
        worst = worst.max(d);
    }
    assert_eq!(got.len(), want.len());
    eprintln!("bar_distribution_nll vs official FullSupportBarDistribution: {} samples, max diff {worst:.2e}", got.len());
    // leading shape kept: (batch, rows, nb) -> (batch, rows); NaN targets: loss and gradient 0
    let l3 = logits.narrow(0, 0, 40).reshape([4, 10, n_out as i64]).set_requires_grad(true);
    let y3 = y.narrow(0, 0, 40).reshape([4, 10]);
    let out = bar_distribution_nll(&l3, &y3, &borders);
    assert_eq!(out.size(), [4, 10]);
    assert_eq!(to_vec(&out), got[..40].to_vec());
    out.sum(Kind::Float).backward();
    let grad = l3.grad().reshape([40, n_out as i64]);
    let nan_row = g["y"].v.iter().position(|v| v.is_nan()).unwrap() as i64;
    assert_eq!(to_vec(&grad.get(nan_row)).iter().map(|v| v.abs()).sum::<f32>(), 0.0);
    assert!(to_vec(&grad).iter().all(|v| v.is_finite()));
    // the gradient of an inner bucket's loss wrt its logits is softmax - onehot
    let row = 15i64; // y = a bucket midpoint
    let p = to_vec(&logits.get(row).softmax(-1, Kind::Float));
    let gr = to_vec(&grad.get(row));
    let b = (row - 11) as usize;
    for k in 0..n_out {
        let want = p[k] - if k == b { 1.0 } else { 0.0 };
        assert!((gr[k] - want).abs() < 1e-6, "grad {k}: {} vs {want}", gr[k]);
    }
}

#[test]
fn train_step_clips_the_global_norm() {
    tch::set_num_threads(1);
    tch::manual_seed(0);
    let vs = nn::VarStore::new(Device::Cpu);
    let lin = nn::linear(vs.root(), 4, 3, Default::default());
    let cfg = TrainConfig { weight_decay: 0.0, ..TrainConfig::default() };
    let mut opt = cfg.optimizer(&vs).unwrap();
    opt.set_lr(0.0); // only look at the gradients
    let x = Tensor::randn([16, 4], (Kind::Float, Device::Cpu)) * 100.0;
    let loss = || lin.forward(&x).square().mean(Kind::Float);
    let before = train_step(&mut opt, &loss(), 0.0);
    assert!(before > 10.0, "unclipped norm {before}");
    assert!((grad_norm(&opt) - before).abs() < 1e-6 * before, "clip 0: gradients untouched");
    let norm = train_step(&mut opt, &loss(), 0.5);
    assert!((norm - before).abs() < 1e-6 * before, "the returned norm is the one before clipping");
    let after = grad_norm(&opt);
    assert!((after - 0.5).abs() < 1e-5, "clipped norm {after}");
    // a norm below the clip is left alone
    let small = train_step(&mut opt, &(loss() * 1e-9), 1.0);
    assert!((grad_norm(&opt) - small).abs() < 1e-9);
    // non-finite: no update
    let w = lin.ws.copy();
    opt.set_lr(1e-2);
    let n = train_step(&mut opt, &(loss() * f64::NAN), 1.0);
    assert!(n.is_nan());
    assert!(lin.ws.equal(&w), "a NaN gradient must not update the weights");
}

/// A toy prior: y = w . x + noise with a per-dataset w.
struct LinearPrior {
    batch: i64,
    rows: (i64, i64),
    features: i64,
}

impl Prior for LinearPrior {
    fn sample(&mut self, step: u64) -> Batch {
        tch::manual_seed(step as i64);
        let opts = (Kind::Float, Device::Cpu);
        let (b, f) = (self.batch, self.features);
        let n = self.rows.0 + self.rows.1;
        let x = Tensor::randn([b, n, f], opts);
        let w = Tensor::randn([b, f, 1], opts);
        let y = (x.matmul(&w).squeeze_dim(-1) + Tensor::randn([b, n], opts) * 0.1).clamp(-2.9, 2.9);
        Batch {
            x_train: x.narrow(1, 0, self.rows.0),
            y_train: y.narrow(1, 0, self.rows.0),
            x_test: x.narrow(1, self.rows.0, self.rows.1),
            y_test: y.narrow(1, self.rows.0, self.rows.1),
        }
    }
}

/// AdamW + warmup/cosine + clipping + the bar loss learn a toy conditional density: an MLP from
/// (x, the dataset's least-squares prediction) to bucket logits; the loss must fall clearly.
#[test]
fn primitives_train_a_toy_model() {
    tch::set_num_threads(1);
    tch::manual_seed(0);
    let mut prior = LinearPrior { batch: 16, rows: (32, 16), features: 3 };
    let b = prior.sample(0);
    assert_eq!(b.dims(), (16, 32, 16, 3));
    let nb = 16i64;
    let borders = Tensor::linspace(-3.0, 3.0, nb + 1, (Kind::Float, Device::Cpu));
    let vs = nn::VarStore::new(Device::Cpu);
    let net = nn::seq()
        .add(nn::linear(vs.root() / "l1", 1, 32, Default::default()))
        .add_fn(|t| t.relu())
        .add(nn::linear(vs.root() / "l2", 32, nb, Default::default()));
    let cfg = TrainConfig { total_steps: 300, warmup_steps: 20, lr_max: 1e-2, lr_min: 1e-4, ..TrainConfig::default() };
    let sched = cfg.schedule();
    let mut opt = cfg.optimizer(&vs).unwrap();
    let mut losses = Vec::new();
    for step in 0..cfg.total_steps {
        opt.set_lr(sched.lr(step));
        let b = prior.sample(step + 1);
        // least squares on the train rows, prediction on the test rows: the feature
        let xt = b.x_train.transpose(1, 2);
        let w = Tensor::linalg_solve(&xt.matmul(&b.x_train), &xt.matmul(&b.y_train.unsqueeze(-1)), true);
        let pred = b.x_test.matmul(&w); // (B, n_test, 1)
        let logits = net.forward(&pred.detach());
        let loss = bar_distribution_nll(&logits, &b.y_test, &borders).mean(Kind::Float);
        let norm = train_step(&mut opt, &loss, cfg.clip_grad_norm);
        assert!(norm.is_finite());
        losses.push(loss.double_value(&[]));
    }
    let first: f64 = losses[..20].iter().sum::<f64>() / 20.0;
    let last: f64 = losses[losses.len() - 20..].iter().sum::<f64>() / 20.0;
    eprintln!("toy training: mean loss first 20 steps {first:.3}, last 20 steps {last:.3}");
    assert!(last < first - 1.0, "loss did not fall: {first} -> {last}");
}
