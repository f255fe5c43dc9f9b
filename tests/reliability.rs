//! Issue 15's first classes: values that are finite as f64 but not as the f32 the library
//! stores are refused at every boundary with the field's name and change nothing; a failed
//! round (unwritable log) changes nothing but the steps it spent; a non-finite state is
//! never saved.

use tfms3::EpisodeInfo;
use tfms3::env::{Env, StepOut};
use tfms3::{Config, ErrorKind, Learner, Result};

fn cfg(variant: &str) -> Config {
    let mut c = Config::default();
    for (k, v) in [
        ("variant", variant),
        ("surrogate", "gp"),
        ("hidden_sizes", "16,16"),
        ("start_steps", "50"),
        ("batch_size", "16"),
        ("search_start", "200"),
        ("search_period", "200"),
        ("grad_window", "8"),
        ("subspace_rank", "3"),
        ("context_size", "3"),
        ("inner_iters", "2"),
        ("candidates", "16"),
    ] {
        c.set(k, v).unwrap();
    }
    c
}

struct Plant {
    reward: f64,
    at: u64,
    n: u64,
}
impl Env for Plant {
    fn obs_dim(&self) -> usize {
        2
    }
    fn act_dim(&self) -> usize {
        1
    }
    fn reset(&mut self, _: u64, obs: &mut [f64]) -> Result<()> {
        obs.copy_from_slice(&[0.1, -0.1]);
        Ok(())
    }
    fn step(&mut self, a: &[f64], obs: &mut [f64]) -> Result<StepOut> {
        self.n += 1;
        obs.copy_from_slice(&[0.1 + 0.01 * a[0], -0.1]);
        let reward = if self.n == self.at { self.reward } else { -a[0] * a[0] };
        Ok(StepOut { reward, terminated: false, truncated: self.n.is_multiple_of(10) })
    }
}

#[test]
fn f64_finite_but_f32_infinite_inputs_are_refused_and_change_nothing() {
    let mut l = Learner::new(&cfg("td3"), 2, 1, &[-1.0], &[1.0]).unwrap();
    let mut act = [0.0];
    l.step(&[0.1, 0.2], 0.0, false, false, &mut act).unwrap();
    for _ in 0..100 {
        l.step(&[0.1, 0.2], -0.5, false, false, &mut act).unwrap();
    }
    let before = tfms3::checkpoint::to_bytes(&l);
    for bad in [1e300, 1e39, -1e39, f64::MAX, -f64::MAX] {
        let e = l.step(&[0.1, 0.2], bad, false, false, &mut act).unwrap_err();
        assert_eq!(e.kind, ErrorKind::NonFinite, "reward {bad}");
        assert!(e.message.contains("reward") && e.message.contains("32-bit"), "{}", e.message);
        let e = l.step(&[0.1, bad], 0.0, false, false, &mut act).unwrap_err();
        assert_eq!(e.kind, ErrorKind::NonFinite, "observation {bad}");
        assert!(e.message.contains("observation[1]"), "{}", e.message);
        assert_eq!(tfms3::checkpoint::to_bytes(&l), before, "a refused call changes nothing");
    }
    // f32::MAX itself is finite and accepted.
    l.step(&[0.1, 0.2], f32::MAX as f64, false, false, &mut act).unwrap();
}

#[test]
fn bounds_must_be_finite_as_f32_and_so_must_their_span() {
    for (lo, hi) in [(-1e39, 1.0), (-1.0, 1e308), (-3e38, 3e38)] {
        let e = Learner::new(&cfg("td3"), 2, 1, &[lo], &[hi]).err().expect("refused");
        assert_eq!(e.kind, ErrorKind::NonFinite, "[{lo}, {hi}]: {}", e.message);
    }
    assert!(Learner::new(&cfg("td3"), 2, 1, &[-1e38], &[1e38]).is_ok());
}

