//! Streaming search (`search_mode = stream`): rounds on the live `step` stream with no env
//! handed to the library; schedule, budget, theta*, equivalence with rollout mode, save/load
//! mid-round, episode resets during a candidate.

use tfms3::EpisodeInfo;
use tfms3::env::{Env, StepOut};
use tfms3::{Config, ErrorKind, Learner, Result};

/// A deterministic 1-D plant: x' = x + 0.1 a, reward -(x - 0.3)^2, `horizon` steps per episode
/// (truncated). The reset state does not depend on the seed, so a candidate's episode return
/// is the same whoever resets it (library or host).
#[derive(Clone)]
struct Plant {
    x: f64,
    t: u64,
    horizon: u64,
}

impl Plant {
    fn new(horizon: u64) -> Plant {
        Plant { x: 0.0, t: 0, horizon }
    }
    fn obs(&self) -> [f64; 2] {
        [self.x, self.t as f64 / self.horizon as f64]
    }
}

impl Env for Plant {
    fn obs_dim(&self) -> usize {
        2
    }
    fn act_dim(&self) -> usize {
        1
    }
    fn reset(&mut self, _seed: u64, obs: &mut [f64]) -> Result<()> {
        self.x = -0.2;
        self.t = 0;
        obs.copy_from_slice(&self.obs());
        Ok(())
    }
    fn step(&mut self, a: &[f64], obs: &mut [f64]) -> Result<StepOut> {
        self.x += 0.1 * a[0];
        self.t += 1;
        obs.copy_from_slice(&self.obs());
        Ok(StepOut { reward: -(self.x - 0.3).powi(2), terminated: false, truncated: self.t >= self.horizon })
    }
}

fn cfg(mode: &str) -> Config {
    let mut c = Config::default();
    for (k, v) in [
        ("variant", "tfms3"),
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
        ("search_mode", mode),
    ] {
        c.set(k, v).unwrap();
    }
    c
}

fn learner(c: &Config) -> Learner {
    Learner::new(c, 2, 1, &[-1.0], &[1.0]).unwrap()
}

/// What a co-simulation host sees of one run.
#[derive(Default, Debug)]
struct Host {
    /// (round, candidate) of every candidate episode, with its return.
    candidate_episodes: Vec<(u64, usize, f64)>,
    training_episodes: u64,
    rounds_seen: Vec<u64>,
}

/// Drive `l` as a co-simulation host for `calls` tfms3_step calls on `plant`.
fn drive(l: &mut Learner, plant: &mut Plant, calls: u64, host: &mut Host) {
    let mut obs = [0.0; 2];
    let mut act = [0.0; 1];
    let mut start = l.agent.episode.is_none();
    if !start {
        act[0] = l.agent.episode.as_ref().unwrap().action[0] as f64;
    }
    for _ in 0..calls {
        if start {
            plant.reset(0, &mut obs).unwrap();
            l.step(&obs, 0.0, false, false, &mut act).unwrap();
            start = false;
            continue;
        }
        let pos = l.stream_position();
        let out = plant.step(&act, &mut obs).unwrap();
        let done = l.step(&obs, out.reward, out.terminated, out.truncated, &mut act).unwrap();
        if let Some(info) = done {
            start = true;
            if info.candidate {
                let (round, cand, _, _) = pos.expect("a candidate episode ends inside a round");
                host.candidate_episodes.push((round, cand, info.episode_return));
            } else {
                host.training_episodes += 1;
            }
        }
        if let Some((r, ..)) = l.stream_position() {
            if host.rounds_seen.last() != Some(&r) {
                host.rounds_seen.push(r);
            }
        }
    }
}

fn log_lines(path: &std::path::Path) -> Vec<String> {
    std::fs::read_to_string(path).unwrap_or_default().lines().map(String::from).collect()
}

fn tmp(name: &str) -> std::path::PathBuf {
    let p = std::env::temp_dir().join(format!("tfms3_stream_{name}_{}.jsonl", std::process::id()));
    let _ = std::fs::remove_file(&p);
    p
}

fn field(line: &str, key: &str) -> f64 {
    let k = format!("\"{key}\":");
    let s = &line[line.find(&k).unwrap() + k.len()..];
    s[..s.find([',', '}']).unwrap()].parse().unwrap()
}

