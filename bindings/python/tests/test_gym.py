"""The Gymnasium adapter and tfms3.gym.train run folders (Pendulum-v1, HalfCheetah-v5)."""

from __future__ import annotations

import csv
import json

import gymnasium
import numpy as np
import pytest
from gymnasium import spaces

import tfms3
import tfms3.gym as tgym


@pytest.fixture(autouse=True)
def _cwd_tmp(tmp_path, monkeypatch):
    """MuJoCo writes MUJOCO_LOG.TXT (a deprecation warning of HalfCheetah's XML) to the cwd."""
    monkeypatch.chdir(tmp_path)


def _rows(path):
    with open(path, newline="") as f:
        r = csv.reader(f)
        header = next(r)
        return header, [list(map(float, row)) for row in r]


class FlagEnv(gymnasium.Env):
    """Terminates when the action is above 0.5; a Dict observation (flattened by the adapter)."""

    observation_space = spaces.Dict({"a": spaces.Box(-1, 1, (2,), np.float32),
                                     "b": spaces.Box(-1, 1, (1,), np.float32)})
    action_space = spaces.Box(np.array([-1.0, -2.0], np.float32), np.array([1.0, 2.0], np.float32))

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.last_seed = seed
        return {"a": np.array([0.1, 0.2], np.float32), "b": np.array([0.3], np.float32)}, {}

    def step(self, action):
        self.last_action = action
        obs = {"a": np.array([0.5, 0.6], np.float32), "b": np.array([0.7], np.float32)}
        return obs, 1.5, bool(action[0] > 0.5), False, {}


def test_gym_env_adapter_semantics():
    e = tgym.GymEnv(gymnasium.wrappers.TimeLimit(FlagEnv(), max_episode_steps=3))
    assert (e.obs_dim, e.act_dim) == (3, 2)
    np.testing.assert_array_equal(e.act_low, [-1, -2])
    np.testing.assert_array_equal(e.act_high, [1, 2])
    obs = e.reset(12345)
    assert obs.dtype == np.float64 and obs.shape == (3,) and e.gym_env.unwrapped.last_seed == 12345
    np.testing.assert_allclose(obs, [0.1, 0.2, 0.3], rtol=1e-6)
    o, r, te, tr = e.step(np.array([0.9, 0.0]))
    assert te is True and tr is False and r == 1.5
    assert e.gym_env.unwrapped.last_action.dtype == np.float32
    e.reset(1)
    e.step(np.zeros(2))
    e.step(np.zeros(2))
    assert e.step(np.zeros(2))[2:] == (False, True)  # the time limit truncates


def test_gym_env_rejects_discrete_and_unbounded_actions():
    with pytest.raises(tfms3.InvalidArgumentError, match="Box"):
        tgym.GymEnv("CartPole-v1")

    class Unbounded(FlagEnv):
        action_space = spaces.Box(-np.inf, np.inf, (2,), np.float32)

    with pytest.raises(tfms3.InvalidArgumentError, match="infinite"):
        tgym.GymEnv(Unbounded())


def test_agent_on_gym_env_and_terminated_flag_reaches_library():
    env = tgym.GymEnv(gymnasium.wrappers.TimeLimit(FlagEnv(), max_episode_steps=20))
    with tfms3.Agent(env.obs_dim, env.act_dim, env.act_low, env.act_high, variant="td3",
                     hidden_sizes=(8,), start_steps=100) as a:
        eps = []
        a.train(env, 60, on_episode=eps.append)
        # Random actions in [-1, 1]: the episode terminates when a[0] > 0.5.
        assert eps and any(e.terminated for e in eps)
        assert all(e.terminated or e.length == 20 for e in eps)
        m, _ = a.evaluate(env, 2, seed=5)
        assert m == pytest.approx(1.5 * np.ceil(m / 1.5))  # every reward is 1.5


def test_pendulum_evaluation_is_seeded():
    env = tgym.GymEnv("Pendulum-v1")
    with tfms3.Agent(env.obs_dim, env.act_dim, env.act_low, env.act_high, variant="td3", hidden_sizes=(16,)) as a:
        m1 = a.evaluate(env, 3, seed=11)
        m2 = a.evaluate(tgym.GymEnv("Pendulum-v1"), 3, seed=11)
        m3 = a.evaluate(env, 3, seed=12)
        assert m1 == m2 and m1 != m3
        raw = gymnasium.make("Pendulum-v1")
        assert a.evaluate(raw, 3, seed=11) == m1


