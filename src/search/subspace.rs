//! The search subspace: A = U_r, the top-r left singular vectors of the D x Q gradient
//! matrix G (Section III-B, Algorithm 2 lines 1-2), and the map z -> theta_base + A z
//! (Eq. 1).
//!
//! # Storage
//! A is `f32`, column-major (D x r_eff, each basis vector contiguous). The parameters theta
//! are `f32`, so an `f32` basis loses nothing that matters (its orthonormality error is
//! ~1e-7, far below what one f32 rounding of theta + A z does anyway), halves the memory
//! (Humanoid: 9.6 MB instead of 19) and the bandwidth of `apply`, which runs once per
//! rollout. Everything is *computed* in `f64` and rounded to f32 at the end (the basis before
//! the re-orthonormalization is held in f32, see step 4).
//!
//! # Method (default: [`SubspaceMethod::Gram`])
//! 1. Gram matrix M = G^T G (Q x Q) in f64: blocks of 32 rows of G are converted f32 -> f64
//!    into a small row-major block (L1), and the lower triangle of M accumulates in register
//!    tiles over it; no D x Q f64 copy. Each product of two f32 is exact in f64, so M carries
//!    only the rounding of f64 sums, as with a plain f64 GEMM.
//! 2. `self_adjoint_evd` of M (f64): M = V diag(s^2) V^T.
//! 3. A = G V_r diag(1/s_r) in f64, block by block, rounded to f32 into the basis; in the same
//!    pass the Gram C = Â^T Â (r_eff x r_eff, f64) of the rounded Â accumulates.
//! 4. Re-orthonormalization: the Cholesky factor C = R^T R and basis <- Â R^-1 (f64, rounded
//!    to f32). This is one Gram-Schmidt pass over the r_eff columns in its Cholesky-QR form
//!    (two sweeps over D x r_eff instead of r_eff^2 / 2). The Gram route squares the condition
//!    number: the computed columns are orthogonal only to about eps_f64 * (s_1/s_i)^2 (at most
//!    ~1e-4 at the rank threshold), and Cholesky-QR of such a nearly orthonormal Â leaves an
//!    orthonormality error of order eps_f64 before the final f32 rounding. When R^-1 is the
//!    identity to 1e-9 in every entry (a well-conditioned G, the usual case) the sweep is
//!    skipped: it would move the basis by at most r_eff * 1e-9 relative, the size of its f32
//!    rounding.
//!
//! Steps 1, 3 and 4 run AVX2 + FMA kernels when the CPU has them (detected at run time,
//! x86-64), else portable Rust; both are tested against each other and against faer. The
//! kernels live in [`kernels`] (this file holds the math and no intrinsics). With
//! `threads = 2` (the agent's worker, [`crate::join`]) they run on both threads from
//! D = 4096 on: step 1 sums the two halves of the rows side by side (the halves are fixed by
//! D, so one thread sums the same two halves), step 3 cuts the rows at a block boundary.
//! The basis has the same bits on one thread or two (tested).
//!
//! [`SubspaceMethod::ThinSvd`] (a faer thin SVD of the f64 copy of G) is the reference; it is
//! 3-4x slower (see bench/RESULTS.md) and used in tests to check the Gram route.
//!
//! # Rank rule
//! Singular values s_1 >= s_2 >= ... are those of G. Direction i (of the first
//! min(r, Q, D)) is kept iff `s_i > RANK_RTOL * s_1` with `RANK_RTOL = 1e-6`; the Gram route
//! resolves s_i only down to about sqrt(eps_f64) * s_1 = 1.5e-8 s_1, so the threshold is two
//! orders above that noise floor. A direction whose column loses more than half its norm in
//! the re-orthonormalization (numerically dependent: R_jj <= 0.5) is also dropped. The basis
//! then has `rank() = r_eff < r` columns and the search works in r_eff dimensions: the z vectors of
//! the round have r_eff entries. All-zero gradients (s_1 = 0), no snapshots, and NaN/inf
//! entries are errors.
//!
//! # Sign convention
//! Singular vectors are defined up to sign; each is fixed so that the entry of largest
//! magnitude of its right singular vector v_i (its coefficients over the Q snapshots) is
//! positive (ties: the latest such entry), which makes the basis deterministic.

use crate::error::{Error, Result};
use crate::join::{Join, Seq};
use crate::search::gradient_history::GradientHistory;
use faer::diag::Diag;
use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::evd::{self_adjoint_evd, self_adjoint_evd_scratch, ComputeEigenvectors};
use faer::linalg::svd::{svd, svd_scratch, ComputeSvdVectors};
use faer::{Mat, MatRef, Par};
use std::time::Instant;

mod kernels;
use kernels::{apply_inverse_cols, gram_block, project_block, project_scratch, small_gram, Kernel, GRAM_ROWS, PROJ_ROWS};

/// Relative singular-value threshold of the rank rule (see the module docs).
pub const RANK_RTOL: f64 = 1e-6;
/// The re-orthonormalization R^-1 is applied only if some entry of R^-1 - I exceeds this.
const SKIP_TOL: f64 = 1e-9;

/// How to compute the top singular vectors.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum SubspaceMethod {
    /// Q x Q Gram matrix + symmetric eigendecomposition + one re-orthonormalization pass.
    #[default]
    Gram,
    /// Thin SVD of G in f64 (reference; slower).
    ThinSvd,
}

/// An orthonormal basis A (D x r_eff, f32, column-major) of the dominant gradient directions.
#[derive(Clone, Debug, PartialEq)]
pub struct Subspace {
    dim: usize,
    requested_rank: usize,
    basis: Vec<f32>,
    singular_values: Vec<f64>,
    all_singular_values: Vec<f64>,
    seconds: f64,
}

impl Subspace {
    /// The basis of the snapshots in `history` (chronological order; column order does not
    /// change the result except through the sign tie-break).
    pub fn from_history(history: &GradientHistory, rank: usize, method: SubspaceMethod) -> Result<Self> {
        Self::from_history_join(history, rank, method, &Seq)
    }

    /// [`Subspace::from_history`] with the Gram route's two large passes split between the
    /// two sides of `join` (the agent's worker with `threads = 2`); the same bits.
    pub(crate) fn from_history_join(
        history: &GradientHistory,
        rank: usize,
        method: SubspaceMethod,
        join: &impl Join,
    ) -> Result<Self> {
        if history.is_empty() {
            return Err(Error::state("subspace: no actor-gradient snapshots yet"));
        }
        Self::from_columns_join(&history.columns(), rank, method, join)
    }

    /// The basis of a column-major D x Q matrix `g`.
    pub fn from_matrix(g: &[f32], dim: usize, q: usize, rank: usize, method: SubspaceMethod) -> Result<Self> {
        if dim == 0 || q == 0 || dim.checked_mul(q) != Some(g.len()) {
            return Err(Error::dim(format!("subspace: matrix has {} values, not dim {dim} x q {q}", g.len())));
        }
        let cols: Vec<&[f32]> = g.chunks_exact(dim).collect();
        Self::from_columns(&cols, rank, method)
    }

    /// The basis of the matrix whose columns are `cols` (all of the same length D).
    pub fn from_columns(cols: &[&[f32]], rank: usize, method: SubspaceMethod) -> Result<Self> {
        Self::from_columns_join(cols, rank, method, &Seq)
    }

