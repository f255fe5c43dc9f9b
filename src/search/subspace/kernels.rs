//! The inner kernels of the Gram route (see [`super`] for the method): the blocks of steps
//! 1 (M = G^T G), 3 (A = G W and the Gram of the rounded A) and 4 (basis <- basis R^-1), each
//! in portable Rust and with AVX2 + FMA intrinsics, chosen once per basis by [`Kernel`]. The
//! portable and the AVX2 versions sum in the same order where the module docs say the bits
//! agree (the projection, the inverse); the Gram's tiles sum in another order, within f64
//! rounding (tested in the parent's tests).
//!
//! The safe `pub(super)` functions below are the only entry points the math calls; every
//! `unsafe` block of the Gram route is in this file.

/// Which inner kernels of the Gram route run (selected once per basis).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Kernel {
    /// Plain Rust (any CPU).
    Portable,
    /// AVX2 + FMA intrinsics (x86-64, detected at run time).
    #[cfg(target_arch = "x86_64")]
    Avx2,
}

impl Kernel {
    /// The fastest kernel this CPU runs.
    pub(super) fn detect() -> Kernel {
        #[cfg(target_arch = "x86_64")]
        {
            if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
                return Kernel::Avx2;
            }
        }
        Kernel::Portable
    }
}

/// Rows per packed block of the Gram kernel: GRAM_ROWS x Qp f64 (16 KiB at Q = 64) stays in
/// L1 while every register tile of M streams over it.
pub(super) const GRAM_ROWS: usize = 32;

/// Rows [r0, r0 + rows) of the columns as a row-major f64 block with row stride `qp`
/// (columns q..qp are left as they are: zero).
fn pack_rows(cols: &[&[f32]], r0: usize, rows: usize, qp: usize, pack: &mut [f64]) {
    for (c, col) in cols.iter().enumerate() {
        for (i, &v) in col[r0..r0 + rows].iter().enumerate() {
            pack[i * qp + c] = v as f64;
        }
    }
}

/// [`pack_rows`] with AVX2: 4 x 4 blocks converted and transposed in registers.
///
/// # Safety
/// The CPU must support AVX2 and FMA; every column has `dim >= r0 + rows` values,
/// `q <= qp` and `pack.len() >= rows * qp`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
pub(super) unsafe fn pack_rows_avx2(cols: &[&[f32]], dim: usize, r0: usize, rows: usize, qp: usize, pack: &mut [f64]) {
    use std::arch::x86_64::*;
    let q = cols.len();
    debug_assert!(q <= qp && pack.len() >= rows * qp && cols.iter().all(|c| c.len() == dim) && r0 + rows <= dim);
    let (q4, rows4) = (q / 4 * 4, rows / 4 * 4);
    let pp = pack.as_mut_ptr();
    for c in (0..q4).step_by(4) {
        let s0 = cols[c].as_ptr().add(r0);
        let s1 = cols[c + 1].as_ptr().add(r0);
        let s2 = cols[c + 2].as_ptr().add(r0);
        let s3 = cols[c + 3].as_ptr().add(r0);
        for i in (0..rows4).step_by(4) {
            let v0 = _mm256_cvtps_pd(_mm_loadu_ps(s0.add(i)));
            let v1 = _mm256_cvtps_pd(_mm_loadu_ps(s1.add(i)));
            let v2 = _mm256_cvtps_pd(_mm_loadu_ps(s2.add(i)));
            let v3 = _mm256_cvtps_pd(_mm_loadu_ps(s3.add(i)));
            let t0 = _mm256_unpacklo_pd(v0, v1); // rows i, i+2 of columns c, c+1
            let t1 = _mm256_unpackhi_pd(v0, v1); // rows i+1, i+3
            let t2 = _mm256_unpacklo_pd(v2, v3);
            let t3 = _mm256_unpackhi_pd(v2, v3);
            let d = pp.add(i * qp + c);
            _mm256_storeu_pd(d, _mm256_permute2f128_pd::<0x20>(t0, t2));
            _mm256_storeu_pd(d.add(qp), _mm256_permute2f128_pd::<0x20>(t1, t3));
            _mm256_storeu_pd(d.add(2 * qp), _mm256_permute2f128_pd::<0x31>(t0, t2));
            _mm256_storeu_pd(d.add(3 * qp), _mm256_permute2f128_pd::<0x31>(t1, t3));
        }
        for i in rows4..rows {
            for (l, s) in [s0, s1, s2, s3].into_iter().enumerate() {
                *pp.add(i * qp + c + l) = *s.add(i) as f64;
            }
        }
    }
    for (c, col) in cols.iter().enumerate().skip(q4) {
        for (i, &v) in col[r0..r0 + rows].iter().enumerate() {
            pack[i * qp + c] = v as f64;
        }
    }
}

