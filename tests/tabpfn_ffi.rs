//! The C entry points of the TabPFN regressor on its own (src/ffi/tabpfn.rs): bit for bit
//! the predictions of `tfms3 tabpfn-predict` and of `tabpfn_v2::TabPfnRegressor` on the same
//! inputs and settings, and the official tabpfn 2.2.1 golden outputs of the `tabpfn-v2`
//! crate (crates/tabpfn/tests/golden/regressor, the tiny random-weight checkpoint: the only
//! model with official goldens on this machine).

use std::collections::HashMap;
use std::ffi::{CStr, CString};
use std::path::PathBuf;

use tfms3::ffi::status::tfms3_status::{self, *};
use tfms3::ffi::tabpfn::*;

#[path = "../crates/tabpfn/tests/common/golden.rs"]
mod golden;
use golden::{rel_err, spearman, Rec};

fn data_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("crates/tabpfn/tests/golden/regressor")
}

fn load(name: &str) -> HashMap<String, Rec> {
    golden::load_from(&data_dir(), name)
}

fn last_error() -> String {
    unsafe { CStr::from_ptr(tfms3::ffi::tfms3_last_error_message()) }.to_string_lossy().into_owned()
}

fn ok(s: tfms3_status) {
    assert_eq!(s, TFMS3_OK, "{}", last_error());
}

/// A fitted handle; `model` None = the embedded shipped PFN.
struct Handle(*mut tfms3_tabpfn);

impl Handle {
    fn new(model: Option<&str>, n_estimators: usize, seed: u64, settings: &[(&str, &str)]) -> Handle {
        let path = model.map(|m| CString::new(m).unwrap());
        let mut h = std::ptr::null_mut();
        ok(unsafe { tfms3_tabpfn_new(path.as_ref().map_or(std::ptr::null(), |p| p.as_ptr()), n_estimators, seed, &mut h) });
        for (k, v) in settings {
            let (k, v) = (CString::new(*k).unwrap(), CString::new(*v).unwrap());
            ok(unsafe { tfms3_tabpfn_set(h, k.as_ptr(), v.as_ptr()) });
        }
        Handle(h)
    }

    fn fit(&self, x: &[f64], y: &[f64], d: usize) {
        ok(unsafe { tfms3_tabpfn_fit(self.0, x.as_ptr(), y.len(), d, y.as_ptr()) });
    }

    /// (mean, median, quantiles row-major)
    fn predict(&self, x: &[f64], d: usize) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
        let m = x.len() / d;
        let (mut mean, mut med, mut q) = (vec![0.0; m], vec![0.0; m], vec![0.0; m * TFMS3_TABPFN_N_QUANTILES]);
        ok(unsafe { tfms3_tabpfn_predict_full(self.0, x.as_ptr(), m, d, mean.as_mut_ptr(), med.as_mut_ptr(), q.as_mut_ptr()) });
        let mut mean2 = vec![0.0; m];
        ok(unsafe { tfms3_tabpfn_predict(self.0, x.as_ptr(), m, d, mean2.as_mut_ptr()) });
        assert_eq!(bits(&mean), bits(&mean2), "predict and predict_full agree bit for bit");
        (mean, med, q)
    }
}

impl Drop for Handle {
    fn drop(&mut self) {
        unsafe { tfms3_tabpfn_free(self.0) }
    }
}

fn bits(v: &[f64]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}

fn write_csv(path: &std::path::Path, d: usize, x: &[f64], y: Option<&[f64]>) {
    let mut names: Vec<String> = (0..d).map(|j| format!("f{j}")).collect();
    if y.is_some() {
        names.push("y".into());
    }
    let mut s = names.join(",") + "\n";
    for r in 0..x.len() / d {
        // `{}` of an f64 is the shortest string that parses back to the same bits
        let mut cells: Vec<String> = x[r * d..(r + 1) * d].iter().map(|v| format!("{v}")).collect();
        if let Some(y) = y {
            cells.push(format!("{}", y[r]));
        }
        s += &(cells.join(",") + "\n");
    }
    std::fs::write(path, s).unwrap();
}

