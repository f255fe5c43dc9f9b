"""Shared fixtures: a small pure-Python environment and small agent configurations."""

from __future__ import annotations

from typing import Tuple

import numpy as np
import pytest

import tfms3

#: Small, fast TD3 settings for tests.
SMALL = dict(variant="td3", hidden_sizes=(32, 32), start_steps=200, batch_size=32, buffer_size=10000,
             lr_actor=1e-3, lr_critic=1e-3)


class PointMass:
    """1-D point mass: x' = x + 0.1 a, reward -x^2, 40-step episodes (truncated).

    ``fail_on_step`` / ``fail_on_reset`` make it raise on the n-th call (1-based), to test
    how Python exceptions travel through the library.
    """

    horizon = 40

    def __init__(self, fail_on_step: int = 0, fail_on_reset: int = 0, exc: BaseException = None) -> None:
        self.fail_on_step, self.fail_on_reset = fail_on_step, fail_on_reset
        self.exc = exc if exc is not None else ValueError("boom from the Python env")
        self.steps = self.resets = 0
        self.x, self.t = 0.0, 0

    def reset(self, seed: int) -> np.ndarray:
        self.resets += 1
        if self.resets == self.fail_on_reset:
            raise self.exc
        self.x = float(np.random.default_rng(seed).uniform(-1.0, 1.0))
        self.t = 0
        return np.array([self.x])

    def step(self, action: np.ndarray) -> Tuple[np.ndarray, float, bool, bool]:
        self.steps += 1
        if self.steps == self.fail_on_step:
            raise self.exc
        self.x += 0.1 * float(action[0])
        self.t += 1
        return np.array([self.x]), -self.x * self.x, False, self.t >= self.horizon


def point_mass_env(**kw) -> tfms3.CallbackEnv:
    return tfms3.CallbackEnv(PointMass(**kw), 1, 1, -1.0, 1.0)


@pytest.fixture
def agent():
    with tfms3.Agent(1, 1, -1.0, 1.0, seed=3, **SMALL) as a:
        yield a


@pytest.fixture
def pm_env():
    return point_mass_env()
