//! Issue 33 ("hardening, round two"): every path the library opens is checked like the
//! checkpoint loader checks (regular file or a new file in an existing directory; no FIFO,
//! device or directory; never a rename over one), numbers are refused rather than bent, and
//! loaders refuse what cannot be.

use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::Duration;
use tfms3::env::{Env, StepOut};
use tfms3::{Config, EpisodeInfo, ErrorKind, Learner, Result};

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
        Ok(StepOut { reward: -a[0] * a[0], terminated: false, truncated: self.n.is_multiple_of(10) })
    }
}

fn tmpdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("tfms3_hardening_{name}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn mkfifo(p: &Path) {
    let c = std::ffi::CString::new(p.to_str().unwrap()).unwrap();
    // SAFETY: mkfifo reads a NUL-terminated path.
    assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
}

fn is_fifo(p: &Path) -> bool {
    use std::os::unix::fs::FileTypeExt;
    std::fs::symlink_metadata(p).is_ok_and(|m| m.file_type().is_fifo())
}

/// Run `f` on a thread; a call that blocks (a FIFO opened) fails the test instead of hanging it.
fn within<T: Send + 'static>(secs: u64, what: &str, f: impl FnOnce() -> T + Send + 'static) -> T {
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        let _ = tx.send(f());
    });
    rx.recv_timeout(Duration::from_secs(secs)).unwrap_or_else(|_| panic!("{what}: still blocked after {secs} s"))
}

