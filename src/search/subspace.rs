//! The search subspace: A = U_r, the top-r left singular vectors of the D x Q gradient
//! matrix G (Section III-B, Algorithm 2 lines 1-2), and the map z -> theta_base + A z
//! (Eq. 1).
//!
//! # Storage
//! A is `f32`, column-major (D x r_eff, each basis vector contiguous). The parameters theta
//! are `f32`, so an `f32` basis loses nothing that matters (its orthonormality error is
//! ~1e-7, far below what one f32 rounding of theta + A z does anyway), halves the memory
//! (Humanoid: 9.6 MB instead of 19) and the bandwidth of `apply`, which runs once per
//! rollout. Everything is *computed* in `f64` and rounded once at the end.
//!
//! # Method (default: [`SubspaceMethod::Gram`])
//! 1. Gram matrix M = G^T G (Q x Q) in f64, accumulated over blocks of 2048 rows (each
//!    block converted f32 -> f64, then one faer lower-triangular GEMM, `Par::Seq`); no
//!    D x Q f64 copy.
//! 2. `self_adjoint_evd` of M (f64): M = V diag(s^2) V^T.
//! 3. A = G V_r diag(1/s_r), again blockwise in f64.
//! 4. Re-orthonormalization: one pass of modified Gram-Schmidt over the r_eff columns in
//!    f64. The Gram route squares the condition number: the computed columns are orthogonal
//!    only to about eps_f64 * (s_1/s_i)^2, so this pass makes them orthonormal to f64
//!    precision (they are then rounded to f32).
//!
//! [`SubspaceMethod::ThinSvd`] (a faer thin SVD of the f64 copy of G) is the reference; it is
//! 3-4x slower (see bench/RESULTS.md) and used in tests to check the Gram route.
//!
//! # Rank rule
//! Singular values s_1 >= s_2 >= ... are those of G. Direction i (of the first
//! min(r, Q, D)) is kept iff `s_i > RANK_RTOL * s_1` with `RANK_RTOL = 1e-6`; the Gram route
//! resolves s_i only down to about sqrt(eps_f64) * s_1 = 1.5e-8 s_1, so the threshold is two
//! orders above that noise floor. A direction whose column loses more than half its norm in
//! the re-orthonormalization (numerically dependent) is also dropped. The basis then has
//! `rank() = r_eff < r` columns and the search works in r_eff dimensions: the z vectors of
//! the round have r_eff entries. All-zero gradients (s_1 = 0), no snapshots, and NaN/inf
//! entries are errors.
//!
//! # Sign convention
//! Singular vectors are defined up to sign; each is fixed so that the entry of largest
//! magnitude of its right singular vector v_i (its coefficients over the Q snapshots) is
//! positive (ties: the latest such entry), which makes the basis deterministic.

use crate::error::{Error, Result};
use crate::search::gradient_history::GradientHistory;
use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::evd::{self_adjoint_evd, self_adjoint_evd_scratch, ComputeEigenvectors};
use faer::linalg::matmul::matmul;
use faer::linalg::matmul::triangular::{matmul as tri_matmul, BlockStructure};
use faer::linalg::svd::{svd, svd_scratch, ComputeSvdVectors};
use faer::diag::Diag;
use faer::{Accum, Mat, MatRef, Par};
use std::time::Instant;

/// Relative singular-value threshold of the rank rule (see the module docs).
pub const RANK_RTOL: f64 = 1e-6;
/// Rows per block in the blocked Gram / projection products.
const BLOCK_ROWS: usize = 2048;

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
        if history.is_empty() {
            return Err(Error::state("subspace: no actor-gradient snapshots yet"));
        }
        Self::from_columns(&history.columns(), rank, method)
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
            SubspaceMethod::Gram => gram_route(cols, dim, rank)?,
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
        Ok((0..self.rank())
            .map(|j| self.column(j).iter().zip(v).map(|(&a, &x)| a as f64 * x as f64).sum())
            .collect())
    }
}


/// Convert rows [r0, r1) of the columns to a column-major f64 block (rows x q).
fn load_block(cols: &[&[f32]], r0: usize, r1: usize, buf: &mut Vec<f64>) {
    let rows = r1 - r0;
    buf.clear();
    buf.reserve(rows * cols.len());
    for c in cols {
        buf.extend(c[r0..r1].iter().map(|&v| v as f64));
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

fn gram_route(cols: &[&[f32]], dim: usize, rank: usize) -> Result<Parts> {
    let q = cols.len();
    // 1. M = G^T G, blockwise in f64.
    let mut m = Mat::<f64>::zeros(q, q);
    let mut buf = Vec::new();
    for r0 in (0..dim).step_by(BLOCK_ROWS) {
        let r1 = (r0 + BLOCK_ROWS).min(dim);
        load_block(cols, r0, r1, &mut buf);
        let b = MatRef::from_column_major_slice(&buf, r1 - r0, q);
        // Only the lower triangle (M is symmetric): half the flops of a full GEMM.
        tri_matmul(
            m.as_mut(),
            BlockStructure::TriangularLower,
            Accum::Add,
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
    // A NaN/inf anywhere in G shows up on the diagonal (sum of squares).
    if (0..q).any(|i| !m[(i, i)].is_finite()) {
        return Err(Error::non_finite("subspace: gradient snapshots contain NaN or infinite values"));
    }
    // 2. Eigendecomposition (ascending eigenvalues).
    let mut evals = Diag::<f64>::zeros(q);
    let mut evecs = Mat::<f64>::zeros(q, q);
    let scratch = self_adjoint_evd_scratch::<f64>(q, ComputeEigenvectors::Yes, Par::Seq, Default::default());
    let mut mem = MemBuffer::new(scratch);
    self_adjoint_evd(
        m.as_ref(),
        evals.as_mut(),
        Some(evecs.as_mut()),
        Par::Seq,
        MemStack::new(&mut mem),
        Default::default(),
    )
    .map_err(|e| Error::state(format!("subspace: eigendecomposition failed: {e:?}")))?;
    let order: Vec<usize> = (0..q).rev().collect(); // descending
    let n_sv = q.min(dim);
    let all: Vec<f64> = order.iter().take(n_sv).map(|&i| evals[i].max(0.0).sqrt()).collect();
    let r_eff = effective_rank(&all, rank)?;
    // 3. W = V_r diag(sign / s), A = G W (blockwise, f64).
    let mut w = Mat::<f64>::zeros(q, r_eff);
    for j in 0..r_eff {
        let src = order[j];
        let sg = sign_of(evecs.as_ref(), src) / all[j];
        for i in 0..q {
            w[(i, j)] = evecs[(i, src)] * sg;
        }
    }
    let mut a = vec![0.0f64; dim * r_eff];
    let mut blk = Mat::<f64>::zeros(BLOCK_ROWS.min(dim), r_eff);
    for r0 in (0..dim).step_by(BLOCK_ROWS) {
        let r1 = (r0 + BLOCK_ROWS).min(dim);
        let rows = r1 - r0;
        load_block(cols, r0, r1, &mut buf);
        let b = MatRef::from_column_major_slice(&buf, rows, q);
        let mut out = blk.as_mut().subrows_mut(0, rows);
        matmul(out.as_mut(), Accum::Replace, b, w.as_ref(), 1.0, Par::Seq);
        for j in 0..r_eff {
            for i in 0..rows {
                a[j * dim + r0 + i] = out[(i, j)];
            }
        }
    }
    // 4. One modified Gram-Schmidt pass; drop columns that were numerically dependent.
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
    use super::*;
    use crate::rng::Rng;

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
}
