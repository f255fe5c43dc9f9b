//! The truncated SVD features (scikit-learn `TruncatedSVD`), correctly rounded by a
//! double-double refinement of faer's SVD.

use super::scaler::SafeStandardScaler;
use super::Matrix;
use crate::error::{Error, Result};

/// `TruncatedSVD(n_components=k)` on the safe-scaled (no centring) input, with
/// sklearn's `svd_flip(u_based_decision=False)` sign rule.
///
/// The official code runs ARPACK (Lanczos from a random start vector), whose result is
/// within a few 1e-14 of the exact SVD but not reproducible bit for bit. What we can do is
/// be as close as possible to the exact values: a faer SVD gives an approximate
/// eigenbasis of the Gram matrix (`XᵀX` or `XXᵀ`, the smaller one), which is refined to
/// double-double precision ([`dd`], Ogita-Aishima iterative refinement of a symmetric
/// eigendecomposition); the features `X v_c` and the test products are then evaluated in
/// double-double and rounded once, i.e. (nearly always) correctly rounded. This matters
/// because the fingerprint hashes these values: the closer they are, the fewer rows get
/// another hash. Above [`SVD_REFINE_MAX_DIM`] the plain faer result is used.
#[derive(Clone, Debug)]
pub struct TruncSvd {
    scaler: SafeStandardScaler,
    /// components, `cols x k` (column c = right singular vector c), double-double
    v: Vec<dd::Dd>,
    pub(super) k: usize,
}

/// Largest Gram dimension `min(rows, cols)` refined to double-double (cost ~ 6 d³
/// compensated multiply-adds plus `rows·cols·d` for the Gram matrix; measured ~1 ms at
/// d = 30, ~30 ms at d = 96 on one core).
pub const SVD_REFINE_MAX_DIM: usize = 96;

impl TruncSvd {
    /// Fit on train rows; returns the train output `U Σ` (= `X V`).
    ///
    /// Port of the "svd" branch of
    /// `tabpfn.preprocessors.reshape_feature_distribution_step.get_all_global_transformers` (tabpfn 2.2.1): the
    /// safe `StandardScaler(with_mean=False)` then
    /// `sklearn.decomposition.TruncatedSVD(algorithm="arpack").fit_transform` (scikit-learn 1.2-1.6, as tabpfn
    /// 2.2.1 requires).
    pub fn fit_transform(x: &Matrix, k: usize) -> Result<(Self, Matrix)> {
        let (scaler, xs) = SafeStandardScaler::fit_transform(x, false);
        let k = k.min(xs.rows.min(xs.cols));
        let v = Self::components(&xs, k)?;
        let svd = TruncSvd { scaler, v, k };
        let train = project(&svd.v, k, &xs);
        Ok((svd, train))
    }

    /// The first `k` (<= min(rows, cols)) right singular vectors of `xs` (`cols x k`,
    /// row-major), sign-flipped as sklearn's `svd_flip(u_based_decision=False)`.
    ///
    /// Stands in for `scipy.sparse.linalg.svds` (ARPACK) + `sklearn.utils.extmath.svd_flip` as
    /// `sklearn.decomposition.TruncatedSVD.fit_transform` calls them (scikit-learn 1.2-1.6, as tabpfn 2.2.1
    /// requires); exact values, not ARPACK's bits.
    fn components(xs: &Matrix, k: usize) -> Result<Vec<dd::Dd>> {
        if k > xs.rows.min(xs.cols) {
            return Err(Error::dim(format!("{k} SVD components of a {}x{} matrix", xs.rows, xs.cols)));
        }
        let a = faer::Mat::<f64>::from_fn(xs.rows, xs.cols, |i, j| xs.at(i, j));
        let svd = a.thin_svd().map_err(|e| Error::invalid(format!("SVD did not converge: {e:?}")))?;
        let (n, m) = (xs.rows, xs.cols);
        let d = n.min(m);
        let u = svd.U();
        let vv = svd.V();
        // right singular vectors (m x k, column-major per component) in double-double
        let mut v: Vec<dd::Dd> = vec![dd::Dd::ZERO; m * k];
        let refined = if d <= SVD_REFINE_MAX_DIM { dd::refined_right_vectors(xs, &u, &vv, k) } else { None };
        match refined {
            Some(r) => v.copy_from_slice(&r),
            None => {
                for c in 0..k {
                    for i in 0..m {
                        v[i * k + c] = dd::Dd::from(vv[(i, c)]);
                    }
                }
            }
        }
        for c in 0..k {
            // sign such that the largest-|.| entry of the component is positive
            let mut best = 0usize;
            let mut bestv = -1.0f64;
            for i in 0..m {
                let a = v[i * k + c].hi.abs();
                if a > bestv {
                    bestv = a;
                    best = i;
                }
            }
            if v[best * k + c].hi < 0.0 {
                for i in 0..m {
                    v[i * k + c] = v[i * k + c].neg();
                }
            }
        }
        Ok(v)
    }

