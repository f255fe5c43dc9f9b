//! The search round wired into the agent: schedule in both modes, budgets, applying theta*,
//! failures mid-round, checkpoints with the gradient history.

use tfms3::agent::tfms3_episode_info;
use tfms3::agent_search::SearchState;
use tfms3::env::{Env, StepOut};
use tfms3::error::tfms3_status;
use tfms3::{Agent, Config, Result};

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

fn agent(c: &Config) -> Agent {
    Agent::new(c, 3, 2, &[-1.0, -1.0], &[1.0, 1.0]).unwrap()
}

fn bandit() -> Bandit {
    Bandit { obs: [0.0; 3], steps: 0, fail_at: None, seeded: true }
}

#[test]
fn schedule_fires_at_the_right_steps_library_driven() {
    let c = cfg("random");
    let mut a = agent(&c);
    let mut env = bandit();
    let mut search = SearchState::default();
    let mut at = Vec::new();
    let mut on_ep = |_: &tfms3_episode_info| true;
    let mut run = |ag: &mut Agent, e: &mut dyn Env| {
        at.push(ag.stats.env_steps);
        search.run_due_round(ag, e)
    };
    a.train(&mut env, 1000, &mut on_ep, &mut run).unwrap();
    assert_eq!(at, vec![400, 700, 1000]);
    assert_eq!(a.stats.search_rounds, 3);
    assert_eq!(a.stats.env_steps, 1000);
    // 10 rollouts of one step each per round, counted apart from training steps.
    assert_eq!(a.stats.search_env_steps, 30);
}