#[test]
fn a_huge_reward_from_an_env_in_library_driven_training_is_named_at_once() {
    // The C boundary checks env callbacks; here the Rust env gives 1e300 at step 17: the
    // error names the reward (not a NaN observation 17 steps later).
    let mut l = Learner::new(&cfg("td3"), 2, 1, &[-1.0], &[1.0]).unwrap();
    let mut env = Plant { reward: 1e300, at: 17, n: 0 };
    let mut on_ep = |_: &EpisodeInfo| true;
    let e = l.train(&mut env, 100, &mut on_ep).unwrap_err();
    assert_eq!(e.kind, ErrorKind::NonFinite);
    assert!(e.message.contains("reward"), "{}", e.message);
    assert_eq!(l.stats().env_steps, 16);
}

#[test]
fn a_round_whose_log_cannot_be_written_changes_nothing_but_its_steps() {
    let mut l = Learner::new(&cfg("random"), 2, 1, &[-1.0], &[1.0]).unwrap();
    let mut env = Plant { reward: 0.0, at: u64::MAX, n: 0 };
    let mut on_ep = |_: &EpisodeInfo| true;
    // Co-simulation steps up to the due round, then the round with an unwritable log.
    let mut act = [0.0];
    let mut obs = [0.0; 2];
    env.reset(0, &mut obs).unwrap();
    l.step(&obs, 0.0, false, false, &mut act).unwrap();
    while !l.search_due() {
        let out = env.step(&act, &mut obs).unwrap();
        if l.step(&obs, out.reward, out.terminated, out.truncated, &mut act).unwrap().is_some() {
            env.reset(0, &mut obs).unwrap();
            l.step(&obs, 0.0, false, false, &mut act).unwrap();
        }
    }
    l.search.log_path = Some("/nonexistent-dir/search.jsonl".into());
    let actor = l.agent.td3.actor.clone();
    let rng = l.search.rng.clone();
    let mut copy = Plant { reward: 0.0, at: u64::MAX, n: 0 };
    let e = l.search_round(&mut copy).unwrap_err();
    assert_eq!(e.kind, ErrorKind::Io, "{}", e.message);
    assert_eq!(l.agent.td3.actor, actor, "theta* not applied");
    assert_eq!(l.stats().search_rounds, 0);
    assert_eq!(l.search.rng, rng);
    assert_eq!(l.stats().search_env_steps, (3 + 2) * 10, "the steps it spent stay counted");
    // With a writable log the same round runs.
    l.search.log_path = None;
    l.search_round(&mut copy).unwrap();
    assert_eq!(l.stats().search_rounds, 1);
    let _ = l.train(&mut env, 10, &mut on_ep);
}

#[test]
fn a_non_finite_state_is_never_saved() {
    let mut l = Learner::new(&cfg("td3"), 2, 1, &[-1.0], &[1.0]).unwrap();
    let p = std::env::temp_dir().join(format!("tfms3_poisoned_{}.tfms3", std::process::id()));
    let _ = std::fs::remove_file(&p);
    l.agent.td3.critic[3] = f32::NAN;
    let e = tfms3::checkpoint::save(&l, &p).unwrap_err();
    assert_eq!(e.kind, ErrorKind::NonFinite);
    assert!(e.message.contains("critic[3]"), "{}", e.message);
    assert!(!p.exists());
}

/// A learner of `variant` after 120 steps on the plant (past start_steps: updates done).
fn trained_120(variant: &str) -> Learner {
    let mut l = Learner::new(&cfg(variant), 2, 1, &[-1.0], &[1.0]).unwrap();
    let mut env = Plant { reward: 0.0, at: u64::MAX, n: 0 };
    let mut on_ep = |_: &EpisodeInfo| true;
    l.train(&mut env, 120, &mut on_ep).unwrap();
    l
}