/// Portable block kernel: acc[b * qp + a] += sum_i p[i][a] p[i][b] for a >= b.
fn gram_block_portable(p: &[f64], qp: usize, acc: &mut [f64]) {
    for row in p.chunks_exact(qp) {
        for (b, &x) in row.iter().enumerate() {
            let dst = &mut acc[b * qp + b..(b + 1) * qp];
            for (d, &y) in dst.iter_mut().zip(&row[b..]) {
                *d += y * x;
            }
        }
    }
}

/// AVX2 block kernel: the lower triangle of M in register tiles of 8 x 6 (8 x 4, 8 x 2 at
/// the diagonal), each accumulating over all the rows of the block.
///
/// # Safety
/// The CPU must support AVX2 and FMA; `qp` is a multiple of 8, `p.len()` a multiple of `qp`
/// and `acc.len() == qp * qp`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
pub(super) unsafe fn gram_block_avx2(p: &[f64], qp: usize, acc: &mut [f64], pf: &[&[f32]], ahead: usize) {
    debug_assert!(qp.is_multiple_of(8) && p.len().is_multiple_of(qp) && acc.len() == qp * qp);
    debug_assert!(pf.iter().all(|c| c.len() >= ahead + GRAM_ROWS));
    let rows = p.len() / qp;
    // Prefetches of rows [ahead, ahead + GRAM_ROWS) of the columns `pf`, two columns after
    // each tile (spread out rather than in one burst that would fill the miss buffers).
    let mut next = 0;
    let mut prefetch = || {
        for col in pf.iter().skip(next).take(2) {
            let s = col.as_ptr().add(ahead);
            for off in (0..GRAM_ROWS).step_by(16) {
                std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T0 }>(s.add(off) as *const i8);
            }
        }
        next += 2;
    };
    for a0 in (0..qp).step_by(8) {
        // Columns b < a0 + 8 hold the tiles that touch the lower triangle of rows a0..a0+8.
        let need = a0 + 8;
        let mut b0 = 0;
        while b0 + 6 <= need {
            gram_tile::<6>(p, rows, qp, acc, a0, b0);
            prefetch();
            b0 += 6;
        }
        match need - b0 {
            4 => gram_tile::<4>(p, rows, qp, acc, a0, b0),
            2 => gram_tile::<2>(p, rows, qp, acc, a0, b0),
            _ => {}
        }
        prefetch();
    }
    for _ in 0..pf.len().div_ceil(2) {
        prefetch(); // the rest, if Q > 2 * (number of tiles); no-op otherwise
    }
}

