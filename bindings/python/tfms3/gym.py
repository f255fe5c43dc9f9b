"""Gymnasium adapter: any ``gymnasium.Env`` with a ``Box`` action space as a tfms3 env,
and :func:`train`, a complete training run that writes a run folder.

Run folder (the same files as the C host writes):

``config.json``
    every hyperparameter actually used (``tfms3_config_to_json``) plus the run settings
    (``env``, ``steps``, ``eval_every``, ``eval_episodes``, ``host``).
``progress.csv``
    ``env_step,episode,return,length,wall_s``: one row per finished training episode.
``eval.csv``
    ``env_step,eval_mean,eval_std,total_env_steps``: deterministic-policy evaluations on
    a separate env instance (reset seeds ``seed + 100``, ``seed + 101``, ...);
    ``total_env_steps`` counts training plus search-rollout steps.
``search.jsonl``
    one JSON line per search round, written by the library (``tfms3_search_log_path``).
``checkpoint.tfms3``
    the full training state, saved periodically and at the end.

Training runs in co-simulation mode (:meth:`tfms3.Agent.step`): Python steps the training
env, the library learns from every transition, and when a search round falls due it runs
on a third env instance through :meth:`tfms3.Agent.search_round`, so the training
episode in progress is not cut short. Training episode ``k`` (0-based) is reset with seed
``seed + 1000003 * k``, as ``tfms3_train`` does.
"""

from __future__ import annotations

import csv
import json
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple, Union

from .errors import InvalidStateError

import numpy as np

try:
    import gymnasium
    from gymnasium import spaces
except ImportError as _e:  # pragma: no cover - exercised only without gymnasium
    raise ImportError("tfms3.gym needs gymnasium with its MuJoCo tasks: pip install 'tfms3[gym]'") from _e

from . import _lib
from .agent import Agent, SearchResult
from .env import CallbackEnv
from .errors import InvalidArgumentError
from .progress import make_progress

__all__ = ["GymEnv", "make_env", "train", "RunResult", "EPISODE_SEED_STRIDE", "EVAL_SEED_OFFSET"]

#: Training episode k is reset with seed ``seed + EPISODE_SEED_STRIDE * k`` (as in tfms3_train).
EPISODE_SEED_STRIDE = 1000003
#: Evaluation episodes are reset with seeds ``seed + EVAL_SEED_OFFSET + i``.
EVAL_SEED_OFFSET = 100


def make_env(env: Union[str, "gymnasium.Env"], **kwargs: Any) -> "gymnasium.Env":
    """``gymnasium.make(env, **kwargs)`` for an id, the env itself otherwise."""
    if isinstance(env, str):
        return gymnasium.make(env, **kwargs)
    if kwargs:
        raise InvalidArgumentError("env keyword arguments only apply to an env id")
    return env


class GymEnv(CallbackEnv):
    """A ``gymnasium.Env`` behind the ``tfms3_env`` callback struct.

    * ``reset(seed)`` calls ``env.reset(seed=seed)`` (every episode is seeded by the library).
    * ``step`` passes the action reshaped to the action space's shape and dtype, and returns
      gymnasium's ``terminated`` (terminal state: no bootstrap) and ``truncated`` (time
      limit: bootstrap) flags unchanged.
    * Observations are flattened (``gymnasium.spaces.flatten``) to float64.
    * The action bounds are the ``Box``'s ``low``/``high`` (flattened, float64); they must be
      finite.

    Args:
        env: a ``gymnasium.Env`` or an env id for ``gymnasium.make``.
        **make_kwargs: passed to ``gymnasium.make`` when ``env`` is an id.
    """

    def __init__(self, env: Union[str, "gymnasium.Env"], **make_kwargs: Any) -> None:
        self.gym_env = make_env(env, **make_kwargs)
        a_space = self.gym_env.action_space
        if not isinstance(a_space, spaces.Box):
            raise InvalidArgumentError(
                f"tfms3 needs a continuous (Box) action space, got {type(a_space).__name__}"
            )
        low = np.asarray(a_space.low, dtype=np.float64).reshape(-1)
        high = np.asarray(a_space.high, dtype=np.float64).reshape(-1)
        if not (np.isfinite(low).all() and np.isfinite(high).all()):
            raise InvalidArgumentError("the action space has infinite bounds; tfms3 needs finite ones")
        self.observation_space = self.gym_env.observation_space
        self.action_space = a_space
        self._flat = not isinstance(self.observation_space, spaces.Box)
        obs_dim = int(spaces.flatdim(self.observation_space))
        self._act_shape = a_space.shape
        self._act_dtype = a_space.dtype
        super().__init__(self.gym_env, obs_dim, low.size, low, high)

    def _obs(self, obs: Any) -> np.ndarray:
        if self._flat:
            obs = spaces.flatten(self.observation_space, obs)
        return np.asarray(obs, dtype=np.float64).reshape(-1)

    def reset(self, seed: int) -> np.ndarray:
        obs, _info = self.gym_env.reset(seed=int(seed))
        return self._obs(obs)

    def step(self, action: np.ndarray) -> Tuple[np.ndarray, float, bool, bool]:
        a = np.asarray(action, dtype=self._act_dtype).reshape(self._act_shape)
        obs, reward, terminated, truncated, _info = self.gym_env.step(a)
        return self._obs(obs), float(reward), bool(terminated), bool(truncated)

    def close(self) -> None:
        """Close the gymnasium env."""
        self.gym_env.close()

    @property
    def env_id(self) -> str:
        """The registered id (``"HalfCheetah-v5"``), or the class name."""
        spec = getattr(self.gym_env, "spec", None)
        return spec.id if spec is not None else type(self.gym_env.unwrapped).__name__


