//! `tfms3` command-line tool: `tfms3 --help` lists the commands and every option with its
//! default.
//!
//! `tabpfn-predict` reads `train.csv` (a header line, then one row per sample: the feature
//! columns, and the target in the column named `y`) and `test.csv` (the same feature columns,
//! same names, same order); empty cells and `nan` are missing values. It writes the header
//! `mean,median,q10,q20,...,q90` and one row per test row.

use std::fs::File;
use std::io::{BufWriter, Read, Write};
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::{ArgAction, CommandFactory, Parser, Subcommand, ValueEnum};
use tabpfn_v2::{weights, MemberKinds, RegressorConfig};
use tfms3::config::Device;
use tfms3::error::ErrorKind;
use tfms3::search::tabpfn::{MAX_CPU_SAMPLES, MAX_ESTIMATORS, MAX_NUMBER_OF_FEATURES, MAX_NUMBER_OF_SAMPLES, MAX_THREADS};
use tfms3::{Error, Result};

/// Largest CSV file `tabpfn-predict` reads. The text and the table of f64 (at most 4 bytes per
/// byte of text, a cell being at least `0,`) are held in memory, so this bounds the memory,
/// while a context at the official limits (10000 rows x 501 columns of full-precision numbers,
/// about 105 MB) fits with room to spare.
const MAX_CSV_BYTES: u64 = 256 << 20;

const PREDICT_ABOUT: &str = "Fit the TabPFN v2 regressor (pure Rust port of tabpfn 2.2.1) on TRAIN.csv and write \
predictions for TEST.csv to PRED.csv";

// Formatted from the constants the code checks, so that the help cannot drift from them.
fn predict_after_help() -> String {
    format!(
        "\
Input: TRAIN.csv and TEST.csv are CSV files (RFC 4180: fields may be quoted) with a header
line. Empty cells, `nan` and `na` are missing values; infinite values are rejected. An error
names the file, the line and the column.

Limits (refused with an error, never truncated or subsampled):
  - a CSV file larger than {csv_mib} MiB ({csv_bytes} bytes), or that is not a regular file
    (a FIFO, a device, a directory);
  - as tabpfn 2.2.1's TabPFNRegressor.fit: more than {feat} feature columns, more than {rows}
    training rows, and on the cpu more than {cpu} training rows (the cost of a fit grows
    quadratically with the rows). --ignore-pretraining-limits lifts all three, as the official
    parameter of that name does; TABPFN_ALLOW_CPU_LARGE_DATASET=1 lifts the cpu one, as there.
    Test rows are bounded by the file size only, as in tabpfn (the cost is linear in them).",
        csv_mib = MAX_CSV_BYTES >> 20,
        csv_bytes = MAX_CSV_BYTES,
        feat = MAX_NUMBER_OF_FEATURES,
        rows = MAX_NUMBER_OF_SAMPLES,
        cpu = MAX_CPU_SAMPLES,
    )
}

#[derive(Parser)]
#[command(name = "tfms3", version, about = "tfms3 — TFM-S3 tools", propagate_version = true, disable_help_flag = true)]
struct Cli {
    #[command(subcommand)]
    command: Command,
    /// Print help (this text, with every command's options and defaults)
    // One help for -h and --help, as before clap: the long one, where the defaults are.
    #[arg(short = 'h', long = "help", action = ArgAction::HelpLong, global = true, display_order = 1000)]
    help: Option<bool>,
}

#[derive(Subcommand)]
enum Command {
    #[command(about = PREDICT_ABOUT, after_long_help = predict_after_help())]
    TabpfnPredict(PredictArgs),
    /// Print the official checkpoint path tabpfn-predict and the search's `surrogate=tabpfn`
    /// would use (same lookup as tabpfn-predict's --model); exit 1 with where to put the file
    /// if none (the search then runs the PFN shipped with tfms3, models/tfms3-pfn-v2.ckpt)
    TabpfnLocate {
        /// Checkpoint to check instead of the lookup [default: $TFMS3_TABPFN_MODEL, else the
        /// official tabpfn cache]
        #[arg(long, value_name = "CKPT")]
        model: Option<PathBuf>,
    },
    /// Print every configuration key (default, type / range, meaning) as a markdown table:
    /// the README's key list is this output
    ConfigKeys,
}

#[derive(Clone, Copy, ValueEnum)]
enum Members {
    /// quantile + SVD and safepower members, as tabpfn 2.2.1
    Official,
    /// only safepower members (what the search runs on the shipped PFN)
    Safepower,
}

