//! The trainer (feature tch): a run interrupted at any checkpoint and resumed ends exactly
//! where an uninterrupted run ends, its checkpoints are official-format files that the
//! pure-Rust forward reads, and a resume with another configuration is refused.
#![cfg(feature = "tch")]

use tfms3_pfn::train::{RunConfig, Trainer};

fn tiny() -> RunConfig {
    let mut c = RunConfig { steps: 12, warmup_steps: 3, emsize: 16, nlayers: 2, nhead: 2, num_buckets: 16, ckpt_every: 4, eval_every: 6, eval_batches: 1, ..Default::default() };
    c.batch.batch_size = 3;
    c.batch.n_test = 8;
    c.batch.ramp_steps = 6;
    c.prior.dims = (1, 6);
    c.prior.context = (8, 12);
    c
}

fn dir(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("tfms3_pfn_{name}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

#[test]
fn resume_is_exact_and_checkpoints_are_official_format() {
    tch::set_num_threads(1);
    let (a, b) = (dir("straight"), dir("resumed"));
    let mut t = Trainer::open(tiny(), &a, tch::Device::Cpu).unwrap();
    t.run(100, || false).unwrap();
    // Interrupted after 6 steps (between checkpoints 4 and 8): the resume restarts at 4.
    let mut u = Trainer::open(tiny(), &b, tch::Device::Cpu).unwrap();
    let mut n = 0;
    u.run(100, || {
        n += 1;
        n >= 6
    })
    .unwrap();
    drop(u);
    let mut u = Trainer::open(tiny(), &b, tch::Device::Cpu).unwrap();
    assert_eq!(u.step, 4, "resumes from its last checkpoint");
    u.run(100, || false).unwrap();
    let (ma, mb) = (std::fs::read(a.join("model.ckpt")).unwrap(), std::fs::read(b.join("model.ckpt")).unwrap());
    assert_eq!(ma, mb, "the resumed run ends with the same weights, bit for bit");
    let la = std::fs::read_to_string(a.join("log.csv")).unwrap();
    let lb = std::fs::read_to_string(b.join("log.csv")).unwrap();
    let cut = |s: &str| s.lines().map(|l| l.rsplit_once(',').unwrap().0.to_string()).collect::<Vec<_>>();
    assert_eq!(cut(&la), cut(&lb), "the same log rows (apart from wall time), none twice");
    assert_eq!(la.lines().count(), 13);

    // The pure-Rust model reads the file and computes what libtorch computes.
    let rust = tabpfn_v2::TabPfnModel::from_bytes(&ma).unwrap();
    let torch = tabpfn_v2::torch::TchModel::from_bytes(&ma, tch::Device::Cpu).unwrap();
    let b0 = tfms3_pfn::batch::sample_batch(&tiny().batch, &tiny().prior, &tiny().linear, 0, 0);
    let (n, m, f) = (b0.n_train, b0.n_test, b0.n_features);
    let x = &b0.x_train[..n * f];
    let y = &b0.y_train[..n];
    let q = &b0.x_test[..m * f];
    let lr = rust.forward(x, y, q, f).unwrap();
    let lt = torch.forward(x, y, q, f).unwrap();
    let diff = lr.iter().zip(&lt).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
    assert!(diff < 1e-3, "pure Rust and libtorch agree on the trained model: max |diff| {diff}");

    // Another configuration for an existing run is refused.
    let mut other = tiny();
    other.lr_max = 5e-3;
    let e = Trainer::open(other, &b, tch::Device::Cpu).err().expect("refused");
    assert!(e.contains("another configuration"), "{e}");
    std::fs::remove_dir_all(&a).ok();
    std::fs::remove_dir_all(&b).ok();
}

#[test]
fn the_shipped_v1_run_still_resumes() {
    // models/tfms3-pfn-v1-train continues the v1 run (MODEL_CARD.md); the trainer compares
    // run.txt as text, so a new setting must leave v1's text as it was.
    let mut c = RunConfig { seed: 0, steps: 5000, warmup_steps: 300, emsize: 48, nlayers: 4, nhead: 4, ..Default::default() };
    c.batch.ramp_steps = 1500;
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../models/tfms3-pfn-v1-train/run.txt");
    assert_eq!(std::fs::read_to_string(path).unwrap(), c.to_text());
    c.linear.warm_steps = 10;
    assert!(c.to_text().ends_with("linear = LinearPhase { warm_steps: 10, p_batch: 0.0 }\n"));
}
