"""search_mode = "stream" from Python: rounds on the agent.step stream, no second env, the
step info says where the stream is; the Gymnasium adapter trains in stream mode; and the
early-schedule regression of the adapter (a round due before the gradient window is full)."""

from __future__ import annotations

import json

import pytest

import tfms3
import tfms3.gym as tgym
from conftest import SMALL, PointMass

STREAM = dict(SMALL, variant="tfms3", surrogate="gp", search_mode="stream", start_steps=200, search_start=400,
              search_period=400, grad_window=8, subspace_rank=3, context_size=3, inner_iters=2, candidates=16,
              trust_radius=0.5, sample_sigma=0.3)


def test_stream_rounds_through_step_alone(tmp_path):
    env = PointMass()
    log = tmp_path / "search.jsonl"
    with tfms3.Agent(1, 1, -1.0, 1.0, seed=5, **STREAM) as a:
        a.search_log_path = log
        assert a.config["search_mode"] == "stream"
        obs = env.reset(0)
        act, info = a.step(obs)
        phases, cand_returns = set(), {}
        resets = 1
        while a.stats.search_rounds < 2:
            phase = info.phase
            key = (info.round, info.candidate)
            obs, r, term, trunc = env.step(act)
            act, info = a.step(obs, r, term, trunc)
            phases.add(phase)
            if info.episode_done:
                if phase == "candidate":
                    cand_returns[key] = info.episode_return
                obs = env.reset(resets)
                resets += 1
                act, info = a.step(obs)
            assert env.steps < 20000
        s = a.stats
        assert phases == {"training", "candidate"}
        # (K + T) candidates x 1 episode x 40 steps per round, all counted as search steps.
        assert s.search_env_steps == 2 * 5 * PointMass.horizon
        assert env.steps == s.env_steps + s.search_env_steps, "the library stepped no env of its own"
        lines = [json.loads(l) for l in log.read_text().splitlines()]
        assert [l["search_mode"] for l in lines] == ["stream", "stream"]
        for k, line in enumerate(lines, start=1):
            js = [cand_returns[(k, i)] for i in range(5)]
            assert line["y_best"] == pytest.approx(max(js), rel=1e-12)
        with pytest.raises(tfms3.InvalidStateError, match="search_mode = stream"):
            a.search_round(tfms3.CallbackEnv(PointMass(), 1, 1, -1.0, 1.0))


def test_stream_mode_refuses_a_holdout_at_creation():
    with pytest.raises(tfms3.InvalidArgumentError, match="stream"):
        tfms3.Agent(1, 1, -1.0, 1.0, seed=0, **dict(STREAM, holdout_episodes=2))


@pytest.mark.slow
def test_gym_adapter_trains_in_stream_mode(tmp_path):
    out = tmp_path / "pend"
    run = tgym.train("Pendulum-v1", steps=1200, seed=2, out=out, eval_every=600, eval_episodes=1, progress=False,
                     **dict(STREAM, start_steps=300, search_start=600, search_period=300))
    with run.agent as agent:
        s = agent.stats
        assert s.env_steps == 1200 and s.search_rounds >= 1
        # 5 candidates x one 200-step episode per finished round, plus a round in progress.
        assert s.search_rounds * 1000 <= s.search_env_steps < (s.search_rounds + 1) * 1000
        assert run.searches == [], "no tfms3_search_round call in stream mode"
        lines = [json.loads(l) for l in (out / "search.jsonl").read_text().splitlines()]
        assert len([l for l in lines if "skipped" not in l]) == s.search_rounds
        # progress.csv lists training episodes only (200 steps each).
        rows = (out / "progress.csv").read_text().splitlines()[1:]
        assert len(rows) == s.episodes and all(int(r.split(",")[3]) == 200 for r in rows)


@pytest.mark.parametrize("mode", ["rollout", "stream"])
@pytest.mark.parametrize("sched", [
    dict(search_start=200, start_steps=1000, grad_window=64),   # due long before any snapshot
    dict(search_start=600, start_steps=500, grad_window=1),     # a window of one snapshot
    dict(search_start=600, start_steps=500, grad_window=4, subspace_rank=15),  # rank > snapshots
], ids=["before-window", "window-1", "rank-gt-snapshots"])
def test_gym_adapter_early_schedules(tmp_path, sched, mode):
    # Regression: a round due before the gradient window is full used to raise NameError.
    cfg = dict(SMALL, variant="tfms3", surrogate="gp", search_period=300, context_size=3, inner_iters=1,
               candidates=8, search_mode=mode, **sched)
    run = tgym.train("Pendulum-v1", steps=900, seed=0, out=tmp_path / "p", eval_every=900, eval_episodes=1,
                     progress=False, **cfg)
    with run.agent as agent:
        lines = [json.loads(l) for l in (tmp_path / "p" / "search.jsonl").read_text().splitlines()]
        assert lines, "every due round is either run or logged as skipped"
        done = [l for l in lines if "skipped" not in l]
        assert len(done) == agent.stats.search_rounds
        if mode == "rollout":
            assert len(run.searches) == len(done)
        if sched["start_steps"] > 900:  # no actor update, so no snapshot: every round skipped
            assert not done and all("grad" in l["skipped"] or "snapshot" in l["skipped"] for l in lines)
        else:
            assert done, "the window fills before the end"
            # The rank is at most the number of snapshots, whatever subspace_rank asks.
            assert all(1 <= l["rank"] <= sched["grad_window"] for l in done)
