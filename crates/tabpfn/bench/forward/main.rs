//! Benchmark: one TabPFN v2 member forward, or the full regressor fit + predict, on the
//! full-size random checkpoint, 32 train + 256 test rows. The same problems are timed
//! with the official package by `official.py` (same directory); `run.sh` runs both at 1
//! and 2 threads and prints the ratios (see README.md).
//!
//!     cargo bench --bench tabpfn_forward -- CKPT [REPEATS]                  # member forward
//!     cargo bench --bench tabpfn_forward -- CKPT REPEATS predict [THREADS]  # fit + predict
//!     cargo bench --bench tabpfn_forward -- peak                            # f32 FMA peak

use std::time::Instant;

/// CPU time of this thread in seconds (robust against other processes on a busy machine).
fn thread_cpu() -> f64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes into the valid timespec we pass.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}
/// CPU time of the whole process (all threads) in seconds.
fn process_cpu() -> f64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes into the valid timespec we pass.
    unsafe { libc::clock_gettime(libc::CLOCK_PROCESS_CPUTIME_ID, &mut ts) };
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}
use tabpfn_v2::TabPfnModel;

/// The f32 peak of one core, measured: 24 independent AVX-512 FMA chains (the FMA ports'
/// throughput), or 12 AVX2 chains on a CPU without AVX-512; 0 without either.
fn fma_peak_gflops() -> f64 {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::*;
        #[target_feature(enable = "avx512f")]
        unsafe fn chains(iters: usize) -> f32 {
            let mut acc = [_mm512_set1_ps(0.0); 24];
            let a = _mm512_set1_ps(0.999_999);
            let b = _mm512_set1_ps(1e-7);
            for _ in 0..iters {
                for v in acc.iter_mut() {
                    *v = _mm512_fmadd_ps(*v, a, b);
                }
            }
            let mut s = _mm512_set1_ps(0.0);
            for v in acc {
                s = _mm512_add_ps(s, v);
            }
            _mm512_reduce_add_ps(s)
        }
        if std::is_x86_feature_detected!("avx512f") {
            let iters = 20_000_000;
            let mut best = 0f64;
            for _ in 0..3 {
                let t = thread_cpu();
                // SAFETY: AVX-512F was detected at run time.
                let r = unsafe { chains(iters) };
                let dt = thread_cpu() - t;
                std::hint::black_box(r);
                best = best.max((iters * 24 * 32) as f64 / dt / 1e9);
            }
            return best;
        }
        // AVX2 + FMA: 12 independent 8-lane chains (enough for two FMA pipes of latency 5).
        #[target_feature(enable = "avx2,fma")]
        unsafe fn chains2(iters: usize) -> f32 {
            let mut acc = [_mm256_set1_ps(0.0); 12];
            let a = _mm256_set1_ps(0.999_999);
            let b = _mm256_set1_ps(1e-7);
            for _ in 0..iters {
                for v in acc.iter_mut() {
                    *v = _mm256_fmadd_ps(*v, a, b);
                }
            }
            let mut s = _mm256_set1_ps(0.0);
            for v in acc {
                s = _mm256_add_ps(s, v);
            }
            let mut out = [0f32; 8];
            _mm256_storeu_ps(out.as_mut_ptr(), s);
            out.iter().sum()
        }
        if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
            let iters = 20_000_000;
            let mut best = 0f64;
            for _ in 0..3 {
                let t = thread_cpu();
                // SAFETY: AVX2 and FMA were detected at run time.
                let r = unsafe { chains2(iters) };
                let dt = thread_cpu() - t;
                std::hint::black_box(r);
                best = best.max((iters * 12 * 16) as f64 / dt / 1e9);
            }
            return best;
        }
    }
    0.0
}

/// The widest x86 FMA path `fma_peak_gflops` measured.
fn peak_isa() -> &'static str {
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx512f") {
            return "AVX-512";
        }
        if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
            return "AVX2";
        }
    }
    "none"
}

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
    if args.first().map(String::as_str) == Some("peak") {
        println!("f32 FMA peak of one core ({}, measured): {:.1} GFLOP/s", peak_isa(), fma_peak_gflops());
        return;
    }
    let ckpt =
        args.first().cloned().unwrap_or_else(|| concat!(env!("CARGO_MANIFEST_DIR"), "/../../build/tabpfn-full/full.ckpt").into());
    let repeats: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(5);
    if args.get(2).map(String::as_str) == Some("predict") {
        let threads = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(1);
        return predict_bench(&ckpt, repeats, threads);
    }
    if args.get(2).map(String::as_str) == Some("tch") {
        #[cfg(feature = "tch")]
        return tch_bench(&ckpt, repeats, args.get(3).map(String::as_str).unwrap_or("cpu"));
        #[cfg(not(feature = "tch"))]
        panic!("the tch mode needs --features tch");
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
    let gflop = model.forward_flops(n_train, n_test, f) / 1e9;
    println!(
        "rust tabpfn member forward: 32+256 rows, 35 features, 1 thread: wall median {:.1} ms, min {:.1} ms; \
         thread CPU median {:.1} ms, min {:.1} ms ({repeats} runs; load {:.0} ms; logit sum {checksum:.4}; \
         {gflop:.1} GFLOP, {:.1} GFLOP/s at the min CPU time)",
        times[times.len() / 2] * 1e3,
        times[0] * 1e3,
        cpu[cpu.len() / 2] * 1e3,
        cpu[0] * 1e3,
        load.as_secs_f64() * 1e3,
        gflop / cpu[0]
    );
}

