//! The search round wired into the agent: schedule in both modes, budgets, applying theta*,
//! failures mid-round, checkpoints with the gradient history.

use tfms3::EpisodeInfo;
use tfms3::env::{Env, StepOut};
use tfms3::{Config, ErrorKind, Learner, Result};

/// One-step episodes: obs is a fixed vector per seed, reward = -||a - target||^2, so
/// J(theta) is a smooth function of the actor parameters.
struct Bandit {
    obs: [f64; 3],
    steps: u64,
    fail_at: Option<u64>,
    /// Whether the observation depends on the reset seed.
    seeded: bool,
}

impl Env for Bandit {
    fn obs_dim(&self) -> usize {
        3
    }
    fn act_dim(&self) -> usize {
        2
    }
    fn reset(&mut self, seed: u64, obs: &mut [f64]) -> Result<()> {
        let s = if self.seeded { (seed % 7) as f64 } else { 1.0 };
        self.obs = [0.1 * s, -0.05 * s, 0.3];
        obs.copy_from_slice(&self.obs);
        Ok(())
    }
    fn step(&mut self, a: &[f64], obs: &mut [f64]) -> Result<StepOut> {
        self.steps += 1;
        if self.fail_at == Some(self.steps) {
            return Err(tfms3::Error::callback("env step callback returned 1"));
        }
        obs.copy_from_slice(&self.obs);
        let r = -((a[0] - 0.5).powi(2) + (a[1] + 0.2).powi(2));
        Ok(StepOut { reward: r, terminated: false, truncated: true })
    }
}

fn cfg(variant: &str) -> Config {
    let mut c = Config::default();
    for (k, v) in [
        ("variant", variant),
        ("surrogate", "gp"),
        ("hidden_sizes", "16,16"),
        ("start_steps", "100"),
        ("batch_size", "32"),
        ("search_start", "400"),
        ("search_period", "300"),
        ("grad_window", "16"),
        ("subspace_rank", "4"),
        ("context_size", "6"),
        ("inner_iters", "4"),
        ("candidates", "64"),
        ("trust_radius", "0.5"),
        ("sample_sigma", "0.3"),
    ] {
        c.set(k, v).unwrap();
    }
    c
}

fn agent(c: &Config) -> Learner {
    Learner::new(c, 3, 2, &[-1.0, -1.0], &[1.0, 1.0]).unwrap()
}

fn bandit() -> Bandit {
    Bandit { obs: [0.0; 3], steps: 0, fail_at: None, seeded: true }
}

#[test]
fn schedule_fires_at_the_right_steps_library_driven() {
    let c = cfg("random");
    let mut a = agent(&c);
    let mut env = bandit();
    let mut at = Vec::new();
    let mut on_ep = |_: &EpisodeInfo| true;
    for _ in 0..1000 {
        let rounds = a.stats().search_rounds;
        a.train(&mut env, 1, &mut on_ep).unwrap();
        if a.stats().search_rounds > rounds {
            at.push(a.stats().env_steps);
        }
    }
    assert_eq!(at, vec![400, 700, 1000]);
    assert_eq!(a.stats().search_rounds, 3);
    assert_eq!(a.stats().env_steps, 1000);
    // 10 rollouts of one step each per round, counted apart from training steps.
    assert_eq!(a.stats().search_env_steps, 30);
}

#[test]
fn schedule_in_cosimulation_mode_and_search_before_snapshots() {
    let mut c = cfg("tfms3");
    c.set("search_start", "50").unwrap(); // before any actor update (start_steps = 100)
    let mut a = agent(&c);
    let mut env = bandit();
    let mut act = [0.0; 2];
    let mut due_at = Vec::new();
    let obs = [0.1, 0.2, 0.3];
    for i in 0..700u64 {
        a.step(&obs, 0.0, false, false, &mut act).unwrap();
        a.step(&obs, -0.1, false, true, &mut act).unwrap();
        if a.search_due() {
            due_at.push(a.stats().env_steps);
            let r = a.search_round(&mut env);
            if i < 100 {
                let e = r.unwrap_err();
                assert_eq!(e.kind, ErrorKind::InvalidState);
                assert!(e.message.contains("grad_window"), "{}", e.message);
                assert!(!a.search_due(), "an impossible round clears the due flag");
            } else {
                let r = r.unwrap();
                assert_eq!(r.rollouts, 10);
            }
        }
    }
    assert_eq!(due_at, vec![50, 350, 650]);
}

