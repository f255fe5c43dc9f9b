//! Benchmark of the search-round building blocks (not a test; single thread).
//!
//! `cargo run --release --example bench_search [-- --quick]`
//!
//! * basis: Gram route vs thin SVD for D x Q = 71,942 x 64 (HalfCheetah actor 17-256-256-6),
//!   159,505 x 64 (Humanoid-v5 actor 348-256-256-17) and 300,000 x 64;
//! * GP fit + predict for n = 16..31 context points, r = 15, N = 256 candidates, with smooth
//!   and with pure-noise targets;
//! * one whole tfms3 round (K = T = 16, N = 256, GP) with a free rollout: the search overhead.

use std::time::Instant;
use tfms3::rng::Rng;
use tfms3::search::sampler::{initial_context, GaussianSampler};
use tfms3::search::{run_round, GpSurrogate, SearchParams, Subspace, SubspaceMethod};
use tfms3::surrogate::Surrogate;

/// CPU time of this thread in seconds (CLOCK_THREAD_CPUTIME_ID): on a shared machine this
/// is closer to the quiet-machine wall time than the wall clock is.
fn cpu_s() -> f64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: valid pointer to a timespec; the clock id is a constant supported on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

/// (wall ms, cpu ms) of one call.
fn timed<T>(f: impl FnOnce() -> T) -> (T, f64, f64) {
    let (t, c) = (Instant::now(), cpu_s());
    let x = f();
    (x, t.elapsed().as_secs_f64() * 1e3, (cpu_s() - c) * 1e3)
}

fn min(v: Vec<f64>) -> f64 {
    v.into_iter().fold(f64::INFINITY, f64::min)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[v.len() / 2]
}

fn actor_dim(obs: usize, hidden: &[usize], act: usize) -> usize {
    let mut dims = vec![obs];
    dims.extend_from_slice(hidden);
    dims.push(act);
    dims.windows(2).map(|w| w[0] * w[1] + w[1]).sum()
}

/// The CPU model and the SIMD features the kernels dispatch on (the basis runs its AVX2 + FMA
/// kernels where both are present, else the portable ones).
fn machine() -> String {
    let model = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| s.lines().find(|l| l.starts_with("model name")).and_then(|l| l.split(':').nth(1)).map(|m| m.trim().to_string()))
        .unwrap_or_else(|| "unknown CPU".into());
    #[allow(unused_mut)]
    let mut feats: Vec<&str> = Vec::new();
    #[cfg(target_arch = "x86_64")]
    {
        for (name, on) in [
            ("avx2", std::is_x86_feature_detected!("avx2")),
            ("fma", std::is_x86_feature_detected!("fma")),
            ("avx512f", std::is_x86_feature_detected!("avx512f")),
        ] {
            if on {
                feats.push(name);
            }
        }
    }
    format!("{model}, features [{}], {} cores online", feats.join(" "), std::thread::available_parallelism().map_or(1, |n| n.get()))
}