    fn from_columns_join(cols: &[&[f32]], rank: usize, method: SubspaceMethod, join: &impl Join) -> Result<Self> {
        let t0 = Instant::now();
        if cols.is_empty() {
            return Err(Error::state("subspace: no gradient snapshots"));
        }
        if rank == 0 {
            return Err(Error::invalid("subspace_rank must be >= 1"));
        }
        let dim = cols[0].len();
        if dim == 0 {
            return Err(Error::dim("subspace: gradient snapshots are empty"));
        }
        if let Some(j) = cols.iter().position(|c| c.len() != dim) {
            return Err(Error::dim(format!("subspace: snapshot {j} has {} values, expected {dim}", cols[j].len())));
        }
        let (basis, svals, all) = match method {
            SubspaceMethod::Gram => gram_route_with(cols, dim, rank, Kernel::detect(), join)?,
            SubspaceMethod::ThinSvd => svd_route(cols, dim, rank)?,
        };
        Ok(Subspace {
            dim,
            requested_rank: rank,
            basis,
            singular_values: svals,
            all_singular_values: all,
            seconds: t0.elapsed().as_secs_f64(),
        })
    }

    /// Parameter dimension D.
    pub fn dim(&self) -> usize {
        self.dim
    }
    /// Number of basis vectors r_eff (<= the requested r); the length of every z.
    pub fn rank(&self) -> usize {
        self.singular_values.len()
    }
    /// The requested r.
    pub fn requested_rank(&self) -> usize {
        self.requested_rank
    }
    /// A, column-major D x r_eff.
    pub fn basis(&self) -> &[f32] {
        &self.basis
    }
    /// Basis vector j (a column of A).
    pub fn column(&self, j: usize) -> &[f32] {
        &self.basis[j * self.dim..(j + 1) * self.dim]
    }
    /// Singular values of the kept directions (descending).
    pub fn singular_values(&self) -> &[f64] {
        &self.singular_values
    }
    /// All min(Q, D) singular values of G (descending; for the log).
    pub fn all_singular_values(&self) -> &[f64] {
        &self.all_singular_values
    }
    /// Fraction of ||G||_F^2 captured by the kept directions.
    pub fn energy_fraction(&self) -> f64 {
        let tot: f64 = self.all_singular_values.iter().map(|s| s * s).sum();
        let kept: f64 = self.singular_values.iter().map(|s| s * s).sum();
        if tot > 0.0 {
            kept / tot
        } else {
            0.0
        }
    }
    /// Wall time of the computation in seconds.
    pub fn seconds(&self) -> f64 {
        self.seconds
    }

    /// `out = theta_base + A z` (accumulated in f64, rounded once to f32).
    pub fn apply(&self, theta_base: &[f32], z: &[f64], out: &mut [f32]) -> Result<()> {
        let (d, r) = (self.dim, self.rank());
        if theta_base.len() != d || out.len() != d {
            return Err(Error::dim(format!(
                "subspace apply: theta_base has {} and out {} values, the basis has dim {d}",
                theta_base.len(),
                out.len()
            )));
        }
        if z.len() != r {
            return Err(Error::dim(format!("subspace apply: z has {} entries, the basis has rank {r}", z.len())));
        }
        crate::error::check_finite(z, "z")?;
        let a = &self.basis;
        for (i, (o, &t)) in out.iter_mut().zip(theta_base).enumerate() {
            let mut acc = t as f64;
            for (j, &zj) in z.iter().enumerate() {
                acc += a[j * d + i] as f64 * zj;
            }
            *o = acc as f32;
        }
        Ok(())
    }

    /// Coordinates of a parameter-space vector in the basis: A^T v (f64).
    pub fn project(&self, v: &[f32]) -> Result<Vec<f64>> {
        if v.len() != self.dim {
            return Err(Error::dim(format!("subspace project: vector has {} values, dim is {}", v.len(), self.dim)));
        }
        Ok((0..self.rank()).map(|j| self.column(j).iter().zip(v).map(|(&a, &x)| a as f64 * x as f64).sum()).collect())
    }
}

/// Number of directions kept by the rank rule, from descending singular values.
fn effective_rank(s: &[f64], rank: usize) -> Result<usize> {
    let s1 = s.first().copied().unwrap_or(0.0);
    if !s1.is_finite() {
        return Err(Error::non_finite("subspace: gradient snapshots contain NaN or infinite values"));
    }
    if s1 <= 0.0 {
        return Err(Error::state("subspace: all gradient snapshots are zero (no direction to search)"));
    }
    Ok(s.iter().take(rank).take_while(|&&si| si > RANK_RTOL * s1).count())
}

/// Sign of column j of V so that its largest-magnitude entry (the latest on ties) is > 0.
fn sign_of(v: MatRef<'_, f64>, j: usize) -> f64 {
    let mut best = 0.0f64;
    let mut sign = 1.0;
    for i in 0..v.nrows() {
        let x = v[(i, j)];
        if x.abs() >= best {
            best = x.abs();
            sign = if x < 0.0 { -1.0 } else { 1.0 };
        }
    }
    sign
}

type Parts = (Vec<f32>, Vec<f64>, Vec<f64>);

/// Below this many rows the two passes stay on one thread (a hand-off is not worth it).
const MIN_SPLIT_DIM: usize = 4096;

fn gram_route_with(cols: &[&[f32]], dim: usize, rank: usize, kernel: Kernel, join: &impl Join) -> Result<Parts> {
    let join_big = join.parallel() && dim >= MIN_SPLIT_DIM;
    // 1. M = G^T G in f64.
    let m = gram_matrix(cols, dim, kernel, join_big.then_some(join));
    // 2. Eigendecomposition, rank rule, W = V_r diag(sign / s).
    let (all, w, r_eff) = eigen_weights(&m, dim, rank)?;
    // 3. A = G W, rounded to f32 into the basis, and the Gram C of the rounded A.
    let mut basis = vec![0.0f32; dim * r_eff];
    let c = project(cols, dim, &w, r_eff, kernel, &mut basis, join_big.then_some(join));
    // 4. Re-orthonormalization: basis <- basis R^-1 with C = R^T R, dropping the columns that
    //    were numerically dependent.
    let (kept, t) = cholesky_inverse(&c, r_eff);
    if kept.is_empty() {
        return Err(Error::state("subspace: no numerically independent gradient direction"));
    }
    // The correction is skipped when it is the identity to 1e-9: it would change the basis
    // by less than a tenth of its f32 rounding (well-conditioned G, the usual case).
    let n = kept.len();
    let identity = n == r_eff && (0..n).all(|a| (0..n).all(|b| (t[a * n + b] - f64::from(u8::from(a == b))).abs() <= SKIP_TOL));
    if !identity {
        apply_inverse(&mut basis, dim, &kept, &t, kernel);
    }
    let svals: Vec<f64> = kept.iter().map(|&j| all[j]).collect();
    Ok((basis, svals, all))
}

/// Step 2 of the Gram route: the eigendecomposition of M, the rank rule, and the weights
/// W = V_r diag(sign / s_r) (row-major Q x r_eff). Returns (all singular values, W, r_eff).
fn eigen_weights(m: &Mat<f64>, dim: usize, rank: usize) -> Result<(Vec<f64>, Vec<f64>, usize)> {
    let q = m.nrows();
    // A NaN/inf anywhere in G shows up on the diagonal (sum of squares).
    if (0..q).any(|i| !m[(i, i)].is_finite()) {
        return Err(Error::non_finite("subspace: gradient snapshots contain NaN or infinite values"));
    }
    // Eigendecomposition (ascending eigenvalues).
    let mut evals = Diag::<f64>::zeros(q);
    let mut evecs = Mat::<f64>::zeros(q, q);
    let scratch = self_adjoint_evd_scratch::<f64>(q, ComputeEigenvectors::Yes, Par::Seq, Default::default());
    let mut mem = MemBuffer::new(scratch);
    self_adjoint_evd(m.as_ref(), evals.as_mut(), Some(evecs.as_mut()), Par::Seq, MemStack::new(&mut mem), Default::default())
        .map_err(|e| Error::state(format!("subspace: eigendecomposition failed: {e:?}")))?;
    let order: Vec<usize> = (0..q).rev().collect(); // descending
    let n_sv = q.min(dim);
    let all: Vec<f64> = order.iter().take(n_sv).map(|&i| evals[i].max(0.0).sqrt()).collect();
    let r_eff = effective_rank(&all, rank)?;
    let mut w = vec![0.0f64; q * r_eff];
    for j in 0..r_eff {
        let src = order[j];
        let sg = sign_of(evecs.as_ref(), src) / all[j];
        for i in 0..q {
            w[i * r_eff + j] = evecs[(i, src)] * sg;
        }
    }
    Ok((all, w, r_eff))
}