#[test]
fn a_save_never_replaces_a_fifo_a_device_or_a_directory() {
    let d = tmpdir("save");
    let fifo = d.join("fifo");
    mkfifo(&fifo);
    let sub = d.join("sub");
    std::fs::create_dir(&sub).unwrap();
    for (p, kind) in [(fifo.clone(), "a FIFO"), (PathBuf::from("/dev/null"), "a device"), (sub.clone(), "a directory")] {
        let e = within(20, "save", move || {
            let l = Learner::new(&cfg("td3"), 2, 1, &[-1.0], &[1.0]).unwrap();
            tfms3::checkpoint::save(&l, &p).unwrap_err()
        });
        assert_eq!(e.kind, ErrorKind::InvalidArgument, "{}", e.message);
        assert!(e.message.contains(kind), "{}", e.message);
    }
    assert!(is_fifo(&fifo), "the FIFO is still a FIFO");
    assert!(sub.is_dir());
    use std::os::unix::fs::FileTypeExt;
    assert!(std::fs::metadata("/dev/null").unwrap().file_type().is_char_device());
    // A missing folder is an error; nothing is left behind anywhere.
    let l = Learner::new(&cfg("td3"), 2, 1, &[-1.0], &[1.0]).unwrap();
    assert!(tfms3::checkpoint::save(&l, &d.join("missing/a.tfms3")).is_err());
    let names: Vec<String> = std::fs::read_dir(&d).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into()).collect();
    assert_eq!(names.len(), 2, "{names:?}");
    // A path longer than the OS allows is an error, not a shorter path.
    let long = d.join("x".repeat(300));
    let e = tfms3::checkpoint::save(&l, &long).unwrap_err();
    assert_eq!(e.kind, ErrorKind::Io, "{}", e.message);
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn a_search_log_on_a_fifo_is_refused_when_set_and_when_written() {
    let d = tmpdir("log");
    let fifo = d.join("search.jsonl");
    mkfifo(&fifo);
    // Through the C ABI: refused when set.
    let mut agent = std::ptr::null_mut();
    let mut cfg_h = std::ptr::null_mut();
    unsafe {
        use tfms3::ffi::{agent::*, config::*, search::*, tfms3_status};
        assert_eq!(tfms3_config_new(&mut cfg_h), tfms3_status::TFMS3_OK);
        assert_eq!(tfms3_agent_new(cfg_h, 2, 1, [-1.0].as_ptr(), [1.0].as_ptr(), &mut agent), tfms3_status::TFMS3_OK);
        tfms3_config_free(cfg_h);
        let p = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
        assert_eq!(tfms3_search_log_path(agent, p.as_ptr()), tfms3_status::TFMS3_INVALID_ARGUMENT);
        let p = std::ffi::CString::new(d.join("nodir/search.jsonl").to_str().unwrap()).unwrap();
        assert_ne!(tfms3_search_log_path(agent, p.as_ptr()), tfms3_status::TFMS3_OK);
        let p = std::ffi::CString::new(d.join("search2.jsonl").to_str().unwrap()).unwrap();
        assert_eq!(tfms3_search_log_path(agent, p.as_ptr()), tfms3_status::TFMS3_OK);
        tfms3_agent_free(agent);
    }
    // A path that became a FIFO after it was set: the round's end is an error, not a hang.
    let f2 = fifo.clone();
    let e = within(60, "a round logging to a FIFO", move || {
        let mut l = Learner::new(&cfg("random"), 2, 1, &[-1.0], &[1.0]).unwrap();
        l.search.log_path = Some(f2);
        let mut env = Plant { n: 0 };
        let mut on_ep = |_: &EpisodeInfo| true;
        l.train(&mut env, 400, &mut on_ep).unwrap_err()
    });
    assert_eq!(e.kind, ErrorKind::InvalidArgument, "{}", e.message);
    assert!(e.message.contains("FIFO"), "{}", e.message);
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn a_tabpfn_model_on_a_fifo_is_refused_without_blocking() {
    let d = tmpdir("tabpfn");
    let fifo = d.join("model.ckpt");
    mkfifo(&fifo);
    let f2 = fifo.clone();
    let e = within(20, "agent creation with tabpfn_model = FIFO", move || {
        let mut c = cfg("tfms3");
        c.set("surrogate", "tabpfn").unwrap();
        c.set("tabpfn_model", f2.to_str().unwrap()).unwrap();
        Learner::new(&c, 2, 1, &[-1.0], &[1.0]).err().expect("refused")
    });
    assert!(e.message.contains("FIFO") || e.message.contains("not a regular file"), "{}", e.message);
    std::fs::remove_dir_all(&d).ok();
}

/// The learner's full state (what a checkpoint holds), to compare before and after a call.
fn state(l: &Learner) -> Vec<u8> {
    tfms3::checkpoint::to_bytes(l)
}

/// A td3 learner past start_steps (updates running) on a 2-d observation.
fn stepping(variant: &str) -> (Learner, [f64; 1]) {
    let mut l = Learner::new(&cfg(variant), 2, 1, &[-1.0], &[1.0]).unwrap();
    let mut act = [0.0];
    l.step(&[0.1, 0.2], 0.0, false, false, &mut act).unwrap();
    for k in 0..120 {
        l.step(&[0.1 + 0.001 * k as f64, 0.2], -0.1, false, false, &mut act).unwrap();
    }
    assert!(l.stats().updates > 0);
    (l, act)
}

/// One transition with obs[0] = 3e38 (finite as f32, accepted): 1,867 of the next 2,000
/// tfms3_step calls returned OK with NaN actions. Now that call is refused, changing nothing,
/// and training goes on finite.
#[test]
fn an_observation_that_overflows_the_actor_is_refused_and_changes_nothing() {
    for hidden in ["16,16", "64,64,64"] {
        let mut c = cfg("td3");
        c.set("hidden_sizes", hidden).unwrap();
        let mut l = Learner::new(&c, 2, 1, &[-1.0], &[1.0]).unwrap();
        let mut act = [0.0];
        l.step(&[0.1, 0.2], 0.0, false, false, &mut act).unwrap();
        for k in 0..120 {
            l.step(&[0.1 + 0.001 * k as f64, 0.2], -0.1, false, false, &mut act).unwrap();
        }
        let before = state(&l);
        // Refused at the boundary, even where a saturated tanh gives a finite action: the
        // hidden activations (1e37) are what the critics' updates would overflow on.
        let e = l.step(&[3e38, -3e38], -0.1, false, false, &mut act).unwrap_err();
        assert_eq!(e.kind, ErrorKind::NonFinite, "{}", e.message);
        assert!(e.message.contains("3e38"), "{}", e.message);
        assert!(state(&l) == before, "a refused step changes nothing");
        // The next 2000 calls: every one OK with a finite action (nothing was stored).
        for k in 0..2000 {
            match l.step(&[0.1 + 1e-4 * k as f64, 0.2], -0.1, (k + 1) % 100 == 0, false, &mut act) {
                Ok(_) => assert!(act[0].is_finite()),
                Err(e) => panic!("{hidden}: step {k}: {}", e.message),
            }
        }
        l.check_state().unwrap();
    }
}

/// 100 rewards of 1e20 made the critic's Adam moments inf (every later save failed), and so
/// did one env reward of 3e38 inside train. Now an update that would is refused (NonFinite,
/// naming the reward), nothing changes, and the state stays finite: saves keep working.
#[test]
fn rewards_that_would_overflow_an_update_are_refused_and_the_state_stays_finite() {
    let (mut l, mut act) = stepping("td3");
    let mut refused = 0;
    for k in 0..100 {
        let before = state(&l);
        match l.step(&[0.1, 0.2 + 1e-3 * k as f64], 1e20, false, false, &mut act) {
            Ok(_) => assert!(act[0].is_finite()),
            Err(e) => {
                assert_eq!(e.kind, ErrorKind::NonFinite, "{}", e.message);
                assert!(e.message.contains("|reward| 1e20"), "{}", e.message);
                // Nothing changed but the removal of one stored 1e20 transition.
                let after = tfms3::checkpoint::from_bytes(&state(&l)).unwrap();
                let was = tfms3::checkpoint::from_bytes(&before).unwrap();
                assert_eq!(after.agent.td3.critic, was.agent.td3.critic);
                assert_eq!(after.stats(), was.stats());
                assert!(after.agent.buffer.len() + 1 >= was.agent.buffer.len());
                refused += 1;
            }
        }
        l.check_state().unwrap();
    }
    assert!(refused > 0, "1e20 rewards overflow the critic loss");
    let p = std::env::temp_dir().join(format!("tfms3_hardening_rewards_{}.tfms3", std::process::id()));
    tfms3::checkpoint::save(&l, &p).unwrap();
    std::fs::remove_file(&p).ok();

    // Library-driven: the env's reward of 3e38 stops train with NonFinite, the state finite.
    struct Huge(u64);
    impl Env for Huge {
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
            self.0 += 1;
            obs.copy_from_slice(&[0.1 + 0.01 * a[0], -0.1]);
            let reward = if self.0 >= 80 { 3e38 } else { -a[0] * a[0] };
            Ok(StepOut { reward, terminated: false, truncated: self.0.is_multiple_of(10) })
        }
    }
    let mut l = Learner::new(&cfg("td3"), 2, 1, &[-1.0], &[1.0]).unwrap();
    let mut on_ep = |_: &EpisodeInfo| true;
    let e = l.train(&mut Huge(0), 400, &mut on_ep).unwrap_err();
    assert_eq!(e.kind, ErrorKind::NonFinite, "{}", e.message);
    l.check_state().unwrap();
}

