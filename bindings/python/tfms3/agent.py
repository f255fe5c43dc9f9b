"""The :class:`Agent`: a TD3 / TFM-S3 agent living in libtfms3, driven from Python."""

from __future__ import annotations

import ctypes
import functools
import json
import os
import re
import threading
from ctypes import byref, c_double, c_float, c_size_t
from dataclasses import dataclass
from typing import Any, Callable, Dict, Optional, Sequence, Tuple, Union

import numpy as np

from . import _lib
from .env import ArrayLike, CallbackEnv, as_float64_vector, callback_owner
from .errors import (
    CallbackFailedError,
    DimensionMismatchError,
    Error,
    InvalidArgumentError,
    InvalidStateError,
    NonFiniteError,
    StoppedError,
    error_for_status,
)

__all__ = ["Agent", "Stats", "StepInfo", "EpisodeInfo", "SearchResult", "config_text", "default_config"]

PathLike = Union[str, "os.PathLike[str]"]


@dataclass(frozen=True)
class Stats:
    """The agent's counters (``struct tfms3_stats``)."""

    env_steps: int
    search_env_steps: int
    episodes: int
    updates: int
    actor_updates: int
    search_rounds: int
    last_episode_return: float
    last_episode_length: int
    #: Steps of the pool diagnostic (``diag_every``), outside every budget.
    diagnostic_env_steps: int = 0
    #: Steps of the held-out check while it only measures (``accept = best``), outside every
    #: budget; with ``accept = validated`` they are part of ``search_env_steps``.
    holdout_env_steps: int = 0

    @property
    def total_env_steps(self) -> int:
        """Training plus search environment steps (the fair x axis for comparisons)."""
        return self.env_steps + self.search_env_steps


@dataclass(frozen=True)
class StepInfo:
    """What :meth:`Agent.step` reports besides the action (``struct tfms3_step_info``)."""

    episode_done: bool
    search_due: bool
    env_steps: int
    episode_return: float
    episode_length: int
    #: ``"training"``, or ``"candidate"`` while a streaming round (``search_mode="stream"``)
    #: evaluates a candidate (the action is then that candidate's, without noise).
    phase: str = "training"
    #: The streaming round in progress (1 = the first), 0 while training.
    round: int = 0
    #: Index of the candidate being evaluated, of ``candidates`` (K + T).
    candidate: int = 0
    candidates: int = 0
    #: Return of the candidate's evaluation in progress.
    candidate_return: float = 0.0


@dataclass(frozen=True)
class EpisodeInfo:
    """One finished training episode of :meth:`Agent.train` (``struct tfms3_episode_info``)."""

    env_step: int
    episode: int
    episode_return: float
    length: int
    terminated: bool


@dataclass(frozen=True)
class SearchResult:
    """Outcome of one search round (``struct tfms3_search_result``)."""

    base_return: float
    y0: float
    best_return: float
    accepted: bool
    rollouts: int
    env_steps: int
    holdout_base: float
    holdout_best: float
    rank: int


def config_text(key: str, value: Any) -> str:
    """The text form ``tfms3_config_set`` accepts for a Python value.

    ``True``/``False`` -> ``"true"``/``"false"``; sequences -> comma-separated
    (``(256, 256)`` -> ``"256,256"``); integers and floats (numpy scalars included) ->
    their shortest round-tripping decimal; strings and paths as they are; ``None`` -> ``""``.
    """
    if value is None:
        return ""
    if isinstance(value, (bool, np.bool_)):
        return "true" if value else "false"
    if isinstance(value, str):
        return value
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        return repr(float(value))
    if isinstance(value, (list, tuple, np.ndarray)):
        items = np.asarray(value).reshape(-1).tolist() if isinstance(value, np.ndarray) else list(value)
        return ",".join(config_text(key, v) for v in items)
    raise InvalidArgumentError(f"config key '{key}': cannot convert a {type(value).__name__} to text")


def _make_config(seed: int, config: Dict[str, Any]) -> _lib.Config:
    cfg = _lib.Config()
    for key, value in [("seed", seed), *config.items()]:
        cfg.set(key, config_text(key, value))
    return cfg


def _config_json(cfg: _lib.Config) -> Dict[str, Any]:
    return json.loads(cfg.to_json())


