//! Search rollouts on several env instances at once (`Learner::search_round_parallel`,
//! `train_parallel`, the C ABI's `tfms3_search_round_parallel`): every round, candidate and
//! counter bit-identical to the one-env round, the work really spread over library threads,
//! failures reported as in order, bad arguments refused.

use std::collections::HashSet;
use std::ffi::c_void;
use std::sync::{Arc, Mutex};
use std::thread::ThreadId;
use tfms3::env::{Env, StepOut};
use tfms3::{Config, EpisodeInfo, ErrorKind, Learner, Result};

/// A 25-step point-mass task whose start and dynamics noise come from the reset seed alone:
/// x' = 0.9 x + 0.2 a + noise(seed, t), reward = -|x - (0.5, -0.3, 0.1)|^2 - 0.01 |a|^2.
struct Drift {
    x: [f64; 3],
    seed: u64,
    t: u64,
    /// Threads this instance was stepped on (shared with the test).
    threads: Arc<Mutex<HashSet<ThreadId>>>,
    /// Fail the reset of every seed divisible by this (armed when set).
    fail_seed_mod: Option<u64>,
}

fn noise(seed: u64, t: u64, i: u64) -> f64 {
    let mut z = seed ^ (t.wrapping_mul(0x9E37_79B9_7F4A_7C15)) ^ (i << 56);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64 - 0.5
}

impl Env for Drift {
    fn obs_dim(&self) -> usize {
        3
    }
    fn act_dim(&self) -> usize {
        2
    }
    fn reset(&mut self, seed: u64, obs: &mut [f64]) -> Result<()> {
        self.threads.lock().unwrap().insert(std::thread::current().id());
        if let Some(m) = self.fail_seed_mod {
            if seed.is_multiple_of(m) {
                return Err(tfms3::Error::callback(format!("env reset callback failed for seed {seed}")));
            }
        }
        self.seed = seed;
        self.t = 0;
        for (i, x) in self.x.iter_mut().enumerate() {
            *x = noise(seed, 0, i as u64);
        }
        obs.copy_from_slice(&self.x);
        Ok(())
    }
    fn step(&mut self, a: &[f64], obs: &mut [f64]) -> Result<StepOut> {
        self.t += 1;
        let push = [a[0], a[1], a[0] - a[1]];
        let target = [0.5, -0.3, 0.1];
        let mut r = -0.01 * (a[0] * a[0] + a[1] * a[1]);
        for i in 0..3 {
            self.x[i] = 0.9 * self.x[i] + 0.2 * push[i] + 0.05 * noise(self.seed, self.t, i as u64);
            r -= (self.x[i] - target[i]).powi(2);
        }
        obs.copy_from_slice(&self.x);
        Ok(StepOut { reward: r, terminated: false, truncated: self.t == 25 })
    }
}

fn drift(threads: &Arc<Mutex<HashSet<ThreadId>>>) -> Drift {
    Drift { x: [0.0; 3], seed: 0, t: 0, threads: threads.clone(), fail_seed_mod: None }
}

fn cfg(variant: &str) -> Config {
    let mut c = Config::default();
    for (k, v) in pairs(variant) {
        c.set(k, &v).unwrap();
    }
    c
}

fn pairs(variant: &str) -> Vec<(&'static str, String)> {
    let mut kv = vec![("variant", variant.to_string())];
    kv.extend(
        [
            ("surrogate", "gp"),
            ("hidden_sizes", "16,16"),
            ("start_steps", "100"),
            ("batch_size", "32"),
            ("search_start", "400"),
            ("search_period", "300"),
            ("grad_window", "16"),
            ("subspace_rank", "4"),
            ("context_size", "6"),
            ("inner_iters", "3"),
            ("candidates", "64"),
            ("episodes_per_candidate", "2"),
            ("holdout_episodes", "3"),
            ("diag_every", "1"),
            ("diag_pool", "9"),
            ("diag_episodes", "2"),
        ]
        .iter()
        .map(|&(k, v)| (k, v.to_string())),
    );
    if variant == "random" {
        // The pool diagnostic needs screened candidates.
        kv.push(("diag_every", "0".into()));
    }
    kv
}

