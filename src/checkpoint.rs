//! Save / load the full training state: config, networks, targets, optimizer moments,
//! replay buffer, RNG states, counters and the episode in progress. Loading and
//! continuing gives bit-identical results to never stopping.
//!
//! File layout (little-endian): magic `TFMS3CKP`, format version (u32), payload length
//! (u64), payload, CRC32 of the payload (u32). Written atomically: a temp file in the
//! same folder, fsync, rename.

use crate::adam::Adam;
use crate::agent::{Episode, Stats};
use crate::config::Config;
use crate::learner::Learner;
use crate::error::{Error, Result};
use crate::rng::Rng;
use crate::ser::{Reader, Writer};
use std::io::Write;
use std::path::Path;

const MAGIC: &[u8; 8] = b"TFMS3CKP";
pub(crate) const FORMAT_VERSION: u32 = 5;
/// Version 1 files (before `diagnostic_env_steps`), 2 (before `holdout_env_steps`), 3
/// (before the streaming round in progress) and 4 (before the round's own configuration)
/// still load, with the missing parts at 0 / none / unchecked.
const OLDEST_READABLE: u32 = 1;

fn w_rng(w: &mut Writer, r: &Rng) {
    let mut b = Vec::new();
    r.write_to(&mut b);
    w.bytes(&b);
}
fn r_rng(r: &mut Reader) -> Result<Rng> {
    let mut b = r.bytes()?;
    Rng::read_from(&mut b)
}
fn w_adam(w: &mut Writer, a: &Adam) {
    w.f64(a.lr);
    w.u64(a.t);
    w.f32s(&a.m);
    w.f32s(&a.v);
}
fn r_adam(r: &mut Reader, n: usize, lr_expected: f64) -> Result<Adam> {
    let lr = r.f64()?;
    let mut a = Adam::new(0, lr_expected);
    a.lr = lr;
    a.t = r.u64()?;
    a.m = r.f32s_exact(n, "Adam first moments")?;
    a.v = r.f32s_exact(n, "Adam second moments")?;
    Ok(a)
}

/// Serialize the learner (without the file framing).
pub fn to_bytes(learner: &Learner) -> Vec<u8> {
    let (agent, search) = (&learner.agent, &learner.search);
    let mut w = Writer::default();
    // Config as key=value text: robust to field reordering, validated on load.
    w.str(&agent.cfg.to_text());
    w.u64(agent.obs_dim as u64);
    w.u64(agent.act_dim as u64);
    w.f64s(&agent.act_low);
    w.f64s(&agent.act_high);
    let t = &agent.td3;
    w.f32s(&t.actor);
    w.f32s(&t.actor_target);
    w.f32s(&t.critic);
    w.f32s(&t.critic_target);
    w_adam(&mut w, &t.actor_opt);
    w_adam(&mut w, &t.critic_opt);
    w.u64(t.total_it);
    w.f32s(&t.actor_grad);
    let b = &agent.buffer;
    w.u64(b.capacity as u64);
    w.u64(b.ptr as u64);
    w.u64(b.size as u64);
    w.f32s(&b.obs);
    w.f32s(&b.act);
    w.f32s(&b.reward);
    w.f32s(&b.next_obs);
    w.f32s(&b.not_done);
    w_rng(&mut w, &agent.rng_act);
    w_rng(&mut w, &agent.rng_train);
    w_rng(&mut w, &search.rng);
    let s = &agent.stats;
    for v in [s.env_steps, s.search_env_steps, s.episodes, s.updates, s.actor_updates, s.search_rounds, s.last_episode_length]
    {
        w.u64(v);
    }
    w.f64(s.last_episode_return);
    match &agent.episode {
        None => w.u8(0),
        Some(e) => {
            w.u8(1);
            w.f32s(&e.obs);
            w.f32s(&e.action);
            w.f64(e.ret);
            w.u64(e.len);
        }
    }
    w.u64(agent.episodes_started);
    w.u8(search.due as u8);
    search.write_history(&mut w);
    // version 2
    w.u64(agent.stats.diagnostic_env_steps);
    // version 3
    w.u64(agent.stats.holdout_env_steps);
    // version 4 (version 5: with the round's configuration)
    search.write_stream(&mut w);
    w.buf
}

/// Rebuild a learner from `to_bytes` output, validating every size.
pub fn from_bytes(bytes: &[u8]) -> Result<Learner> {
    from_bytes_v(bytes, FORMAT_VERSION)
}

