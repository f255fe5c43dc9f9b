//! Attention and layer-norm kernels of the forward pass. The dispatched functions run a
//! copy compiled for AVX-512 or AVX2+FMA when the CPU supports it (same math, wider
//! vectors; products are accumulated with fused multiply-adds, `mul_add`, on every path,
//! so every path gives the same bits).
//!
//! All three attentions (between features, among the train rows, test rows to train rows)
//! go through one kernel, [`attend_batch`]: a batch of queries against one head's keys,
//! held transposed in a zero-padded tile ([`key_pad`] columns), and its values. Head sizes
//! are small (12 for the shipped PFN, 32 for the full-size model) and so are the key
//! counts (9 tokens, 32 train rows), so the kernel keeps several queries' scores in vector
//! registers, one lane per key, instead of one dot product per key.

use super::Dims;
use crate::simd::{dispatch, exp, sum8, Level};

dispatch!(layer_norm, layer_norm_imp, (x: &mut [f32], e: usize));

/// Key tile widths with a compiled kernel; `n` keys are padded to the next one.
const PADS: [usize; 6] = [8, 16, 24, 32, 48, 64];

/// Columns of the transposed key tile for `n` keys: the next width in [`PADS`], or `n`
/// rounded up to 8 beyond (the generic loop then reads the first `n`).
pub(super) fn key_pad(n: usize) -> usize {
    PADS.iter().copied().find(|&p| p >= n).unwrap_or(n.div_ceil(8) * 8)
}

/// Floats of scratch that [`feature_attention`], [`item_attention_train`] and
/// [`item_attention_column`] need for up to `keys` keys and head size `d`.
pub(super) fn scratch_len(keys: usize, d: usize) -> usize {
    (d + 1) * key_pad(keys)
}

/// One head's softmax attention for `nq` queries over `n` keys.
pub(crate) struct Batch<'a> {
    /// Keys transposed: `d` rows of [`key_pad`]`(n)` floats, zero beyond `n`.
    pub kt: &'a [f32],
    /// Value of key `u` at `v[v0 + u * vs..][..d]`.
    pub v: &'a [f32],
    pub v0: usize,
    pub vs: usize,
    pub n: usize,
    pub d: usize,
    /// Query `j` at `q[q0 + j * qs..][..d]`; its output goes to `out[o0 + j * os..][..d]`.
    pub q: &'a [f32],
    pub q0: usize,
    pub qs: usize,
    pub nq: usize,
    pub o0: usize,
    pub os: usize,
}

/// Softmax attention of one batch: the x86 kernels ([`x86`]) for the head sizes and key
/// counts in their table, else [`attend_generic`]; all give the same bits.
///
/// Reproduces `torch.nn.functional.scaled_dot_product_attention` for one head (no mask, scale
/// `1/sqrt(d)`) as `MultiHeadAttention.compute_attention_heads` calls it (tabpfn 2.2.1, torch 2.x CPU;
/// f32, not bit-identical to torch's kernel).
pub(crate) fn attend_batch(b: &Batch, out: &mut [f32], scores: &mut [f32]) {
    let (n, d, np) = (b.n, b.d, key_pad(b.n));
    if b.nq == 0 || n == 0 {
        return;
    }
    // The x86 kernels read through raw pointers: every access is checked here once.
    assert!(b.kt.len() >= d * np, "attention: key tile too short");
    assert!(b.v.len() >= b.v0 + (n - 1) * b.vs + d, "attention: values too short");
    assert!(b.q.len() >= b.q0 + (b.nq - 1) * b.qs + d, "attention: queries too short");
    assert!(out.len() >= b.o0 + (b.nq - 1) * b.os + d, "attention: output too short");
    assert!(scores.len() >= np, "attention: scratch too short");
    #[cfg(target_arch = "x86_64")]
    match crate::simd::level() {
        // The AVX2 kernel on AVX-512 CPUs too: the same kernel compiled for AVX-512 (more
        // queries per block, or the same) measured 40% slower on a Xeon (14.8 vs 10.4 ms per
        // screening call, bench/RESULTS.md), the 8-lane tiles gain nothing from it.
        // SAFETY: the CPU features were detected at run time; the bounds were checked above.
        Level::Avx512 | Level::Avx2 => return unsafe { x86::attend_avx2(b, out, scores) },
        Level::Portable => {}
    }
    attend_generic(b, out, scores)
}

