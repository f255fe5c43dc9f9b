//! The TabPFN side of tfms3 against the golden data of the `tabpfn-v2` crate
//! (crates/tabpfn/tests/golden/regressor): the `Surrogate` impl of the regressor
//! (src/search/tabpfn.rs) and the `tfms3 tabpfn-predict` command line.

use std::collections::HashMap;
use std::path::PathBuf;

use tabpfn_v2::{RegressorConfig, TabPfnModel, TabPfnRegressor};
use tfms3::surrogate::Surrogate;

#[path = "../crates/tabpfn/tests/common/golden.rs"]
mod golden;
use golden::{rel_err, Rec};

fn data_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("crates/tabpfn/tests/golden/regressor")
}

fn load(name: &str) -> HashMap<String, Rec> {
    golden::load_from(&data_dir(), name)
}

fn tiny_model() -> std::sync::Arc<TabPfnModel> {
    std::sync::Arc::new(TabPfnModel::load(&data_dir().join("tiny_reg.ckpt")).unwrap())
}

/// The `Surrogate` interface over the regressor: name, fit/predict, repeated predicts reuse
/// the fitted preprocessing and give identical results, the spread is non-negative.
#[test]
fn surrogate_interface() {
    let g = load("e2e_search.txt");
    let (xtr, ytr, xte) = (&g["x_train"], &g["y_train"], &g["x_test"]);
    let mut s = TabPfnRegressor::new(tiny_model(), RegressorConfig { fingerprint: false, ..RegressorConfig::default() });
    assert_eq!(s.name(), "tabpfn");
    assert!(s.predict(&xte.v).is_err(), "predict before fit must fail");
    Surrogate::fit(&mut s, &xtr.v, &ytr.v, xtr.cols).unwrap();
    let a = Surrogate::predict(&mut s, &xte.v).unwrap();
    let b = Surrogate::predict(&mut s, &xte.v[..10 * xte.cols]).unwrap();
    assert_eq!(a.mean.len(), xte.rows);
    assert!(rel_err(&b.mean, &a.mean[..10]) < 1e-6, "test rows are independent");
    assert!(a.std.as_ref().unwrap().iter().all(|&v| v >= 0.0));
    assert!(rel_err(&a.mean, &g["nofp_mean"].v) < 1e-3);
    assert!(Surrogate::predict(&mut s, &xte.v[..xte.cols - 1]).is_err(), "wrong width must fail");
}

fn tfms3(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_tfms3")).args(args).output().expect("run tfms3")
}

fn tmpdir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("tfms3-cli-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn write_csv(path: &std::path::Path, header: &str, rows: usize, cols: usize, v: &[f64], y: Option<&[f64]>) {
    let mut s = format!("{header}\n");
    for r in 0..rows {
        let mut cells: Vec<String> = (0..cols).map(|j| format!("{}", v[r * cols + j])).collect();
        if let Some(y) = y {
            cells.push(format!("{}", y[r]));
        }
        s.push_str(&cells.join(","));
        s.push('\n');
    }
    std::fs::write(path, s).unwrap();
}

