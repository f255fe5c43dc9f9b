"""Environments written in Python, exposed to the library as a ``tfms3_env`` struct.

A Python environment is any object with

* ``reset(seed: int) -> obs`` and
* ``step(action: numpy.ndarray) -> (obs, reward, terminated, truncated)``.

:class:`CallbackEnv` wraps it into the C struct with ctypes callbacks. The callback
objects live as long as the :class:`CallbackEnv`, so pass the same instance to every
call. An exception raised by the Python code is caught inside the callback (it never
unwinds through the library), the callback returns a non-zero status, the library
aborts the operation (leaving the agent as documented in the header), and the
:class:`~tfms3.Agent` method re-raises it as :class:`~tfms3.CallbackFailedError`
chained from the original exception (``KeyboardInterrupt`` and ``SystemExit`` are
re-raised as they are).
"""

from __future__ import annotations

import ctypes
import threading
from typing import Any, Optional, Protocol, Sequence, Tuple, Union

import numpy as np

from . import _lib
from .errors import DimensionMismatchError, InvalidArgumentError

__all__ = ["PyEnv", "CallbackEnv", "as_float64_vector"]

ArrayLike = Union[np.ndarray, Sequence[float], float]


class PyEnv(Protocol):
    """What :class:`CallbackEnv` needs from a Python environment."""

    def reset(self, seed: int) -> ArrayLike:  # pragma: no cover - protocol
        ...

    def step(self, action: np.ndarray) -> Tuple[ArrayLike, float, bool, bool]:  # pragma: no cover
        ...


def as_float64_vector(x: Any, n: int, what: str) -> np.ndarray:
    """``x`` as a contiguous float64 vector of ``n`` entries.

    Integer and float32 input is converted (exactly, or by widening); strings, objects,
    booleans and complex numbers are refused with :class:`InvalidArgumentError`, a wrong
    shape with :class:`DimensionMismatchError`. Finiteness is not checked here.
    """
    a = np.asarray(x)
    if a.dtype.kind not in "fiu":
        raise InvalidArgumentError(f"{what} must be a real numeric array, got dtype {a.dtype}")
    if a.ndim != 1 or a.shape[0] != n:
        raise DimensionMismatchError(f"{what} must have shape ({n},), got {a.shape}")
    return np.ascontiguousarray(a, dtype=np.float64)


def _bounds(x: Optional[ArrayLike], n: int, what: str) -> Optional[np.ndarray]:
    if x is None:
        return None
    a = np.asarray(x)
    if a.ndim == 0:
        a = np.full(n, a, dtype=np.float64) if a.dtype.kind in "fiu" else a
    return as_float64_vector(a, n, what)


# The agent whose library call is running an env callback on this thread (see callback_owner).
_running = threading.local()


def callback_owner() -> Any:
    """The object (an :class:`~tfms3.Agent`) whose library call is running an env callback on
    this thread, or ``None`` outside a callback. The agent uses it to answer a call from a
    callback that runs on a library thread (``search_round_parallel``) with ``BusyError``,
    where waiting for its own lock would never end."""
    return getattr(_running, "owner", None)