/// acc[(b0 + j) * qp + a0 + l] += sum_i p[i][a0 + l] p[i][b0 + j], l < 8, j < NR.
///
/// # Safety
/// As [`gram_block_avx2`], and `a0 + 8 <= qp`, `b0 + NR <= qp`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
unsafe fn gram_tile<const NR: usize>(p: &[f64], rows: usize, qp: usize, acc: &mut [f64], a0: usize, b0: usize) {
    use std::arch::x86_64::*;
    debug_assert!(a0 + 8 <= qp && b0 + NR <= qp && p.len() >= rows * qp && acc.len() >= qp * qp);
    let pp = p.as_ptr();
    let ap = acc.as_mut_ptr();
    let mut c = [[_mm256_setzero_pd(); 2]; NR];
    for (j, cj) in c.iter_mut().enumerate() {
        let d = ap.add((b0 + j) * qp + a0);
        cj[0] = _mm256_loadu_pd(d);
        cj[1] = _mm256_loadu_pd(d.add(4));
    }
    for i in 0..rows {
        let row = pp.add(i * qp);
        let x0 = _mm256_loadu_pd(row.add(a0));
        let x1 = _mm256_loadu_pd(row.add(a0 + 4));
        for (j, cj) in c.iter_mut().enumerate() {
            let y = _mm256_broadcast_sd(&*row.add(b0 + j));
            cj[0] = _mm256_fmadd_pd(x0, y, cj[0]);
            cj[1] = _mm256_fmadd_pd(x1, y, cj[1]);
        }
    }
    for (j, cj) in c.iter().enumerate() {
        let d = ap.add((b0 + j) * qp + a0);
        _mm256_storeu_pd(d, cj[0]);
        _mm256_storeu_pd(d.add(4), cj[1]);
    }
}

/// Rows per block of the projection: the f64 block of A (PROJ_ROWS x r, 30 KiB at r = 15)
/// stays in L1 while its Gram is accumulated.
pub(super) const PROJ_ROWS: usize = 32;
/// How many rows ahead of the current one the AVX2 kernels prefetch each column of G (the
/// Q columns are Q separate streams, too many for the hardware prefetcher alone).
#[cfg(target_arch = "x86_64")]
const PREFETCH_ROWS: usize = 128;

pub(super) fn small_gram(blk: &[f64], rows4: usize, r: usize, kernel: Kernel, c4: &mut [[f64; 4]]) {
    match kernel {
        Kernel::Portable => small_gram_imp(blk, rows4, r, c4),
        // SAFETY: `Kernel::Avx2` is only selected when AVX2 and FMA were detected; `blk`
        // holds r columns of PROJ_ROWS and `c4` r x r sums.
        #[cfg(target_arch = "x86_64")]
        Kernel::Avx2 => unsafe { small_gram_avx2(blk, rows4, r, c4) },
    }
}

/// Rows [i0, i1) of the block at row r0 of A = G W (blk: column-major, stride PROJ_ROWS),
/// plain Rust (the same order of summation as the AVX2 kernel).
fn project_rows_portable(cols: &[&[f32]], r0: usize, i0: usize, i1: usize, w: &[f64], r: usize, blk: &mut [f64]) {
    if i0 >= i1 {
        return;
    }
    for j in 0..r {
        let aj = &mut blk[j * PROJ_ROWS + i0..j * PROJ_ROWS + i1];
        aj.fill(0.0);
        for (k, col) in cols.iter().enumerate() {
            let wkj = w[k * r + j];
            for (x, &g) in aj.iter_mut().zip(&col[r0 + i0..r0 + i1]) {
                *x += g as f64 * wkj;
            }
        }
    }
}

/// Rows [0, 8 * (rows / 8)) of the block at row r0 of A = G W: the block of G converted to
/// f64 (`gblk`, column-major, in L1, the next block prefetched), then register tiles of 8
/// rows x at most 6 columns; returns the first row it did not do.
///
/// # Safety
/// The CPU must support AVX2 and FMA; every column has `dim >= r0 + rows` values,
/// `rows <= PROJ_ROWS`, `w.len() == Q r` and `blk.len() == PROJ_ROWS * r`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn project_block_avx2(
    cols: &[&[f32]],
    dim: usize,
    r0: usize,
    rows: usize,
    w: &[f64],
    r: usize,
    blk: &mut [f64],
    gblk: &mut [f64],
) -> usize {
    use std::arch::x86_64::*;
    let end = rows / 8 * 8;
    // The block of G in f64, column-major with stride PROJ_ROWS (16 KiB at Q = 64: L1).
    let q = cols.len();
    debug_assert!(gblk.len() >= q * PROJ_ROWS);
    let gp = gblk.as_mut_ptr();
    for (k, col) in cols.iter().enumerate() {
        let src = col.as_ptr().add(r0);
        if r0 + PREFETCH_ROWS + PROJ_ROWS <= dim {
            for off in (0..PROJ_ROWS).step_by(16) {
                _mm_prefetch::<_MM_HINT_T0>(src.add(PREFETCH_ROWS + off) as *const i8);
            }
        }
        for i in (0..end).step_by(4) {
            _mm256_storeu_pd(gp.add(k * PROJ_ROWS + i), _mm256_cvtps_pd(_mm_loadu_ps(src.add(i))));
        }
    }
    // Column tiles of at most 6, as even as possible (r = 15: 5 + 5 + 5).
    let ntiles = r.div_ceil(6);
    for i0 in (0..end).step_by(8) {
        let mut j0 = 0;
        for t in 0..ntiles {
            let width = r / ntiles + usize::from(t < r % ntiles);
            let g = gblk.as_ptr().add(i0);
            match width {
                1 => project_tile::<1>(g, q, w, r, j0, blk, i0),
                2 => project_tile::<2>(g, q, w, r, j0, blk, i0),
                3 => project_tile::<3>(g, q, w, r, j0, blk, i0),
                4 => project_tile::<4>(g, q, w, r, j0, blk, i0),
                5 => project_tile::<5>(g, q, w, r, j0, blk, i0),
                _ => project_tile::<6>(g, q, w, r, j0, blk, i0),
            }
            j0 += width;
        }
    }
    end
}