/// A checkpoint with absurd but finite weights (1e38, as flipped bytes with a recomputed CRC
/// give) loaded and went non-finite within 60 steps. Now every step is either OK with a finite
/// action or refused, and the state stays finite (it can always be saved).
#[test]
fn a_checkpoint_with_huge_weights_never_poisons_the_agent() {
    let (l, _) = stepping("td3");
    let mut bad = tfms3::checkpoint::from_bytes(&tfms3::checkpoint::to_bytes(&l)).unwrap();
    bad.agent.td3.critic[3] = 1e38;
    bad.agent.td3.actor[5] = -1e38;
    let mut l = tfms3::checkpoint::from_bytes(&tfms3::checkpoint::to_bytes(&bad)).unwrap();
    let mut act = [0.0];
    let (mut ok, mut refused) = (0, 0);
    for k in 0..200 {
        match l.step(&[0.1 + 1e-3 * k as f64, 0.2], -0.1, false, false, &mut act) {
            Ok(_) => {
                assert!(act[0].is_finite());
                ok += 1;
            }
            Err(e) => {
                assert_eq!(e.kind, ErrorKind::NonFinite, "{}", e.message);
                refused += 1;
            }
        }
        l.check_state().unwrap();
    }
    assert!(ok + refused == 200);
}

