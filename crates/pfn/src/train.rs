//! The PFN trainer (feature `tch`): one loop from a seed to a checkpoint in the official
//! TabPFN v2 format, resumable exactly after any interruption.
//!
//! ```text
//! model  = TabPFN v2 architecture at RunConfig's size, fresh weights from the seed,
//!          bucket borders = quantiles of the prior's model-space targets
//! for step in start..steps:
//!     batch  = sample_batch(seed, step)              (a pure function of (seed, step))
//!     loss   = mean bar-distribution NLL of the test rows
//!     clip the gradient norm, AdamW step at the schedule's lr
//!     every eval_every: held-out loss / Spearman on fixed full-prior batches
//!     every ckpt_every: model-<step>.ckpt + state-<step>.bin, then `latest`
//! ```
//!
//! Why an own AdamW: tch's `nn::Optimizer` cannot save its moments, and a resumed run must
//! continue exactly where it stopped. The update is the one of `torch.optim.AdamW`
//! (decoupled weight decay, bias-corrected moments).
//!
//! The run directory holds `run.txt` (the configuration; a resume with different settings is
//! refused), `log.csv` (one row per step, cut back to the checkpoint on resume),
//! `eval.csv` (held-out measurements), the latest checkpoint pair and, at the end,
//! `model.ckpt`.

use crate::batch::{fit_borders, sample_batch, sample_batch_at, BatchConfig, LinearPhase, ModelBatch};
use crate::eval::spearman;
use crate::prior::PriorConfig;
use std::io::Write;
use std::path::{Path, PathBuf};
use tabpfn_v2::torch::train::{bar_distribution_nll, Schedule};
use tabpfn_v2::torch::TchModel;
use tabpfn_v2::{CheckpointConfig, TabPfnConfig};
use tch::{Device, Kind, Tensor};
use tfms3::rng::Rng;

/// Everything that defines a run (written to `run.txt`).
#[derive(Clone, Debug, PartialEq)]
pub struct RunConfig {
    pub seed: u64,
    pub steps: u64,
    pub warmup_steps: u64,
    pub lr_max: f64,
    pub lr_min: f64,
    pub weight_decay: f64,
    pub clip_grad_norm: f64,
    pub emsize: usize,
    pub nlayers: usize,
    pub nhead: usize,
    pub nhid_factor: usize,
    pub num_buckets: usize,
    pub batch: BatchConfig,
    pub prior: PriorConfig,
    /// The linear phase before the curriculum (off for v1).
    pub linear: LinearPhase,
    /// Steps between checkpoints and between held-out evaluations.
    pub ckpt_every: u64,
    pub eval_every: u64,
    /// Held-out batches (full prior, their own RNG stream).
    pub eval_batches: u64,
}

impl Default for RunConfig {
    fn default() -> Self {
        RunConfig {
            seed: 0,
            steps: 12_000,
            warmup_steps: 300,
            lr_max: 1e-3,
            lr_min: 2e-5,
            weight_decay: 0.0,
            clip_grad_norm: 1.0,
            emsize: 64,
            nlayers: 4,
            nhead: 4,
            nhid_factor: 2,
            num_buckets: 128,
            batch: BatchConfig::default(),
            prior: PriorConfig::default(),
            linear: LinearPhase::default(),
            ckpt_every: 100,
            eval_every: 250,
            eval_batches: 8,
        }
    }
}

impl RunConfig {
    /// The configuration as text (Debug of each part, one per line): written once, compared on
    /// resume.
    pub fn to_text(&self) -> String {
        let mut s = String::new();
        let c = self;
        s += &format!("seed = {}\nsteps = {}\nwarmup_steps = {}\nlr_max = {:e}\nlr_min = {:e}\n", c.seed, c.steps, c.warmup_steps, c.lr_max, c.lr_min);
        s += &format!("weight_decay = {:e}\nclip_grad_norm = {}\n", c.weight_decay, c.clip_grad_norm);
        s += &format!("emsize = {}\nnlayers = {}\nnhead = {}\nnhid_factor = {}\nnum_buckets = {}\n", c.emsize, c.nlayers, c.nhead, c.nhid_factor, c.num_buckets);
        s += &format!("batch = {:?}\nprior = {:?}\n", c.batch, c.prior);
        s += &format!("ckpt_every = {}\neval_every = {}\neval_batches = {}\n", c.ckpt_every, c.eval_every, c.eval_batches);
        // Written only when on, so that a run made before the phase existed (v1) resumes.
        if !c.linear.is_off() {
            s += &format!("linear = {:?}\n", c.linear);
        }
        s
    }

