//! `tfms3` command-line tool.
//!
//! ```text
//! tfms3 tabpfn-predict [--model CKPT] --train train.csv --test test.csv
//!                      [--n-estimators N] [--seed S] [--threads T] [--no-fingerprint] --out pred.csv
//! tfms3 --help
//! ```
//!
//! `train.csv`: a header line, then one row per sample: the feature columns, and the
//! target in the column named `y`. `test.csv`: the same feature columns (same names, same
//! order). Empty cells and `nan` are missing values. The output CSV has the header
//! `mean,median,q10,q20,...,q90` and one row per test row.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use tabpfn_v2::{weights, RegressorConfig};
use tfms3::{Error, Result};

const HELP: &str = "\
tfms3 — TFM-S3 tools

USAGE:
    tfms3 tabpfn-predict [--model CKPT] --train TRAIN.csv --test TEST.csv --out PRED.csv
                         [--n-estimators N] [--seed S] [--threads T] [--device D] [--no-fingerprint]
                         [--members official|safepower]
    tfms3 tabpfn-locate [--model CKPT]
    tfms3 config-keys
    tfms3 --help

tabpfn-predict
    Fit the TabPFN v2 regressor (pure Rust port of tabpfn 2.2.1) on TRAIN.csv and write
    predictions for TEST.csv to PRED.csv.

    --model CKPT        TabPFN v2 regressor checkpoint (tabpfn-v2-regressor.ckpt from
                        https://huggingface.co/Prior-Labs/TabPFN-v2-reg). Default: the
                        file named by $TFMS3_TABPFN_MODEL, else the official tabpfn cache
                        ($TABPFN_MODEL_CACHE_DIR, $XDG_CACHE_HOME/tabpfn or
                        ~/.cache/tabpfn)/tabpfn-v2-regressor.ckpt. Never downloaded.
                        The PFN shipped with tfms3: --model models/tfms3-pfn-v1.ckpt
                        (with --members safepower --n-estimators 1, as the search runs it).
    --train TRAIN.csv   header line; feature columns and the target column `y`
    --test TEST.csv     header line; the same feature columns in the same order
    --out PRED.csv      written with header mean,median,q10,q20,...,q90
    --n-estimators N    ensemble size (default 8)
    --seed S            random_state of the ensemble configuration (default 0)
    --threads T         run the ensemble members on T threads (default 1; same result)
    --device D          cpu (default: the pure-Rust forward), cuda or cuda:N (libtorch;
                        needs a build with the `tch` cargo feature and a GPU)
    --no-fingerprint    disable the row-hash fingerprint feature
    --members M         the members' feature transforms: official (default: quantile + SVD
                        and safepower, as tabpfn 2.2.1) or safepower (only safepower members)

    Empty cells and `nan` are missing values; infinite values are rejected.

config-keys
    Print every configuration key (default, type / range, meaning) as a markdown table:
    the README's key list is this output.

tabpfn-locate
    Print the official checkpoint path tabpfn-predict and the search's `surrogate=tabpfn`
    would use (same lookup as --model above); exit 1 with where to put the file if none
    (the search then runs the PFN shipped with tfms3, models/tfms3-pfn-v1.ckpt).
";

/// Parsed `tabpfn-predict` arguments.
struct PredictArgs {
    model: Option<PathBuf>,
    train: PathBuf,
    test: PathBuf,
    out: PathBuf,
    cfg: RegressorConfig,
    device: tfms3::config::Device,
}

fn usage(msg: impl Into<String>) -> Error {
    Error::invalid(format!("{}\n(run `tfms3 --help` for usage)", msg.into()))
}