@pytest.mark.slow
def test_pendulum_td3_improves(tmp_path):
    run = tgym.train("Pendulum-v1", variant="td3", steps=8000, seed=0, out=tmp_path / "pend", eval_every=4000,
                     eval_episodes=10, hidden_sizes=(64, 64), start_steps=1000, batch_size=128,
                     lr_actor=1e-3, lr_critic=1e-3, progress=False)
    with run.agent:
        untrained, final = run.evals[0][1], run.evals[-1][1]
        # An untrained policy scores about -1250..-1550 on Pendulum; TD3 with these settings
        # reached -170..-325 after 8000 steps over seeds 0-3 (measured), so the margins are wide.
        assert run.evals[-1][0] == 8000
        assert final > untrained + 500, run.evals
        assert final > -700, run.evals


def test_halfcheetah_td3_run_folder(tmp_path):
    out = tmp_path / "hc"
    run = tgym.train("HalfCheetah-v5", variant="td3", steps=2000, seed=3, out=out, eval_every=1000,
                     eval_episodes=2, hidden_sizes=(64, 64), start_steps=1000, batch_size=64, progress=False)
    with run.agent as agent:
        cfg = json.loads((out / "config.json").read_text())
        assert cfg["env"] == "HalfCheetah-v5" and cfg["variant"] == "td3" and cfg["seed"] == 3
        assert set(tfms3.default_config()) <= set(cfg)
        assert cfg["hidden_sizes"] == [64, 64] and cfg["start_steps"] == 1000 and cfg["eval_episodes"] == 2

        header, prog = _rows(out / "progress.csv")
        assert header == ["env_step", "episode", "return", "length", "wall_s"]
        assert [r[0] for r in prog] == [1000, 2000] and [r[1] for r in prog] == [1, 2]
        assert all(r[3] == 1000 for r in prog)
        assert all(np.isfinite(r[2]) and r[4] >= 0 for r in prog)
        assert prog[1][2] == pytest.approx(agent.stats.last_episode_return)

        header, ev = _rows(out / "eval.csv")
        assert header == ["env_step", "eval_mean", "eval_std", "total_env_steps"]
        assert [r[0] for r in ev] == [0, 1000, 2000]
        assert all(r[3] == r[0] for r in ev)  # td3: no search rollouts
        assert ev[-1][1] == pytest.approx(run.final_eval)
        assert (out / "search.jsonl").read_text() == ""

        s = agent.stats
        assert s.env_steps == 2000 and s.episodes == 2 and s.search_rounds == 0 and s.updates > 0
        with tfms3.Agent.load(out / "checkpoint.tfms3") as b:
            assert b.stats == s and b.actor_params.tobytes() == agent.actor_params.tobytes()
            assert (b.obs_dim, b.act_dim) == (17, 6)


def test_halfcheetah_tfms3_search_rounds(tmp_path):
    out = tmp_path / "hc_s3"
    run = tgym.train("HalfCheetah-v5", variant="tfms3", surrogate="gp", steps=1500, seed=1, out=out,
                     eval_every=750, eval_episodes=1, env_kwargs={"max_episode_steps": 100},
                     hidden_sizes=(32, 32), start_steps=500, batch_size=64, search_start=1000, search_period=250,
                     grad_window=8, subspace_rank=4, context_size=4, inner_iters=2, candidates=32, progress=False)
    with run.agent as agent:
        s = agent.stats
        assert len(run.searches) == s.search_rounds >= 2
        assert all(r.rollouts == 4 + 2 and r.env_steps > 0 for r in run.searches)
        assert s.search_env_steps == sum(r.env_steps for r in run.searches)
        lines = (out / "search.jsonl").read_text().splitlines()
        assert len(lines) == s.search_rounds and all(json.loads(x) for x in lines)
        _, ev = _rows(out / "eval.csv")
        assert ev[-1][3] == s.env_steps + s.search_env_steps > ev[-1][0]