fn from_bytes_v(bytes: &[u8], version: u32) -> Result<Learner> {
    let mut r = Reader::new(bytes);
    let cfg_text = r.str()?;
    let mut cfg = Config::default();
    for line in cfg_text.lines() {
        cfg.set_pair(line).map_err(|e| Error::corrupt(format!("checkpoint config: {}", e.message)))?;
    }
    let obs_dim = r.u64()? as usize;
    let act_dim = r.u64()? as usize;
    let low = r.f64s()?;
    let high = r.f64s()?;
    if obs_dim == 0 || act_dim == 0 || obs_dim > 1 << 20 || act_dim > 1 << 16 || low.len() != act_dim || high.len() != act_dim {
        return Err(Error::corrupt("checkpoint: bad dimensions"));
    }
    // Sizes are bounded by the file: the networks the config describes are stored in it
    // (actor, critics, targets, Adam moments, the actor's gradient), so a config asking for
    // more parameters than the bytes left can hold is hostile; refused before allocating.
    let (na, nc) = crate::memory::param_counts(&cfg, obs_dim, act_dim);
    let stored = 4 * (5 * na + 4 * 2 * nc);
    if stored > r.remaining() as u128 {
        return Err(Error::corrupt(format!(
            "checkpoint: its config describes networks of {stored} bytes, the file holds {} more bytes",
            r.remaining()
        )));
    }
    let mut learner =
        Learner::new(&cfg, obs_dim, act_dim, &low, &high).map_err(|e| Error::corrupt(format!("checkpoint: {}", e.message)))?;
    let Learner { agent: a, search } = &mut learner;
    let na = a.td3.actor.len();
    let nc = a.td3.critic.len();
    a.td3.actor = r.f32s_exact(na, "actor")?;
    a.td3.actor_target = r.f32s_exact(na, "actor target")?;
    a.td3.critic = r.f32s_exact(nc, "critic")?;
    a.td3.critic_target = r.f32s_exact(nc, "critic target")?;
    a.td3.actor_opt = r_adam(&mut r, na, cfg.lr_actor)?;
    a.td3.critic_opt = r_adam(&mut r, nc, cfg.lr_critic)?;
    a.td3.total_it = r.u64()?;
    a.td3.actor_grad = r.f32s_exact(na, "actor gradient")?;
    let cap = r.u64()? as usize;
    let ptr = r.u64()? as usize;
    let size = r.u64()? as usize;
    if cap != cfg.buffer_size as usize || size > cap || ptr >= cap || (size < cap && ptr != size) {
        return Err(Error::corrupt("checkpoint: inconsistent replay buffer counters"));
    }
    let b = &mut a.buffer;
    b.ptr = ptr;
    b.size = size;
    b.obs = r.f32s_exact(size * obs_dim, "buffer observations")?;
    b.act = r.f32s_exact(size * act_dim, "buffer actions")?;
    b.reward = r.f32s_exact(size, "buffer rewards")?;
    b.next_obs = r.f32s_exact(size * obs_dim, "buffer next observations")?;
    b.not_done = r.f32s_exact(size, "buffer not_done")?;
    a.rng_act = r_rng(&mut r)?;
    a.rng_train = r_rng(&mut r)?;
    search.rng = r_rng(&mut r)?;
    // Struct-literal fields are evaluated in the order written: the file's order.
    a.stats = Stats {
        env_steps: r.u64()?,
        search_env_steps: r.u64()?,
        episodes: r.u64()?,
        updates: r.u64()?,
        actor_updates: r.u64()?,
        search_rounds: r.u64()?,
        last_episode_length: r.u64()?,
        last_episode_return: r.f64()?,
        ..Stats::default()
    };
    a.episode = if r.bool()? {
        let obs = r.f32s_exact(obs_dim, "episode observation")?;
        let action = r.f32s_exact(act_dim, "episode action")?;
        Some(Episode { obs, action, ret: r.f64()?, len: r.u64()? })
    } else {
        None
    };
    a.episodes_started = r.u64()?;
    search.due = r.bool()?;
    search.read_history(&mut r, a.td3.actor_dim(), &cfg)?;
    if version >= 2 {
        a.stats.diagnostic_env_steps = r.u64()?;
    }
    if version >= 3 {
        a.stats.holdout_env_steps = r.u64()?;
    }
    if version >= 4 {
        search.read_stream(&mut r, a, &cfg, version)?;
    }
    if r.remaining() != 0 {
        return Err(Error::corrupt(format!("checkpoint: {} unexpected trailing bytes", r.remaining())));
    }
    check_semantics(&learner, &cfg)?;
    Ok(learner)
}

