"""Callbacks of :func:`tfms3.gym.train`, in the Stable-Baselines3 convention.

A callback is a :class:`BaseCallback` subclass overriding any of its hooks, a plain callable
(called for every event), or a list of these (:class:`CallbackList`). Every hook gets one
:class:`CallbackLocals`; a hook that returns ``False`` (exactly ``False``: ``None``
continues, unlike SB3, as ``Agent.train``'s ``on_episode`` does) stops training at the end
of the current step, after that step's checkpoint and evaluation bookkeeping, so the run
folder can be resumed (``train(..., resume=True)``).

Order of the hooks within one training step: ``on_episode_end`` (the training episode that
ended with this step), ``on_round`` (one call per search-log record written during the
step), ``on_eval``, then ``on_step``. ``on_training_start`` comes before the evaluation at
step 0 (or, when resuming, before the first new step); ``on_training_end`` after the final
checkpoint, also when a hook stopped training, not when an exception ended it.

Example::

    class StopAtReturn(tfms3.callbacks.BaseCallback):
        def on_eval(self, loc):
            return loc.eval_mean < -200      # False (stop) once the policy is good enough

    tfms3.gym.train("Pendulum-v1", callback=[StopAtReturn(), lambda loc: print(loc.event, loc.step)])
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Dict, Iterable, List, Optional, Union

from .agent import Agent, SearchResult
from .errors import InvalidArgumentError

__all__ = ["BaseCallback", "CallbackList", "FunctionCallback", "CallbackLocals", "make_callback", "EVENTS"]

#: The ``event`` names, which are also the hook names without ``on_``.
EVENTS = ("training_start", "step", "episode_end", "round", "eval", "training_end")


@dataclass(frozen=True)
class CallbackLocals:
    """What every hook receives. The fields for other events keep their defaults (NaN,
    0, ``None``)."""

    #: ``"training_start"``, ``"step"``, ``"episode_end"``, ``"round"``, ``"eval"`` or
    #: ``"training_end"``.
    event: str
    #: The agent being trained (do not close it; calling its methods between steps is fine).
    agent: Agent
    #: The run folder.
    out: Path
    #: Training env steps so far (``agent.stats.env_steps``; continues across a resume).
    step: int
    #: The run's target number of training steps (``train(steps=...)``).
    steps: int
    #: Finished training episodes so far (the rows of ``progress.csv``).
    episodes: int
    #: Return of the last finished training episode (NaN before the first).
    last_return: float
    #: Whether this ``train`` call continued a checkpoint.
    resumed: bool = False
    #: ``episode_end``: the episode's return and length (its ``progress.csv`` row).
    episode_return: float = math.nan
    episode_length: int = 0
    #: ``round``: the search round's record, the JSON object of its ``search.jsonl`` line
    #: (a skipped round is ``{"env_step", "skipped"}``).
    round: Optional[Dict[str, Any]] = None
    #: ``round`` with ``search_mode = "rollout"``: what ``Agent.search_round`` returned
    #: (``None`` for a skipped round and in stream mode).
    search: Optional[SearchResult] = None
    #: ``eval``: mean and population std of the deterministic policy's returns over
    #: ``eval_episodes`` episodes (the ``eval.csv`` row).
    eval_mean: float = math.nan
    eval_std: float = math.nan

    @property
    def total_env_steps(self) -> int:
        """Training plus search env steps (``agent.stats.total_env_steps``)."""
        return self.agent.stats.total_env_steps


class BaseCallback:
    """Override the hooks you need. Before each hook, ``self.locals`` (the
    :class:`CallbackLocals` also passed as the argument), ``self.agent`` and
    ``self.num_timesteps`` (training steps so far) are set, as in SB3.

    ``on_step``, ``on_episode_end``, ``on_round`` and ``on_eval`` stop training by returning
    ``False``.
    """

    def __init__(self) -> None:
        self.locals: Optional[CallbackLocals] = None
        self.agent: Optional[Agent] = None
        self.num_timesteps = 0
        #: Number of ``on_step`` calls.
        self.n_calls = 0

    def _dispatch(self, loc: CallbackLocals) -> bool:
        """Run the hook for ``loc.event``; False = stop."""
        self.locals, self.agent, self.num_timesteps = loc, loc.agent, loc.step
        if loc.event == "step":
            self.n_calls += 1
        return getattr(self, "on_" + loc.event)(loc) is not False

    def on_training_start(self, locals: CallbackLocals) -> None:  # noqa: A002 - SB3's name
        """Once, before the first evaluation (new run) or the first new step (resume)."""

    def on_step(self, locals: CallbackLocals) -> Optional[bool]:  # noqa: A002
        """After every training step (not after a streaming round's candidate steps)."""
        return True

    def on_episode_end(self, locals: CallbackLocals) -> Optional[bool]:  # noqa: A002
        """After every finished training episode (``episode_return``, ``episode_length``)."""
        return True

    def on_round(self, locals: CallbackLocals) -> Optional[bool]:  # noqa: A002
        """After every search round, run or skipped (``round``, ``search``)."""
        return True

    def on_eval(self, locals: CallbackLocals) -> Optional[bool]:  # noqa: A002
        """After every evaluation (``eval_mean``, ``eval_std``)."""
        return True

    def on_training_end(self, locals: CallbackLocals) -> None:  # noqa: A002
        """Once, after the final checkpoint."""


class FunctionCallback(BaseCallback):
    """A plain callable ``fn(locals)`` called for every event; ``False`` stops training."""

    def __init__(self, fn: Callable[[CallbackLocals], Any]) -> None:
        super().__init__()
        self.fn = fn

    def _dispatch(self, loc: CallbackLocals) -> bool:
        super()._dispatch(loc)
        return self.fn(loc) is not False


class CallbackList(BaseCallback):
    """Several callbacks, called in order; every one sees every event, and training stops
    when any of them asks."""

    def __init__(self, callbacks: Iterable[Any]) -> None:
        super().__init__()
        self.callbacks: List[BaseCallback] = [c for c in (make_callback(x) for x in callbacks) if c is not None]

    def _dispatch(self, loc: CallbackLocals) -> bool:
        super()._dispatch(loc)
        keep = True
        for c in self.callbacks:
            keep = c._dispatch(loc) and keep
        return keep


CallbackLike = Union[None, BaseCallback, Callable[[CallbackLocals], Any], Iterable[Any]]


def make_callback(callback: CallbackLike) -> Optional[BaseCallback]:
    """``callback`` as one :class:`BaseCallback` (``None`` stays ``None``)."""
    if callback is None or isinstance(callback, BaseCallback):
        return callback
    if isinstance(callback, (list, tuple)):
        return CallbackList(callback)
    if callable(callback):
        return FunctionCallback(callback)
    raise InvalidArgumentError(
        f"callback must be a tfms3.callbacks.BaseCallback, a callable or a list of them, got {type(callback).__name__}"
    )
