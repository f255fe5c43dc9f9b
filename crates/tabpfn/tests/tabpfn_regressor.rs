//! Golden tests of the TabPFN v2 regressor pipeline against the official tabpfn 2.2.1
//! (data made by tests/golden/regressor/generate.py, next to it).
//!
//! * `members_*`: per-member preprocessed matrices / targets / seeds — independent of the
//!   model weights — against the official values (numpy's native SIMD dispatch) within
//!   tolerances, and bit for bit (column hashes) against the official values computed with
//!   numpy's libm code paths;
//! * `fingerprint_*`: the salted sha256 row hash, bit-exact;
//! * `post_processing_*`: official raw member logits -> our borders / translation /
//!   averaging / mean / quantiles vs the official outputs;
//! * `end_to_end_*`: the tiny random-weight checkpoint through our model + pipeline
//!   with the model merged.

use std::collections::HashMap;
use std::path::PathBuf;

use tabpfn_v2::internals::{
    ensemble_members, fingerprint_hash, fingerprint_test, fingerprint_train, standardize_target, ColumnSource, FeatureTransform,
    FittedEnsemble, FittedMember, Matrix, NumpyGenerator,
};
use tabpfn_v2::{RegressorConfig, RegressorOutput, TabPfnModel, TabPfnRegressor};

#[path = "common/golden.rs"]
mod golden;
use golden::{rel_err, spearman, Rec};

fn data_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/golden/regressor")
}

fn load(name: &str) -> HashMap<String, Rec> {
    golden::load_from(&data_dir(), name)
}

fn scalar(g: &HashMap<String, Rec>, k: &str) -> f64 {
    g[k].v[0]
}

/// max |a-b| / (1 + |b|) over entries, NaN must match NaN.
fn max_err(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    let mut m = 0.0f64;
    for (x, y) in a.iter().zip(b) {
        if y.is_nan() || x.is_nan() {
            assert!(x.is_nan() && y.is_nan(), "NaN mismatch: ours {x} official {y}");
            continue;
        }
        m = m.max((x - y).abs() / (1.0 + y.abs()));
    }
    m
}

