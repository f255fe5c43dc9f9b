//! Single-threaded f32 GEMM for the TabPFN model's token-wise linear maps:
//! `C (+)= A · B` with `A` the activations (row-major, any row stride) and `B` a weight
//! matrix packed once, when the model is loaded, into panels of [`NR`] columns.
//!
//! The weights never change, so packing them once (instead of on every call, as a general
//! GEMM must) and fixing the panel width lets the inner kernel run near the FMA peak
//! (~80% on hot caches here): per step of `k` it loads two vectors of `B` and broadcasts
//! [`MR`] values of `A` into `2·MR` fused multiply-adds on register accumulators
//! (AVX-512, 14 x 32 tile, the inner loop in inline asm). The activations are read in
//! place (measured faster than re-packing them: the products here have k = 192 or 768
//! only). Panels are processed one at a time over all rows, in blocks of [`KC`] steps of
//! k, so a weight panel is read from memory once per call and then from L1. Summation:
//! one FMA chain per output within a k block, blocks added.
//!
//! CPUs without AVX-512 run an AVX2/FMA kernel (6 x 16 tiles) or, elsewhere, a portable
//! version of the same loops; all three give the same bits.

/// Panel width (output columns per kernel call).
pub(crate) const NR: usize = 32;
/// Rows per kernel call.
pub(crate) const MR: usize = 14;
/// Steps of k per kernel call (a 256 x 32 panel block is 32 KB, within L1).
const KC: usize = 256;

/// A `k x n` matrix `B` stored as `ceil(n / NR)` panels of `k x NR` floats (zero-padded).
pub(crate) struct PackedB {
    k: usize,
    n: usize,
    data: Vec<f32>,
}

/// What to do with the product.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub(crate) enum Epilogue {
    /// `C = A·B`.
    Store,
    /// `C += A·B`.
    Add,
    /// `C = gelu(A·B)` (exact erf GELU, as `torch.nn.GELU()`).
    Gelu,
}

impl PackedB {
    fn pack(k: usize, n: usize, at: impl Fn(usize, usize) -> f32) -> PackedB {
        let panels = n.div_ceil(NR);
        let mut data = vec![0f32; panels * k * NR];
        for p in 0..panels {
            for kk in 0..k {
                for jj in 0..NR {
                    let j = p * NR + jj;
                    if j < n {
                        data[(p * k + kk) * NR + jj] = at(kk, j);
                    }
                }
            }
        }
        PackedB { k, n, data }
    }

    /// `B = W^T` for an `nn.Linear` weight `W` (`out x inp`, row-major): `A·B = x W^T`.
    ///
    /// Packs a `torch.nn.Linear.weight` (out x in) for `torch.nn.functional.linear` (torch 2.x, CPU); also the
    /// `_w_qkv` / `_w_q` / `_w_kv` weights of
    /// `tabpfn.architectures.base.attention.full_attention.MultiHeadAttention` (tabpfn 2.2.1).
    pub(crate) fn linear(w: &[f32], out: usize, inp: usize) -> PackedB {
        assert_eq!(w.len(), out * inp, "weight size");
        PackedB::pack(inp, out, |kk, j| w[j * inp + kk])
    }

    /// `B = W` for a weight stored `inp x out` row-major: `A·B = x W`.
    ///
    /// Packs the `_w_out` weight (in x out, `h d s`) of
    /// `tabpfn.architectures.base.attention.full_attention.MultiHeadAttention._compute` (tabpfn 2.2.1).
    pub(crate) fn in_out(w: &[f32], inp: usize, out: usize) -> PackedB {
        assert_eq!(w.len(), out * inp, "weight size");
        PackedB::pack(inp, out, |kk, j| w[kk * out + j])
    }

    /// Rows of `B` (the inner dimension).
    pub(crate) fn k(&self) -> usize {
        self.k
    }

    /// Columns of `B`.
    pub(crate) fn n(&self) -> usize {
        self.n
    }
}

