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
``trainer_state.json``
    what the trainer adds to the checkpoint for ``resume=True``: its counters, whether the
    checkpoint fell on a training episode's end, and the sizes of the logs at that moment.
``tensorboard/``
    with ``tensorboard_log=True``: TensorBoard event files (tensorboardX) with the same
    numbers as the CSV files.

A new run refuses a folder that is not empty; ``overwrite=True`` replaces the run files in
it, ``resume=True`` continues the run from its checkpoint.

Training runs in co-simulation mode (:meth:`tfms3.Agent.step`): Python steps the training
env, the library learns from every transition, and when a search round falls due it runs
on a third env instance through :meth:`tfms3.Agent.search_round`, so the training
episode in progress is not cut short. Training episode ``k`` (0-based) is reset with seed
``seed + 1000003 * k``, as ``tfms3_train`` does. A round that falls due with the last step of
an episode runs before the next episode starts (as in ``tfms3_train``).

Resuming (``resume=True``) is bit-identical to never having stopped when the checkpoint fell
on the end of a training episode: the periodic checkpoints do whenever an episode ends
within ``checkpoint_every`` steps of their due step, and so does a stop from a callback's
``on_episode_end``. The library's checkpoint holds the
whole agent, but the env's state is not saved, so a checkpoint taken inside an episode
resumes with that episode abandoned (its transitions stay in the replay buffer; it gets no
``progress.csv`` row) and the next episode seed. Either way the counters continue, and the
CSV logs and ``search.jsonl`` are cut back to the checkpoint (rows written after it, by a run
that crashed, are dropped) and appended to.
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
from typing import Any, Callable, Dict, List, Optional, Tuple, Union

import numpy as np

try:
    import gymnasium
    from gymnasium import spaces
except ImportError as _e:  # pragma: no cover - exercised only without gymnasium
    raise ImportError("tfms3.gym needs gymnasium with its MuJoCo tasks: pip install 'tfms3[gym]'") from _e

from . import _lib
from .agent import Agent, SearchResult, _config_json, _make_config
from .callbacks import BaseCallback, CallbackLike, CallbackList, CallbackLocals, make_callback
from .env import CallbackEnv
from .errors import CorruptFileError, InvalidArgumentError, InvalidStateError, NotFoundError
from .progress import make_progress

__all__ = ["GymEnv", "make_env", "train", "RunResult", "EPISODE_SEED_STRIDE", "EVAL_SEED_OFFSET", "RUN_FILES",
           "BaseCallback", "CallbackList", "CallbackLocals"]

#: Training episode k is reset with seed ``seed + EPISODE_SEED_STRIDE * k`` (as in tfms3_train).
EPISODE_SEED_STRIDE = 1000003
#: Evaluation episodes are reset with seeds ``seed + EVAL_SEED_OFFSET + i``.
EVAL_SEED_OFFSET = 100

CHECKPOINT = "checkpoint.tfms3"
STATE_FILE = "trainer_state.json"
TENSORBOARD_DIR = "tensorboard"
#: The files of a run folder (``overwrite=True`` deletes these, and nothing else but the
#: event files in ``tensorboard/``).
RUN_FILES = ("config.json", "progress.csv", "eval.csv", "search.jsonl", CHECKPOINT, STATE_FILE)
#: Cut back to their size at the checkpoint on resume.
_LOGS = ("progress.csv", "eval.csv", "search.jsonl")
_STATE_FORMAT = 1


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
    #: ``(env_step, eval_mean, eval_std, total_env_steps)`` rows, as in ``eval.csv`` (with
    #: ``resume``, the earlier sessions' rows too).
    evals: List[Tuple[int, float, float, int]] = field(default_factory=list)
    #: Search rounds that ran in this call (``search_mode = "rollout"``).
    searches: List[SearchResult] = field(default_factory=list)
    #: Finished training episodes of the whole run.
    episodes: int = 0
    #: Wall-clock seconds of this call.
    wall_s: float = 0.0
    #: Whether a callback stopped training before ``steps``.
    stopped: bool = False

    @property
    def final_eval(self) -> float:
        """The last evaluation's mean return (NaN when none ran)."""
        return self.evals[-1][1] if self.evals else math.nan