#[test]
fn variants_spend_exactly_their_budget_and_apply_theta_star() {
    for v in ["tfms3", "oneshot", "random"] {
        let c = cfg(v);
        let mut a = agent(&c);
        let mut env = bandit();
        env.seeded = false;
        let mut on_ep = |_: &EpisodeInfo| true;
        a.train(&mut env, 300, &mut on_ep).unwrap();
        let target = a.agent.td3.actor_target.clone();
        let m = a.agent.td3.actor_opt.m.clone();
        let before = a.agent.td3.actor.clone();
        let steps = env.steps;
        let r = a.search_round(&mut env).unwrap();
        assert_eq!(r.rollouts, 10, "{v}");
        assert_eq!(env.steps - steps, 10, "{v}: exactly the budget");
        assert_eq!(a.stats().search_env_steps, 10);
        let (best, y0, base) = (r.y_best.unwrap(), r.y0.unwrap(), r.base_return.unwrap());
        assert!(best >= y0 && y0 >= base, "{v}: {r:?}");
        assert_eq!(r.accepted, Some(true));
        // The actor took theta*; target and Adam moments are unchanged.
        assert_eq!(a.agent.td3.actor_target, target);
        assert_eq!(a.agent.td3.actor_opt.m, m);
        let mut probe = bandit();
        probe.seeded = false;
        let actor = a.agent.td3.actor.clone();
        let (j, _) = a.agent.rollout(&mut probe, &actor, 0).unwrap();
        assert!((j - best).abs() < 1e-9, "{v}: J(actor) {j} = best {best}");
        if best > base {
            assert_ne!(a.agent.td3.actor, before);
        }
    }
}

#[test]
fn guided_search_improves_on_the_center() {
    let c = cfg("tfms3");
    let mut a = agent(&c);
    let mut env = bandit();
    let mut on_ep = |_: &EpisodeInfo| true;
    a.train(&mut env, 300, &mut on_ep).unwrap();
    let mut gains = 0;
    for _ in 0..5 {
        let r = a.search_round(&mut env).unwrap();
        if r.y_best > r.base_return {
            gains += 1;
        }
    }
    assert!(gains >= 4, "rounds improving on the center: {gains}/5");
}

#[test]
fn failure_mid_round_leaves_the_agent_unchanged() {
    let c = cfg("tfms3");
    let mut a = agent(&c);
    let mut env = bandit();
    let mut on_ep = |_: &EpisodeInfo| true;
    a.train(&mut env, 300, &mut on_ep).unwrap();
    let actor = a.agent.td3.actor.clone();
    let rng = a.search.rng.clone();
    env.fail_at = Some(env.steps + 8);
    let e = a.search_round(&mut env).unwrap_err();
    assert_eq!(e.kind, ErrorKind::CallbackFailed);
    assert_eq!(a.agent.td3.actor, actor);
    assert_eq!(a.search.rng, rng);
    assert_eq!(a.stats().search_env_steps, 7, "the steps spent are counted");
    assert_eq!(a.stats().search_rounds, 0);
}