#[test]
fn rounds_run_on_the_stream_with_the_exact_budget_and_take_the_best() {
    let mut c = cfg("stream");
    c.set("episodes_per_candidate", "2").unwrap();
    let mut l = learner(&c);
    let log = tmp("budget");
    l.search.log_path = Some(log.clone());
    let mut plant = Plant::new(5);
    let mut host = Host::default();
    // No env is ever handed to the library: it can only act through `step`.
    drive(&mut l, &mut plant, 6 * 600, &mut host);
    let s = *l.stats();
    assert!(s.search_rounds >= 2, "{s:?}");
    // Each round: (K + T) candidates x 2 episodes x 5 steps.
    let per_round = (6 + 4) * 2 * 5;
    let in_progress = l.stream_position().map_or(0, |_| l.search.stream.as_ref().unwrap().steps);
    assert_eq!(s.search_env_steps, s.search_rounds * per_round + in_progress);
    // (A round that cannot run, e.g. when the toy actor's gradients have vanished, is logged
    // as skipped, as in rollout mode.)
    let lines: Vec<String> = log_lines(&log).into_iter().filter(|l| !l.contains("\"skipped\"")).collect();
    let _ = std::fs::remove_file(&log);
    assert_eq!(lines.len() as u64, s.search_rounds);
    for (k, line) in lines.iter().enumerate() {
        let round = k as u64 + 1;
        assert!(line.contains("\"search_mode\":\"stream\""), "{line}");
        assert_eq!(field(line, "round_env_steps") as u64, per_round);
        // Rounds start at the first episode end at or after 400, 700, ... (5-step episodes).
        let due = 400 + 300 * k as u64;
        let at = field(line, "env_step") as u64;
        assert!(at >= due && at < due + 5, "round {round} began at {at}, due at {due}");
        // theta* is the best J the host observed: J = mean of the candidate's two episodes.
        let mut js = vec![];
        for i in 0..10 {
            let eps: Vec<f64> =
                host.candidate_episodes.iter().filter(|e| e.0 == round && e.1 == i).map(|e| e.2).collect();
            assert_eq!(eps.len(), 2, "round {round} candidate {i}");
            js.push((eps[0] + eps[1]) / 2.0);
        }
        let best = js.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        assert_eq!(field(line, "y_best"), best, "{line}");
        assert_eq!(field(line, "base_return"), js[0]);
    }
    let expect: Vec<u64> = (1..=s.search_rounds + l.stream_position().map_or(0, |_| 1)).collect();
    assert_eq!(host.rounds_seen, expect, "{s:?} {:?}", l.stream_position());
    // Candidate episodes are not training episodes.
    assert_eq!(s.episodes, host.training_episodes);
}

#[test]
fn stream_mode_evaluates_the_same_candidates_to_the_same_returns_as_rollout_mode() {
    // Both learners see the same training stream up to the round; then rollout mode rolls the
    // candidates out in a copy of the plant, stream mode on the plant itself.
    let logs = [tmp("eq_rollout"), tmp("eq_stream")];
    let mut ls: Vec<Learner> = ["rollout", "stream"].iter().map(|m| learner(&cfg(m))).collect();
    for (l, p) in ls.iter_mut().zip(&logs) {
        l.search.log_path = Some(p.clone());
    }
    let (mut p0, mut p1) = (Plant::new(5), Plant::new(5));
    let mut obs = [0.0; 2];
    let mut acts = [[0.0; 1]; 2];
    let mut start = true;
    let mut rollout_round_done = false;
    let mut rollout_actor = None;
    for _ in 0..700 {
        for (i, (l, p)) in ls.iter_mut().zip([&mut p0, &mut p1]).enumerate() {
            if i == 0 && rollout_round_done {
                continue; // stop the rollout learner right after its round
            }
            if start {
                p.reset(0, &mut obs).unwrap();
                l.step(&obs, 0.0, false, false, &mut acts[i]).unwrap();
                continue;
            }
            let out = p.step(&acts[i], &mut obs).unwrap();
            l.step(&obs, out.reward, out.terminated, out.truncated, &mut acts[i]).unwrap();
        }
        start = ls[1].agent.episode.is_none();
        if !rollout_round_done {
            assert_eq!(start, ls[0].agent.episode.is_none());
        }
        if !rollout_round_done && ls[0].search_due() && start {
            let mut copy = Plant::new(5);
            ls[0].search_round(&mut copy).unwrap();
            rollout_round_done = true;
            rollout_actor = Some(ls[0].agent.td3.actor.clone());
        }
        if rollout_round_done && ls[1].stats().search_rounds == 1 {
            break;
        }
    }
    assert!(rollout_round_done && ls[1].stats().search_rounds == 1);
    let a = log_lines(&logs[0]);
    let b = log_lines(&logs[1]);
    for p in &logs {
        let _ = std::fs::remove_file(p);
    }
    let cut = |l: &str, k: &str| {
        let i = l.find(k).unwrap();
        l[i..i + l[i..].find(']').unwrap()].to_string()
    };
    for key in ["\"initial_returns\":[", "\"context_z\":[", "\"z_best\":["] {
        assert_eq!(cut(&a[0], key), cut(&b[0], key), "{key}");
    }
    assert_eq!(field(&a[0], "y_best"), field(&b[0], "y_best"));
    assert_eq!(rollout_actor.unwrap(), ls[1].agent.td3.actor, "the same theta*");
}

