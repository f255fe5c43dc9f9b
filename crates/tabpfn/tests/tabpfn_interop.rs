//! Interoperability (feature `tch`, run by `make test-tch`, which has the torch venv): checkpoints
//! written by `tabpfn_v2::writer` are loaded by the official tabpfn 2.2.1 (`TabPFNRegressor(model_path=...)`,
//! tests/golden/interop/check.py), whose predictions agree with our `TabPfnRegressor` on the same file
//! within the official-vs-ours tolerances of tabpfn_regressor.rs
//! (`end_to_end_defaults_against_official_libm`: defaults spearman >= 0.999 and at most 2 % of the
//! rows off by more than 1e-3 of the scale; fingerprint off: mean rel err < 1e-3). Two checkpoints:
//! tiny_reg.ckpt's weights re-written, and a different architecture (emsize 64, 4 heads, 4 layers,
//! 64 buckets) with deterministic random weights made here.
//!
//! The interpreter: `TFMS3_TORCH_PY`, default `~/.cache/tfms3/torch-venv/bin/python`; missing, the
//! test fails with how to install it.
#![cfg(feature = "tch")]

#[path = "common/golden.rs"]
mod golden;

use golden::{rel_err, spearman};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use tabpfn_v2::internals::randn;
use tabpfn_v2::writer::{state_dict_shapes, NamedTensor};
use tabpfn_v2::{read_checkpoint, write_checkpoint, CheckpointConfig, RegressorConfig, TabPfnConfig, TabPfnModel, TabPfnRegressor};

fn python() -> PathBuf {
    let p = match std::env::var_os("TFMS3_TORCH_PY") {
        Some(p) => PathBuf::from(p),
        None => PathBuf::from(std::env::var_os("HOME").expect("HOME")).join(".cache/tfms3/torch-venv/bin/python"),
    };
    assert!(
        p.exists(),
        "interop test: the torch venv's python '{}' is missing; install it with \
         `bash scripts/setup_libtorch.sh \"\" tabpfn` (or point TFMS3_TORCH_PY at a python with tabpfn==2.2.1)",
        p.display()
    );
    p
}

/// Random weights for architecture `c`, scaled like generate.py's (randn / sqrt(fan_in)), from
/// the crate's `torch.randn` port; borders strictly increasing on [-3, 3] (denser in the middle).
fn random_tensors(c: &TabPfnConfig, seed: u64) -> Vec<NamedTensor> {
    let mut out = Vec::new();
    for (k, (name, shape)) in state_dict_shapes(c).into_iter().enumerate() {
        let n: usize = shape.iter().product();
        let data = if name == "criterion.borders" {
            let nb = (n - 1) as f64;
            (0..n).map(|i| (3.0 * (1.5 * (2.0 * i as f64 / nb - 1.0)).sinh() / 1.5f64.sinh()) as f32).collect()
        } else if name == "criterion.losses_per_bucket" {
            vec![0.0; n]
        } else {
            let fan_in = if name.contains("_w_out") {
                shape[0] * shape[1]
            } else if shape.len() >= 2 {
                *shape.last().unwrap()
            } else {
                shape[0].max(1)
            };
            let s = 1.0 / (fan_in as f32).sqrt();
            randn(seed * 1000 + k as u64, n).into_iter().map(|v| v * s).collect()
        };
        out.push((name, shape, data));
    }
    out
}

struct Data {
    x_train: Vec<f64>,
    y_train: Vec<f64>,
    x_test: Vec<f64>,
    features: usize,
}

fn dataset() -> Data {
    let (ntr, nte, f) = (40usize, 30usize, 4usize);
    let x: Vec<f64> = randn(7, (ntr + nte) * f).into_iter().map(|v| v as f64 * 1.5 + 0.25).collect();
    let noise = randn(8, ntr);
    let y = (0..ntr).map(|i| x[i * f] - 0.5 * x[i * f + 2] + 0.3 * x[i * f + 1].powi(2) + 0.1 * noise[i] as f64).collect();
    Data { x_train: x[..ntr * f].to_vec(), y_train: y, x_test: x[ntr * f..].to_vec(), features: f }
}

fn write_data(path: &Path, d: &Data) {
    let rec = |k: &str, rows: usize, cols: usize, v: &[f64]| {
        format!("{k} {rows} {cols}\n{}\n", v.iter().map(|x| format!("{x:?}")).collect::<Vec<_>>().join(" "))
    };
    let f = d.features;
    let text = rec("x_train", d.x_train.len() / f, f, &d.x_train)
        + &rec("y_train", 1, d.y_train.len(), &d.y_train)
        + &rec("x_test", d.x_test.len() / f, f, &d.x_test);
    std::fs::write(path, text).unwrap();
}