fn check_members_case(file: &str) {
    let g = load(file);
    let (xtr, ytr, xte) = (&g["x_train"], &g["y_train"], &g["x_test"]);
    let rs = scalar(&g, "random_state") as u64;
    let n = scalar(&g, "n_members") as usize;
    let specs = ensemble_members(n, rs, true);
    let x = Matrix::new(xtr.rows, xtr.cols, xtr.v.clone()).unwrap();
    let xt = Matrix::new(xte.rows, xte.cols, xte.v.clone()).unwrap();
    let (_, _, yz) = standardize_target(&ytr.v);
    let mut fp_equal = 0usize;
    let mut fp_total = 0usize;
    for (i, spec) in specs.iter().enumerate() {
        let meta = &g[&format!("m{i}_meta")].v;
        assert_eq!(spec.seed, meta[0] as u64, "{file} member {i} seed");
        let kind = if spec.transform == FeatureTransform::QuantileUniSvd { 0.0 } else { 1.0 };
        assert_eq!(kind, meta[1], "{file} member {i} kind");
        assert_eq!(spec.target_power as u8 as f64, meta[2], "{file} member {i} target transform");
        let salt = NumpyGenerator::new(spec.seed).integers(0, 1 << 16) as f64;
        assert_eq!(salt, meta[3], "{file} member {i} salt");

        let m = FittedMember::fit(&x, &yz, spec).unwrap();
        let otr = &g[&format!("m{i}_xtrain")];
        let ote = &g[&format!("m{i}_xtest")];
        let oy = &g[&format!("m{i}_ytrain")];
        assert_eq!((m.x_train.rows, m.x_train.cols), (otr.rows, otr.cols), "{file} member {i} train shape");
        let test = m.transform(&xt).unwrap();
        assert_eq!((test.rows, test.cols), (ote.rows, ote.cols), "{file} member {i} test shape");
        let fc = m.fingerprint_column().expect("fingerprint on");
        let strip = |mm: &[f64], cols: usize| -> Vec<f64> {
            mm.iter().enumerate().filter(|(k, _)| k % cols != fc).map(|(_, v)| *v).collect()
        };
        // Against these (native dispatch, AVX-512) goldens: quantile+SVD members: a
        // deterministic SVD vs ARPACK, agree to float noise (observed <= 4e-14). Yeo-Johnson
        // members: the λ comes from the same Brent search, but numpy's SIMD (SVML)
        // log1p/expm1 and libm differ in the last bit, and near the flat optimum Brent's
        // comparisons flip, so λ agrees to ~1e-7 (fminbound's final bracket) and the values
        // to ~2e-8. Against numpy's libm code paths they are bit-exact
        // (check_member_libm_bits).
        let tol_x = if spec.transform == FeatureTransform::QuantileUniSvd { 1e-11 } else { 1e-6 };
        let tol_y = if spec.target_power { 1e-6 } else { 1e-12 };
        let etr = max_err(&strip(&m.x_train.data, otr.cols), &strip(&otr.v, otr.cols));
        let ete = max_err(&strip(&test.data, ote.cols), &strip(&ote.v, ote.cols));
        let ey = max_err(&m.y_train, &oy.v);
        eprintln!(
            "{file} member {i} ({:?}, target {}): train {etr:.2e} test {ete:.2e} y {ey:.2e}",
            spec.transform, spec.target_power
        );
        assert!(etr < tol_x, "{file} member {i} train matrix err {etr}");
        assert!(ete < tol_x, "{file} member {i} test matrix err {ete}");
        assert!(ey < tol_y, "{file} member {i} target err {ey}");
        // fingerprint column: values in [0, 1); count the bit-identical ones
        let before = fp_equal;
        for (mm, om) in [(&m.x_train.data, &otr.v), (&test.data, &ote.v)] {
            let cols = otr.cols;
            for r in 0..mm.len() / cols {
                let (a, b) = (mm[r * cols + fc], om[r * cols + fc]);
                assert!((0.0..1.0).contains(&a));
                fp_total += 1;
                if a == b {
                    fp_equal += 1;
                } else if std::env::var("TFMS3_DEBUG_FP").is_ok() {
                    eprintln!("  fp mismatch member {i} row {r} (rows {})", mm.len() / cols);
                }
            }
        }
        eprintln!("{file} member {i}: {} fingerprint values bit-identical", fp_equal - before);
        check_member_libm_bits(file, &g, i, &m, &test);
    }
    eprintln!("{file}: fingerprint values bit-identical {fp_equal}/{fp_total}");
}

/// sha256 hash of a column's f64 bytes (NaN canonical), as the golden script's `col_hash`.
fn col_hash(m: &Matrix, j: usize) -> f64 {
    let c: Vec<f64> = m.col(j).iter().map(|&v| if v.is_nan() { f64::NAN } else { v }).collect();
    fingerprint_hash(&c)
}