@dataclass
class RunResult:
    """What :func:`train` returns."""

    #: The run folder.
    out: Path
    #: The trained agent (open; close it, or use ``with result.agent:``).
    agent: Agent
    #: ``(env_step, eval_mean, eval_std, total_env_steps)`` rows, as in ``eval.csv``.
    evals: List[Tuple[int, float, float, int]] = field(default_factory=list)
    #: Search rounds that ran.
    searches: List[SearchResult] = field(default_factory=list)
    #: Finished training episodes.
    episodes: int = 0
    #: Wall-clock seconds.
    wall_s: float = 0.0

    @property
    def final_eval(self) -> float:
        """The last evaluation's mean return (NaN when none ran)."""
        return self.evals[-1][1] if self.evals else math.nan


def _fmt(x: float) -> str:
    return repr(float(x))


def train(
    env: Union[str, "gymnasium.Env"],
    variant: str = "tfms3",
    steps: int = 1_000_000,
    seed: int = 0,
    out: Union[str, os.PathLike] = "runs/run",
    eval_every: int = 5000,
    eval_episodes: int = 10,
    checkpoint_every: Optional[int] = None,
    progress: Optional[bool] = None,
    env_kwargs: Optional[Dict[str, Any]] = None,
    **config: Any,
) -> RunResult:
    """Train an agent on a gymnasium env and write the run folder (see the module docstring).

    Args:
        env: env id (``"HalfCheetah-v5"``) or a ``gymnasium.Env`` factory-made env. With an id,
            three instances are made: training, evaluation and search rollouts. With an env
            object, the evaluation and search instances are made from its ``spec``.
        variant: ``"td3"``, ``"tfms3"``, ``"oneshot"`` or ``"random"``.
        steps: training env steps.
        seed: agent seed; training episodes are reset with ``seed + 1000003 * k`` and the
            evaluation env with ``seed + 100 + i``.
        out: run folder (created; existing files in it are replaced).
        eval_every: evaluate every this many training steps (and at step 0 and at the end).
        eval_episodes: episodes per evaluation.
        checkpoint_every: save ``checkpoint.tfms3`` every this many steps (default:
            ``eval_every``) and at the end.
        progress: show a progress bar; ``None`` = only when stdout is a terminal.
        env_kwargs: keyword arguments for ``gymnasium.make`` (e.g. ``max_episode_steps``).
        **config: agent hyperparameters (``tfms3_config_set`` names).

    Returns:
        A :class:`RunResult` holding the trained agent.
    """
    if int(steps) < 0 or int(eval_every) <= 0 or int(eval_episodes) <= 0:
        raise InvalidArgumentError("steps must be >= 0, eval_every and eval_episodes >= 1")
    env_kwargs = dict(env_kwargs or {})
    if isinstance(env, str):
        train_env = GymEnv(env, **env_kwargs)
        eval_env, search_env = GymEnv(env, **env_kwargs), GymEnv(env, **env_kwargs)
    else:
        if env_kwargs:
            raise InvalidArgumentError("env_kwargs only apply when env is an id")
        if env.spec is None:
            raise InvalidArgumentError("pass an env id, or an env made by gymnasium.make (it needs a spec)")
        train_env = GymEnv(env)
        eval_env, search_env = GymEnv(gymnasium.make(env.spec)), GymEnv(gymnasium.make(env.spec))
    ckpt_every = int(checkpoint_every) if checkpoint_every else int(eval_every)
    out_dir = Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)

    agent = Agent(train_env.obs_dim, train_env.act_dim, train_env.act_low, train_env.act_high,
                  seed=seed, variant=variant, **config)
    try:
        result = _run(agent, train_env, eval_env, search_env, int(steps), int(seed), out_dir,
                      int(eval_every), int(eval_episodes), ckpt_every, progress, variant)
    except BaseException:
        agent.close()
        raise
    finally:
        for e in (train_env, eval_env, search_env):
            e.close()
    return result


