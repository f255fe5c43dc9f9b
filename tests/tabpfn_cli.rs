//! The TabPFN side of tfms3 against the golden data of the `tabpfn-v2` crate
//! (crates/tabpfn/tests/golden/regressor): the `Surrogate` impl of the regressor
//! (src/search/tabpfn.rs) and the `tfms3 tabpfn-predict` command line.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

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
    tfms3_env(args, &[])
}

/// `tfms3 args` with `env` set and the official package's CPU override unset otherwise, so
/// that the caller's environment cannot change what a test sees.
fn tfms3_env(args: &[&str], env: &[(&str, &str)]) -> std::process::Output {
    let mut c = std::process::Command::new(env!("CARGO_BIN_EXE_tfms3"));
    c.args(args).env_remove("TABPFN_ALLOW_CPU_LARGE_DATASET").envs(env.iter().copied());
    c.output().expect("run tfms3")
}

fn stderr(o: &std::process::Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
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
    let e = stderr(&o);
    assert!(e.contains("required") && e.contains("--test") && e.contains("--out"), "{e}");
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
    let model = concat!(env!("CARGO_MANIFEST_DIR"), "/models/tfms3-pfn-v2.ckpt");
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

/// `--help` (and `-h`, and `tabpfn-predict --help`) shows every option with its default and
/// the input limits; `--version` prints the crate's version.
#[test]
fn cli_help_lists_every_option_with_its_default() {
    let o = tfms3(&["--help"]);
    assert!(o.status.success());
    let h = String::from_utf8_lossy(&o.stdout).into_owned();
    for opt in [
        "--model",
        "--train",
        "--test",
        "--out",
        "--n-estimators",
        "--seed",
        "--threads",
        "--device",
        "--no-fingerprint",
        "--members",
        "--ignore-pretraining-limits",
        "tabpfn-locate",
        "config-keys",
        "--version",
    ] {
        assert!(h.contains(opt), "--help lacks {opt}:\n{h}");
    }
    for default in ["[default: 8]", "[default: 0]", "[default: 1]", "[default: cpu]", "[default: official]", "[default: off]"] {
        assert!(h.contains(default), "--help lacks {default}:\n{h}");
    }
    assert!(h.contains("$TFMS3_TABPFN_MODEL"), "--model's default lookup");
    // The limits, with the numbers the code checks.
    for limit in ["256 MiB", "268435456 bytes", "500 feature", "10000", "1000 training rows", "TABPFN_ALLOW_CPU_LARGE_DATASET"] {
        assert!(h.contains(limit), "--help lacks the limit {limit:?}:\n{h}");
    }
    assert_eq!(tfms3(&["-h"]).stdout, o.stdout, "-h is --help");
    let sub = tfms3(&["tabpfn-predict", "--help"]);
    assert!(sub.status.success());
    let sh = String::from_utf8_lossy(&sub.stdout);
    assert!(sh.contains("--ignore-pretraining-limits") && sh.contains("[default: 8]") && sh.contains("256 MiB"), "{sh}");
    // no command at all: the help, with the usage-error status
    let none = tfms3(&[]);
    assert_eq!(none.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&none.stdout).contains("tabpfn-predict"));

    let v = tfms3(&["--version"]);
    assert!(v.status.success());
    assert_eq!(String::from_utf8_lossy(&v.stdout).trim(), format!("tfms3 {}", env!("CARGO_PKG_VERSION")));
}

/// The CLI's caps are the library's (`tfms3::search::tabpfn::MAX_ESTIMATORS` / `MAX_THREADS`),
/// checked before any file is read; a number too large for any integer type is refused too.
#[test]
fn cli_caps_equal_the_librarys() {
    use tfms3::search::tabpfn::{MAX_ESTIMATORS, MAX_THREADS};
    let base = ["tabpfn-predict", "--train", "a", "--test", "b", "--out", "c"];
    let over_e = (MAX_ESTIMATORS + 1).to_string();
    let over_t = (MAX_THREADS + 1).to_string();
    for (flag, v) in [
        ("--n-estimators", "0"),
        ("--n-estimators", over_e.as_str()),
        ("--n-estimators", "18446744073709551615"),
        ("--n-estimators", "99999999999999999999999"),
        ("--n-estimators", "-1"),
        ("--threads", "0"),
        ("--threads", over_t.as_str()),
        ("--seed", "-1"),
        ("--seed", "1e3"),
    ] {
        let mut args = base.to_vec();
        args.extend([flag, v]);
        let o = tfms3(&args);
        assert_eq!(o.status.code(), Some(2), "{flag} {v}: {}", stderr(&o));
        assert!(stderr(&o).contains(flag), "{flag} {v}: {}", stderr(&o));
    }
    let mut args = base.to_vec();
    args.extend(["--n-estimators", &over_e]);
    assert!(stderr(&tfms3(&args)).contains(&format!("1..={MAX_ESTIMATORS}")));
}