/// [`attend_batch`] for any head size and key count, one query at a time: scores for all
/// `key_pad(n)` lanes of the key tile (vectors over the keys), the padding lanes masked
/// out, softmax, then `P V`. The same operations in the same order as the x86 kernels.
/// `scores` holds `key_pad(n)` floats.
#[inline(always)]
fn attend_generic(b: &Batch, out: &mut [f32], scores: &mut [f32]) {
    let (n, d, np) = (b.n, b.d, key_pad(b.n));
    let scale = 1.0 / (d as f32).sqrt();
    let s = &mut scores[..np];
    for j in 0..b.nq {
        let q = &b.q[b.q0 + j * b.qs..b.q0 + j * b.qs + d];
        s.fill(0.0);
        for (dd, &qd) in q.iter().enumerate() {
            let qd = qd * scale;
            for (su, &k) in s.iter_mut().zip(&b.kt[dd * np..(dd + 1) * np]) {
                *su = qd.mul_add(k, *su);
            }
        }
        for su in s[n..].iter_mut() {
            *su = f32::NEG_INFINITY;
        }
        let inv = softmax_padded(s, n);
        let o = &mut out[b.o0 + j * b.os..b.o0 + j * b.os + d];
        o.fill(0.0);
        for (u, &p) in s[..n].iter().enumerate() {
            for (oj, &vj) in o.iter_mut().zip(&b.v[b.v0 + u * b.vs..b.v0 + u * b.vs + d]) {
                *oj = p.mul_add(vj, *oj);
            }
        }
        for oj in o.iter_mut() {
            *oj *= inv;
        }
    }
}

/// Softmax numerators of scores padded to a multiple of 8 lanes (lanes `n..` hold -inf
/// and become exactly 0); returns 1 / their sum. The sum runs lane-wise over chunks of 8,
/// then as the tree [`hsum8`] (what a vector unit computes cheaply, and the x86 kernels do).
#[inline(always)]
fn softmax_padded(s: &mut [f32], n: usize) -> f32 {
    let mut mx = [f32::NEG_INFINITY; 8];
    for c in s.chunks_exact(8) {
        for i in 0..8 {
            mx[i] = if c[i] > mx[i] { c[i] } else { mx[i] };
        }
    }
    let m = mx.iter().fold(f32::NEG_INFINITY, |a, &b| if b > a { b } else { a });
    let mut acc = [0f32; 8];
    for (c, chunk) in s.chunks_exact_mut(8).enumerate() {
        for i in 0..8 {
            let keep = if 8 * c + i < n { 1.0 } else { 0.0 };
            chunk[i] = exp(chunk[i] - m) * keep;
            acc[i] += chunk[i];
        }
    }
    1.0 / hsum8(&acc)
}

