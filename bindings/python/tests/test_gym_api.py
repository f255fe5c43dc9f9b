"""tfms3.gym.train's SB3-style API: callbacks, resume / overwrite of run folders, TensorBoard
scalars, envs without a spec (env_fn)."""

from __future__ import annotations

import csv
import json
import struct

import gymnasium
import numpy as np
import pytest
from gymnasium import spaces

import tfms3
import tfms3.gym as tgym
from tfms3.callbacks import BaseCallback
from conftest import SMALL

#: A tiny tfms3 configuration with search rounds from step 300 on (Pendulum: 200-step episodes).
S3 = dict(SMALL, variant="tfms3", surrogate="gp", start_steps=200, search_start=300, search_period=200,
          grad_window=4, subspace_rank=3, context_size=3, inner_iters=1, candidates=8, hidden_sizes=(16, 16))
STREAM = dict(S3, search_mode="stream", trust_radius=0.5, sample_sigma=0.3)
RUN = dict(eval_every=200, eval_episodes=1, progress=False)


@pytest.fixture(autouse=True)
def _cwd_tmp(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)


def _rows(path):
    with open(path, newline="") as f:
        r = list(csv.reader(f))
    return r[0], [list(map(float, row)) for row in r[1:]]


def _search_records(out):
    # Wall-clock fields are the only ones allowed to differ between identical runs.
    recs = [json.loads(x) for x in (out / "search.jsonl").read_text().splitlines()]
    return [{k: v for k, v in r.items() if k not in ("time_s", "wall_s")} for r in recs]


class Recorder(BaseCallback):
    def __init__(self, stop_on=None):
        super().__init__()
        self.events, self.stop_on = [], stop_on

    def _rec(self, loc):
        self.events.append(loc)
        return not (self.stop_on and self.stop_on(loc))

    on_step = on_episode_end = on_round = on_eval = _rec

    def on_training_start(self, loc):
        self.events.append(loc)

    on_training_end = on_training_start


def test_callback_hooks_see_every_event(tmp_path):
    rec, seen = Recorder(), []
    run = tgym.train("Pendulum-v1", steps=500, seed=1, out=tmp_path / "r", callback=[rec, seen.append], **RUN, **S3)
    with run.agent as agent:
        kinds = [loc.event for loc in rec.events]
        assert [loc.event for loc in seen] == kinds, "a plain callable gets every event"
        assert kinds[0] == "training_start" and kinds[1] == "eval" and kinds[-1] == "training_end"
        steps = [loc.step for loc in rec.events if loc.event == "step"]
        assert steps == list(range(1, 501)) and rec.n_calls == 500 and rec.num_timesteps == 500

        _, prog = _rows(tmp_path / "r" / "progress.csv")
        eps = [loc for loc in rec.events if loc.event == "episode_end"]
        assert [(e.step, e.episodes, e.episode_return, e.episode_length) for e in eps] == \
            [(int(r[0]), int(r[1]), r[2], int(r[3])) for r in prog]
        assert all(e.last_return == e.episode_return for e in eps)

        _, ev = _rows(tmp_path / "r" / "eval.csv")
        evs = [loc for loc in rec.events if loc.event == "eval"]
        assert [(e.step, e.eval_mean, e.eval_std) for e in evs] == [(int(r[0]), r[1], r[2]) for r in ev]
        assert [e.step for e in evs] == [0, 200, 400, 500]

        rounds = [loc for loc in rec.events if loc.event == "round"]
        lines = [json.loads(x) for x in (tmp_path / "r" / "search.jsonl").read_text().splitlines()]
        assert [r.round for r in rounds] == lines and len(rounds) == 2  # due at 300 and 500
        assert [r.search for r in rounds] == run.searches and all(r.step == r.round["env_step"] for r in rounds)
        # Within a step: episode end, round, eval, then on_step.
        at_400 = [loc.event for loc in rec.events if loc.step == 400]
        assert at_400 == ["episode_end", "eval", "step"]
        at_500 = [loc.event for loc in rec.events if loc.step == 500][:3]
        assert at_500 == ["round", "eval", "step"]
        assert rec.events[-1].total_env_steps == agent.stats.total_env_steps > 500
        assert not run.stopped


@pytest.mark.parametrize("hook", ["step", "episode_end", "round", "eval"])
def test_any_hook_stops_training(tmp_path, hook):
    stop_step = {"step": 123, "episode_end": 200, "round": 300, "eval": 200}[hook]
    rec = Recorder(stop_on=lambda loc: loc.event == hook and loc.step >= stop_step)
    run = tgym.train("Pendulum-v1", steps=1000, seed=0, out=tmp_path / "r", callback=rec, **RUN, **S3)
    with run.agent as agent:
        assert run.stopped and agent.stats.env_steps == stop_step
        assert rec.events[-1].event == "training_end" and rec.events[-2].event == "step"
        state = json.loads((tmp_path / "r" / "trainer_state.json").read_text())
        assert state["step"] == stop_step and state["episode_done"] == (stop_step % 200 == 0)
        with tfms3.Agent.load(tmp_path / "r" / "checkpoint.tfms3") as b:
            assert b.stats == agent.stats