/// Bit-exactness against the official member matrices computed with numpy's libm code
/// paths (`libm_m<i>_*` column hashes): every column but the SVD components must be
/// bit-identical (original, quantile and Yeo-Johnson columns), and the target; the
/// fingerprint too wherever its input has no SVD column. SVD columns (ARPACK vs a full SVD)
/// and the fingerprint of SVD members are counted, not required.
fn check_member_libm_bits(file: &str, g: &HashMap<String, Rec>, i: usize, m: &FittedMember, test: &Matrix) {
    let src = m.column_sources();
    let has_svd = src.iter().any(|s| matches!(s, ColumnSource::Svd(_)));
    let mut svd_same = 0;
    let mut svd_total = 0;
    for (tag, mm) in [("xtrain", &m.x_train), ("xtest", test)] {
        let want = &g[&format!("libm_m{i}_{tag}_colhash")].v;
        assert_eq!(want.len(), mm.cols, "{file} member {i} {tag} columns");
        for (k, s) in src.iter().enumerate() {
            let same = col_hash(mm, k) == want[k];
            match s {
                ColumnSource::Svd(_) => {
                    svd_total += 1;
                    svd_same += same as usize;
                }
                ColumnSource::Fingerprint if has_svd => {
                    eprintln!("{file} member {i} {tag}: fingerprint column bit-identical to libm golden: {same}")
                }
                _ => assert!(same, "{file} member {i} {tag} column {k} ({s:?}) differs from the official (libm) bits"),
            }
        }
    }
    let y = Matrix::new(m.y_train.len(), 1, m.y_train.clone()).unwrap();
    assert_eq!(col_hash(&y, 0), scalar(g, &format!("libm_m{i}_ytrain_hash")), "{file} member {i} target bits");
    // where recorded: the SVD features are the exact ones, correctly rounded (<= 1 ulp
    // everywhere, identical almost everywhere: a double-double result can round the other
    // way only when the exact value is within ~1e-16 ulp of a rounding tie)
    if let Some(ex_tr) = g.get(&format!("exact_m{i}_svd_train")) {
        let ex_te = &g[&format!("exact_m{i}_svd_test")];
        let (mut same, mut total, mut max_ulp) = (0usize, 0usize, 0u64);
        for (mm, ex) in [(&m.x_train, ex_tr), (test, ex_te)] {
            for (k, s) in src.iter().enumerate() {
                if let ColumnSource::Svd(c) = *s {
                    for r in 0..mm.rows {
                        let (a, b) = (mm.at(r, k), ex.v[r * ex.cols + c]);
                        let ulps = (a.to_bits() as i64).abs_diff(b.to_bits() as i64);
                        total += 1;
                        same += (ulps == 0) as usize;
                        max_ulp = max_ulp.max(ulps);
                    }
                }
            }
        }
        eprintln!("{file} member {i}: SVD features equal to the correctly rounded exact ones {same}/{total} (max {max_ulp} ulp)");
        assert!(
            total > 0 && max_ulp <= 1 && same * 100 >= total * 99,
            "{file} member {i}: SVD features {same}/{total} exact, max {max_ulp} ulp"
        );
    }
    eprintln!("{file} member {i}: bit-exact vs libm golden (SVD columns bit-identical {svd_same}/{svd_total})");
}

#[test]
fn members_search_shape() {
    check_members_case("members_search.txt");
}

#[test]
fn members_nan_and_constant_columns() {
    check_members_case("members_nan_const.txt");
}

#[test]
fn members_skewed_120_rows() {
    check_members_case("members_skewed120.txt");
}

#[test]
fn members_one_feature_no_svd() {
    check_members_case("members_one_feature.txt");
}

#[test]
fn members_post_eight_members() {
    check_members_case("members_post.txt");
}

#[test]
fn members_all_nan_column_few_rows() {
    check_members_case("members_all_nan_col.txt");
}

#[test]
fn members_500_features_no_original_columns() {
    check_members_case("members_wide500.txt");
}

#[test]
fn members_two_train_rows() {
    check_members_case("members_two_rows.txt");
}

#[test]
fn members_heavy_tailed_target() {
    check_members_case("members_skewed_y.txt");
}

#[test]
fn fingerprint_is_bit_exact() {
    let g = load("fingerprint.txt");
    let x = Matrix::new(g["x"].rows, g["x"].cols, g["x"].v.clone()).unwrap();
    let seed = scalar(&g, "seed") as u64;
    let salt = NumpyGenerator::new(seed).integers(0, 1 << 16) as f64;
    assert_eq!(salt, scalar(&g, "salt"));
    let tr = fingerprint_train(&x, salt);
    let te = fingerprint_test(&x, salt);
    assert_eq!(tr, g["train_hash"].v);
    assert_eq!(te, g["test_hash"].v);
    // the duplicate row (1 and 4) got different train hashes through the collision path
    assert_ne!(tr[1], tr[4]);
    assert_eq!(te[1], te[4]);
}

fn outputs_of(g: &HashMap<String, Rec>, prefix: &str) -> RegressorOutput {
    let q = &g[&format!("{prefix}quantiles")];
    RegressorOutput {
        mean: g[&format!("{prefix}mean")].v.clone(),
        median: g[&format!("{prefix}median")].v.clone(),
        quantiles: (0..q.rows).map(|r| std::array::from_fn(|k| q.v[r * 9 + k])).collect(),
    }
}

