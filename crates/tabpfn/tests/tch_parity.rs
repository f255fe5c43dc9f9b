//! The libtorch model (feature `tch`) against the pure-Rust forward: logits of
//! `TchModel::forward` vs `TabPfnModel::forward`, and regressor means with the tch backend
//! vs the pure one, on the tiny golden checkpoints and the full-size random-weight one
//! (`build/tabpfn-full/full.ckpt`, or env `TABPFN_FULL_CKPT`; made by
//! `tests/golden/model/generate.py full`, which `make test-tch` runs when it is missing).
//!
//! CPU tests run at one libtorch thread. The CUDA copies are `#[ignore]`d (they need a GPU:
//! `scripts/gpu_check.sh` runs them with `--ignored`) and fail, not skip, without CUDA.
#![cfg(feature = "tch")]

use std::path::{Path, PathBuf};
use std::sync::Arc;
use tabpfn_v2::torch::TchModel;
use tabpfn_v2::{Forward, RegressorConfig, TabPfnModel, TabPfnRegressor};
use tch::{Device, Kind, Tensor};

fn manifest() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn tiny() -> PathBuf {
    manifest().join("tests/golden/model/tiny.ckpt")
}

fn tiny_reg() -> PathBuf {
    manifest().join("tests/golden/regressor/tiny_reg.ckpt")
}

fn full() -> PathBuf {
    let p = std::env::var_os("TABPFN_FULL_CKPT")
        .map(PathBuf::from)
        .unwrap_or_else(|| manifest().join("../../build/tabpfn-full/full.ckpt"));
    assert!(
        p.exists(),
        "full-size checkpoint {} is missing: make it with \
         `~/.cache/tfms3/torch-venv/bin/python crates/tabpfn/tests/golden/model/generate.py full` \
         from the repository root (or run `make test-tch`, which does), or point TABPFN_FULL_CKPT at it",
        p.display()
    );
    p
}

fn one_thread() {
    tch::set_num_threads(1);
}

fn cuda() -> Device {
    tabpfn_v2::torch::device("cuda").unwrap_or_else(|e| panic!("this test needs a CUDA GPU: {e}"))
}

/// Deterministic values in [-1, 1).
struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((self.0 >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    }
}

struct Problem {
    x_train: Vec<f32>,
    y_train: Vec<f32>,
    x_test: Vec<f32>,
    f: usize,
}

/// `n` train and `m` test rows of `f` features; `special`: NaN / inf entries, a constant
/// column, a column constant apart from one NaN, a non-finite target.
fn problem(seed: u64, n: usize, m: usize, f: usize, special: bool) -> Problem {
    let mut r = Lcg(seed);
    let mut x: Vec<f32> = (0..(n + m) * f).map(|_| (r.next() * 3.0) as f32).collect();
    let mut y: Vec<f32> = (0..n).map(|_| (r.next() * 2.0) as f32).collect();
    if special && f >= 3 {
        for row in 0..n + m {
            x[row * f + 1] = 0.5; // constant column
        }
        x[2] = f32::NAN;
        x[f + 2] = f32::INFINITY;
        x[(n + m - 1) * f] = f32::NEG_INFINITY;
        x[(n / 2) * f + f - 1] = f32::NAN;
        if n > 2 {
            y[1] = f32::NAN;
        }
    }
    Problem { x_train: x[..n * f].to_vec(), y_train: y, x_test: x[n * f..].to_vec(), f }
}

/// (max abs diff, max elementwise relative diff) of `got` vs `want`; the relative diff is
/// `|got - want| / max(|want|, 1e-3)` (so logits near 0 dominate it).
fn diffs(got: &[f32], want: &[f32]) -> (f64, f64) {
    assert_eq!(got.len(), want.len());
    let (mut a, mut r) = (0f64, 0f64);
    for (&g, &w) in got.iter().zip(want) {
        assert!(g.is_finite() && w.is_finite(), "non-finite logit: {g} vs {w}");
        let d = (g as f64 - w as f64).abs();
        a = a.max(d);
        r = r.max(d / (w as f64).abs().max(1e-3));
    }
    (a, r)
}

fn max_abs(v: &[f32]) -> f64 {
    v.iter().fold(0f64, |m, &x| m.max((x as f64).abs()))
}