fn parse_predict(args: &[String]) -> Result<PredictArgs> {
    let mut model = None;
    let (mut train, mut test, mut out) = (None, None, None);
    let mut cfg = RegressorConfig::default();
    let mut device = tfms3::config::Device::Cpu;
    let mut i = 0;
    let value = |i: usize, flag: &str| -> Result<String> {
        args.get(i + 1).cloned().ok_or_else(|| usage(format!("{flag} needs a value")))
    };
    while i < args.len() {
        let a = args[i].as_str();
        match a {
            "--model" => {
                model = Some(PathBuf::from(value(i, a)?));
                i += 1;
            }
            "--train" => {
                train = Some(PathBuf::from(value(i, a)?));
                i += 1;
            }
            "--test" => {
                test = Some(PathBuf::from(value(i, a)?));
                i += 1;
            }
            "--out" => {
                out = Some(PathBuf::from(value(i, a)?));
                i += 1;
            }
            "--n-estimators" => {
                let v = value(i, a)?;
                cfg.n_estimators = v
                    .parse()
                    .ok()
                    .filter(|&n: &usize| n >= 1)
                    .ok_or_else(|| usage(format!("--n-estimators must be a positive integer, got {v:?}")))?;
                i += 1;
            }
            "--seed" => {
                let v = value(i, a)?;
                cfg.random_state = v.parse().map_err(|_| usage(format!("--seed must be a non-negative integer, got {v:?}")))?;
                i += 1;
            }
            "--device" => {
                device = tfms3::config::Device::parse("--device", &value(i, a)?).map_err(|e| usage(e.message))?;
                tfms3::search::tabpfn::check_device(device)?;
                i += 1;
            }
            "--threads" => {
                let v = value(i, a)?;
                cfg.n_threads = v
                    .parse()
                    .ok()
                    .filter(|&n: &usize| (1..=256).contains(&n))
                    .ok_or_else(|| usage(format!("--threads must be an integer in 1..=256, got {v:?}")))?;
                i += 1;
            }
            "--no-fingerprint" => cfg.fingerprint = false,
            "--members" => {
                let v = value(i, "--members")?;
                cfg.members = match v.as_str() {
                    "official" => tabpfn_v2::MemberKinds::Official,
                    "safepower" => tabpfn_v2::MemberKinds::SafePower,
                    _ => return Err(usage(format!("--members: '{v}' is not official or safepower"))),
                };
                i += 1;
            }
            other => return Err(usage(format!("unknown argument {other:?}"))),
        }
        i += 1;
    }
    Ok(PredictArgs {
        model,
        train: train.ok_or_else(|| usage("--train is required"))?,
        test: test.ok_or_else(|| usage("--test is required"))?,
        out: out.ok_or_else(|| usage("--out is required"))?,
        cfg,
        device,
    })
}

/// A numeric CSV table: header names and row-major values.
struct Table {
    names: Vec<String>,
    rows: usize,
    values: Vec<f64>,
}

fn parse_cell(s: &str, path: &Path, line: usize, col: &str) -> Result<f64> {
    let t = s.trim().trim_matches('"');
    if t.is_empty() || t.eq_ignore_ascii_case("nan") || t.eq_ignore_ascii_case("na") {
        return Ok(f64::NAN);
    }
    let v: f64 =
        t.parse().map_err(|_| Error::invalid(format!("{}:{line}: column {col:?}: {t:?} is not a number", path.display())))?;
    if v.is_infinite() {
        return Err(Error::non_finite(format!("{}:{line}: column {col:?}: infinite value", path.display())));
    }
    Ok(v)
}

fn read_csv(path: &Path) -> Result<Table> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(format!("cannot read {}: {e}", path.display())))?;
    let mut lines = text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty());
    let (_, header) =
        lines.next().ok_or_else(|| Error::invalid(format!("{}: empty file (a header line is needed)", path.display())))?;
    let names: Vec<String> = header.split(',').map(|s| s.trim().trim_matches('"').to_string()).collect();
    let mut values = Vec::new();
    let mut rows = 0;
    for (k, line) in lines {
        let cells: Vec<&str> = line.split(',').collect();
        if cells.len() != names.len() {
            return Err(Error::dim(format!(
                "{}:{}: {} cells, the header has {} columns",
                path.display(),
                k + 1,
                cells.len(),
                names.len()
            )));
        }
        for (c, name) in cells.iter().zip(&names) {
            values.push(parse_cell(c, path, k + 1, name)?);
        }
        rows += 1;
    }
    Ok(Table { names, rows, values })
}