fn predict_args<'a>(model: &'a str, tr: &'a Path, te: &'a Path, out: &'a Path) -> Vec<&'a str> {
    let (tr, te, out) = (tr.to_str().unwrap(), te.to_str().unwrap(), out.to_str().unwrap());
    vec!["tabpfn-predict", "--model", model, "--train", tr, "--test", te, "--out", out]
}

/// Quoted fields (RFC 4180: commas, quotes and newlines inside a field, padding) read as the
/// same numbers as the plain file: identical predictions.
#[test]
fn cli_reads_quoted_csv_fields() {
    let d = tmpdir("quoted");
    let ck = data_dir().join("tiny_reg.ckpt");
    let ck = ck.to_str().unwrap();
    let (n, f) = (12, 2);
    let x: Vec<f64> = (0..(n + 3) * f).map(|i| (i as f64 * 0.37).sin()).collect();
    let y: Vec<f64> = (0..n).map(|i| 2.0 * x[i * f] - x[i * f + 1]).collect();
    let run = |tag: &str, header_tr: &str, header_te: &str, quote: bool| -> String {
        let q = |v: f64| if quote { format!(" \"{v}\" ") } else { format!("{v}") };
        let mut tr = format!("{header_tr}\n");
        for r in 0..n {
            tr += &format!("{},{},{}\n", q(x[r * f]), q(x[r * f + 1]), q(y[r]));
        }
        // a missing value, quoted or not
        tr += &format!("{},{},{}\n", if quote { "\"\"" } else { "" }, q(0.5), q(1.0));
        let mut te = format!("{header_te}\n");
        for r in n..n + 3 {
            te += &format!("{},{}\n", q(x[r * f]), q(x[r * f + 1]));
        }
        let (trp, tep, out) =
            (d.join(format!("{tag}-train.csv")), d.join(format!("{tag}-test.csv")), d.join(format!("{tag}.csv")));
        std::fs::write(&trp, tr).unwrap();
        std::fs::write(&tep, te).unwrap();
        let mut args = predict_args(ck, &trp, &tep, &out);
        args.extend(["--n-estimators", "2"]);
        let o = tfms3(&args);
        assert!(o.status.success(), "{tag}: {}", stderr(&o));
        std::fs::read_to_string(&out).unwrap()
    };
    let plain = run("plain", "a,b;c,y", "a,b;c", false);
    let quoted = run("quoted", "\"a\",\"b,\"\"c\"\"\n2\",\"y\"", "a,\"b,\"\"c\"\"\n2\"", true);
    assert_eq!(plain, quoted);
    assert_eq!(plain.lines().count(), 4);
    std::fs::remove_dir_all(&d).ok();
}

/// A bad cell is named by file, line (as an editor counts: blank lines and quoted newlines
/// included) and column (number and name).
#[test]
fn cli_errors_name_file_line_and_column() {
    let d = tmpdir("pos");
    let ck = data_dir().join("tiny_reg.ckpt");
    let (tr, te, out) = (d.join("train.csv"), d.join("test.csv"), d.join("pred.csv"));
    std::fs::write(&te, "a,b\n1,2\n").unwrap();
    let args = predict_args(ck.to_str().unwrap(), &tr, &te, &out);
    let cases = [
        ("a,b,y\n1,2,3\n\n4,foo,6\n", ":4: column 2 (\"b\"): \"foo\" is not a number"),
        ("a,b,y\n\"1\n\",2,3\n4,5,inf\n", ":4: column 3 (\"y\"): infinite value"),
        ("a,b,y\r\n1,2,3\r\n1,2\r\n", ":3: 2 cells, the header has 3 columns"),
        ("a,b,y\n1,2,3\n1,\u{fffd},3\n", ":3: column 2 (\"b\")"),
    ];
    for (text, want) in cases {
        std::fs::write(&tr, text).unwrap();
        let o = tfms3(&args);
        assert_eq!(o.status.code(), Some(1));
        let e = stderr(&o);
        assert!(e.contains(&format!("{}{want}", tr.display())), "{text:?}: {e}");
    }
    std::fs::write(&tr, b"a,b,y\n1,2,3\n1,\xff,3\n").unwrap();
    let e = stderr(&tfms3(&args));
    assert!(e.contains(&format!("{}:3: column 2: not valid UTF-8", tr.display())), "{e}");
    std::fs::remove_dir_all(&d).ok();
}