#[test]
fn cli_help_and_usage_errors() {
    let o = tfms3(&["--help"]);
    assert!(o.status.success());
    let h = String::from_utf8_lossy(&o.stdout);
    assert!(h.contains("tabpfn-predict") && h.contains("--no-fingerprint") && h.contains("Prior-Labs/TabPFN-v2-reg"));
    let o = tfms3(&["tabpfn-predict", "--train", "a.csv"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--test is required"));
    let o = tfms3(&["tabpfn-predict", "--bogus"]);
    assert_eq!(o.status.code(), Some(2));
    let o = tfms3(&["tabpfn-predict", "--train", "a", "--test", "b", "--out", "c", "--n-estimators", "0"]);
    assert_eq!(o.status.code(), Some(2));
    let o = tfms3(&["frobnicate"]);
    assert_eq!(o.status.code(), Some(2));
}

#[test]
fn cli_bad_files_are_clear_errors() {
    let d = tmpdir("bad");
    let (tr, te, out) = (d.join("train.csv"), d.join("test.csv"), d.join("pred.csv"));
    let run = |model: &str| {
        tfms3(&[
            "tabpfn-predict",
            "--model",
            model,
            "--train",
            tr.to_str().unwrap(),
            "--test",
            te.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ])
    };
    let ck = data_dir().join("tiny_reg.ckpt");
    let ck = ck.to_str().unwrap();
    // missing train file
    let o = run(ck);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("cannot read"));
    // no y column
    std::fs::write(&tr, "a,b\n1,2\n3,4\n").unwrap();
    std::fs::write(&te, "a\n1\n").unwrap();
    let o = run(ck);
    assert!(String::from_utf8_lossy(&o.stderr).contains("`y`"), "{}", String::from_utf8_lossy(&o.stderr));
    // non-numeric cell
    std::fs::write(&tr, "a,y\n1,2\nfoo,4\n").unwrap();
    let o = run(ck);
    assert!(String::from_utf8_lossy(&o.stderr).contains("not a number"));
    // test columns differ
    std::fs::write(&tr, "a,b,y\n1,2,3\n3,4,5\n").unwrap();
    std::fs::write(&te, "a,c\n1,2\n").unwrap();
    let o = run(ck);
    assert!(String::from_utf8_lossy(&o.stderr).contains("expected the train feature columns"));
    // ragged row
    std::fs::write(&te, "a,b\n1,2,3\n").unwrap();
    let o = run(ck);
    assert!(String::from_utf8_lossy(&o.stderr).contains("cells"));
    // missing model file: TFMS3_NOT_FOUND message with where to get it
    std::fs::write(&te, "a,b\n1,2\n").unwrap();
    let o = run(d.join("nope.ckpt").to_str().unwrap());
    assert_eq!(o.status.code(), Some(1));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("Prior-Labs/TabPFN-v2-reg") && e.contains("tabpfn-v2-regressor.ckpt"), "{e}");
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn cli_end_to_end_no_fingerprint() {
    let g = load("e2e_search.txt");
    let (xtr, ytr, xte) = (&g["x_train"], &g["y_train"], &g["x_test"]);
    let d = tmpdir("e2e");
    let names: Vec<String> = (0..xtr.cols).map(|j| format!("f{j}")).collect();
    write_csv(&d.join("train.csv"), &format!("{},y", names.join(",")), xtr.rows, xtr.cols, &xtr.v, Some(&ytr.v));
    write_csv(&d.join("test.csv"), &names.join(","), xte.rows, xte.cols, &xte.v, None);
    let out = d.join("pred.csv");
    let ck = data_dir().join("tiny_reg.ckpt");
    let o = tfms3(&[
        "tabpfn-predict",
        "--model",
        ck.to_str().unwrap(),
        "--train",
        d.join("train.csv").to_str().unwrap(),
        "--test",
        d.join("test.csv").to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--no-fingerprint",
        "--n-estimators",
        "8",
        "--seed",
        "0",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = std::fs::read_to_string(&out).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next().unwrap(), "mean,median,q10,q20,q30,q40,q50,q60,q70,q80,q90");
    let mean: Vec<f64> = lines.map(|l| l.split(',').next().unwrap().parse().unwrap()).collect();
    assert_eq!(mean.len(), xte.rows);
    let err = rel_err(&mean, &g["nofp_mean"].v);
    assert!(err < 1e-3, "cli mean rel err {err}");
    std::fs::remove_dir_all(&d).ok();
}

/// `tfms3 tabpfn-predict --model <shipped PFN>` runs, with the members the search uses
/// (`--members safepower --n-estimators 1`) and with the official ensemble.
#[test]
fn cli_predicts_with_the_shipped_pfn() {
    let d = tmpdir("shipped");
    let (n, m, f) = (32, 6, 4);
    let x: Vec<f64> = (0..(n + m) * f).map(|i| ((i * 29 % 53) as f64 * 0.07).sin()).collect();
    let y: Vec<f64> = (0..n).map(|i| 3000.0 + 50.0 * x[i * f] - 20.0 * x[i * f + 1] * x[i * f + 1]).collect();
    write_csv(&d.join("train.csv"), "a,b,c,d,y", n, f, &x[..n * f], Some(&y));
    write_csv(&d.join("test.csv"), "a,b,c,d", m, f, &x[n * f..], None);
    let model = concat!(env!("CARGO_MANIFEST_DIR"), "/models/tfms3-pfn-v1.ckpt");
    for extra in [&["--members", "safepower", "--n-estimators", "1"][..], &[][..]] {
        let out = d.join("pred.csv");
        let mut args = vec!["tabpfn-predict", "--model", model, "--train"];
        let (tr, te, o) = (d.join("train.csv"), d.join("test.csv"), out.clone());
        args.extend([tr.to_str().unwrap(), "--test", te.to_str().unwrap(), "--out", o.to_str().unwrap()]);
        args.extend(extra);
        let r = tfms3(&args);
        assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
        let text = std::fs::read_to_string(&out).unwrap();
        let means: Vec<f64> = text.lines().skip(1).map(|l| l.split(',').next().unwrap().parse().unwrap()).collect();
        assert_eq!(means.len(), m);
        assert!(means.iter().all(|v| v.is_finite() && (2800.0..3200.0).contains(v)), "{means:?}");
    }
    let r = tfms3(&["tabpfn-predict", "--model", model, "--members", "bogus", "--train", "a", "--test", "b", "--out", "c"]);
    assert_eq!(r.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&r.stderr).contains("--members"));
    std::fs::remove_dir_all(&d).ok();
}