/// Step 1: M = G^T G (Q x Q, f64, symmetric). Rows [r0, r0 + GRAM_ROWS) of G are converted
/// to f64 into a small row-major block (Q padded with zero columns to a multiple of 8), and
/// the lower triangle of M accumulates block by block. Each product of two f32 is exact in
/// f64, so the only rounding is that of the f64 sums (as in a plain f64 GEMM).
///
/// From [`MIN_SPLIT_DIM`] rows on, the rows of G are summed in two halves (cut at a multiple
/// of GRAM_ROWS that depends on D only) and the two partial Grams added: with `join` the
/// halves run side by side, without it one after the other, and M has the same bits either
/// way. (Halves of the rows rather than of M: each side then reads and converts only its half
/// of G, and those streams, not the FMAs, are half the Gram's time.)
fn gram_matrix(cols: &[&[f32]], dim: usize, kernel: Kernel, join: Option<&impl Join>) -> Mat<f64> {
    let q = cols.len();
    let qp = q.div_ceil(8) * 8;
    let mid = if dim >= MIN_SPLIT_DIM { dim / 2 / GRAM_ROWS * GRAM_ROWS } else { dim };
    // acc[b * qp + a] = M[a][b] for a >= b (column-major, lower triangle used).
    let (mut acc, mut bottom) = (Vec::new(), Vec::new());
    let top_half = || acc = gram_rows(cols, 0, mid, kernel);
    let bottom_half = || {
        if mid < dim {
            bottom = gram_rows(cols, mid, dim, kernel);
        }
    };
    match join {
        Some(join) => join.join(top_half, bottom_half),
        None => Seq.join(top_half, bottom_half),
    }
    for (x, y) in acc.iter_mut().zip(&bottom) {
        *x += y;
    }
    Mat::from_fn(q, q, |i, j| if i >= j { acc[j * qp + i] } else { acc[i * qp + j] })
}

/// The lower triangle of the Gram of rows [lo, hi) of G, in [`gram_matrix`]'s layout.
fn gram_rows(cols: &[&[f32]], lo: usize, hi: usize, kernel: Kernel) -> Vec<f64> {
    let q = cols.len();
    let qp = q.div_ceil(8) * 8;
    let mut acc = vec![0.0f64; qp * qp];
    let mut pack = vec![0.0f64; GRAM_ROWS * qp];
    for r0 in (lo..hi).step_by(GRAM_ROWS) {
        gram_block(kernel, cols, r0, GRAM_ROWS.min(hi - r0), hi, qp, &mut pack, &mut acc);
    }
    acc
}

/// Step 3: A = G W for W row-major Q x r, rounded to f32 into `basis` (column-major D x r).
/// Returns the Gram C = Â^T Â (r x r, row-major, f64) of the rounded Â, accumulated block by
/// block in the same pass.
///
/// With `join`, the rows are cut at a multiple of [`PROJ_ROWS`] (so every block is the one
/// of a single thread): the first side computes the top rows and their share of C, the
/// second the bottom rows only; then the bottom's share of C is added block by block, in the
/// order of one thread, from the rounded basis (the values the block held). The same bits.
fn project(
    cols: &[&[f32]],
    dim: usize,
    w: &[f64],
    r: usize,
    kernel: Kernel,
    basis: &mut [f32],
    join: Option<&impl Join>,
) -> Vec<f64> {
    debug_assert!(basis.len() == dim * r && w.len() == cols.len() * r && r >= 1);
    let mut c4 = vec![[0.0f64; 4]; r * r];
    // The top side also accumulates C (~12% more work per row) and adds the bottom's share
    // after the join: it takes ~47% of the rows.
    let mid = (dim * 47 / 100) / PROJ_ROWS * PROJ_ROWS;
    match join {
        Some(join) if mid > 0 => {
            let (mut top, mut bottom): (Vec<&mut [f32]>, Vec<&mut [f32]>) =
                basis.chunks_exact_mut(dim).map(|col| col.split_at_mut(mid)).unzip();
            join.join(
                || project_rows(cols, dim, 0, w, kernel, &mut top, Some(&mut c4)),
                || project_rows(cols, dim, mid, w, kernel, &mut bottom, None),
            );
            let bottom: Vec<&[f32]> = bottom.iter().map(|c| &**c).collect();
            small_gram_of(&bottom, kernel, &mut c4);
        }
        _ => {
            let mut all: Vec<&mut [f32]> = basis.chunks_exact_mut(dim).collect();
            project_rows(cols, dim, 0, w, kernel, &mut all, Some(&mut c4));
        }
    }
    let mut c = vec![0.0f64; r * r];
    for j in 0..r {
        for k in 0..=j {
            let s = c4[j * r + k];
            c[j * r + k] = (s[0] + s[1]) + (s[2] + s[3]);
            c[k * r + j] = c[j * r + k];
        }
    }
    c
}

/// Rows [lo, lo + out[0].len()) of A = G W (lo a multiple of [`PROJ_ROWS`]) rounded to f32
/// into `out` (one slice per basis column); with `c4`, the Gram of the rounded rows
/// accumulates into it block by block.
fn project_rows(
    cols: &[&[f32]],
    dim: usize,
    lo: usize,
    w: &[f64],
    kernel: Kernel,
    out: &mut [&mut [f32]],
    mut c4: Option<&mut [[f64; 4]]>,
) {
    let r = out.len();
    let len = out[0].len();
    let mut blk = vec![0.0f64; PROJ_ROWS * r];
    let mut gblk = project_scratch(kernel, cols.len());
    for off in (0..len).step_by(PROJ_ROWS) {
        let (r0, rows) = (lo + off, PROJ_ROWS.min(len - off));
        project_block(kernel, cols, dim, r0, rows, w, r, &mut blk, &mut gblk);
        // Round to f32 (the basis), keep the rounded values, zero the rows up to a multiple of 4.
        let rows4 = rows.div_ceil(4) * 4;
        for (j, col) in out.iter_mut().enumerate() {
            let bj = &mut blk[j * PROJ_ROWS..j * PROJ_ROWS + rows4];
            for (o, x) in col[off..off + rows].iter_mut().zip(bj.iter_mut()) {
                *o = *x as f32;
                *x = *o as f64;
            }
            bj[rows..].fill(0.0);
        }
        if let Some(c4) = c4.as_deref_mut() {
            small_gram(&blk, rows4, r, kernel, c4);
        }
    }
}

/// The Gram of rows already rounded into `cols` (one slice per basis column, starting at a
/// multiple of [`PROJ_ROWS`]) added into `c4`, block by block as [`project_rows`] would.
fn small_gram_of(cols: &[&[f32]], kernel: Kernel, c4: &mut [[f64; 4]]) {
    let r = cols.len();
    let len = cols[0].len();
    let mut blk = vec![0.0f64; PROJ_ROWS * r];
    for off in (0..len).step_by(PROJ_ROWS) {
        let rows = PROJ_ROWS.min(len - off);
        let rows4 = rows.div_ceil(4) * 4;
        for (j, col) in cols.iter().enumerate() {
            let bj = &mut blk[j * PROJ_ROWS..j * PROJ_ROWS + rows4];
            for (x, &v) in bj.iter_mut().zip(&col[off..off + rows]) {
                *x = v as f64;
            }
            bj[rows..].fill(0.0);
        }
        small_gram(&blk, rows4, r, kernel, c4);
    }
}