fn check(tag: &str, config: &CheckpointConfig, tensors: &[NamedTensor]) {
    let dir = std::env::temp_dir().join(format!("tabpfn_interop_{}_{tag}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let ckpt = dir.join(format!("{tag}.ckpt"));
    write_checkpoint(&ckpt, config, tensors).unwrap();
    let data = dataset();
    write_data(&dir.join("data.txt"), &data);
    let (n_estimators, random_state) = (4usize, 0u64);
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden/interop/check.py");
    let out = std::process::Command::new(python())
        .arg(&script)
        .args(["--ckpt", ckpt.to_str().unwrap(), "--data", dir.join("data.txt").to_str().unwrap()])
        .args(["--out", dir.join("official.txt").to_str().unwrap()])
        .args(["--n-estimators", &n_estimators.to_string(), "--random-state", &random_state.to_string()])
        .env("TABPFN_DISABLE_TELEMETRY", "1")
        .output()
        .expect("run check.py");
    assert!(
        out.status.success(),
        "{tag}: check.py failed ({}):\n{}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let off = golden::load_from(&dir, "official.txt");
    let model = Arc::new(TabPfnModel::load(&ckpt).unwrap());
    let run = |fingerprint: bool| {
        let cfg = RegressorConfig { n_estimators, random_state, fingerprint, ..RegressorConfig::default() };
        let mut reg = TabPfnRegressor::new(model.clone(), cfg);
        reg.fit(&data.x_train, &data.y_train, data.features).unwrap();
        reg.predict(&data.x_test).unwrap()
    };
    let ours = run(true);
    let (om, omed) = (&off["default_mean"].v, &off["default_median"].v);
    let rho = spearman(&ours.mean, om);
    let (em, ed) = (rel_err(&ours.mean, om), rel_err(&ours.median, omed));
    let scale = om.iter().map(|v| v.abs()).fold(0.0, f64::max);
    let off_rows = ours.mean.iter().zip(om).filter(|(a, b)| (*a - *b).abs() > 1e-3 * scale).count();
    let e_nofp = rel_err(&run(false).mean, &off["nofp_mean"].v);
    let spread = om.iter().cloned().fold(f64::MIN, f64::max) - om.iter().cloned().fold(f64::MAX, f64::min);
    eprintln!(
        "{tag}: official tabpfn 2.2.1 on our checkpoint vs ours: defaults mean rel err {em:.2e}, median rel err {ed:.2e}, \
         spearman {rho:.6}, rows off by > 1e-3: {off_rows}/{}; no fingerprint mean rel err {e_nofp:.2e} (official mean spread {spread:.3})",
        om.len()
    );
    assert!(spread > 1e-3 * scale.max(1e-12), "{tag}: the official predictions do not vary across rows");
    assert!(rho >= 0.999, "{tag}: spearman {rho}");
    assert!(off_rows * 50 <= om.len(), "{tag}: {off_rows} rows off by more than 1e-3");
    assert!(e_nofp < 1e-3, "{tag}: no-fingerprint mean rel err {e_nofp}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn official_package_loads_rewritten_tiny_reg() {
    let src = std::fs::read(Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden/regressor/tiny_reg.ckpt")).unwrap();
    let (config, tensors) = read_checkpoint(&src).unwrap();
    check("tiny_reg", &config, &tensors);
}

#[test]
fn official_package_loads_a_different_architecture() {
    let c = TabPfnConfig { emsize: 64, nhead: 4, nlayers: 4, nhid_factor: 2, features_per_group: 2, num_buckets: 64, seed: 0 };
    let tensors = random_tensors(&c, 3);
    let config = CheckpointConfig::for_model(&c);
    // our loader reads it back as this architecture
    let m = TabPfnModel::from_bytes(&tabpfn_v2::writer::to_bytes(&config, &tensors).unwrap()).unwrap();
    assert_eq!(m.config, c);
    check("emsize64_l4", &config, &tensors);
}

/// The PFN that ships with tfms3 (models/tfms3-pfn-v2.ckpt, trained by crates/pfn): the
/// official package loads the committed file as it is and predicts what this crate predicts.
#[test]
fn official_package_loads_the_shipped_pfn() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/tfms3-pfn-v2.ckpt");
    let src = std::fs::read(&path).unwrap();
    let (config, tensors) = read_checkpoint(&src).unwrap();
    // check() writes the same content again: make sure that is the committed file, byte for byte
    // (apart from the archive name, which torch.save takes from the file name).
    let again = tabpfn_v2::writer::to_bytes(&config, &tensors).unwrap();
    assert_eq!(TabPfnModel::from_bytes(&again).unwrap().config, TabPfnModel::from_bytes(&src).unwrap().config);
    assert_eq!(read_checkpoint(&again).unwrap().1, tensors);
    check("tfms3-pfn-v2", &config, &tensors);
}