def default_config() -> Dict[str, Any]:
    """Every hyperparameter with its default value (``tfms3_config_new``)."""
    return _config_json(_lib.Config())


def memory_bytes(obs_dim: int, act_dim: int, seed: int = 0, **config: Any) -> int:
    """Bytes an :class:`Agent` with this configuration needs once its replay buffer is full,
    computed without allocating (``tfms3_memory_bytes``). ``Agent(...)`` refuses a
    configuration that needs more than the process may use."""
    # The C parameters are uint32: through ctypes 2**32 + 3 became 3 and -1 became 2**32 - 1.
    obs_dim = _int_arg("obs_dim", obs_dim, 0, 2**32 - 1)
    act_dim = _int_arg("act_dim", act_dim, 0, 2**32 - 1)
    cfg = _make_config(_int_arg("seed", seed, 0, 2**64 - 1), config)
    out = ctypes.c_uint64(0)
    _lib.check(_lib.lib().tfms3_memory_bytes(cfg, obs_dim, act_dim, byref(out)))
    return int(out.value)


def _int_arg(name: str, v: Any, lo: int, hi: int) -> int:
    """An integer argument checked against the C type's range (ctypes would silently wrap
    2**64 + 5 to 5)."""
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)):
        raise InvalidArgumentError(f"{name} must be an integer, got {type(v).__name__} {v!r}")
    if not lo <= int(v) <= hi:
        raise InvalidArgumentError(f"{name} = {v} is out of range [{lo}, {hi}]")
    return int(v)


def _flag_arg(name: str, v: Any) -> bool:
    """A boolean flag: True/False (or numpy bools, 0 and 1); 'no' is not False."""
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)) and int(v) in (0, 1):
        return bool(v)
    raise InvalidArgumentError(f"{name} must be True or False, got {type(v).__name__} {v!r}")


def _real_arg(name: str, v: Any) -> float:
    if isinstance(v, (bool, np.bool_, str, bytes)) or not isinstance(v, (int, float, np.integer, np.floating)):
        raise InvalidArgumentError(f"{name} must be a real number, got {type(v).__name__} {v!r}")
    try:
        return float(v)
    except OverflowError:  # an int beyond the float range (10**400)
        raise NonFiniteError(f"{name} is beyond the float range (larger than {np.finfo(np.float64).max:.6e})") from None


def _stepped_object(env: CallbackEnv) -> Any:
    """What a callback env delegates to (the gymnasium env, the plain Python env), else itself."""
    for name in ("gym_env", "env"):
        inner = getattr(env, name, None)
        if inner is not None:
            return inner
    return env


def _path_arg(path: PathLike) -> bytes:
    """A path as bytes for the C API; a NUL inside would silently cut it there."""
    b = os.fsencode(os.fspath(path))
    if b"\0" in b:
        raise InvalidArgumentError(f"path {os.fspath(path)!r} contains a NUL character")
    return b


def _dp(a: np.ndarray) -> Any:
    return a.ctypes.data_as(ctypes.POINTER(c_double))