#[test]
fn a_round_in_progress_survives_save_and_load_exactly() {
    let mut c = cfg("stream");
    c.set("episodes_per_candidate", "2").unwrap();
    let mut a = learner(&c);
    let mut plant = Plant::new(5);
    let mut host = Host::default();
    // Stop mid-round, mid-episode: 400 training steps + some candidate steps.
    let mut calls = 0;
    while !(a.stream_position().is_some_and(|p| p.1 == 3) && a.agent.episode.as_ref().is_some_and(|e| e.len == 2)) {
        drive(&mut a, &mut plant, 1, &mut host);
        calls += 1;
        assert!(calls < 5000);
    }
    let bytes = tfms3::checkpoint::to_bytes(&a);
    let mut b = tfms3::checkpoint::from_bytes(&bytes).unwrap();
    assert_eq!(b.stream_position(), a.stream_position());
    assert_eq!(tfms3::checkpoint::to_bytes(&b), bytes, "load then save gives the same bytes");
    let mut pa = plant.clone();
    let mut pb = plant;
    let (mut ha, mut hb) = (Host::default(), Host::default());
    drive(&mut a, &mut pa, 1500, &mut ha);
    drive(&mut b, &mut pb, 1500, &mut hb);
    assert!(a.stats().search_rounds >= 2);
    assert_eq!(a.agent.td3.actor, b.agent.td3.actor);
    assert_eq!(a.agent.td3.critic, b.agent.td3.critic);
    assert_eq!(a.stats(), b.stats());
    assert_eq!(ha.candidate_episodes, hb.candidate_episodes);
}

#[test]
fn an_episode_reset_during_a_candidate_repeats_its_evaluation() {
    let c = cfg("stream");
    let mut l = learner(&c);
    let mut plant = Plant::new(5);
    let mut host = Host::default();
    while l.stream_position().is_none_or(|p| p.1 != 2) {
        drive(&mut l, &mut plant, 1, &mut host);
    }
    // Two steps into candidate 2's episode, the host abandons it.
    drive(&mut l, &mut plant, 3, &mut host);
    assert_eq!(l.agent.episode.as_ref().unwrap().len, 2);
    let before = l.stats().search_env_steps;
    l.reset_episode();
    assert_eq!(l.stream_position().unwrap().1, 2, "still candidate 2");
    assert_eq!(l.stream_position().unwrap().3, 0.0, "its evaluation starts over");
    let mut host2 = Host::default();
    while l.stats().search_rounds == 0 {
        drive(&mut l, &mut plant, 1, &mut host2);
    }
    // The discarded steps stay counted (they were spent); candidate 2 got one full episode.
    assert_eq!(l.stats().search_env_steps, before + (10 - 2) * 5);
    assert_eq!(host2.candidate_episodes.iter().filter(|e| e.1 == 2).count(), 1);
}

#[test]
fn windows_evaluate_candidates_on_w_steps_of_a_continuing_stream() {
    let mut c = cfg("stream");
    c.set("stream_window", "7").unwrap();
    let mut l = learner(&c);
    let log = tmp("window");
    l.search.log_path = Some(log.clone());
    let mut plant = Plant::new(50);
    let mut host = Host::default();
    drive(&mut l, &mut plant, 1200, &mut host);
    let lines = log_lines(&log);
    let _ = std::fs::remove_file(&log);
    assert!(!lines.is_empty());
    // Windows start at once: the first round begins at the due step itself.
    assert_eq!(field(&lines[0], "env_step") as u64, 400);
    assert_eq!(field(&lines[0], "round_env_steps") as u64, 10 * 7);
}

#[test]
fn stream_mode_refuses_what_it_cannot_do() {
    let c = cfg("stream");
    let mut l = learner(&c);
    let mut plant = Plant::new(5);
    let e = l.search_round(&mut plant).unwrap_err();
    assert_eq!(e.kind, ErrorKind::InvalidState);
    assert!(e.message.contains("search_mode = stream"), "{}", e.message);
    for (k, v) in [("holdout_episodes", "3"), ("diag_every", "2")] {
        let mut c = cfg("stream");
        c.set(k, v).unwrap();
        let e = Learner::new(&c, 2, 1, &[-1.0], &[1.0]).err().expect("refused at creation");
        assert!(e.message.contains(k) && e.message.contains("stream"), "{}", e.message);
    }
}

