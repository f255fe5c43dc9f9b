//! Measurement-only rounds (`src/search/measure.rs`): td3 probe rounds, round designs at fixed
//! steps and the pool diagnostic's signal floor. Each must leave training bit-identical, count
//! its steps in `diagnostic_env_steps` only, and log what it measured.

use tfms3::env::{Env, StepOut};
use tfms3::{Config, EpisodeInfo, Learner, Result};

/// One-step episodes whose observation depends on the reset seed; reward -||a - target||^2.
struct Bandit {
    obs: [f64; 3],
}

impl Env for Bandit {
    fn obs_dim(&self) -> usize {
        3
    }
    fn act_dim(&self) -> usize {
        2
    }
    fn reset(&mut self, seed: u64, obs: &mut [f64]) -> Result<()> {
        let s = (seed % 7) as f64;
        self.obs = [0.1 * s, -0.05 * s, 0.3];
        obs.copy_from_slice(&self.obs);
        Ok(())
    }
    fn step(&mut self, a: &[f64], obs: &mut [f64]) -> Result<StepOut> {
        obs.copy_from_slice(&self.obs);
        let r = -((a[0] - 0.5).powi(2) + (a[1] + 0.2).powi(2));
        Ok(StepOut { reward: r, terminated: false, truncated: true })
    }
}

fn bandit() -> Bandit {
    Bandit { obs: [0.0; 3] }
}

fn cfg(variant: &str, extra: &[(&str, &str)]) -> Config {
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
    ]
    .iter()
    .chain(extra)
    {
        c.set(k, v).unwrap_or_else(|e| panic!("{k} = {v}: {}", e.message));
    }
    c.validate().unwrap();
    c
}

/// Train `steps` on one env (or, with `parallel`, with the rounds' rollouts on 2 more), with
/// a round log; returns the learner and the log.
fn train(c: &Config, steps: u64, parallel: bool, tag: &str) -> (Learner, String) {
    let mut a = Learner::new(c, 3, 2, &[-1.0, -1.0], &[1.0, 1.0]).unwrap();
    let log = std::env::temp_dir().join(format!("tfms3_measure_{tag}_{}.jsonl", std::process::id()));
    let _ = std::fs::remove_file(&log);
    a.search.log_path = Some(log.clone());
    let mut on_ep = |_: &EpisodeInfo| true;
    if parallel {
        let (mut e1, mut e2) = (bandit(), bandit());
        let mut envs: Vec<&mut (dyn Env + Send)> = vec![&mut e1, &mut e2];
        a.train_parallel(&mut bandit(), &mut envs, steps, &mut on_ep).unwrap();
    } else {
        a.train(&mut bandit(), steps, &mut on_ep).unwrap();
    }
    let text = std::fs::read_to_string(&log).unwrap_or_default();
    let _ = std::fs::remove_file(&log);
    (a, text)
}

/// The numbers of the JSON array that follows `key` in `line` (flat arrays only).
fn numbers(line: &str, key: &str) -> Vec<f64> {
    let at = line.find(key).unwrap_or_else(|| panic!("{key} in {line}")) + key.len();
    let body = &line[at..];
    let body = &body[..body.find(']').unwrap()];
    body.split(',').filter(|s| !s.is_empty()).map(|s| s.parse().unwrap()).collect()
}

fn number(line: &str, key: &str) -> f64 {
    let at = line.find(key).unwrap_or_else(|| panic!("{key} in {line}")) + key.len();
    let body = &line[at..];
    body[..body.find([',', '}']).unwrap()].parse().unwrap()
}

fn same_training(a: &Learner, b: &Learner) {
    assert_eq!(a.agent.td3.actor, b.agent.td3.actor);
    assert_eq!(a.agent.td3.critic, b.agent.td3.critic);
    assert_eq!(a.agent.td3.actor_target, b.agent.td3.actor_target);
    let (x, y) = (a.stats(), b.stats());
    assert_eq!(
        (x.env_steps, x.updates, x.episodes, x.search_rounds, x.search_env_steps, x.holdout_env_steps),
        (y.env_steps, y.updates, y.episodes, y.search_rounds, y.search_env_steps, y.holdout_env_steps)
    );
}