class Agent:
    """A TD3 / TFM-S3 agent (a ``tfms3_agent`` handle).

    Args:
        obs_dim: observation size.
        act_dim: action size.
        act_low, act_high: action bounds (arrays of ``act_dim`` or scalars), finite, low < high.
        seed: seed of every random number the agent draws.
        **config: hyperparameters by the names of ``tfms3_config_set`` (``hidden_sizes=(64, 64)``,
            ``variant="td3"``, ``lr_actor=1e-3``, ``common_seed=True``, ...). Unknown keys and
            out-of-range values raise :class:`InvalidArgumentError` naming the key.

    Use it as a context manager (``with Agent(...) as agent:``) or call :meth:`close`; the
    handle is also freed when the object is garbage collected.
    """

    _handle: Any = None

    def __init__(self, obs_dim: int, act_dim: int, act_low: ArrayLike, act_high: ArrayLike,
                 seed: int = 0, **config: Any) -> None:
        L = _lib.lib()
        self._free = L.tfms3_agent_free
        if not isinstance(obs_dim, (int, np.integer)) or not isinstance(act_dim, (int, np.integer)):
            raise InvalidArgumentError("obs_dim and act_dim must be integers")
        if not (0 < int(obs_dim) < 2**32 and 0 < int(act_dim) < 2**32):
            raise InvalidArgumentError(f"obs_dim and act_dim must be positive, got {obs_dim}, {act_dim}")
        n = int(act_dim)
        low = as_float64_vector(np.broadcast_to(np.asarray(act_low), (n,)) if np.ndim(act_low) == 0 else act_low,
                                n, "act_low")
        high = as_float64_vector(np.broadcast_to(np.asarray(act_high), (n,)) if np.ndim(act_high) == 0 else act_high,
                                 n, "act_high")
        if not (np.isfinite(low).all() and np.isfinite(high).all()):
            raise NonFiniteError("action bounds must be finite")
        cfg = _make_config(_int_arg("seed", seed, 0, 2**64 - 1), config)
        h = _lib.AGENT_P()
        _lib.check(L.tfms3_agent_new(cfg, int(obs_dim), n, _dp(low), _dp(high), byref(h)))
        self._init(h, int(obs_dim), n, low.copy(), high.copy())

    def _init(self, h: Any, obs_dim: int, act_dim: int,
              low: Optional[np.ndarray], high: Optional[np.ndarray]) -> None:
        self._L = _lib.lib()
        self._free = self._L.tfms3_agent_free
        # Calls from several threads are serialized here (ctypes releases the GIL during a
        # call); a callback re-entering the agent in the same thread passes this re-entrant
        # lock and the library answers TFMS3_BUSY. _depth > 0 while a call runs.
        self._lock = threading.RLock()
        self._depth = 0
        self._handle = h
        #: Observation size.
        self.obs_dim = obs_dim
        #: Action size.
        self.act_dim = act_dim
        #: Action bounds (``None`` for an agent from :meth:`load`: the C API has no getter).
        self.act_low = low
        self.act_high = high
        self._search_log: Optional[str] = None

    # -- lifetime ------------------------------------------------------------------------

    @classmethod
    def load(cls, path: PathLike) -> "Agent":
        """A new agent from a checkpoint written by :meth:`save`.

        Raises:
            NotFoundError: no such file. CorruptFileError: not a valid checkpoint.
        """
        L = _lib.lib()
        h = _lib.AGENT_P()
        _lib.check(L.tfms3_load(_path_arg(path), byref(h)))
        self = cls.__new__(cls)
        self._init(h, 0, 0, None, None)
        try:
            self.obs_dim, self.act_dim = self._probe_dims()
        except BaseException:
            self.close()
            raise
        return self

    def _probe_dims(self) -> Tuple[int, int]:
        """Dimensions and action bounds of the agent behind the handle (tfms3_agent_dims)."""
        L = self._L
        obs_dim, act_dim = ctypes.c_uint32(0), ctypes.c_uint32(0)
        _lib.check(L.tfms3_agent_dims(self._handle, byref(obs_dim), byref(act_dim), None, None))
        low = np.zeros(act_dim.value)
        high = np.zeros(act_dim.value)
        _lib.check(L.tfms3_agent_dims(self._handle, None, None, _dp(low), _dp(high)))
        self.act_low, self.act_high = low, high
        return obs_dim.value, act_dim.value

    def close(self) -> None:
        """Free the handle (idempotent). Any later call raises :class:`InvalidStateError`.

        Raises:
            BusyError: a call of this agent is running (close() from one of its callbacks,
                or from another thread during train()); the agent stays open.
        """
        lock = self.__dict__.get("_lock")
        if lock is None:  # a half-built object (__init__ failed)
            h, self._handle = self._handle, None
            if h:
                self._free(h)
            return
        if not lock.acquire(blocking=False):
            raise error_for_status(12, "close(): a call of this agent is running in another thread")
        try:
            if self._depth:
                raise error_for_status(12, "close() inside a call of this agent (from one of its callbacks)")
            h, self._handle = self._handle, None
            if h:
                self._free(h)
        finally:
            lock.release()

    def __enter__(self) -> "Agent":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass

    def _h(self) -> Any:
        if not self._handle:
            raise error_for_status(8, "the agent was closed")
        return self._handle

    def __repr__(self) -> str:
        state = "closed" if not self._handle else f"env_steps={self.stats.env_steps}"
        return f"Agent(obs_dim={self.obs_dim}, act_dim={self.act_dim}, {state})"

    # -- helpers ---------------------------------------------------------------------------

    def _obs(self, obs: ArrayLike) -> np.ndarray:
        o = as_float64_vector(obs, self.obs_dim, "obs")
        if not np.isfinite(o).all():
            raise NonFiniteError(f"obs has non-finite entries: {o}")
        return o

    def _env(self, env: Any) -> CallbackEnv:
        """``env`` as a :class:`CallbackEnv`: gymnasium envs and plain Python envs are wrapped
        for the duration of the call (the library keeps no pointer to the struct after it)."""
        if isinstance(env, CallbackEnv):
            return env
        if hasattr(env, "action_space") and hasattr(env, "observation_space"):
            from .gym import GymEnv

            return GymEnv(env)
        return CallbackEnv(env, self.obs_dim, self.act_dim, self.act_low, self.act_high)

    def _call_env(self, env: CallbackEnv, fn: Callable[..., int], *args: Any) -> int:
        """Call a C function taking the env struct; re-raise a Python callback's exception."""
        env.error = None
        env._owner = self
        try:
            status = fn(self._h(), byref(env.struct), *args)
        finally:
            env._owner = None
        exc, env.error = env.error, None
        if exc is not None:
            _raise_callback(exc, status)
        return status

    # -- co-simulation ---------------------------------------------------------------------

    def step(self, obs: ArrayLike, reward: float = 0.0, terminated: bool = False,
             truncated: bool = False) -> Tuple[np.ndarray, StepInfo]:
        """One co-simulation transition (``tfms3_step``): pass the reset observation with
        ``reward=0`` at an episode start, then the result of applying the returned action.

        Returns:
            ``(action, info)``; after a call with ``terminated`` or ``truncated`` the action
            is zeros and ``info.episode_done`` is set.
        """
        o = self._obs(obs)
        r = _real_arg("reward", reward)
        if not np.isfinite(r):
            raise NonFiniteError(f"reward is {r}")
        term, trunc = _flag_arg("terminated", terminated), _flag_arg("truncated", truncated)
        a = np.empty(self.act_dim)
        info = _lib.CStepInfo()
        _lib.check(self._L.tfms3_step(self._h(), _dp(o), self.obs_dim, r, term, trunc,
                                      _dp(a), self.act_dim, byref(info)))
        return a, StepInfo(info.episode_done, info.search_due, info.env_steps, info.episode_return,
                           info.episode_length, "candidate" if info.phase == 1 else "training", info.round,
                           info.candidate, info.candidates, info.candidate_return)

    def episode_reset(self) -> None:
        """Abandon the episode in progress; nothing is stored."""
        _lib.check(self._L.tfms3_episode_reset(self._h()))

    def act(self, obs: ArrayLike) -> np.ndarray:
        """The deterministic policy's action (no noise, no learning, nothing stored)."""
        o = self._obs(obs)
        a = np.empty(self.act_dim)
        _lib.check(self._L.tfms3_act(self._h(), _dp(o), self.obs_dim, _dp(a), self.act_dim))
        return a

    # -- library-driven ----------------------------------------------------------------------

    def train(self, env: Any, steps: int, on_episode: Optional[Callable[[EpisodeInfo], Any]] = None) -> bool:
        """Take ``steps`` training env steps through ``env`` (``tfms3_train``), with the TD3
        updates (and search rounds) that fall due.

        Args:
            env: a :class:`CallbackEnv`, a ``gymnasium.Env`` or a Python env object.
            steps: number of training transitions.
            on_episode: called with an :class:`EpisodeInfo` after every finished episode;
                returning ``False`` stops training early.

        Returns:
            ``True`` when all steps ran, ``False`` when ``on_episode`` stopped it.
        """
        steps = _int_arg("steps", steps, 0, 2**64 - 1)
        e = self._env(env)
        cb_error: list = []

        def _cb(_user: Any, info_p: Any) -> int:
            try:
                i = info_p.contents
                keep = on_episode(EpisodeInfo(i.env_step, i.episode, i.episode_return, i.length, i.terminated))
                return 1 if keep is False else 0
            except BaseException as exc:  # noqa: BLE001
                cb_error.append(exc)
                return 1

        cfun = _lib.EPISODE_FN(_cb) if on_episode is not None else ctypes.cast(None, _lib.EPISODE_FN)
        status = self._call_env(e, self._L.tfms3_train, steps, cfun, None)
        if cb_error:
            _raise_callback(cb_error[0], status)
        if status == StoppedError.STATUS:
            return False
        _lib.check(status)
        return True

    def evaluate(self, env: Any, episodes: int = 10, seed: int = 0) -> Tuple[float, float]:
        """Mean and population std of the deterministic policy's return over ``episodes``
        episodes reset with seeds ``seed``, ``seed + 1``, ... Nothing in the agent changes."""
        episodes = _int_arg("episodes", episodes, 1, 2**32 - 1)
        seed = _int_arg("seed", seed, 0, 2**64 - 1)
        e = self._env(env)
        mean, std = c_double(), c_double()
        _lib.check(self._call_env(e, self._L.tfms3_evaluate, episodes, seed, byref(mean), byref(std)))
        return mean.value, std.value

    def search_round(self, env: Any) -> SearchResult:
        """Run one TFM-S3 search round now (``tfms3_search_round``), with rollouts through
        ``env`` (typically a separate env instance from the training one).

        Raises:
            InvalidStateError: too few gradient snapshots yet, or the variant is ``td3``.
        """
        e = self._env(env)
        r = _lib.CSearchResult()
        _lib.check(self._call_env(e, self._L.tfms3_search_round, byref(r)))
        return SearchResult(r.base_return, r.y0, r.best_return, r.accepted, r.rollouts, r.env_steps,
                            r.holdout_base, r.holdout_best, r.rank)

    def search_round_parallel(self, envs: Sequence[Any]) -> SearchResult:
        """:meth:`search_round` with its rollouts on several env instances at once
        (``tfms3_search_round_parallel``): one library thread per instance, each instance
        stepped from one thread at a time. The round is bit-identical to
        ``search_round(envs[0])``, whatever the number of instances.

        Python callbacks hold the GIL while they run, so the gain comes from the time an env
        spends outside it (MuJoCo's ``mj_step`` releases it). The instances must be
        independent copies of one task (``gymnasium.make`` each): ``reset(seed)`` alone must
        decide the episode. A failing callback's exception is re-raised (the first
        instance's, in order, when several fail).
        """
        es = [self._env(e) for e in envs]
        if not es:
            raise InvalidArgumentError("search_round_parallel needs at least one env instance")
        # The objects that get stepped: a plain env or a gymnasium env is wrapped anew for this
        # call, so the wrappers are always distinct; what must differ is what they delegate to.
        stepped = [_stepped_object(e) for e in es]
        if len({id(e) for e in es}) != len(es) or len({id(o) for o in stepped}) != len(es):
            raise InvalidArgumentError("the same env instance is given twice: each is stepped from its own thread")
        arr = (_lib.CEnv * len(es))(*[e.struct for e in es])
        for e in es:
            e.error = None
            e._owner = self  # a callback calling this agent on a library thread gets BusyError
        r = _lib.CSearchResult()
        try:
            status = self._L.tfms3_search_round_parallel(self._h(), arr, len(es), byref(r))
        finally:
            for e in es:
                e._owner = None
        errors = [e.error for e in es if e.error is not None]
        for e in es:
            e.error = None
        if errors:
            _raise_callback(errors[0], status)
        _lib.check(status)
        return SearchResult(r.base_return, r.y0, r.best_return, r.accepted, r.rollouts, r.env_steps,
                            r.holdout_base, r.holdout_best, r.rank)

    @property
    def search_due(self) -> bool:
        """Whether a search round is due (co-simulation mode)."""
        return bool(self._L.tfms3_search_due(self._h()))

    @property
    def search_log_path(self) -> Optional[str]:
        """File the library appends one JSON line per search round to (``None`` = off)."""
        return self._search_log

    @search_log_path.setter
    def search_log_path(self, path: Optional[PathLike]) -> None:
        p = None if path is None else os.fspath(path)
        _lib.check(self._L.tfms3_search_log_path(self._h(), None if p is None else _path_arg(p)))
        self._search_log = p

    # -- state -----------------------------------------------------------------------------

    def save(self, path: PathLike) -> None:
        """Save the full training state to ``path`` (atomically, with a checksum)."""
        _lib.check(self._L.tfms3_save(self._h(), _path_arg(path)))

    @property
    def stats(self) -> Stats:
        """The agent's counters."""
        s = _lib.CStats()
        _lib.check(self._L.tfms3_agent_stats(self._h(), byref(s)))
        return Stats(s.env_steps, s.search_env_steps, s.episodes, s.updates, s.actor_updates, s.search_rounds,
                     s.last_episode_return, s.last_episode_length, s.diagnostic_env_steps, s.holdout_env_steps)

    @property
    def config(self) -> Dict[str, Any]:
        """Every hyperparameter as used (``tfms3_config_to_json`` of ``tfms3_agent_config``)."""
        return _config_json(_lib.Config(agent=self._h()))

    @property
    def surrogate_weights(self) -> Optional[Dict[str, Any]]:
        """Which weights the TabPFN-architecture surrogate runs on (``source`` "official" or
        "shipped", ``path``, ``sha256``), or ``None`` without one (``surrogate="gp"``, variants
        td3 / random). Loaded when the agent was created."""
        need = c_size_t(0)
        _lib.check(self._L.tfms3_surrogate_weights(self._h(), None, 0, byref(need)))
        buf = ctypes.create_string_buffer(need.value)
        _lib.check(self._L.tfms3_surrogate_weights(self._h(), buf, need.value, None))
        return json.loads(buf.value.decode())

    @property
    def actor_param_count(self) -> int:
        """D, the number of actor parameters."""
        return int(self._L.tfms3_actor_param_count(self._h()))

    @property
    def actor_params(self) -> np.ndarray:
        """A copy of the actor's flat parameter vector (float32, layer by layer: W row-major, b)."""
        n = self.actor_param_count
        out = np.empty(n, dtype=np.float32)
        _lib.check(self._L.tfms3_get_actor_params(self._h(), out.ctypes.data_as(ctypes.POINTER(c_float)), n))
        return out

    @actor_params.setter
    def actor_params(self, params: ArrayLike) -> None:
        p = np.asarray(params)
        if p.dtype.kind not in "fiu":
            raise InvalidArgumentError(f"actor_params must be real numbers, got dtype {p.dtype}")
        n = self.actor_param_count
        if p.ndim != 1 or p.shape[0] != n:
            raise DimensionMismatchError(f"actor_params must have shape ({n},), got {p.shape}")
        with np.errstate(over="ignore"):
            p32 = np.ascontiguousarray(p, dtype=np.float32)
        if not np.isfinite(p32).all():
            raise NonFiniteError("actor_params has non-finite entries (or values beyond float32's range)")
        _lib.check(self._L.tfms3_set_actor_params(self._h(), p32.ctypes.data_as(ctypes.POINTER(c_float)), n))

    # -- actor export ------------------------------------------------------------------------

    @property
    def actor_layer_sizes(self) -> Tuple[int, ...]:
        """``(obs_dim, *hidden_sizes, act_dim)``: the widths of the actor MLP."""
        return (self.obs_dim, *(int(h) for h in self.config["hidden_sizes"]), self.act_dim)

    def actor_state_dict(self) -> Dict[str, np.ndarray]:
        """The actor as a PyTorch ``nn.Sequential`` state dict (float32 numpy copies).

        The actor is ``Linear, ReLU, ..., Linear, Tanh`` over :attr:`actor_layer_sizes`, so the
        keys are ``"0.weight"`` (out x in), ``"0.bias"``, ``"2.weight"``, ... (ReLU and Tanh
        have no parameters and take the odd indices)::

            sizes = agent.actor_layer_sizes
            layers = []
            for i in range(len(sizes) - 1):
                layers += [nn.Linear(sizes[i], sizes[i + 1]), nn.ReLU()]
            net = nn.Sequential(*layers[:-1], nn.Tanh())
            net.load_state_dict({k: torch.from_numpy(v) for k, v in agent.actor_state_dict().items()})

        ``net(obs)`` is in [-1, 1]; :meth:`act` scales it to the action bounds:
        ``action = mid + half * net(obs)`` with ``mid = (act_high + act_low) / 2`` and
        ``half = (act_high - act_low) / 2``, in float32 (:meth:`actor_action_scale`). The
        observation goes in as float32, unnormalised.
        """
        sizes = self.actor_layer_sizes
        flat = self.actor_params
        n = sum(a * b + b for a, b in zip(sizes[:-1], sizes[1:]))
        if n != flat.size:  # the layout documented in tfms3.h no longer matches the config
            raise InvalidStateError(f"actor has {flat.size} parameters, layer sizes {sizes} give {n}")
        out: Dict[str, np.ndarray] = {}
        off = 0
        for i, (n_in, n_out) in enumerate(zip(sizes[:-1], sizes[1:])):
            out[f"{2 * i}.weight"] = flat[off:off + n_in * n_out].reshape(n_out, n_in).copy()
            off += n_in * n_out
            out[f"{2 * i}.bias"] = flat[off:off + n_out].copy()
            off += n_out
        return out

    def actor_action_scale(self) -> Tuple[np.ndarray, np.ndarray]:
        """``(mid, half)`` (float32): :meth:`act` returns ``mid + half * tanh_output``."""
        low, high = np.asarray(self.act_low, np.float64), np.asarray(self.act_high, np.float64)
        # Rounded to float32 from the float64 midpoint and half range, as the library does.
        return (0.5 * (low + high)).astype(np.float32), (0.5 * (high - low)).astype(np.float32)

    def save_actor_safetensors(self, path: PathLike) -> None:
        """Write :meth:`actor_state_dict` as a safetensors file, which
        ``nn.Sequential.load_state_dict(safetensors.torch.load_file(path))`` loads. The
        metadata holds ``layer_sizes``, ``act_low``, ``act_high`` (JSON) and the action
        scaling, so the file alone rebuilds the policy. Needs ``pip install 'tfms3[export]'``."""
        try:
            from safetensors.numpy import save_file
        except ImportError as e:
            raise ImportError("save_actor_safetensors needs safetensors: pip install 'tfms3[export]'") from e
        meta = {
            "format": "pt",
            "architecture": "nn.Sequential(Linear, ReLU, ..., Linear, Tanh)",
            "layer_sizes": json.dumps(list(self.actor_layer_sizes)),
            "act_low": json.dumps(np.asarray(self.act_low, np.float64).tolist()),
            "act_high": json.dumps(np.asarray(self.act_high, np.float64).tolist()),
            "action": "mid + half * output, mid = (act_high + act_low) / 2, half = (act_high - act_low) / 2 (float32)",
            "tfms3_version": _lib.version(),
        }
        save_file(self.actor_state_dict(), os.fspath(path), metadata=meta)