    pub fn model_config(&self) -> Result<TabPfnConfig, String> {
        TabPfnConfig::small(self.emsize, self.nlayers, self.nhead, self.nhid_factor, self.num_buckets).map_err(|e| e.to_string())
    }

    pub fn schedule(&self) -> Schedule {
        Schedule { warmup_steps: self.warmup_steps, total_steps: self.steps, lr_max: self.lr_max, lr_min: self.lr_min }
    }
}

/// AdamW with moments the trainer owns (and saves). Variables in name order.
pub struct AdamW {
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    pub weight_decay: f64,
    /// Steps taken (the bias correction's t).
    pub t: u64,
    names: Vec<String>,
    params: Vec<Tensor>,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
}

impl AdamW {
    pub fn new(model: &TchModel, weight_decay: f64) -> AdamW {
        let vars = model.var_store().variables();
        let mut names: Vec<String> = vars.keys().cloned().collect();
        names.sort();
        let params: Vec<Tensor> = names.iter().map(|n| vars[n].shallow_clone()).collect();
        let m = params.iter().map(|p| p.zeros_like()).collect();
        let v = params.iter().map(|p| p.zeros_like()).collect();
        AdamW { beta1: 0.9, beta2: 0.999, eps: 1e-8, weight_decay, t: 0, names, params, m, v }
    }

    pub fn zero_grad(&mut self) {
        for p in &self.params {
            let mut g = p.grad();
            if g.defined() {
                let _ = g.zero_();
            }
        }
    }

    /// Global L2 norm of the gradients.
    pub fn grad_norm(&self) -> f64 {
        tch::no_grad(|| {
            self.params
                .iter()
                .map(|p| p.grad())
                .filter(|g| g.defined())
                .map(|g| g.to_kind(Kind::Double).square().sum(Kind::Double).double_value(&[]))
                .sum::<f64>()
                .sqrt()
        })
    }

    /// Clip the gradients to `clip` (as `clip_grad_norm_`), then one AdamW step at `lr`.
    /// Returns the norm before clipping; a non-finite norm skips the step.
    pub fn step(&mut self, lr: f64, clip: f64) -> f64 {
        let norm = self.grad_norm();
        if !norm.is_finite() {
            return norm;
        }
        let scale = if clip > 0.0 && clip / (norm + 1e-6) < 1.0 { clip / (norm + 1e-6) } else { 1.0 };
        self.t += 1;
        let (b1, b2) = (self.beta1, self.beta2);
        let bc1 = 1.0 - b1.powi(self.t as i32);
        let bc2 = 1.0 - b2.powi(self.t as i32);
        tch::no_grad(|| {
            for ((p, m), v) in self.params.iter().zip(self.m.iter_mut()).zip(self.v.iter_mut()) {
                let g = p.grad();
                if !g.defined() {
                    continue;
                }
                let g = &g * scale;
                let _ = m.g_mul_scalar_(b1);
                let _ = m.g_add_(&(&g * (1.0 - b1)));
                let _ = v.g_mul_scalar_(b2);
                let _ = v.g_add_(&(&g * &g * (1.0 - b2)));
                let mut p = p.shallow_clone();
                if self.weight_decay > 0.0 {
                    let _ = p.g_mul_scalar_(1.0 - lr * self.weight_decay);
                }
                let denom = (&*v / bc2).sqrt() + self.eps;
                let upd = (&*m / bc1) / denom * lr;
                let _ = p.g_sub_(&upd);
            }
        });
        norm
    }

    fn to_vec(t: &Tensor) -> Vec<f32> {
        Vec::<f32>::try_from(&t.to_device(Device::Cpu).to_kind(Kind::Float).contiguous().view(-1)).expect("f32 tensor")
    }

    /// The state file: magic, t, then per variable (name, numel, m, v), then a CRC32.
    pub fn to_bytes(&self, step: u64) -> Vec<u8> {
        let mut b = b"TFMS3-PFN-ADAMW1".to_vec();
        b.extend_from_slice(&step.to_le_bytes());
        b.extend_from_slice(&self.t.to_le_bytes());
        b.extend_from_slice(&(self.names.len() as u64).to_le_bytes());
        for (i, name) in self.names.iter().enumerate() {
            b.extend_from_slice(&(name.len() as u64).to_le_bytes());
            b.extend_from_slice(name.as_bytes());
            let (m, v) = (Self::to_vec(&self.m[i]), Self::to_vec(&self.v[i]));
            b.extend_from_slice(&(m.len() as u64).to_le_bytes());
            for x in m.iter().chain(&v) {
                b.extend_from_slice(&x.to_le_bytes());
            }
        }
        let crc = crc32fast::hash(&b);
        b.extend_from_slice(&crc.to_le_bytes());
        b
    }