/// A td3 run with probe rounds trains bit for bit as one without: the probes run a full tfms3
/// round every k-th scheduled step on the current actor, never apply theta*, and log their
/// held-out check, pool diagnostic and signal floor; on several envs they are the same.
#[test]
fn td3_probe_rounds_change_nothing_they_measure() {
    let plain = cfg("td3", &[]);
    let probed = cfg(
        "td3",
        &[
            ("probe_every", "1"),
            ("holdout_episodes", "2"),
            ("diag_every", "2"),
            ("diag_pool", "16"),
            ("diag_episodes", "2"),
            ("diag_floor", "4"),
        ],
    );
    let (a, log_a) = train(&plain, 1300, false, "td3");
    let (b, log_b) = train(&probed, 1300, false, "td3probe");
    let (c, log_c) = train(&probed, 1300, true, "td3probe2");
    same_training(&a, &b);
    same_training(&a, &c);
    assert_eq!(a.stats().search_rounds, 0);
    assert!(log_a.is_empty(), "{log_a}");
    // Probes at 400, 700, 1000 and 1300 (the schedule's rounds 1-4), diagnostics at 2 and 4.
    let lines: Vec<&str> = log_b.lines().collect();
    assert_eq!(lines.len(), 4, "{log_b}");
    for (i, l) in lines.iter().enumerate() {
        assert!(l.contains("\"measure\":{\"kind\":\"probe\",\"applied\":false}"), "{l}");
        assert!(l.contains("\"accepted\":false") && l.contains(&format!("\"round\":{}", i + 1)), "{l}");
        assert_eq!(number(l, "\"env_step\":"), [400.0, 700.0, 1000.0, 1300.0][i]);
        assert_eq!(l.contains("\"diagnostic\":{"), i % 2 == 1, "{l}");
        assert!(number(l, "\"holdout_base\":").is_finite() && number(l, "\"holdout_best\":").is_finite());
        assert_eq!(number(l, "\"rollouts\":"), 10.0);
    }
    // Per probe 10 rollouts + 2 x 2 held-out; per diagnostic 16 x (1 + 2) + 2 for theta_base and
    // the floor's 1 + 4 + 2 x 4 (one step per episode).
    assert_eq!(b.stats().diagnostic_env_steps, 4 * (10 + 4) + 2 * (16 * 3 + 2 + 13));
    assert_eq!(b.stats().diagnostic_env_steps, c.stats().diagnostic_env_steps);
    let cut = |l: &str| l[..l.find("\"time_s\"").unwrap()].to_string();
    for (x, y) in log_b.lines().zip(log_c.lines()) {
        assert_eq!(cut(x), cut(y), "parallel probes differ");
    }
    // The floor: P returns per norm, realized norms close to the asked-for norm at 1e-4, and
    // on a smooth task a 1e-6 perturbation moves the return by almost nothing.
    let d = lines[1];
    let fl = &d[d.find("\"floor\":{").unwrap()..];
    assert_eq!(numbers(fl, "\"base_fresh\":[").len(), 4);
    assert_eq!(numbers(fl, "\"norms\":["), vec![1e-6, 1e-4]);
    let base = number(fl, "\"base_single\":");
    let tiny = numbers(fl, "\"perturbed\":[[");
    assert_eq!(tiny.len(), 4);
    assert!(tiny.iter().all(|y| (y - base).abs() < 1e-3), "{tiny:?} vs {base}");
    let realized = &fl[fl.find("\"realized_norm\":[").unwrap() + 17..];
    let second = &realized[realized.find("],[").unwrap() + 3..];
    let norms: Vec<f64> = second[..second.find(']').unwrap()].split(',').map(|s| s.parse().unwrap()).collect();
    assert!(norms.iter().all(|n| (n / 1e-4 - 1.0).abs() < 0.05), "{norms:?}");
    // Every candidate's fresh-seed returns are kept (n x E), and their mean is true_mean.
    let fresh = numbers(d, "\"true_fresh\":[");
    let mean = numbers(d, "\"true_mean\":[");
    assert_eq!((fresh.len(), mean.len()), (32, 16));
    for k in 0..16 {
        assert!(((fresh[2 * k] + fresh[2 * k + 1]) / 2.0 - mean[k]).abs() < 1e-12);
    }
}