def _raise_callback(exc: BaseException, status: int) -> None:
    """Re-raise an exception caught inside a Python callback after the C call failed."""
    if not isinstance(exc, Exception):  # KeyboardInterrupt, SystemExit, GeneratorExit
        raise exc
    lib_msg = _lib.last_error() if status != 0 else "callback failed"
    err = CallbackFailedError(f"{lib_msg}: Python callback raised {type(exc).__name__}: {exc}",
                              CallbackFailedError.STATUS, original=exc)
    raise err from exc


def _serialized(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Run a method of :class:`Agent` under its lock, counting the call depth (see close)."""

    @functools.wraps(fn)
    def call(self: Agent, *args: Any, **kwargs: Any) -> Any:
        lock = self._lock
        if not lock.acquire(blocking=False):
            # Held by another thread. If that thread's call is what runs this callback (on a
            # library thread of search_round_parallel), waiting would never end: the holder
            # waits for this thread. Answer as the library does for re-entrant calls.
            if callback_owner() is self:
                raise error_for_status(12, f"{fn.__name__}() from an env callback of this agent's running call "
                                           "(search_round_parallel): the agent is busy")
            lock.acquire()
        try:
            self._depth += 1
            try:
                return fn(self, *args, **kwargs)
            finally:
                self._depth -= 1
        finally:
            lock.release()

    return call


# Every call that reaches the handle, above all those that run Python callbacks (train,
# evaluate, search_round, search_round_parallel): close() during one of them raises BusyError.
for _name in ("step", "episode_reset", "act", "train", "evaluate", "search_round", "search_round_parallel", "save",
              "actor_state_dict", "save_actor_safetensors"):
    setattr(Agent, _name, _serialized(getattr(Agent, _name)))
for _name in ("search_due", "search_log_path", "stats", "config", "surrogate_weights", "actor_params",
              "actor_param_count"):
    _p = getattr(Agent, _name)
    setattr(Agent, _name, property(_serialized(_p.fget), _serialized(_p.fset) if _p.fset else None, doc=_p.__doc__))
del _name, _p