/// Step 4a: the Cholesky factor C = R^T R (C symmetric r x r, row-major) of the Gram of the
/// rounded basis, column by column as modified Gram-Schmidt would orthogonalize the columns:
/// column j is dropped when its norm after removing the kept earlier columns,
/// sqrt(C_jj - sum_k R_kj^2), is not above 0.5 (it was numerically dependent on them).
/// Returns the kept columns and T = R^-1 (upper triangular, row-major, over the kept ones).
fn cholesky_inverse(c: &[f64], r: usize) -> (Vec<usize>, Vec<f64>) {
    let mut kept: Vec<usize> = Vec::with_capacity(r);
    // rk[kk * r + j] = R[kept[kk]][j].
    let mut rk = vec![0.0f64; r * r];
    for j in 0..r {
        for kk in 0..kept.len() {
            let k = kept[kk];
            let mut s = c[k * r + j];
            for ll in 0..kk {
                s -= rk[ll * r + k] * rk[ll * r + j];
            }
            rk[kk * r + j] = s / rk[kk * r + k];
        }
        let d = c[j * r + j] - (0..kept.len()).map(|kk| rk[kk * r + j].powi(2)).sum::<f64>();
        let nrm = d.max(0.0).sqrt();
        if nrm > 0.5 && nrm.is_finite() {
            rk[kept.len() * r + j] = nrm;
            kept.push(j);
        } else {
            for kk in 0..kept.len() {
                rk[kk * r + j] = 0.0;
            }
        }
    }
    // The kept square factor S (n x n), then T = S^-1 by back substitution, column by column.
    let n = kept.len();
    let s = |a: usize, b: usize| rk[a * r + kept[b]];
    let mut t = vec![0.0f64; n * n];
    for b in 0..n {
        t[b * n + b] = 1.0 / s(b, b);
        for a in (0..b).rev() {
            let mut acc = 0.0;
            for m in a + 1..=b {
                acc += s(a, m) * t[m * n + b];
            }
            t[a * n + b] = -acc / s(a, a);
        }
    }
    (kept, t)
}

/// Step 4b: column b of the new basis = sum_{a <= b} (column kept[a] of the old) T[a][b], in
/// f64, rounded to f32; in place, then `basis` is cut to the kept columns.
fn apply_inverse(basis: &mut Vec<f32>, dim: usize, kept: &[usize], t: &[f64], kernel: Kernel) {
    apply_inverse_cols(kernel, basis, dim, kept, t);
    basis.truncate(dim * kept.len());
}

fn svd_route(cols: &[&[f32]], dim: usize, rank: usize) -> Result<Parts> {
    let q = cols.len();
    let mut g = Vec::with_capacity(dim * q);
    for c in cols {
        g.extend(c.iter().map(|&v| v as f64));
    }
    if let Some(i) = g.iter().position(|v| !v.is_finite()) {
        return Err(Error::non_finite(format!("subspace: gradient entry {i} is not finite")));
    }
    let gm = MatRef::from_column_major_slice(&g, dim, q);
    let k = dim.min(q);
    let mut s = Diag::<f64>::zeros(k);
    let mut u = Mat::<f64>::zeros(dim, k);
    let mut v = Mat::<f64>::zeros(q, k);
    let scratch = svd_scratch::<f64>(dim, q, ComputeSvdVectors::Thin, ComputeSvdVectors::Thin, Par::Seq, Default::default());
    let mut mem = MemBuffer::new(scratch);
    svd(gm, s.as_mut(), Some(u.as_mut()), Some(v.as_mut()), Par::Seq, MemStack::new(&mut mem), Default::default())
        .map_err(|e| Error::state(format!("subspace: SVD failed: {e:?}")))?;
    let all: Vec<f64> = (0..k).map(|i| s[i]).collect();
    let r_eff = effective_rank(&all, rank)?;
    let mut basis = Vec::with_capacity(dim * r_eff);
    for j in 0..r_eff {
        let sg = sign_of(v.as_ref(), j);
        basis.extend((0..dim).map(|i| (u[(i, j)] * sg) as f32));
    }
    Ok((basis, all[..r_eff].to_vec(), all))
}

#[cfg(test)]
mod tests {
    use super::kernels::*;
    use super::*;
    use crate::join::{Pair, Reversed, Worker};
    use crate::rng::Rng;

    /// Modified Gram-Schmidt on the r column-major columns of `a` (D each), in place. Returns
    /// the indices of the columns kept (a column whose norm falls below 0.5 after removing the
    /// earlier kept columns is dropped: it was numerically dependent on them).
    fn mgs(a: &mut [f64], dim: usize, r: usize) -> Vec<usize> {
        let mut kept: Vec<usize> = Vec::with_capacity(r);
        for j in 0..r {
            let (done, rest) = a.split_at_mut(j * dim);
            let cj = &mut rest[..dim];
            for &k in &kept {
                let ck = &done[k * dim..(k + 1) * dim];
                let dot: f64 = ck.iter().zip(cj.iter()).map(|(x, y)| x * y).sum();
                for (y, x) in cj.iter_mut().zip(ck) {
                    *y -= dot * x;
                }
            }
            let nrm = cj.iter().map(|x| x * x).sum::<f64>().sqrt();
            if nrm > 0.5 && nrm.is_finite() {
                for y in cj.iter_mut() {
                    *y /= nrm;
                }
                kept.push(j);
            }
        }
        kept
    }

    /// Orthonormal columns (D x k, column-major f64) from Gaussian noise by MGS.
    fn random_orthonormal(d: usize, k: usize, rng: &mut Rng) -> Vec<f64> {
        let mut a: Vec<f64> = (0..d * k).map(|_| rng.normal()).collect();
        assert_eq!(mgs(&mut a, d, k).len(), k);
        a
    }

    /// G = U diag(s) V^T with known U (D x k), V (Q x k), as f32 column-major.
    fn known_matrix(d: usize, q: usize, s: &[f64], rng: &mut Rng) -> (Vec<f32>, Vec<f64>) {
        let k = s.len();
        let u = random_orthonormal(d, k, rng);
        let v = random_orthonormal(q, k, rng);
        let mut g = vec![0.0f32; d * q];
        for c in 0..q {
            for i in 0..d {
                let mut x = 0.0;
                for j in 0..k {
                    x += u[j * d + i] * s[j] * v[j * q + c];
                }
                g[c * d + i] = x as f32;
            }
        }
        (g, u)
    }

    fn max_orthonormality_error(b: &Subspace) -> f64 {
        let mut worst = 0.0f64;
        for i in 0..b.rank() {
            for j in 0..b.rank() {
                let dot: f64 = b.column(i).iter().zip(b.column(j)).map(|(&x, &y)| x as f64 * y as f64).sum();
                let target = if i == j { 1.0 } else { 0.0 };
                worst = worst.max((dot - target).abs());
            }
        }
        worst
    }

    /// || (I - A A^T) u || for a unit f64 vector u: how far u lies outside span(A).
    fn residual_outside(b: &Subspace, u: &[f64]) -> f64 {
        let mut r = u.to_vec();
        for j in 0..b.rank() {
            let c = b.column(j);
            let dot: f64 = c.iter().zip(u).map(|(&x, y)| x as f64 * y).sum();
            for (ri, &ci) in r.iter_mut().zip(c) {
                *ri -= dot * ci as f64;
            }
        }
        r.iter().map(|x| x * x).sum::<f64>().sqrt()
    }