def _run(agent: Agent, train_env: GymEnv, eval_env: GymEnv, search_env: GymEnv, steps: int, seed: int,
         out_dir: Path, eval_every: int, eval_episodes: int, ckpt_every: int, progress: Optional[bool],
         variant: str) -> RunResult:
    cfg = agent.config
    meta = dict(cfg)
    meta.update({
        "env": train_env.env_id,
        "variant": cfg.get("variant", variant),
        "steps": steps,
        "eval_every": eval_every,
        "eval_episodes": eval_episodes,
        "eval_seed": seed + EVAL_SEED_OFFSET,
        "host": "python",
        "library_version": _lib.version(),
    })
    (out_dir / "config.json").write_text(json.dumps(meta, indent=2) + "\n")
    search_log = out_dir / "search.jsonl"
    search_log.write_text("")
    agent.search_log_path = search_log
    ckpt = out_dir / "checkpoint.tfms3"
    res = RunResult(out=out_dir, agent=agent)
    t0 = time.perf_counter()

    with open(out_dir / "progress.csv", "w", newline="") as pf, open(out_dir / "eval.csv", "w", newline="") as ef:
        pw, ew = csv.writer(pf), csv.writer(ef)
        pw.writerow(["env_step", "episode", "return", "length", "wall_s"])
        ew.writerow(["env_step", "eval_mean", "eval_std", "total_env_steps"])
        bar = make_progress(steps, progress)

        def evaluate(step: int) -> None:
            m, s = agent.evaluate(eval_env, eval_episodes, seed + EVAL_SEED_OFFSET)
            total = agent.stats.total_env_steps
            res.evals.append((step, m, s, total))
            ew.writerow([step, _fmt(m), _fmt(s), total])
            ef.flush()
            bar.update(step, eval_return=m)

        evaluate(0)
        # search_mode = stream: rounds run on this stream itself (candidate episodes come
        # between training episodes), so there is no search_round call, and only training
        # transitions (info.env_steps) advance the step count.
        stream = cfg.get("search_mode") == "stream"
        episode = 0
        resets = 0
        obs = train_env.reset(seed)
        action, info = agent.step(obs)
        step = 0
        last_return = math.nan
        while step < steps:
            obs, reward, terminated, truncated = train_env.step(action)
            was_candidate = info.phase == "candidate"
            action, info = agent.step(obs, reward, terminated, truncated)
            before = step
            step = info.env_steps if stream else step + 1
            if info.episode_done:
                if not was_candidate:
                    episode += 1
                    last_return = info.episode_return
                    pw.writerow([info.env_steps, episode, _fmt(info.episode_return), info.episode_length,
                                 f"{time.perf_counter() - t0:.3f}"])
                    pf.flush()
                resets += 1
                obs = train_env.reset(seed + EPISODE_SEED_STRIDE * resets)
                action, info = agent.step(obs)
            if step == before:
                continue  # a candidate step: no training step, nothing scheduled
            if info.search_due and not stream:
                try:
                    res.searches.append(agent.search_round(search_env))
                except InvalidStateError as e:
                    # Due, but not possible yet (fewer than grad_window gradient snapshots):
                    # skipped (the library clears search_due) and logged, as
                    # library-driven training does.
                    with open(out_dir / "search.jsonl", "a") as f:
                        f.write(json.dumps({"env_step": info.env_steps, "skipped": str(e)}) + "\n")
            if step % eval_every == 0 or step == steps:
                evaluate(step)
            if step % ckpt_every == 0:
                agent.save(ckpt)
            bar.update(step, episodes=episode, last_return=last_return)
        if steps % ckpt_every != 0 or steps == 0:
            agent.save(ckpt)
        bar.close()
    res.episodes = episode
    res.wall_s = time.perf_counter() - t0
    return res


def _main(argv: Optional[List[str]] = None) -> int:
    """``python -m tfms3.gym ENV --steps N --out DIR [key=value ...]``."""
    import argparse

    p = argparse.ArgumentParser(prog="python -m tfms3.gym", description="Train tfms3 on a gymnasium env.")
    p.add_argument("env")
    p.add_argument("--variant", default="tfms3")
    p.add_argument("--steps", type=int, default=1_000_000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None)
    p.add_argument("--eval-every", type=int, default=5000)
    p.add_argument("--eval-episodes", type=int, default=10)
    p.add_argument("config", nargs="*", help="hyperparameters as key=value (tfms3_config_set names)")
    a = p.parse_intermixed_args(argv)
    cfg = {}
    for kv in a.config:
        if "=" not in kv:
            p.error(f"expected key=value, got {kv!r}")
        k, v = kv.split("=", 1)
        cfg[k.strip()] = v
    out = a.out or f"runs/{a.env}-{a.variant}-s{a.seed}"
    r = train(a.env, a.variant, a.steps, a.seed, out, a.eval_every, a.eval_episodes, **cfg)
    print(f"{out}: final eval {r.final_eval:.2f} after {a.steps} steps ({r.wall_s:.1f} s)", file=sys.stderr)
    r.agent.close()
    return 0


if __name__ == "__main__":
    sys.exit(_main())