/// Full regressor fit + predict (8 members, default settings), 15 raw features
/// (-> 35 model features for the quantile members), 32 train + 256 test rows, on
/// `threads` threads. Reports wall time and process CPU time (all threads).
fn predict_bench(ckpt: &str, repeats: usize, threads: usize) {
    use std::sync::Arc;
    use tabpfn_v2::{RegressorConfig, TabPfnRegressor};
    let model = Arc::new(TabPfnModel::load(std::path::Path::new(ckpt)).unwrap_or_else(|e| panic!("{e}")));
    let (n_train, n_test, f) = (32, 256, 15);
    let (x, _) = problem(n_train, n_test, f);
    let x: Vec<f64> = x.iter().map(|&v| v as f64).collect();
    let y: Vec<f64> = (0..n_train).map(|i| (0.11 * i as f64).cos() + 0.5 * (0.05 * i as f64)).collect();
    let (xtr, xte) = x.split_at(n_train * f);
    let cfg = RegressorConfig { n_threads: threads, ..RegressorConfig::default() };
    let (mut wall, mut cpu) = (Vec::new(), Vec::new());
    let (mut checksum, mut gflop) = (0f64, 0f64);
    let mut fit_wall = f64::MAX;
    for i in 0..=repeats {
        let t = Instant::now();
        let c = process_cpu();
        let mut reg = TabPfnRegressor::new(model.clone(), cfg.clone());
        reg.fit(xtr, &y, f).unwrap();
        let tf = t.elapsed().as_secs_f64();
        let out = reg.predict(xte).unwrap();
        if i > 0 {
            cpu.push(process_cpu() - c);
            wall.push(t.elapsed().as_secs_f64());
            fit_wall = fit_wall.min(tf);
        }
        checksum = out.mean.iter().sum();
        gflop = reg.predict_flops(n_test).unwrap_or(0.0) / 1e9;
    }
    wall.sort_by(|a, b| a.partial_cmp(b).unwrap());
    cpu.sort_by(|a, b| a.partial_cmp(b).unwrap());
    println!(
        "rust tabpfn fit+predict, 8 members, 15 features, 32+256 rows, {threads} thread(s): wall median {:.1} ms, \
         min {:.1} ms; process CPU median {:.1} ms, min {:.1} ms ({repeats} runs; sum of means {checksum:.5}; \
         {gflop:.1} GFLOP, {:.1} GFLOP/s at the min wall time; fit alone {:.1} ms)",
        wall[wall.len() / 2] * 1e3,
        wall[0] * 1e3,
        cpu[cpu.len() / 2] * 1e3,
        cpu[0] * 1e3,
        gflop / wall[0],
        fit_wall * 1e3
    );
}

/// `predict` (after one `fit`) of the default 8-member regressor, 15 raw features, 32 train
/// + 256 test rows: the pure-Rust backend (1 thread) and the libtorch one (`device`, 1
/// libtorch thread on CPU), in the same run; plus the largest difference of their means.
#[cfg(feature = "tch")]
fn tch_bench(ckpt: &str, repeats: usize, device: &str) {
    use std::sync::Arc;
    use tabpfn_v2::torch::TchModel;
    use tabpfn_v2::{Forward, RegressorConfig, TabPfnRegressor};
    tch::set_num_threads(1);
    let dev = tabpfn_v2::torch::device(device).unwrap_or_else(|e| panic!("{e}"));
    let path = std::path::Path::new(ckpt);
    let pure: Arc<dyn Forward> = Arc::new(TabPfnModel::load(path).unwrap_or_else(|e| panic!("{e}")));
    let t0 = Instant::now();
    let tm: Arc<dyn Forward> = Arc::new(TchModel::load(path, dev).unwrap_or_else(|e| panic!("{e}")));
    let load_ms = t0.elapsed().as_secs_f64() * 1e3;
    let (n_train, n_test, f) = (32, 256, 15);
    let (x, _) = problem(n_train, n_test, f);
    let x: Vec<f64> = x.iter().map(|&v| v as f64).collect();
    let y: Vec<f64> = (0..n_train).map(|i| (0.11 * i as f64).cos() + 0.5 * (0.05 * i as f64)).collect();
    let (xtr, xte) = x.split_at(n_train * f);
    let mut means = Vec::new();
    for (name, model) in [("pure-rust", pure), ("tch", tm)] {
        let mut reg = TabPfnRegressor::with_forward(model, RegressorConfig::default());
        reg.fit(xtr, &y, f).unwrap();
        let _ = reg.predict(xte).unwrap(); // warm-up
        let (mut wall, mut cpu) = (Vec::new(), Vec::new());
        let mut out = None;
        for _ in 0..repeats {
            let t = Instant::now();
            let c = process_cpu();
            out = Some(reg.predict(xte).unwrap());
            cpu.push(process_cpu() - c);
            wall.push(t.elapsed().as_secs_f64());
        }
        wall.sort_by(|a, b| a.partial_cmp(b).unwrap());
        cpu.sort_by(|a, b| a.partial_cmp(b).unwrap());
        let dev_name = if name == "tch" { format!("{dev:?}, 1 libtorch thread") } else { "1 thread".into() };
        println!(
            "{name} predict, 8 members, 15 features, 32+256 rows ({dev_name}): wall median {:.1} ms, min {:.1} ms; \
             process CPU median {:.1} ms ({repeats} runs{})",
            wall[wall.len() / 2] * 1e3,
            wall[0] * 1e3,
            cpu[cpu.len() / 2] * 1e3,
            if name == "tch" { format!("; load {load_ms:.0} ms") } else { String::new() }
        );
        means.push(out.unwrap().mean);
    }
    let worst = means[0].iter().zip(&means[1]).map(|(a, b)| (a - b).abs() / a.abs().max(1e-6)).fold(0f64, f64::max);
    println!("max relative difference of the means (tch vs pure): {worst:.3e}");
}