    #[test]
    fn recovers_known_dominant_directions_both_methods() {
        let mut rng = Rng::new(1);
        let (d, q) = (3000, 24);
        // 6 strong directions, then a weaker tail: the top-6 basis must span the strong ones.
        let s = [100.0, 80.0, 50.0, 30.0, 20.0, 10.0, 1.0, 0.5, 0.2];
        let (g, u) = known_matrix(d, q, &s, &mut rng);
        for method in [SubspaceMethod::Gram, SubspaceMethod::ThinSvd] {
            let b = Subspace::from_matrix(&g, d, q, 6, method).unwrap();
            assert_eq!(b.rank(), 6);
            assert!(max_orthonormality_error(&b) < 1e-6, "{method:?}: {}", max_orthonormality_error(&b));
            for j in 0..6 {
                let res = residual_outside(&b, &u[j * d..(j + 1) * d]);
                assert!(res < 1e-4, "{method:?} direction {j}: residual {res}");
                assert!((b.singular_values()[j] - s[j]).abs() < 1e-3 * s[j], "{method:?} {:?}", b.singular_values());
            }
            // Weaker directions are outside the rank-6 basis.
            assert!(residual_outside(&b, &u[6 * d..7 * d]) > 0.99);
            let e = b.energy_fraction();
            let tot: f64 = s.iter().map(|x| x * x).sum();
            let top: f64 = s[..6].iter().map(|x| x * x).sum();
            assert!((e - top / tot).abs() < 1e-5, "{e}");
        }
        // Both methods give the same basis, signs included.
        let a = Subspace::from_matrix(&g, d, q, 6, SubspaceMethod::Gram).unwrap();
        let b = Subspace::from_matrix(&g, d, q, 6, SubspaceMethod::ThinSvd).unwrap();
        let diff = a.basis().iter().zip(b.basis()).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
        assert!(diff < 1e-4, "{diff}");
    }

    #[test]
    fn ill_conditioned_gram_route_stays_orthonormal() {
        let mut rng = Rng::new(2);
        let (d, q) = (2000, 16);
        let s = [1e3, 1e1, 1e-1, 1e-2]; // kappa = 1e5, kappa^2 = 1e10
        let (g, u) = known_matrix(d, q, &s, &mut rng);
        let b = Subspace::from_matrix(&g, d, q, 4, SubspaceMethod::Gram).unwrap();
        assert_eq!(b.rank(), 4);
        assert!(max_orthonormality_error(&b) < 1e-6, "{}", max_orthonormality_error(&b));
        for j in 0..3 {
            assert!(residual_outside(&b, &u[j * d..(j + 1) * d]) < 1e-3);
        }
    }

    #[test]
    fn rank_deficient_gives_fewer_columns() {
        let mut rng = Rng::new(3);
        let (d, q) = (500, 20);
        let (g, u) = known_matrix(d, q, &[5.0, 3.0, 2.0], &mut rng);
        for method in [SubspaceMethod::Gram, SubspaceMethod::ThinSvd] {
            let b = Subspace::from_matrix(&g, d, q, 15, method).unwrap();
            assert_eq!(b.rank(), 3, "{method:?} {:?}", &b.all_singular_values()[..5]);
            assert_eq!(b.requested_rank(), 15);
            assert!(max_orthonormality_error(&b) < 1e-6);
            for j in 0..3 {
                assert!(residual_outside(&b, &u[j * d..(j + 1) * d]) < 1e-4);
            }
        }
        // Fewer snapshots than r: at most Q directions.
        let few = Subspace::from_matrix(&g[..d * 2], d, 2, 15, SubspaceMethod::Gram).unwrap();
        assert_eq!(few.rank(), 2);
        // Identical snapshots: one direction, the normalized snapshot.
        let one: Vec<f32> = (0..d).map(|i| (i as f32).sin()).collect();
        let rep: Vec<f32> = one.iter().cycle().take(d * 8).copied().collect();
        let b = Subspace::from_matrix(&rep, d, 8, 15, SubspaceMethod::Gram).unwrap();
        assert_eq!(b.rank(), 1);
        let n = one.iter().map(|&x| (x as f64).powi(2)).sum::<f64>().sqrt();
        let dot: f64 = b.column(0).iter().zip(&one).map(|(&a, &x)| a as f64 * x as f64).sum::<f64>() / n;
        assert!((dot.abs() - 1.0).abs() < 1e-6, "{dot}");
        // D < Q.
        let small: Vec<f32> = (0..3 * 10).map(|_| rng.normal() as f32).collect();
        let b = Subspace::from_matrix(&small, 3, 10, 15, SubspaceMethod::Gram).unwrap();
        assert_eq!(b.rank(), 3);
        assert_eq!(b.all_singular_values().len(), 3);
    }

    #[test]
    fn zero_empty_and_non_finite_are_errors() {
        use crate::error::ErrorKind::*;
        let z = vec![0.0f32; 100 * 5];
        for method in [SubspaceMethod::Gram, SubspaceMethod::ThinSvd] {
            assert_eq!(Subspace::from_matrix(&z, 100, 5, 3, method).unwrap_err().kind, InvalidState);
            let mut bad = vec![1.0f32; 500];
            bad[77] = f32::NAN;
            assert_eq!(Subspace::from_matrix(&bad, 100, 5, 3, method).unwrap_err().kind, NonFinite);
            bad[77] = f32::INFINITY;
            assert_eq!(Subspace::from_matrix(&bad, 100, 5, 3, method).unwrap_err().kind, NonFinite);
        }
        assert!(Subspace::from_columns(&[], 3, SubspaceMethod::Gram).is_err());
        assert!(Subspace::from_matrix(&z, 100, 4, 3, SubspaceMethod::Gram).is_err());
        assert!(Subspace::from_matrix(&[1.0; 10], 10, 1, 0, SubspaceMethod::Gram).is_err());
        let a = [1.0f32; 4];
        let b = [1.0f32; 5];
        assert!(Subspace::from_columns(&[&a, &b], 1, SubspaceMethod::Gram).is_err());
        let h = GradientHistory::new(4, 3, 1).unwrap();
        assert_eq!(Subspace::from_history(&h, 2, SubspaceMethod::Gram).unwrap_err().kind, InvalidState);
    }

    #[test]
    fn apply_and_project() {
        let mut rng = Rng::new(4);
        let (d, q) = (1000, 12);
        let g: Vec<f32> = (0..d * q).map(|_| rng.normal() as f32).collect();
        let b = Subspace::from_matrix(&g, d, q, 5, SubspaceMethod::Gram).unwrap();
        let theta: Vec<f32> = (0..d).map(|i| i as f32 * 1e-3).collect();
        let z = [0.01, -0.02, 0.0, 0.005, 0.003];
        let mut out = vec![0.0f32; d];
        b.apply(&theta, &z, &mut out).unwrap();
        for i in (0..d).step_by(97) {
            let mut e = theta[i] as f64;
            for (j, zj) in z.iter().enumerate() {
                e += b.column(j)[i] as f64 * zj;
            }
            assert!((out[i] as f64 - e).abs() < 1e-6);
        }
        // A^T (theta + A z - theta) = z (orthonormal basis).
        let delta: Vec<f32> = out.iter().zip(&theta).map(|(a, b)| a - b).collect();
        let zz = b.project(&delta).unwrap();
        for (a, b) in zz.iter().zip(&z) {
            assert!((a - b).abs() < 1e-5, "{zz:?}");
        }
        // z = 0 reproduces theta exactly.
        b.apply(&theta, &[0.0; 5], &mut out).unwrap();
        assert_eq!(out, theta);
        assert!(b.apply(&theta, &[0.0; 4], &mut out).is_err());
        assert!(b.apply(&theta[..10], &[0.0; 5], &mut out).is_err());
        assert!(b.apply(&theta, &[f64::NAN, 0.0, 0.0, 0.0, 0.0], &mut out).is_err());
        assert!(b.project(&theta[..3]).is_err());
    }

