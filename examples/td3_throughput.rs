//! TD3 training throughput: env steps per second with one TD3 iteration per step
//! (batch 256, 256x256 networks, obs 17, act 6 like HalfCheetah), one thread.
//! The environment is a cheap synthetic one so that the learner dominates the cost.
//!
//! `cargo run --release --example td3_throughput -- [steps] [warmup]`

use std::time::Instant;
use tfms3::env::{Env, StepOut};
use tfms3::{Config, Learner, Result};

struct Synthetic {
    t: u64,
    x: Vec<f64>,
}

impl Env for Synthetic {
    fn obs_dim(&self) -> usize {
        17
    }
    fn act_dim(&self) -> usize {
        6
    }
    fn reset(&mut self, seed: u64, obs: &mut [f64]) -> Result<()> {
        self.t = 0;
        for (i, o) in obs.iter_mut().enumerate() {
            *o = ((seed as f64 + i as f64) * 0.37).sin();
        }
        self.x.copy_from_slice(obs);
        Ok(())
    }
    fn step(&mut self, a: &[f64], obs: &mut [f64]) -> Result<StepOut> {
        self.t += 1;
        for (i, o) in obs.iter_mut().enumerate() {
            self.x[i] = 0.9 * self.x[i] + 0.1 * a[i % 6];
            *o = self.x[i];
        }
        Ok(StepOut { reward: a.iter().sum::<f64>() * 0.1, terminated: false, truncated: self.t >= 1000 })
    }
}

/// CPU time of the calling thread (robust to other processes sharing the cores).
fn thread_cpu_s() -> f64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: valid pointer to a timespec.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let steps: u64 = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(2000);
    let warmup: u64 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(300);
    let threads = args.get(3).map_or("1", |s| s.as_str());
    let mut cfg = Config::default();
    cfg.set("variant", "td3").unwrap();
    cfg.set("threads", threads).unwrap();
    cfg.set("start_steps", "256").unwrap();
    let mut agent = Learner::new(&cfg, 17, 6, &[-1.0; 6], &[1.0; 6]).unwrap();
    let mut env = Synthetic { t: 0, x: vec![0.0; 17] };
    let mut no_cb = |_: &tfms3::EpisodeInfo| true;
    agent.train(&mut env, 256 + warmup, &mut no_cb).unwrap();
    let t0 = Instant::now();
    let c0 = thread_cpu_s();
    agent.train(&mut env, steps, &mut no_cb).unwrap();
    let dt = t0.elapsed().as_secs_f64();
    let dc = thread_cpu_s() - c0;
    let sps = steps as f64 / dt;
    let cps = steps as f64 / dc;
    // ~0.42 GFLOP per TD3 iteration at this size (critic step every iteration, actor every 2nd).
    println!(
        "tfms3 threads={threads} steps={steps} wall_steps_per_s={sps:.1} cpu_steps_per_s={cps:.1} cpu_ms_per_step={:.3} cpu_gflops={:.1}",
        1e3 / cps,
        cps * 0.42
    );
}