/// A checkpoint's values, not only its bytes: a file with a valid checksum can still hold
/// NaN weights, an optimizer state no run produces, or counters that contradict each other
/// (hostile or from a buggy writer). Each is refused with what is wrong.
fn check_semantics(l: &Learner, cfg: &Config) -> Result<()> {
    let bad = |m: String| Err(Error::corrupt(format!("checkpoint: {m}")));
    if let Err(e) = l.check_state() {
        return bad(e.message);
    }
    let (a, t, s) = (&l.agent, &l.agent.td3, &l.agent.stats);
    for (name, opt, lr) in [("actor", &t.actor_opt, cfg.lr_actor), ("critic", &t.critic_opt, cfg.lr_critic)] {
        if opt.lr.to_bits() != lr.to_bits() {
            return bad(format!("{name} Adam learning rate {} differs from the config's {lr}", opt.lr));
        }
        if let Some(i) = opt.v.iter().position(|v| *v < 0.0) {
            return bad(format!("{name} Adam second moment [{i}] = {} is negative", opt.v[i]));
        }
    }
    // Counters: every update follows a stored transition (training, or a stored search
    // rollout), every actor update is an update, optimizer steps are updates.
    let transitions = s.env_steps.checked_add(s.search_env_steps);
    let Some(transitions) = transitions.filter(|n| *n < 1 << 62) else {
        return bad(format!("step counters out of range (env_steps {}, search_env_steps {})", s.env_steps, s.search_env_steps));
    };
    if s.updates > transitions || s.actor_updates > s.updates || t.total_it > s.updates {
        return bad(format!(
            "inconsistent update counters (updates {}, actor updates {}, TD3 iterations {}, transitions {transitions})",
            s.updates, s.actor_updates, t.total_it
        ));
    }
    if t.critic_opt.t > s.updates || t.actor_opt.t > s.actor_updates {
        return bad(format!(
            "Adam step counts (actor {}, critic {}) exceed the updates done ({} / {})",
            t.actor_opt.t, t.critic_opt.t, s.actor_updates, s.updates
        ));
    }
    // One gradient snapshot is offered per actor update (the count restarts after a round).
    if let Some(h) = l.search.grad_history.as_ref().filter(|h| h.pushes() > s.actor_updates) {
        return bad(format!("gradient history: {} pushes for {} actor updates", h.pushes(), s.actor_updates));
    }
    if s.episodes > transitions || a.buffer.len() as u64 > transitions {
        return bad(format!("{} episodes / {} stored transitions for {transitions} steps", s.episodes, a.buffer.len()));
    }
    // Every other counter is bounded by the steps too (2^64 - 1 loaded, and the next increment
    // overflowed): a round takes at least one search step and an episode's length is its
    // steps. Episodes started may exceed the steps (an episode abandoned before its first
    // step), so that count is only kept far from overflowing.
    let in_progress = a.episode.as_ref().map_or(0, |e| e.len);
    for (name, v, max) in [
        ("search_rounds", s.search_rounds, s.search_env_steps),
        ("last episode length", s.last_episode_length, transitions),
        ("episode in progress length", in_progress, transitions),
        ("episodes_started", a.episodes_started, 1 << 62),
        ("diagnostic_env_steps", s.diagnostic_env_steps, 1 << 62),
        ("holdout_env_steps", s.holdout_env_steps, 1 << 62),
    ] {
        if v > max {
            return bad(format!("{name} = {v} is more than the {max} the step counters allow"));
        }
    }
    // The actor's last gradient is state: the search's next snapshot starts from it.
    if let Some(i) = t.actor_grad.iter().position(|x| !x.is_finite()) {
        return bad(format!("actor gradient[{i}] is {}", t.actor_grad[i]));
    }
    if !s.last_episode_return.is_finite() || a.episode.as_ref().is_some_and(|e| !e.ret.is_finite() || e.obs.iter().any(|v| !v.is_finite())) {
        return bad("a non-finite episode return or observation".into());
    }
    let b = &a.buffer;
    for (name, v) in [("observations", &b.obs), ("actions", &b.act), ("rewards", &b.reward), ("next observations", &b.next_obs)] {
        if let Some(i) = v.iter().position(|x| !x.is_finite()) {
            return bad(format!("replay buffer {name}[{i}] is {}", v[i]));
        }
    }
    if let Some(i) = b.not_done.iter().position(|x| *x != 0.0 && *x != 1.0) {
        return bad(format!("replay buffer not_done[{i}] is {} (must be 0 or 1)", b.not_done[i]));
    }
    Ok(())
}