    /// Test output `X_s V`.
    ///
    /// Port of `transform` of the svd `sklearn.pipeline.Pipeline` (safe scaler, then
    /// `sklearn.decomposition.TruncatedSVD.transform`) (scikit-learn 1.2-1.6, as tabpfn 2.2.1 requires).
    pub fn transform(&self, x: &Matrix) -> Matrix {
        let xs = self.scaler.transform(x);
        project(&self.v, self.k, &xs)
    }
}

/// `X V` for `V` (`cols x k`, double-double), each entry a compensated dot product rounded
/// once.
///
/// Reproduces `sklearn.utils.extmath.safe_sparse_dot(X, components_.T)` of `TruncatedSVD.transform`
/// (scikit-learn 1.2-1.6, as tabpfn 2.2.1 requires), correctly rounded.
fn project(v: &[dd::Dd], k: usize, xs: &Matrix) -> Matrix {
    let mut out = Matrix::zeros(xs.rows, k);
    for i in 0..xs.rows {
        let row = xs.row(i);
        for c in 0..k {
            let mut acc = dd::Acc::default();
            for (j, &x) in row.iter().enumerate() {
                acc.add_prod_f64(v[j * k + c], x);
            }
            out.set(i, c, acc.finish().to_f64());
        }
    }
    out
}

/// Double-double arithmetic (a value `hi + lo`, |lo| <= ulp(hi)/2, ~106 significant bits)
/// and the refinement of the truncated SVD in it.
mod dd {
    use super::Matrix;

    #[derive(Clone, Copy, Debug, PartialEq)]
    pub struct Dd {
        pub hi: f64,
        pub lo: f64,
    }

    #[inline]
    fn two_sum(a: f64, b: f64) -> (f64, f64) {
        let s = a + b;
        let bb = s - a;
        (s, (a - (s - bb)) + (b - bb))
    }

    #[inline]
    fn fast_two_sum(a: f64, b: f64) -> (f64, f64) {
        let s = a + b;
        (s, b - (s - a))
    }

    /// Veltkamp split of `a` into two halves of 26 significant bits.
    #[inline]
    fn split(a: f64) -> (f64, f64) {
        let t = 134217729.0 * a; // 2^27 + 1
        let hi = t - (t - a);
        (hi, a - hi)
    }

    /// Dekker's exact product `a b = p + e` (no FMA: without the `fma` target feature
    /// `f64::mul_add` is a library call, ~50x slower here). Exact unless a factor exceeds
    /// ~1e290 (the split would overflow): then the plain product with no error term.
    #[inline]
    fn two_prod(a: f64, b: f64) -> (f64, f64) {
        let p = a * b;
        if a.abs() > 1e290 || b.abs() > 1e290 {
            return (p, 0.0);
        }
        let (ah, al) = split(a);
        let (bh, bl) = split(b);
        (p, ((ah * bh - p) + ah * bl + al * bh) + al * bl)
    }

    impl From<f64> for Dd {
        fn from(v: f64) -> Self {
            Dd { hi: v, lo: 0.0 }
        }
    }