/// `((a0 + a4) + (a2 + a6)) + ((a1 + a5) + (a3 + a7))`.
#[inline(always)]
fn hsum8(a: &[f32; 8]) -> f32 {
    ((a[0] + a[4]) + (a[2] + a[6])) + ((a[1] + a[5]) + (a[3] + a[7]))
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::{attend_generic, key_pad, Batch};
    use std::arch::x86_64::*;

    /// Queries per block: as many as keep their score accumulators (`nv` vectors, one lane
    /// per key) and output accumulators (`dv` vectors) within `budget` registers, so that
    /// both phases run as independent FMA chains without spills.
    const fn queries_per_block(dv: usize, nv: usize, budget: usize) -> usize {
        let w = if nv > dv { nv } else { dv };
        let q = budget / w;
        if q == 0 {
            1
        } else if q > 8 {
            8
        } else {
            q
        }
    }

    macro_rules! table {
        ($b:ident, $out:ident, $scores:ident, $budget:literal) => {
            table!(@go $b, $out, $scores, $budget,
                (12, 8), (12, 16), (12, 24), (12, 32), (12, 48), (12, 64),
                (16, 8), (16, 16), (16, 24), (16, 32), (16, 48), (16, 64),
                (32, 8), (32, 16), (32, 24), (32, 32), (32, 48), (32, 64))
        };
        (@go $b:ident, $out:ident, $scores:ident, $budget:literal, $(($d:literal, $np:literal)),*) => {
            match ($b.d, key_pad($b.n)) {
                $(($d, $np) => tiles::<$d, { $d / 8 + ($d % 8 != 0) as usize }, $np, { $np / 8 },
                    { queries_per_block($d / 8 + ($d % 8 != 0) as usize, $np / 8, $budget) }>($b, $out),)*
                _ => attend_generic($b, $out, $scores),
            }
        };
    }

    /// Safety: AVX2 and FMA available; `super::attend_batch`'s bounds checks passed.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn attend_avx2(b: &Batch, out: &mut [f32], scores: &mut [f32]) {
        table!(b, out, scores, 8)
    }

    /// Mask of the first `k` of 8 lanes (for loads and stores of a head-size tail).
    #[inline(always)]
    unsafe fn lanes(k: usize) -> __m256i {
        let idx = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
        _mm256_cmpgt_epi32(_mm256_set1_epi32(k as i32), idx)
    }

    /// `crate::simd::exp` on 8 lanes, operation for operation (so the same bits).
    // Cephes' expf coefficients as published (each literal rounds to the f32 it denotes).
    #[allow(clippy::excessive_precision)]
    #[inline(always)]
    unsafe fn exp8(x: __m256) -> __m256 {
        let x = _mm256_min_ps(_mm256_max_ps(x, _mm256_set1_ps(-87.0)), _mm256_set1_ps(88.0));
        let big = _mm256_set1_ps(12582912.0);
        let fx = _mm256_add_ps(_mm256_mul_ps(x, _mm256_set1_ps(std::f32::consts::LOG2_E)), big);
        let n = _mm256_sub_ps(fx, big);
        let ni = _mm256_sub_epi32(_mm256_castps_si256(fx), _mm256_set1_epi32(0x4B40_0000));
        let r = _mm256_sub_ps(
            _mm256_sub_ps(x, _mm256_mul_ps(n, _mm256_set1_ps(0.693_359_4))),
            _mm256_mul_ps(n, _mm256_set1_ps(-2.121_944_4e-4)),
        );
        let c = |v: f32| _mm256_set1_ps(v);
        let mut p = _mm256_add_ps(_mm256_mul_ps(c(1.987_569_1e-4), r), c(1.398_199_9e-3));
        p = _mm256_add_ps(_mm256_mul_ps(p, r), c(8.333_452e-3));
        p = _mm256_add_ps(_mm256_mul_ps(p, r), c(4.166_579_6e-2));
        p = _mm256_add_ps(_mm256_mul_ps(p, r), c(1.666_666_5e-1));
        p = _mm256_add_ps(_mm256_mul_ps(p, r), c(5.000_000_1e-1));
        let y = _mm256_add_ps(_mm256_add_ps(_mm256_mul_ps(_mm256_mul_ps(p, r), r), r), c(1.0));
        let scale = _mm256_slli_epi32::<23>(_mm256_add_epi32(ni, _mm256_set1_epi32(127)));
        _mm256_mul_ps(y, _mm256_castsi256_ps(scale))
    }

    /// `attend_generic` for head size `D` (`DV` vectors of 8), `n <= NP` keys (`NV`
    /// vectors), `QB` queries at a time: each scaled query element is broadcast against a
    /// row of the key tile (all keys per FMA); the values sit in a zero-padded tile of
    /// whole vectors so that `P V` needs no tail handling.
    // The loop indices address several tiles at once (queries, accumulators, key and value
    // vectors, output offsets) in fixed-size unrolled loops; iterators would hide that.
    #[allow(clippy::needless_range_loop)]
    #[inline(always)]
    unsafe fn tiles<const D: usize, const DV: usize, const NP: usize, const NV: usize, const QB: usize>(b: &Batch, out: &mut [f32]) {
        let n = b.n;
        let scale = 1.0 / (D as f32).sqrt();
        let tail = lanes(D % 8);
        let mut vt = [[_mm256_setzero_ps(); DV]; NP];
        for (u, row) in vt.iter_mut().enumerate().take(n) {
            let src = b.v.as_ptr().add(b.v0 + u * b.vs);
            for (x, r) in row.iter_mut().enumerate() {
                *r = if 8 * x + 8 <= D { _mm256_loadu_ps(src.add(8 * x)) } else { _mm256_maskload_ps(src.add(8 * x), tail) };
            }
        }
        // Lanes of real keys; the padding lanes get score -inf and probability exactly 0.
        let mut valid = [_mm256_setzero_ps(); NV];
        let mut keep = [_mm256_setzero_ps(); NV];
        for c in 0..NV {
            valid[c] = _mm256_castsi256_ps(lanes(n.saturating_sub(8 * c).min(8)));
            keep[c] = _mm256_and_ps(_mm256_set1_ps(1.0), valid[c]);
        }
        let ninf = _mm256_set1_ps(f32::NEG_INFINITY);
        let kt = b.kt.as_ptr();
        let mut p = [[0f32; NP]; QB];
        let mut j = 0;
        while j < b.nq {
            let nb = (b.nq - j).min(QB);
            let mut qs = [[0f32; D]; QB];
            for (jj, qv) in qs.iter_mut().enumerate() {
                // A short last block repeats its last query (computed, not stored).
                let src = b.q.as_ptr().add(b.q0 + (j + jj.min(nb - 1)) * b.qs);
                for (x, v) in qv.iter_mut().enumerate() {
                    *v = *src.add(x) * scale;
                }
            }
            let mut acc = [[_mm256_setzero_ps(); NV]; QB];
            for dd in 0..D {
                let mut k = [_mm256_setzero_ps(); NV];
                for (c, kv) in k.iter_mut().enumerate() {
                    *kv = _mm256_loadu_ps(kt.add(dd * NP + 8 * c));
                }
                for jj in 0..QB {
                    let qv = _mm256_set1_ps(qs[jj][dd]);
                    for c in 0..NV {
                        acc[jj][c] = _mm256_fmadd_ps(qv, k[c], acc[jj][c]);
                    }
                }
            }
            let mut inv = [0f32; QB];
            for jj in 0..QB {
                let mut mx = _mm256_set1_ps(f32::NEG_INFINITY);
                for c in 0..NV {
                    acc[jj][c] = _mm256_blendv_ps(ninf, acc[jj][c], valid[c]);
                    mx = _mm256_max_ps(acc[jj][c], mx);
                }
                // The maximum does not depend on the order of the comparisons.
                let h = _mm_max_ps(_mm256_castps256_ps128(mx), _mm256_extractf128_ps::<1>(mx));
                let h = _mm_max_ps(h, _mm_movehl_ps(h, h));
                let h = _mm_max_ss(h, _mm_movehdup_ps(h));
                let mv = _mm256_broadcastss_ps(h);
                let mut sum = _mm256_setzero_ps();
                for c in 0..NV {
                    let e = _mm256_mul_ps(exp8(_mm256_sub_ps(acc[jj][c], mv)), keep[c]);
                    sum = _mm256_add_ps(sum, e);
                    _mm256_storeu_ps(p[jj].as_mut_ptr().add(8 * c), e);
                }
                // `super::hsum8`, as vector operations.
                let h = _mm_add_ps(_mm256_castps256_ps128(sum), _mm256_extractf128_ps::<1>(sum));
                let h = _mm_add_ps(h, _mm_movehl_ps(h, h));
                let h = _mm_add_ss(h, _mm_movehdup_ps(h));
                inv[jj] = 1.0 / _mm_cvtss_f32(h);
            }
            let mut o = [[_mm256_setzero_ps(); DV]; QB];
            for (u, vv) in vt.iter().enumerate().take(n) {
                for jj in 0..QB {
                    let pv = _mm256_set1_ps(p[jj][u]);
                    for x in 0..DV {
                        o[jj][x] = _mm256_fmadd_ps(pv, vv[x], o[jj][x]);
                    }
                }
            }
            for jj in 0..nb {
                let dst = out.as_mut_ptr().add(b.o0 + (j + jj) * b.os);
                let iv = _mm256_set1_ps(inv[jj]);
                for x in 0..DV {
                    let v = _mm256_mul_ps(o[jj][x], iv);
                    if 8 * x + 8 <= D {
                        _mm256_storeu_ps(dst.add(8 * x), v);
                    } else {
                        _mm256_maskstore_ps(dst.add(8 * x), tail, v);
                    }
                }
            }
            j += nb;
        }
    }
}