def test_callback_type_is_checked(tmp_path):
    with pytest.raises(tfms3.InvalidArgumentError, match="BaseCallback"):
        tgym.train("Pendulum-v1", steps=10, out=tmp_path / "r", callback=42, **RUN, **SMALL)


def test_existing_run_folder_is_refused_unless_resume_or_overwrite(tmp_path):
    out = tmp_path / "r"
    tgym.train("Pendulum-v1", steps=200, out=out, **RUN, **SMALL).agent.close()
    before = (out / "progress.csv").read_text()
    with pytest.raises(FileExistsError, match=r"resume=True.*overwrite=True"):
        tgym.train("Pendulum-v1", steps=200, out=out, **RUN, **SMALL)
    assert (out / "progress.csv").read_text() == before, "a refused run changes nothing"
    (out / "notes.txt").write_text("mine")
    run = tgym.train("Pendulum-v1", steps=200, seed=4, out=out, overwrite=True, **RUN, **SMALL)
    run.agent.close()
    assert json.loads((out / "config.json").read_text())["seed"] == 4
    assert len(_rows(out / "progress.csv")[1]) == 1 and (out / "notes.txt").read_text() == "mine"
    with pytest.raises(tfms3.NotFoundError, match="no checkpoint.tfms3"):
        tgym.train("Pendulum-v1", steps=200, out=tmp_path / "none", resume=True, **RUN)
    with pytest.raises(tfms3.InvalidArgumentError, match="pass one"):
        tgym.train("Pendulum-v1", steps=200, out=out, resume=True, overwrite=True)
    # An empty folder is a new run's.
    (tmp_path / "empty").mkdir()
    tgym.train("Pendulum-v1", steps=0, out=tmp_path / "empty", **RUN, **SMALL).agent.close()


@pytest.mark.parametrize("cfg", [S3, STREAM], ids=["rollout", "stream"])
def test_resume_at_an_episode_end_is_bit_identical(tmp_path, cfg):
    full = tgym.train("Pendulum-v1", steps=800, seed=2, out=tmp_path / "full", **RUN, **cfg)
    stop = Recorder(stop_on=lambda loc: loc.event == "episode_end" and loc.step >= 400)
    part = tgym.train("Pendulum-v1", steps=800, seed=2, out=tmp_path / "part", callback=stop, **RUN, **cfg)
    assert part.stopped and part.agent.stats.env_steps == 400
    part.agent.close()
    rec = Recorder()
    # The run settings come from the folder; repeating them (or a hyperparameter) is allowed.
    res = tgym.train("Pendulum-v1", steps=800, out=tmp_path / "part", resume=True, callback=rec, eval_every=200,
                     progress=False, grad_window=4)
    with full.agent as a, res.agent as b:
        assert rec.events[0].resumed and rec.events[0].step == 400
        assert [loc.step for loc in rec.events if loc.event == "step"] == list(range(401, 801))
        assert b.stats == a.stats and b.stats.search_rounds >= 2
        assert b.actor_params.tobytes() == a.actor_params.tobytes()
        pa, pb = _rows(tmp_path / "full" / "progress.csv"), _rows(tmp_path / "part" / "progress.csv")
        assert pa[0] == pb[0] and [r[:4] for r in pa[1]] == [r[:4] for r in pb[1]]
        assert all(x[4] <= y[4] for x, y in zip(pb[1], pb[1][1:])), "wall_s continues"
        assert _rows(tmp_path / "full" / "eval.csv") == _rows(tmp_path / "part" / "eval.csv")
        assert [e[:2] for e in res.evals] == [e[:2] for e in full.evals]
        assert _search_records(tmp_path / "full") == _search_records(tmp_path / "part")
        meta = json.loads((tmp_path / "part" / "config.json").read_text())
        assert meta["resumed_at"] == [400] and meta["steps"] == 800


