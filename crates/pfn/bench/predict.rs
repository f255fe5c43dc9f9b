//! Benchmark: one screening call of the shipped PFN (fit on 32 context rows + predict 256
//! candidates, 15 features: a paper round's iteration) on one thread, against the full-size
//! TabPFN v2 architecture with the official 8 members when its checkpoint is there
//! (build/tabpfn-full/full.ckpt, random weights: the architecture sets the cost).
//!
//! ```text
//! cargo bench -p tfms3-pfn --bench predict -- [MODEL] [REPEATS] [MEMBERS]
//! ```
//! Prints the CPU and its SIMD features, the median and minimum wall time of fit, predict and
//! both, and the ratio to the full-size model measured in the same run.

use std::sync::Arc;
use std::time::Instant;
use tabpfn_v2::{MemberKinds, RegressorConfig, TabPfnModel, TabPfnRegressor};
use tfms3::rng::Rng;

fn cpu_line() -> String {
    let info = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let model = info.lines().find(|l| l.starts_with("model name")).and_then(|l| l.split(':').nth(1)).unwrap_or("?").trim().to_string();
    let mut feats = Vec::new();
    #[cfg(target_arch = "x86_64")]
    {
        for (name, on) in [
            ("avx2", std::arch::is_x86_feature_detected!("avx2")),
            ("fma", std::arch::is_x86_feature_detected!("fma")),
            ("avx512f", std::arch::is_x86_feature_detected!("avx512f")),
        ] {
            if on {
                feats.push(name);
            }
        }
    }
    // The kernels' path: TABPFN_SIMD=avx2 (or portable) measures a lower one on this CPU.
    format!("{model} [{}], kernels: {}", feats.join(" "), tabpfn_v2::simd_level_name())
}

/// CPU time of the calling thread, in ms (robust against other processes on a busy machine;
/// the wall time is the figure on a quiet one).
fn thread_cpu_ms() -> f64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: a valid out pointer.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    ts.tv_sec as f64 * 1e3 + ts.tv_nsec as f64 * 1e-6
}

/// With `PFN_BENCH_DUMP=<file>`, writes the predictions (mean, median, quantiles per row, one
/// row per line) so that a kernel change can be checked against the previous build's output.
fn dump(out: &tabpfn_v2::RegressorOutput) {
    let Ok(path) = std::env::var("PFN_BENCH_DUMP") else { return };
    let mut s = String::new();
    for i in 0..out.mean.len() {
        s += &format!("{:e} {:e}", out.mean[i], out.median[i]);
        for q in out.quantiles[i] {
            s += &format!(" {q:e}");
        }
        s.push('\n');
    }
    std::fs::write(&path, s).unwrap_or_else(|e| panic!("{path}: {e}"));
    // Only the first (shipped model) call is dumped.
    std::env::remove_var("PFN_BENCH_DUMP");
}

/// Median and minimum of `repeats` timed calls of (fit, predict, fit + predict, fit + predict
/// thread CPU), after one warm-up.
fn time(model: &Arc<TabPfnModel>, members: usize, kinds: MemberKinds, repeats: usize) -> ([f64; 2], [f64; 2], [f64; 2], [f64; 2]) {
    let (n, m, f) = (32, 256, 15);
    let mut rng = Rng::new(3);
    let x: Vec<f64> = (0..(n + m) * f).map(|_| rng.normal() * 0.005).collect();
    let y: Vec<f64> = (0..n).map(|i| 3000.0 + 100.0 * (x[i * f] * 300.0).sin() + 10.0 * rng.normal()).collect();
    let cfg = RegressorConfig { n_estimators: members, n_threads: 1, members: kinds, ..Default::default() };
    let (mut tf, mut tp, mut tt, mut tc) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for i in 0..=repeats {
        let c0 = thread_cpu_ms();
        let t0 = Instant::now();
        let mut r = TabPfnRegressor::new(model.clone(), cfg.clone());
        r.fit(&x[..n * f], &y, f).unwrap();
        let t1 = Instant::now();
        let out = r.predict(&x[n * f..]).unwrap();
        let t2 = Instant::now();
        let c1 = thread_cpu_ms();
        assert_eq!(out.mean.len(), m);
        if i == 0 {
            dump(&out);
        }
        if i > 0 {
            tf.push((t1 - t0).as_secs_f64() * 1e3);
            tp.push((t2 - t1).as_secs_f64() * 1e3);
            tt.push((t2 - t0).as_secs_f64() * 1e3);
            tc.push(c1 - c0);
        }
    }
    let mm = |mut v: Vec<f64>| {
        v.sort_by(|a, b| a.total_cmp(b));
        [v[v.len() / 2], v[0]]
    };
    (mm(tf), mm(tp), mm(tt), mm(tc))
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).filter(|a| a != "--bench").collect();
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    // cargo runs benches in the crate's folder: a relative path is taken from the repository root
    let model_path = args
        .first()
        .map(|a| if std::path::Path::new(a).is_absolute() { a.into() } else { root.join(a) })
        .unwrap_or_else(|| root.join("models/tfms3-pfn-v2.ckpt"));
    let repeats: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(20);
    let members: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(1);
    println!("cpu: {}", cpu_line());
    let model = Arc::new(TabPfnModel::load(&model_path).unwrap_or_else(|e| panic!("{e}")));
    let (f, p, t, c) = time(&model, members, MemberKinds::SafePower, repeats);
    println!(
        "shipped PFN ({}), {members} safepower member(s), 32 + 256 rows, 15 features, 1 thread: fit {:.2} ms, predict {:.2} ms, \
         fit+predict wall median {:.2} ms (min {:.2}), thread CPU median {:.2} ms (min {:.2}) over {repeats} runs",
        model_path.display(), f[0], p[0], t[0], t[1], c[0], c[1]
    );
    let full = root.join("build/tabpfn-full/full.ckpt");
    if full.is_file() {
        let big = Arc::new(TabPfnModel::load(&full).unwrap());
        let (_, _, tb, cb) = time(&big, 8, MemberKinds::Official, 3.min(repeats));
        println!(
            "full-size TabPFN v2 architecture (random weights), 8 members, same problem, 1 thread: fit+predict wall median {:.1} ms \
             (min {:.1}), thread CPU median {:.1} ms; ratio full / shipped: {:.0}x (wall medians), {:.0}x (thread CPU medians)",
            tb[0], tb[1], cb[0], tb[0] / t[0], cb[0] / c[0]
        );
    } else {
        println!("full-size comparison skipped: {} not found (make test-tch creates it)", full.display());
    }
}
