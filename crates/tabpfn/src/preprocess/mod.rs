//! The per-ensemble-member preprocessing of the TabPFN v2 regressor (tabpfn 2.2.1,
//! `EnsembleConfig.to_pipeline`, spec section 3.2), written from the behaviour of the
//! official package (numpy / scipy / scikit-learn semantics), all in `f64`:
//!
//! 1. [`constant_feature_mask`] — drop columns constant over the train rows;
//! 2. the feature reshaping, one of
//!    * [`FeatureTransform::QuantileUniSvd`]: `[original ; QuantileTransformer(uniform) ;
//!      TruncatedSVD(safe-StandardScaler(with_mean=False)(those))]`,
//!    * [`FeatureTransform::SafePower`]: Yeo-Johnson (λ by scipy `fminbound`) then a safe
//!      StandardScaler;
//! 3. (categorical encoding: no-op, all features are numerical here);
//! 4. [`fingerprint_hash`] feature (sha256 of the row bytes, salted);
//! 5. column shuffle by `default_rng(seed).permutation`.
//!
//! and the target transforms (identity or the same Yeo-Johnson + scaler pipeline on the
//! z-scored target, with its inverse for the bucket borders).
//!
//! Floating-point order follows numpy: the official pipeline hands Fortran-ordered arrays
//! to its scikit-learn steps, so every column statistic (scaler mean / variance, imputer
//! mean, the PowerTransformer constant check) is numpy's pairwise sum of a contiguous
//! column; 1-d reductions (`np.var` in the Yeo-Johnson likelihood) are pairwise too.
//!
//! Bit-exactness against tabpfn 2.2.1 (crates/tabpfn/tests/tabpfn_regressor.rs):
//! * where numpy evaluates log1p / expm1 / exp / log / power with libm (a CPU without
//!   AVX-512, or `NPY_DISABLE_CPU_FEATURES="X86_V4 AVX512_ICL AVX512_SPR"`), everything
//!   except the SVD columns is bit-identical: original and quantile columns, the
//!   Yeo-Johnson members (same λ to the bit), the transformed targets, and so the
//!   fingerprint of the Yeo-Johnson members;
//! * on an AVX-512 CPU numpy uses SIMD (SVML) kernels for those functions, which differ
//!   from libm in the last bit for ~5-10 % of inputs; near the flat optimum Brent's
//!   comparisons then flip and λ agrees to ~1e-7 only, the values to ~2e-8, and no
//!   fingerprint value of a Yeo-Johnson member is reproduced;
//! * the SVD features are not ARPACK's (`svds` with a random start vector, implicit
//!   restarts, OpenBLAS kernels: within ~3e-14 of the exact values, not reproducible bit
//!   for bit) but the exact values correctly rounded ([`TruncSvd`]: faer SVD refined in
//!   double-double). The fingerprint adds an integer salt < 2^16 before hashing, which
//!   absorbs most of ARPACK's noise: ~0.2 % of the quantile+SVD members' rows get a
//!   different fingerprint (4 of 2048 test rows on e2e_search, none on e2e_nan).
//!   The hash itself is bit-exact given identical inputs.

mod constant;
mod fingerprint;
mod pipeline;
mod quantile;
mod reductions;
mod scaler;
mod svd;
mod yeo_johnson;

pub use fingerprint::{fingerprint_hash, fingerprint_test, fingerprint_train};
pub use pipeline::{ColumnSource, FeatureTransform, FittedMember, MemberSpec};
pub use reductions::pairwise_sum;

use crate::error::{Error, Result};

/// A dense row-major `f64` matrix.
#[derive(Clone, Debug, PartialEq)]
pub struct Matrix {
    /// Number of rows.
    pub rows: usize,
    /// Number of columns.
    pub cols: usize,
    /// `rows * cols` values, row-major.
    pub data: Vec<f64>,
}

impl Matrix {
    /// Wrap row-major data; errors if the length does not match.
    pub fn new(rows: usize, cols: usize, data: Vec<f64>) -> Result<Self> {
        if rows.checked_mul(cols) != Some(data.len()) {
            return Err(Error::dim(format!("matrix {rows}x{cols} needs {} values, got {}", rows * cols, data.len())));
        }
        Ok(Matrix { rows, cols, data })
    }
    fn zeros(rows: usize, cols: usize) -> Self {
        Matrix { rows, cols, data: vec![0.0; rows * cols] }
    }
    /// The value at row `i`, column `j`.
    #[inline]
    pub fn at(&self, i: usize, j: usize) -> f64 {
        self.data[i * self.cols + j]
    }
    #[inline]
    fn set(&mut self, i: usize, j: usize, v: f64) {
        self.data[i * self.cols + j] = v;
    }
    /// One column as a vector.
    pub fn col(&self, j: usize) -> Vec<f64> {
        (0..self.rows).map(|i| self.at(i, j)).collect()
    }
    /// Row `i` as a slice.
    pub fn row(&self, i: usize) -> &[f64] {
        &self.data[i * self.cols..(i + 1) * self.cols]
    }
    /// The columns `idx` in that order.
    pub fn select_cols(&self, idx: &[usize]) -> Matrix {
        let mut out = Matrix::zeros(self.rows, idx.len());
        for i in 0..self.rows {
            for (k, &j) in idx.iter().enumerate() {
                out.set(i, k, self.at(i, j));
            }
        }
        out
    }
    /// `[self | other]` (same row count).
    pub fn hstack(&self, other: &Matrix) -> Matrix {
        debug_assert_eq!(self.rows, other.rows);
        let cols = self.cols + other.cols;
        let mut data = Vec::with_capacity(self.rows * cols);
        for i in 0..self.rows {
            data.extend_from_slice(self.row(i));
            data.extend_from_slice(other.row(i));
        }
        Matrix { rows: self.rows, cols, data }
    }
    /// Cast to `f32` (the model input precision).
    pub fn to_f32(&self) -> Vec<f32> {
        self.data.iter().map(|&v| v as f32).collect()
    }
}
