//! The search round wired into the agent: schedule in both modes, budgets, applying theta*,
//! failures mid-round, checkpoints with the gradient history.

use tfms3::agent::EpisodeInfo;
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
    let mut a = agent(&c);
    let mut env = bandit();
    let mut on_ep = |_: &EpisodeInfo| true;
    a.train(&mut env, 300, &mut on_ep).unwrap();
    let e = a.search_round(&mut env).unwrap_err();
    assert!(e.message.contains("holdout_episodes"));
    a.agent.cfg.set("holdout_episodes", "5").unwrap();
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

    // A missing checkpoint is a clear NOT_FOUND that names the path.
    let mut c2 = cfg("tfms3");
    c2.set("surrogate", "tabpfn").unwrap();
    c2.set("tabpfn_model", "/nonexistent/tabpfn-v2-regressor.ckpt").unwrap();
    let mut b = agent(&c2);
    b.train(&mut env, 300, &mut on_ep).unwrap();
    let e = b.search_round(&mut env).unwrap_err();
    assert_eq!(e.kind, ErrorKind::NotFound, "{}", e.message);
    assert!(e.message.contains("/nonexistent/tabpfn-v2-regressor.ckpt"), "{}", e.message);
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