/// Write the checkpoint file atomically.
pub fn save(learner: &Learner, path: &Path) -> Result<()> {
    // A state that went non-finite is an error, never a saved file.
    learner.check_state()?;
    let payload = to_bytes(learner);
    let mut file = Vec::with_capacity(payload.len() + 24);
    file.extend_from_slice(MAGIC);
    file.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
    file.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    file.extend_from_slice(&payload);
    file.extend_from_slice(&crc32fast::hash(&payload).to_le_bytes());
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let name = path.file_name().ok_or_else(|| Error::io(format!("{}: not a file path", path.display())))?;
    // A FIFO, device or directory at `path` is refused before anything is written: the
    // rename below would replace it (as root, /dev/null itself).
    crate::files::check_writable(path, "checkpoint")?;
    let tmp = dir.join(format!(".{}.tmp.{}", name.to_string_lossy(), std::process::id()));
    let io = |e: std::io::Error| Error::io(format!("writing {}: {e}", path.display()));
    // Temporary files of earlier saves to this path whose process is gone (killed during a
    // save) are removed, so they do not pile up.
    let prefix = format!(".{}.tmp.", name.to_string_lossy());
    if let Ok(entries) = std::fs::read_dir(dir) {
        for e in entries.flatten() {
            let n = e.file_name().to_string_lossy().to_string();
            if let Some(pid) = n.strip_prefix(&prefix).and_then(|p| p.parse::<u32>().ok()) {
                if pid != std::process::id() && !Path::new(&format!("/proc/{pid}")).exists() {
                    let _ = std::fs::remove_file(e.path());
                }
            }
        }
    }
    let written = (|| -> Result<()> {
        let mut f = crate::files::create_new(&tmp, "checkpoint temporary file")?;
        f.write_all(&file).map_err(io)?;
        f.sync_all().map_err(io)
    })();
    if let Err(e) = written {
        let _ = std::fs::remove_file(&tmp); // a failed save leaves nothing behind
        return Err(e);
    }
    // Checked again just before the rename: the path may have changed during the write.
    if let Err(e) = crate::files::check_writable(path, "checkpoint") {
        let _ = std::fs::remove_file(&tmp);
        return Err(e);
    }
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        io(e)
    })?;
    Ok(())
}

/// Read a checkpoint file into a new learner.
pub fn load(path: &Path) -> Result<Learner> {
    // Only regular files (a FIFO would block forever, a device never ends), and none larger
    // than this process may allocate (an allocation failure aborts the host).
    let data = crate::files::read_bounded(path, "checkpoint", crate::files::max_read_bytes())?;
    parse_file(&data)
}

/// Check the framing (magic, version, length, checksum) and decode.
pub fn parse_file(data: &[u8]) -> Result<Learner> {
    if data.len() < 24 || &data[..8] != MAGIC {
        return Err(Error::corrupt("not a tfms3 checkpoint (bad magic)"));
    }
    let version = u32::from_le_bytes(data[8..12].try_into().unwrap());
    if !(OLDEST_READABLE..=FORMAT_VERSION).contains(&version) {
        return Err(Error::corrupt(format!(
            "checkpoint format version {version}, this library reads {OLDEST_READABLE}..={FORMAT_VERSION}"
        )));
    }
    let len = u64::from_le_bytes(data[12..20].try_into().unwrap());
    if len != (data.len() - 24) as u64 {
        return Err(Error::corrupt("checkpoint truncated or padded (length field does not match the file)"));
    }
    let payload = &data[20..data.len() - 4];
    let crc = u32::from_le_bytes(data[data.len() - 4..].try_into().unwrap());
    if crc32fast::hash(payload) != crc {
        return Err(Error::corrupt("checkpoint checksum mismatch (file corrupt)"));
    }
    from_bytes_v(payload, version)
}