/// Logits of both backends on problems of several shapes.
fn check_logits(path: &Path, device: Device, shapes: &[(usize, usize, usize, bool)]) {
    one_thread();
    let pure = TabPfnModel::load(path).unwrap();
    let tm = TchModel::load(path, device).unwrap();
    assert_eq!(tm.config(), &pure.config);
    assert_eq!(tm.borders(), pure.borders());
    let (mut worst_a, mut worst_r, mut scale) = (0f64, 0f64, 0f64);
    for (k, &(n, m, f, special)) in shapes.iter().enumerate() {
        let p = problem(17 + k as u64, n, m, f, special);
        let want = pure.forward(&p.x_train, &p.y_train, &p.x_test, p.f).unwrap();
        let got = tm.forward(&p.x_train, &p.y_train, &p.x_test, p.f).unwrap();
        let (a, r) = diffs(&got, &want);
        println!("{}: {n}+{m} rows x {f} features (special {special}): max abs {a:.3e}, max rel {r:.3e}", path.display());
        worst_a = worst_a.max(a);
        worst_r = worst_r.max(r);
        scale = scale.max(max_abs(&want));
    }
    println!(
        "{} on {device:?}: logits max abs diff {worst_a:.3e} (max |logit| {scale:.3}, ratio {:.3e}), \
         max elementwise rel diff {worst_r:.3e}",
        path.display(),
        worst_a / scale
    );
    assert!(worst_a <= 1e-4, "{}: max |tch - pure| logit = {worst_a:e} > 1e-4", path.display());
}

const SHAPES: &[(usize, usize, usize, bool)] = &[
    (32, 256, 15, false),
    (32, 256, 35, false),
    (24, 9, 7, true),
    (1, 3, 4, false),
    (5, 4, 1, false),
    (40, 17, 41, true),
];

fn search_data(seed: u64) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let (n, m, f) = (32, 256, 15);
    let mut r = Lcg(seed);
    let x: Vec<f64> = (0..n * f).map(|_| r.next()).collect();
    let y: Vec<f64> = (0..n).map(|i| (x[i * f] * 3.0).sin() + x[i * f + 1] * x[i * f + 2] + 0.1 * r.next()).collect();
    let xt: Vec<f64> = (0..m * f).map(|_| r.next()).collect();
    (x, y, xt)
}

/// Regressor means, tch backend vs pure, at 1 and 8 estimators.
fn check_regressor(path: &Path, device: Device) {
    one_thread();
    let pure = Arc::new(TabPfnModel::load(path).unwrap());
    let tm: Arc<dyn Forward> = Arc::new(TchModel::load(path, device).unwrap());
    let (x, y, xt) = search_data(5);
    for n_estimators in [1, 8] {
        let cfg = RegressorConfig { n_estimators, ..RegressorConfig::default() };
        let mut a = TabPfnRegressor::new(pure.clone(), cfg.clone());
        let mut b = TabPfnRegressor::with_forward(tm.clone(), cfg);
        a.fit(&x, &y, 15).unwrap();
        b.fit(&x, &y, 15).unwrap();
        let (pa, pb) = (a.predict(&xt).unwrap(), b.predict(&xt).unwrap());
        let scale = pa.mean.iter().map(|v| v.abs()).sum::<f64>() / pa.mean.len() as f64;
        let (mut da, mut dr) = (0f64, 0f64);
        for (&u, &v) in pb.mean.iter().zip(&pa.mean) {
            assert!(u.is_finite());
            da = da.max((u - v).abs());
            dr = dr.max((u - v).abs() / v.abs().max(1e-3 * scale));
        }
        println!(
            "{} on {device:?}: regressor means, {n_estimators} estimator(s), 32+256 rows x 15 features: \
             max abs diff {da:.3e}, max rel diff {dr:.3e}",
            path.display()
        );
        assert!(dr <= 1e-4, "{}: regressor mean rel diff {dr:e} > 1e-4 at n_estimators {n_estimators}", path.display());
    }
}

#[test]
fn logits_tiny() {
    check_logits(&tiny(), Device::Cpu, SHAPES);
}

#[test]
fn logits_tiny_reg() {
    check_logits(&tiny_reg(), Device::Cpu, SHAPES);
}