/// blk[(j0 + j) * PROJ_ROWS + i0 + l] = sum_k g[k * PROJ_ROWS + l] w[k * r + j0 + j], l < 8,
/// j < NR (g: rows i0.. of the f64 block of G).
///
/// # Safety
/// As [`project_block_avx2`]; `g` points to q columns of stride PROJ_ROWS with 8 readable
/// values each, `i0 + 8 <= PROJ_ROWS`, `j0 + NR <= r`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
unsafe fn project_tile<const NR: usize>(g: *const f64, q: usize, w: &[f64], r: usize, j0: usize, blk: &mut [f64], i0: usize) {
    use std::arch::x86_64::*;
    debug_assert!(i0 + 8 <= PROJ_ROWS && j0 + NR <= r && w.len() == q * r && blk.len() == PROJ_ROWS * r);
    let mut c = [[_mm256_setzero_pd(); 2]; NR];
    let wp = w.as_ptr();
    for k in 0..q {
        let x0 = _mm256_loadu_pd(g.add(k * PROJ_ROWS));
        let x1 = _mm256_loadu_pd(g.add(k * PROJ_ROWS + 4));
        let wr = wp.add(k * r + j0);
        for (j, cj) in c.iter_mut().enumerate() {
            let y = _mm256_broadcast_sd(&*wr.add(j));
            cj[0] = _mm256_fmadd_pd(x0, y, cj[0]);
            cj[1] = _mm256_fmadd_pd(x1, y, cj[1]);
        }
    }
    let bp = blk.as_mut_ptr();
    for (j, cj) in c.iter().enumerate() {
        let d = bp.add((j0 + j) * PROJ_ROWS + i0);
        _mm256_storeu_pd(d, cj[0]);
        _mm256_storeu_pd(d.add(4), cj[1]);
    }
}

/// c4[j * r + k][l] += sum_i blk[j][4 i + l] blk[k][4 i + l] for k <= j over the first
/// `rows4` (a multiple of 4) rows of the column-major block (stride PROJ_ROWS); four k at a
/// time, so that four independent sums are in flight.
#[inline(always)]
fn small_gram_imp(blk: &[f64], rows4: usize, r: usize, c4: &mut [[f64; 4]]) {
    let col = |j: usize| &blk[j * PROJ_ROWS..j * PROJ_ROWS + rows4];
    for j in 0..r {
        let xj = col(j);
        let mut k = 0;
        while k + 4 <= j + 1 {
            let (x0, x1, x2, x3) = (col(k), col(k + 1), col(k + 2), col(k + 3));
            let mut s = [[0.0f64; 4]; 4];
            for i in (0..rows4).step_by(4) {
                for l in 0..4 {
                    let y = xj[i + l];
                    s[0][l] += y * x0[i + l];
                    s[1][l] += y * x1[i + l];
                    s[2][l] += y * x2[i + l];
                    s[3][l] += y * x3[i + l];
                }
            }
            for (m, sm) in s.iter().enumerate() {
                for (d, v) in c4[j * r + k + m].iter_mut().zip(sm) {
                    *d += v;
                }
            }
            k += 4;
        }
        while k <= j {
            let xk = col(k);
            let mut s = [0.0f64; 4];
            for i in (0..rows4).step_by(4) {
                for l in 0..4 {
                    s[l] += xj[i + l] * xk[i + l];
                }
            }
            for (d, v) in c4[j * r + k].iter_mut().zip(&s) {
                *d += v;
            }
            k += 1;
        }
    }
}