    impl Dd {
        pub const ZERO: Dd = Dd { hi: 0.0, lo: 0.0 };
        pub const ONE: Dd = Dd { hi: 1.0, lo: 0.0 };

        #[inline]
        fn norm(hi: f64, lo: f64) -> Dd {
            let (h, l) = fast_two_sum(hi, lo);
            Dd { hi: h, lo: l }
        }
        #[inline]
        pub fn add(self, b: Dd) -> Dd {
            let (s, e) = two_sum(self.hi, b.hi);
            let (t, f) = two_sum(self.lo, b.lo);
            let (s, e) = fast_two_sum(s, e + t);
            Dd::norm(s, e + f)
        }
        #[inline]
        pub fn neg(self) -> Dd {
            Dd { hi: -self.hi, lo: -self.lo }
        }
        #[inline]
        pub fn sub(self, b: Dd) -> Dd {
            self.add(b.neg())
        }
        #[inline]
        pub fn mul(self, b: Dd) -> Dd {
            let (p, e) = two_prod(self.hi, b.hi);
            Dd::norm(p, e + (self.hi * b.lo + self.lo * b.hi))
        }
        #[inline]
        pub fn mul_f64(self, b: f64) -> Dd {
            let (p, e) = two_prod(self.hi, b);
            Dd::norm(p, e + self.lo * b)
        }
        pub fn div(self, b: Dd) -> Dd {
            let q1 = self.hi / b.hi;
            let r = self.sub(b.mul_f64(q1));
            let q2 = r.hi / b.hi;
            let r = r.sub(b.mul_f64(q2));
            let q3 = r.hi / b.hi;
            Dd::norm(q1, q2).add(Dd::from(q3))
        }
        pub fn sqrt(self) -> Dd {
            if self.hi <= 0.0 {
                return Dd::ZERO;
            }
            let x = self.hi.sqrt();
            let r = self.sub(Dd::from(x).mul_f64(x));
            Dd::norm(x, r.hi / (2.0 * x))
        }
        /// Round to the nearest f64 (`hi`, as the pair is normalized).
        #[inline]
        pub fn to_f64(self) -> f64 {
            self.hi + self.lo
        }
    }

    /// Compensated dot-product accumulator: the exact products of the high parts are
    /// summed with error-free transformations, their errors and the cross terms go into a
    /// plain f64 correction (~2^-106 relative to Σ|a_l b_l|), normalized once at the end.
    #[derive(Clone, Copy, Default)]
    pub struct Acc {
        s: f64,
        c: f64,
    }

    impl Acc {
        #[inline]
        pub fn add_prod(&mut self, a: Dd, b: Dd) {
            let (p, e) = two_prod(a.hi, b.hi);
            let (s, f) = two_sum(self.s, p);
            self.s = s;
            self.c += f + e + (a.hi * b.lo + a.lo * b.hi);
        }
        #[inline]
        pub fn add_prod_f64(&mut self, a: Dd, b: f64) {
            let (p, e) = two_prod(a.hi, b);
            let (s, f) = two_sum(self.s, p);
            self.s = s;
            self.c += f + e + a.lo * b;
        }
        #[inline]
        pub fn finish(self) -> Dd {
            Dd::norm(self.s, self.c)
        }
    }

    /// Refinement steps: the error is roughly squared by each (f64 start ~1e-16).
    const REFINE_STEPS: usize = 2;

    /// Square double-double matrix, row-major.
    struct Sq {
        d: usize,
        a: Vec<Dd>,
    }