#[test]
fn logits_full() {
    check_logits(&full(), Device::Cpu, &SHAPES[..4]);
}

#[test]
fn regressor_tiny_reg() {
    check_regressor(&tiny_reg(), Device::Cpu);
}

#[test]
fn regressor_full() {
    check_regressor(&full(), Device::Cpu);
}

/// The pure backend through `with_forward` is the same regressor bit for bit.
#[test]
fn with_forward_pure_is_identical() {
    let pure = Arc::new(TabPfnModel::load(&tiny_reg()).unwrap());
    let (x, y, xt) = search_data(9);
    let mut a = TabPfnRegressor::new(pure.clone(), RegressorConfig::default());
    let mut b = TabPfnRegressor::with_forward(pure as Arc<dyn Forward>, RegressorConfig::default());
    a.fit(&x, &y, 15).unwrap();
    b.fit(&x, &y, 15).unwrap();
    assert_eq!(a.predict(&xt).unwrap(), b.predict(&xt).unwrap());
}

/// Batched members (forward_many) equal the one-by-one forwards.
#[test]
fn batch_equals_single() {
    one_thread();
    let tm = TchModel::load(&tiny_reg(), Device::Cpu).unwrap();
    let ps: Vec<Problem> = (0..3).map(|k| problem(40 + k, 12, 7, 6, k == 1)).collect();
    let inputs: Vec<_> = ps
        .iter()
        .map(|p| tabpfn_v2::ForwardInput { x_train: &p.x_train, y_train: &p.y_train, x_test: &p.x_test, n_features: p.f })
        .collect();
    let many = tm.forward_many(&inputs).unwrap();
    for (p, got) in ps.iter().zip(&many) {
        let one = tm.forward(&p.x_train, &p.y_train, &p.x_test, p.f).unwrap();
        let (a, _) = diffs(got, &one);
        assert!(a <= 1e-5, "batched vs single: {a:e}");
    }
}

/// Errors like the pure forward.
#[test]
fn input_errors() {
    let tm = TchModel::load(&tiny(), Device::Cpu).unwrap();
    assert!(tm.forward(&[1.0, 2.0], &[1.0], &[1.0], 0).is_err());
    assert!(tm.forward(&[], &[], &[1.0], 1).is_err());
    assert!(tm.forward(&[1.0, 2.0, 3.0], &[1.0], &[1.0], 2).is_err());
    assert!(tm.forward(&[1.0, 2.0], &[1.0], &[1.0, 2.0, 3.0], 2).is_err());
    assert!(tm.forward(&[1.0, 2.0], &[1.0], &[], 2).unwrap().is_empty());
    assert!(TchModel::load(Path::new("/nonexistent.ckpt"), Device::Cpu).is_err());
}

/// named_tensors gives back the checkpoint's tensors, names and order.
#[test]
fn named_tensors_round_trip() {
    let tm = TchModel::load(&tiny(), Device::Cpu).unwrap();
    let nt = tm.named_tensors();
    let names: Vec<&str> = nt.iter().map(|(n, _, _)| n.as_str()).collect();
    assert_eq!(names.len(), 23);
    assert_eq!(names[0], "encoder.5.layer.weight");
    assert_eq!(names[3], "transformer_encoder.layers.0.self_attn_between_features._w_out");
    assert_eq!(names[21], "criterion.borders");
    assert_eq!(names[22], "criterion.losses_per_bucket");
    for (name, shape, data) in &nt {
        assert_eq!(shape.iter().product::<usize>(), data.len(), "{name}");
    }
    assert_eq!(nt[21].2, tm.borders());
    assert_eq!(nt[4].1, vec![3, 2, 16, 32]);
    // every model tensor is a trainable variable with the official name
    let vars = tm.var_store().variables();
    assert_eq!(vars.len(), 21);
    assert_eq!(vars["transformer_encoder.layers.1.mlp.linear2.weight"].size(), vec![32, 64]);
}

