"""tfms3.experiments: spec expansion and validation, the statistics, and a two-trial grid run
on a local Ray instance (2 CPUs; Ray 2.61 has removed `local_mode`, a local instance is the
same scheduler a cluster runs) with the real tfms3-mujoco host, then its report."""

from __future__ import annotations

import csv
import json
import textwrap

import numpy as np
import pytest

from tfms3.experiments import SpecError, parse_spec
from tfms3.experiments import stats as S
from tfms3.experiments.spec import tomllib


def _spec(text: str, check: bool = True):
    return parse_spec(tomllib.loads(textwrap.dedent(text)), None, check)


GRID = """
    name = "g"
    envs = ["HalfCheetah-v5"]
    seeds = [0, 1]
    surrogates = ["gp", "tabpfn"]
    [set]
    search_start = 100000
    [screening_set]
    diag_every = 5
    [[variants]]
    variant = "td3"
    [[variants]]
    variant = "random"
    [[variants]]
    name = "oneshot-16+1"
    variant = "oneshot"
    surrogates = ["pfn"]
    set = { context_size = 16, inner_iters = 1 }
    [[variants]]
    variant = "tfms3"
    [[overrides]]
    name = "base"
    [[overrides]]
    name = "ep2"
    set = { episodes_per_candidate = 2 }
"""


def test_spec_expands_the_grid_seed_major():
    s = _spec(GRID)
    # per seed and override: td3, random (no surrogate), oneshot x pfn, tfms3 x {gp, tabpfn}
    assert len(s.trials) == 2 * 2 * 5
    names = [t.name for t in s.trials]
    assert len(set(names)) == len(names)
    assert names[0] == "halfcheetah-td3-s0" and names[1] == "halfcheetah-td3-ep2-s0"
    assert all(t.seed == 0 for t in s.trials[:10]) and all(t.seed == 1 for t in s.trials[10:])
    by = {t.name: t for t in s.trials}
    td3, one, tf = by["halfcheetah-td3-s0"], by["halfcheetah-oneshot-16+1-pfn-ep2-s1"], by["halfcheetah-tfms3-gp-s0"]
    assert td3.surrogate is None and "diag_every" not in td3.sets, "screening keys only where a surrogate screens"
    assert one.sets == {"search_start": "100000", "diag_every": "5", "context_size": "16", "inner_iters": "1",
                        "episodes_per_candidate": "2"}
    assert tf.group == "tfms3 / gp" and one.group == "oneshot-16+1 / pfn / ep2"
    args = one.host_args()
    assert args[:4] == ["--env", "HalfCheetah-v5", "--variant", "oneshot"]
    assert ["--surrogate", "pfn"] == args[args.index("--surrogate"):args.index("--surrogate") + 2]
    assert "context_size=16" in args


@pytest.mark.parametrize("bad, message", [
    ('envs = ["Walker2d-v5"]', "Walker2d-v5"),
    ('seeds = [0, 0]', "distinct"),
    ('surrogates = ["tabpfn", "xgb"]', "xgb"),
    ('[set]\ntrust_radius = -1.0', "trust_radius"),        # refused by the library's parser
    ('[set]\nno_such_key = 1', "no_such_key"),
    ('[set]\nseed = 3', "set by the grid"),
    ('[set]\naccept = "validated"', "holdout_episodes"),   # refused by the library's validation
    ('[budget]\nsteps = 0', "budget.steps"),
    ('colour = "red"', "colour"),
])
def test_a_spec_that_cannot_work_fails_when_loaded(bad, message):
    base = {"name": "x", "envs": ["HalfCheetah-v5"], "seeds": [0], "variants": ["tfms3"]}
    extra = tomllib.loads(bad)
    raw = {**base, **extra}
    with pytest.raises(SpecError) as e:
        parse_spec(raw)
    assert message in str(e.value)


def test_duplicate_trial_names_are_refused():
    with pytest.raises(SpecError, match="distinct"):
        _spec('name="x"\nenvs=["Ant-v5"]\nseeds=[0]\nvariants=["td3", "td3"]')


def test_statistics_match_reference_values():
    # Reference values from scipy.stats 1.x (t.ppf, t.sf, ttest_ind(equal_var=False), spearmanr).
    assert S.t_ppf(0.975, 4) == pytest.approx(2.7764451, abs=1e-6)
    assert S.t_sf(2.0, 10) == pytest.approx(0.0366940, abs=1e-6)
    t, df, p = S.welch([1, 2, 3, 4, 5], [2, 4, 6, 8, 10])
    assert (t, df, p) == pytest.approx((-1.8973666, 5.8823529, 0.1075312), abs=1e-6)
    assert S.spearman([1, 2, 3, 4, 5], [5, 6, 7, 8, 7]) == pytest.approx(0.8207827, abs=1e-6)
    lo, hi = S.bootstrap_diff([10, 11, 12, 13], [0, 1, 2, 3])
    assert 8 < lo < 10 < hi < 12
    assert S.bootstrap_diff([1, 2], [3, 4]) == S.bootstrap_diff([1, 2], [3, 4]), "own seeded RNG"


