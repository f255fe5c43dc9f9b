"""Misuse across threads and callbacks is detected, not undefined (issue 15.4): calls from
two threads are serialized by the binding, a callback re-entering its agent gets BusyError
from the library (and the agent is unchanged), close() while a call runs is refused."""

from __future__ import annotations

import threading

import numpy as np
import pytest

import tfms3
from conftest import SMALL, PointMass


def test_two_threads_training_one_agent_are_serialized(pm_env):
    with tfms3.Agent(1, 1, -1.0, 1.0, seed=1, **SMALL) as a:
        envs = [tfms3.CallbackEnv(PointMass(), 1, 1, -1.0, 1.0) for _ in range(2)]
        errors = []

        def work(env):
            try:
                a.train(env, 600)
            except BaseException as e:  # noqa: BLE001 - reported below
                errors.append(e)

        ts = [threading.Thread(target=work, args=(e,)) for e in envs]
        for t in ts:
            t.start()
        for t in ts:
            t.join()
        assert errors == []
        assert a.stats.env_steps == 1200, "every step of both threads, none lost or doubled"


def test_a_callback_reentering_its_agent_gets_busy_and_changes_nothing():
    with tfms3.Agent(1, 1, -1.0, 1.0, seed=2, **SMALL) as a:
        seen = []

        class Reenter(PointMass):
            def step(self, action):
                if not seen:
                    try:
                        a.act(np.array([0.2]))
                    except tfms3.BusyError as e:
                        seen.append(e)
                    with pytest.raises(tfms3.BusyError, match="inside a call"):
                        a.close()
                return super().step(action)

        a.train(tfms3.CallbackEnv(Reenter(), 1, 1, -1.0, 1.0), 100)
        assert len(seen) == 1 and seen[0].status_name == "TFMS3_BUSY"
        assert a.stats.env_steps == 100, "the agent was neither closed nor disturbed"
        a.act(np.array([0.2]))


def test_close_from_another_thread_during_train_is_refused():
    a = tfms3.Agent(1, 1, -1.0, 1.0, seed=3, **SMALL)
    started = threading.Event()

    class Slow(PointMass):
        def step(self, action):
            started.set()
            return super().step(action)

    t = threading.Thread(target=a.train, args=(tfms3.CallbackEnv(Slow(), 1, 1, -1.0, 1.0), 3000))
    t.start()
    started.wait(10)
    with pytest.raises(tfms3.BusyError, match="another thread"):
        a.close()
    t.join()
    assert a.stats.env_steps == 3000
    a.close()
    with pytest.raises(tfms3.InvalidStateError):
        a.stats


def test_memory_bytes_and_a_config_that_cannot_fit():
    n = tfms3.memory_bytes(17, 6, variant="td3")
    assert 168_000_000 < n < 260_000_000  # a full 1M-transition buffer dominates
    huge = dict(variant="td3", hidden_sizes=(20000, 20000), buffer_size=10**9)
    assert tfms3.memory_bytes(17, 6, **huge) > 1.5e11  # 168 GB of buffer + 24 GB of networks
    with pytest.raises(tfms3.InvalidArgumentError, match="GiB"):
        tfms3.Agent(17, 6, -1.0, 1.0, **huge)


def test_python_arguments_are_not_silently_narrowed(tmp_path, pm_env):
    with tfms3.Agent(1, 1, -1.0, 1.0, seed=4, **SMALL) as a:
        with pytest.raises(tfms3.InvalidArgumentError, match="steps"):
            a.train(pm_env, 2**64 + 5)
        with pytest.raises(tfms3.InvalidArgumentError, match="episodes"):
            a.evaluate(pm_env, episodes=2**32 + 1)
        with pytest.raises(tfms3.InvalidArgumentError, match="NUL"):
            a.save(str(tmp_path / "x.ckpt") + "\0junk")
        assert not (tmp_path / "x.ckpt").exists()
        a.step(np.array([0.1]))
        with pytest.raises(tfms3.InvalidArgumentError, match="terminated"):
            a.step(np.array([0.2]), 0.0, terminated="no")
        with pytest.raises(tfms3.InvalidArgumentError, match="reward"):
            a.step(np.array([0.2]), "1.0")
        with pytest.raises(tfms3.NonFiniteError, match="32-bit"):
            a.step(np.array([0.2]), 1e300)
        assert a.stats.env_steps == 0, "nothing refused was stored"
        a.step(np.array([0.2]), 0.5, terminated=np.bool_(False))
        assert a.stats.env_steps == 1


def test_close_during_search_round_parallel_raises_busy():
    """Issue 33: search_round_parallel was missing from the serialized calls, so close() from
    one of its callbacks returned normally though the library refused the free: the object
    said "closed" and the agent leaked."""
    with tfms3.Agent(3, 1, [-1.0], [1.0], seed=0, variant="random", hidden_sizes=(8, 8), start_steps=10,
                     batch_size=8, grad_window=2, subspace_rank=2, context_size=4, inner_iters=0,
                     search_start=10**9) as a:
        ok = tfms3.CallbackEnv(None, 3, 1, -1.0, 1.0)
        ok.reset = lambda seed: np.zeros(3)
        ok.step = lambda action: (np.zeros(3), 0.0, False, True)
        a.train(ok, 60)
        seen = []

        class Closing(tfms3.CallbackEnv):
            def reset(self, seed):
                if not seen:
                    with pytest.raises(tfms3.BusyError) as e:
                        a.close()
                    seen.append(e.value)
                return np.zeros(3)

            def step(self, action):
                return np.zeros(3), 0.0, False, True

        assert a.search_round_parallel([Closing(None, 3, 1, -1.0, 1.0) for _ in range(2)]).rollouts == 4
        assert len(seen) == 1
        assert a.stats.search_rounds == 1, "the agent is still open and usable"