    impl Sq {
        fn zeros(d: usize) -> Sq {
            Sq { d, a: vec![Dd::ZERO; d * d] }
        }
        #[inline]
        fn at(&self, i: usize, j: usize) -> Dd {
            self.a[i * self.d + j]
        }
        fn transpose(&self) -> Sq {
            let d = self.d;
            let mut out = Sq::zeros(d);
            for i in 0..d {
                for j in 0..d {
                    out.a[j * d + i] = self.at(i, j);
                }
            }
            out
        }
        /// selfᵀ · b; `symmetric`: the result is known to be symmetric, compute one half.
        fn t_mul(&self, b: &Sq, symmetric: bool) -> Sq {
            let d = self.d;
            let (at, bt) = (self.transpose(), b.transpose());
            let mut out = Sq::zeros(d);
            for i in 0..d {
                let ra = &at.a[i * d..(i + 1) * d];
                for j in (if symmetric { i } else { 0 })..d {
                    let rb = &bt.a[j * d..(j + 1) * d];
                    let mut acc = Acc::default();
                    for l in 0..d {
                        acc.add_prod(ra[l], rb[l]);
                    }
                    out.a[i * d + j] = acc.finish();
                    if symmetric {
                        out.a[j * d + i] = out.a[i * d + j];
                    }
                }
            }
            out
        }
        /// self · b
        fn mul(&self, b: &Sq) -> Sq {
            let d = self.d;
            let bt = b.transpose();
            let mut out = Sq::zeros(d);
            for i in 0..d {
                let ra = &self.a[i * d..(i + 1) * d];
                for j in 0..d {
                    let rb = &bt.a[j * d..(j + 1) * d];
                    let mut acc = Acc::default();
                    for l in 0..d {
                        acc.add_prod(ra[l], rb[l]);
                    }
                    out.a[i * d + j] = acc.finish();
                }
            }
            out
        }
    }

    /// One Ogita-Aishima refinement step of an approximate eigenbasis `x` (columns) of the
    /// symmetric matrix `a`: with R = I - XᵀX and S = XᵀAX, λ_i = s_ii / (1 - r_ii),
    /// E_ii = r_ii / 2, E_ij = (s_ij + λ_j r_ij) / (λ_j - λ_i) for separated eigenvalues
    /// (else r_ij / 2: only re-orthogonalize inside a cluster), and X ← X + X E.
    /// Returns the new basis and the eigenvalue estimates.
    fn refine_step(a: &Sq, x: &Sq) -> (Sq, Vec<Dd>) {
        let d = a.d;
        let xtx = x.t_mul(x, true);
        let s = x.t_mul(&a.mul(x), true);
        let mut r = Sq::zeros(d);
        for i in 0..d {
            for j in 0..d {
                let id = if i == j { Dd::ONE } else { Dd::ZERO };
                r.a[i * d + j] = id.sub(xtx.at(i, j));
            }
        }
        let lam: Vec<Dd> = (0..d).map(|i| s.at(i, i).div(Dd::ONE.sub(r.at(i, i)))).collect();
        // cluster threshold δ = 2 (‖S - diag(λ)‖ + ‖A‖ ‖R‖) (Frobenius norms, in f64)
        let fro = |m: &Sq, diag: Option<&[Dd]>| -> f64 {
            let mut t = 0.0f64;
            for i in 0..d {
                for j in 0..d {
                    let mut v = m.at(i, j).to_f64();
                    if let (Some(l), true) = (diag, i == j) {
                        v -= l[i].to_f64();
                    }
                    t += v * v;
                }
            }
            t.sqrt()
        };
        let delta = 2.0 * (fro(&s, Some(&lam)) + fro(a, None) * fro(&r, None));
        let half = Dd::from(0.5);
        let mut e = Sq::zeros(d);
        for i in 0..d {
            for j in 0..d {
                e.a[i * d + j] = if i == j {
                    r.at(i, i).mul(half)
                } else {
                    let gap = lam[j].sub(lam[i]);
                    if gap.hi.abs() > delta {
                        s.at(i, j).add(lam[j].mul(r.at(i, j))).div(gap)
                    } else {
                        r.at(i, j).mul(half)
                    }
                };
            }
        }
        let xe = x.mul(&e);
        let mut out = Sq::zeros(d);
        for q in 0..d * d {
            out.a[q] = x.a[q].add(xe.a[q]);
        }
        (out, lam)
    }