#[derive(clap::Args)]
struct PredictArgs {
    /// TabPFN v2 regressor checkpoint (tabpfn-v2-regressor.ckpt from
    /// https://huggingface.co/Prior-Labs/TabPFN-v2-reg); never downloaded. The PFN shipped with
    /// tfms3: --model models/tfms3-pfn-v2.ckpt (with --members safepower --n-estimators 1, as
    /// the search runs it) [default: the file named by $TFMS3_TABPFN_MODEL, else the official
    /// tabpfn cache ($TABPFN_MODEL_CACHE_DIR, $XDG_CACHE_HOME/tabpfn or
    /// ~/.cache/tabpfn)/tabpfn-v2-regressor.ckpt]
    #[arg(long, value_name = "CKPT")]
    model: Option<PathBuf>,
    /// Training data: a header line; the feature columns and the target column `y`
    #[arg(long, value_name = "TRAIN.csv")]
    train: PathBuf,
    /// Test data: a header line; the train feature columns, in the same order
    #[arg(long, value_name = "TEST.csv")]
    test: PathBuf,
    /// Predictions, written with the header mean,median,q10,q20,...,q90
    #[arg(long, value_name = "PRED.csv")]
    out: PathBuf,
    /// Ensemble size (tabpfn's n_estimators)
    #[arg(long, value_name = "N", allow_negative_numbers = true, default_value_t = RegressorConfig::default().n_estimators as u64,
          value_parser = clap::value_parser!(u64).range(1..=MAX_ESTIMATORS as u64))]
    n_estimators: u64,
    /// random_state of the ensemble configuration
    #[arg(long, value_name = "S", allow_negative_numbers = true, default_value_t = RegressorConfig::default().random_state)]
    seed: u64,
    /// Run the ensemble members on T threads (same result)
    #[arg(long, value_name = "T", allow_negative_numbers = true, default_value_t = RegressorConfig::default().n_threads as u64,
          value_parser = clap::value_parser!(u64).range(1..=MAX_THREADS as u64))]
    threads: u64,
    /// cpu (the pure-Rust forward), cuda or cuda:N (libtorch: needs a build with the `tch`
    /// cargo feature and a GPU)
    #[arg(long, value_name = "D", default_value = "cpu", value_parser = parse_device)]
    device: Device,
    /// Disable the row-hash fingerprint feature [default: the feature is on]
    #[arg(long)]
    no_fingerprint: bool,
    /// The members' feature transforms
    #[arg(long, value_name = "M", value_enum, default_value_t = Members::Official)]
    members: Members,
    /// Fit beyond tabpfn 2.2.1's pretraining limits (see Limits below), as the official
    /// parameter of that name [default: off]
    #[arg(long)]
    ignore_pretraining_limits: bool,
}

fn parse_device(v: &str) -> std::result::Result<Device, String> {
    let d = Device::parse("--device", v).map_err(|e| e.message)?;
    // A device this build cannot use is a usage error now, not a failure after the CSVs are read.
    tfms3::search::tabpfn::check_device(d).map_err(|e| e.message)?;
    Ok(d)
}

/// The top-level help, followed by each command's own: one `tfms3 --help` shows every option
/// and its default.
fn full_command() -> clap::Command {
    let mut cmd = Cli::command();
    cmd.build();
    let mut more = String::new();
    for sub in cmd.get_subcommands_mut().filter(|s| s.get_name() != "help") {
        more.push_str(&format!("\n{}\n", "-".repeat(80)));
        more.push_str(&sub.render_long_help().to_string());
    }
    Cli::command().after_long_help(more)
}

/// A numeric CSV table: header names and row-major values.
struct Table {
    names: Vec<String>,
    rows: usize,
    values: Vec<f64>,
}

/// `s` without one pair of enclosing quotes. The csv crate decodes a quoted field only when
/// the quote is its first byte; the hand-written reader before it also accepted ` "1.5" `,
/// so such a field keeps working.
fn unpad_quotes(s: &str) -> &str {
    match s.strip_prefix('"').and_then(|t| t.strip_suffix('"')) {
        Some(t) => t.trim(),
        None => s,
    }
}

fn parse_cell(s: &str, path: &Path, line: u64, col: usize, name: &str) -> Result<f64> {
    let s = unpad_quotes(s);
    if s.is_empty() || s.eq_ignore_ascii_case("nan") || s.eq_ignore_ascii_case("na") {
        return Ok(f64::NAN);
    }
    let at = || format!("{}:{line}: column {} ({name:?})", path.display(), col + 1);
    let v: f64 = s.parse().map_err(|_| Error::invalid(format!("{}: {s:?} is not a number", at())))?;
    if v.is_infinite() {
        return Err(Error::non_finite(format!("{}: infinite value", at())));
    }
    Ok(v)
}

