//! Vectorizable f32 helpers shared by the GEMM, the model kernels and the regressor:
//! the run-time CPU dispatch macro, `exp` / `erf` approximations, exact-erf GELU and
//! softmax. Each public function dispatches once to a copy compiled for AVX-512 or
//! AVX2+FMA when the CPU supports it (same math, wider vectors).

/// The widest instruction set the kernels may use on this CPU.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub(crate) enum Level {
    /// The baseline target (no run-time features).
    Portable,
    /// AVX2 + FMA.
    Avx2,
    /// AVX-512F (+ AVX2, FMA).
    Avx512,
}

#[cfg(test)]
thread_local! {
    /// Test-only cap on [`level`], so that the unit tests run the lower paths on a CPU that
    /// has the higher ones (per thread: tests run in parallel).
    static CAP: std::cell::Cell<Level> = const { std::cell::Cell::new(Level::Avx512) };
}

/// Runs `f` with the kernels limited to `cap` on this thread (tests only).
#[cfg(test)]
pub(crate) fn with_level<R>(cap: Level, f: impl FnOnce() -> R) -> R {
    let old = CAP.with(|c| c.replace(cap));
    let r = f();
    CAP.with(|c| c.set(old));
    r
}

/// The instruction set detected at run time, capped by the environment variable
/// `TABPFN_SIMD` (`avx512`, `avx2` or `portable`, read once) and, in tests, by
/// [`with_level`]. The cap lets a benchmark or a user run the AVX2 path on an AVX-512 CPU
/// (every path gives the same bits, so it changes only the speed).
#[inline]
pub(crate) fn level() -> Level {
    #[allow(unused_mut)]
    let mut l = *DETECTED.get_or_init(detect);
    #[cfg(test)]
    {
        l = l.min(CAP.with(|c| c.get()));
    }
    l
}

static DETECTED: std::sync::OnceLock<Level> = std::sync::OnceLock::new();

fn detect() -> Level {
    #[allow(unused_mut)]
    let mut l = Level::Portable;
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx512f") && std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
            l = Level::Avx512;
        } else if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
            l = Level::Avx2;
        }
    }
    match std::env::var("TABPFN_SIMD").as_deref() {
        Ok("portable") => Level::Portable,
        Ok("avx2") => l.min(Level::Avx2),
        _ => l,
    }
}

/// The name of the instruction set the kernels use (for benchmarks' headers).
pub fn simd_level_name() -> &'static str {
    match level() {
        Level::Portable => "portable",
        Level::Avx2 => "avx2+fma",
        Level::Avx512 => "avx512f",
    }
}

/// Defines `pub(crate) fn $name(args)` that calls the `#[inline(always)]` function `$imp`
/// from a copy compiled for AVX-512 or AVX2+FMA when the CPU has them (detected at run
/// time, see [`level`]), else from the baseline target.
macro_rules! dispatch {
    ($name:ident, $imp:ident, ($($a:ident : $t:ty),*)) => {
        pub(crate) fn $name($($a: $t),*) {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,avx2,fma")]
                unsafe fn avx512($($a: $t),*) { $imp($($a),*) }
                #[target_feature(enable = "avx2,fma")]
                unsafe fn avx2($($a: $t),*) { $imp($($a),*) }
                match $crate::simd::level() {
                    // SAFETY: the required CPU features were detected at run time.
                    $crate::simd::Level::Avx512 => return unsafe { avx512($($a),*) },
                    // SAFETY: the required CPU features were detected at run time.
                    $crate::simd::Level::Avx2 => return unsafe { avx2($($a),*) },
                    $crate::simd::Level::Portable => {}
                }
            }
            $imp($($a),*)
        }
    };
}
pub(crate) use dispatch;

dispatch!(gelu, gelu_inline, (x: &mut [f32]));
dispatch!(softmax_rows, softmax_rows_imp, (p: &mut [f32], n: usize));

/// Row-wise softmax of a row-major matrix with rows of length `n`.
///
/// Reproduces `torch.softmax(logits, dim=-1)` (torch 2.x, CPU), f32, as `tabpfn.utils._cdf` applies it.
#[inline(always)]
fn softmax_rows_imp(p: &mut [f32], n: usize) {
    for row in p.chunks_exact_mut(n) {
        let inv = softmax_unnormalized(row);
        for v in row.iter_mut() {
            *v *= inv;
        }
    }
}