    #[test]
    fn history_order_does_not_change_the_span() {
        let mut rng = Rng::new(5);
        let d = 300;
        let mut h = GradientHistory::new(d, 6, 1).unwrap();
        let snaps: Vec<Vec<f32>> = (0..9).map(|_| (0..d).map(|_| rng.normal() as f32).collect()).collect();
        for s in &snaps {
            h.push(s).unwrap();
        }
        let b = Subspace::from_history(&h, 3, SubspaceMethod::Gram).unwrap();
        let mut cols: Vec<&[f32]> = snaps[3..].iter().map(|v| v.as_slice()).collect();
        cols.reverse();
        let c = Subspace::from_columns(&cols, 3, SubspaceMethod::Gram).unwrap();
        for j in 0..3 {
            let u: Vec<f64> = c.column(j).iter().map(|&x| x as f64).collect();
            assert!(residual_outside(&b, &u) < 1e-4);
        }
    }

    // ---- The faer-based Gram route before the hand-written kernels (reference) ----

    const BLOCK_ROWS: usize = 2048;

    /// Rows [r0, r1) of the columns as a column-major f64 block (rows x q).
    fn load_block(cols: &[&[f32]], r0: usize, r1: usize, buf: &mut Vec<f64>) {
        buf.clear();
        buf.reserve((r1 - r0) * cols.len());
        for c in cols {
            buf.extend(c[r0..r1].iter().map(|&v| v as f64));
        }
    }

    /// M = G^T G by faer's lower-triangular GEMM over f64 blocks of 2048 rows.
    fn gram_matrix_faer(cols: &[&[f32]], dim: usize) -> Mat<f64> {
        use faer::linalg::matmul::triangular::{matmul as tri_matmul, BlockStructure};
        let q = cols.len();
        let mut m = Mat::<f64>::zeros(q, q);
        let mut buf = Vec::new();
        for r0 in (0..dim).step_by(BLOCK_ROWS) {
            let r1 = (r0 + BLOCK_ROWS).min(dim);
            load_block(cols, r0, r1, &mut buf);
            let b = MatRef::from_column_major_slice(&buf, r1 - r0, q);
            tri_matmul(
                m.as_mut(),
                BlockStructure::TriangularLower,
                faer::Accum::Add,
                b.transpose(),
                BlockStructure::Rectangular,
                b,
                BlockStructure::Rectangular,
                1.0,
                Par::Seq,
            );
        }
        for j in 0..q {
            for i in 0..j {
                m[(i, j)] = m[(j, i)];
            }
        }
        m
    }

    /// A = G W (column-major D x r) by faer's GEMM over f64 blocks of 2048 rows.
    fn project_faer(cols: &[&[f32]], dim: usize, w: &[f64], r: usize) -> Vec<f64> {
        let q = cols.len();
        let wm = Mat::<f64>::from_fn(q, r, |i, j| w[i * r + j]);
        let mut a = vec![0.0f64; dim * r];
        let mut buf = Vec::new();
        let mut blk = Mat::<f64>::zeros(BLOCK_ROWS.min(dim), r);
        for r0 in (0..dim).step_by(BLOCK_ROWS) {
            let r1 = (r0 + BLOCK_ROWS).min(dim);
            let rows = r1 - r0;
            load_block(cols, r0, r1, &mut buf);
            let b = MatRef::from_column_major_slice(&buf, rows, q);
            let mut out = blk.as_mut().subrows_mut(0, rows);
            faer::linalg::matmul::matmul(out.as_mut(), faer::Accum::Replace, b, wm.as_ref(), 1.0, Par::Seq);
            for j in 0..r {
                for i in 0..rows {
                    a[j * dim + r0 + i] = out[(i, j)];
                }
            }
        }
        a
    }

    /// Worst |x - y| / sqrt(M_aa M_bb) over the entries (the Cauchy-Schwarz scale of entry a, b).
    fn gram_rel_diff(x: &Mat<f64>, y: &Mat<f64>) -> f64 {
        let q = x.nrows();
        let mut worst = 0.0f64;
        for a in 0..q {
            for b in 0..q {
                let scale = (y[(a, a)] * y[(b, b)]).sqrt().max(f64::MIN_POSITIVE);
                worst = worst.max((x[(a, b)] - y[(a, b)]).abs() / scale);
            }
        }
        worst
    }

    fn random_columns(d: usize, q: usize, rng: &mut Rng) -> Vec<f32> {
        // A decaying spectrum plus noise, as in examples/bench_search.rs.
        let k = 12.min(q);
        let u: Vec<f32> = (0..d * k).map(|_| rng.normal() as f32).collect();
        let mut g = vec![0.0f32; d * q];
        for c in 0..q {
            let col = &mut g[c * d..(c + 1) * d];
            for j in 0..k {
                let wj = rng.normal() as f32 / (1.0 + j as f32);
                for (x, uj) in col.iter_mut().zip(&u[j * d..(j + 1) * d]) {
                    *x += wj * uj;
                }
            }
            for x in col.iter_mut() {
                *x += 0.05 * rng.normal() as f32;
            }
        }
        g
    }

    #[test]
    fn gram_kernels_match_faer_reference() {
        let mut rng = Rng::new(6);
        // Odd sizes: partial row blocks, Q not a multiple of 8, Q < 8, D < Q, Q above 64.
        for &(d, q) in &[(3001, 64), (1000, 61), (517, 7), (96, 17), (5, 9), (1, 3), (300, 130), (40, 203)] {
            let g = random_columns(d, q, &mut rng);
            let cols: Vec<&[f32]> = g.chunks_exact(d).collect();
            let reference = gram_matrix_faer(&cols, d);
            let portable = gram_matrix(&cols, d, Kernel::Portable, None::<&Seq>);
            let detected = gram_matrix(&cols, d, Kernel::detect(), None::<&Seq>);
            let e1 = gram_rel_diff(&portable, &reference);
            let e2 = gram_rel_diff(&detected, &reference);
            let e3 = gram_rel_diff(&detected, &portable);
            assert!(e1 < 1e-12 && e2 < 1e-12 && e3 < 1e-12, "d {d} q {q}: {e1:e} {e2:e} {e3:e}");
            for i in 0..q {
                for j in 0..q {
                    assert_eq!(detected[(i, j)], detected[(j, i)]);
                }
            }
            // The projection: both kernels against faer (f64, relative to |g_i| |w_j|, plus
            // the f32 rounding), and the Gram of the rounded basis.
            for r in [1, 5, 6, 7, 15] {
                let w: Vec<f64> = (0..q * r).map(|_| rng.normal()).collect();
                let reference = project_faer(&cols, d, &w, r);
                for kernel in [Kernel::Portable, Kernel::detect()] {
                    let mut basis = vec![0.0f32; d * r];
                    let c = project(&cols, d, &w, r, kernel, &mut basis, None::<&Seq>);
                    for j in 0..r {
                        let wn = (0..q).map(|k| w[k * r + j].powi(2)).sum::<f64>().sqrt();
                        for i in 0..d {
                            let gn = (0..q).map(|k| (g[k * d + i] as f64).powi(2)).sum::<f64>().sqrt();
                            let (x, y) = (reference[j * d + i], basis[j * d + i] as f64);
                            let tol = 1e-13 * gn * wn + 6e-8 * x.abs();
                            assert!((x - y).abs() <= tol, "{kernel:?} d {d} q {q} r {r} ({i}, {j}): {x} {y}");
                        }
                    }
                    for j in 0..r {
                        for k in 0..r {
                            let (bj, bk) = (&basis[j * d..(j + 1) * d], &basis[k * d..(k + 1) * d]);
                            let e: f64 = bj.iter().zip(bk).map(|(&x, &y)| x as f64 * y as f64).sum();
                            let nj: f64 = bj.iter().map(|&x| (x as f64).powi(2)).sum();
                            let nk: f64 = bk.iter().map(|&x| (x as f64).powi(2)).sum();
                            let scale = (nj * nk).sqrt().max(f64::MIN_POSITIVE);
                            assert!((c[j * r + k] - e).abs() <= 1e-13 * scale, "{kernel:?} C[{j}][{k}] {} {e}", c[j * r + k]);
                        }
                    }
                }
            }
        }
    }