/// Line numbers of records from their byte offsets. The csv crate's own line numbers do not
/// count blank lines, and a record's offset is the end of the record before it, blank lines
/// included: skipping those and counting newlines gives the line an editor shows.
struct LineCounter<'a> {
    text: &'a [u8],
    counted_to: usize,
    line: u64,
}

impl LineCounter<'_> {
    /// The line of the record at `byte`; offsets must come in increasing order.
    fn at(&mut self, byte: u64) -> u64 {
        let mut b = (byte as usize).clamp(self.counted_to, self.text.len());
        while b < self.text.len() && matches!(self.text[b], b'\n' | b'\r') {
            b += 1;
        }
        self.line += self.text[self.counted_to..b].iter().filter(|&&c| c == b'\n').count() as u64;
        self.counted_to = b;
        self.line
    }
}

fn csv_error(path: &Path, text: &[u8], e: csv::Error) -> Error {
    let at = match e.position() {
        Some(p) => format!("{}:{}", path.display(), LineCounter { text, counted_to: 0, line: 1 }.at(p.byte())),
        None => path.display().to_string(),
    };
    match e.kind() {
        csv::ErrorKind::Utf8 { err, .. } => Error::invalid(format!("{at}: column {}: not valid UTF-8", err.field() + 1)),
        _ => Error::invalid(format!("{at}: {e}")),
    }
}

/// The file at `path`, once it is known to be a regular file of at most `MAX_CSV_BYTES`.
fn open_csv(path: &Path, flag: &str) -> Result<File> {
    // Refuse a FIFO or a device before opening it: opening a FIFO blocks, a device never ends.
    tfms3::internals::check_regular_file(path, &format!("{flag} file")).map_err(|e| match e.kind {
        ErrorKind::NotFound => Error::not_found(format!("cannot read {}: no such file", path.display())),
        _ => e,
    })?;
    // O_NONBLOCK: should the path become a FIFO after the check, open returns instead of
    // blocking (the fstat below then refuses it); for a regular file it changes nothing.
    let f = std::fs::OpenOptions::new()
        .read(true)
        .custom_flags(libc::O_NONBLOCK)
        .open(path)
        .map_err(|e| Error::io(format!("cannot read {}: {e}", path.display())))?;
    let m = f.metadata().map_err(|e| Error::io(format!("cannot read {}: {e}", path.display())))?;
    if !m.is_file() {
        return Err(Error::invalid(format!("{flag} file {} is not a regular file", path.display())));
    }
    if m.len() > MAX_CSV_BYTES {
        return Err(too_big(path, m.len()));
    }
    Ok(f)
}

fn too_big(path: &Path, len: u64) -> Error {
    Error::invalid(format!(
        "{}: {len} bytes is more than the {} MiB ({MAX_CSV_BYTES} bytes) a tabpfn-predict CSV may have",
        path.display(),
        MAX_CSV_BYTES >> 20
    ))
}