fn ckpt_borders() -> Vec<f32> {
    // the tiny checkpoint's z-space borders, recorded by the golden script so that this
    // test does not need the checkpoint loader
    let g = load("borders.txt");
    g["borders"].v.iter().map(|&v| v as f32).collect()
}

#[test]
fn post_processing_from_official_member_logits() {
    let g = load("post.txt");
    let (xtr, ytr, xte) = (&g["x_train"], &g["y_train"], &g["x_test"]);
    let cfg = RegressorConfig::default();
    let ens = FittedEnsemble::fit(&xtr.v, &ytr.v, xtr.cols, &cfg, &ckpt_borders()).unwrap();
    let n = scalar(&g, "n_members") as usize;
    assert_eq!(n, ens.members().len());
    let logits: Vec<Vec<f32>> = (0..n).map(|i| g[&format!("m{i}_logits")].v.iter().map(|&v| v as f32).collect()).collect();
    let ours = ens.combine(&logits, xte.rows, cfg.softmax_temperature).unwrap();
    let off = outputs_of(&g, "");
    let em = rel_err(&ours.mean, &off.mean);
    let ed = rel_err(&ours.median, &off.median);
    let q_ours: Vec<f64> = ours.quantiles.iter().flatten().copied().collect();
    let q_off: Vec<f64> = off.quantiles.iter().flatten().copied().collect();
    let eq = rel_err(&q_ours, &q_off);
    eprintln!("post-processing: mean {em:.2e} median {ed:.2e} quantiles {eq:.2e}");
    assert!(em < 1e-5 && ed < 1e-5 && eq < 1e-5, "mean {em} median {ed} quantiles {eq}");
}

fn tiny_model() -> std::sync::Arc<TabPfnModel> {
    std::sync::Arc::new(TabPfnModel::load(&data_dir().join("tiny_reg.ckpt")).unwrap())
}

/// Our full pipeline (preprocessing + model + post-processing) vs the official outputs.
/// Returns (mean rel err, spearman of the means).
fn end_to_end(file: &str, n_estimators: usize, random_state: u64, fingerprint: bool) -> (f64, f64) {
    let g = load(file);
    let (xtr, ytr, xte) = (&g["x_train"], &g["y_train"], &g["x_test"]);
    let tag = if fingerprint { "default_" } else { "nofp_" };
    let cfg = RegressorConfig { n_estimators, random_state, fingerprint, ..RegressorConfig::default() };
    let mut reg = TabPfnRegressor::new(tiny_model(), cfg);
    reg.fit(&xtr.v, &ytr.v, xtr.cols).unwrap();
    let ours = reg.predict(&xte.v).unwrap();
    let off = outputs_of(&g, tag);
    let em = rel_err(&ours.mean, &off.mean);
    let rho = spearman(&ours.mean, &off.mean);
    let ed = rel_err(&ours.median, &off.median);
    eprintln!("{file} {tag}: mean rel err {em:.2e}, median rel err {ed:.2e}, spearman {rho:.5}");
    (em, rho)
}

#[test]
fn end_to_end_search_shape_no_fingerprint() {
    let (em, _) = end_to_end("e2e_search.txt", 8, 0, false);
    assert!(em < 1e-3, "mean rel err {em}");
}

#[test]
fn end_to_end_nan_no_fingerprint() {
    let (em, _) = end_to_end("e2e_nan.txt", 5, 42, false);
    assert!(em < 1e-3, "mean rel err {em}");
}