/// Round designs run every radius x episodes x picker once after each design step, from the
/// same theta_base and held-out seeds, and change nothing in a tfms3 run's training or rounds.
#[test]
fn round_designs_change_nothing_they_measure() {
    let base = [("holdout_episodes", "2")];
    let plain = cfg("tfms3", &base);
    let designed = cfg(
        "tfms3",
        &[("holdout_episodes", "2"), ("design_steps", "700,1250"), ("design_radii", "1,3"), ("design_episodes", "1,2")],
    );
    let (a, log_a) = train(&plain, 1300, false, "tfms3");
    let (b, log_b) = train(&designed, 1300, false, "tfms3design");
    same_training(&a, &b);
    let rounds: Vec<&str> = log_b.lines().filter(|l| !l.contains("\"kind\":\"design\"")).collect();
    let cut = |l: &str| l[..l.find("\"time_s\"").unwrap()].to_string();
    assert_eq!(rounds.len(), 4);
    for (x, y) in log_a.lines().zip(&rounds) {
        assert_eq!(cut(x), cut(y));
    }
    let designs: Vec<&str> = log_b.lines().filter(|l| l.contains("\"kind\":\"design\"")).collect();
    assert_eq!(designs.len(), 2 * 2 * 2 * 3);
    // The first 12 after the round at 700 (the design step falls in that episode), in the
    // order radius, episodes, picker; all paired on the same theta_base held-out mean.
    let first: Vec<&str> = designs[..12].to_vec();
    let hb = number(first[0], "\"holdout_base\":");
    for (i, line) in first.iter().enumerate() {
        assert_eq!(number(line, "\"env_step\":"), 700.0);
        assert_eq!(number(line, "\"holdout_base\":"), hb);
        // The design's own settings are in its measure object (the line's episodes_per_candidate
        // is the run's config).
        let l = &line[line.find("\"measure\":{").unwrap()..];
        assert_eq!(number(l, "\"design\":"), (i + 1) as f64);
        let (scale, eps, picker) = ([1.0, 3.0][i / 6], [1.0, 2.0][(i / 3) % 2], ["pfn", "gp", "random"][i % 3]);
        assert_eq!(number(l, "\"radius_scale\":"), scale);
        assert_eq!(number(l, "\"episodes_per_candidate\":"), eps);
        assert!(l.contains(&format!("\"picker\":\"{picker}\"")), "{l}");
        assert_eq!(number(l, "\"trust_radius\":"), 0.5 * scale);
        assert_eq!(number(l, "\"rollout_steps\":"), 10.0 * eps);
        let gain = number(l, "\"holdout_gain\":");
        assert!((gain - (number(line, "\"holdout_best\":") - hb)).abs() < 1e-9);
        assert!((number(l, "\"gain_per_1k_steps\":") - gain * 1000.0 / (10.0 * eps)).abs() < 1e-6);
        assert!(line.contains("\"accepted\":false"));
        let surrogate = if picker == "random" {
            "null"
        } else if picker == "gp" {
            "\"gp\""
        } else {
            "\"pfn\""
        };
        assert!(line.contains(&format!("\"surrogate\":{surrogate}")), "{picker}: {line}");
    }
    // The design at 1250 runs in the episode after step 1250 (one-step episodes: at once).
    assert!(designs[12..].iter().all(|l| number(l, "\"env_step\":") == 1250.0));
    // Steps: theta_base's 2 held-out episodes per design step, per design 10 x E + 2.
    let per_step = 2 + 2 * 3 * ((10 + 2) + (20 + 2));
    assert_eq!(b.stats().diagnostic_env_steps, 2 * per_step);
}