/// [`small_gram_imp`] with AVX2 + FMA intrinsics: four k at a time, two row vectors per step
/// (eight independent sums in flight).
///
/// # Safety
/// The CPU must support AVX2 and FMA; `rows4` is a multiple of 4, at most PROJ_ROWS, and
/// `blk.len() >= r * PROJ_ROWS`, `c4.len() >= r * r`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
pub(super) unsafe fn small_gram_avx2(blk: &[f64], rows4: usize, r: usize, c4: &mut [[f64; 4]]) {
    use std::arch::x86_64::*;
    debug_assert!(rows4.is_multiple_of(4) && rows4 <= PROJ_ROWS && blk.len() >= r * PROJ_ROWS && c4.len() >= r * r);
    let bp = blk.as_ptr();
    let cp = c4.as_mut_ptr() as *mut f64;
    let rows8 = rows4 / 8 * 8;
    for j in 0..r {
        let xj = bp.add(j * PROJ_ROWS);
        let mut k = 0;
        while k < j + 1 {
            let m = (j + 1 - k).min(4);
            let mut s = [[_mm256_setzero_pd(); 2]; 4];
            let mut i = 0;
            while i < rows8 {
                let y0 = _mm256_loadu_pd(xj.add(i));
                let y1 = _mm256_loadu_pd(xj.add(i + 4));
                for (t, st) in s.iter_mut().enumerate().take(m) {
                    let xk = bp.add((k + t) * PROJ_ROWS + i);
                    st[0] = _mm256_fmadd_pd(y0, _mm256_loadu_pd(xk), st[0]);
                    st[1] = _mm256_fmadd_pd(y1, _mm256_loadu_pd(xk.add(4)), st[1]);
                }
                i += 8;
            }
            if i < rows4 {
                let y0 = _mm256_loadu_pd(xj.add(i));
                for (t, st) in s.iter_mut().enumerate().take(m) {
                    st[0] = _mm256_fmadd_pd(y0, _mm256_loadu_pd(bp.add((k + t) * PROJ_ROWS + i)), st[0]);
                }
            }
            for (t, st) in s.iter().enumerate().take(m) {
                let d = cp.add((j * r + k + t) * 4);
                _mm256_storeu_pd(d, _mm256_add_pd(_mm256_loadu_pd(d), _mm256_add_pd(st[0], st[1])));
            }
            k += m;
        }
    }
}

/// [`apply_inverse_imp`] compiled for AVX2 (the same operations, so the same result).
///
/// # Safety
/// The CPU must support AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn apply_inverse_avx2(basis: &mut [f32], dim: usize, kept: &[usize], t: &[f64]) {
    apply_inverse_imp(basis, dim, kept, t)
}

#[inline(always)]
fn apply_inverse_imp(basis: &mut [f32], dim: usize, kept: &[usize], t: &[f64]) {
    let n = kept.len();
    let mut tmp = vec![0.0f64; PROJ_ROWS * n];
    for r0 in (0..dim).step_by(PROJ_ROWS) {
        let rows = PROJ_ROWS.min(dim - r0);
        for b in 0..n {
            let out = &mut tmp[b * PROJ_ROWS..b * PROJ_ROWS + rows];
            out.fill(0.0);
            for a in 0..=b {
                let tab = t[a * n + b];
                let src = &basis[kept[a] * dim + r0..kept[a] * dim + r0 + rows];
                for (o, &x) in out.iter_mut().zip(src) {
                    *o += x as f64 * tab;
                }
            }
        }
        for b in 0..n {
            let dst = &mut basis[b * dim + r0..b * dim + r0 + rows];
            for (d, &x) in dst.iter_mut().zip(&tmp[b * PROJ_ROWS..b * PROJ_ROWS + rows]) {
                *d = x as f32;
            }
        }
    }
}

