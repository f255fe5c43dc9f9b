//! The memory a configuration needs, computed before anything is allocated, so that a
//! configuration that cannot fit fails at agent creation with the byte count (issue 15.2),
//! not with an aborted allocation hours later when the replay buffer fills up.
//!
//! Counted (f32 = 4 bytes): the actor and the twin critics with their targets, gradients and
//! Adam moments (5 copies each); the replay buffer when full (obs, next obs, action, reward,
//! not-done per transition: it grows lazily, so this is the peak); one mini-batch's
//! activations and gradients for the widest layer; and, for searching variants, the gradient
//! history (Q x D) and a round's basis (D x r) with its candidates. Vectors' small headers and
//! the surrogate's weights (a few MB) are not counted.

use crate::config::{Config, Variant};
use crate::error::{Error, Result};

/// Parameter counts (actor, one critic) of the networks this configuration builds.
pub fn param_counts(cfg: &Config, obs_dim: usize, act_dim: usize) -> (u128, u128) {
    let mlp = |sizes: &[usize]| -> u128 { sizes.windows(2).map(|w| (w[0] as u128 + 1) * w[1] as u128).sum() };
    let hidden: Vec<usize> = cfg.hidden_sizes.iter().map(|&h| h as usize).collect();
    let mut a = vec![obs_dim];
    a.extend(&hidden);
    a.push(act_dim);
    let mut c = vec![obs_dim + act_dim];
    c.extend(&hidden);
    c.push(1);
    (mlp(&a), mlp(&c))
}

/// Bytes of an agent with this configuration and these sizes when its buffer is full.
pub fn bytes_needed(cfg: &Config, obs_dim: usize, act_dim: usize) -> u128 {
    let f = 4u128;
    let (na, nc) = param_counts(cfg, obs_dim, act_dim);
    // Actor: weights, target, Adam m and v, gradient; critics the same (the gradient scratch
    // included). Twice, less the critics' gradient: an update writes into spare vectors and
    // swaps them in, keeping the old ones until the next (td3.rs: an update can be undone).
    let nets = 5 * na + 5 * 2 * nc + 5 * na + 4 * 2 * nc;
    let buffer = cfg.buffer_size as u128 * (2 * obs_dim as u128 + act_dim as u128 + 2);
    let hidden_max = cfg.hidden_sizes.iter().copied().max().unwrap_or(1) as usize;
    let widest = hidden_max.max(obs_dim + act_dim).max(1) as u128;
    let layers = 2 * (cfg.hidden_sizes.len() as u128 + 2);
    let batch = cfg.batch_size as u128 * widest * layers * 6; // tapes of 3 nets, gradients, inputs
    let search = if cfg.variant == Variant::Td3 {
        0
    } else {
        let r = cfg.subspace_rank as u128;
        cfg.grad_window as u128 * na + 2 * na * r + cfg.candidates as u128 * r * 2
    };
    (nets + buffer + batch + search) * f
}

/// The memory this process may use: the smaller of the machine's (MemTotal) and the address
/// space limit (`ulimit -v`); None when neither is known.
pub fn available_bytes() -> Option<u128> {
    let total = std::fs::read_to_string("/proc/meminfo").ok().and_then(|s| {
        s.lines()
            .find(|l| l.starts_with("MemTotal:"))
            .and_then(|l| l.split_whitespace().nth(1)?.parse::<u128>().ok())
            .map(|kb| kb * 1024)
    });
    let mut lim = libc::rlimit { rlim_cur: 0, rlim_max: 0 };
    // SAFETY: getrlimit writes the struct we pass.
    let rl = unsafe { libc::getrlimit(libc::RLIMIT_AS, &mut lim) };
    let limit = (rl == 0 && lim.rlim_cur != libc::RLIM_INFINITY).then_some(lim.rlim_cur as u128);
    match (total, limit) {
        (Some(t), Some(l)) => Some(t.min(l)),
        (t, l) => t.or(l),
    }
}

fn gib(b: u128) -> String {
    format!("{:.2} GiB", b as f64 / (1u128 << 30) as f64)
}

/// Refuse a configuration whose agent cannot fit in this process's memory.
pub fn check(cfg: &Config, obs_dim: usize, act_dim: usize) -> Result<()> {
    let need = bytes_needed(cfg, obs_dim, act_dim);
    if let Some(have) = available_bytes() {
        if need > have {
            return Err(Error::invalid(format!(
                "this configuration needs {} ({need} bytes) with a full replay buffer (obs_dim {obs_dim}, act_dim \
                 {act_dim}, hidden_sizes {:?}, buffer_size {}), more than the {} this process may use: lower \
                 buffer_size or hidden_sizes",
                gib(need),
                cfg.hidden_sizes,
                cfg.buffer_size,
                gib(have)
            )));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_halfcheetah_agent_is_counted_sensibly() {
        let c = Config::default();
        let b = bytes_needed(&c, 17, 6);
        // 1e6 transitions x (17 + 17 + 6 + 2) f32 = 168 MB, plus networks (~73k + 2 x 72k params x 5).
        assert!(b > 168_000_000 && b < 260_000_000, "{b}");
    }
}