def test_search_envs_roll_out_in_parallel_bit_identically(tmp_path):
    """search_envs=3: the rounds run on three Gymnasium instances through the library's
    threads, and the run (actor, counters, round log without timings, evaluations) is the same
    as with one; a bad count is refused before anything runs."""
    import re

    kw = dict(variant="tfms3", surrogate="gp", steps=1200, seed=2, eval_every=600, eval_episodes=1,
              env_kwargs={"max_episode_steps": 100}, hidden_sizes=(32, 32), start_steps=500, batch_size=64,
              search_start=900, search_period=300, grad_window=8, subspace_rank=4, context_size=4, inner_iters=2,
              candidates=32, episodes_per_candidate=2, holdout_episodes=2, diag_every=1, diag_pool=6,
              diag_episodes=1, progress=False)
    runs = {n: tgym.train("HalfCheetah-v5", out=tmp_path / f"p{n}", search_envs=n, **kw) for n in (1, 3)}

    def untimed(p):
        return re.sub(r'"time_s":\{[^}]*\}|"wall_s":[-0-9.e+]+', "", p.read_text())

    with runs[1].agent as a1, runs[3].agent as a3:
        assert a1.stats.search_rounds == 2
        assert a3.stats == a1.stats
        assert a3.actor_params.tobytes() == a1.actor_params.tobytes()
    assert untimed(tmp_path / "p3" / "search.jsonl") == untimed(tmp_path / "p1" / "search.jsonl")
    assert (tmp_path / "p3" / "eval.csv").read_text() == (tmp_path / "p1" / "eval.csv").read_text()
    for bad in (0, 2000, 1.5, True):
        with pytest.raises(tfms3.InvalidArgumentError, match="search_envs"):
            tgym.train("HalfCheetah-v5", out=tmp_path / "bad", search_envs=bad, **kw)
    assert not (tmp_path / "bad").exists()


def test_search_round_parallel_reraises_a_callback_error_and_refuses_shared_instances():
    class Boom(tfms3.CallbackEnv):
        def reset(self, seed):
            raise RuntimeError(f"no reset for seed {seed}")

        def step(self, action):
            return np.zeros(3), 0.0, False, True

    with tfms3.Agent(3, 1, [-1.0], [1.0], seed=0, variant="random", hidden_sizes=(8, 8), start_steps=10,
                     batch_size=8, grad_window=2, subspace_rank=2, context_size=4, inner_iters=0,
                     search_start=10**9) as a:
        ok = tfms3.CallbackEnv(None, 3, 1, -1.0, 1.0)
        ok.reset = lambda seed: np.zeros(3)
        ok.step = lambda action: (np.zeros(3), 0.0, False, True)
        a.train(ok, 60)
        with pytest.raises(tfms3.InvalidArgumentError, match="twice"):
            a.search_round_parallel([ok, ok])
        with pytest.raises(tfms3.InvalidArgumentError, match="at least one"):
            a.search_round_parallel([])
        with pytest.raises(tfms3.CallbackFailedError, match="RuntimeError: no reset for seed"):
            a.search_round_parallel([Boom(None, 3, 1, -1.0, 1.0) for _ in range(3)])
        # The failed round changed nothing: the next one runs in full.
        assert a.stats.search_rounds == 0
        assert a.search_round_parallel([ok]).rollouts == 4


def test_train_cli_and_config_values_from_text(tmp_path):
    import os
    import subprocess
    import sys

    pkg = os.path.dirname(os.path.dirname(os.path.abspath(tfms3.__file__)))
    out = tmp_path / "cli"
    r = subprocess.run([sys.executable, "-m", "tfms3.gym", "Pendulum-v1", "--variant", "td3", "--steps", "300",
                        "--eval-every", "300", "--eval-episodes", "1", "--seed", "5", "--out", str(out),
                        "hidden_sizes=16,8", "start_steps=100", "common_seed=false"],
                       capture_output=True, text=True, timeout=300, env={**os.environ, "PYTHONPATH": pkg})
    assert r.returncode == 0, r.stderr
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["hidden_sizes"] == [16, 8] and cfg["seed"] == 5 and cfg["common_seed"] is False
    _, ev = _rows(out / "eval.csv")
    assert [row[0] for row in ev] == [0, 300]
    _, prog = _rows(out / "progress.csv")
    assert [row[0] for row in prog] == [200]  # Pendulum episodes are 200 steps


def test_progress_displays():
    import io

    from tfms3 import progress

    assert isinstance(progress.make_progress(10, False), progress.NullProgress)
    buf = io.StringIO()
    p = progress.LineProgress(10, stream=buf)
    p.update(5, episodes=2, last_return=-3.25)
    p.update(10, eval_return=7.5)
    p.close()
    text = buf.getvalue()
    assert "10/10" in text and "ep 2" in text and "ret -3.2" in text and "eval 7.5" in text