fn read_csv(path: &Path, flag: &str) -> Result<Table> {
    let mut text = Vec::new();
    // The size was checked, but a file can grow while it is read: never read past the cap.
    open_csv(path, flag)?
        .take(MAX_CSV_BYTES + 1)
        .read_to_end(&mut text)
        .map_err(|e| Error::io(format!("cannot read {}: {e}", path.display())))?;
    if text.len() as u64 > MAX_CSV_BYTES {
        return Err(too_big(path, text.len() as u64));
    }
    let mut rdr = csv::ReaderBuilder::new().has_headers(true).flexible(true).trim(csv::Trim::All).from_reader(&text[..]);
    let names: Vec<String> =
        rdr.headers().map_err(|e| csv_error(path, &text, e))?.iter().map(|n| unpad_quotes(n).to_string()).collect();
    if names.is_empty() || names.iter().all(String::is_empty) {
        return Err(Error::invalid(format!("{}: empty file (a header line is needed)", path.display())));
    }
    let mut lines = LineCounter { text: &text, counted_to: 0, line: 1 };
    let mut values = Vec::new();
    let mut rows = 0;
    let mut rec = csv::StringRecord::new();
    while rdr.read_record(&mut rec).map_err(|e| csv_error(path, &text, e))? {
        let line = lines.at(rec.position().map_or(0, |p| p.byte()));
        if rec.len() != names.len() {
            return Err(Error::dim(format!(
                "{}:{line}: {} cells, the header has {} columns",
                path.display(),
                rec.len(),
                names.len()
            )));
        }
        for (col, (cell, name)) in rec.iter().zip(&names).enumerate() {
            values.push(parse_cell(cell, path, line, col, name)?);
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

fn write_predictions(path: &Path, o: &tabpfn_v2::RegressorOutput, rows: usize) -> Result<()> {
    let err = |e: &dyn std::fmt::Display| Error::io(format!("cannot write {}: {e}", path.display()));
    // Never a FIFO (no reader: blocks forever) or a device: a regular file or a new one.
    tfms3::internals::check_writable(path, "--out file")?;
    let f = std::fs::OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(true)
        .custom_flags(libc::O_NONBLOCK)
        .open(path)
        .map_err(|e| err(&e))?;
    if !f.metadata().map_err(|e| err(&e))?.is_file() {
        return Err(Error::invalid(format!("--out file {} is not a regular file", path.display())));
    }
    let mut w = csv::Writer::from_writer(BufWriter::new(f));
    let mut header = vec!["mean".to_string(), "median".to_string()];
    header.extend((1..=9).map(|k| format!("q{}", k * 10)));
    w.write_record(&header).map_err(|e| err(&e))?;
    for r in 0..rows {
        let row = [o.mean[r], o.median[r]].into_iter().chain(o.quantiles[r]).map(fmt_num);
        w.write_record(row).map_err(|e| err(&e))?;
    }
    w.into_inner().map_err(|e| err(e.error()))?.flush().map_err(|e| err(&e))
}

fn run_predict(a: &PredictArgs) -> Result<()> {
    let train = read_csv(&a.train, "--train")?;
    let yi = train
        .names
        .iter()
        .position(|n| n == "y")
        .ok_or_else(|| Error::invalid(format!("{}: no target column named `y` in the header", a.train.display())))?;
    let feat_names: Vec<&String> = train.names.iter().enumerate().filter(|(j, _)| *j != yi).map(|(_, n)| n).collect();
    if feat_names.is_empty() {
        return Err(Error::invalid(format!("{}: no feature columns besides `y`", a.train.display())));
    }
    if train.rows == 0 {
        return Err(Error::invalid(format!("{}: no data rows", a.train.display())));
    }
    let f = feat_names.len();
    // Before the test file and the model are read: a refused context costs nothing more.
    tfms3::ffi::tabpfn::check_pretraining_limits(
        train.rows,
        f,
        a.device == Device::Cpu,
        a.ignore_pretraining_limits,
        "pass --ignore-pretraining-limits",
    )
    .map_err(|e| Error::new(e.kind, format!("{}: {}", a.train.display(), e.message)))?;
    let test = read_csv(&a.test, "--test")?;
    let test_names: Vec<&String> = test.names.iter().collect();
    if test_names != feat_names {
        return Err(Error::dim(format!(
            "{} has columns {:?}, expected the train feature columns {:?}",
            a.test.display(),
            test.names,
            feat_names
        )));
    }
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
                // The rule of the C ABI and Python: a target finite as a 32-bit float.
                tfms3::error::check_finite_scalar(v, &format!("{}: data row {}: target y", a.train.display(), r + 1))?;
                y.push(v);
            } else {
                x.push(v);
            }
        }
    }
    // (resolve_model_path refuses a FIFO, a device or a directory itself.)
    let path = weights::resolve_model_path(a.model.as_deref())?;
    let cfg = RegressorConfig {
        n_estimators: a.n_estimators as usize,
        random_state: a.seed,
        n_threads: a.threads as usize,
        fingerprint: !a.no_fingerprint,
        members: match a.members {
            Members::Official => MemberKinds::Official,
            Members::Safepower => MemberKinds::SafePower,
        },
        ..RegressorConfig::default()
    };
    let mut reg = tfms3::search::tabpfn::regressor_on(&path, a.device, cfg)?;
    reg.fit(&x, &y, f)?;
    let o = reg.predict(&test.values)?;
    tfms3::search::tabpfn::check_output(&o)?;
    write_predictions(&a.out, &o, test.rows)
}

fn main() -> ExitCode {
    let mut cmd = full_command();
    if std::env::args_os().len() <= 1 {
        // No command: the help, and the usage-error status (scripts must not take it for a run).
        print!("{}", cmd.render_long_help());
        return ExitCode::from(2);
    }
    let cli = match cmd.try_get_matches_from_mut(std::env::args_os()) {
        Ok(m) => match <Cli as clap::FromArgMatches>::from_arg_matches(&m) {
            Ok(c) => c,
            Err(e) => e.with_cmd(&cmd).exit(),
        },
        // --help and --version exit 0 on stdout; usage errors exit 2 on stderr.
        Err(e) => e.exit(),
    };
    let run = match &cli.command {
        Command::TabpfnPredict(a) => run_predict(a),
        Command::TabpfnLocate { model } => {
            weights::resolve_model_path(model.as_deref()).map(|p| println!("{}", p.display())).map_err(Error::from)
        }
        Command::ConfigKeys => {
            print!("{}", tfms3::config::Config::markdown_table());
            Ok(())
        }
    };
    match run {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("tfms3: error: {}", e.message);
            ExitCode::from(1)
        }
    }
}