/// Copies `n` keys (key `u` at `src[k0 + u * ks..][..d]`) into `kt` transposed, `d` rows of
/// `key_pad(n)` floats, zero-padded.
pub(super) fn transpose_keys(kt: &mut [f32], src: &[f32], k0: usize, ks: usize, n: usize, d: usize) {
    let np = key_pad(n);
    let kt = &mut kt[..d * np];
    for dd in 0..d {
        kt[dd * np + n..(dd + 1) * np].fill(0.0);
    }
    for u in 0..n {
        let k = &src[k0 + u * ks..k0 + u * ks + d];
        for (dd, &x) in k.iter().enumerate() {
            kt[dd * np + u] = x;
        }
    }
}

/// Test-row item attention for one token column: for each of `rows` rows (stride `rs`,
/// the column's E values at `off0`) and head, `softmax(q_h K0^T / sqrt(d)) V0` over the
/// `n` train rows' head-0 keys and values (every head attends to head 0's), stored in
/// `kvcol` as the key tile (`d x key_pad(n)`) then the values (`n x d`).
///
/// Reproduces `torch.nn.functional.scaled_dot_product_attention` as
/// `MultiHeadAttention.compute_attention_heads` calls it for the test rows, keys/values of head 0 broadcast
/// to all heads (tabpfn 2.2.1, torch 2.x CPU; f32, not bit-identical to torch's kernel).
#[allow(clippy::too_many_arguments)]
pub(super) fn item_attention_column(
    q: &[f32],
    att: &mut [f32],
    rows: usize,
    rs: usize,
    off0: usize,
    h: usize,
    d: usize,
    kvcol: &[f32],
    n: usize,
    scores: &mut [f32],
) {
    let (kt, v) = kvcol.split_at(d * key_pad(n));
    for hh in 0..h {
        let b = Batch { kt, v, v0: 0, vs: d, n, d, q, q0: off0 + hh * d, qs: rs, nq: rows, o0: off0 + hh * d, os: rs };
        attend_batch(&b, att, scores);
    }
}