fn main() {
    let quick = std::env::args().any(|a| a == "--quick");
    let reps = if quick { 1 } else { 5 };
    let q = 64;
    let r = 15;
    println!("# bench_search (single thread; basis: minimum of {reps} runs; GP: median of 5; wall / thread-CPU time)");
    println!("machine: {}", machine());
    let cheetah = actor_dim(17, &[256, 256], 6);
    let humanoid = actor_dim(348, &[256, 256], 17);
    assert_eq!(cheetah, 71_942); // 17*256+256 + 256*256+256 + 256*6+6
    assert_eq!(humanoid, 159_505); // 348*256+256 + 256*256+256 + 256*17+17
    println!("\n## basis, Q = {q}, r = {r}");
    println!("| D | Gram + eigen + MGS: wall / cpu (ms) | thin SVD f64: wall / cpu (ms) | max |A_gram - A_svd| |");
    println!("|---|---|---|---|");
    for (name, d) in [("HalfCheetah", cheetah), ("Humanoid", humanoid), ("300k", 300_000)] {
        let mut rng = Rng::new(1);
        // Gradients with a decaying spectrum plus noise (like a flat-ish real spectrum).
        let k = 24;
        let u: Vec<f32> = (0..d * k).map(|_| rng.normal() as f32).collect();
        let mut g = vec![0.0f32; d * q];
        for c in 0..q {
            let w: Vec<f32> = (0..k).map(|j| rng.normal() as f32 / (1.0 + j as f32)).collect();
            let col = &mut g[c * d..(c + 1) * d];
            for (j, wj) in w.iter().enumerate() {
                for (x, uj) in col.iter_mut().zip(&u[j * d..(j + 1) * d]) {
                    *x += wj * uj;
                }
            }
            for x in col.iter_mut() {
                *x += 0.05 * rng.normal() as f32;
            }
        }
        let (mut tg, mut cg, mut ts, mut cs) = (vec![], vec![], vec![], vec![]);
        let mut a = None;
        let mut b = None;
        for _ in 0..reps {
            let (x, w, c) = timed(|| Subspace::from_matrix(&g, d, q, r, SubspaceMethod::Gram).unwrap());
            a = Some(x);
            tg.push(w);
            cg.push(c);
            let (x, w, c) = timed(|| Subspace::from_matrix(&g, d, q, r, SubspaceMethod::ThinSvd).unwrap());
            b = Some(x);
            ts.push(w);
            cs.push(c);
        }
        let (a, b) = (a.unwrap(), b.unwrap());
        let diff = a.basis().iter().zip(b.basis()).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
        println!("| {d} ({name}) | {:.1} / {:.1} | {:.1} / {:.1} | {diff:.1e} |", min(tg), min(cg), min(ts), min(cs));
    }

    println!("\n## GP (ARD Matern-5/2) fit + predict, r = {r}, N = 256");
    println!("| n | targets | fit: wall / cpu (ms) | predict 256: wall / cpu (ms) |");
    println!("|---|---|---|---|");
    let sampler = GaussianSampler::default();
    let ns: Vec<usize> = if quick { vec![16, 31] } else { vec![16, 20, 24, 28, 31] };
    for &n in &ns {
        for kind in ["smooth", "noise"] {
            let (mut tf, mut cf, mut tp, mut cp) = (vec![], vec![], vec![], vec![]);
            for rep in 0..5 {
                let mut rng = Rng::new(10 + rep);
                let z = initial_context(&sampler, r, n, &mut rng).unwrap();
                let y: Vec<f64> = z
                    .chunks(r)
                    .map(|p| match kind {
                        "smooth" => 1000.0 * (p[0] * 50.0).sin() - 2e5 * p[1] * p[1] + 3000.0,
                        _ => 3000.0 + 500.0 * rng.normal(),
                    })
                    .collect();
                let cand = sampler.sample(&z[r..2 * r], 256, &mut rng).unwrap();
                let mut gp = GpSurrogate::new();
                let ((), w, c) = timed(|| gp.fit(&z, &y, r).unwrap());
                tf.push(w);
                cf.push(c);
                let (p, w, c) = timed(|| gp.predict(&cand).unwrap());
                tp.push(w);
                cp.push(c);
                assert_eq!(p.mean.len(), 256);
            }
            println!("| {n} | {kind} | {:.2} / {:.2} | {:.3} / {:.3} |", median(tf), median(cf), median(tp), median(cp));
        }
    }

    println!("\n## one tfms3 round (K = T = 16, N = 256, GP), D = {cheetah}, free rollout");
    let mut rng = Rng::new(3);
    let g: Vec<f32> = (0..cheetah * q).map(|_| rng.normal() as f32).collect();
    let basis = Subspace::from_matrix(&g, cheetah, q, r, SubspaceMethod::Gram).unwrap();
    let theta = vec![0.0f32; cheetah];
    let mut gp = GpSurrogate::new();
    let (o, w, c) = timed(|| {
        run_round(&SearchParams::default(), &basis, &theta, Some(&mut gp as &mut dyn Surrogate), &mut rng, &mut |t: &[f32]| {
            Ok(-t.iter().take(1000).map(|&x| (x as f64 - 0.003).powi(2)).sum::<f64>())
        })
        .unwrap()
    });
    println!(
        "wall: rollouts (32 x apply + trivial J) {:.1} ms, surrogate (16 fits + predicts) {:.1} ms, basis {:.1} ms; \
         whole round without basis: wall {w:.1} ms, cpu {c:.1} ms",
        o.times.rollouts_s * 1e3,
        o.times.surrogate_s * 1e3,
        o.times.svd_s * 1e3
    );
    if std::env::args().any(|a| a == "--json") {
        println!("{}", o.to_json_line(150_000));
    }
}