def _fmt(x: float) -> str:
    return repr(float(x))


def _env_copies(env: Union[None, str, "gymnasium.Env"], env_fn: Optional[Callable[[], "gymnasium.Env"]],
                env_kwargs: Dict[str, Any]) -> Tuple[GymEnv, Callable[[], GymEnv]]:
    """The training env and a factory of the evaluation / search copies."""
    if env_fn is not None and not callable(env_fn):
        raise InvalidArgumentError(f"env_fn must be a callable returning a new gymnasium.Env, got {type(env_fn).__name__}")
    if isinstance(env, str):
        if env_fn is not None:
            raise InvalidArgumentError("pass either an env id or env_fn, not both (the id already makes the copies)")
        return GymEnv(env, **env_kwargs), lambda: GymEnv(env, **env_kwargs)
    if env_kwargs:
        raise InvalidArgumentError("env_kwargs only apply when env is an id")
    if env is None:
        if env_fn is None:
            raise InvalidArgumentError("pass an env id, a gymnasium.Env, or env_fn (a callable making the env)")
        first = env_fn()
    else:
        first = env
        if env_fn is None:
            spec = getattr(env, "spec", None)
            if spec is None:
                raise InvalidArgumentError(
                    f"the env ({type(env).__name__}) has no spec, so tfms3.gym.train cannot make the copies that "
                    "evaluation and search rounds run on: pass env_fn=, a callable returning a new instance "
                    "(e.g. env_fn=lambda: MyEnv()), or register the env and pass its id")
            env_fn = lambda: gymnasium.make(spec)  # noqa: E731
    train_env = GymEnv(first)

    def copy() -> GymEnv:
        # The copies step while the training episode is in progress: a shared instance would
        # silently corrupt that episode, so identity and spaces are checked.
        e = env_fn()
        if e is first or e is train_env.gym_env:
            raise InvalidArgumentError("env_fn must return a new env on every call, not the training env itself")
        g = GymEnv(e)
        if (g.obs_dim, g.act_dim) != (train_env.obs_dim, train_env.act_dim) or not (
                np.array_equal(g.act_low, train_env.act_low) and np.array_equal(g.act_high, train_env.act_high)):
            g.close()
            raise InvalidArgumentError(
                f"env_fn made an env with obs_dim {g.obs_dim}, act_dim {g.act_dim} (or other action bounds), "
                f"the training env has obs_dim {train_env.obs_dim}, act_dim {train_env.act_dim}")
        return g

    return train_env, copy