def test_periodic_checkpoints_fall_on_episode_ends_and_resume_exactly(tmp_path):
    saved = []

    class Crash(BaseCallback):
        def on_step(self, loc):
            f = tmp_path / "part" / "trainer_state.json"
            state = json.loads(f.read_text()) if f.exists() else None
            if state and (not saved or saved[-1] != state["step"]):
                saved.append(state["step"])
            if loc.step == 470:
                raise RuntimeError("killed")

    full = tgym.train("Pendulum-v1", steps=600, seed=3, out=tmp_path / "full", checkpoint_every=150, **RUN, **S3)
    with pytest.raises(RuntimeError, match="killed"):
        tgym.train("Pendulum-v1", steps=600, seed=3, out=tmp_path / "part", checkpoint_every=150, callback=Crash(),
                   **RUN, **S3)
    assert saved == [200, 400], "due at 150 and 300, written at the next episode end"
    res = tgym.train("Pendulum-v1", steps=600, out=tmp_path / "part", resume=True, progress=False)
    with full.agent as a, res.agent as b:
        assert b.stats == a.stats and b.actor_params.tobytes() == a.actor_params.tobytes()
        assert _rows(tmp_path / "full" / "eval.csv") == _rows(tmp_path / "part" / "eval.csv")
        assert _search_records(tmp_path / "full") == _search_records(tmp_path / "part")


def test_resume_inside_an_episode_and_after_a_crash(tmp_path):
    out = tmp_path / "r"

    def crash(loc):
        if loc.event == "step" and loc.step == 350:
            raise RuntimeError("killed")

    # checkpoint_every=50 with 200-step episodes: checkpoints at 100 (no episode end by then),
    # 200 (an episode end) and 300, inside the second episode; the eval row of step 300 and
    # nothing later was written before the crash.
    with pytest.raises(RuntimeError, match="killed"):
        tgym.train("Pendulum-v1", steps=600, seed=0, out=out, checkpoint_every=50, callback=crash,
                   eval_every=150, eval_episodes=1, progress=False, **S3)
    with pytest.raises(tfms3.InvalidArgumentError, match="eval_every = 150 in the run, 100 given"):
        tgym.train("Pendulum-v1", steps=600, out=out, resume=True, eval_every=100, progress=False)
    with pytest.raises(tfms3.InvalidArgumentError, match="batch_size = 32 in the checkpoint, 64 given"):
        tgym.train("Pendulum-v1", steps=600, out=out, resume=True, batch_size=64, progress=False)
    with pytest.raises(tfms3.InvalidArgumentError, match="trained on 'Pendulum-v1'"):
        tgym.train("MountainCarContinuous-v0", steps=600, out=out, resume=True, progress=False)
    run = tgym.train("Pendulum-v1", steps=600, out=out, resume=True, progress=False)
    with run.agent as agent:
        s = agent.stats
        assert s.env_steps == 600 and not run.stopped
        _, prog = _rows(out / "progress.csv")
        # Episode 1 ends at 200; the episode from 200 was abandoned at the checkpoint (300),
        # the next runs 300..500.
        assert [(r[0], r[1], r[3]) for r in prog] == [(200, 1, 200), (500, 2, 200)]
        assert s.episodes == 2
        _, ev = _rows(out / "eval.csv")
        assert [r[0] for r in ev] == [0, 150, 300, 450, 600], "rows after the checkpoint are not repeated"
        lines = [json.loads(x) for x in (out / "search.jsonl").read_text().splitlines()]
        assert [x["env_step"] for x in lines] == [300, 500]
        assert (out / "progress.csv").read_text().count("env_step") == 1, "appended, one header"
        state = json.loads((out / "trainer_state.json").read_text())
        assert state["step"] == 600 and state["resets"] == 3
    # A run already at its target resumes to nothing; a longer target continues it.
    run = tgym.train("Pendulum-v1", steps=600, out=out, resume=True, progress=False)
    assert run.agent.stats.env_steps == 600 and len(run.evals) == 5
    run.agent.close()


def _scalars(tb_dir):
    """(tag, step, value) of every scalar in the event files, read with tensorboardX's protos
    (TFRecord framing: length, crc, payload, crc)."""
    from tensorboardX.proto.event_pb2 import Event

    out, purges = [], []
    for f in sorted(tb_dir.glob("events.out.tfevents.*")):
        data = f.read_bytes()
        i = 0
        while i < len(data):
            (n,) = struct.unpack("<Q", data[i:i + 8])
            ev = Event.FromString(data[i + 12:i + 12 + n])
            i += 12 + n + 4
            if ev.HasField("session_log"):
                purges.append(ev.step)
            for v in ev.summary.value:
                out.append((v.tag, ev.step, v.simple_value))
    return out, purges