/// Defaults (fingerprint on) against the official output recorded with numpy's *native*
/// dispatch (AVX-512 on the machine that made the goldens). Why there are two goldens: the
/// fingerprint column is a sha256 of each member's float64 rows (plus a salt), and the
/// official output itself depends on the CPU: with AVX-512 numpy computes log1p / expm1 /
/// exp / log / power with SIMD (SVML) kernels that differ from libm in the last bit for
/// ~5-10 % of inputs, which moves the Yeo-Johnson λ (~1e-7) and so every fingerprint of the
/// Yeo-Johnson members; on a CPU without AVX-512 numpy calls libm, as Rust does. Official
/// (AVX-512) vs official (libm) on the same problem: spearman 0.970 on e2e_search, 0.658 on
/// e2e_nan (printed below). Against the libm golden our pipeline is bit-exact except for the
/// SVD columns and meets the criterion (`end_to_end_defaults_against_official_libm`).
/// Against this AVX-512 golden it cannot be bit-exact (we do not reimplement SVML), so
/// this test checks that our deviation stays within the official pipeline's own one-ulp
/// noise (every input moved by one ulp, worst of 4 perturbations, with a small margin):
/// the random-weight tiny model is very sensitive to the fingerprint column, the official
/// pipeline reaches only spearman 0.956 against its own output (0.775 on e2e_nan).
#[test]
fn end_to_end_defaults_within_official_ulp_noise() {
    for (file, n, rs) in [("e2e_search.txt", 8, 0), ("e2e_nan.txt", 5, 42)] {
        let g = load(file);
        let off = &g["default_mean"].v;
        let libm = &g["default_libm_mean"].v;
        eprintln!(
            "{file}: official (native dispatch, x86_v4 {}) vs official (libm): mean rel err {:.2e}, spearman {:.5}",
            scalar(&g, "native_x86_v4"),
            rel_err(off, libm),
            spearman(off, libm)
        );
        let (em, rho) = end_to_end(file, n, rs, true);
        let (mut em_ulp, mut rho_ulp) = (0.0f64, 1.0f64);
        for k in 0..4 {
            let ulp = &g[&format!("default_ulp{k}_mean")].v;
            em_ulp = em_ulp.max(rel_err(ulp, off));
            rho_ulp = rho_ulp.min(spearman(ulp, off));
        }
        eprintln!(
            "{file}: official vs official(1-ulp perturbed inputs, worst of 4): mean rel err {em_ulp:.2e}, spearman {rho_ulp:.5}"
        );
        assert!(
            em < 1e-3 || rho >= 0.999 || (rho >= rho_ulp - 0.05 && em <= 2.0 * em_ulp),
            "{file}: ours err {em} rho {rho}; official 1-ulp noise err {em_ulp} rho {rho_ulp}"
        );
    }
}