/// Reproduces `torch.nn.functional.layer_norm` (eps 1e-5, no affine) as
/// `tabpfn.architectures.base.layer.LayerNorm.forward` runs it (tabpfn 2.2.1, torch 2.x CPU).
#[inline(always)]
fn layer_norm_imp(x: &mut [f32], e: usize) {
    let inv = 1.0 / e as f32;
    for row in x.chunks_exact_mut(e) {
        let mean = sum8(row) * inv;
        let mut acc = [0f32; 8];
        let mut it = row.chunks_exact(8);
        for c in &mut it {
            for i in 0..8 {
                let dv = c[i] - mean;
                acc[i] += dv * dv;
            }
        }
        let mut var: f32 = it.remainder().iter().map(|v| (v - mean) * (v - mean)).sum();
        for a in acc {
            var += a;
        }
        let rstd = 1.0 / (var * inv + 1e-5).sqrt();
        for v in row.iter_mut() {
            *v = (*v - mean) * rstd;
        }
    }
}

/// Feature attention within each row: queries are tokens `q0..q0+nq` of each row
/// (outputs written compactly, row-major rows x nq x E), keys/values all T tokens.
///
/// Reproduces `torch.nn.functional.scaled_dot_product_attention` as
/// `MultiHeadAttention.compute_attention_heads` calls it for `self_attn_between_features` (tabpfn 2.2.1,
/// torch 2.x CPU).
#[allow(clippy::too_many_arguments)]
pub(super) fn feature_attention(qkv: &[f32], att: &mut [f32], dm: &Dims, rows: usize, q0: usize, nq: usize, scratch: &mut [f32]) {
    let Dims { e, h, d, t, .. } = *dm;
    let (kt, scores) = scratch.split_at_mut(d * key_pad(t));
    for r in 0..rows {
        let base = &qkv[r * t * 3 * e..(r + 1) * t * 3 * e];
        for hh in 0..h {
            transpose_keys(kt, base, e + hh * d, 3 * e, t, d);
            let b = Batch {
                kt,
                v: base,
                v0: 2 * e + hh * d,
                vs: 3 * e,
                n: t,
                d,
                q: base,
                q0: q0 * 3 * e + hh * d,
                qs: 3 * e,
                nq,
                o0: r * nq * e + hh * d,
                os: e,
            };
            attend_batch(&b, att, scores);
        }
    }
}