def test_tensorboard_scalars_beside_the_csv(tmp_path):
    pytest.importorskip("tensorboardX", reason="tensorboardX not installed: pip install 'tfms3[tensorboard]'")
    out = tmp_path / "r"
    stop = Recorder(stop_on=lambda loc: loc.event == "step" and loc.step == 300)
    tgym.train("Pendulum-v1", steps=500, seed=0, out=out, tensorboard_log=True, callback=stop, **RUN, **S3).agent.close()
    run = tgym.train("Pendulum-v1", steps=500, out=out, resume=True, tensorboard_log=True, progress=False)
    run.agent.close()
    sc, purges = _scalars(out / "tensorboard")
    assert purges == [301], "the resumed session hides what came after the checkpoint"
    by = {}
    for tag, step, v in sc:
        by.setdefault(tag, []).append((step, v))
    _, ev = _rows(out / "eval.csv")
    assert by["eval/mean_return"] == [(int(r[0]), pytest.approx(r[1], rel=1e-6)) for r in ev]
    assert by["eval_by_total_env_steps/mean_return"] == [(int(r[3]), pytest.approx(r[1], rel=1e-6)) for r in ev]
    _, prog = _rows(out / "progress.csv")
    assert by["rollout/episode_return"] == [(int(r[0]), pytest.approx(r[2], rel=1e-6)) for r in prog]
    assert [s for s, _ in by["search/round"]] == [300, 500] and "search/y0" in by


def test_tensorboard_missing_names_the_extra(tmp_path, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "tensorboardX", None)
    with pytest.raises(ImportError, match=r"pip install 'tfms3\[tensorboard\]'"):
        tgym.train("Pendulum-v1", steps=10, out=tmp_path / "r", tensorboard_log=True, **RUN, **SMALL)
    assert not (tmp_path / "r").exists(), "refused before anything is written"


class Drift(gymnasium.Env):
    """Not registered (no spec): x' = x + a, reward -|x|, 50-step episodes."""

    observation_space = spaces.Box(-np.inf, np.inf, (2,), np.float64)
    action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
    made = 0

    def __init__(self):
        Drift.made += 1

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.x, self.t = float(self.np_random.uniform(-1, 1)), 0
        return np.array([self.x, 0.0]), {}

    def step(self, a):
        self.x += float(a[0])
        self.t += 1
        return np.array([self.x, self.t / 50]), -abs(self.x), False, self.t >= 50, {}


def test_env_without_spec_needs_env_fn(tmp_path):
    env = Drift()
    assert env.spec is None
    with pytest.raises(tfms3.InvalidArgumentError, match="no spec.*env_fn="):
        tgym.train(env, steps=100, out=tmp_path / "a", **RUN, **SMALL)
    with pytest.raises(tfms3.InvalidArgumentError, match="new env on every call"):
        tgym.train(env, env_fn=lambda: env, steps=100, out=tmp_path / "b", **RUN, **SMALL)
    with pytest.raises(tfms3.InvalidArgumentError, match="obs_dim 3"):
        tgym.train(env, env_fn=lambda: tgym.make_env("Pendulum-v1"), steps=100, out=tmp_path / "c", **RUN, **SMALL)
    with pytest.raises(tfms3.InvalidArgumentError, match="env_fn"):
        tgym.train(steps=100, out=tmp_path / "d", **RUN, **SMALL)
    with pytest.raises(tfms3.InvalidArgumentError, match="not both"):
        tgym.train("Pendulum-v1", env_fn=Drift, steps=100, out=tmp_path / "e", **RUN, **SMALL)

    Drift.made = 0
    run = tgym.train(Drift(), env_fn=Drift, steps=300, out=tmp_path / "ok", **RUN, **S3)
    with run.agent as agent:
        assert agent.stats.env_steps == 300 and agent.stats.search_rounds == 1
        assert Drift.made == 3, "the training env plus one evaluation and one search copy"
        assert json.loads((tmp_path / "ok" / "config.json").read_text())["env"] == "Drift"
        assert len(_rows(tmp_path / "ok" / "progress.csv")[1]) == 6
    # td3: no search copy; env=None makes the training env with env_fn too.
    Drift.made = 0
    tgym.train(env_fn=Drift, steps=100, out=tmp_path / "td3", **RUN, **SMALL).agent.close()
    assert Drift.made == 2


def test_cli_refuses_an_existing_run_and_resumes(tmp_path):
    import os
    import subprocess
    import sys

    out = tmp_path / "cli"
    tgym.train("Pendulum-v1", steps=200, seed=5, out=out, variant="td3", eval_every=200, eval_episodes=1,
               progress=False, hidden_sizes=(8,), start_steps=100).agent.close()
    pkg = os.path.dirname(os.path.dirname(os.path.abspath(tfms3.__file__)))
    base = [sys.executable, "-m", "tfms3.gym", "Pendulum-v1", "--out", str(out), "--steps", "400"]
    env = {**os.environ, "PYTHONPATH": pkg}
    r = subprocess.run(base, capture_output=True, text=True, timeout=300, env=env)
    assert r.returncode == 2 and "--resume" in r.stderr and "--overwrite" in r.stderr, r.stderr
    r = subprocess.run(base + ["--resume"], capture_output=True, text=True, timeout=300, env=env)
    assert r.returncode == 0, r.stderr
    assert "after 400 steps" in r.stderr
    _, ev = _rows(out / "eval.csv")
    assert [row[0] for row in ev] == [0, 200, 400]