/// `tfms3 tabpfn-predict` on the same data: (mean, median, quantiles row-major).
fn cli(model: &str, x: &[f64], y: &[f64], xt: &[f64], d: usize, args: &[&str]) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let dir = std::env::temp_dir().join(format!("tfms3-tabpfn-ffi-{}-{}", std::process::id(), args.join("_")));
    std::fs::create_dir_all(&dir).unwrap();
    let (tr, te, out) = (dir.join("train.csv"), dir.join("test.csv"), dir.join("pred.csv"));
    write_csv(&tr, d, x, Some(y));
    write_csv(&te, d, xt, None);
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_tfms3"))
        .args(["tabpfn-predict", "--model", model])
        .args(["--train", tr.to_str().unwrap(), "--test", te.to_str().unwrap(), "--out", out.to_str().unwrap()])
        .args(args)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = std::fs::read_to_string(&out).unwrap();
    let (mut mean, mut med, mut q) = (vec![], vec![], vec![]);
    for line in text.lines().skip(1) {
        let v: Vec<f64> = line.split(',').map(|c| c.parse().unwrap()).collect();
        mean.push(v[0]);
        med.push(v[1]);
        q.extend_from_slice(&v[2..]);
    }
    std::fs::remove_dir_all(&dir).ok();
    (mean, med, q)
}

fn problem() -> (Vec<f64>, Vec<f64>, Vec<f64>, usize) {
    let (n, m, d) = (40, 12, 5);
    let mut x: Vec<f64> = (0..n * d).map(|i| ((i * 31 % 71) as f64 * 0.11).sin() * 2.0).collect();
    let y: Vec<f64> = (0..n).map(|i| 50.0 + 4.0 * x[i * d] - 3.0 * x[i * d + 1] * x[i * d + 2]).collect();
    let mut xt: Vec<f64> = (0..m * d).map(|i| ((i * 17 % 43) as f64 * 0.13).cos() * 2.0).collect();
    x[7] = f64::NAN; // missing values take the same path in both
    xt[3] = f64::NAN;
    (x, y, xt, d)
}

/// The C API and the CLI, on the shipped PFN and on the tiny checkpoint, with the
/// default settings and the search's (safepower, 1 member, fingerprint on or off):
/// identical bits for every output column.
#[test]
fn same_bits_as_the_cli() {
    let (x, y, xt, d) = problem();
    let shipped = concat!(env!("CARGO_MANIFEST_DIR"), "/models/tfms3-pfn-v2.ckpt");
    let tiny = data_dir().join("tiny_reg.ckpt");
    let tiny = tiny.to_str().unwrap();
    // (model for the C API, model for the CLI, n_estimators, seed, settings, CLI flags)
    type Case<'a> = (Option<&'a str>, &'a str, usize, u64, &'a [(&'a str, &'a str)], &'a [&'a str]);
    let cases: [Case; 4] = [
        (None, shipped, 8, 0, &[], &[]),
        (None, shipped, 1, 3, &[("members", "safepower")], &["--members", "safepower", "--n-estimators", "1", "--seed", "3"]),
        (Some(tiny), tiny, 5, 42, &[], &["--n-estimators", "5", "--seed", "42"]),
        (
            Some(tiny),
            tiny,
            4,
            7,
            &[("fingerprint", "false"), ("n_threads", "2")],
            &["--n-estimators", "4", "--seed", "7", "--no-fingerprint"],
        ),
    ];
    for (model, cli_model, n_est, seed, settings, args) in cases {
        let h = Handle::new(model, n_est, seed, settings);
        h.fit(&x, &y, d);
        let ours = h.predict(&xt, d);
        let theirs = cli(cli_model, &x, &y, &xt, d, args);
        assert_eq!(bits(&ours.0), bits(&theirs.0), "mean, {cli_model} {args:?}");
        assert_eq!(bits(&ours.1), bits(&theirs.1), "median, {cli_model} {args:?}");
        assert_eq!(bits(&ours.2), bits(&theirs.2), "quantiles, {cli_model} {args:?}");
        assert!(ours.0.iter().all(|v| v.is_finite()));
    }
}