def test_binomial_test_and_exact_interval_match_reference_values():
    # R: binom.test(7, 20) gives p = 0.2632 and the interval 0.1539092-0.5921885; for 0 of n the
    # exact upper bound is 1 - 0.025^(1/n) (and the mirror for n of n).
    assert S.binom_test(7, 20, 0.5) == pytest.approx(0.2631760, abs=1e-6)
    assert S.clopper_pearson(7, 20) == pytest.approx((0.1539092, 0.5921885), abs=1e-6)
    assert S.clopper_pearson(0, 10) == pytest.approx((0.0, 1 - 0.025 ** 0.1), abs=1e-9)
    assert S.clopper_pearson(10, 10) == pytest.approx((0.025 ** 0.1, 1.0), abs=1e-9)
    # A pick that is as often in the top 20% as random gives p = 1, and far below the paper's rate a small p.
    assert S.binom_test(4, 20, 0.2) == pytest.approx(1.0)
    assert S.binom_test(3, 17, 0.635) < 1e-3


def test_spearman_verdict_tests_against_the_papers_value_only_with_two_seeds():
    from tfms3.experiments.signal import _spearman_verdict

    # The section's sentence and the verdicts' short answer, which must say the same.
    one, short = _spearman_verdict([0.1], 0.726)
    assert "1 seed: no interval, no test" in one and one.endswith("below it.")
    assert short == "below it (0.100, 1 seed, no test)"
    three, short = _spearman_verdict([0.05, 0.10, 0.20], 0.726)
    assert "over 3 seeds" in three and "does not reach it" in three and "p = " in three
    assert short.startswith("no (0.117 over 3 seeds, p = ")
    long, short = _spearman_verdict([0.70, 0.75, 0.80], 0.726)
    assert ": reaches it" in long and short.startswith("yes (0.750 over 3 seeds")
    # Two seeds far apart: a mean below the paper's value that the interval cannot tell from it.
    long, short = _spearman_verdict([-0.04, 0.19], 0.726)
    assert "cannot rule it out" in long and short.startswith("not ruled out (0.075 over 2 seeds")


SMOKE = """
    name = "smoke"
    envs = ["HalfCheetah-v5"]
    seeds = [3]
    surrogates = ["pfn"]
    [budget]
    steps = 2000
    eval_every = 1000
    eval_episodes = 2
    checkpoint_every = 1000
    [set]
    hidden_sizes = [32, 32]
    batch_size = 64
    start_steps = 500
    search_start = 1000
    search_period = 500
    grad_window = 16
    context_size = 4
    inner_iters = 3
    candidates = 64
    holdout_episodes = 2
    [screening_set]
    diag_every = 1
    diag_pool = 16
    diag_episodes = 1
    [[variants]]
    variant = "random"
    [[variants]]
    variant = "tfms3"
"""


def _rows(p):
    with open(p, newline="") as f:
        return list(csv.DictReader(f))


def test_two_trials_on_local_ray_then_resume_and_report(tmp_path, capsys):
    from tfms3.experiments.report import write_report
    from tfms3.experiments.runner import run_spec, trial_status

    spec_file = tmp_path / "smoke.toml"
    spec_file.write_text(textwrap.dedent(SMOKE))
    from tfms3.experiments import load_spec

    spec = load_spec(spec_file)
    root = tmp_path / "runs"
    assert run_spec(spec, root, num_cpus=2, progress_every=1) == 0
    out = capsys.readouterr().out
    assert "2 trials" in out and "[2/2] done" in out
    for t in spec.trials:
        d = root / t.name
        assert trial_status(root, t) == "done"
        assert json.loads((d / "status.json").read_text())["returncode"] == 0
        ev = _rows(d / "eval.csv")
        assert [int(r["env_step"]) for r in ev] == [0, 1000, 2000]
        rounds = [json.loads(l) for l in (d / "search.jsonl").read_text().splitlines()]
        assert [r["env_step"] for r in rounds] == [1000, 1500, 2000]
        # Held-out check measured (accept = best): its steps outside search_env_steps.
        assert all(r["holdout_base"] is not None for r in rounds)
        assert rounds[-1]["holdout_env_steps"] == 3 * 2 * 2 * 1000
        assert rounds[-1]["search_env_steps"] == 3 * 7 * 1000
        assert int(ev[-1]["total_env_steps"]) == 2000 + 3 * 7 * 1000
        cfg = json.loads((d / "config.json").read_text())
        assert cfg["seed"] == 3 and cfg["variant"] == t.variant
    tf = root / "halfcheetah-tfms3-pfn-s3"
    assert json.loads(tf.joinpath("search.jsonl").read_text().splitlines()[0])["diagnostic"]["pool"] == 16

    # A second run skips finished trials.
    assert run_spec(spec, root, num_cpus=2) == 0
    assert "2 done" in capsys.readouterr().out
    # A trial that looks killed (checkpoint, no "done") resumes from its checkpoint and counts
    # nothing twice.
    (tf / "status.json").unlink()
    assert trial_status(root, spec.trials[1]) == "resume"
    assert run_spec(spec, root, num_cpus=2) == 0
    runs_of_host = [l for l in (tf / "host.log").read_text().splitlines() if l.startswith("# ")]
    assert len(runs_of_host) == 2 and "--resume" in runs_of_host[-1] and "--resume" not in runs_of_host[0]
    assert [int(r["env_step"]) for r in _rows(tf / "eval.csv")] == [0, 1000, 2000]
    # A changed spec does not reuse the folder.
    changed = load_spec(spec_file)
    object.__setattr__(changed.trials[0], "steps", 4000)
    with pytest.raises(ValueError, match="another configuration"):
        run_spec(changed, root, num_cpus=2)

    rep = write_report(root, tmp_path / "report")
    md = rep.read_text()
    for section in ("## Verdicts", "### Learning curves", "### Table I", "### The paper's ordering",
                    "### Search dynamics", "### Screening quality", "### In-round gain against held-out gain",
                    "### Cost", "| random |", "| tfms3 / pfn |"):
        assert section in md, section
    for png in ("curves_halfcheetah.png", "delta_y_halfcheetah.png", "single_round_halfcheetah.png",
                "spearman_halfcheetah.png", "gains_halfcheetah.png"):
        assert (tmp_path / "report" / png).stat().st_size > 5000, png
    # Table I's final value is the trial's own last evaluation.
    last = float(_rows(tf / "eval.csv")[-1]["eval_mean"])
    assert f"{last:,.1f} ± 0.0" in md
    assert (tmp_path / "report" / "spec.toml").is_file()
    assert np.isfinite(last)