    /// The route before the hand-written kernels: faer Gram and projection, MGS in f64.
    fn gram_route_reference(cols: &[&[f32]], dim: usize, rank: usize) -> Result<Parts> {
        let m = gram_matrix_faer(cols, dim);
        let (all, w, r_eff) = eigen_weights(&m, dim, rank)?;
        let mut a = project_faer(cols, dim, &w, r_eff);
        let kept = mgs(&mut a, dim, r_eff);
        if kept.is_empty() {
            return Err(Error::state("subspace: no numerically independent gradient direction"));
        }
        let svals: Vec<f64> = kept.iter().map(|&j| all[j]).collect();
        let mut basis = Vec::with_capacity(dim * kept.len());
        for &j in &kept {
            basis.extend(a[j * dim..(j + 1) * dim].iter().map(|&x| x as f32));
        }
        Ok((basis, svals, all))
    }

    #[test]
    fn gram_route_matches_faer_mgs_reference() {
        let mut rng = Rng::new(7);
        let mut cases: Vec<(usize, usize, Vec<f32>)> = Vec::new();
        for &(d, q) in &[(3001, 64), (1000, 61), (517, 7), (40, 17)] {
            cases.push((d, q, random_columns(d, q, &mut rng)));
        }
        // Ill-conditioned (kappa = 1e5) and rank-deficient.
        cases.push((2000, 16, known_matrix(2000, 16, &[1e3, 1e1, 1e-1, 1e-2], &mut rng).0));
        cases.push((500, 20, known_matrix(500, 20, &[5.0, 3.0, 2.0], &mut rng).0));
        for (d, q, g) in &cases {
            let (d, q) = (*d, *q);
            let cols: Vec<&[f32]> = g.chunks_exact(d).collect();
            let (b_ref, s_ref, all_ref) = gram_route_reference(&cols, d, 15).unwrap();
            for kernel in [Kernel::Portable, Kernel::detect()] {
                let (b, s, all) = gram_route_with(&cols, d, 15, kernel, &Seq).unwrap();
                assert_eq!(s.len(), s_ref.len(), "{kernel:?} d {d} q {q}");
                // Eigenvalues of M agree to the Gram's rounding (~1e-13 s_1^2; the smallest
                // singular values are at the noise floor sqrt(eps) s_1 and differ as much).
                for (x, y) in s.iter().zip(&s_ref).chain(all.iter().zip(&all_ref)) {
                    assert!((x * x - y * y).abs() <= 1e-11 * all_ref[0].powi(2), "{kernel:?} d {d} q {q}: {x} {y}");
                }
                let diff = b.iter().zip(&b_ref).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
                assert!(diff < 1e-5, "{kernel:?} d {d} q {q}: {diff}");
                let sub =
                    Subspace { dim: d, requested_rank: 15, basis: b, singular_values: s, all_singular_values: all, seconds: 0.0 };
                assert!(max_orthonormality_error(&sub) < 1e-6, "{kernel:?} d {d} q {q}: {}", max_orthonormality_error(&sub));
            }
        }
    }

    /// `threads = 2` splits the Gram (halves of the rows of G) and the projection (rows) between
    /// the two sides of the join: M, the basis, the Gram of the rounded basis and the whole
    /// route give the same bits as on one thread, with the halves run in reverse order on
    /// one thread and on the agent's real worker, for both kernels. Sizes: above the split
    /// threshold, a partial last block, Q below 8, not a multiple of 8, above 64.
    #[test]
    fn split_passes_are_bit_identical() {
        let worker = Worker::start().unwrap();
        let pair = Pair(Some(&worker));
        let mut rng = Rng::new(8);
        for &(d, q) in &[(MIN_SPLIT_DIM + 37, 64), (9000, 61), (5003, 7), (4200, 130)] {
            let g = random_columns(d, q, &mut rng);
            let cols: Vec<&[f32]> = g.chunks_exact(d).collect();
            let bits = |m: &Mat<f64>| (0..q * q).map(|e| m[(e / q, e % q)].to_bits()).collect::<Vec<u64>>();
            for kernel in [Kernel::Portable, Kernel::detect()] {
                let m1 = bits(&gram_matrix(&cols, d, kernel, None::<&Seq>));
                assert_eq!(m1, bits(&gram_matrix(&cols, d, kernel, Some(&Reversed))), "{kernel:?} d {d} q {q}: M reversed");
                assert_eq!(m1, bits(&gram_matrix(&cols, d, kernel, Some(&pair))), "{kernel:?} d {d} q {q}: M worker");
                let r = 15.min(q);
                let w: Vec<f64> = (0..q * r).map(|_| rng.normal()).collect();
                // The basis and the Gram of the rounded basis, as bits, from one projection.
                let run = |proj: &dyn Fn(&mut [f32]) -> Vec<f64>| {
                    let mut basis = vec![0.0f32; d * r];
                    let c = proj(&mut basis);
                    (basis.iter().map(|x| x.to_bits()).collect::<Vec<u32>>(), c.iter().map(|x| x.to_bits()).collect::<Vec<u64>>())
                };
                let want = run(&|b| project(&cols, d, &w, r, kernel, b, None::<&Seq>));
                assert!(want == run(&|b| project(&cols, d, &w, r, kernel, b, Some(&Reversed))), "{kernel:?} d {d} q {q}: reversed");
                assert!(want == run(&|b| project(&cols, d, &w, r, kernel, b, Some(&pair))), "{kernel:?} d {d} q {q}: worker");
                let whole = gram_route_with(&cols, d, 15, kernel, &Seq).unwrap();
                assert_eq!(whole, gram_route_with(&cols, d, 15, kernel, &pair).unwrap(), "{kernel:?} d {d} q {q}: route");
            }
        }
    }

    #[test]
    fn cholesky_inverse_drops_dependent_columns_like_mgs() {
        // Columns 0, 1 orthonormal; column 2 = column 0 (dependent); column 3 = 0.8 e_2 + 0.6 e_0
        // (norm 0.8 after removing column 0: kept).
        let d = 64;
        let mut a = vec![0.0f32; d * 4];
        a[0] = 1.0;
        a[d + 1] = 1.0;
        a[2 * d] = 1.0;
        a[3 * d + 2] = 0.8;
        a[3 * d] = 0.6;
        let r = 4;
        let mut c = vec![0.0f64; r * r];
        for j in 0..r {
            for k in 0..r {
                c[j * r + k] = (0..d).map(|i| a[j * d + i] as f64 * a[k * d + i] as f64).sum();
            }
        }
        let (kept, t) = cholesky_inverse(&c, r);
        assert_eq!(kept, vec![0, 1, 3]);
        for kernel in [Kernel::Portable, Kernel::detect()] {
            let mut b = a.clone();
            apply_inverse(&mut b, d, &kept, &t, kernel);
            assert_eq!(b.len(), 3 * d);
            let mut e = vec![0.0f32; 3 * d];
            e[0] = 1.0;
            e[d + 1] = 1.0;
            e[2 * d + 2] = 1.0;
            let diff = b.iter().zip(&e).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
            assert!(diff < 1e-7, "{kernel:?} {diff}");
        }
    }

    /// CPU time of this thread in seconds.
    fn cpu_s() -> f64 {
        let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
        // SAFETY: valid pointer to a timespec; the clock id is a constant supported on Linux.
        unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
        ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
    }