/// A fresh model: official names and shapes, finite logits, gradients reach every weight.
#[test]
fn new_random_trains() {
    one_thread();
    let cfg = tabpfn_v2::TabPfnConfig::small(32, 2, 4, 2, 20).unwrap();
    let tm = TchModel::new_random(&cfg, 3, Device::Cpu).unwrap();
    let again = TchModel::new_random(&cfg, 3, Device::Cpu).unwrap();
    assert_eq!(tm.named_tensors(), again.named_tensors());
    let nt = tm.named_tensors();
    assert_eq!(nt.len(), 23);
    assert_eq!(nt[21].0, "criterion.borders");
    let x = Tensor::randn([2, 10, 5], (Kind::Float, Device::Cpu));
    let y = Tensor::randn([2, 10], (Kind::Float, Device::Cpu));
    let xt = Tensor::randn([2, 6, 5], (Kind::Float, Device::Cpu));
    let out = tm.forward_t(&x, &y, &xt);
    assert_eq!(out.size(), vec![2, 6, 20]);
    let loss = out.log_softmax(-1, Kind::Float).select(2, 3).mean(Kind::Float).neg();
    loss.backward();
    for (name, v) in tm.var_store().variables() {
        let g = v.grad();
        assert!(g.defined(), "{name}: no gradient");
        let gn = g.abs().sum(Kind::Float).double_value(&[]);
        assert!(gn.is_finite(), "{name}: non-finite gradient");
        // zero-initialised outputs still get gradients
        if name.ends_with("_w_out") || name.ends_with("linear2.weight") || name.starts_with("decoder") {
            assert!(gn > 0.0, "{name}: zero gradient");
        }
    }
}

#[test]
#[ignore = "needs a CUDA GPU: scripts/gpu_check.sh runs it"]
fn cuda_logits_tiny_reg() {
    check_logits(&tiny_reg(), cuda(), SHAPES);
}

#[test]
#[ignore = "needs a CUDA GPU: scripts/gpu_check.sh runs it"]
fn cuda_logits_full() {
    check_logits(&full(), cuda(), &SHAPES[..4]);
}

#[test]
#[ignore = "needs a CUDA GPU: scripts/gpu_check.sh runs it"]
fn cuda_regressor_tiny_reg() {
    check_regressor(&tiny_reg(), cuda());
}

#[test]
#[ignore = "needs a CUDA GPU: scripts/gpu_check.sh runs it"]
fn cuda_regressor_full() {
    check_regressor(&full(), cuda());
}

/// What `unsafe impl Sync for TchModel` allows: one model read by several threads at once.
/// Four threads, released together by a barrier, run forwards on one `&TchModel` (through the
/// plain call and through `Arc<dyn Forward>` clones, the way an agent's regressor holds it)
/// and get, bit for bit, what the same forwards give one at a time (a forward that wrote to
/// shared state would show here as logits that differ). `make test-tch` runs it.
#[test]
fn shared_by_threads() {
    one_thread();
    let tm = Arc::new(TchModel::load(&tiny_reg(), Device::Cpu).unwrap());
    let ps: Vec<Problem> = (0..8).map(|k| problem(70 + k, 20 + k as usize, 9, 5, k % 3 == 1)).collect();
    let want: Vec<Vec<f32>> = ps.iter().map(|p| tm.forward(&p.x_train, &p.y_train, &p.x_test, p.f).unwrap()).collect();
    let threads = 4;
    let barrier = std::sync::Barrier::new(threads);
    let got: Vec<Vec<(usize, Vec<f32>)>> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads)
            .map(|t| {
                let (tm, ps, barrier) = (&tm, &ps, &barrier);
                let dynamic: Arc<dyn Forward> = tm.clone();
                s.spawn(move || {
                    barrier.wait();
                    (0..24)
                        .map(|rep| {
                            let k = (t * 3 + rep) % ps.len();
                            let p = &ps[k];
                            let out = if rep % 2 == 0 {
                                tm.forward(&p.x_train, &p.y_train, &p.x_test, p.f)
                            } else {
                                dynamic.forward(&p.x_train, &p.y_train, &p.x_test, p.f)
                            };
                            (k, out.unwrap())
                        })
                        .collect()
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    let mut n = 0;
    for (t, outs) in got.iter().enumerate() {
        for (k, logits) in outs {
            assert!(logits == &want[*k], "thread {t}, problem {k}: concurrent logits differ from the sequential ones");
            n += 1;
        }
    }
    assert_eq!(n, threads * 24);
}