/// The official tabpfn 2.2.1 outputs (tiny checkpoint): with the fingerprint off the
/// pipeline agrees to float noise; with the defaults, against the golden recorded with
/// numpy's libm code paths, within the crate's own criterion (spearman >= 0.999; see
/// crates/tabpfn/tests/tabpfn_regressor.rs for why the fingerprint is not bit-exact).
#[test]
fn official_golden_predictions() {
    let tiny = data_dir().join("tiny_reg.ckpt");
    for (file, n_est, seed) in [("e2e_search.txt", 8, 0u64), ("e2e_nan.txt", 5, 42)] {
        let g = load(file);
        let (xtr, ytr, xte) = (&g["x_train"], &g["y_train"], &g["x_test"]);
        let h = Handle::new(tiny.to_str(), n_est, seed, &[("fingerprint", "false")]);
        h.fit(&xtr.v, &ytr.v, xtr.cols);
        let (mean, med, q) = h.predict(&xte.v, xte.cols);
        let (em, ed, eq) =
            (rel_err(&mean, &g["nofp_mean"].v), rel_err(&med, &g["nofp_median"].v), rel_err(&q, &g["nofp_quantiles"].v));
        eprintln!("{file} no fingerprint: mean {em:.2e} median {ed:.2e} quantiles {eq:.2e}");
        assert!(em < 1e-3 && ed < 1e-3 && eq < 1e-3, "{file}: {em} {ed} {eq}");
        let h = Handle::new(tiny.to_str(), n_est, seed, &[]);
        h.fit(&xtr.v, &ytr.v, xtr.cols);
        let (mean, _, _) = h.predict(&xte.v, xte.cols);
        let rho = spearman(&mean, &g["default_libm_mean"].v);
        eprintln!("{file} defaults: spearman {rho:.5} against the official (libm)");
        assert!(rho >= 0.999, "{file}: spearman {rho}");
    }
}

/// The embedded model is the shipped file: NULL and the path give the same bits.
#[test]
fn embedded_model_is_the_shipped_file() {
    let (x, y, xt, d) = problem();
    let shipped = concat!(env!("CARGO_MANIFEST_DIR"), "/models/tfms3-pfn-v2.ckpt");
    let a = Handle::new(None, 2, 1, &[]);
    let b = Handle::new(Some(shipped), 2, 1, &[]);
    a.fit(&x, &y, d);
    b.fit(&x, &y, d);
    assert_eq!(bits(&a.predict(&xt, d).0), bits(&b.predict(&xt, d).0));
}