    /// Minimum wall-clock ms of `f` over `reps` runs, and its last result.
    fn min_wall_ms<T>(reps: usize, mut f: impl FnMut() -> T) -> (f64, T) {
        let mut best = f64::INFINITY;
        let mut out = None;
        for _ in 0..reps {
            let t = Instant::now();
            let x = std::hint::black_box(f());
            best = best.min(t.elapsed().as_secs_f64() * 1e3);
            out = Some(x);
        }
        (best, out.unwrap())
    }

    /// Minimum thread-CPU ms of `f` over `reps` runs, and its last result.
    fn min_ms<T>(reps: usize, mut f: impl FnMut() -> T) -> (f64, T) {
        let mut best = f64::INFINITY;
        let mut out = None;
        for _ in 0..reps {
            let c = cpu_s();
            let x = std::hint::black_box(f());
            best = best.min((cpu_s() - c) * 1e3);
            out = Some(x);
        }
        (best, out.unwrap())
    }

    /// Per-phase thread-CPU time of the Gram route (the faer + MGS route before vs the
    /// current kernels):
    /// `cargo test --release -p tfms3 --lib search::subspace::tests::phase_timings -- --ignored --nocapture`.
    #[test]
    #[ignore]
    fn phase_timings() {
        let (q, r, reps) = (64, 15, 7);
        println!("kernel: {:?}; thread-CPU ms, minimum of {reps} runs", Kernel::detect());
        for d in [71_942, 300_000] {
            let mut rng = Rng::new(1);
            let g = random_columns(d, q, &mut rng);
            let cols: Vec<&[f32]> = g.chunks_exact(d).collect();
            let k = Kernel::detect();
            let (t_gram_old, m_old) = min_ms(reps, || gram_matrix_faer(&cols, d));
            let (t_gram, m) = min_ms(reps, || gram_matrix(&cols, d, k, None::<&Seq>));
            #[cfg(target_arch = "x86_64")]
            if k == Kernel::Avx2 {
                let qp = 64;
                let mut pack = vec![0.0f64; GRAM_ROWS * qp];
                let mut acc = vec![0.0f64; qp * qp];
                let (t_pack, _) = min_ms(reps, || {
                    for r0 in (0..d).step_by(GRAM_ROWS) {
                        // SAFETY: AVX2 detected; the columns have d values.
                        unsafe { pack_rows_avx2(&cols, d, r0, GRAM_ROWS.min(d - r0), qp, &mut pack) };
                    }
                    pack[7]
                });
                let (t_kern, _) = min_ms(reps, || {
                    for _ in (0..d).step_by(GRAM_ROWS) {
                        // SAFETY: AVX2 detected.
                        unsafe { gram_block_avx2(&pack, qp, &mut acc, &[], 0) };
                    }
                    acc[7]
                });
                let (r_eff, w) = (15, vec![0.5f64; q * 15]);
                let mut blk = vec![0.0f64; PROJ_ROWS * r_eff];
                let mut gblk = vec![0.0f64; q * PROJ_ROWS];
                let (t_pk, _) = min_ms(reps, || {
                    for _ in (0..d).step_by(PROJ_ROWS) {
                        // SAFETY: AVX2 detected; the columns have d values.
                        unsafe { project_block_avx2(&cols, d, 0, PROJ_ROWS, &w, r_eff, &mut blk, &mut gblk) };
                    }
                    blk[7]
                });
                let mut c4 = vec![[0.0f64; 4]; r_eff * r_eff];
                let (t_sg, _) = min_ms(reps, || {
                    for _ in (0..d).step_by(PROJ_ROWS) {
                        // SAFETY: AVX2 detected.
                        unsafe { small_gram_avx2(&blk, PROJ_ROWS, r_eff, &mut c4) };
                    }
                    c4[7][0]
                });
                println!(
                    "D {d}: projection L1 kernel only {t_pk:.1} ms ({:.1} GFLOP/s), small Gram L1 only {t_sg:.1} ms",
                    2.0 * 64.0 * 15.0 * d as f64 / 1e6 / t_pk
                );
                let gflop = 2.0 * 2304.0 * d as f64 / 1e9;
                println!("D {d}: pack only {t_pack:.1} ms, L1 kernel only {t_kern:.1} ms ({:.1} GFLOP/s)", gflop / t_kern * 1e3);
            }
            let (t_evd, (_, w, r_eff)) = min_ms(reps, || eigen_weights(&m, d, r).unwrap());
            let (t_proj_old, a_old) = min_ms(reps, || project_faer(&cols, d, &w, r_eff));
            let (t_proj, (basis, c)) = min_ms(reps, || {
                let mut basis = vec![0.0f32; d * r_eff];
                let c = project(&cols, d, &w, r_eff, k, &mut basis, None::<&Seq>);
                (basis, c)
            });
            let (t_clone_old, _) = min_ms(reps, || a_old.clone());
            let (t_orth_old, _) = min_ms(reps, || {
                let mut a2 = a_old.clone();
                mgs(&mut a2, d, r_eff)
            });
            let (kept, t) = cholesky_inverse(&c, r_eff);
            let n = kept.len();
            let dev = (0..n * n).map(|e| (t[e] - f64::from(u8::from(e / n == e % n))).abs()).fold(0.0, f64::max);
            println!("D {d}: max |R^-1 - I| = {dev:.1e} (the sweep is skipped below {SKIP_TOL:.0e})");
            let (t_clone, _) = min_ms(reps, || basis.clone());
            let (t_orth, _) = min_ms(reps, || {
                let mut b = basis.clone();
                let (kept, t) = cholesky_inverse(&c, r_eff);
                apply_inverse(&mut b, d, &kept, &t, k);
                b
            });
            // `threads = 2`: the agent's worker takes half of the Gram and of the projection;
            // wall time (two threads), the same run's one-thread wall time beside it.
            let worker = Worker::start().unwrap();
            let (w1, b1) = min_wall_ms(reps, || Subspace::from_columns(&cols, r, SubspaceMethod::Gram).unwrap());
            let (w2, b2) =
                min_wall_ms(reps, || Subspace::from_columns_join(&cols, r, SubspaceMethod::Gram, &Pair(Some(&worker))).unwrap());
            assert_eq!(b1.basis, b2.basis);
            let pair = Pair(Some(&worker));
            let (g1, _) = min_wall_ms(reps, || gram_matrix(&cols, d, k, None::<&Seq>));
            let (g2, _) = min_wall_ms(reps, || gram_matrix(&cols, d, k, Some(&pair)));
            let mut bw = vec![0.0f32; d * r_eff];
            let (p1, _) = min_wall_ms(reps, || project(&cols, d, &w, r_eff, k, &mut bw, None::<&Seq>));
            let (p2, _) = min_wall_ms(reps, || project(&cols, d, &w, r_eff, k, &mut bw, Some(&pair)));
            println!(
                "D {d}: wall, 1 thread / 2 threads: whole basis {w1:.1} / {w2:.1} ms ({:.2}x), gram {g1:.1} / {g2:.1} ms, \
                 projection {p1:.1} / {p2:.1} ms",
                w1 / w2
            );
            let (t_total_old, _) = min_ms(reps, || gram_route_reference(&cols, d, r).unwrap());
            let (t_total, _) = min_ms(reps, || Subspace::from_columns(&cols, r, SubspaceMethod::Gram).unwrap());
            println!(
                "D {d}: gram {t_gram_old:.1} -> {t_gram:.1} (rel diff {:.1e}) | evd {t_evd:.2} | projection {t_proj_old:.1} -> {t_proj:.1} \
                 | re-orthonormalization {:.1} -> {:.1} | whole basis {t_total_old:.1} -> {t_total:.1} ms",
                gram_rel_diff(&m, &m_old),
                t_orth_old - t_clone_old,
                t_orth - t_clone,
            );
        }
    }
}