OLD_HELP = """usage: tfms3-mujoco --env {HalfCheetah-v5|Ant-v5|Humanoid-v5} --variant {td3|tfms3|oneshot|random}
                    --steps N --seed S --out DIR [--eval-every E] [--eval-episodes 10]
                    [--set key=value]... [--resume] [--assets DIR] [--checkpoint-every C]
                    [--margin-compat on|off] [--quiet]"""
NEW_HELP = OLD_HELP + """
  --resume                continue from DIR/checkpoint.tfms3
  --force                 reuse an existing non-empty DIR, overwriting its files"""
NEWER_HELP = NEW_HELP + """
  --search-envs N         env instances the search rounds roll out on at once"""


def _fake_host(d, help_text, help_rc=0):
    """``d/tfms3-mujoco``: prints ``help_text`` for --help, counts its calls, records its arguments."""
    d.mkdir(parents=True, exist_ok=True)
    host = d / "tfms3-mujoco"
    host.write_text('#!/bin/sh\nd="$(dirname "$0")"\necho x >> "$d/calls"\n'
                    "if [ \"$1\" = --help ]; then\ncat <<'HELP'\n" + help_text + "\nHELP\n"
                    f"exit {help_rc}\nfi\n" 'printf "%s\\n" "$@" > "$d/argv"\n')
    host.chmod(0o755)
    return host


def _calls(host):
    p = host.parent / "calls"
    return len(p.read_text().splitlines()) if p.exists() else 0


def test_force_support_is_read_from_the_help_once_per_binary(tmp_path):
    from tfms3.experiments import runner

    new = _fake_host(tmp_path / "new", NEW_HELP)
    old = _fake_host(tmp_path / "old", OLD_HELP)
    broken = _fake_host(tmp_path / "broken", NEW_HELP, help_rc=1)
    assert runner.host_supports_force(new) is True
    assert runner.host_supports_force(str(new)) is True
    assert _calls(new) == 1  # cached
    assert runner.host_supports_force(old) is False
    assert runner.host_supports_force(old) is False
    assert _calls(old) == 1
    assert runner.host_supports_force(broken) is False  # --help failing: no --force
    assert runner.host_supports_force(tmp_path / "missing") is False
    # A rebuilt binary at the same path is asked again.
    _fake_host(tmp_path / "old", OLD_HELP + "\n  --force                 overwrite")
    assert runner.host_supports_force(old) is True


def test_the_built_host_says_it_knows_force():
    from tfms3.experiments import runner

    host = runner.REPO / "build" / "tfms3-mujoco"
    if not host.is_file():
        pytest.skip("build/tfms3-mujoco not built (make tfms3-mujoco)")
    assert runner.host_supports_force(host) is True
    assert runner.host_flags(host) == {"--force", "--search-envs"}


@pytest.mark.parametrize("help_text, new_args, every_args", [
    (NEWER_HELP, ["--force"], ["--search-envs", "1"]),  # one CPU per trial: one search env
    (NEW_HELP, ["--force"], []),
    (OLD_HELP, [], []),  # a frozen older host: never an option it does not know
])
def test_run_trial_passes_force_to_new_trials_only_on_hosts_that_know_it(tmp_path, help_text, new_args, every_args):
    from tfms3.experiments.runner import run_trial

    host = _fake_host(tmp_path, help_text)
    trial = {"name": "t", "host_args": ["--env", "HalfCheetah-v5", "--steps", "10", "--seed", "0"]}
    fixed = trial["host_args"]
    d = tmp_path / "runs" / "t"
    d.mkdir(parents=True)
    (d / "trial.json").write_text("{}")  # what run_spec leaves there before the host starts
    assert run_trial(trial, str(d), str(host), "/assets")["state"] == "done"
    argv = (tmp_path / "argv").read_text().splitlines()
    base = fixed + ["--out", str(d), "--assets", "/assets"] + every_args
    assert argv == base + new_args
    assert json.loads((d / "status.json").read_text())["command"][1:] == argv
    # A trial with a checkpoint resumes, with no --force.
    (d / "checkpoint.tfms3").write_bytes(b"")
    run_trial(trial, str(d), str(host), "/assets")
    assert (tmp_path / "argv").read_text().splitlines() == base + ["--resume"]
    # run_spec's answer, when given, is used as it is.
    (d / "checkpoint.tfms3").unlink()
    run_trial({**trial, "host_flags": []}, str(d), str(host), "/assets")
    assert (tmp_path / "argv").read_text().splitlines() == fixed + ["--out", str(d), "--assets", "/assets"]