/// Truncated and bit-flipped checkpoints are refused with a status, never a panic or a
/// crash (the loader's own fuzz tests cover far more; this checks the C boundary).
#[test]
fn hostile_model_files_give_a_status() {
    let bytes = std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/models/tfms3-pfn-v2.ckpt")).unwrap();
    let dir = std::env::temp_dir().join(format!("tfms3-tabpfn-ffi-hostile-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("m.ckpt");
    let cp = CString::new(p.to_str().unwrap()).unwrap();
    let mut variants: Vec<Vec<u8>> = vec![vec![], bytes[..100].to_vec(), bytes[..bytes.len() / 2].to_vec()];
    for k in [30usize, 1000, 50_000, bytes.len() - 10] {
        let mut b = bytes.clone();
        b[k] ^= 0xff;
        variants.push(b);
    }
    for (i, v) in variants.iter().enumerate() {
        std::fs::write(&p, v).unwrap();
        let mut h = std::ptr::null_mut();
        let s = unsafe { tfms3_tabpfn_new(cp.as_ptr(), 1, 0, &mut h) };
        assert_ne!(s, TFMS3_PANIC, "variant {i}: {}", last_error());
        if s == TFMS3_OK {
            // a flip inside a weight's bytes still loads; it must then run or fail cleanly
            let (x, y, xt, d) = problem();
            let h = Handle(h);
            let st = unsafe { tfms3_tabpfn_fit(h.0, x.as_ptr(), y.len(), d, y.as_ptr()) };
            assert_ne!(st, TFMS3_PANIC);
            let mut out = vec![0.0; xt.len() / d];
            let st = unsafe { tfms3_tabpfn_predict(h.0, xt.as_ptr(), out.len(), d, out.as_mut_ptr()) };
            assert_ne!(st, TFMS3_PANIC, "{}", last_error());
        } else {
            assert!(h.is_null());
            assert!(matches!(s, TFMS3_CORRUPT_FILE | TFMS3_IO_ERROR), "variant {i}: {s:?} {}", last_error());
        }
    }
    std::fs::remove_dir_all(&dir).ok();
}

fn set(h: &Handle, key: &str, value: &str) -> tfms3_status {
    let (k, v) = (CString::new(key).unwrap(), CString::new(value).unwrap());
    unsafe { tfms3_tabpfn_set(h.0, k.as_ptr(), v.as_ptr()) }
}

fn try_fit(h: &Handle, n: usize, d: usize) -> tfms3_status {
    let x: Vec<f64> = (0..n * d).map(|i| (i as f64 * 0.37).sin()).collect();
    let y: Vec<f64> = (0..n).map(|i| (i % 13) as f64).collect();
    unsafe { tfms3_tabpfn_fit(h.0, x.as_ptr(), n, d, y.as_ptr()) }
}

fn n_features(h: &Handle) -> usize {
    let mut d = usize::MAX;
    ok(unsafe { tfms3_tabpfn_n_features(h.0, &mut d) });
    d
}

/// tabpfn 2.2.1's limits at fit, as in the CLI: more than TFMS3_TABPFN_MAX_FEATURES features,
/// TFMS3_TABPFN_MAX_SAMPLES rows or (the handle runs on the CPU) TFMS3_TABPFN_MAX_CPU_SAMPLES
/// rows is TFMS3_INVALID_ARGUMENT naming the setting, and leaves the previous fit; the setting
/// `ignore_pretraining_limits` lifts them. (A fit only preprocesses, so even 10001 rows are
/// quick; nothing here predicts over a large context.)
#[test]
fn pretraining_limits_and_their_setting() {
    use tfms3::search::tabpfn::{MAX_CPU_SAMPLES, MAX_NUMBER_OF_FEATURES, MAX_NUMBER_OF_SAMPLES};
    assert_eq!(
        (TFMS3_TABPFN_MAX_SAMPLES, TFMS3_TABPFN_MAX_FEATURES, TFMS3_TABPFN_MAX_CPU_SAMPLES),
        (MAX_NUMBER_OF_SAMPLES, MAX_NUMBER_OF_FEATURES, MAX_CPU_SAMPLES)
    );
    assert_eq!((TFMS3_TABPFN_MAX_SAMPLES, TFMS3_TABPFN_MAX_FEATURES, TFMS3_TABPFN_MAX_CPU_SAMPLES), (10_000, 500, 1_000));
    assert_eq!(TFMS3_TABPFN_MAX_ESTIMATORS, tfms3::search::tabpfn::MAX_ESTIMATORS);
    let h = Handle::new(None, 1, 0, &[("members", "safepower")]);
    ok(try_fit(&h, 20, 2));
    // TABPFN_ALLOW_CPU_LARGE_DATASET is not set in this test process unless the caller set it
    // (setting it here would race the other tests' threads), so the cpu rule is checked only
    // when it is absent; the CLI tests cover the variable.
    let cpu_rule = std::env::var_os("TABPFN_ALLOW_CPU_LARGE_DATASET").is_none();
    let refused: &[(usize, usize, &str)] = &[
        (3, TFMS3_TABPFN_MAX_FEATURES + 1, "501 features"),
        (TFMS3_TABPFN_MAX_SAMPLES + 1, 1, "10001 training rows"),
        (TFMS3_TABPFN_MAX_CPU_SAMPLES + 1, 1, "1001 training rows on the cpu"),
    ];
    for &(n, d, what) in refused {
        if what.contains("cpu") && !cpu_rule {
            continue;
        }
        assert_eq!(try_fit(&h, n, d), TFMS3_INVALID_ARGUMENT, "{n} x {d}");
        let e = last_error();
        assert!(e.contains(what) && e.contains("\"ignore_pretraining_limits\", \"true\""), "{e}");
        assert_eq!(n_features(&h), 2, "a refused fit keeps the previous one");
    }
    // at the limits: accepted
    ok(try_fit(&h, TFMS3_TABPFN_MAX_CPU_SAMPLES, 1));
    ok(try_fit(&h, 3, TFMS3_TABPFN_MAX_FEATURES));
    // the setting: strict booleans; lifts every limit; false restores them
    for bad in ["yes", "", "TRUE", "2"] {
        assert_eq!(set(&h, "ignore_pretraining_limits", bad), TFMS3_INVALID_ARGUMENT, "{bad:?}");
    }
    ok(set(&h, "ignore_pretraining_limits", "true"));
    for &(n, d, _) in refused {
        ok(try_fit(&h, n, d));
        assert_eq!(n_features(&h), d);
    }
    // the last fit, 1001 rows: it predicts (one row, so that this stays quick)
    let mut mean = [f64::NAN];
    ok(unsafe { tfms3_tabpfn_predict(h.0, [0.5].as_ptr(), 1, 1, mean.as_mut_ptr()) });
    assert!(mean[0].is_finite());
    ok(set(&h, "ignore_pretraining_limits", "0"));
    assert_eq!(try_fit(&h, TFMS3_TABPFN_MAX_SAMPLES + 1, 1), TFMS3_INVALID_ARGUMENT);
    // the unknown-key message lists the new key
    assert_eq!(set(&h, "ignore_limits", "true"), TFMS3_INVALID_ARGUMENT);
    assert!(last_error().contains("ignore_pretraining_limits"));
}

/// The C API's caps are the CLI's: n_estimators 1..=256, n_threads 1..=256.
#[test]
fn caps_equal_the_clis() {
    use tfms3::search::tabpfn::{MAX_ESTIMATORS, MAX_THREADS};
    let mut h = std::ptr::null_mut();
    for n in [0, MAX_ESTIMATORS + 1, usize::MAX] {
        assert_eq!(unsafe { tfms3_tabpfn_new(std::ptr::null(), n, 0, &mut h) }, TFMS3_INVALID_ARGUMENT, "{n}");
        assert!(h.is_null());
    }
    let h = Handle::new(None, MAX_ESTIMATORS, 0, &[]);
    for (key, v) in [("n_estimators", "0"), ("n_estimators", "257"), ("n_threads", "0"), ("n_threads", "257")] {
        assert_eq!(set(&h, key, v), TFMS3_INVALID_ARGUMENT, "{key} = {v}");
    }
    ok(set(&h, "n_threads", &MAX_THREADS.to_string()));
}

/// Issue 33: targets of +-3e38 are finite as f32 and accepted, but overflow the model's f32
/// normalization: the predictions were NaN with an OK status. Now TFMS3_NON_FINITE, nothing
/// written.
#[test]
fn predictions_that_would_not_be_finite_are_an_error() {
    let (x, _, xt, d) = problem();
    let n = x.len() / d;
    let y: Vec<f64> = (0..n).map(|i| if i % 2 == 0 { 3e38 } else { -3e38 }).collect();
    let h = Handle::new(None, 1, 0, &[]);
    h.fit(&x, &y, d);
    let m = xt.len() / d;
    let mut mean = vec![7.0; m];
    let s = unsafe { tfms3_tabpfn_predict(h.0, xt.as_ptr(), m, d, mean.as_mut_ptr()) };
    assert_eq!(s, TFMS3_NON_FINITE, "{}", last_error());
    assert!(last_error().contains("TabPFN prediction"), "{}", last_error());
    assert!(mean.iter().all(|v| *v == 7.0), "nothing written");
    let s = unsafe {
        tfms3_tabpfn_predict_full(h.0, xt.as_ptr(), m, d, mean.as_mut_ptr(), std::ptr::null_mut(), std::ptr::null_mut())
    };
    assert_eq!(s, TFMS3_NON_FINITE, "{}", last_error());
}