    /// Restore the moments from [`to_bytes`](Self::to_bytes); returns the step it was saved at.
    pub fn load_bytes(&mut self, bytes: &[u8]) -> Result<u64, String> {
        if bytes.len() < 44 || &bytes[..16] != b"TFMS3-PFN-ADAMW1" {
            return Err("not a trainer state file".into());
        }
        let (body, crc) = bytes.split_at(bytes.len() - 4);
        if crc32fast::hash(body) != u32::from_le_bytes(crc.try_into().unwrap()) {
            return Err("trainer state file: checksum mismatch".into());
        }
        let mut r = &body[16..];
        let u64_ = |r: &mut &[u8]| -> Result<u64, String> {
            if r.len() < 8 {
                return Err("trainer state file is truncated".into());
            }
            let v = u64::from_le_bytes(r[..8].try_into().unwrap());
            *r = &r[8..];
            Ok(v)
        };
        let step = u64_(&mut r)?;
        let t = u64_(&mut r)?;
        let count = u64_(&mut r)? as usize;
        if count != self.names.len() {
            return Err(format!("trainer state has {count} variables, the model {}", self.names.len()));
        }
        for i in 0..count {
            let len = u64_(&mut r)? as usize;
            if r.len() < len || r[..len] != *self.names[i].as_bytes() {
                return Err(format!("trainer state: variable {i} is not '{}'", self.names[i]));
            }
            r = &r[len..];
            let numel = u64_(&mut r)? as usize;
            if numel != self.params[i].numel() || r.len() < 8 * numel {
                return Err(format!("trainer state: '{}' has the wrong size", self.names[i]));
            }
            let read = |r: &[u8]| -> Vec<f32> { r.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect() };
            let shape = self.params[i].size();
            let m = Tensor::from_slice(&read(&r[..4 * numel])).reshape(&shape[..]).to_device(self.params[i].device());
            let v = Tensor::from_slice(&read(&r[4 * numel..8 * numel])).reshape(&shape[..]).to_device(self.params[i].device());
            r = &r[8 * numel..];
            self.m[i] = m;
            self.v[i] = v;
        }
        self.t = t;
        Ok(step)
    }
}

/// A batch as tensors on `device`.
pub fn tensors(b: &ModelBatch, device: Device) -> (Tensor, Tensor, Tensor, Tensor) {
    let (bs, n, m, f) = (b.batch as i64, b.n_train as i64, b.n_test as i64, b.n_features as i64);
    let t = |v: &[f32], shape: &[i64]| Tensor::from_slice(v).reshape(shape).to_device(device);
    (t(&b.x_train, &[bs, n, f]), t(&b.y_train, &[bs, n]), t(&b.x_test, &[bs, m, f]), t(&b.y_test, &[bs, m]))
}

/// Held-out measurement: mean NLL and mean per-task Spearman of the predicted mean against
/// the targets, on `n` full-prior batches of their own RNG stream.
pub fn evaluate(model: &TchModel, cfg: &RunConfig, n: u64) -> (f64, f64) {
    let borders = Tensor::from_slice(model.borders()).to_device(model.device());
    let nb = model.num_buckets() as i64;
    let mids: Vec<f64> = model.borders().windows(2).map(|w| 0.5 * (w[0] as f64 + w[1] as f64)).collect();
    let (mut nll, mut rho, mut count) = (0.0, 0.0, 0usize);
    tch::no_grad(|| {
        for i in 0..n {
            let b = sample_batch_at(&cfg.batch, &cfg.prior, Rng::stream(cfg.seed ^ 0x6865_6c64_6f75_7421, i));
            let (xt, yt, xq, yq) = tensors(&b, model.device());
            let logits = model.forward_t(&xt, &yt, &xq);
            nll += bar_distribution_nll(&logits, &yq, &borders).mean(Kind::Float).double_value(&[]);
            let p = logits.softmax(-1, Kind::Float).to_device(Device::Cpu).contiguous().view(-1);
            let p = Vec::<f32>::try_from(&p).expect("f32");
            for t in 0..b.batch {
                let pred: Vec<f64> = (0..b.n_test)
                    .map(|q| {
                        let row = &p[(t * b.n_test + q) * nb as usize..(t * b.n_test + q + 1) * nb as usize];
                        row.iter().zip(&mids).map(|(a, m)| *a as f64 * m).sum()
                    })
                    .collect();
                let y: Vec<f64> = b.y_test[t * b.n_test..(t + 1) * b.n_test].iter().map(|&v| v as f64).collect();
                rho += spearman(&pred, &y);
                count += 1;
            }
        }
    });
    (nll / n as f64, rho / count.max(1) as f64)
}