/// Defaults (fingerprint on) against the official output recorded with numpy's libm code
/// paths (`default_libm_*`, see `end_to_end_defaults_within_official_ulp_noise` for why a
/// second golden exists). The criterion: mean within 1e-3 relative if the
/// preprocessing is bit-exact, else spearman >= 0.999 over the test rows. The member
/// matrices are bit-identical to the official ones except the truncated-SVD columns: ours
/// are the correctly rounded exact values, ARPACK's (random start vector, OpenBLAS) are
/// within ~3e-14 of them but not bit-exact, and the fingerprint hashes those columns. The
/// salt absorbs most of that noise; on e2e_nan every fingerprint is reproduced (mean rel
/// err 1e-5), on e2e_search 4 of the 2048 test-row fingerprints of the 4 SVD members differ
/// (2 rows in each of 2 members), which moves those rows only: spearman 0.99993, mean rel
/// err 1.0e-2 on the worst row. Asserted: spearman >= 0.999, and at most 2 % of the rows
/// off by more than 1e-3 (relative to the largest |mean|); with the fingerprint off the
/// whole pipeline agrees to 3e-6 / 6e-6. (ARPACK's noise depends on the BLAS kernels too:
/// with OpenBLAS' Haswell kernels instead of SkylakeX the official e2e_search output itself
/// moves by up to 4.9e-3.)
#[test]
fn end_to_end_defaults_against_official_libm() {
    for (file, n, rs) in [("e2e_search.txt", 8, 0u64), ("e2e_nan.txt", 5, 42)] {
        let g = load(file);
        let (xtr, ytr, xte) = (&g["x_train"], &g["y_train"], &g["x_test"]);
        let cfg = RegressorConfig { n_estimators: n, random_state: rs, ..RegressorConfig::default() };
        assert!(cfg.fingerprint, "defaults have the fingerprint feature on");
        let mut reg = TabPfnRegressor::new(tiny_model(), cfg);
        reg.fit(&xtr.v, &ytr.v, xtr.cols).unwrap();
        let ours = reg.predict(&xte.v).unwrap();
        let off = outputs_of(&g, "default_libm_");
        let em = rel_err(&ours.mean, &off.mean);
        let ed = rel_err(&ours.median, &off.median);
        let rho = spearman(&ours.mean, &off.mean);
        let scale = off.mean.iter().map(|v| v.abs()).fold(0.0, f64::max);
        let off_rows = ours.mean.iter().zip(&off.mean).filter(|(a, b)| (*a - *b).abs() > 1e-3 * scale).count();
        eprintln!(
            "{file} defaults vs official (libm): mean rel err {em:.2e}, median rel err {ed:.2e}, spearman {rho:.5}, \
             rows off by > 1e-3: {off_rows}/{}",
            xte.rows
        );
        assert!(rho >= 0.999, "{file}: spearman {rho} against the official (libm) defaults");
        assert!(off_rows * 50 <= xte.rows, "{file}: {off_rows} of {} rows off by more than 1e-3", xte.rows);
        // fingerprint off: no hash, the whole pipeline agrees to float noise
        let nofp = RegressorConfig { n_estimators: n, random_state: rs, fingerprint: false, ..RegressorConfig::default() };
        let mut reg = TabPfnRegressor::new(tiny_model(), nofp);
        reg.fit(&xtr.v, &ytr.v, xtr.cols).unwrap();
        let e = rel_err(&reg.predict(&xte.v).unwrap().mean, &g["nofp_libm_mean"].v);
        assert!(e < 1e-3, "{file}: no-fingerprint mean rel err {e} against the official (libm)");
    }
}

/// Defaults, member by member, against the official raw member logits of post.txt:
/// * the official preprocessed member matrices (members_post.txt) through our model give
///   the official logits (whole chain minus our preprocessing);
/// * our own preprocessing + model give the official logits for every member whose
///   fingerprint column came out bit-identical (at least member 0 does).
#[test]
fn end_to_end_member_logits_with_fingerprint() {
    let g = load("post.txt");
    let gm = load("members_post.txt");
    let (xtr, ytr, xte) = (&g["x_train"], &g["y_train"], &g["x_test"]);
    let model = tiny_model();
    let cfg = RegressorConfig::default();
    let ens = FittedEnsemble::fit(&xtr.v, &ytr.v, xtr.cols, &cfg, model.borders()).unwrap();
    let f32v = |v: &[f64]| -> Vec<f32> { v.iter().map(|&x| x as f32).collect() };
    let mut exact_members = 0;
    for (i, m) in ens.members().iter().enumerate() {
        let off = &g[&format!("m{i}_logits")].v;
        let (otr, ote, oy) = (&gm[&format!("m{i}_xtrain")], &gm[&format!("m{i}_xtest")], &gm[&format!("m{i}_ytrain")]);
        let via_official: Vec<f64> =
            model.forward(&f32v(&otr.v), &f32v(&oy.v), &f32v(&ote.v), otr.cols).unwrap().iter().map(|&v| v as f64).collect();
        let e_off = rel_err(&via_official, off);
        let (xt, yt, f) = ens.member_train(i).unwrap();
        let xs = ens.member_test(i, &xte.v).unwrap();
        let ours: Vec<f64> = model.forward(xt, yt, &xs, f).unwrap().iter().map(|&v| v as f64).collect();
        let e = rel_err(&ours, off);
        let fc = m.fingerprint_column().unwrap();
        let same_fp = (0..otr.rows).all(|r| xt[r * f + fc] == otr.v[r * f + fc] as f32)
            && (0..ote.rows).all(|r| xs[r * f + fc] == ote.v[r * f + fc] as f32);
        eprintln!(
            "member {i} ({:?}): official matrices -> logits err {e_off:.2e}; ours -> {e:.2e} (fingerprint bit-identical: {same_fp})",
            m.spec.transform
        );
        assert!(e_off < 1e-4, "member {i}: official matrices through our model, err {e_off}");
        if same_fp {
            exact_members += 1;
            assert!(e < 1e-4, "member {i} logits rel err {e}");
        }
    }
    assert!(exact_members >= 1);
}