/// Designs in a td3 run before the gradient history is full are skipped with a log line.
#[test]
fn a_design_before_the_history_is_full_is_skipped_and_logged() {
    let c = cfg("td3", &[("holdout_episodes", "2"), ("design_steps", "50,500"), ("design_radii", "1"), ("design_episodes", "1")]);
    let (a, log) = train(&c, 600, false, "skip");
    let lines: Vec<&str> = log.lines().collect();
    assert!(lines[0].contains("\"skipped\":") && lines[0].contains("\"measure\":{\"kind\":\"design\"}"), "{}", lines[0]);
    assert_eq!(lines.len(), 1 + 3, "{log}");
    assert_eq!(a.stats().diagnostic_env_steps, 2 + 3 * 12);
}

#[test]
fn configurations_that_cannot_measure_fail_when_given() {
    let bad = |extra: &[(&str, &str)], what: &str| {
        let mut c = Config::default();
        for (k, v) in extra {
            c.set(k, v).unwrap();
        }
        let e = c.validate().unwrap_err();
        assert!(e.message.contains(what), "{extra:?}: {}", e.message);
    };
    bad(&[("variant", "tfms3"), ("probe_every", "5")], "probe_every");
    bad(&[("variant", "td3"), ("design_steps", "1000")], "holdout_episodes");
    bad(&[("variant", "td3"), ("probe_every", "1"), ("inner_iters", "0")], "inner_iters");
    bad(&[("variant", "td3"), ("diag_every", "5")], "probe_every > 0");
    bad(
        &[("variant", "tfms3"), ("search_mode", "stream"), ("design_steps", "10"), ("holdout_episodes", "0")],
        "holdout_episodes",
    );
    bad(&[("variant", "td3"), ("search_mode", "stream"), ("probe_every", "1")], "search_mode = stream");
    let mut c = Config::default();
    c.set("variant", "td3").unwrap();
    c.set("probe_every", "5").unwrap();
    c.set("diag_every", "5").unwrap();
    c.validate().unwrap();
    // Lists: empty = none where allowed, never an empty entry, ranges per entry.
    c.set("design_steps", "").unwrap();
    assert!(c.design_steps.is_empty());
    c.set("design_steps", " 300000, 490000 ,1000000").unwrap();
    assert_eq!(c.design_steps, vec![300_000, 490_000, 1_000_000]);
    assert_eq!(c.get("design_steps").unwrap(), "300000,490000,1000000");
    assert!(
        c.to_json().contains("\"design_steps\": [300000,490000,1000000]")
            || c.to_json().contains("\"design_steps\":[300000,490000,1000000]")
    );
    for (k, v) in [
        ("design_steps", "1,,2"),
        ("design_steps", "0"),
        ("design_radii", ""),
        ("design_radii", "2000000"),
        ("design_episodes", "1,x"),
    ] {
        let before = c.clone();
        assert!(c.set(k, v).is_err(), "{k} = '{v}' accepted");
        assert_eq!(c, before, "a failed set changes nothing");
    }
    assert_eq!(c.design_radii, vec![1, 3, 10, 30, 100]);
    assert_eq!(c.design_episodes, vec![1, 2, 4]);
}

/// The new keys survive a checkpoint (its config is key = value text).
#[test]
fn measurement_keys_survive_a_checkpoint() {
    let c = cfg("td3", &[("probe_every", "3"), ("holdout_episodes", "2"), ("design_steps", "900"), ("diag_floor", "8")]);
    let (a, _) = train(&c, 450, false, "ckpt");
    let b = tfms3::checkpoint::from_bytes(&tfms3::checkpoint::to_bytes(&a)).unwrap();
    assert_eq!(b.config(), a.config());
    assert_eq!(b.search.grad_history.as_ref().map(|h| h.len()), a.search.grad_history.as_ref().map(|h| h.len()));
    assert!(a.search.grad_history.is_some(), "a td3 run with measurements records G");
}