/// A fresh folder for one test's logs.
fn tempdir(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("tfms3_parallel_{name}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn learner(c: &Config, dir: &std::path::Path, name: &str) -> Learner {
    let mut l = Learner::new(c, 3, 2, &[-1.0, -1.0], &[1.0, 1.0]).unwrap();
    l.search.log_path = Some(dir.join(name));
    l
}

/// A round's log line without its timings (the only fields that may differ).
fn untimed(line: &str) -> String {
    let mut s = line.to_string();
    for key in ["\"time_s\":{", "\"wall_s\":"] {
        while let Some(i) = s.find(key) {
            let rest = &s[i + key.len()..];
            let end = if key.ends_with('{') { rest.find('}').unwrap() + 1 } else { rest.find([',', '}']).unwrap() };
            s.replace_range(i..i + key.len() + end, "");
        }
    }
    s
}

fn log_lines(path: &std::path::Path) -> Vec<String> {
    std::fs::read_to_string(path).unwrap().lines().map(untimed).collect()
}

/// Library-driven training over three rounds, on one env and on 1, 3 and 4 instances: the
/// same actor, buffer, counters and round logs (candidates, predictions, returns, held-out and
/// pool diagnostic) to the bit; with 4 instances the rollouts ran on library threads.
#[test]
fn parallel_training_is_bit_identical_to_one_env() {
    let dir = tempdir("identical");
    for (variant, common) in [("tfms3", "true"), ("oneshot", "false"), ("random", "true")] {
        let mut c = cfg(variant);
        c.set("common_seed", common).unwrap();
        c.set("search_to_replay", "true").unwrap();
        let threads = Arc::new(Mutex::new(HashSet::new()));
        let mut on_ep = |_: &EpisodeInfo| true;
        let mut one = learner(&c, &dir, &format!("{variant}-one.jsonl"));
        one.train(&mut drift(&threads), 1000, &mut on_ep).unwrap();
        assert_eq!(one.stats().search_rounds, 3, "{variant}"); // at 400, 700, 1000
        for n in [1usize, 3, 4] {
            let seen = Arc::new(Mutex::new(HashSet::new()));
            let mut par = learner(&c, &dir, &format!("{variant}-{n}.jsonl"));
            let mut insts: Vec<Drift> = (0..n).map(|_| drift(&seen)).collect();
            let mut views: Vec<&mut (dyn Env + Send)> = insts.iter_mut().map(|e| e as &mut (dyn Env + Send)).collect();
            par.train_parallel(&mut drift(&threads), &mut views, 1000, &mut on_ep).unwrap();
            assert_eq!(par.agent.td3.actor, one.agent.td3.actor, "{variant}, {n} envs");
            assert_eq!(par.agent.td3.critic, one.agent.td3.critic, "{variant}, {n} envs");
            assert_eq!(par.stats(), one.stats(), "{variant}, {n} envs");
            assert_eq!(par.agent.buffer.len(), one.agent.buffer.len());
            assert_eq!(
                log_lines(&dir.join(format!("{variant}-{n}.jsonl"))),
                log_lines(&dir.join(format!("{variant}-one.jsonl"))),
                "{variant}, {n} envs"
            );
            let seen = seen.lock().unwrap();
            if n > 1 {
                assert!(seen.len() > 1, "{variant}: {n} instances ran on {} thread(s)", seen.len());
                assert!(!seen.contains(&std::thread::current().id()), "rollouts run on the library's threads");
            }
        }
    }
}

/// A round whose rollouts fail: the same error as on one env (the first failing rollout in
/// the sequential order), the actor and the search RNG unchanged, so the next round (with
/// the failure gone) is again identical.
#[test]
fn a_failing_parallel_round_fails_as_the_sequential_one() {
    let dir = tempdir("failing");
    let mut c = cfg("tfms3");
    c.set("search_start", "100000").unwrap(); // rounds on request only
    let threads = Arc::new(Mutex::new(HashSet::new()));
    let mut on_ep = |_: &EpisodeInfo| true;
    let mut one = learner(&c, &dir, "one.jsonl");
    one.train(&mut drift(&threads), 600, &mut on_ep).unwrap();
    let mut par = learner(&c, &dir, "par.jsonl");
    par.train(&mut drift(&threads), 600, &mut on_ep).unwrap();
    let actor = one.agent.td3.actor.clone();
    let mut failing = drift(&threads);
    failing.fail_seed_mod = Some(3);
    let e1 = one.search_round(&mut failing).unwrap_err();
    let mut insts: Vec<Drift> = (0..4).map(|_| Drift { fail_seed_mod: Some(3), ..drift(&threads) }).collect();
    let mut views: Vec<&mut (dyn Env + Send)> = insts.iter_mut().map(|e| e as &mut (dyn Env + Send)).collect();
    let e4 = par.search_round_parallel(&mut views).unwrap_err();
    assert_eq!(e1.kind, ErrorKind::CallbackFailed);
    assert_eq!((e4.kind, &e4.message), (e1.kind, &e1.message));
    assert_eq!(par.agent.td3.actor, actor);
    assert_eq!(one.agent.td3.actor, actor);
    assert_eq!(one.stats().search_rounds, 0);
    assert_eq!(par.stats().search_rounds, 0);
    // Working envs: the rounds agree again (the failed round moved no RNG).
    let r1 = one.search_round(&mut drift(&threads)).unwrap();
    let mut insts: Vec<Drift> = (0..4).map(|_| drift(&threads)).collect();
    let mut views: Vec<&mut (dyn Env + Send)> = insts.iter_mut().map(|e| e as &mut (dyn Env + Send)).collect();
    let r4 = par.search_round_parallel(&mut views).unwrap();
    assert_eq!(r4.context_y, r1.context_y);
    assert_eq!(r4.theta_star, r1.theta_star);
    assert_eq!(par.agent.td3.actor, one.agent.td3.actor);
}

#[test]
fn parallel_calls_refuse_what_cannot_work() {
    let dir = tempdir("refuse");
    let c = cfg("random");
    let mut l = learner(&c, &dir, "x.jsonl");
    let mut none: Vec<&mut (dyn Env + Send)> = Vec::new();
    assert_eq!(l.search_round_parallel(&mut none).unwrap_err().kind, ErrorKind::InvalidArgument);
    let threads = Arc::new(Mutex::new(HashSet::new()));
    let mut e = drift(&threads);
    let mut on_ep = |_: &EpisodeInfo| true;
    assert_eq!(l.train_parallel(&mut drift(&threads), &mut none, 10, &mut on_ep).unwrap_err().kind, ErrorKind::InvalidArgument);
    // An instance of another shape is refused (before any step), a streaming run does not
    // use the search envs: the same run as `train`.
    struct Wide;
    impl Env for Wide {
        fn obs_dim(&self) -> usize {
            4
        }
        fn act_dim(&self) -> usize {
            2
        }
        fn reset(&mut self, _: u64, _: &mut [f64]) -> Result<()> {
            unreachable!()
        }
        fn step(&mut self, _: &[f64], _: &mut [f64]) -> Result<StepOut> {
            unreachable!()
        }
    }
    let mut wide = Wide;
    let mut views: Vec<&mut (dyn Env + Send)> = vec![&mut e, &mut wide];
    assert_eq!(
        l.train_parallel(&mut drift(&threads), &mut views, 10, &mut on_ep).unwrap_err().kind,
        ErrorKind::DimensionMismatch
    );
    assert_eq!(l.stats().env_steps, 0);
    let mut s = cfg("random");
    s.set("holdout_episodes", "0").unwrap();
    s.set("search_mode", "stream").unwrap();
    let mut st = learner(&s, &dir, "y.jsonl");
    let mut plain = learner(&s, &dir, "z.jsonl");
    let mut views: Vec<&mut (dyn Env + Send)> = vec![&mut e];
    st.train_parallel(&mut drift(&threads), &mut views, 800, &mut on_ep).unwrap();
    plain.train(&mut drift(&threads), 800, &mut on_ep).unwrap();
    assert!(st.stats().search_rounds > 0);
    assert_eq!(st.stats(), plain.stats());
    assert_eq!(st.agent.td3.actor, plain.agent.td3.actor);
}

// ---- the C ABI -------------------------------------------------------------------------

use tfms3::ffi::agent::*;
use tfms3::ffi::config::*;
use tfms3::ffi::env::*;
use tfms3::ffi::search::*;
use tfms3::ffi::tfms3_last_error_message;
use tfms3::ffi::tfms3_status;

struct CDrift(Drift);

unsafe extern "C" fn c_reset(user: *mut c_void, seed: u64, obs: *mut f64) -> i32 {
    let e = &mut *(user as *mut CDrift);
    match e.0.reset(seed, std::slice::from_raw_parts_mut(obs, 3)) {
        Ok(()) => 0,
        Err(_) => 1,
    }
}

unsafe extern "C" fn c_step(
    user: *mut c_void,
    a: *const f64,
    obs: *mut f64,
    r: *mut f64,
    term: *mut bool,
    trunc: *mut bool,
) -> i32 {
    let e = &mut *(user as *mut CDrift);
    match e.0.step(std::slice::from_raw_parts(a, 2), std::slice::from_raw_parts_mut(obs, 3)) {
        Ok(o) => {
            *r = o.reward;
            *term = o.terminated;
            *trunc = o.truncated;
            0
        }
        Err(_) => 1,
    }
}

fn c_env(inst: &mut CDrift) -> tfms3_env {
    tfms3_env {
        user: inst as *mut CDrift as *mut c_void,
        obs_dim: 3,
        act_dim: 2,
        act_low: std::ptr::null(),
        act_high: std::ptr::null(),
        reset: Some(c_reset),
        step: Some(c_step),
    }
}

unsafe fn c_agent(kv: &[(&str, String)]) -> *mut tfms3_agent {
    let mut cfg = std::ptr::null_mut();
    assert_eq!(tfms3_config_new(&mut cfg), tfms3_status::TFMS3_OK);
    for (k, v) in kv {
        let (k, v) = (std::ffi::CString::new(*k).unwrap(), std::ffi::CString::new(v.as_str()).unwrap());
        assert_eq!(tfms3_config_set(cfg, k.as_ptr(), v.as_ptr()), tfms3_status::TFMS3_OK);
    }
    let (lo, hi) = ([-1.0f64; 2], [1.0f64; 2]);
    let mut a = std::ptr::null_mut();
    assert_eq!(tfms3_agent_new(cfg, 3, 2, lo.as_ptr(), hi.as_ptr(), &mut a), tfms3_status::TFMS3_OK);
    tfms3_config_free(cfg);
    a
}

#[test]
fn c_abi_parallel_round_equals_the_sequential_one_and_checks_its_arguments() {
    let mut kv = pairs("tfms3");
    kv.push(("search_start", "100000".into()));
    let threads = Arc::new(Mutex::new(HashSet::new()));
    unsafe {
        let (a1, a4) = (c_agent(&kv), c_agent(&kv));
        let mut train = CDrift(drift(&threads));
        let te = c_env(&mut train);
        for a in [a1, a4] {
            assert_eq!(tfms3_train(a, &te, 600, None, std::ptr::null_mut()), tfms3_status::TFMS3_OK);
        }
        let mut r1 = tfms3_search_result::default();
        assert_eq!(tfms3_search_round(a1, &te, &mut r1), tfms3_status::TFMS3_OK);
        let mut insts: Vec<CDrift> = (0..4).map(|_| CDrift(drift(&threads))).collect();
        let envs: Vec<tfms3_env> = insts.iter_mut().map(c_env).collect();
        // Refused before anything runs: NULL, n = 0, too many, a shared user pointer, and an
        // instance of another shape (named).
        let mut r4 = tfms3_search_result::default();
        assert_eq!(tfms3_search_round_parallel(a4, std::ptr::null(), 4, &mut r4), tfms3_status::TFMS3_NULL_POINTER);
        assert_eq!(tfms3_search_round_parallel(a4, envs.as_ptr(), 0, &mut r4), tfms3_status::TFMS3_INVALID_ARGUMENT);
        assert_eq!(tfms3_search_round_parallel(a4, envs.as_ptr(), 5000, &mut r4), tfms3_status::TFMS3_INVALID_ARGUMENT);
        let shared = [envs[0], envs[0]];
        assert_eq!(tfms3_search_round_parallel(a4, shared.as_ptr(), 2, &mut r4), tfms3_status::TFMS3_INVALID_ARGUMENT);
        let msg = std::ffi::CStr::from_ptr(tfms3_last_error_message()).to_string_lossy().into_owned();
        assert!(msg.contains("user pointer"), "{msg}");
        let mut odd = envs.clone();
        odd[2].obs_dim = 4;
        assert_eq!(tfms3_search_round_parallel(a4, odd.as_ptr(), 4, &mut r4), tfms3_status::TFMS3_DIMENSION_MISMATCH);
        let msg = std::ffi::CStr::from_ptr(tfms3_last_error_message()).to_string_lossy().into_owned();
        assert!(msg.contains("envs[2]"), "{msg}");
        assert_eq!(tfms3_search_round_parallel(a4, envs.as_ptr(), 4, &mut r4), tfms3_status::TFMS3_OK);
        assert_eq!(r4.best_return.to_bits(), r1.best_return.to_bits());
        assert_eq!(r4.base_return.to_bits(), r1.base_return.to_bits());
        assert_eq!(r4.holdout_best.to_bits(), r1.holdout_best.to_bits());
        assert_eq!((r4.rollouts, r4.env_steps, r4.rank), (r1.rollouts, r1.env_steps, r1.rank));
        let (mut s1, mut s4) = (tfms3_stats::default(), tfms3_stats::default());
        tfms3_agent_stats(a1, &mut s1);
        tfms3_agent_stats(a4, &mut s4);
        assert_eq!(format!("{s1:?}"), format!("{s4:?}"));
        tfms3_agent_free(a1);
        tfms3_agent_free(a4);
    }
}