/// `l`'s checkpoint payload in a valid file frame (magic, version, length, CRC), so that a
/// test can change the learner's values and get a file that only the semantic checks refuse.
fn frame(l: &Learner) -> Vec<u8> {
    let payload = tfms3::checkpoint::to_bytes(l);
    let mut f = b"TFMS3CKP".to_vec();
    f.extend_from_slice(&4u32.to_le_bytes());
    f.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    f.extend_from_slice(&payload);
    f.extend_from_slice(&crc32fast::hash(&payload).to_le_bytes());
    f
}

/// Checkpoints are validated for their values, not only their bytes: each hostile case below
/// has a valid framing and checksum and is refused as corrupt, naming what is wrong.
#[test]
fn hostile_checkpoint_values_are_refused() {
    let l = trained_120("td3");
    assert!(tfms3::checkpoint::parse_file(&frame(&l)).is_ok());
    type Poison = Box<dyn Fn(&mut Learner)>;
    let cases: Vec<(&str, Poison)> = vec![
        ("actor[", Box::new(|l| l.agent.td3.actor[0] = f32::NAN)),
        ("critic target[", Box::new(|l| l.agent.td3.critic_target[5] = f32::INFINITY)),
        ("learning rate", Box::new(|l| l.agent.td3.actor_opt.lr = f64::NAN)),
        ("learning rate", Box::new(|l| l.agent.td3.critic_opt.lr = 1e30)),
        ("negative", Box::new(|l| l.agent.td3.critic_opt.v[2] = -1.0)),
        ("Adam step counts", Box::new(|l| l.agent.td3.actor_opt.t = u64::MAX)),
        ("step counters", Box::new(|l| l.agent.stats.env_steps = u64::MAX)),
        ("update counters", Box::new(|l| l.agent.stats.actor_updates = l.agent.stats.updates + 1)),
        ("rewards[", Box::new(|l| l.agent.buffer.reward[3] = f32::NAN)),
        ("not_done[", Box::new(|l| l.agent.buffer.not_done[1] = 0.5)),
        ("episode", Box::new(|l| l.agent.stats.last_episode_return = f64::INFINITY)),
    ];
    for (what, poison) in cases {
        let mut bad = tfms3::checkpoint::from_bytes(&tfms3::checkpoint::to_bytes(&l)).unwrap();
        poison(&mut bad);
        let e = tfms3::checkpoint::parse_file(&frame(&bad)).err().unwrap_or_else(|| panic!("{what}: accepted"));
        assert_eq!(e.kind, ErrorKind::CorruptFile, "{what}: {}", e.message);
        assert!(e.message.contains(what), "{what}: {}", e.message);
    }
}

/// Found by `make fuzz-long` (fuzz/run.sh): a checkpoint whose gradient history claimed
/// 2^64 - 1 pushes loaded, and the next actor update overflowed the count. The history is
/// offered one snapshot per actor update, so more pushes than actor updates is refused.
#[test]
fn a_gradient_history_with_more_pushes_than_actor_updates_is_refused() {
    let mut l = trained_120("tfms3");
    assert!(tfms3::checkpoint::parse_file(&frame(&l)).is_ok());
    let updates = l.agent.stats.actor_updates;
    let h = l.search.grad_history.as_mut().expect("tfms3 keeps a gradient history");
    assert!(updates > 0 && h.pushes() == updates, "{} pushes, {updates} actor updates", h.pushes());
    let zeros = vec![0f32; h.dim()];
    h.push(&zeros).unwrap();
    let e = tfms3::checkpoint::parse_file(&frame(&l)).err().expect("refused");
    assert_eq!(e.kind, ErrorKind::CorruptFile, "{}", e.message);
    assert!(e.message.contains("gradient history") && e.message.contains("actor updates"), "{}", e.message);
}