def _tensorboard_writer_class() -> Any:
    # tensorboardX rather than torch.utils.tensorboard: the same event files without torch
    # (hundreds of MB) or the tensorboard server package; it needs only numpy and protobuf.
    try:
        from tensorboardX import SummaryWriter
    except ImportError as e:
        raise ImportError("tensorboard_log needs tensorboardX: pip install 'tfms3[tensorboard]'") from e
    return SummaryWriter


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def train(
    env: Union[None, str, "gymnasium.Env"] = None,
    variant: Optional[str] = None,
    steps: int = 1_000_000,
    seed: Optional[int] = None,
    out: Union[str, os.PathLike] = "runs/run",
    eval_every: Optional[int] = None,
    eval_episodes: Optional[int] = None,
    checkpoint_every: Optional[int] = None,
    progress: Optional[bool] = None,
    env_kwargs: Optional[Dict[str, Any]] = None,
    *,
    env_fn: Optional[Callable[[], "gymnasium.Env"]] = None,
    callback: CallbackLike = None,
    resume: bool = False,
    overwrite: bool = False,
    tensorboard_log: Union[None, bool, str, os.PathLike] = None,
    search_envs: int = 1,
    **config: Any,
) -> RunResult:
    """Train an agent on a gymnasium env and write the run folder (see the module docstring).

    Args:
        env: env id (``"HalfCheetah-v5"``) or a ``gymnasium.Env`` instance (any, with a Box
            action space). With an id, three instances are made: training, evaluation and
            search rollouts. With an instance, it is the training env and the copies come
            from ``env_fn``, else from its ``spec`` (``gymnasium.make``); an instance with
            neither is refused. ``None``: the training env is ``env_fn()`` too.
        variant: ``"td3"``, ``"tfms3"`` (default), ``"oneshot"`` or ``"random"``.
        steps: training env steps of the whole run (with ``resume``, the total to reach,
            not steps to add).
        seed: agent seed (default 0); training episodes are reset with ``seed + 1000003 * k``
            and the evaluation env with ``seed + 100 + i``.
        out: run folder. A folder that is not empty is refused unless ``resume`` or
            ``overwrite`` is set.
        eval_every: evaluate every this many training steps (and at step 0 and at the end);
            default 5000.
        eval_episodes: episodes per evaluation; default 10.
        checkpoint_every: save ``checkpoint.tfms3`` at the first training episode end after
            every this many steps (as the C host does: such a checkpoint resumes
            bit-identically), or ``checkpoint_every`` steps later inside an episode if none
            ends by then; and at the end. Default: ``eval_every``.
        progress: show a progress bar; ``None`` = only when stdout is a terminal.
        env_kwargs: keyword arguments for ``gymnasium.make`` (e.g. ``max_episode_steps``).
        env_fn: a callable returning a new env, for the evaluation and search copies (made
            when first needed: no search copy for ``td3`` or ``search_mode="stream"``).
        callback: a :class:`tfms3.callbacks.BaseCallback`, a callable ``fn(locals)`` or a list
            of them, called on every step, episode end, search round and evaluation (see
            :mod:`tfms3.callbacks`); returning ``False`` stops training after that step's
            checkpoint, and the run can be resumed.
        resume: continue the run in ``out`` from its checkpoint: the agent, its
            hyperparameters and the run settings come from there (``variant``, ``seed``,
            ``eval_every``, ``eval_episodes``, ``checkpoint_every`` and ``**config`` may be
            repeated, but must then match), the logs are appended to.
        overwrite: start a new run in ``out`` even if it holds one (its run files, and the
            event files in ``out/tensorboard``, are deleted; other files stay).
        tensorboard_log: also write TensorBoard scalars: ``True`` for ``out/tensorboard``,
            or a folder. Needs tensorboardX (``pip install 'tfms3[tensorboard]'``).
        search_envs: env instances a search round rolls out on at once (one library thread
            each, :meth:`tfms3.Agent.search_round_parallel`); the run is bit-identical
            whatever the number. Default 1.
        **config: agent hyperparameters (``tfms3_config_set`` names).

    Returns:
        A :class:`RunResult` holding the trained agent.

    Raises:
        FileExistsError: ``out`` is not empty and neither ``resume`` nor ``overwrite`` is set.
        NotFoundError: ``resume`` without a checkpoint in ``out``.
    """
    if resume and overwrite:
        raise InvalidArgumentError("resume=True continues the run in out, overwrite=True replaces it: pass one")
    if isinstance(search_envs, bool) or not isinstance(search_envs, int) or not 1 <= search_envs <= 1024:
        raise InvalidArgumentError(f"search_envs must be an integer in 1..1024, got {search_envs!r}")
    for name, v, lo in (("steps", steps, 0), ("eval_every", eval_every, 1), ("eval_episodes", eval_episodes, 1),
                        ("checkpoint_every", checkpoint_every, 1)):
        if v is not None and int(v) < lo:
            raise InvalidArgumentError("steps must be >= 0, eval_every, eval_episodes and checkpoint_every >= 1")
    cb = make_callback(callback)
    writer_cls = _tensorboard_writer_class() if tensorboard_log else None
    out_dir = Path(out)
    if out_dir.exists() and not out_dir.is_dir():
        raise InvalidArgumentError(f"out = {out_dir} is a file, not a folder")
    if resume:
        if not (out_dir / CHECKPOINT).is_file() or not (out_dir / STATE_FILE).is_file():
            raise NotFoundError(f"resume=True: no {CHECKPOINT} and {STATE_FILE} in {out_dir} to continue "
                                "(resume=False starts a new run there)")
    elif out_dir.is_dir() and any(out_dir.iterdir()) and not overwrite:
        raise FileExistsError(f"run folder {out_dir} already exists and is not empty: pass resume=True to "
                              "continue it from its checkpoint, or overwrite=True to replace it")
    env_kwargs = dict(env_kwargs or {})
    train_env, make_copy = _env_copies(env, env_fn, env_kwargs)
    agent: Optional[Agent] = None
    envs: List[GymEnv] = [train_env]
    try:
        if resume:
            agent, run = _resume(out_dir, train_env, int(steps), variant, seed, eval_every, eval_episodes,
                                 checkpoint_every, config)
        else:
            variant = "tfms3" if variant is None else variant
            seed = 0 if seed is None else int(seed)
            agent = Agent(train_env.obs_dim, train_env.act_dim, train_env.act_low, train_env.act_high,
                          seed=seed, variant=variant, **config)
            # Only now: a bad hyperparameter or env leaves the old run as it was.
            if overwrite:
                for name in RUN_FILES:
                    (out_dir / name).unlink(missing_ok=True)
                for f in (out_dir / TENSORBOARD_DIR).glob("events.out.tfevents.*"):
                    f.unlink()
            out_dir.mkdir(parents=True, exist_ok=True)
            run = _new_run(agent, out_dir, train_env, int(steps), seed, int(eval_every or 5000),
                           int(eval_episodes or 10), checkpoint_every)

        def copy() -> GymEnv:
            e = make_copy()
            envs.append(e)
            return e

        tb_dir = (out_dir / TENSORBOARD_DIR if tensorboard_log is True else Path(tensorboard_log)) \
            if tensorboard_log else None
        # On resume, TensorBoard hides the events a crashed session wrote after the checkpoint;
        # after overwrite, every event of the replaced run.
        purge = run.state["step"] + 1 if resume else (0 if overwrite else None)
        # The event file is named by the second and the host: a session resumed within the same
        # second would replace the last one's file without a suffix of its own, and TensorBoard
        # reads the files in name order.
        writer = writer_cls(str(tb_dir), purge_step=purge, filename_suffix=f".{time.time_ns()}") \
            if writer_cls is not None else None
        try:
            result = _run(agent, run, train_env, copy, progress, cb, writer, resume, search_envs)
        finally:
            if writer is not None:
                writer.close()
    except BaseException:
        if agent is not None:
            agent.close()
        raise
    finally:
        for e in envs:
            e.close()
    return result