#[test]
fn library_driven_training_in_stream_mode_runs_rounds_on_its_one_env() {
    let mut c = cfg("stream");
    c.set("stream_critic_updates", "true").unwrap();
    let mut l = learner(&c);
    let mut plant = Plant::new(5);
    let mut eps = 0u64;
    let mut on_ep = |i: &EpisodeInfo| {
        assert!(!i.candidate);
        eps += 1;
        true
    };
    let updates_before = l.stats().updates;
    l.train(&mut plant, 800, &mut on_ep).unwrap();
    let s = *l.stats();
    assert_eq!(s.env_steps, 800);
    assert!(s.search_rounds >= 1);
    assert_eq!(s.episodes, eps);
    // Critic updates went on during the rounds: more updates than training steps past start_steps.
    assert!(s.updates - updates_before > 800 - 100, "{s:?}");
}

#[test]
fn a_window_is_bounded_so_every_round_ends_on_a_task_that_only_truncates() {
    // A window carries on through truncations: on a task that only truncates, an unbounded W
    // never ended a round (tfms3_train never returned). W is bounded, and the largest W ends.
    let mut c = cfg("stream");
    let e = c.set("stream_window", "9223372036854775807").unwrap_err();
    assert_eq!(e.kind, ErrorKind::InvalidArgument);
    assert!(e.message.contains("stream_window"), "{}", e.message);
    let max = tfms3::config::MAX_STREAM_WINDOW;
    assert!(c.set("stream_window", &(max + 1).to_string()).is_err());
    for (k, v) in [("stream_window", max.to_string()), ("context_size", "2".into()), ("inner_iters", "0".into())] {
        c.set(k, &v).unwrap();
    }
    let mut l = learner(&c);
    let mut plant = Plant::new(50);
    let mut on_ep = |_: &EpisodeInfo| true;
    l.train(&mut plant, 500, &mut on_ep).unwrap();
    let s = *l.stats();
    assert_eq!(s.env_steps, 500);
    assert_eq!(s.search_rounds, 1);
    assert_eq!(s.search_env_steps, 2 * max);
}

/// A learner in the middle of a streaming round (candidate 2 of 10 or later).
fn mid_round() -> Learner {
    let c = cfg("stream");
    let mut l = learner(&c);
    let mut plant = Plant::new(5);
    let mut host = Host::default();
    for _ in 0..300 {
        drive(&mut l, &mut plant, 3, &mut host);
        if l.stream_position().is_some_and(|(_, cand, _, ret)| cand >= 2 && ret != 0.0) {
            return l;
        }
    }
    panic!("no round in progress");
}

/// Issue 33: a round in progress was taken with a configuration edited in mid-round (only
/// subspace_rank and variant = td3 were caught), with search_mode = rollout, or with sums at
/// +-1e308 (the round failed later). Each is refused as corrupt, naming what is wrong.
#[test]
fn a_round_in_progress_is_checked_against_the_checkpoints_configuration() {
    let l = mid_round();
    assert!(tfms3::checkpoint::from_bytes(&tfms3::checkpoint::to_bytes(&l)).is_ok());
    for (k, v) in [
        ("trust_radius", "0.25"),
        ("context_size", "7"),
        ("inner_iters", "3"),
        ("episodes_per_candidate", "2"),
        ("stream_window", "9"),
        ("seed", "5"),
        ("variant", "random"),
        ("search_mode", "rollout"),
    ] {
        let mut bad = tfms3::checkpoint::from_bytes(&tfms3::checkpoint::to_bytes(&l)).unwrap();
        bad.agent.cfg.set(k, v).unwrap();
        let e = tfms3::checkpoint::from_bytes(&tfms3::checkpoint::to_bytes(&bad)).err().unwrap_or_else(|| panic!("{k}: accepted"));
        assert_eq!(e.kind, ErrorKind::CorruptFile, "{k}: {}", e.message);
        assert!(e.message.contains(k), "{k}: {}", e.message);
    }
    // The round's sums: ys (f64s), evals_done, sum, ret, len, steps, then its config text.
    let bytes = tfms3::checkpoint::to_bytes(&l);
    let cfg_len = l.config().to_text().len();
    let end = bytes.len() - (8 + cfg_len);
    let (sum_at, ret_at) = (end - 8 - 8 - 8 - 8, end - 8 - 8 - 8);
    for at in [sum_at, ret_at] {
        for v in [1e308, -1e308, f64::NAN] {
            let mut b = bytes.clone();
            b[at..at + 8].copy_from_slice(&f64::to_le_bytes(v));
            let e = tfms3::checkpoint::from_bytes(&b).err().unwrap_or_else(|| panic!("{v} at {at}: accepted"));
            assert!(e.message.contains("32-bit"), "{}", e.message);
        }
    }
}