def test_report_keeps_one_record_per_round_the_last_written():
    # A host killed between a round and its next checkpoint logs the round twice (once before
    # the kill, once by the resumed process); the report must count it once, as the run did.
    from tfms3.experiments.report import _unique_rounds

    recs = [{"round": 1, "v": "a"}, {"round": 2, "v": "lost"}, {"round": 2, "v": "kept"}, {"round": 3, "v": "c"}]
    out = _unique_rounds(recs)
    assert [(r["round"], r["v"]) for r in out] == [(1, "a"), (2, "kept"), (3, "c")]


def test_measurement_records_are_not_the_runs_rounds(tmp_path):
    # Probe rounds (a td3 run's) and round designs are logged like rounds but never changed the
    # actor: the loader keeps them apart, one record each (the last written).
    from tfms3.experiments.report import load_trials

    d = tmp_path / "runs" / "t"
    d.mkdir(parents=True)
    (d / "trial.json").write_text(json.dumps({"name": "t", "env": "HalfCheetah-v5", "group": "td3"}))
    recs = [
        {"round": 1, "env_step": 100, "iterations": [], "measure": None},
        {"round": 5, "env_step": 190, "iterations": [], "measure": {"kind": "probe", "applied": False}},
        {"round": 5, "env_step": 190, "iterations": [], "v": "kept", "measure": {"kind": "probe", "applied": False}},
        {"round": 1, "env_step": 300, "iterations": [], "measure": {"kind": "design", "step": 300, "design": 1}},
        {"round": 2, "env_step": 300, "iterations": [], "measure": {"kind": "design", "step": 300, "design": 2}},
        {"env_step": 50, "skipped": "too early", "measure": {"kind": "design"}},
    ]
    (d / "search.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    (t,) = load_trials(tmp_path / "runs")
    assert [r["env_step"] for r in t["rounds"]] == [100]
    assert [(r["round"], r.get("v")) for r in t["probes"]] == [(5, "kept")]
    assert sorted(r["measure"]["design"] for r in t["designs"]) == [1, 2]


MEASURED = """
    name = "measured"
    envs = ["HalfCheetah-v5"]
    seeds = [4]
    surrogates = ["pfn"]
    [budget]
    steps = 2000
    eval_every = 500
    eval_episodes = 1
    checkpoint_every = 1000
    [set]
    hidden_sizes = [32, 32]
    batch_size = 64
    start_steps = 500
    search_start = 1000
    search_period = 500
    grad_window = 16
    context_size = 4
    inner_iters = 2
    candidates = 32
    holdout_episodes = 2
    diag_every = 2
    diag_pool = 12
    diag_episodes = 2
    diag_floor = 3
    design_steps = "1500"
    design_radii = "1,10"
    design_episodes = "1"
    [[variants]]
    variant = "td3"
    set = { probe_every = 1, threads = 2 }
    [[variants]]
    name = "td3-plain"
    variant = "td3"
    set = { threads = 2, design_steps = "", diag_every = 0 }
    [[variants]]
    variant = "tfms3"
"""


def test_a_measured_grid_runs_and_its_report_has_the_signal_sections(tmp_path):
    # End to end on the real host: a td3 trial with probe rounds and a tfms3 trial, both with
    # the signal floor and round designs, then the report's measurement sections.
    from tfms3.experiments import load_spec
    from tfms3.experiments.report import load_trials, write_report
    from tfms3.experiments.runner import run_spec
    from tfms3.experiments.signal import diagnostics

    spec_file = tmp_path / "measured.toml"
    spec_file.write_text(textwrap.dedent(MEASURED))
    root = tmp_path / "runs"
    spec = load_spec(spec_file)
    with pytest.raises(ValueError, match="threads = 2 needs 2 CPUs"):
        run_spec(spec, root, num_cpus=1)
    assert run_spec(spec, root, num_cpus=2) == 0
    assert "--search-envs 2" in (root / "halfcheetah-td3-s4" / "host.log").read_text()
    trials = {t["trial"]["variant_name"]: t for t in load_trials(root)}
    td3, tf = trials["td3"], trials["tfms3"]
    # Rounds (and td3's probes) due at 1000, 1500, 2000, diagnostics at every 2nd (1500). A td3
    # probe runs at the end of the episode its step fell in: 1500's at 2000. td3 has threads = 2,
    # so 2 CPUs from Ray and 2 search envs (the first of them the training env).
    assert td3["rounds"] == [] and [(p["round"], p["env_step"]) for p in td3["probes"]] == [(1, 1000), (2, 2000), (3, 2000)]
    assert [r["env_step"] for r in tf["rounds"]] == [1000, 1500, 2000] and tf["probes"] == []
    assert "--search-envs 2" in (root / "halfcheetah-td3-plain-s4" / "host.log").read_text()
    # Training is the same with the measurements as without them, to the last digit.
    plain = root / "halfcheetah-td3-plain-s4"
    for f in ("progress.csv", "eval.csv"):
        cut = lambda p: [row.split(",")[:4] for row in p.read_text().splitlines()]  # noqa: E731
        assert cut(root / "halfcheetah-td3-s4" / f) == cut(plain / f), f
    for t in (td3, tf):
        assert len(t["designs"]) == 2 * 1 * 3
        assert {d["measure"]["picker"] for d in t["designs"]} == {"pfn", "gp", "random"}
        ds = diagnostics(t)
        assert [d["step"] for d in ds] == [2000 if t is td3 else 1500]
        assert all(d["fresh"].shape == (12, 2) and len(d["floor"]["perturbed"]) == 2 for d in ds)
        np.testing.assert_allclose(ds[0]["fresh"].mean(1), ds[0]["mean"])
    # The measurements changed nothing: td3's evaluation is the same as without them would be is
    # tested in Rust (tests/measure.rs); here their steps are measurement, not interactions.
    ev = _rows(root / "halfcheetah-td3-s4" / "eval.csv")
    assert [int(r["total_env_steps"]) for r in ev] == [0, 500, 1000, 1500, 2000]

    md = write_report(root, tmp_path / "report").read_text()
    for section in ("### The paper's ranking figure and top-1 table", "### Where the signal is",
                    "### Round designs at fixed checkpoints", "| paper: TFM-S3 |", "td3 (probe rounds)",
                    "What limits the ranking:", "Most honest gain per interaction"):
        assert section in md, section
    # The verdicts at the top answer the paper's ranking claims in plain words, per group.
    top = md[:md.index("## Setup")]
    assert "The paper's ranking claims" in top
    picks = [l for l in top.splitlines() if "the top-1 pick lands in the pool's top 20% as often as the paper's 63.5%: " in l]
    assert len(picks) == 2 and picks[0].startswith("- HalfCheetah-v5, td3 (probe rounds): "), picks
    assert picks[1].startswith("- HalfCheetah-v5, tfms3 / pfn: "), picks
    for png in ("ranking_halfcheetah.png", "signal_halfcheetah.png"):
        assert (tmp_path / "report" / png).stat().st_size > 10_000, png
    # 2k-step trials get no paper Table I row (the paper's budget is 1M).
    assert "The paper's Table I at the same budget" not in md


def test_split_half_and_the_paper_table1_row():
    from tfms3.experiments.report import _paper_table1
    from tfms3.experiments.signal import split_half

    rng = np.random.default_rng(0)
    signal = np.linspace(0, 10, 50)
    fresh = signal[:, None] + rng.normal(0, 1, (50, 4))
    rho, ceiling = split_half(fresh)
    assert rho == pytest.approx(S.spearman(fresh[:, :2].mean(1), fresh[:, 2:].mean(1)))
    assert ceiling == pytest.approx(2 * rho / (1 + rho)) and rho < ceiling < 1
    noise = rng.normal(0, 1, (50, 4))
    assert abs(split_half(noise)[0]) < 0.4
    assert np.isnan(split_half(fresh[:, :1])[0])
    run = lambda v, steps: {"trial": {"variant": v, "steps": steps}}  # noqa: E731
    groups = {"td3": [run("td3", 1_000_000)], "tfms3 / tabpfn": [run("tfms3", 1_000_000)]}
    lines = _paper_table1("HalfCheetah-v5", groups)
    assert "| tfms3 | 9,863.4 | 40.5 | 627k |" in lines and "| td3 | 9,624.1 | 39.6 | 713k |" in lines
    assert not any("random" in l for l in lines), "only the grid's own variants"
    assert _paper_table1("HalfCheetah-v5", {"td3": [run("td3", 300_000)]}) == []


def test_cost_table_of_a_partial_grid_counts_only_started_trials():
    # Mid-grid reports: a group with no finished seed shows its running trials, marked, and
    # the seeds that have not started do not enter the means as zeros.
    from tfms3.experiments.report import _cost

    def trial(done, rounds, step):
        return {"done": done, "progress": {"wall_s": [60.0 * step / 1000]} if step else {},
                "eval": {"env_step": [step]} if step else {},
                "rounds": [{"search_env_steps": 100 * (i + 1), "holdout_env_steps": 0,
                            "diagnostic_env_steps": 0, "time_s": {"surrogate": 0.5, "rollouts": 1.0}}
                           for i in range(rounds)]}

    groups = {"a": [trial(False, 4, 140000)] + [trial(False, 0, 0) for _ in range(4)],
              "b": [trial(True, 2, 100000), trial(False, 6, 160000)],
              "c": [trial(False, 0, 0)]}
    rows = {line.split("|")[1].strip(): [c.strip() for c in line.split("|")[2:-1]] for line in _cost(groups)[2:]}
    assert rows["a (1 running)"][1] == "140,000" and rows["a (1 running)"][5] == "4.0"
    assert rows["a (1 running)"][2] == "400"
    # A group with a finished seed reports the finished seeds only.
    assert rows["b"][1] == "100,000" and rows["b"][5] == "2.0"
    assert rows["c (not started)"][1] == "n/a"
    assert rows["c (not started)"][0] == "n/a" and rows["a (1 running)"][0] == "140.0"


def test_cost_table_wall_time_is_median_and_range():
    # One seed that ran beside other work must not move the wall column the way a mean would.
    from tfms3.experiments.report import _cost

    def trial(minutes):
        return {"done": True, "progress": {"wall_s": [60.0 * minutes]}, "eval": {"env_step": [300000]},
                "rounds": []}

    row = _cost({"g": [trial(30), trial(28), trial(85), trial(31), trial(29)]})[2]
    assert row.split("|")[2].strip() == "30.0 (28.0-85.0)"


def test_episodes_table_counts_terminations_and_leaves_out_the_budgets_cut():
    # Ant and Humanoid end episodes early; the table says how often, late in training too, and how
    # long search and held-out rollouts run. A task that never terminates gets no section.
    from tfms3.experiments.report import _episodes

    def trial(lengths, rounds=()):
        steps = np.cumsum(lengths).astype(float)
        return {"done": True, "eval": {"env_step": [steps[-1]]}, "trial": {"steps": int(steps[-1])},
                "progress": {"env_step": steps, "length": np.asarray(lengths, float)}, "rounds": list(rounds)}

    rd = {"round_env_steps": 3200, "rollouts": 32, "holdout_episodes": 10, "round_holdout_env_steps": 8000}
    # 60,000 steps of 1000-step episodes, then 40 of 250 (terminated), then the budget's cut (300).
    lengths = [1000] * 60 + [250] * 40 + [300]
    lines = _episodes({"ant": [trial(lengths, [rd, rd])]})
    assert lines[0] == "### Episodes and termination"
    row = [c.strip() for c in lines[4].split("|")[1:-1]]
    # 100 episodes (the cut one left out), 40 terminated; the last 50k steps hold 40 episodes of
    # 1000 and the 40 of 250.
    assert row[:6] == ["ant", "1", "100", "40%", "80", "50%"]
    assert row[6] == "625"
    assert row[7] == "100" and row[8] == "400"
    # Never terminated: no section, so a HalfCheetah report keeps its text.
    assert _episodes({"hc": [trial([1000] * 20)]}) == []


def test_pool_episodes_say_how_falling_orders_the_diagnosed_pool():
    # From the diagnostic's single_steps: the share that fell, Spearman(length, return), and the
    # ceiling among the candidates that ran to the limit (there the episode ranks the mean exactly,
    # while the fallen ones are ranked backwards, so the full pool's ceiling would be lower).
    from tfms3.experiments.report import _pool_episodes

    steps = [1000.0] * 10 + [300.0] * 10
    single = [1000.0 + k for k in range(10)] + [300.0 + k for k in range(10)]
    mean = [float(k) for k in range(10)] + [float(-k) for k in range(10)]
    diag = {"single_steps": steps, "true_single": single, "true_mean": mean}
    row = _pool_episodes({"ant": [{"rounds": [{"diagnostic": diag}, {"diagnostic": None}]}]})[2]
    cells = [c.strip() for c in row.split("|")[1:-1]]
    assert cells[:4] == ["ant", "1", "20", "50%"]
    assert cells[4].startswith("0.8")  # length orders the pool: the 10 full ahead of the 10 fallen
    assert cells[5] == "1.000 ± 0.000 (1)"
    # No lengths logged (the Ant and HalfCheetah grids' builds): nothing, so their reports keep their text.
    old = {"true_single": single, "true_mean": mean}
    assert _pool_episodes({"ant": [{"rounds": [{"diagnostic": old}]}]}) == []


def test_single_episode_ceiling_ranks_the_pool_by_its_fresh_seed_mean():
    # The ceiling row: the round seed's episode used as the prediction of the fresh-seed mean.
    # Its Spearman and top-x% come from (single, mean), never from the surrogate's prediction.
    from tfms3.experiments.report import _single_vs_mean

    mean = np.arange(10.0)
    pred = -mean  # a surrogate that ranks the pool backwards must not move the ceiling
    rows = [(0, 100000, pred, mean * 2.0 + 1.0, mean),    # the episode orders the pool exactly
            (0, 150000, pred, -mean, mean),               # the episode orders it backwards
            (1, 100000, pred, mean, None)]                # no fresh seeds: no ceiling
    got = _single_vs_mean(rows)
    assert [(s, st) for s, st, _r, _t in got] == [(0, 100000), (0, 150000)]
    assert got[0][2] == pytest.approx(1.0) and got[0][3] == 0.0
    assert got[1][2] == pytest.approx(-1.0) and got[1][3] == 90.0


def test_steps_to_90_percent_is_an_evaluation_step():
    # Table I reads "steps to 90% of final" off the seeds' mean at the evaluation steps they
    # share: an interpolation grid between them would report a step no evaluation was taken at
    # (e.g. 224.37k with evaluations every 10k).
    import numpy as np
    from tfms3.experiments.report import _table1

    steps = np.arange(0.0, 110000.0, 10000.0)
    # Means 0, 10, ..., 80, 95, 100: 90% of the final mean (100) is first reached at 90k. Two
    # seeds either side of the mean, so only their mean crosses there.
    mean, wiggle = np.r_[np.arange(9) * 10.0, 95.0, 100.0], 5.0 * (-1.0) ** np.arange(11)
    a, b = mean + wiggle, mean - wiggle
    run = lambda y: {"done": True, "eval": {"env_step": steps, "eval_mean": y}}
    row = _table1({"g": [run(a), run(b)]})[2]
    assert row.split("|")[-2].strip() == "90k"
    # A seed on another schedule shares no step with the first: the grid fallback still answers.
    other = {"done": True, "eval": {"env_step": steps + 5000.0, "eval_mean": a}}
    assert _table1({"g": [run(a), other]})[2].split("|")[-2].strip() != ""


def test_common_interactions_come_from_finished_seeds(tmp_path):
    # The comparisons at equal total interactions use finished seeds; a running trial's
    # progress must not pull the common x down to where it happens to be.
    import numpy as np
    from tfms3.experiments.report import _curves

    def trial(done, last_total):
        steps = np.array([0.0, 100000.0, 200000.0 if done else 90000.0])
        total = np.array([0.0, 100000.0, last_total])
        return {"done": done, "eval": {"env_step": steps, "total_env_steps": total,
                                       "eval_mean": np.array([0.0, 1.0, 2.0])}}

    groups = {"td3": [trial(True, 200000.0), trial(True, 200000.0)],
              "tfms3": [trial(True, 450000.0)],
              "oneshot": [trial(False, 90000.0)]}
    name, x = _curves("HalfCheetah-v5", groups, tmp_path)
    assert x == 200000.0 and (tmp_path / name).exists()
    _, x_running_only = _curves("HalfCheetah-v5", {"oneshot": groups["oneshot"]}, tmp_path)
    assert x_running_only == 90000.0


def test_overrides_are_compared_with_their_base():
    # A "beyond the paper" grid: every group is tfms3, so the paper's ordering has no pair;
    # each override is tested against its base on final return and held-out gain.
    import numpy as np
    from tfms3.experiments.report import _overrides

    def trial(override, final, gains):
        return {"done": True, "trial": {"override": override, "variant": "tfms3"},
                "eval": {"env_step": np.array([0.0, 300000.0]), "total_env_steps": np.array([0.0, 900000.0]),
                         "eval_mean": np.array([0.0, final])},
                "rounds": [{"holdout_best": g, "holdout_base": 0.0} for g in gains]}

    groups = {"tfms3 / tabpfn": [trial("base", f, [-10.0, 5.0]) for f in (5000.0, 5100.0, 4900.0)],
              "tfms3 / tabpfn / ep2": [trial("ep2", f, [100.0, 120.0 + f / 1000]) for f in (5050.0, 5150.0, 4950.0)],
              "tfms3 / tabpfn / wide": [trial("wide", 5000.0, [])],
              "tfms3 / gp / ep2": [trial("ep2", 1.0, [1.0]) for _ in range(2)]}   # no gp base: no row
    lines, verdicts = _overrides(groups, 900000.0)
    rows = [[c.strip() for c in line.split("|")[1:-1]] for line in lines[2:]]
    ep2 = [r for r in rows if r[0] == "ep2"]
    assert [r[2] for r in ep2] == ["final return, equal training steps", "final return, equal total interactions = 900k",
                                   "held-out gain per round"]
    assert all(r[1] == "tfms3 / tabpfn" for r in ep2)
    assert ep2[0][5] == "50.0" and ep2[0][-1] == "not significant"
    assert ep2[2][3] == "112.5" and ep2[2][4] == "-2.5" and ep2[2][-1] == "higher (p < 0.05)"
    assert [r[-1] for r in rows if r[0] == "wide"] == ["fewer than 2 finished seeds"]
    assert not any("gp" in r[1] for r in rows)
    assert any("held-out gain per round: higher" in v for v in verdicts)
    assert _overrides({"tfms3 / tabpfn": groups["tfms3 / tabpfn"]}, 1.0) == ([], [])


def test_progress_line_gives_a_rate_only_for_a_running_trial(tmp_path):
    # A queued trial that will resume has CSVs from an earlier run but no start time: it must
    # not print a rate (it printed 2.3e13 steps/s, dividing by a zero elapsed time).
    import time

    from tfms3.experiments.runner import progress_line
    from tfms3.experiments.spec import Trial

    t = Trial(name="t", env="HalfCheetah-v5", variant_name="td3", variant="td3", surrogate=None,
              override="base", seed=0, steps=300000, eval_every=10000, eval_episodes=10,
              checkpoint_every=20000)
    d = tmp_path / "t"
    d.mkdir()
    (d / "progress.csv").write_text("env_step,episode,return,length,wall_s\n23000,23,-256.2,1000,2.4\n")
    (d / "status.json").write_text(json.dumps({"state": "interrupted", "start_step": 0}))
    line = progress_line(tmp_path, t)
    assert "23.0k/300k" in line and "- steps/s" in line and "ETA -" in line
    (d / "status.json").write_text(json.dumps({"state": "running", "start_step": 13000,
                                               "started": time.time() - 100.0}))
    line = progress_line(tmp_path, t)
    rate = float(line.split("steps/s")[0].split()[-1])
    assert 90.0 < rate < 110.0 and "ETA 0:4" in line


def test_setup_schedule_shows_each_variants_rollouts_per_round():
    # The equal-budget oneshot's config reads K = 16, T = 16 but it runs 31 + 1; the setup line
    # must not print one trial's K and T as the grid's (it printed K = 16, T = 1 for all).
    from tfms3.experiments.report import _setup

    def trial(group, variant, k, t, diag):
        cfg = {"search_start": 100000, "search_period": 10000, "context_size": k, "inner_iters": t,
               "candidates": 256, "trust_radius": 0.01, "diag_every": diag}
        return {"trial": {"group": group, "variant": variant, "env": "HalfCheetah-v5", "seed": 0,
                          "steps": 300000, "eval_every": 10000, "eval_episodes": 10, "sets": {},
                          "surrogate": None},
                "config": {"config": {} if variant == "td3" else cfg}, "done": True, "status": {}}

    lines = _setup([trial("td3", "td3", 16, 16, 0), trial("oneshot-16+1", "oneshot", 16, 1, 5),
                    trial("oneshot-31+1", "oneshot", 16, 16, 5), trial("random", "random", 16, 16, 0),
                    trial("tfms3", "tfms3", 16, 16, 5)], None)
    sched = next(l for l in lines if l.startswith("- schedule:"))
    groups = next(l for l in lines if l.startswith("- groups"))
    assert "rollouts per round per group" in sched and "N = 256" in sched and "search_start 100,000" in sched
    # The diagnostic is read off the screening variants only: random's 0 does not split it.
    assert "diag_every 5" in sched
    for g, shape in [("oneshot-16+1", "16 + 1"), ("oneshot-31+1", "31 + 1"), ("random", "32 + 0"),
                     ("tfms3", "16 + 16")]:
        part = groups.split(f"**{g}**")[1].split(";")[0]
        assert f"rollouts per round {shape}" in part, (g, part)


def test_setup_schedule_of_a_partial_grid_reads_unstarted_overrides_from_their_spec():
    # An override not yet started has no resolved config: its spec keys (text) stand in, so its
    # value is not reported as the base's; text and resolved values compare as the config reads.
    from tfms3.experiments.report import _setup

    cfg = {"search_start": 100000, "trust_radius": 0.01, "search_to_replay": False, "accept": "best",
           "diag_every": 0, "diag_pool": 256}

    def trial(group, sets, started):
        return {"trial": {"group": group, "variant": "tfms3", "env": "HalfCheetah-v5", "seed": 0,
                          "steps": 300000, "eval_every": 10000, "eval_episodes": 10,
                          "sets": {"search_start": "100000", **sets}, "surrogate": "tabpfn"},
                "config": {"config": dict(cfg)} if started else {}, "done": False, "status": {}}

    lines = _setup([trial("base", {}, True), trial("wide", {"trust_radius": "0.03"}, False),
                    trial("replay", {"search_to_replay": "true"}, False)], None)
    sched = next(l for l in lines if l.startswith("- schedule:"))
    groups = next(l for l in lines if l.startswith("- groups"))
    assert "search_start 100,000" in sched and "trust_radius per group" in sched
    assert "search_to_replay per group" in sched and "accept = best" in sched
    assert "no pool diagnostic" in sched and "diag_pool" not in sched
    base = groups.split("**base**")[1].split(";")[0]
    assert "trust_radius 0.01" in base and "search_to_replay false" in base
    # A group's own spec key is on its line once ("trust_radius = 0.03"), not repeated.
    wide = groups.split("**wide**")[1].split(";")[0]
    assert "trust_radius = 0.03" in wide and "trust_radius 0.03" not in wide


def test_holdout_gain_is_compared_along_the_ordering_between_searching_tiers():
    # tfms3 against oneshot and random, oneshot against random; td3 has no held-out gain and
    # is not compared; a group with one finished seed gets a row that says so.
    import numpy as np
    from tfms3.experiments.report import _holdout_ordering

    def trial(variant, gains, done=True):
        return {"done": done, "trial": {"override": "base", "variant": variant},
                "eval": {"env_step": np.array([0.0, 300000.0]), "eval_mean": np.array([0.0, 1.0])},
                "rounds": [{"holdout_best": g, "holdout_base": 0.0} for g in gains]}

    groups = {"tfms3 / tabpfn": [trial("tfms3", [60.0 + s, 70.0]) for s in range(3)],
              "random": [trial("random", [-5.0 + s, 5.0]) for s in range(3)],
              "oneshot": [trial("oneshot", [1.0]), trial("oneshot", [2.0], done=False)],
              "td3": [trial("td3", []) for _ in range(3)]}
    lines, verdicts = _holdout_ordering(groups)
    rows = {r[0]: r for r in ([c.strip() for c in line.split("|")[1:-1]] for line in lines[2:])}
    assert set(rows) == {"tfms3 / tabpfn ≥ oneshot", "tfms3 / tabpfn ≥ random", "oneshot ≥ random"}
    assert rows["tfms3 / tabpfn ≥ random"][1:4] == ["65.5", "0.5", "65.0"]
    assert rows["tfms3 / tabpfn ≥ random"][-1] == "holds (p < 0.05)"
    assert rows["oneshot ≥ random"][-1].startswith("fewer than 2 finished seeds")
    assert verdicts == ["tfms3 / tabpfn ≥ random on held-out gain per round: holds (p < 0.05)"]
    assert _holdout_ordering({"td3": groups["td3"]}) == ([], [])


def test_the_report_says_where_the_equal_interactions_comparison_stands():
    from tfms3.experiments.report import _interactions_note

    def run(v, total):
        return {"trial": {"variant": v}, "done": True,
                "eval": {"env_step": np.array([0.0, 300000.0]), "total_env_steps": np.array([0.0, total]),
                         "eval_mean": np.array([0.0, 1.0])}}

    groups = {"td3": [run("td3", 300000.0)], "tfms3": [run("tfms3", 972000.0)]}
    (line, _blank) = _interactions_note(groups, 300000.0)
    assert "td3's trials end at 300k" in line and "up to 972k" in line and "made at 300k" in line
    # Nothing to say when td3 reaches about as far, or without td3.
    assert _interactions_note({"td3": [run("td3", 900000.0)], "tfms3": [run("tfms3", 972000.0)]}, 900000.0) == []
    assert _interactions_note({"tfms3": [run("tfms3", 972000.0)]}, 972000.0) == []