/// `tfms3 args` that must finish within `secs` (a FIFO that were opened would block forever).
fn tfms3_within(args: &[&str], secs: u64) -> std::process::Output {
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_tfms3"))
        .args(args)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let t0 = std::time::Instant::now();
    while child.try_wait().unwrap().is_none() {
        if t0.elapsed().as_secs() >= secs {
            child.kill().ok();
            panic!("tfms3 {args:?} still running after {secs} s");
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    child.wait_with_output().unwrap()
}

/// Inputs of unbounded size are refused before they are read: a CSV above the documented cap
/// (a sparse file: no disk used), a FIFO, a device, a directory; and a FIFO as the model.
#[test]
fn cli_refuses_oversize_and_special_files() {
    let d = tmpdir("size");
    let ck = data_dir().join("tiny_reg.ckpt");
    let ck = ck.to_str().unwrap();
    let (tr, te, out) = (d.join("train.csv"), d.join("test.csv"), d.join("pred.csv"));
    std::fs::write(&tr, "a,y\n1,2\n3,4\n").unwrap();
    std::fs::write(&te, "a\n1\n").unwrap();
    let big = d.join("big.csv");
    std::fs::File::create(&big).unwrap().set_len((256 << 20) + 1).unwrap();
    for (train, test) in [(&big, &te), (&tr, &big)] {
        let o = tfms3(&predict_args(ck, train, test, &out));
        assert_eq!(o.status.code(), Some(1));
        let e = stderr(&o);
        assert!(e.contains(&format!("{}: 268435457 bytes is more than the 256 MiB", big.display())), "{e}");
    }
    std::fs::remove_file(&big).unwrap();

    let fifo = d.join("fifo.csv");
    let st = std::process::Command::new("mkfifo").arg(&fifo).status().unwrap();
    assert!(st.success());
    for (args, what) in [
        (predict_args(ck, &fifo, &te, &out), "is a FIFO"),
        (predict_args(ck, &tr, &fifo, &out), "is a FIFO"),
        (predict_args(ck, Path::new("/dev/zero"), &te, &out), "is a device"),
        (predict_args(ck, &d, &te, &out), "is a directory"),
        (predict_args(fifo.to_str().unwrap(), &tr, &te, &out), "FIFO"),
        // The output too: a FIFO without a reader blocked the CLI forever.
        (predict_args(ck, &tr, &te, &fifo), "is a FIFO"),
        (predict_args(ck, &tr, &te, &d), "is a directory"),
    ] {
        let o = tfms3_within(&args, 30);
        assert_eq!(o.status.code(), Some(1), "{args:?}");
        let e = stderr(&o);
        assert!(e.contains(what) && e.contains("not a regular file"), "{args:?}: {e}");
    }
    std::fs::remove_dir_all(&d).ok();
}

fn write_table(path: &Path, rows: usize, feats: usize, with_y: bool) {
    let mut names: Vec<String> = (0..feats).map(|j| format!("f{j}")).collect();
    if with_y {
        names.push("y".into());
    }
    let mut s = names.join(",") + "\n";
    for r in 0..rows {
        let mut cells: Vec<String> = (0..feats).map(|j| format!("{:.3}", ((r * feats + j) as f64 * 0.61).sin())).collect();
        if with_y {
            cells.push(format!("{}", r % 11));
        }
        s += &(cells.join(",") + "\n");
    }
    std::fs::write(path, s).unwrap();
}

/// tabpfn 2.2.1's limits (500 features, 10000 rows, 1000 rows on the cpu) refuse a fit, and
/// --ignore-pretraining-limits (or, for the cpu rule alone, TABPFN_ALLOW_CPU_LARGE_DATASET=1)
/// lifts them, as the official parameter and variable do. Where a real fit over the limit would
/// be slow (10001 rows), acceptance is shown by the run getting past the check to the next
/// error, the missing model.
#[test]
fn cli_pretraining_limits() {
    use tfms3::search::tabpfn::{MAX_CPU_SAMPLES, MAX_NUMBER_OF_FEATURES, MAX_NUMBER_OF_SAMPLES};
    let d = tmpdir("limits");
    let ck = data_dir().join("tiny_reg.ckpt");
    let ck = ck.to_str().unwrap();
    let nope = d.join("nope.ckpt");
    let nope = nope.to_str().unwrap();
    let out = d.join("pred.csv");
    let fast = ["--n-estimators", "1", "--members", "safepower"];
    let flag = "--ignore-pretraining-limits";
    let allow = [("TABPFN_ALLOW_CPU_LARGE_DATASET", "1")];

    // features: 501 refused; with the flag a real (small) fit
    let (trf, tef) = (d.join("wide.csv"), d.join("wide-test.csv"));
    write_table(&trf, 3, MAX_NUMBER_OF_FEATURES + 1, true);
    write_table(&tef, 1, MAX_NUMBER_OF_FEATURES + 1, false);
    let args = predict_args(ck, &trf, &tef, &out);
    let e = stderr(&tfms3_env(&args, &allow));
    assert!(e.contains("501 features is more than the 500") && e.contains(flag), "{e}");
    let o = tfms3(&[&args[..], &fast[..], &[flag]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    write_table(&trf, 3, MAX_NUMBER_OF_FEATURES, true);
    write_table(&tef, 1, MAX_NUMBER_OF_FEATURES, false);
    let o = tfms3(&[&args[..], &fast[..]].concat());
    assert!(o.status.success(), "500 features are within the limit: {}", stderr(&o));

    // the cpu rule: 1001 rows refused; the flag or the variable lifts it; 1000 pass
    let (tr, te) = (d.join("long.csv"), d.join("long-test.csv"));
    write_table(&tr, MAX_CPU_SAMPLES + 1, 2, true);
    write_table(&te, 2, 2, false);
    let args = predict_args(ck, &tr, &te, &out);
    let o = tfms3(&[&args[..], &fast[..]].concat());
    assert_eq!(o.status.code(), Some(1));
    let e = stderr(&o);
    assert!(
        e.contains("1001 training rows on the cpu") && e.contains(flag) && e.contains("TABPFN_ALLOW_CPU_LARGE_DATASET=1"),
        "{e}"
    );
    let o = tfms3(&[&args[..], &fast[..], &[flag]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    let o = tfms3_env(&[&args[..], &fast[..]].concat(), &allow);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = tfms3_env(&[&args[..], &fast[..]].concat(), &[("TABPFN_ALLOW_CPU_LARGE_DATASET", "0")]);
    assert_eq!(o.status.code(), Some(1), "=0 does not allow");
    write_table(&tr, MAX_CPU_SAMPLES, 2, true);
    let o = tfms3(&[&args[..], &fast[..]].concat());
    assert!(o.status.success(), "1000 rows are within the limit: {}", stderr(&o));

    // samples: 10001 refused even where the cpu rule is lifted; the flag lifts it
    write_table(&tr, MAX_NUMBER_OF_SAMPLES + 1, 1, true);
    write_table(&te, 1, 1, false);
    let args = predict_args(nope, &tr, &te, &out);
    let e = stderr(&tfms3_env(&args, &allow));
    assert!(e.contains("10001 training rows is more than the 10000") && e.contains(flag), "{e}");
    let e = stderr(&tfms3(&[&args[..], &[flag]].concat()));
    assert!(e.contains("nope.ckpt") && !e.contains("training rows"), "past the limits, to the model: {e}");
    std::fs::remove_dir_all(&d).ok();
}

/// Issue 33: targets of +-3e38 gave NaN predictions and exit 0, and +-1e308 (refused by C and
/// Python) gave all-NaN output and exit 0. Both are errors now (exit 1, no output file).
#[test]
fn cli_refuses_targets_whose_predictions_would_not_be_finite() {
    let d = tmpdir("nonfinite");
    let ck = data_dir().join("tiny_reg.ckpt");
    let ck = ck.to_str().unwrap();
    let (tr, te) = (d.join("train.csv"), d.join("test.csv"));
    std::fs::write(&te, "a\n1\n2\n").unwrap();
    for (big, what) in [("3e38", "TabPFN prediction"), ("1e308", "target y")] {
        let out = d.join(format!("pred-{big}.csv"));
        std::fs::write(&tr, format!("a,y\n1,{big}\n2,-{big}\n3,{big}\n4,-{big}\n")).unwrap();
        let o = tfms3(&predict_args(ck, &tr, &te, &out));
        let e = stderr(&o);
        assert_eq!(o.status.code(), Some(1), "y = +-{big}: {e}");
        assert!(e.contains(what), "y = +-{big}: {e}");
        assert!(!out.exists(), "y = +-{big}: no output");
    }
    std::fs::remove_dir_all(&d).ok();
}
