//! `pfn-train`: train the shipped PFN from a seed, resumable.
//!
//! ```text
//! pfn-train --out runs/pfn [--seed 0] [--steps 12000] [--threads 2] [--device cpu] ...
//! ```
//!
//! Running the same command again continues the run in `--out` from its last checkpoint
//! (every `--ckpt-every` steps); a different configuration for an existing directory is
//! refused. The result is `<out>/model.ckpt` (official TabPFN v2 format), with `log.csv`
//! (per step) and `eval.csv` (held-out loss and Spearman); `scripts/train_pfn.sh` wraps this
//! and draws the loss curve.

use clap::Parser;
use std::path::PathBuf;
use tfms3_pfn::train::{RunConfig, Trainer};

#[derive(Parser, Debug)]
#[command(name = "pfn-train", version, about = "Train the tfms3 PFN (TabPFN v2 architecture) on the search-round prior")]
struct Args {
    /// Run directory (created; an existing run there is resumed).
    #[arg(long)]
    out: PathBuf,
    /// Seed of the weights, the bucket borders and every batch.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Optimizer steps (one batch each).
    #[arg(long, default_value_t = RunConfig::default().steps)]
    steps: u64,
    #[arg(long, default_value_t = RunConfig::default().warmup_steps)]
    warmup: u64,
    #[arg(long, default_value_t = RunConfig::default().lr_max)]
    lr: f64,
    #[arg(long, default_value_t = RunConfig::default().lr_min)]
    lr_min: f64,
    /// Datasets per batch.
    #[arg(long, default_value_t = RunConfig::default().batch.batch_size)]
    batch: usize,
    /// Test rows per dataset.
    #[arg(long, default_value_t = RunConfig::default().batch.n_test)]
    n_test: usize,
    /// Steps over which the curriculum widens the prior.
    #[arg(long, default_value_t = RunConfig::default().batch.ramp_steps)]
    ramp: u64,
    /// Steps of nearly noise-free linear tasks before the curriculum (0: none, as v1).
    #[arg(long, default_value_t = 0)]
    linear_warm: u64,
    /// After them, the share of batches still drawn from the linear prior.
    #[arg(long, default_value_t = 0.0)]
    linear_share: f64,
    #[arg(long, default_value_t = RunConfig::default().emsize)]
    emsize: usize,
    #[arg(long, default_value_t = RunConfig::default().nlayers)]
    nlayers: usize,
    #[arg(long, default_value_t = RunConfig::default().nhead)]
    nhead: usize,
    #[arg(long, default_value_t = RunConfig::default().num_buckets)]
    buckets: usize,
    /// Largest input dimension of the prior (the curriculum starts at 4).
    #[arg(long, default_value_t = RunConfig::default().prior.dims.1)]
    max_dim: usize,
    #[arg(long, default_value_t = RunConfig::default().ckpt_every)]
    ckpt_every: u64,
    #[arg(long, default_value_t = RunConfig::default().eval_every)]
    eval_every: u64,
    /// Stop after this many steps in this invocation (the run stays resumable).
    #[arg(long)]
    max_steps_now: Option<u64>,
    /// libtorch intra-op threads (does not change the run's definition).
    #[arg(long, default_value_t = 2)]
    threads: i32,
    /// cpu, cuda or cuda:N (needs a CUDA libtorch).
    #[arg(long, default_value = "cpu")]
    device: String,
    /// Progress line every this many steps.
    #[arg(long, default_value_t = 20)]
    print_every: u64,
}

fn main() {
    let a = Args::parse();
    let mut cfg = RunConfig { seed: a.seed, steps: a.steps, warmup_steps: a.warmup, lr_max: a.lr, lr_min: a.lr_min, ..Default::default() };
    cfg.batch.batch_size = a.batch;
    cfg.batch.n_test = a.n_test;
    cfg.batch.ramp_steps = a.ramp;
    cfg.linear.warm_steps = a.linear_warm;
    cfg.linear.p_batch = a.linear_share;
    if !(0.0..=1.0).contains(&a.linear_share) {
        eprintln!("pfn-train: --linear-share must be in [0, 1]");
        std::process::exit(2);
    }
    cfg.emsize = a.emsize;
    cfg.nlayers = a.nlayers;
    cfg.nhead = a.nhead;
    cfg.num_buckets = a.buckets;
    cfg.prior.dims.1 = a.max_dim;
    cfg.ckpt_every = a.ckpt_every;
    cfg.eval_every = a.eval_every;
    if let Err(e) = cfg.model_config() {
        eprintln!("pfn-train: {e}");
        std::process::exit(2);
    }
    if a.batch == 0 || a.n_test == 0 || a.steps == 0 || a.ckpt_every == 0 || a.eval_every == 0 || a.max_dim == 0 || a.max_dim < cfg.prior.dims.0 {
        eprintln!("pfn-train: --batch, --n-test, --steps, --ckpt-every, --eval-every and --max-dim must be at least 1");
        std::process::exit(2);
    }
    tch::set_num_threads(a.threads.max(1));
    let device = match tabpfn_v2::torch::device(&a.device) {
        Ok(d) => d,
        Err(e) => {
            eprintln!("pfn-train: {}", e.message());
            std::process::exit(2);
        }
    };
    let mut t = match Trainer::open(cfg, &a.out, device) {
        Ok(t) => t,
        Err(e) => {
            eprintln!("pfn-train: {e}");
            std::process::exit(1);
        }
    };
    eprintln!(
        "pfn-train: {} at step {}/{} ({} parameters, {} threads, {})",
        a.out.display(),
        t.step,
        t.cfg.steps,
        t.model.var_store().variables().values().map(|v| v.numel()).sum::<usize>(),
        a.threads,
        a.device
    );
    let (start, limit) = (t.step, a.max_steps_now);
    let mut steps_now = 0u64;
    let r = t.run(a.print_every, || {
        steps_now += 1;
        limit.is_some_and(|l| steps_now >= l)
    });
    if let Err(e) = r {
        eprintln!("pfn-train: {e}");
        std::process::exit(1);
    }
    eprintln!("pfn-train: stopped at step {} (ran {} now)", t.step, t.step - start);
    if t.step == t.cfg.steps {
        eprintln!("pfn-train: wrote {}", a.out.join("model.ckpt").display());
    }
}