#[test]
fn bad_inputs_are_errors() {
    let cfg = RegressorConfig::default();
    let b: Vec<f32> = vec![-1.0, 0.0, 1.0];
    assert!(FittedEnsemble::fit(&[1.0, 2.0, 3.0], &[1.0, 2.0], 2, &cfg, &b).is_err());
    assert!(FittedEnsemble::fit(&[1.0, f64::INFINITY], &[1.0, 2.0], 1, &cfg, &b).is_err());
    assert!(FittedEnsemble::fit(&[1.0, 2.0], &[1.0, f64::NAN], 1, &cfg, &b).is_err());
    assert!(FittedEnsemble::fit(&[1.0, 2.0], &[1.0, 2.0], 1, &cfg, &[1.0, 0.0]).is_err());
    assert!(FittedEnsemble::fit(&[], &[], 1, &cfg, &b).is_err());
    let zero = RegressorConfig { n_estimators: 0, ..cfg.clone() };
    assert!(FittedEnsemble::fit(&[1.0, 2.0], &[1.0, 2.0], 1, &zero, &b).is_err());
    // constant target: constant predictions without any model call
    let ens = FittedEnsemble::fit(&[1.0, 2.0, 3.0], &[5.0, 5.0, 5.0], 1, &cfg, &b).unwrap();
    let o = ens.combine(&[], 2, 0.9).unwrap();
    assert_eq!(o.mean, vec![5.0, 5.0]);
    assert_eq!(o.quantiles[1], [5.0; 9]);
    // all features constant: the official error
    assert!(FittedEnsemble::fit(&[1.0, 1.0, 1.0], &[1.0, 2.0, 3.0], 1, &cfg, &b).is_err());
}

// ---------------------------------------------------------------------------------
// numpy Generator streams

#[test]
fn numpy_generator_streams_match_numpy() {
    let g = load("numpy_rng.txt");
    let ints = |k: &str| -> Vec<i64> { g[k].v.iter().map(|&v| v as i64).collect() };
    for seed in [0u64, 1, 12345, (1 << 31) - 2, (1 << 40) + 7] {
        let mut r = NumpyGenerator::new(seed);
        let p = format!("s{seed}_");
        assert_eq!(r.integers_n(0, (1 << 31) - 1, 6), ints(&(p.clone() + "int31")), "seed {seed}");
        assert_eq!((0..5).map(|_| r.integers(0, 1000)).collect::<Vec<_>>(), ints(&(p.clone() + "int1000")));
        assert_eq!(r.integers_n(0, 1 << 16, 3), ints(&(p.clone() + "int16")));
        // 64-bit range (values < 2^53, exact in the f64 golden file)
        assert_eq!((0..4).map(|_| r.integers(-(1 << 40), 1 << 50)).collect::<Vec<_>>(), ints(&(p.clone() + "int_big")));
        let c8: Vec<i64> = r.choice_without_replacement(8, 8).unwrap().iter().map(|&v| v as i64).collect();
        assert_eq!(c8, ints(&(p.clone() + "choice8")));
        let cs: Vec<i64> = r.choice_without_replacement(100, 7).unwrap().iter().map(|&v| v as i64).collect();
        assert_eq!(cs, ints(&(p.clone() + "choice_small")));
        let ct: Vec<i64> = r.choice_without_replacement(20000, 600).unwrap()[..50].iter().map(|&v| v as i64).collect();
        assert_eq!(ct, ints(&(p.clone() + "choice_tail")));
        let pm: Vec<i64> = r.permutation(37).iter().map(|&v| v as i64).collect();
        assert_eq!(pm, ints(&(p.clone() + "perm")));
        assert_eq!(r.integers_n(0, 10, 5), ints(&(p + "after")));
    }
    assert!(NumpyGenerator::new(0).choice_without_replacement(3, 4).is_none());
}