fn fmt_num(v: f64) -> String {
    if v.is_nan() {
        "nan".into()
    } else {
        format!("{v}")
    }
}

fn run_predict(a: &PredictArgs) -> Result<()> {
    let train = read_csv(&a.train)?;
    let test = read_csv(&a.test)?;
    let yi = train
        .names
        .iter()
        .position(|n| n == "y")
        .ok_or_else(|| Error::invalid(format!("{}: no target column named `y` in the header", a.train.display())))?;
    let feat_names: Vec<&String> = train.names.iter().enumerate().filter(|(j, _)| *j != yi).map(|(_, n)| n).collect();
    if feat_names.is_empty() {
        return Err(Error::invalid(format!("{}: no feature columns besides `y`", a.train.display())));
    }
    let test_names: Vec<&String> = test.names.iter().collect();
    if test_names != feat_names {
        return Err(Error::dim(format!(
            "{} has columns {:?}, expected the train feature columns {:?}",
            a.test.display(),
            test.names,
            feat_names
        )));
    }
    if train.rows == 0 {
        return Err(Error::invalid(format!("{}: no data rows", a.train.display())));
    }
    let f = feat_names.len();
    let cols = train.names.len();
    let mut x = Vec::with_capacity(train.rows * f);
    let mut y = Vec::with_capacity(train.rows);
    for r in 0..train.rows {
        for j in 0..cols {
            let v = train.values[r * cols + j];
            if j == yi {
                if v.is_nan() {
                    return Err(Error::non_finite(format!("{}: data row {}: missing target y", a.train.display(), r + 1)));
                }
                y.push(v);
            } else {
                x.push(v);
            }
        }
    }
    let path = weights::resolve_model_path(a.model.as_deref())?;
    let mut reg = tfms3::search::tabpfn::regressor_on(&path, a.device, a.cfg.clone())?;
    reg.fit(&x, &y, f)?;
    let o = reg.predict(&test.values)?;
    let mut s = String::from("mean,median,q10,q20,q30,q40,q50,q60,q70,q80,q90\n");
    for r in 0..test.rows {
        s.push_str(&fmt_num(o.mean[r]));
        s.push(',');
        s.push_str(&fmt_num(o.median[r]));
        for q in o.quantiles[r] {
            s.push(',');
            s.push_str(&fmt_num(q));
        }
        s.push('\n');
    }
    std::fs::write(&a.out, s).map_err(|e| Error::io(format!("cannot write {}: {e}", a.out.display())))
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    match args.first().map(String::as_str) {
        None | Some("--help") | Some("-h") | Some("help") => {
            print!("{HELP}");
            if args.is_empty() {
                return ExitCode::from(2);
            }
            ExitCode::SUCCESS
        }
        Some("tabpfn-predict") => {
            if args[1..].iter().any(|a| a == "--help" || a == "-h") {
                print!("{HELP}");
                return ExitCode::SUCCESS;
            }
            let parsed = match parse_predict(&args[1..]) {
                Ok(p) => p,
                Err(e) => {
                    eprintln!("tfms3: error: {}", e.message);
                    return ExitCode::from(2);
                }
            };
            match run_predict(&parsed) {
                Ok(()) => ExitCode::SUCCESS,
                Err(e) => {
                    eprintln!("tfms3: error: {}", e.message);
                    ExitCode::from(1)
                }
            }
        }
        Some("tabpfn-locate") => {
            let explicit = match args.get(1).map(String::as_str) {
                Some("--model") => args.get(2).map(std::path::PathBuf::from),
                _ => None,
            };
            match weights::resolve_model_path(explicit.as_deref()) {
                Ok(p) => {
                    println!("{}", p.display());
                    ExitCode::SUCCESS
                }
                Err(e) => {
                    eprintln!("tfms3: error: {}", e.message());
                    ExitCode::from(1)
                }
            }
        }
        Some("config-keys") => {
            print!("{}", tfms3::config::Config::markdown_table());
            ExitCode::SUCCESS
        }
        Some(other) => {
            eprintln!("tfms3: error: unknown command {other:?} (run `tfms3 --help`)");
            ExitCode::from(2)
        }
    }
}
