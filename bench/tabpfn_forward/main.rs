//! Benchmark: one TabPFN v2 member forward (the model part of the regressor benchmark),
//! full-size random checkpoint, 32 train + 256 test rows, 35 features, 1 thread.
//! The same problem is timed with the official torch model by `official.py` (same
//! directory); see README.md for the commands.
//!
//!     cargo bench --bench tabpfn_forward -- CKPT [REPEATS]

use std::time::Instant;

/// CPU time of this thread in seconds (robust against other processes on a busy machine).
fn thread_cpu() -> f64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes into the valid timespec we pass.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}
use tfms3::tabpfn::TabPfnModel;

/// Deterministic input shared with official.py: x[i] = sin(0.37 i) * (1 + (i % 7)),
/// 5% NaN at i % 20 == 3; y[i] = cos(0.11 i).
pub fn problem(n_train: usize, n_test: usize, f: usize) -> (Vec<f32>, Vec<f32>) {
    let x = (0..(n_train + n_test) * f)
        .map(|i| if i % 20 == 3 { f32::NAN } else { ((0.37 * i as f64).sin() * (1 + i % 7) as f64) as f32 })
        .collect();
    let y = (0..n_train).map(|i| (0.11 * i as f64).cos() as f32).collect();
    (x, y)
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).filter(|a| a != "--bench").collect();
    let ckpt = args.first().cloned().unwrap_or_else(|| "build/tabpfn-full/full.ckpt".into());
    let repeats: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(5);
    if args.get(2).map(String::as_str) == Some("predict") {
        return predict_bench(&ckpt, repeats);
    }
    let t0 = Instant::now();
    let model = TabPfnModel::load(std::path::Path::new(&ckpt)).unwrap_or_else(|e| panic!("{e}"));
    let load = t0.elapsed();
    let (n_train, n_test, f) = (32, 256, 35);
    let (x, y) = problem(n_train, n_test, f);
    let (xtr, xte) = x.split_at(n_train * f);
    let _ = model.forward(xtr, &y, xte, f).unwrap(); // warm-up
    let mut times = Vec::new();
    let mut cpu = Vec::new();
    let mut checksum = 0f64;
    for _ in 0..repeats {
        let t = Instant::now();
        let c = thread_cpu();
        let out = model.forward(xtr, &y, xte, f).unwrap();
        cpu.push(thread_cpu() - c);
        times.push(t.elapsed().as_secs_f64());
        checksum = out.iter().map(|&v| v as f64).sum();
    }
    times.sort_by(|a, b| a.partial_cmp(b).unwrap());
    cpu.sort_by(|a, b| a.partial_cmp(b).unwrap());
    println!(
        "rust tabpfn member forward: 32+256 rows, 35 features, 1 thread: wall median {:.1} ms, min {:.1} ms; \
         thread CPU median {:.1} ms, min {:.1} ms ({repeats} runs; load {:.0} ms; logit sum {checksum:.4})",
        times[times.len() / 2] * 1e3,
        times[0] * 1e3,
        cpu[cpu.len() / 2] * 1e3,
        cpu[0] * 1e3,
        load.as_secs_f64() * 1e3
    );
}

/// Full regressor fit + predict (8 members, default settings), 15 raw features
/// (-> 35 model features for the quantile members), 32 train + 256 test rows.
fn predict_bench(ckpt: &str, repeats: usize) {
    use std::sync::Arc;
    use tfms3::tabpfn::regressor::{RegressorConfig, TabPfnRegressor};
    let model = Arc::new(TabPfnModel::load(std::path::Path::new(ckpt)).unwrap_or_else(|e| panic!("{e}")));
    let (n_train, n_test, f) = (32, 256, 15);
    let (x, _) = problem(n_train, n_test, f);
    let x: Vec<f64> = x.iter().map(|&v| v as f64).collect();
    let y: Vec<f64> = (0..n_train).map(|i| (0.11 * i as f64).cos() + 0.5 * (0.05 * i as f64)).collect();
    let (xtr, xte) = x.split_at(n_train * f);
    let mut times = Vec::new();
    let mut cpu = Vec::new();
    let mut checksum = 0f64;
    for i in 0..=repeats {
        let t = Instant::now();
        let c = thread_cpu();
        let mut reg = TabPfnRegressor::new(model.clone(), RegressorConfig::default());
        reg.fit(xtr, &y, f).unwrap();
        let out = reg.predict(xte).unwrap();
        if i > 0 {
            cpu.push(thread_cpu() - c);
            times.push(t.elapsed().as_secs_f64());
        }
        checksum = out.mean.iter().sum();
    }
    times.sort_by(|a, b| a.partial_cmp(b).unwrap());
    cpu.sort_by(|a, b| a.partial_cmp(b).unwrap());
    println!(
        "rust tabpfn fit+predict, 8 members, 15 features, 32+256 rows, 1 thread: wall median {:.1} ms, min {:.1} ms; \
         thread CPU median {:.1} ms, min {:.1} ms ({repeats} runs; sum of means {checksum:.5})",
        times[times.len() / 2] * 1e3,
        times[0] * 1e3,
        cpu[cpu.len() / 2] * 1e3,
        cpu[0] * 1e3
    );
}