/// One block of step 1: rows [r0, r0 + rows) of G packed to f64 and their products added to
/// the lower triangle of `acc` (the layout of [`super`]'s `gram_matrix`). `hi`: the end of the
/// rows this caller sums (the AVX2 kernel prefetches a later block only below it).
#[allow(clippy::too_many_arguments)]
pub(super) fn gram_block(
    kernel: Kernel,
    cols: &[&[f32]],
    r0: usize,
    rows: usize,
    hi: usize,
    qp: usize,
    pack: &mut [f64],
    acc: &mut [f64],
) {
    debug_assert!(r0 + rows <= hi && cols.iter().all(|c| c.len() >= hi));
    match kernel {
        Kernel::Portable => {
            pack_rows(cols, r0, rows, qp, pack);
            gram_block_portable(&pack[..rows * qp], qp, acc);
        }
        // SAFETY: `Kernel::Avx2` is only selected when AVX2 and FMA were detected; all
        // columns have `dim >= hi` values (checked by the caller).
        #[cfg(target_arch = "x86_64")]
        Kernel::Avx2 => unsafe {
            let dim = cols[0].len();
            pack_rows_avx2(cols, dim, r0, rows, qp, pack);
            // Prefetch the rows of a later block (of this half) while this one is multiplied.
            let ahead = r0 + PREFETCH_ROWS;
            let pf = if ahead + GRAM_ROWS <= hi { cols } else { &[] };
            gram_block_avx2(&pack[..rows * qp], qp, acc, pf, ahead);
        },
    }
}

/// The scratch block [`project_block`] needs for `q` columns (the AVX2 kernel's f64 copy of a
/// block of G; nothing for the portable one).
pub(super) fn project_scratch(kernel: Kernel, q: usize) -> Vec<f64> {
    match kernel {
        Kernel::Portable => Vec::new(),
        #[cfg(target_arch = "x86_64")]
        Kernel::Avx2 => vec![0.0f64; q * PROJ_ROWS],
    }
}

/// One block of step 3: rows [r0, r0 + rows) of A = G W into `blk` (column-major, stride
/// PROJ_ROWS), unrounded. `gblk` comes from [`project_scratch`] with the same kernel.
#[allow(clippy::too_many_arguments)]
pub(super) fn project_block(
    kernel: Kernel,
    cols: &[&[f32]],
    dim: usize,
    r0: usize,
    rows: usize,
    w: &[f64],
    r: usize,
    blk: &mut [f64],
    gblk: &mut [f64],
) {
    debug_assert!(rows <= PROJ_ROWS && cols.iter().all(|c| c.len() == dim && r0 + rows <= dim));
    let done = match kernel {
        Kernel::Portable => {
            let _ = gblk;
            0
        }
        // SAFETY: `Kernel::Avx2` is only selected when AVX2 and FMA were detected; all
        // columns have `dim >= r0 + rows` values; `gblk` holds q * PROJ_ROWS values.
        #[cfg(target_arch = "x86_64")]
        Kernel::Avx2 => unsafe { project_block_avx2(cols, dim, r0, rows, w, r, blk, gblk) },
    };
    project_rows_portable(cols, r0, done, rows, w, r, blk);
}

/// Step 4b's sweep over the basis (see [`super`]'s `apply_inverse`), in place.
pub(super) fn apply_inverse_cols(kernel: Kernel, basis: &mut [f32], dim: usize, kept: &[usize], t: &[f64]) {
    match kernel {
        Kernel::Portable => apply_inverse_imp(basis, dim, kept, t),
        // SAFETY: `Kernel::Avx2` is only selected when AVX2 and FMA were detected.
        #[cfg(target_arch = "x86_64")]
        Kernel::Avx2 => unsafe { apply_inverse_avx2(basis, dim, kept, t) },
    }
}