/// Item attention among the `n` train rows, per token column and head.
///
/// Reproduces `torch.nn.functional.scaled_dot_product_attention` as
/// `MultiHeadAttention.compute_attention_heads` calls it for `self_attn_between_items` on the train rows
/// (tabpfn 2.2.1, torch 2.x CPU).
pub(super) fn item_attention_train(qkv: &[f32], att: &mut [f32], dm: &Dims, n: usize, scratch: &mut [f32]) {
    let Dims { e, h, d, t, .. } = *dm;
    let (kt, scores) = scratch.split_at_mut(d * key_pad(n));
    for col in 0..t {
        for hh in 0..h {
            transpose_keys(kt, qkv, col * 3 * e + e + hh * d, t * 3 * e, n, d);
            let b = Batch {
                kt,
                v: qkv,
                v0: col * 3 * e + 2 * e + hh * d,
                vs: t * 3 * e,
                n,
                d,
                q: qkv,
                q0: col * 3 * e + hh * d,
                qs: t * 3 * e,
                nq: n,
                o0: col * e + hh * d,
                os: t * e,
            };
            attend_batch(&b, att, scores);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::{attend_batch, key_pad, transpose_keys, Batch};
    use crate::simd::{level, with_level, Level};

    /// A small deterministic generator (the tests must not depend on a crate's RNG stream).
    struct Lcg(u64);
    impl Lcg {
        fn next(&mut self) -> f32 {
            self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((self.0 >> 40) as f32 / (1u64 << 24) as f32) * 4.0 - 2.0
        }
    }

    /// Attention of queries `q` (nq x d) over keys `k` and values `v` (n x d) in f64.
    fn reference(q: &[f32], k: &[f32], v: &[f32], n: usize, d: usize) -> Vec<f64> {
        let scale = 1.0 / (d as f64).sqrt();
        let mut out = Vec::new();
        for qj in q.chunks_exact(d) {
            let s: Vec<f64> =
                (0..n).map(|u| (0..d).map(|x| qj[x] as f64 * k[u * d + x] as f64).sum::<f64>() * scale).collect();
            let m = s.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
            let e: Vec<f64> = s.iter().map(|x| (x - m).exp()).collect();
            let z: f64 = e.iter().sum();
            for x in 0..d {
                out.push((0..n).map(|u| e[u] * v[u * d + x] as f64).sum::<f64>() / z);
            }
        }
        out
    }

    fn run(cap: Level, q: &[f32], k: &[f32], v: &[f32], n: usize, d: usize, nq: usize) -> Vec<f32> {
        let mut kt = vec![f32::NAN; d * key_pad(n)];
        transpose_keys(&mut kt, k, 0, d, n, d);
        // Strided output with sentinels between rows: nothing outside a row's d floats is written.
        let os = d + 3;
        let mut out = vec![-7.5f32; nq * os];
        let mut scores = vec![0f32; super::scratch_len(n, d)];
        let b = Batch { kt: &kt, v, v0: 0, vs: d, n, d, q, q0: 0, qs: d, nq, o0: 0, os };
        with_level(cap, || attend_batch(&b, &mut out, &mut scores));
        for j in 0..nq {
            assert!(out[j * os + d..(j + 1) * os].iter().all(|&x| x == -7.5), "wrote past row {j}");
        }
        out.chunks_exact(os).flat_map(|r| r[..d].to_vec()).collect()
    }

    /// Every dispatched path (AVX-512, AVX2, portable) gives the same bits, for the head
    /// sizes and key counts with a compiled tile kernel and for others (the generic loop),
    /// and all are close to an f64 reference.
    #[test]
    fn attention_paths_agree_bit_for_bit_and_with_f64() {
        let mut rng = Lcg(7);
        let levels: Vec<Level> = [Level::Portable, Level::Avx2, Level::Avx512].into_iter().filter(|&l| l <= level()).collect();
        for &d in &[12usize, 16, 32, 5, 20] {
            for &n in &[1usize, 3, 8, 9, 16, 17, 31, 32, 33, 48, 64, 65, 100] {
                for &nq in &[1usize, 2, 7, 19] {
                    let q: Vec<f32> = (0..nq * d).map(|_| rng.next()).collect();
                    let k: Vec<f32> = (0..n * d).map(|_| rng.next()).collect();
                    let v: Vec<f32> = (0..n * d).map(|_| rng.next()).collect();
                    let want = reference(&q, &k, &v, n, d);
                    let base = run(Level::Portable, &q, &k, &v, n, d, nq);
                    for (i, (&a, &w)) in base.iter().zip(&want).enumerate() {
                        assert!((a as f64 - w).abs() < 1e-5, "d={d} n={n} nq={nq} [{i}]: {a} vs {w}");
                    }
                    for &l in &levels {
                        let got = run(l, &q, &k, &v, n, d, nq);
                        let same = got.iter().zip(&base).all(|(a, b)| a.to_bits() == b.to_bits());
                        assert!(same, "{l:?} differs from the portable path at d={d} n={n} nq={nq}");
                    }
                }
            }
        }
        eprintln!("attention paths checked: {levels:?}");
    }
}