/// `c[i*ldc + j] (op)= sum_kk a[i*lda + kk] * B[kk][j]` for `i < m`, `j < b.n()`.
///
/// Panics (a programming error, never reachable from user input) if a slice is too short
/// for the given sizes and strides.
///
/// Reproduces `torch.nn.functional.linear` (`x @ W.T`, `+=` for the residual `add_input=True`) and the
/// `torch.einsum` projections of `MultiHeadAttention.compute_qkv` / `._compute` (torch 2.x, CPU), f32; the
/// summation order is ours, not torch's BLAS (equal to ~1 ulp, not bit-identical).
pub(crate) fn gemm(c: &mut [f32], ldc: usize, a: &[f32], lda: usize, m: usize, b: &PackedB, ep: Epilogue) {
    let (k, n) = (b.k, b.n);
    if m == 0 || n == 0 {
        return;
    }
    assert!(lda >= k && ldc >= n, "gemm strides");
    assert!(a.len() >= (m - 1) * lda + k, "gemm: A too short");
    assert!(c.len() >= (m - 1) * ldc + n, "gemm: C too short");
    if k == 0 {
        // Empty sum: C = 0 (gelu(0) = 0) or unchanged.
        if ep != Epilogue::Add {
            for i in 0..m {
                c[i * ldc..i * ldc + n].fill(0.0);
            }
        }
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if crate::simd::level() == crate::simd::Level::Avx2 {
        // SAFETY: AVX2 and FMA were detected at run time; the sizes were checked above.
        return unsafe { avx2::gemm(c, ldc, a, lda, m, b, ep) };
    }
    let full = m / MR;
    // Full strips of MR rows read A in place.
    if full > 0 {
        strips(c, ldc, a, lda, full, MR, b, ep);
    }
    // The last m % MR rows: copied into a zero-padded MR-row buffer (so the kernel never
    // reads past A) and stored back row by row.
    let rest = m - full * MR;
    if rest > 0 {
        let mut tail = vec![0f32; MR * k];
        for r in 0..rest {
            let src = &a[(full * MR + r) * lda..(full * MR + r) * lda + k];
            tail[r * k..(r + 1) * k].copy_from_slice(src);
        }
        strips(&mut c[full * MR * ldc..], ldc, &tail, k, 1, rest, b, ep);
    }
}

/// `n_strips` strips of MR rows of `a` (row stride `lda`, at least MR rows readable per
/// strip) against every panel of `b`; of the last strip only the first `rows` rows are stored.
#[allow(clippy::too_many_arguments)]
fn strips(c: &mut [f32], ldc: usize, a: &[f32], lda: usize, n_strips: usize, rows: usize, b: &PackedB, ep: Epilogue) {
    debug_assert!(a.len() >= (n_strips * MR - 1) * lda + b.k);
    debug_assert!(c.len() >= ((n_strips - 1) * MR + rows - 1) * ldc + b.n);
    #[cfg(target_arch = "x86_64")]
    if crate::simd::level() == crate::simd::Level::Avx512 {
        // SAFETY: AVX-512F was detected at run time; `gemm` checked that `a` holds MR
        // readable rows per strip and `c` the stored rows and columns.
        return unsafe { avx512::strips(c, ldc, a, lda, n_strips, rows, b, ep) };
    }
    strips_portable(c, ldc, a, lda, n_strips, rows, b, ep)
}

/// One kernel call's worth of work: strip `s` (its first `stored` rows are written)
/// against the panel block at `(p * k + k0) * NR` (columns `j0..j0 + nc`, steps
/// `k0..k0 + kc`); `add`: accumulate into C (`Epilogue::Add` or a later k block);
/// `gelu`: apply GELU after this (last) block.
#[derive(Clone, Copy)]
struct Block {
    s: usize,
    stored: usize,
    j0: usize,
    nc: usize,
    k0: usize,
    kc: usize,
    panel: usize,
    add: bool,
    gelu: bool,
}

/// The loop nest shared by every kernel: panel by panel (a panel is loaded from memory
/// once and reused from cache for every strip), in blocks of KC steps of k so that a
/// panel block fits in L1, strip by strip.
#[inline(always)]
fn for_each_block(b: &PackedB, n_strips: usize, rows: usize, ep: Epilogue, mut f: impl FnMut(Block)) {
    let k = b.k;
    for p in 0..b.n.div_ceil(NR) {
        let j0 = p * NR;
        let mut k0 = 0;
        while k0 < k {
            let kc = KC.min(k - k0);
            for s in 0..n_strips {
                f(Block {
                    s,
                    stored: if s + 1 == n_strips { rows } else { MR },
                    j0,
                    nc: NR.min(b.n - j0),
                    k0,
                    kc,
                    panel: (p * k + k0) * NR,
                    add: k0 > 0 || ep == Epilogue::Add,
                    gelu: k0 + kc == k && ep == Epilogue::Gelu,
                });
            }
            k0 += kc;
        }
    }
}

/// Portable kernel: the same tiling, blocking and summation order with array
/// accumulators (bounds-checked), so every CPU gets the same bits.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn strips_portable(c: &mut [f32], ldc: usize, a: &[f32], lda: usize, n_strips: usize, rows: usize, b: &PackedB, ep: Epilogue) {
    for_each_block(b, n_strips, rows, ep, |bl| {
        let panel = &b.data[bl.panel..bl.panel + bl.kc * NR];
        for r in 0..bl.stored {
            let row = bl.s * MR + r;
            let arow = &a[row * lda + bl.k0..row * lda + bl.k0 + bl.kc];
            let mut acc = [0f32; NR];
            for (bv, &av) in panel.chunks_exact(NR).zip(arow) {
                for (x, &bj) in acc.iter_mut().zip(bv) {
                    *x = av.mul_add(bj, *x);
                }
            }
            let dst = &mut c[row * ldc + bl.j0..row * ldc + bl.j0 + bl.nc];
            if bl.add {
                for (d, &v) in dst.iter_mut().zip(&acc) {
                    *d += v;
                }
            } else {
                dst.copy_from_slice(&acc[..bl.nc]);
            }
            if bl.gelu {
                crate::simd::gelu_inline(dst);
            }
        }
    });
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use super::{Epilogue, PackedB, MR, NR};
    use std::arch::x86_64::*;

    /// AVX-512 version of `strips_portable`: a 14 x 32 register tile per kernel call.
    ///
    /// Safety: the caller guarantees `a` has `n_strips * MR` rows of `b.k` readable floats
    /// at stride `lda`, and `c` the stored rows (all MR rows of every strip but the last,
    /// `rows` of the last) of `b.n` floats at stride `ldc`.
    #[target_feature(enable = "avx512f,avx2,fma")]
    #[allow(clippy::too_many_arguments)]
    pub(super) unsafe fn strips(
        c: &mut [f32],
        ldc: usize,
        a: &[f32],
        lda: usize,
        n_strips: usize,
        rows: usize,
        b: &PackedB,
        ep: Epilogue,
    ) {
        super::for_each_block(b, n_strips, rows, ep, |bl| {
            let ap = a.as_ptr().add(bl.s * MR * lda + bl.k0);
            let cp = c.as_mut_ptr().add(bl.s * MR * ldc + bl.j0);
            kernel(bl.kc, ap, lda, b.data.as_ptr().add(bl.panel), cp, ldc, bl.stored, bl.nc, bl.add, bl.gelu);
        });
    }

    /// One `rows x nc` tile of `C` at `cp` (rows <= MR, nc <= NR) from MR rows of `A` at
    /// `a0` and one packed panel; only those rows and columns of `C` are touched (masked
    /// loads and stores).
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    unsafe fn kernel(
        k: usize,
        a0: *const f32,
        lda: usize,
        panel: *const f32,
        cp: *mut f32,
        ldc: usize,
        rows: usize,
        nc: usize,
        add: bool,
        gelu: bool,
    ) {
        // The tile of C is needed only after the k loop: fetch it meanwhile.
        for r in 0..rows {
            _mm_prefetch::<_MM_HINT_T0>(cp.add(r * ldc) as *const i8);
            _mm_prefetch::<_MM_HINT_T0>(cp.add(r * ldc + 16) as *const i8);
        }
        // Written in full by `tile_asm` (no need to zero it first).
        let mut tile = std::mem::MaybeUninit::<[f32; MR * NR]>::uninit();
        let tile = tile.as_mut_ptr() as *mut f32;
        tile_asm(k, a0, lda, panel, tile);
        let mask = if nc >= NR { u32::MAX } else { (1u32 << nc) - 1 };
        let (m0, m1) = (mask as u16, (mask >> 16) as u16);
        for r in 0..rows {
            let dst = cp.add(r * ldc);
            let (mut v0, mut v1) = (_mm512_loadu_ps(tile.add(r * NR)), _mm512_loadu_ps(tile.add(r * NR + 16)));
            if add {
                v0 = _mm512_add_ps(v0, _mm512_maskz_loadu_ps(m0, dst));
                v1 = _mm512_add_ps(v1, _mm512_maskz_loadu_ps(m1, dst.add(16)));
            }
            _mm512_mask_storeu_ps(dst, m0, v0);
            _mm512_mask_storeu_ps(dst.add(16), m1, v1);
            if gelu {
                crate::simd::gelu_inline(std::slice::from_raw_parts_mut(dst, nc));
            }
        }
    }

    /// The 14 x 32 product of one strip and one panel block over `k >= 1` steps, written
    /// to `out` (row-major 14 x 32). Hand-scheduled because the compiler's version spent a
    /// dozen integer instructions per step on the 14 row addresses: here three row
    /// pointers, `lda` and `3 lda` address all rows, so a step is 2 panel loads,
    /// 14 broadcasts and 28 FMAs on register accumulators plus 5 loop instructions.
    ///
    /// Safety: AVX-512F; `a0` has 14 rows (stride `lda` floats) of `k` readable floats,
    /// `panel` `k x 32` floats, `out` 448 writable floats.
    #[inline(always)]
    unsafe fn tile_asm(k: usize, a0: *const f32, lda: usize, panel: *const f32, out: *mut f32) {
        let l = lda * 4;
        std::arch::asm!(
            "vxorps zmm0, zmm0, zmm0",
            "vxorps zmm1, zmm1, zmm1",
            "vxorps zmm2, zmm2, zmm2",
            "vxorps zmm3, zmm3, zmm3",
            "vxorps zmm4, zmm4, zmm4",
            "vxorps zmm5, zmm5, zmm5",
            "vxorps zmm6, zmm6, zmm6",
            "vxorps zmm7, zmm7, zmm7",
            "vxorps zmm8, zmm8, zmm8",
            "vxorps zmm9, zmm9, zmm9",
            "vxorps zmm10, zmm10, zmm10",
            "vxorps zmm11, zmm11, zmm11",
            "vxorps zmm12, zmm12, zmm12",
            "vxorps zmm13, zmm13, zmm13",
            "vxorps zmm14, zmm14, zmm14",
            "vxorps zmm15, zmm15, zmm15",
            "vxorps zmm16, zmm16, zmm16",
            "vxorps zmm17, zmm17, zmm17",
            "vxorps zmm18, zmm18, zmm18",
            "vxorps zmm19, zmm19, zmm19",
            "vxorps zmm20, zmm20, zmm20",
            "vxorps zmm21, zmm21, zmm21",
            "vxorps zmm22, zmm22, zmm22",
            "vxorps zmm23, zmm23, zmm23",
            "vxorps zmm24, zmm24, zmm24",
            "vxorps zmm25, zmm25, zmm25",
            "vxorps zmm26, zmm26, zmm26",
            "vxorps zmm27, zmm27, zmm27",
            "2:",
            "vmovups zmm28, [{bp}]",
            "vmovups zmm29, [{bp} + 64]",
            "vbroadcastss zmm30, dword ptr [{p0}]",
            "vfmadd231ps zmm0, zmm30, zmm28",
            "vfmadd231ps zmm1, zmm30, zmm29",
            "vbroadcastss zmm31, dword ptr [{p0} + {l}]",
            "vfmadd231ps zmm2, zmm31, zmm28",
            "vfmadd231ps zmm3, zmm31, zmm29",
            "vbroadcastss zmm30, dword ptr [{p0} + {l}*2]",
            "vfmadd231ps zmm4, zmm30, zmm28",
            "vfmadd231ps zmm5, zmm30, zmm29",
            "vbroadcastss zmm31, dword ptr [{p0} + {l3}]",
            "vfmadd231ps zmm6, zmm31, zmm28",
            "vfmadd231ps zmm7, zmm31, zmm29",
            "vbroadcastss zmm30, dword ptr [{p0} + {l}*4]",
            "vfmadd231ps zmm8, zmm30, zmm28",
            "vfmadd231ps zmm9, zmm30, zmm29",
            "vbroadcastss zmm31, dword ptr [{p5}]",
            "vfmadd231ps zmm10, zmm31, zmm28",
            "vfmadd231ps zmm11, zmm31, zmm29",
            "vbroadcastss zmm30, dword ptr [{p5} + {l}]",
            "vfmadd231ps zmm12, zmm30, zmm28",
            "vfmadd231ps zmm13, zmm30, zmm29",
            "vbroadcastss zmm31, dword ptr [{p5} + {l}*2]",
            "vfmadd231ps zmm14, zmm31, zmm28",
            "vfmadd231ps zmm15, zmm31, zmm29",
            "vbroadcastss zmm30, dword ptr [{p5} + {l3}]",
            "vfmadd231ps zmm16, zmm30, zmm28",
            "vfmadd231ps zmm17, zmm30, zmm29",
            "vbroadcastss zmm31, dword ptr [{p5} + {l}*4]",
            "vfmadd231ps zmm18, zmm31, zmm28",
            "vfmadd231ps zmm19, zmm31, zmm29",
            "vbroadcastss zmm30, dword ptr [{p10}]",
            "vfmadd231ps zmm20, zmm30, zmm28",
            "vfmadd231ps zmm21, zmm30, zmm29",
            "vbroadcastss zmm31, dword ptr [{p10} + {l}]",
            "vfmadd231ps zmm22, zmm31, zmm28",
            "vfmadd231ps zmm23, zmm31, zmm29",
            "vbroadcastss zmm30, dword ptr [{p10} + {l}*2]",
            "vfmadd231ps zmm24, zmm30, zmm28",
            "vfmadd231ps zmm25, zmm30, zmm29",
            "vbroadcastss zmm31, dword ptr [{p10} + {l3}]",
            "vfmadd231ps zmm26, zmm31, zmm28",
            "vfmadd231ps zmm27, zmm31, zmm29",
            "add {p0}, 4",
            "add {p5}, 4",
            "add {p10}, 4",
            "add {bp}, 128",
            "dec {k}",
            "jnz 2b",
            "vmovups [{out} + 0], zmm0",
            "vmovups [{out} + 64], zmm1",
            "vmovups [{out} + 128], zmm2",
            "vmovups [{out} + 192], zmm3",
            "vmovups [{out} + 256], zmm4",
            "vmovups [{out} + 320], zmm5",
            "vmovups [{out} + 384], zmm6",
            "vmovups [{out} + 448], zmm7",
            "vmovups [{out} + 512], zmm8",
            "vmovups [{out} + 576], zmm9",
            "vmovups [{out} + 640], zmm10",
            "vmovups [{out} + 704], zmm11",
            "vmovups [{out} + 768], zmm12",
            "vmovups [{out} + 832], zmm13",
            "vmovups [{out} + 896], zmm14",
            "vmovups [{out} + 960], zmm15",
            "vmovups [{out} + 1024], zmm16",
            "vmovups [{out} + 1088], zmm17",
            "vmovups [{out} + 1152], zmm18",
            "vmovups [{out} + 1216], zmm19",
            "vmovups [{out} + 1280], zmm20",
            "vmovups [{out} + 1344], zmm21",
            "vmovups [{out} + 1408], zmm22",
            "vmovups [{out} + 1472], zmm23",
            "vmovups [{out} + 1536], zmm24",
            "vmovups [{out} + 1600], zmm25",
            "vmovups [{out} + 1664], zmm26",
            "vmovups [{out} + 1728], zmm27",
            k = inout(reg) k => _,
            bp = inout(reg) panel => _,
            p0 = inout(reg) a0 => _,
            p5 = inout(reg) a0.add(5 * lda) => _,
            p10 = inout(reg) a0.add(10 * lda) => _,
            l = in(reg) l,
            l3 = in(reg) 3 * l,
            out = in(reg) out,
            out("zmm0") _, out("zmm1") _, out("zmm2") _, out("zmm3") _, out("zmm4") _, out("zmm5") _, out("zmm6") _, out("zmm7") _, out("zmm8") _, out("zmm9") _, out("zmm10") _, out("zmm11") _, out("zmm12") _, out("zmm13") _, out("zmm14") _, out("zmm15") _, out("zmm16") _, out("zmm17") _, out("zmm18") _, out("zmm19") _, out("zmm20") _, out("zmm21") _, out("zmm22") _, out("zmm23") _, out("zmm24") _, out("zmm25") _, out("zmm26") _, out("zmm27") _, out("zmm28") _, out("zmm29") _, out("zmm30") _, out("zmm31") _,
            options(nostack),
        );
    }
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::{Epilogue, PackedB, KC, NR};
    use std::arch::x86_64::*;

    /// Rows per micro-tile: 6 rows x 16 columns is 12 accumulators, and a step of k is 2
    /// panel loads, 6 broadcasts and 12 FMAs (the FMA ports, not the loads, are the limit).
    const MR2: usize = 6;
    /// Columns per micro-tile: half a panel.
    const NR2: usize = 16;
    /// Columns per L2 chunk (a multiple of NR2).
    const NC2: usize = 256;

    /// AVX2/FMA GEMM over all `m` rows, A read in place (at these sizes, k = 48 or 96,
    /// a packed copy of A costs a third of the products), with the blocking and summation
    /// order of `strips_portable`: one FMA chain per output within a block of [`KC`] steps
    /// of k, blocks added into C. So the bits equal the other kernels'.
    ///
    /// Safety: AVX2 and FMA available; `gemm`'s bounds checks passed.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn gemm(c: &mut [f32], ldc: usize, a: &[f32], lda: usize, m: usize, b: &PackedB, ep: Epilogue) {
        let (k, n) = (b.k, b.n);
        let mut k0 = 0;
        while k0 < k {
            let kc = KC.min(k - k0);
            let add = k0 > 0 || ep == Epilogue::Add;
            let gelu = k0 + kc == k && ep == Epilogue::Gelu;
            // Columns in chunks of NC2 so that the chunk of the panel block (kc x NC2, 256 KiB
            // at most) stays in L2 while every strip of rows passes over it: a whole block of
            // the MLP's 192 x 768 weight (576 KiB) does not fit. The same tiles, so the same sums.
            for jc in (0..n).step_by(NC2) {
                let jend = n.min(jc + NC2);
                let mut i = 0;
                while i < m {
                    let rows = MR2.min(m - i);
                    let ap = a.as_ptr().add(i * lda + k0);
                    for j0 in (jc..jend).step_by(NR2) {
                        let panel = b.data.as_ptr().add(((j0 / NR) * k + k0) * NR + j0 % NR);
                        let cp = c.as_mut_ptr().add(i * ldc + j0);
                        let nc = NR2.min(n - j0);
                        match rows {
                            6 => tile::<6>(kc, ap, lda, panel, cp, ldc, nc, add, gelu),
                            5 => tile::<5>(kc, ap, lda, panel, cp, ldc, nc, add, gelu),
                            4 => tile::<4>(kc, ap, lda, panel, cp, ldc, nc, add, gelu),
                            3 => tile::<3>(kc, ap, lda, panel, cp, ldc, nc, add, gelu),
                            2 => tile::<2>(kc, ap, lda, panel, cp, ldc, nc, add, gelu),
                            _ => tile::<1>(kc, ap, lda, panel, cp, ldc, nc, add, gelu),
                        }
                    }
                    i += rows;
                }
            }
            k0 += kc;
        }
    }

    /// One `R x nc` tile of C (R <= 6, nc <= 16) from R rows of A at `ap` (stride `lda`)
    /// and 16 columns of a panel (row stride [`NR`]) over `kc >= 1` steps.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    unsafe fn tile<const R: usize>(
        kc: usize,
        ap: *const f32,
        lda: usize,
        panel: *const f32,
        cp: *mut f32,
        ldc: usize,
        nc: usize,
        add: bool,
        gelu: bool,
    ) {
        let mut acc = [[_mm256_setzero_ps(); 2]; R];
        let mut bp = panel;
        for kk in 0..kc {
            let b0 = _mm256_loadu_ps(bp);
            let b1 = _mm256_loadu_ps(bp.add(8));
            for (r, x) in acc.iter_mut().enumerate() {
                let av = _mm256_broadcast_ss(&*ap.add(r * lda + kk));
                x[0] = _mm256_fmadd_ps(av, b0, x[0]);
                x[1] = _mm256_fmadd_ps(av, b1, x[1]);
            }
            bp = bp.add(NR);
        }
        for (r, x) in acc.iter().enumerate() {
            let dst = cp.add(r * ldc);
            if nc == NR2 {
                let (mut v0, mut v1) = (x[0], x[1]);
                if add {
                    v0 = _mm256_add_ps(v0, _mm256_loadu_ps(dst));
                    v1 = _mm256_add_ps(v1, _mm256_loadu_ps(dst.add(8)));
                }
                _mm256_storeu_ps(dst, v0);
                _mm256_storeu_ps(dst.add(8), v1);
            } else {
                let mut tmp = [0f32; NR2];
                _mm256_storeu_ps(tmp.as_mut_ptr(), x[0]);
                _mm256_storeu_ps(tmp.as_mut_ptr().add(8), x[1]);
                let d = std::slice::from_raw_parts_mut(dst, nc);
                if add {
                    for (dv, &v) in d.iter_mut().zip(&tmp) {
                        *dv += v;
                    }
                } else {
                    d.copy_from_slice(&tmp[..nc]);
                }
            }
            if gelu {
                crate::simd::gelu_inline(std::slice::from_raw_parts_mut(dst, nc));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reference(a: &[f32], lda: usize, m: usize, w: &[f32], out: usize, inp: usize) -> Vec<f64> {
        let mut c = vec![0f64; m * out];
        for i in 0..m {
            for j in 0..out {
                c[i * out + j] = (0..inp).map(|kk| a[i * lda + kk] as f64 * w[j * inp + kk] as f64).sum();
            }
        }
        c
    }

    fn rnd(n: usize, seed: u32) -> Vec<f32> {
        let mut s = seed.wrapping_mul(2654435761).wrapping_add(1);
        (0..n)
            .map(|_| {
                s ^= s << 13;
                s ^= s >> 17;
                s ^= s << 5;
                (s as f32 / u32::MAX as f32) * 2.0 - 1.0
            })
            .collect()
    }

    /// Every epilogue, odd sizes (row/column tails, several blocks), strided A and C.
    #[test]
    fn matches_f64_reference() {
        for &(m, k, n) in &[(1, 1, 1), (13, 7, 33), (14, 32, 32), (200, 48, 70), (350, 192, 64), (3, 768, 5)] {
            let lda = k + 3;
            let ldc = n + 5;
            let a = rnd(m * lda, (m * 31 + k) as u32);
            let w = rnd(n * k, (n * 7 + k) as u32);
            let b = PackedB::linear(&w, n, k);
            let want = reference(&a, lda, m, &w, n, k);
            let c0 = rnd(m * ldc, 99);
            for ep in [Epilogue::Store, Epilogue::Add, Epilogue::Gelu] {
                let mut c = c0.clone();
                gemm(&mut c, ldc, &a, lda, m, &b, ep);
                for i in 0..m {
                    for j in 0..ldc {
                        let got = c[i * ldc + j] as f64;
                        if j >= n {
                            assert_eq!(got, c0[i * ldc + j] as f64, "padding column touched");
                            continue;
                        }
                        let x = want[i * n + j];
                        let exp = match ep {
                            Epilogue::Store => x,
                            Epilogue::Add => x + c0[i * ldc + j] as f64,
                            Epilogue::Gelu => {
                                let mut v = [x as f32];
                                crate::simd::gelu_inline(&mut v);
                                v[0] as f64
                            }
                        };
                        assert!(
                            (got - exp).abs() <= 1e-5 * (1.0 + exp.abs()) * (k as f64).sqrt(),
                            "{m}x{k}x{n} {ep:?} ({i},{j}): {got} vs {exp}"
                        );
                    }
                }
            }
        }
    }

    /// Every kernel this CPU can run (AVX-512, AVX2/FMA, portable) gives the same bits: all
    /// run one sequential FMA chain per output and block. Shapes: the shipped PFN's
    /// (k, n = 48, 96, 144, 128), row tails of both tilings, several k blocks, a last panel
    /// of 8 and of 13 columns, more columns than one L2 chunk of the AVX2 kernel.
    #[test]
    fn every_kernel_is_bit_identical() {
        use crate::simd::{level, with_level, Level};
        let shapes = [(28, 600, 45), (384, 48, 144), (100, 96, 48), (37, 48, 96), (5, 96, 128), (17, 20, 13), (6, 300, 200), (13, 40, 530)];
        for &(m, k, n) in &shapes {
            let lda = k + 1;
            let a = rnd(m * lda, 5 + m as u32);
            let b = PackedB::linear(&rnd(n * k, 6 + k as u32), n, k);
            for ep in [Epilogue::Store, Epilogue::Add, Epilogue::Gelu] {
                let run = |cap: Level| {
                    let mut c = rnd(m * n, 7);
                    with_level(cap, || gemm(&mut c, n, &a, lda, m, &b, ep));
                    c
                };
                let want = run(Level::Portable);
                for cap in [Level::Avx2, Level::Avx512] {
                    if level() >= cap {
                        assert_eq!(run(cap), want, "{m}x{k}x{n} {ep:?} {cap:?}");
                    }
                }
            }
        }
    }

    #[test]
    fn in_out_layout_is_the_transpose() {
        let (k, n) = (5, 40);
        let w = rnd(k * n, 3); // k x n row-major
        let wt: Vec<f32> = (0..n * k).map(|i| w[(i % k) * n + i / k]).collect(); // n x k
        let a = rnd(3 * k, 4);
        let (mut c1, mut c2) = (vec![0f32; 3 * n], vec![0f32; 3 * n]);
        gemm(&mut c1, n, &a, k, 3, &PackedB::in_out(&w, k, n), Epilogue::Store);
        gemm(&mut c2, n, &a, k, 3, &PackedB::linear(&wt, n, k), Epilogue::Store);
        assert_eq!(c1, c2);
    }

    #[test]
    fn empty_inner_dimension() {
        let b = PackedB::linear(&[], 3, 0);
        let mut c = vec![5f32; 6];
        gemm(&mut c, 3, &[], 0, 2, &b, Epilogue::Add);
        assert_eq!(c, vec![5.0; 6]);
        gemm(&mut c, 3, &[], 0, 2, &b, Epilogue::Store);
        assert_eq!(c, vec![0.0; 6]);
    }

    #[test]
    #[should_panic(expected = "C too short")]
    fn short_output_is_refused() {
        let b = PackedB::linear(&[1.0; 4], 2, 2);
        let mut c = vec![0f32; 3];
        gemm(&mut c, 2, &[1.0; 4], 2, 2, &b, Epilogue::Store);
    }
}