def test_size_helpers_use_the_c_ranges_and_refuse_negatives():
    """memory_bytes(2**32 + 3, 2) equalled memory_bytes(3, 2) through c_uint32, and
    memory_bytes(-1, 2) was about 3.5e16; seed = 2**64 + 5 was stored as 2**64 - 1."""
    for bad in (2**32 + 3, -1):
        with pytest.raises(tfms3.InvalidArgumentError, match="obs_dim"):
            tfms3.memory_bytes(bad, 2)
        with pytest.raises(tfms3.InvalidArgumentError, match="act_dim"):
            tfms3.memory_bytes(2, bad)
    for seed in (2**64, 2**64 + 5, -1):
        with pytest.raises(tfms3.InvalidArgumentError, match="seed"):
            tfms3.Agent(1, 1, -1.0, 1.0, seed=seed, **SMALL)
        with pytest.raises(tfms3.InvalidArgumentError, match="seed"):
            tfms3.memory_bytes(1, 1, seed=seed)
    with tfms3.Agent(1, 1, -1.0, 1.0, seed=2**64 - 1, **SMALL) as a:
        assert a.config["seed"] == 2**64 - 1


def test_tabpfn_predictions_that_would_not_be_finite_raise():
    """Targets of +-3e38 gave NaN predictions with no error."""
    reg = tfms3.TabPFNRegressor(n_estimators=1)
    x = np.linspace(0, 1, 40).reshape(20, 2)
    y = np.where(np.arange(20) % 2 == 0, 3e38, -3e38)
    reg.fit(x, y)
    with pytest.raises(tfms3.NonFiniteError, match="TabPFN prediction"):
        reg.predict(x[:3])


def _searching_agent(seed):
    a = tfms3.Agent(3, 1, [-1.0], [1.0], seed=seed, variant="random", hidden_sizes=(8, 8), start_steps=10,
                    batch_size=8, grad_window=2, subspace_rank=2, context_size=4, inner_iters=0,
                    search_start=10**9)
    ok = tfms3.CallbackEnv(None, 3, 1, -1.0, 1.0)
    ok.reset = lambda seed: np.zeros(3)
    ok.step = lambda action: (np.zeros(3), 0.0, False, True)
    a.train(ok, 60)
    return a


@pytest.mark.parametrize("call", ["act", "stats", "step", "save"])
def test_a_call_from_a_search_round_parallel_callback_is_busy_not_a_deadlock(call, tmp_path):
    """Outside suite (issue 33): act(), stats or step() from an env callback of
    search_round_parallel hung forever. The callback runs on a library thread while the calling
    thread holds the agent's lock and waits in C for it; the callback waited for that lock. Now
    it gets BusyError, as the library answers a re-entrant call, and the round completes."""
    a = _searching_agent(4)
    calls = {"act": lambda: a.act(np.zeros(3)), "stats": lambda: a.stats,
             "step": lambda: a.step(np.zeros(3)), "save": lambda: a.save(tmp_path / "x.tfms3")}
    seen = []

    class Calling(tfms3.CallbackEnv):
        def reset(self, seed):
            try:
                calls[call]()
                seen.append(None)
            except tfms3.BusyError as e:
                seen.append(e)
            return np.zeros(3)

        def step(self, action):
            return np.zeros(3), 0.0, False, True

    out = {}
    t = threading.Thread(target=lambda: out.setdefault("r", a.search_round_parallel(
        [Calling(None, 3, 1, -1.0, 1.0) for _ in range(3)])), daemon=True)
    t.start()
    t.join(120)
    assert not t.is_alive(), f"{call}() from a callback of search_round_parallel still blocked after 120 s"
    assert out["r"].rollouts == 4
    assert seen and all(isinstance(e, tfms3.BusyError) for e in seen), seen
    assert a.stats.search_rounds == 1
    a.close()


def test_the_same_env_object_twice_in_search_round_parallel_is_refused():
    """Outside suite (issue 33): a plain Python env given twice was wrapped anew each time, so
    the check on the wrappers passed and one object was stepped from two threads at once."""
    a = _searching_agent(5)

    class Plain:
        def reset(self, seed):
            return np.zeros(3)

        def step(self, action):
            return np.zeros(3), 0.0, False, True

    shared = Plain()
    for envs in ([shared, shared], [tfms3.CallbackEnv(shared, 3, 1, -1.0, 1.0), shared],
                 [tfms3.CallbackEnv(shared, 3, 1, -1.0, 1.0), tfms3.CallbackEnv(shared, 3, 1, -1.0, 1.0)]):
        with pytest.raises(tfms3.InvalidArgumentError, match="given twice"):
            a.search_round_parallel(envs)
    assert a.stats.search_rounds == 0
    assert a.search_round_parallel([Plain(), Plain()]).rollouts == 4, "distinct objects are fine"
    a.close()


def test_sizes_an_agent_cannot_have_and_rewards_beyond_the_float_range_are_refused():
    """Outside suite (issue 33): memory_bytes(0, 0) sized an agent that Agent() refuses, and
    step(reward=10**400) raised a bare OverflowError."""
    for dims in ((0, 0), (3, 0), (0, 2)):
        with pytest.raises(tfms3.DimensionMismatchError):
            tfms3.memory_bytes(*dims)
    with tfms3.Agent(1, 1, -1.0, 1.0, seed=1, **SMALL) as a:
        a.step(np.zeros(1))
        with pytest.raises(tfms3.NonFiniteError, match="reward"):
            a.step(np.zeros(1), reward=10**400)