/// The property: random accepted extremes (observations and rewards up to +-3.4e38, one value
/// in 200) through
/// step, train and save. Never an OK with a non-finite action, a refused call changes
/// nothing, and the state stays finite (every save works).
#[test]
fn random_accepted_extremes_never_poison_step_train_or_save() {
    let mut rng = tfms3::rng::Rng::new(33);
    let extremes = [0.0, 1.0, -1.0, 1e3, -1e5, 1e10, -1e20, 1e30, 3e38, -3.4e38];
    let pick = |rng: &mut tfms3::rng::Rng| {
        if rng.uniform() < 0.995 {
            rng.normal()
        } else {
            extremes[(rng.uniform() * extremes.len() as f64) as usize % extremes.len()]
        }
    };
    let p = std::env::temp_dir().join(format!("tfms3_hardening_prop_{}.tfms3", std::process::id()));
    for variant in ["td3", "tfms3"] {
        let mut l = Learner::new(&cfg(variant), 2, 1, &[-1.0], &[1.0]).unwrap();
        let mut act = [0.0];
        let mut start = true;
        let (mut ok, mut refused) = (0, 0);
        for k in 0..1500u64 {
            let obs = [pick(&mut rng), pick(&mut rng)];
            let reward = if start { 0.0 } else { pick(&mut rng) };
            let trunc = !start && k % 25 == 0;
            let before = state(&l);
            match l.step(&obs, reward, false, trunc, &mut act) {
                Ok(done) => {
                    assert!(act[0].is_finite(), "OK with a non-finite action");
                    start = done.is_some();
                    ok += 1;
                }
                Err(e) => {
                    assert!(matches!(e.kind, ErrorKind::NonFinite | ErrorKind::InvalidState), "{}", e.message);
                    if e.kind == ErrorKind::NonFinite && !e.message.contains("removed from the replay buffer") {
                        assert!(state(&l) == before, "a refused step changes nothing: {}", e.message);
                    }
                    let was = tfms3::checkpoint::from_bytes(&before).unwrap();
                    assert_eq!(l.stats(), was.stats(), "a refused step counts nothing");
                    refused += 1;
                }
            }
            if l.search_due() {
                let _ = l.search_round(&mut Plant { n: 0 });
            }
            if k % 250 == 0 {
                tfms3::checkpoint::save(&l, &p).unwrap();
            }
        }
        l.check_state().unwrap();
        tfms3::checkpoint::save(&l, &p).unwrap();
        // Refused calls are rare (an extreme input, or an update that sampled one and removed it).
        assert!(ok > 1400 && refused > 0, "{variant}: {ok} ok, {refused} refused");
        // Library-driven training after all that still runs and stays finite: a refused update
        // stops it (NonFinite) having removed the transition, and training goes on when called again.
        let mut on_ep = |_: &EpisodeInfo| true;
        let mut tries = 0;
        while let Err(e) = l.train(&mut Plant { n: 0 }, 200, &mut on_ep) {
            assert_eq!(e.kind, ErrorKind::NonFinite, "{}", e.message);
            tries += 1;
            assert!(tries < 20, "training does not recover: {}", e.message);
        }
        l.check_state().unwrap();
    }
    std::fs::remove_file(&p).ok();
}

/// seed = 18446744073709551616 (2^64) was stored as 2^64 - 1: the float fallback of the
/// integer parser saturated. Integers beyond a key's range are refused, never bent (C,
/// Python and the CLIs all parse through here).
#[test]
fn integers_beyond_a_keys_range_are_refused_not_saturated() {
    let mut c = Config::default();
    for (k, v) in [
        ("seed", "18446744073709551616"),
        ("seed", "18446744073709551621"),
        ("seed", "1.8446744073709552e19"),
        ("start_steps", "1e30"),
        ("seed", "2.5"),
        ("seed", "1e-3"),
        ("stream_window", "9223372036854775807"),
    ] {
        let before = c.clone();
        let e = c.set(k, v).err().unwrap_or_else(|| panic!("{k}={v}: accepted as {}", c.get(k).unwrap()));
        assert_eq!(e.kind, ErrorKind::InvalidArgument, "{k}={v}");
        assert!(e.message.contains(k), "{k}={v}: {}", e.message);
        assert_eq!(c, before, "{k}={v}: a refused set changes nothing");
    }
    c.set("seed", "18446744073709551615").unwrap();
    assert_eq!(c.seed, u64::MAX);
    c.set("start_steps", "1e6").unwrap();
    assert_eq!(c.start_steps, 1_000_000);
    // Integral decimals are read from their digits, exactly (an f64 would round this one).
    c.set("seed", "9007199254740993.0").unwrap();
    assert_eq!(c.seed, 9_007_199_254_740_993);
    c.set("seed", "1.8446744073709551615e19").unwrap();
    assert_eq!(c.seed, u64::MAX);
    c.set("seed", "2.5e1").unwrap();
    assert_eq!(c.seed, 25);
}

/// tfms3_act (and evaluate's rollouts) returned OK with NaN actions for an observation that
/// overflows the actor.
#[test]
fn act_never_returns_a_non_finite_action_with_ok() {
    let mut c = cfg("td3");
    c.set("hidden_sizes", "64,64,64").unwrap();
    let mut l = Learner::new(&c, 2, 1, &[-1.0], &[1.0]).unwrap();
    let mut out = [0.0];
    for obs in [[3e38, -3e38], [3.4e38, 3.4e38], [-3e38, 1e38]] {
        match l.act(&obs, &mut out) {
            Ok(()) => assert!(out[0].is_finite(), "{obs:?}"),
            Err(e) => assert_eq!(e.kind, ErrorKind::NonFinite, "{}", e.message),
        }
    }
}