@dataclass
class _Run:
    out: Path
    meta: Dict[str, Any]
    #: What trainer_state.json holds (written by save() in _run).
    state: Dict[str, Any]
    evals: List[Tuple[int, float, float, int]] = field(default_factory=list)

    @property
    def seed(self) -> int:
        return int(self.meta["seed"])


def _new_run(agent: Agent, out_dir: Path, train_env: GymEnv, steps: int, seed: int, eval_every: int,
             eval_episodes: int, checkpoint_every: Optional[int]) -> _Run:
    cfg = agent.config
    meta = dict(cfg)
    meta.update({
        "env": train_env.env_id,
        "variant": cfg.get("variant"),
        "steps": steps,
        "eval_every": eval_every,
        "eval_episodes": eval_episodes,
        "eval_seed": seed + EVAL_SEED_OFFSET,
        "checkpoint_every": int(checkpoint_every or eval_every),
        "host": "python",
        "library_version": _lib.version(),
    })
    (out_dir / "config.json").write_text(json.dumps(meta, indent=2) + "\n")
    (out_dir / "search.jsonl").write_text("")
    with open(out_dir / "progress.csv", "w", newline="") as f:
        csv.writer(f).writerow(["env_step", "episode", "return", "length", "wall_s"])
    with open(out_dir / "eval.csv", "w", newline="") as f:
        csv.writer(f).writerow(["env_step", "eval_mean", "eval_std", "total_env_steps"])
    state = {"format": _STATE_FORMAT, "step": 0, "episodes": 0, "resets": 0, "last_return": None,
             "episode_done": True, "wall_s": 0.0}
    return _Run(out_dir, meta, state)