fn atomic_write(path: &Path, bytes: &[u8]) -> Result<(), String> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, bytes).map_err(|e| format!("cannot write {}: {e}", tmp.display()))?;
    std::fs::rename(&tmp, path).map_err(|e| format!("cannot rename {}: {e}", tmp.display()))
}

fn model_bytes(model: &TchModel) -> Result<Vec<u8>, String> {
    let cfg = CheckpointConfig::for_model(model.config());
    tabpfn_v2::writer::to_bytes(&cfg, &model.named_tensors()).map_err(|e| e.to_string())
}

/// The trainer. `log` receives one progress line per `print_every` steps.
pub struct Trainer {
    pub cfg: RunConfig,
    pub dir: PathBuf,
    pub model: TchModel,
    pub opt: AdamW,
    /// The next step to run.
    pub step: u64,
}

impl Trainer {
    /// A fresh run in `dir` or, when `dir` holds a checkpoint, its continuation (the
    /// configuration must be the one it was started with).
    pub fn open(cfg: RunConfig, dir: &Path, device: Device) -> Result<Trainer, String> {
        std::fs::create_dir_all(dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
        let run_txt = dir.join("run.txt");
        let text = cfg.to_text();
        match std::fs::read_to_string(&run_txt) {
            Ok(old) if old != text => {
                return Err(format!(
                    "{} was started with another configuration; use a new directory or the same flags.\nold:\n{old}\nnew:\n{text}",
                    dir.display()
                ))
            }
            Ok(_) => {}
            Err(_) => atomic_write(&run_txt, text.as_bytes())?,
        }
        let latest = std::fs::read_to_string(dir.join("latest")).ok().and_then(|s| s.trim().parse::<u64>().ok());
        let (model, opt, step) = match latest {
            Some(step) => {
                let model = TchModel::load(&dir.join(format!("model-{step}.ckpt")), device).map_err(|e| e.to_string())?;
                let mut opt = AdamW::new(&model, cfg.weight_decay);
                let bytes = std::fs::read(dir.join(format!("state-{step}.bin"))).map_err(|e| e.to_string())?;
                let saved = opt.load_bytes(&bytes)?;
                if saved != step {
                    return Err(format!("state-{step}.bin says step {saved}"));
                }
                (model, opt, step)
            }
            None => {
                let mc = cfg.model_config()?;
                let mut model = TchModel::new_random(&mc, cfg.seed as i64, device).map_err(|e| e.to_string())?;
                model.set_borders(fit_borders(&cfg.batch, &cfg.prior, cfg.seed, 200, cfg.num_buckets)).map_err(|e| e.to_string())?;
                let opt = AdamW::new(&model, cfg.weight_decay);
                (model, opt, 0)
            }
        };
        // The logs keep the rows of the steps before the checkpoint only.
        for (name, header) in [("log.csv", "step,loss,grad_norm,lr,dim,n_train,n_features,seconds"), ("eval.csv", "step,heldout_nll,heldout_spearman")] {
            let path = dir.join(name);
            let old = std::fs::read_to_string(&path).unwrap_or_default();
            let mut keep = String::from(header);
            keep.push('\n');
            for line in old.lines().skip(1) {
                if line.split(',').next().and_then(|s| s.parse::<u64>().ok()).is_some_and(|s| s < step) {
                    keep += line;
                    keep.push('\n');
                }
            }
            atomic_write(&path, keep.as_bytes())?;
        }
        Ok(Trainer { cfg, dir: dir.to_path_buf(), model, opt, step })
    }

    /// One optimizer step on the batch of `self.step`. Returns (loss, grad norm, batch).
    pub fn train_step(&mut self) -> (f64, f64, ModelBatch) {
        let b = sample_batch(&self.cfg.batch, &self.cfg.prior, &self.cfg.linear, self.cfg.seed, self.step);
        let (xt, yt, xq, yq) = tensors(&b, self.model.device());
        let borders = Tensor::from_slice(self.model.borders()).to_device(self.model.device());
        let logits = self.model.forward_t(&xt, &yt, &xq);
        let loss = bar_distribution_nll(&logits, &yq, &borders).mean(Kind::Float);
        self.opt.zero_grad();
        loss.backward();
        let lr = self.cfg.schedule().lr(self.step);
        let norm = self.opt.step(lr, self.cfg.clip_grad_norm);
        self.step += 1;
        (loss.double_value(&[]), norm, b)
    }

    /// Write the checkpoint pair of the current step and point `latest` at it; older pairs are
    /// removed once the new one is in place.
    pub fn checkpoint(&self) -> Result<(), String> {
        let s = self.step;
        atomic_write(&self.dir.join(format!("model-{s}.ckpt")), &model_bytes(&self.model)?)?;
        atomic_write(&self.dir.join(format!("state-{s}.bin")), &self.opt.to_bytes(s))?;
        let prev = std::fs::read_to_string(self.dir.join("latest")).ok().and_then(|x| x.trim().parse::<u64>().ok());
        atomic_write(&self.dir.join("latest"), format!("{s}\n").as_bytes())?;
        if let Some(p) = prev.filter(|&p| p != s) {
            let _ = std::fs::remove_file(self.dir.join(format!("model-{p}.ckpt")));
            let _ = std::fs::remove_file(self.dir.join(format!("state-{p}.bin")));
        }
        Ok(())
    }

    /// Run to `cfg.steps` (or until `stop` returns true), logging and checkpointing.
    pub fn run(&mut self, print_every: u64, mut stop: impl FnMut() -> bool) -> Result<(), String> {
        let open = |name: &str| std::fs::OpenOptions::new().append(true).open(self.dir.join(name)).map_err(|e| e.to_string());
        let mut log = open("log.csv")?;
        let mut eval = open("eval.csv")?;
        let t0 = std::time::Instant::now();
        let start = self.step;
        let mut window = (0.0, 0u64);
        if self.step == 0 {
            let (nll, rho) = evaluate(&self.model, &self.cfg, self.cfg.eval_batches);
            writeln!(eval, "0,{nll:.5},{rho:.4}").map_err(|e| e.to_string())?;
            eprintln!("pfn-train: step 0 held-out nll {nll:.4} spearman {rho:.3}");
        }
        while self.step < self.cfg.steps {
            let (loss, norm, b) = self.train_step();
            let secs = t0.elapsed().as_secs_f64();
            let s = self.step - 1;
            writeln!(log, "{s},{loss:.5},{norm:.4},{:.3e},{},{},{},{secs:.1}", self.cfg.schedule().lr(s), b.dim, b.n_train, b.n_features)
                .map_err(|e| e.to_string())?;
            window = (window.0 + loss, window.1 + 1);
            if self.step % print_every == 0 {
                let rate = (self.step - start) as f64 / secs;
                let eta = (self.cfg.steps - self.step) as f64 / rate.max(1e-9);
                eprintln!(
                    "pfn-train: step {}/{} loss {:.4} (mean of last {}) grad {norm:.3} lr {:.2e} | {rate:.2} steps/s, eta {:.0} min",
                    self.step,
                    self.cfg.steps,
                    window.0 / window.1 as f64,
                    window.1,
                    self.cfg.schedule().lr(s),
                    eta / 60.0
                );
                window = (0.0, 0);
            }
            if self.step % self.cfg.eval_every == 0 || self.step == self.cfg.steps {
                let (nll, rho) = evaluate(&self.model, &self.cfg, self.cfg.eval_batches);
                writeln!(eval, "{},{nll:.5},{rho:.4}", self.step).map_err(|e| e.to_string())?;
                eprintln!("pfn-train: step {} held-out nll {nll:.4} spearman {rho:.3}", self.step);
            }
            if self.step % self.cfg.ckpt_every == 0 || self.step == self.cfg.steps {
                log.flush().map_err(|e| e.to_string())?;
                eval.flush().map_err(|e| e.to_string())?;
                self.checkpoint()?;
            }
            if stop() {
                break;
            }
        }
        if self.step == self.cfg.steps {
            atomic_write(&self.dir.join("model.ckpt"), &model_bytes(&self.model)?)?;
        }
        Ok(())
    }
}