/// `exp(x)` for `x <= ~88`, Cephes-style polynomial (relative error ~1e-7),
/// branch-free so that loops over it vectorize.
///
/// Stands in for `torch.exp` inside `torch.softmax` (torch 2.x, CPU) (an approximation, not torch's code).
// Cephes' expf coefficients as published (each literal rounds to the f32 it denotes).
#[allow(clippy::excessive_precision)]
#[inline(always)]
pub(crate) fn exp(x: f32) -> f32 {
    let x = x.clamp(-87.0, 88.0);
    let fx = x * std::f32::consts::LOG2_E + 12582912.0; // round-to-nearest trick
    let n = fx - 12582912.0;
    // The integer n sits in the low mantissa bits of fx (|n| < 2^22); reading it from
    // the bits instead of `n as i32` (a saturating cast) keeps the loop vectorized.
    let ni = (fx.to_bits() as i32).wrapping_sub(0x4B40_0000);
    let r = x - n * 0.693_359_4 - n * -2.121_944_4e-4;
    let p = ((((1.987_569_1e-4 * r + 1.398_199_9e-3) * r + 8.333_452e-3) * r + 4.166_579_6e-2) * r + 1.666_666_5e-1) * r
        + 5.000_000_1e-1;
    let y = p * r * r + r + 1.0;
    y * f32::from_bits((ni.wrapping_add(127) as u32) << 23)
}

/// `erf(x)` by a rational approximation on [-4, 4] (max abs error 3.3e-7, tested).
///
/// Stands in for `torch.erf` (torch 2.x, CPU) (an approximation, not torch's code).
#[inline(always)]
pub(crate) fn erf(x: f32) -> f32 {
    let x = x.clamp(-4.0, 4.0);
    let x2 = x * x;
    let mut p = -2.726_142_3e-10f32;
    p = p * x2 + 2.770_681_4e-8;
    p = p * x2 + -2.101_024e-6;
    p = p * x2 + -5.692_506_4e-5;
    p = p * x2 + -7.349_906_3e-4;
    p = p * x2 + -2.954_6e-3;
    p = p * x2 + -1.609_603_3e-2;
    let mut q = -1.456_607_2e-5f32;
    q = q * x2 + -2.133_740_6e-4;
    q = q * x2 + -1.682_827e-3;
    q = q * x2 + -7.373_329_3e-3;
    q = q * x2 + -1.426_474e-2;
    x * p / q
}

/// Exact-erf GELU in place (inlined into the caller's target-feature context).
///
/// Reproduces `torch.nn.functional.gelu` (`approximate="none"`) (torch 2.x, CPU), as
/// `tabpfn.architectures.base.mlp.MLP._compute` and the decoder call it.
#[inline(always)]
pub(crate) fn gelu_inline(x: &mut [f32]) {
    for v in x.iter_mut() {
        *v = 0.5 * *v * (1.0 + erf(*v * std::f32::consts::FRAC_1_SQRT_2));
    }
}

/// Sum of `x` with 8 independent accumulators (vectorizes; the order is fixed).
#[inline(always)]
pub(crate) fn sum8(x: &[f32]) -> f32 {
    let mut acc = [0f32; 8];
    let mut it = x.chunks_exact(8);
    for c in &mut it {
        for i in 0..8 {
            acc[i] += c[i];
        }
    }
    let mut s: f32 = it.remainder().iter().sum();
    for a in acc {
        s += a;
    }
    s
}

/// Softmax of `s` in place; returns 1 / sum of the exponentials.
///
/// The softmax of `torch.nn.functional.scaled_dot_product_attention` / `torch.softmax` (torch 2.x, CPU).
#[inline(always)]
pub(crate) fn softmax_unnormalized(s: &mut [f32]) -> f32 {
    let mut mx = [f32::NEG_INFINITY; 8];
    let mut it = s.chunks_exact(8);
    for c in &mut it {
        for i in 0..8 {
            mx[i] = mx[i].max(c[i]);
        }
    }
    let mut m = it.remainder().iter().fold(f32::NEG_INFINITY, |a, &b| a.max(b));
    for v in mx {
        m = m.max(v);
    }
    for x in s.iter_mut() {
        *x = exp(*x - m);
    }
    1.0 / sum8(s)
}

#[cfg(test)]
mod tests {

    /// erf by its Taylor series in f64 (accurate to ~1e-12 on [-4, 4]).
    fn erf_ref(x: f64) -> f64 {
        let mut term = x;
        let mut sum = x;
        for n in 1..200 {
            term *= -x * x / n as f64;
            sum += term / (2 * n + 1) as f64;
        }
        sum * 2.0 / std::f64::consts::PI.sqrt()
    }

    #[test]
    fn fast_erf_and_exp_are_accurate() {
        let mut worst_erf = 0f64;
        let mut worst_exp = 0f64;
        for i in -4000..=4000 {
            let x = i as f32 * 1e-3 * 4.5;
            let e = super::erf(x) as f64;
            worst_erf = worst_erf.max((e - erf_ref(x.clamp(-4.0, 4.0) as f64)).abs());
            let y = i as f32 * 0.02;
            let ex = super::exp(y) as f64;
            worst_exp = worst_exp.max(((ex - (y as f64).exp()) / (y as f64).exp()).abs());
        }
        // Measured: 3.3e-7 absolute (a few f32 ulp near |erf| = 1); GELU needs ~1e-6.
        assert!(worst_erf < 5e-7, "erf error {worst_erf}");
        assert!(worst_exp < 3e-7, "exp relative error {worst_exp}");
        assert!((super::erf(10.0) - 1.0).abs() < 5e-7 && (super::erf(-10.0) + 1.0).abs() < 5e-7);
    }
}