def _resume(out_dir: Path, train_env: GymEnv, steps: int, variant: Optional[str], seed: Optional[int],
            eval_every: Optional[int], eval_episodes: Optional[int], checkpoint_every: Optional[int],
            config: Dict[str, Any]) -> Tuple[Agent, _Run]:
    meta = json.loads((out_dir / "config.json").read_text())
    state = json.loads((out_dir / STATE_FILE).read_text())
    if state.get("format") != _STATE_FORMAT:
        raise CorruptFileError(f"{out_dir / STATE_FILE}: unknown format {state.get('format')!r}")
    if meta.get("env") != train_env.env_id:
        raise InvalidArgumentError(f"resume: the run in {out_dir} trained on {meta.get('env')!r}, "
                                   f"this env is {train_env.env_id!r}")
    agent = Agent.load(out_dir / CHECKPOINT)
    try:
        if agent.stats.env_steps != state["step"]:
            # A crash between saving the checkpoint and the state file.
            raise CorruptFileError(f"{out_dir}: {CHECKPOINT} is at step {agent.stats.env_steps}, {STATE_FILE} at "
                                   f"step {state['step']}")
        if (agent.obs_dim, agent.act_dim) != (train_env.obs_dim, train_env.act_dim) or not (
                np.allclose(agent.act_low, train_env.act_low) and np.allclose(agent.act_high, train_env.act_high)):
            raise InvalidArgumentError(f"resume: the checkpoint's agent has obs_dim {agent.obs_dim}, act_dim "
                                       f"{agent.act_dim} (or other action bounds) than the env")
        have = agent.config
        given = dict(config)
        if variant is not None:
            given["variant"] = variant
        if seed is not None:
            given["seed"] = seed
        want = _config_json(_make_config(int(have["seed"]), given))
        diff = [f"{k} = {have[k]!r} in the checkpoint, {want[k]!r} given" for k in given if want.get(k) != have.get(k)]
        for k, v in (("eval_every", eval_every), ("eval_episodes", eval_episodes),
                     ("checkpoint_every", checkpoint_every)):
            if v is not None and int(v) != int(meta[k]):
                diff.append(f"{k} = {meta[k]} in the run, {v} given")
        if diff:
            raise InvalidArgumentError("resume: the run's settings cannot change: " + "; ".join(diff))
        # Rows a crashed session wrote after the checkpoint would be written again.
        for name in _LOGS:
            p, size = out_dir / name, int(state["sizes"][name])
            if p.stat().st_size < size:
                raise CorruptFileError(f"{p} is shorter than at the checkpoint ({p.stat().st_size} < {size} bytes)")
            os.truncate(p, size)
        meta["steps"] = steps
        meta["resumed_at"] = meta.get("resumed_at", []) + [state["step"]]
        _write_atomic(out_dir / "config.json", json.dumps(meta, indent=2) + "\n")
        run = _Run(out_dir, meta, state)
        with open(out_dir / "eval.csv", newline="") as f:
            rows = list(csv.reader(f))[1:]
        run.evals = [(int(r[0]), float(r[1]), float(r[2]), int(r[3])) for r in rows]
    except BaseException:
        agent.close()
        raise
    return agent, run