#[test]
fn only_regular_files_are_loaded() {
    let dir = std::env::temp_dir().join(format!("tfms3_reg_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let fifo = dir.join("fifo");
    let c = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
    // SAFETY: mkfifo reads a NUL-terminated path.
    assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
    for (p, kind) in [(&dir, "a directory"), (&fifo, "a FIFO"), (&std::path::PathBuf::from("/dev/zero"), "a device")] {
        let e = tfms3::checkpoint::load(p).err().expect("refused");
        assert_eq!(e.kind, ErrorKind::InvalidArgument, "{}", e.message);
        assert!(e.message.contains(kind), "{}", e.message);
    }
    assert_eq!(tfms3::checkpoint::load(&dir.join("missing")).err().unwrap().kind, ErrorKind::NotFound);
    let e = tabpfn_v2::weights::resolve_model_path_with(Some(&fifo), &|_| None).unwrap_err();
    assert!(e.to_string().contains("not a regular file"), "{e}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn config_text_is_parsed_strictly() {
    let mut c = Config::default();
    for (k, v, what) in [
        ("hidden_sizes", "256,,256", "empty width"),
        ("hidden_sizes", "16 x 16", "not a non-negative integer"),
        ("hidden_sizes", "64,", "empty width"),
        ("batch_size", "4_2", "thousands separator"),
        ("tau", "1e-400", "underflows"),
        ("lr_actor", "3e-320", "underflows"),
    ] {
        let before = c.clone();
        let e = c.set(k, v).unwrap_err();
        assert!(e.message.contains(what) && e.message.contains(k), "{k}={v}: {}", e.message);
        assert_eq!(c, before, "a failed set changes nothing");
    }
    for (k, v) in [("hidden_sizes", "64, 32"), ("buffer_size", "1_000_000"), ("tau", "0"), ("tau", "0.0e5"), ("start_steps", "1e4")] {
        c.set(k, v).unwrap_or_else(|e| panic!("{k}={v}: {}", e.message));
    }
    assert_eq!(c.hidden_sizes, vec![64, 32]);
    assert_eq!(c.buffer_size, 1_000_000);
}

#[test]
fn temporary_files_of_dead_saves_are_swept_and_failed_saves_leave_none() {
    let l = Learner::new(&cfg("td3"), 2, 1, &[-1.0], &[1.0]).unwrap();
    let dir = std::env::temp_dir().join(format!("tfms3_tmp_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let stale = dir.join(".a.tfms3.tmp.999999999"); // no such process
    std::fs::write(&stale, b"half a checkpoint").unwrap();
    let other = dir.join(".b.tfms3.tmp.999999999"); // another checkpoint's: left alone
    std::fs::write(&other, b"x").unwrap();
    tfms3::checkpoint::save(&l, &dir.join("a.tfms3")).unwrap();
    assert!(!stale.exists() && other.exists());
    let names: Vec<String> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into()).collect();
    assert_eq!(names.len(), 2, "{names:?}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn training_that_fails_midway_equals_training_that_stopped_just_before() {
    // tfms3_train's promise: a failing env step is not stored and the agent keeps the steps
    // before it. As bytes: the agent that failed at step k + 1 saves exactly what an agent
    // that trained k steps saves (exploration noise drawn for the failed step included), in
    // the random-action phase and in the update phase, for a bad reward and a failing env.
    struct Failing(Plant);
    impl Env for Failing {
        fn obs_dim(&self) -> usize {
            2
        }
        fn act_dim(&self) -> usize {
            1
        }
        fn reset(&mut self, s: u64, obs: &mut [f64]) -> Result<()> {
            self.0.reset(s, obs)
        }
        fn step(&mut self, a: &[f64], obs: &mut [f64]) -> Result<StepOut> {
            if self.0.n + 1 == self.0.at {
                return Err(tfms3::Error::new(ErrorKind::CallbackFailed, "env step failed"));
            }
            self.0.step(a, obs)
        }
    }
    let mut on_ep = |_: &EpisodeInfo| true;
    for at in [17u64, 73] {
        let mut clean = Learner::new(&cfg("td3"), 2, 1, &[-1.0], &[1.0]).unwrap();
        clean.train(&mut Plant { reward: 0.0, at: u64::MAX, n: 0 }, at - 1, &mut on_ep).unwrap();
        let want = tfms3::checkpoint::to_bytes(&clean);

        let mut l = Learner::new(&cfg("td3"), 2, 1, &[-1.0], &[1.0]).unwrap();
        let e = l.train(&mut Plant { reward: f64::NAN, at, n: 0 }, 100, &mut on_ep).unwrap_err();
        assert_eq!(e.kind, ErrorKind::NonFinite);
        assert!(tfms3::checkpoint::to_bytes(&l) == want, "bad reward at step {at}: state differs from {} clean steps", at - 1);

        let mut l = Learner::new(&cfg("td3"), 2, 1, &[-1.0], &[1.0]).unwrap();
        let e = l.train(&mut Failing(Plant { reward: 0.0, at, n: 0 }), 100, &mut on_ep).unwrap_err();
        assert_eq!(e.kind, ErrorKind::CallbackFailed, "{}", e.message);
        assert!(tfms3::checkpoint::to_bytes(&l) == want, "env failure at step {at}: state differs from {} clean steps", at - 1);
    }
}

/// Issue 33: counters at 2^64 - 1 (search_rounds, the episode length, episodes_started)
/// loaded, and the next increment overflowed; a NaN actor gradient (the search's next
/// snapshot) loaded too. Each counter is bounded by what the rest of the file allows.
#[test]
fn counters_beyond_what_the_steps_allow_are_refused() {
    let mut l = trained_120("tfms3");
    let mut on_ep = |_: &EpisodeInfo| true;
    l.train(&mut Plant { reward: 0.0, at: u64::MAX, n: 120 }, 5, &mut on_ep).unwrap(); // mid-episode
    type Poison = Box<dyn Fn(&mut Learner)>;
    let cases: Vec<(&str, Poison)> = vec![
        ("search_rounds", Box::new(|l| l.agent.stats.search_rounds = u64::MAX)),
        ("last episode length", Box::new(|l| l.agent.stats.last_episode_length = u64::MAX)),
        ("episodes_started", Box::new(|l| l.agent.episodes_started = u64::MAX)),
        ("diagnostic_env_steps", Box::new(|l| l.agent.stats.diagnostic_env_steps = u64::MAX)),
        ("holdout_env_steps", Box::new(|l| l.agent.stats.holdout_env_steps = u64::MAX)),
        ("episode in progress length", Box::new(|l| l.agent.episode.as_mut().unwrap().len = u64::MAX)),
        ("actor gradient[", Box::new(|l| l.agent.td3.actor_grad[4] = f32::NAN)),
    ];
    assert!(l.agent.episode.is_some());
    // A NaN in the gradient history (its block: magic, dim, window, stride, pushes, len, values).
    let payload = tfms3::checkpoint::to_bytes(&l);
    let at = payload.windows(4).position(|w| w == b"TGH1").expect("a gradient history block") + 4 + 8 + 8 + 4 + 8 + 8;
    let mut bad = payload.clone();
    bad[at..at + 4].copy_from_slice(&f32::NAN.to_le_bytes());
    let e = tfms3::checkpoint::from_bytes(&bad).err().expect("a NaN gradient snapshot is refused");
    assert!(e.message.contains("gradient history") && e.message.contains("not finite"), "{}", e.message);
    for (what, poison) in cases {
        let mut bad = tfms3::checkpoint::from_bytes(&tfms3::checkpoint::to_bytes(&l)).unwrap();
        poison(&mut bad);
        let e = tfms3::checkpoint::parse_file(&frame(&bad)).err().unwrap_or_else(|| panic!("{what}: accepted"));
        assert_eq!(e.kind, ErrorKind::CorruptFile, "{what}: {}", e.message);
        assert!(e.message.contains(what), "{what}: {}", e.message);
    }
}