#[test]
fn holdout_and_validated_accept() {
    let mut c = cfg("random");
    c.set("accept", "validated").unwrap();
    // Without held-out episodes it cannot work: refused at creation, not at the first round.
    let e = Learner::new(&c, 3, 2, &[-1.0, -1.0], &[1.0, 1.0]).err().expect("refused");
    assert!(e.message.contains("holdout_episodes"), "{}", e.message);
    c.set("holdout_episodes", "5").unwrap();
    let mut a = agent(&c);
    let mut env = bandit();
    let mut on_ep = |_: &EpisodeInfo| true;
    a.train(&mut env, 300, &mut on_ep).unwrap();
    let before = a.agent.td3.actor.clone();
    let r = a.search_round(&mut env).unwrap();
    assert!(r.holdout_base.unwrap().is_finite() && r.holdout_best.unwrap().is_finite());
    assert_eq!(r.env_steps, 10 + 2 * 5);
    assert_eq!(r.accepted, Some(r.holdout_best > r.holdout_base));
    if r.accepted != Some(true) {
        assert_eq!(a.agent.td3.actor, before);
    }
}

#[test]
fn checkpoint_keeps_the_gradient_history() {
    let c = cfg("tfms3");
    let mut a = agent(&c);
    let mut env = bandit();
    let mut on_ep = |_: &EpisodeInfo| true;
    a.train(&mut env, 250, &mut on_ep).unwrap();
    let bytes = tfms3::checkpoint::to_bytes(&a);
    let b = tfms3::checkpoint::from_bytes(&bytes).unwrap();
    let (ha, hb) = (a.search.grad_history.as_ref().unwrap(), b.search.grad_history.as_ref().unwrap());
    assert_eq!(ha.len(), 16);
    assert_eq!(ha.to_matrix(), hb.to_matrix(), "same snapshots in the same order");
    assert_eq!(ha.pushes(), hb.pushes(), "same stride phase");

    // The diagnostic counter travels from format version 2, the held-out one from 3; older
    // files (without them) still load, with the missing counters at 0.
    let mut a2 = a;
    a2.agent.stats.diagnostic_env_steps = 1234;
    a2.agent.stats.holdout_env_steps = 5678;
    let dir = std::env::temp_dir().join(format!("tfms3_ckpt_v_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p3 = dir.join("v3.tfms3");
    tfms3::checkpoint::save(&a2, &p3).unwrap();
    let l3 = tfms3::checkpoint::load(&p3).unwrap();
    assert_eq!((l3.stats().diagnostic_env_steps, l3.stats().holdout_env_steps), (1234, 5678));
    let f = std::fs::read(&p3).unwrap();
    let framed = |version: u32, payload: &[u8]| {
        let mut v = b"TFMS3CKP".to_vec();
        v.extend_from_slice(&version.to_le_bytes());
        v.extend_from_slice(&(payload.len() as u64).to_le_bytes());
        v.extend_from_slice(payload);
        v.extend_from_slice(&crc32fast::hash(payload).to_le_bytes());
        v
    };
    // A version 3 payload: no stream-round byte; 2: no held-out counter either; 1: neither counter.
    let b3 = tfms3::checkpoint::parse_file(&framed(3, &f[20..f.len() - 4 - 1])).unwrap();
    assert_eq!((b3.stats().diagnostic_env_steps, b3.stats().holdout_env_steps), (1234, 5678));
    let b2 = tfms3::checkpoint::parse_file(&framed(2, &f[20..f.len() - 4 - 1 - 8])).unwrap();
    assert_eq!((b2.stats().diagnostic_env_steps, b2.stats().holdout_env_steps), (1234, 0));
    let mut v1 = framed(1, &f[20..f.len() - 4 - 1 - 16]);
    let b1 = tfms3::checkpoint::parse_file(&v1).unwrap();
    assert_eq!((b1.stats().diagnostic_env_steps, b1.stats().holdout_env_steps), (0, 0));
    assert_eq!(b1.agent.td3.actor, a2.agent.td3.actor);
    v1[8] = 6; // a version from the future is refused
    assert!(tfms3::checkpoint::parse_file(&v1).err().unwrap().message.contains("version 6"));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn tabpfn_surrogate_runs_a_round_from_a_checkpoint_path() {
    let mut c = cfg("tfms3");
    // The committed tiny random-weight checkpoint in the official format: this checks the
    // wiring (lookup, load, fit/predict through the Surrogate trait), not the model quality.
    let ckpt = concat!(env!("CARGO_MANIFEST_DIR"), "/crates/tabpfn/tests/golden/model/tiny.ckpt");
    c.set("surrogate", "tabpfn").unwrap();
    c.set("tabpfn_model", ckpt).unwrap();
    c.set("tabpfn_n_estimators", "2").unwrap();
    let mut a = agent(&c);
    let mut env = bandit();
    let mut on_ep = |_: &EpisodeInfo| true;
    a.train(&mut env, 300, &mut on_ep).unwrap();
    let log = std::env::temp_dir().join(format!("tfms3_tabpfn_round_{}.jsonl", std::process::id()));
    let _ = std::fs::remove_file(&log);
    a.search.log_path = Some(log.clone());
    let r = a.search_round(&mut env).unwrap();
    assert_eq!(r.rollouts, 10);
    let line = std::fs::read_to_string(&log).unwrap();
    let _ = std::fs::remove_file(&log);
    assert!(line.contains("\"surrogate\":\"tabpfn\""), "{line}");
    let w = a.search.weights().expect("weights are known");
    assert_eq!((w.source, w.path.as_str()), ("official", ckpt));
    assert!(line.contains(&format!("\"weights\":{{\"source\":\"official\",\"path\":\"{ckpt}\",\"sha256\":\"{}\"}}", w.sha256)), "{line}");

    // A checkpoint that was named but is missing fails at agent creation (not 150k steps
    // later at the first round), with a NOT_FOUND that names the path and says what to do.
    let mut c2 = cfg("tfms3");
    c2.set("surrogate", "tabpfn").unwrap();
    c2.set("tabpfn_model", "/nonexistent/tabpfn-v2-regressor.ckpt").unwrap();
    let e = Learner::new(&c2, 3, 2, &[-1.0, -1.0], &[1.0, 1.0]).err().expect("a missing named checkpoint is refused");
    assert_eq!(e.kind, ErrorKind::NotFound, "{}", e.message);
    assert!(e.message.contains("/nonexistent/tabpfn-v2-regressor.ckpt"), "{}", e.message);
    assert!(e.message.contains("surrogate = pfn"), "{}", e.message);
    // Variants without a surrogate load nothing, so the same setting is fine there.
    c2.set("variant", "random").unwrap();
    assert!(Learner::new(&c2, 3, 2, &[-1.0, -1.0], &[1.0, 1.0]).is_ok());
}

#[test]
fn the_shipped_pfn_runs_rounds_and_the_log_says_so() {
    let mut env = bandit();
    let mut on_ep = |_: &EpisodeInfo| true;
    for surrogate in ["pfn", "tabpfn"] {
        let mut c = cfg("tfms3");
        c.set("surrogate", surrogate).unwrap();
        if surrogate == "tabpfn" {
            // No official weights anywhere: tabpfn falls back to the shipped PFN. (The test
            // controls the lookup through the official cache variables; a named path would
            // be an error instead, see above.)
            if std::env::var_os("TFMS3_TABPFN_MODEL").is_some() || tfms3::search::tabpfn::load_regressor(&c).map(|r| r.1.source) != Ok("shipped") {
                continue; // official weights are installed on this machine: nothing to fall back from
            }
        }
        let mut a = agent(&c);
        let w = a.search.weights().expect("a TabPFN-architecture surrogate").clone();
        assert_eq!(w.source, "shipped");
        assert_eq!(w.path, "embedded:models/tfms3-pfn-v2.ckpt");
        let file = std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/models/tfms3-pfn-v2.ckpt")).unwrap();
        use sha2::Digest;
        let hex: String = sha2::Sha256::digest(&file).iter().map(|b| format!("{b:02x}")).collect();
        assert_eq!(w.sha256, hex, "the embedded bytes are the committed model");
        a.train(&mut env, 300, &mut on_ep).unwrap();
        let log = std::env::temp_dir().join(format!("tfms3_pfn_round_{surrogate}_{}.jsonl", std::process::id()));
        let _ = std::fs::remove_file(&log);
        a.search.log_path = Some(log.clone());
        let r = a.search_round(&mut env).unwrap();
        assert_eq!(r.rollouts, 10);
        assert_eq!(r.surrogate, Some("pfn"));
        let line = std::fs::read_to_string(&log).unwrap();
        let _ = std::fs::remove_file(&log);
        assert!(line.contains("\"surrogate\":\"pfn\""), "{line}");
        assert!(line.contains(&w.sha256), "{line}");
    }
}

#[test]
fn a_device_that_cannot_run_fails_at_creation() {
    let mut c = cfg("tfms3");
    c.set("surrogate", "tabpfn").unwrap();
    c.set("tabpfn_device", "cuda:1").unwrap();
    let e = Learner::new(&c, 3, 2, &[-1.0, -1.0], &[1.0, 1.0]).err().expect("cuda must be refused here");
    assert_eq!(e.kind, ErrorKind::InvalidArgument);
    assert!(e.message.contains("tabpfn_device = cuda:1"), "{}", e.message);
    assert!(c.set("tabpfn_device", "gpu").unwrap_err().message.contains("tabpfn_device"));
}

/// The pool diagnostic (`diag_every`) rolls out screened candidates outside every budget: the
/// training (actor, critics, counters, later rounds) is bit-identical with it on or off, its
/// steps go to their own counter, and the log carries every prediction with its true return.
#[test]
fn pool_diagnostic_changes_nothing_it_measures() {
    let run = |diag: bool| {
        let mut c = cfg("tfms3");
        if diag {
            c.set("diag_every", "2").unwrap();
            c.set("diag_pool", "16").unwrap();
            c.set("diag_episodes", "2").unwrap();
        }
        let mut a = agent(&c);
        let log = std::env::temp_dir().join(format!("tfms3_diag_{diag}_{}.jsonl", std::process::id()));
        let _ = std::fs::remove_file(&log);
        a.search.log_path = Some(log.clone());
        let mut env = bandit();
        let mut on_ep = |_: &EpisodeInfo| true;
        a.train(&mut env, 1300, &mut on_ep).unwrap();
        let text = std::fs::read_to_string(&log).unwrap();
        let _ = std::fs::remove_file(&log);
        (a, text)
    };
    let (off, log_off) = run(false);
    let (on, log_on) = run(true);
    assert_eq!(off.agent.td3.actor, on.agent.td3.actor);
    assert_eq!(off.agent.td3.critic, on.agent.td3.critic);
    let (so, sn) = (*off.stats(), *on.stats());
    assert_eq!(so.search_rounds, 4);
    assert_eq!((so.env_steps, so.search_env_steps, so.updates), (sn.env_steps, sn.search_env_steps, sn.updates));
    assert_eq!(so.diagnostic_env_steps, 0);
    // Rounds 2 and 4: 16 candidates x (1 round-seed + 2 fresh) episodes + theta_base x 2, one step each.
    assert_eq!(sn.diagnostic_env_steps, 2 * (16 * 3 + 2));
    let lines: Vec<&str> = log_on.lines().collect();
    assert_eq!(lines.len(), 4);
    for (i, (a, b)) in log_off.lines().zip(&lines).enumerate() {
        let has = b.contains("\"diagnostic\":{");
        assert_eq!(has, i % 2 == 1, "round {}: {b}", i + 1);
        // Same round otherwise: the same context, the same picks.
        let cut = |l: &str| l[..l.find("\"time_s\"").unwrap()].to_string();
        assert_eq!(cut(a), cut(b));
        if has {
            let d = &b[b.find("\"diagnostic\":{").unwrap()..];
            for key in ["\"pool\":16", "\"episodes\":2", "\"true_single\":[", "\"true_mean\":[", "\"pred_mean\":[", "\"pred_std\":[", "\"candidates\":["] {
                assert!(d.contains(key), "{key} in {d}");
            }
            let count = |k: &str| d[d.find(k).unwrap() + k.len()..].split(']').next().unwrap().split(',').count();
            assert_eq!((count("\"true_single\":["), count("\"pred_mean\":[")), (16, 16));
            // Each round-seed episode's length beside its return (one-step episodes here).
            let key = "\"single_steps\":[";
            let steps = d[d.find(key).unwrap() + key.len()..].split(']').next().unwrap();
            assert_eq!(steps.split(',').collect::<Vec<_>>(), vec!["1.0"; 16], "{d}");
            assert_eq!(count("\"candidates\":["), 16 * 4, "16 candidates of rank 4");
        }
    }
    // A configuration where the diagnostic cannot work fails when it is given.
    let mut c = cfg("random");
    c.diag_every = 1;
    assert!(c.validate().unwrap_err().message.contains("diag_every"));
}

/// The held-out check (`holdout_episodes`) with `accept = best` only measures: training is
/// bit-identical with it on or off (its seeds come from its own stream, not the search RNG),
/// its steps go to `holdout_env_steps`, and every round logs the paired evaluation.
#[test]
fn holdout_with_accept_best_changes_nothing_it_measures() {
    let run = |h: &str| {
        let mut c = cfg("tfms3");
        c.set("holdout_episodes", h).unwrap();
        let mut a = agent(&c);
        let log = std::env::temp_dir().join(format!("tfms3_holdout_{h}_{}.jsonl", std::process::id()));
        let _ = std::fs::remove_file(&log);
        a.search.log_path = Some(log.clone());
        let mut env = bandit();
        let mut on_ep = |_: &EpisodeInfo| true;
        a.train(&mut env, 1300, &mut on_ep).unwrap();
        let text = std::fs::read_to_string(&log).unwrap();
        let _ = std::fs::remove_file(&log);
        (a, text)
    };
    let (off, log_off) = run("0");
    let (on, log_on) = run("3");
    assert_eq!(off.agent.td3.actor, on.agent.td3.actor);
    assert_eq!(off.agent.td3.critic, on.agent.td3.critic);
    let (so, sn) = (*off.stats(), *on.stats());
    assert_eq!(so.search_rounds, 4);
    assert_eq!((so.env_steps, so.search_env_steps, so.updates), (sn.env_steps, sn.search_env_steps, sn.updates));
    assert_eq!(so.holdout_env_steps, 0);
    // 4 rounds x (theta_base + theta*) x 3 one-step episodes.
    assert_eq!(sn.holdout_env_steps, 4 * 2 * 3);
    let mut seeds = Vec::new();
    for (a, b) in log_off.lines().zip(log_on.lines()) {
        let cut = |l: &str| l[..l.find("\"time_s\"").unwrap()].to_string();
        assert_eq!(cut(a), cut(b), "the same round: context, centers, picks");
        assert!(a.contains("\"holdout_base\":null") && a.contains("\"holdout_seed\":null"), "{a}");
        assert!(!b.contains("\"holdout_base\":null") && !b.contains("\"holdout_best\":null"), "{b}");
        assert!(b.contains("\"round_holdout_env_steps\":6"), "{b}");
        let s = &b[b.find("\"holdout_seed\":").unwrap() + 15..];
        seeds.push(s[..s.find(',').unwrap()].parse::<u64>().unwrap());
    }
    seeds.dedup();
    assert_eq!(seeds.len(), 4, "a fresh held-out seed per round");
}

/// With `accept = validated` the check decides the round: its steps are search steps.
#[test]
fn validated_holdout_steps_are_search_steps() {
    let mut c = cfg("random");
    c.set("accept", "validated").unwrap();
    c.set("holdout_episodes", "2").unwrap();
    let mut a = agent(&c);
    let mut env = bandit();
    let mut on_ep = |_: &EpisodeInfo| true;
    a.train(&mut env, 400, &mut on_ep).unwrap();
    assert_eq!(a.stats().search_rounds, 1);
    assert_eq!(a.stats().search_env_steps, 10 + 2 * 2);
    assert_eq!(a.stats().holdout_env_steps, 0);
}

/// `search_to_replay` stores the K + T search rollouts' transitions (not the held-out ones)
/// in the replay buffer, without counting them as training steps; off, nothing is stored.
#[test]
fn search_to_replay_stores_the_search_rollouts() {
    let run = |store: bool| {
        let mut c = cfg("random");
        c.set("holdout_episodes", "2").unwrap();
        c.search_to_replay = store;
        let mut a = agent(&c);
        let mut env = bandit();
        let mut on_ep = |_: &EpisodeInfo| true;
        a.train(&mut env, 400, &mut on_ep).unwrap();
        a
    };
    let (off, on) = (run(false), run(true));
    assert_eq!(off.stats().env_steps, 400);
    assert_eq!(on.stats().env_steps, 400);
    assert_eq!(off.agent.buffer.len(), 400);
    assert_eq!(on.agent.buffer.len(), 400 + 10, "the round's 10 one-step rollouts, not the 4 held-out episodes");
    assert_eq!(on.stats().search_env_steps, 10);
    // A reward that is finite as f64 but not as f32 is refused, and nothing is stored.
    struct Huge;
    impl Env for Huge {
        fn obs_dim(&self) -> usize { 3 }
        fn act_dim(&self) -> usize { 2 }
        fn reset(&mut self, _: u64, obs: &mut [f64]) -> Result<()> { obs.fill(0.1); Ok(()) }
        fn step(&mut self, _: &[f64], obs: &mut [f64]) -> Result<StepOut> {
            obs.fill(0.1);
            Ok(StepOut { reward: 1e300, terminated: false, truncated: true })
        }
    }
    let mut a = run(true);
    let n = a.agent.buffer.len();
    let actor = a.agent.td3.actor.clone();
    let e = a.agent.rollout_stored(&mut Huge, &actor, 1, true).unwrap_err();
    assert_eq!(e.kind, ErrorKind::NonFinite);
    assert_eq!(a.agent.buffer.len(), n);
}

/// `threads = 2` (the TD3 update and the search round's subspace basis on two threads) runs
/// the same rounds to the bit: the same logs but for the timings, the same networks. The
/// actor (3-64-64-2, D = 4546) is above the size from which the basis is split.
#[test]
fn two_threads_give_the_same_rounds() {
    let run = |threads: &str| {
        let mut c = cfg("tfms3");
        c.set("hidden_sizes", "64,64").unwrap();
        c.set("threads", threads).unwrap();
        let mut a = agent(&c);
        let log = std::env::temp_dir().join(format!("tfms3_threads_{threads}_{}.jsonl", std::process::id()));
        let _ = std::fs::remove_file(&log);
        a.search.log_path = Some(log.clone());
        let mut on_ep = |_: &EpisodeInfo| true;
        a.train(&mut bandit(), 1000, &mut on_ep).unwrap();
        let text = std::fs::read_to_string(&log).unwrap();
        let _ = std::fs::remove_file(&log);
        (a, text)
    };
    let (one, log1) = run("1");
    let (two, log2) = run("2");
    assert_eq!(one.stats().search_rounds, 3);
    assert_eq!(one.agent.td3.actor, two.agent.td3.actor);
    assert_eq!(one.agent.td3.critic, two.agent.td3.critic);
    // Everything but the timings (the singular values come after them).
    let drop = |l: &str, key: &str, until: char| {
        let t = l.find(key).unwrap();
        let end = t + l[t..].find(until).unwrap();
        format!("{}{}", &l[..t], &l[end + 1..])
    };
    let cut = |l: &str| {
        assert!(l.contains("\"singular_values\":["));
        drop(&drop(l, "\"time_s\":{", '}'), "\"wall_s\":", ',')
    };
    assert_eq!(log1.lines().count(), 3);
    for (a, b) in log1.lines().zip(log2.lines()) {
        assert_eq!(cut(a), cut(b));
    }
}