def _run(agent: Agent, run: _Run, train_env: GymEnv, make_copy: Callable[[], GymEnv], progress: Optional[bool],
         cb: Optional[BaseCallback], writer: Any, resumed: bool, search_envs: int = 1) -> RunResult:
    out_dir, meta, state = run.out, run.meta, run.state
    steps, seed = int(meta["steps"]), run.seed
    eval_every, eval_episodes, ckpt_every = int(meta["eval_every"]), int(meta["eval_episodes"]), \
        int(meta["checkpoint_every"])
    cfg = agent.config
    search_log = out_dir / "search.jsonl"
    agent.search_log_path = search_log
    ckpt = out_dir / CHECKPOINT
    res = RunResult(out=out_dir, agent=agent, evals=run.evals)
    t_start = time.perf_counter()
    t0 = t_start - float(state["wall_s"])
    copies: Dict[str, GymEnv] = {}
    # Round records are read back from search.jsonl (the library writes them) only for
    # the callbacks and TensorBoard.
    watch_log = cb is not None or writer is not None
    log_pos = search_log.stat().st_size

    step = int(state["step"])
    episode = int(state["episodes"])
    resets = int(state["resets"])
    last_return = math.nan if state["last_return"] is None else float(state["last_return"])
    if not state["episode_done"]:
        # The env's state is not in the checkpoint: the episode it was in cannot go on.
        agent.episode_reset()
        resets += 1
    # Whether the checkpoint is the agent as it is (a stop at a streaming round's candidate
    # step comes after the last training step's checkpoint).
    saved_now = resumed

    def env_copy(name: str) -> GymEnv:
        if name not in copies:
            copies[name] = make_copy()
        return copies[name]

    def locals_(event: str, **kw: Any) -> CallbackLocals:
        return CallbackLocals(event, agent, out_dir, step, steps, episode, last_return, resumed, **kw)

    def notify(event: str, **kw: Any) -> bool:
        return cb._dispatch(locals_(event, **kw)) if cb is not None else True

    def rounds(search: Optional[SearchResult] = None) -> bool:
        nonlocal log_pos
        if not watch_log or search_log.stat().st_size == log_pos:
            return True
        with open(search_log, "rb") as f:
            f.seek(log_pos)
            data = f.read()
        end = data.rfind(b"\n") + 1  # complete lines only
        log_pos += end
        keep = True
        for line in data[:end].splitlines():
            rec = json.loads(line)
            if writer is not None:
                _tb_round(writer, rec)
            keep = notify("round", round=rec, search=None if "skipped" in rec else search) and keep
        return keep

    with open(out_dir / "progress.csv", "a", newline="") as pf, open(out_dir / "eval.csv", "a", newline="") as ef:
        pw, ew = csv.writer(pf), csv.writer(ef)
        bar = make_progress(steps, progress)
        if step:
            bar.update(step, episodes=episode, last_return=last_return)

        def evaluate() -> bool:
            m, s = agent.evaluate(env_copy("eval"), eval_episodes, seed + EVAL_SEED_OFFSET)
            total = agent.stats.total_env_steps
            res.evals.append((step, m, s, total))
            ew.writerow([step, _fmt(m), _fmt(s), total])
            ef.flush()
            if writer is not None:
                writer.add_scalar("eval/mean_return", m, step)
                writer.add_scalar("eval/std_return", s, step)
                # The fair x axis when search rollouts count (eval.csv's total_env_steps).
                writer.add_scalar("eval_by_total_env_steps/mean_return", m, total)
            bar.update(step, eval_return=m)
            return notify("eval", eval_mean=m, eval_std=s)

        def save() -> None:
            nonlocal saved_now
            agent.save(ckpt)
            if writer is not None:
                writer.flush()
            state.update({"step": step, "episodes": episode, "resets": resets,
                          "last_return": None if math.isnan(last_return) else last_return,
                          "episode_done": pending_reset, "wall_s": time.perf_counter() - t0,
                          "sizes": {n: (out_dir / n).stat().st_size for n in _LOGS}})
            _write_atomic(out_dir / STATE_FILE, json.dumps(state, indent=2) + "\n")
            saved_now = True

        notify("training_start")
        keep = True
        if not resumed:
            keep = evaluate()
        # search_mode = stream: rounds run on this stream itself (candidate episodes come
        # between training episodes), so there is no search_round call, and only training
        # transitions (info.env_steps) advance the step count.
        stream = cfg.get("search_mode") == "stream"
        pending_reset = True
        info = None
        next_ckpt = (step // ckpt_every + 1) * ckpt_every
        while keep and step < steps:
            saved_now = False
            if pending_reset:
                obs = train_env.reset(seed + EPISODE_SEED_STRIDE * resets)
                action, info = agent.step(obs)
                pending_reset = False
            obs, reward, terminated, truncated = train_env.step(action)
            was_candidate = info.phase == "candidate"
            action, info = agent.step(obs, reward, terminated, truncated)
            before = step
            step = info.env_steps if stream else step + 1
            if info.episode_done:
                resets += 1
                pending_reset = True
                if not was_candidate:
                    episode += 1
                    last_return = info.episode_return
                    pw.writerow([info.env_steps, episode, _fmt(info.episode_return), info.episode_length,
                                 f"{time.perf_counter() - t0:.3f}"])
                    pf.flush()
                    if writer is not None:
                        writer.add_scalar("rollout/episode_return", info.episode_return, info.env_steps)
                        writer.add_scalar("rollout/episode_length", info.episode_length, info.env_steps)
                    keep = notify("episode_end", episode_return=info.episode_return,
                                  episode_length=info.episode_length) and keep
            if stream:
                keep = rounds() and keep
            if step == before:
                continue  # a candidate step: no training step, nothing scheduled
            if info.search_due and not stream:
                search = None
                try:
                    if search_envs > 1:
                        search = agent.search_round_parallel([env_copy(f"search{i}") for i in range(search_envs)])
                    else:
                        search = agent.search_round(env_copy("search"))
                    res.searches.append(search)
                except InvalidStateError as e:
                    # Due, but not possible yet (fewer than grad_window gradient snapshots):
                    # skipped (the library clears search_due) and logged, as
                    # library-driven training does.
                    with open(search_log, "a") as f:
                        f.write(json.dumps({"env_step": info.env_steps, "skipped": str(e)}) + "\n")
                keep = rounds(search) and keep
            if step % eval_every == 0 or step == steps:
                keep = evaluate() and keep
            keep = notify("step") and keep
            if step >= next_ckpt and (pending_reset or step >= next_ckpt + ckpt_every):
                save()
                next_ckpt = (step // ckpt_every + 1) * ckpt_every
            bar.update(step, episodes=episode, last_return=last_return)
        if not saved_now:
            save()
        bar.close()
    res.episodes = episode
    res.stopped = step < steps
    res.wall_s = time.perf_counter() - t_start
    notify("training_end")
    return res


def _tb_round(writer: Any, rec: Dict[str, Any]) -> None:
    step = int(rec.get("env_step", 0))
    if "skipped" in rec:
        writer.add_scalar("search/skipped", 1.0, step)
        return
    for k, v in rec.items():
        if k != "env_step" and isinstance(v, (int, float)) and math.isfinite(v):
            writer.add_scalar(f"search/{k}", float(v), step)


def _main(argv: Optional[List[str]] = None) -> int:
    """``python -m tfms3.gym ENV --steps N --out DIR [--resume | --overwrite] [key=value ...]``."""
    import argparse

    p = argparse.ArgumentParser(prog="python -m tfms3.gym", description="Train tfms3 on a gymnasium env.")
    p.add_argument("env")
    p.add_argument("--variant", default=None, help="td3, tfms3 (default), oneshot or random")
    p.add_argument("--steps", type=int, default=1_000_000, help="training steps of the whole run")
    p.add_argument("--seed", type=int, default=None, help="default 0")
    p.add_argument("--out", default=None, help="run folder (default runs/ENV-VARIANT-sSEED)")
    p.add_argument("--eval-every", type=int, default=None, help="default 5000")
    p.add_argument("--eval-episodes", type=int, default=None, help="default 10")
    p.add_argument("--checkpoint-every", type=int, default=None, help="default: --eval-every")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--resume", action="store_true", help="continue the run in --out from its checkpoint")
    g.add_argument("--overwrite", action="store_true", help="replace the run in --out")
    p.add_argument("--tensorboard", nargs="?", const=True, default=None, metavar="DIR",
                   help="write TensorBoard scalars (to DIR, default OUT/tensorboard); needs tfms3[tensorboard]")
    p.add_argument("config", nargs="*", help="hyperparameters as key=value (tfms3_config_set names)")
    a = p.parse_intermixed_args(argv)
    cfg = {}
    for kv in a.config:
        if "=" not in kv:
            p.error(f"expected key=value, got {kv!r}")
        k, v = kv.split("=", 1)
        cfg[k.strip()] = v
    out = a.out or f"runs/{a.env}-{a.variant or 'tfms3'}-s{a.seed or 0}"
    try:
        r = train(a.env, a.variant, a.steps, a.seed, out, a.eval_every, a.eval_episodes, a.checkpoint_every,
                  resume=a.resume, overwrite=a.overwrite, tensorboard_log=a.tensorboard, **cfg)
    except (FileExistsError, NotFoundError) as e:
        print(f"python -m tfms3.gym: {e}".replace("resume=True", "--resume").replace("overwrite=True", "--overwrite")
              .replace("resume=False", "no --resume"), file=sys.stderr)
        return 2
    done = r.agent.stats.env_steps
    print(f"{out}: final eval {r.final_eval:.2f} after {done} steps ({r.wall_s:.1f} s)", file=sys.stderr)
    r.agent.close()
    return 0


if __name__ == "__main__":
    sys.exit(_main())