class CallbackEnv:
    """A Python environment behind a ``tfms3_env`` struct.

    Args:
        env: the Python environment (see :class:`PyEnv`).
        obs_dim: observation size (the observation returned by ``env`` is flattened and
            must have exactly this many entries).
        act_dim: action size (``env.step`` receives a float64 vector of this size).
        act_low, act_high: action bounds the library checks against the agent's
            (scalars broadcast); ``None`` skips that check.
    """

    def __init__(self, env: PyEnv, obs_dim: int, act_dim: int,
                 act_low: Optional[ArrayLike] = None, act_high: Optional[ArrayLike] = None) -> None:
        if int(obs_dim) <= 0 or int(act_dim) <= 0:
            raise InvalidArgumentError(f"obs_dim and act_dim must be positive, got {obs_dim}, {act_dim}")
        self.env = env
        self.obs_dim = int(obs_dim)
        self.act_dim = int(act_dim)
        self.act_low = _bounds(act_low, self.act_dim, "act_low")
        self.act_high = _bounds(act_high, self.act_dim, "act_high")
        if (self.act_low is None) != (self.act_high is None):
            raise InvalidArgumentError("give both act_low and act_high, or neither")
        #: The exception raised by the last failing callback (consumed by the Agent).
        self.error: Optional[BaseException] = None
        # The agent whose call steps this env (set by the agent for the call's length).
        self._owner: Any = None
        self._obs_nbytes = self.obs_dim * 8
        self._act_type = ctypes.c_double * self.act_dim
        # Keep the CFUNCTYPE objects referenced for as long as the struct can be used.
        self._reset_cb = _lib.RESET_FN(self._reset)
        self._step_cb = _lib.STEP_FN(self._step)
        dp = ctypes.POINTER(ctypes.c_double)
        self.struct = _lib.CEnv(
            None,
            self.obs_dim,
            self.act_dim,
            self.act_low.ctypes.data_as(dp) if self.act_low is not None else None,
            self.act_high.ctypes.data_as(dp) if self.act_high is not None else None,
            self._reset_cb,
            self._step_cb,
        )

    # -- the adapter between the C callbacks and the Python env ----------------------

    def reset(self, seed: int) -> ArrayLike:
        """Start an episode (delegates to ``env.reset``; subclasses adapt other APIs)."""
        return self.env.reset(seed)

    def step(self, action: np.ndarray) -> Tuple[ArrayLike, float, bool, bool]:
        """Apply an action (delegates to ``env.step``)."""
        return self.env.step(action)

    def _write_obs(self, obs: ArrayLike, addr: int, what: str) -> None:
        o = np.asarray(obs)
        if o.dtype.kind not in "fiu":
            raise InvalidArgumentError(f"{what} must be real numbers, got dtype {o.dtype}")
        o = np.ascontiguousarray(o, dtype=np.float64).reshape(-1)
        if o.shape[0] != self.obs_dim:
            raise DimensionMismatchError(f"{what} has {o.shape[0]} entries, obs_dim is {self.obs_dim}")
        ctypes.memmove(addr, o.ctypes.data, self._obs_nbytes)

    def _reset(self, _user: Any, seed: int, obs_out: int) -> int:
        prev, _running.owner = callback_owner(), getattr(self, "_owner", None)
        try:
            self._write_obs(self.reset(int(seed)), obs_out, "observation from reset()")
            return 0
        except BaseException as e:  # noqa: BLE001 - nothing may unwind through C
            self.error = e
            return 1
        finally:
            _running.owner = prev

    def _step(self, _user: Any, action: int, obs_out: int, reward_out: int,
              terminated_out: int, truncated_out: int) -> int:
        prev, _running.owner = callback_owner(), getattr(self, "_owner", None)
        try:
            a = np.frombuffer(self._act_type.from_address(action), dtype=np.float64).copy()
            out = self.step(a)
            if not isinstance(out, tuple) or len(out) != 4:
                raise InvalidArgumentError(
                    "step() must return (obs, reward, terminated, truncated), got "
                    f"{type(out).__name__} of length {len(out) if hasattr(out, '__len__') else '?'}"
                )
            obs, reward, terminated, truncated = out
            self._write_obs(obs, obs_out, "observation from step()")
            ctypes.c_double.from_address(reward_out).value = float(reward)
            ctypes.c_bool.from_address(terminated_out).value = bool(terminated)
            ctypes.c_bool.from_address(truncated_out).value = bool(truncated)
            return 0
        except BaseException as e:  # noqa: BLE001
            self.error = e
            return 1
        finally:
            _running.owner = prev

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.env!r}, obs_dim={self.obs_dim}, act_dim={self.act_dim})"