#[test]
fn schedule_in_cosimulation_mode_and_search_before_snapshots() {
    let mut c = cfg("tfms3");
    c.set("search_start", "50").unwrap(); // before any actor update (start_steps = 100)
    let mut a = agent(&c);
    let mut env = bandit();
    let mut search = SearchState::default();
    let mut act = [0.0; 2];
    let mut due_at = Vec::new();
    let obs = [0.1, 0.2, 0.3];
    for i in 0..700u64 {
        a.step(&obs, 0.0, false, false, &mut act).unwrap();
        a.step(&obs, -0.1, false, true, &mut act).unwrap();
        if a.search_due {
            due_at.push(a.stats.env_steps);
            let r = search.run_round(&mut a, &mut env);
            if i < 100 {
                let e = r.unwrap_err();
                assert_eq!(e.status, tfms3_status::TFMS3_INVALID_STATE);
                assert!(e.message.contains("grad_window"), "{}", e.message);
                assert!(!a.search_due, "an impossible round clears the due flag");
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
        let mut on_ep = |_: &tfms3_episode_info| true;
        a.train(&mut env, 300, &mut on_ep, &mut |_: &mut Agent, _: &mut dyn Env| Ok(())).unwrap();
        let target = a.td3.actor_target.clone();
        let m = a.td3.actor_opt.m.clone();
        let before = a.td3.actor.clone();
        let mut search = SearchState::default();
        let steps = env.steps;
        let r = search.run_round(&mut a, &mut env).unwrap();
        assert_eq!(r.rollouts, 10, "{v}");
        assert_eq!(env.steps - steps, 10, "{v}: exactly the budget");
        assert_eq!(a.stats.search_env_steps, 10);
        assert!(r.best_return >= r.y0 && r.y0 >= r.base_return, "{v}: {r:?}");
        assert!(r.accepted);
        // The actor took theta*; target and Adam moments are unchanged.
        assert_eq!(a.td3.actor_target, target);
        assert_eq!(a.td3.actor_opt.m, m);
        let mut probe = bandit();
        probe.seeded = false;
        let (j, _) = a.rollout(&mut probe, &a.td3.actor.clone(), 0).unwrap();
        assert!((j - r.best_return).abs() < 1e-9, "{v}: J(actor) {j} = best {}", r.best_return);
        if r.best_return > r.base_return {
            assert_ne!(a.td3.actor, before);
        }
    }
}

#[test]
fn guided_search_improves_on_the_center() {
    let c = cfg("tfms3");
    let mut a = agent(&c);
    let mut env = bandit();
    let mut on_ep = |_: &tfms3_episode_info| true;
    a.train(&mut env, 300, &mut on_ep, &mut |_: &mut Agent, _: &mut dyn Env| Ok(())).unwrap();
    let mut search = SearchState::default();
    let mut gains = 0;
    for _ in 0..5 {
        let r = search.run_round(&mut a, &mut env).unwrap();
        if r.best_return > r.base_return {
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
    let mut on_ep = |_: &tfms3_episode_info| true;
    a.train(&mut env, 300, &mut on_ep, &mut |_: &mut Agent, _: &mut dyn Env| Ok(())).unwrap();
    let actor = a.td3.actor.clone();
    let rng = a.rng_search.clone();
    env.fail_at = Some(env.steps + 8);
    let mut search = SearchState::default();
    let e = search.run_round(&mut a, &mut env).unwrap_err();
    assert_eq!(e.status, tfms3_status::TFMS3_CALLBACK_FAILED);
    assert_eq!(a.td3.actor, actor);
    assert_eq!(a.rng_search, rng);
    assert_eq!(a.stats.search_env_steps, 7, "the steps spent are counted");
    assert_eq!(a.stats.search_rounds, 0);
}

#[test]
fn holdout_and_validated_accept() {
    let mut c = cfg("random");
    c.set("accept", "validated").unwrap();
    let mut a = agent(&c);
    let mut env = bandit();
    let mut on_ep = |_: &tfms3_episode_info| true;
    a.train(&mut env, 300, &mut on_ep, &mut |_: &mut Agent, _: &mut dyn Env| Ok(())).unwrap();
    let mut search = SearchState::default();
    let e = search.run_round(&mut a, &mut env).unwrap_err();
    assert!(e.message.contains("holdout_episodes"));
    a.cfg.set("holdout_episodes", "5").unwrap();
    let before = a.td3.actor.clone();
    let r = search.run_round(&mut a, &mut env).unwrap();
    assert!(r.holdout_base.is_finite() && r.holdout_best.is_finite());
    assert_eq!(r.env_steps, 10 + 2 * 5);
    assert_eq!(r.accepted, r.holdout_best > r.holdout_base);
    if !r.accepted {
        assert_eq!(a.td3.actor, before);
    }
}

#[test]
fn checkpoint_keeps_the_gradient_history() {
    let c = cfg("tfms3");
    let mut a = agent(&c);
    let mut env = bandit();
    let mut on_ep = |_: &tfms3_episode_info| true;
    a.train(&mut env, 250, &mut on_ep, &mut |_: &mut Agent, _: &mut dyn Env| Ok(())).unwrap();
    let bytes = tfms3::checkpoint::to_bytes(&a);
    let b = tfms3::checkpoint::from_bytes(&bytes).unwrap();
    let (ha, hb) = (a.grad_history.as_ref().unwrap(), b.grad_history.as_ref().unwrap());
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
    let mut on_ep = |_: &tfms3_episode_info| true;
    a.train(&mut env, 300, &mut on_ep, &mut |_: &mut Agent, _: &mut dyn Env| Ok(())).unwrap();
    let mut search = SearchState::default();
    let log = std::env::temp_dir().join(format!("tfms3_tabpfn_round_{}.jsonl", std::process::id()));
    let _ = std::fs::remove_file(&log);
    search.log_path = Some(log.clone());
    let r = search.run_round(&mut a, &mut env).unwrap();
    assert_eq!(r.rollouts, 10);
    let line = std::fs::read_to_string(&log).unwrap();
    let _ = std::fs::remove_file(&log);
    assert!(line.contains("\"surrogate\":\"tabpfn\""), "{line}");

    // A missing checkpoint is a clear NOT_FOUND that names the path.
    let mut c2 = cfg("tfms3");
    c2.set("surrogate", "tabpfn").unwrap();
    c2.set("tabpfn_model", "/nonexistent/tabpfn-v2-regressor.ckpt").unwrap();
    let mut b = agent(&c2);
    b.train(&mut env, 300, &mut on_ep, &mut |_: &mut Agent, _: &mut dyn Env| Ok(())).unwrap();
    let e = SearchState::default().run_round(&mut b, &mut env).unwrap_err();
    assert_eq!(e.status, tfms3_status::TFMS3_NOT_FOUND, "{}", e.message);
    assert!(e.message.contains("/nonexistent/tabpfn-v2-regressor.ckpt"), "{}", e.message);
}