    /// The first `k` right singular vectors of `xs` (rows x cols), refined to double-double
    /// from faer's thin SVD (`u`, `v`), as `cols x k` row-major; `None` if the refinement
    /// cannot be trusted (non-finite values, or a wanted singular value that is not
    /// positive), in which case the caller keeps faer's vectors.
    ///
    /// No tabpfn counterpart: replaces ARPACK (`scipy.sparse.linalg.svds`) by an exact reference.
    pub fn refined_right_vectors(xs: &Matrix, u: &faer::MatRef<'_, f64>, v: &faer::MatRef<'_, f64>, k: usize) -> Option<Vec<Dd>> {
        let (n, m) = (xs.rows, xs.cols);
        let tall = n >= m;
        let d = n.min(m);
        // Gram matrix of the smaller side, exact products summed in double-double
        let mut g = Sq::zeros(d);
        for i in 0..d {
            for j in i..d {
                let mut acc = Acc::default();
                if tall {
                    for r in 0..n {
                        acc.add_prod_f64(Dd::from(xs.at(r, i)), xs.at(r, j));
                    }
                } else {
                    for c in 0..m {
                        acc.add_prod_f64(Dd::from(xs.at(i, c)), xs.at(j, c));
                    }
                }
                g.a[i * d + j] = acc.finish();
                g.a[j * d + i] = g.a[i * d + j];
            }
        }
        // initial eigenbasis: V (tall) or U (wide), d x d
        let mut x = Sq::zeros(d);
        for i in 0..d {
            for j in 0..d {
                x.a[i * d + j] = Dd::from(if tall { v[(i, j)] } else { u[(i, j)] });
            }
        }
        let mut lam = Vec::new();
        for _ in 0..REFINE_STEPS {
            let (nx, l) = refine_step(&g, &x);
            x = nx;
            lam = l;
        }
        if x.a.iter().any(|e| !e.hi.is_finite()) {
            return None;
        }
        // components in descending eigenvalue order (faer's order, kept unless refined
        // eigenvalues disagree)
        let mut order: Vec<usize> = (0..d).collect();
        order.sort_by(|&a, &b| lam[b].hi.partial_cmp(&lam[a].hi).unwrap_or(std::cmp::Ordering::Equal));
        let mut out = vec![Dd::ZERO; m * k];
        for (c, &src) in order.iter().take(k).enumerate() {
            if tall {
                for i in 0..m {
                    out[i * k + c] = x.at(i, src);
                }
            } else {
                // v_c = Xᵀ u_c / σ_c
                let sigma = lam[src].sqrt();
                if sigma.hi <= 0.0 || !sigma.hi.is_finite() {
                    return None;
                }
                for i in 0..m {
                    let mut acc = Acc::default();
                    for r in 0..n {
                        acc.add_prod_f64(x.at(r, src), xs.at(r, i));
                    }
                    out[i * k + c] = acc.finish().div(sigma);
                }
            }
        }
        Some(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::numpy_rng::NumpyGenerator;

    /// `U diag(σ) Vᵀ` with U, V columns of scaled Hadamard matrices (entries ±1/4, ±1/2:
    /// exactly orthogonal in f64, X exactly representable): the SVD features `X v_c = σ_c u_c`
    /// are known exactly, ±σ_c/4 (tall) or ±σ_c/2 (wide), and the refinement must hit them.
    fn hadamard(n: usize) -> Vec<Vec<f64>> {
        let mut h = vec![vec![1.0]];
        while h.len() < n {
            let m = h.len();
            let mut g = vec![vec![0.0; 2 * m]; 2 * m];
            for i in 0..m {
                for j in 0..m {
                    g[i][j] = h[i][j];
                    g[i][j + m] = h[i][j];
                    g[i + m][j] = h[i][j];
                    g[i + m][j + m] = -h[i][j];
                }
            }
            h = g;
        }
        h
    }

    fn exact_svd_case(tall: bool) -> (Matrix, Vec<f64>, f64) {
        let h16 = hadamard(16);
        let h4 = hadamard(4);
        let sig = [7.0, 5.0, 3.0, 1.5];
        let ucols = [3usize, 6, 9, 14];
        let vperm = [2usize, 0, 3, 1];
        // X (16 x 4) = Σ_c σ_c (h16[:, ucols[c]] / 4) (h4[:, vperm[c]] / 2)ᵀ
        let mut x = Matrix::zeros(16, 4);
        for (i, h16i) in h16.iter().enumerate() {
            for (j, h4j) in h4.iter().enumerate() {
                let v: f64 = (0..4).map(|c| sig[c] * (h16i[ucols[c]] / 4.0) * (h4j[vperm[c]] / 2.0)).sum();
                x.set(i, j, v);
            }
        }
        if tall {
            (x, sig.to_vec(), 4.0)
        } else {
            let mut t = Matrix::zeros(4, 16);
            for i in 0..16 {
                for j in 0..4 {
                    t.set(j, i, x.at(i, j));
                }
            }
            (t, sig.to_vec(), 2.0)
        }
    }

    #[test]
    fn svd_features_are_exact_on_a_known_decomposition() {
        for tall in [true, false] {
            let (x, sig, denom) = exact_svd_case(tall);
            let k = 3;
            let v = TruncSvd::components(&x, k).unwrap();
            let f = project(&v, k, &x);
            for (c, &s) in sig.iter().enumerate().take(k) {
                for i in 0..x.rows {
                    assert_eq!(f.at(i, c).abs(), s / denom, "tall {tall} row {i} component {c}");
                }
            }
        }
    }

    #[test]
    fn svd_rank_deficient_and_unrefined_paths_agree_with_faer() {
        // duplicate and zero columns (zero singular values), and a size above the
        // refinement limit: finite, and U Σ = X V with orthonormal V
        let mut rng = NumpyGenerator::new(3);
        let mut mk = |r: usize, c: usize| -> Matrix {
            let data = (0..r * c).map(|_| rng.integers(-1000, 1000) as f64 / 100.0).collect();
            Matrix::new(r, c, data).unwrap()
        };
        let mut a = mk(12, 6);
        for i in 0..12 {
            let v = a.at(i, 0);
            a.set(i, 3, v);
            a.set(i, 5, 0.0);
        }
        let big = mk(SVD_REFINE_MAX_DIM + 4, SVD_REFINE_MAX_DIM + 2);
        assert!(TruncSvd::components(&mk(3, 2), 3).is_err());
        for (x, k) in [(a, 4usize), (big, 5)] {
            let v = TruncSvd::components(&x, k).unwrap();
            let f = project(&v, k, &x);
            assert!(f.data.iter().all(|e| e.is_finite()));
            for c in 0..k {
                for c2 in 0..k {
                    let dot: f64 = (0..x.cols).map(|i| v[i * k + c].to_f64() * v[i * k + c2].to_f64()).sum();
                    let want = if c == c2 { 1.0 } else { 0.0 };
                    assert!((dot - want).abs() < 1e-12, "VᵀV[{c},{c2}] = {dot}");
                }
            }
            // descending singular values: column norms of U Σ
            let norms: Vec<f64> = (0..k).map(|c| (0..x.rows).map(|i| f.at(i, c).powi(2)).sum::<f64>().sqrt()).collect();
            assert!(norms.windows(2).all(|w| w[0] >= w[1] - 1e-9), "{norms:?}");
        }
    }

    #[test]
    fn double_double_basics() {
        use super::dd::Dd;
        let third = Dd::ONE.div(Dd::from(3.0));
        let back = third.mul(Dd::from(3.0)).sub(Dd::ONE);
        assert!(back.to_f64().abs() < 1e-31, "{back:?}");
        let r2 = Dd::from(2.0).sqrt();
        assert!(r2.mul(r2).sub(Dd::from(2.0)).to_f64().abs() < 1e-31);
        assert_eq!(r2.to_f64(), 2f64.sqrt());
    }
}
