"""The Pythonic API over the C ABI: config, co-simulation, errors, callbacks, checkpoints."""

from __future__ import annotations

import ctypes
import gc
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import tfms3
from tfms3 import _lib

from conftest import SMALL, PointMass, point_mass_env

PKG_DIR = Path(tfms3.__file__).resolve().parent.parent


# ---- library and version ---------------------------------------------------------------

def test_version_and_library():
    assert tfms3.version() == tfms3.BINDINGS_VERSION == "0.1.0"
    assert tfms3.__version__ == "0.1.0"
    assert os.path.isfile(tfms3.library_path())


def _run_python(code: str, **env) -> subprocess.CompletedProcess:
    e = dict(os.environ)
    e["PYTHONPATH"] = str(PKG_DIR)
    e.update(env)
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True,
                          env=e, cwd=PKG_DIR, timeout=120)


def test_missing_library_gives_clear_error(tmp_path):
    missing = tmp_path / "nope" / "libtfms3.so"
    r = _run_python("""
        import tfms3
        try:
            tfms3.Agent(1, 1, -1, 1)
        except tfms3.LibraryError as e:
            print("LIBERR", e)
        """, TFMS3_LIB=str(missing))
    assert "LIBERR libtfms3 not found" in r.stdout, r.stdout + r.stderr
    assert str(missing) in r.stdout


def test_non_library_file_gives_clear_error(tmp_path):
    bogus = tmp_path / "libtfms3.so"
    bogus.write_text("not an ELF file")
    r = _run_python(f"""
        import tfms3
        try:
            tfms3.load_library({str(bogus)!r})
        except tfms3.LibraryError as e:
            print("LIBERR", e)
        """)
    assert "LIBERR libtfms3 not found" in r.stdout, r.stdout + r.stderr


@pytest.mark.skipif(shutil.which("cc") is None, reason="needs a C compiler to build a fake library")
def test_version_mismatch_gives_clear_error(tmp_path):
    src = tmp_path / "fake.c"
    src.write_text('const char *tfms3_version(void) { return "9.9.9"; }\n')
    so = tmp_path / "libtfms3.so"
    subprocess.run(["cc", "-shared", "-fPIC", str(src), "-o", str(so)], check=True)
    r = _run_python("""
        import tfms3
        try:
            tfms3.Agent(1, 1, -1, 1)
        except tfms3.LibraryError as e:
            print("LIBERR", e)
        """, TFMS3_LIB=str(so))
    assert "LIBERR" in r.stdout and "9.9.9" in r.stdout and "0.1.0" in r.stdout, r.stdout + r.stderr


def test_library_found_from_repo_checkout_without_env_var():
    env = {k: v for k, v in os.environ.items() if k != "TFMS3_LIB"}
    env["PYTHONPATH"] = str(PKG_DIR)
    r = subprocess.run([sys.executable, "-c", "import tfms3; tfms3.version(); print(tfms3.library_path())"],
                       capture_output=True, text=True, env=env, cwd="/", timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().endswith(os.path.join("target", "release", "libtfms3.so"))


# ---- configuration ---------------------------------------------------------------------

def test_config_text_conversion():
    ct = tfms3.config_text
    assert ct("hidden_sizes", (256, 256)) == "256,256"
    assert ct("hidden_sizes", np.array([64, 32])) == "64,32"
    assert ct("common_seed", True) == "true" and ct("common_seed", np.bool_(False)) == "false"
    assert ct("lr_actor", 1e-3) == "0.001" and float(ct("tau", 0.1 + 0.2)) == 0.1 + 0.2
    assert ct("batch_size", np.int64(64)) == "64"
    assert ct("tabpfn_model", Path("/a/b.ckpt")) == "/a/b.ckpt" and ct("tabpfn_model", None) == ""
    with pytest.raises(tfms3.InvalidArgumentError):
        ct("gamma", object())


def test_config_round_trip():
    with tfms3.Agent(4, 2, [-1, -2], [1, 2], seed=42, variant="oneshot", hidden_sizes=(48, 24, 12),
                     lr_actor=1e-3, common_seed=False, surrogate="gp", start_steps=123,
                     tabpfn_model="/tmp/model.ckpt") as a:
        c = a.config
        assert c["seed"] == 42 and c["variant"] == "oneshot" and c["surrogate"] == "gp"
        assert c["hidden_sizes"] == [48, 24, 12] and c["lr_actor"] == 1e-3 and c["start_steps"] == 123
        assert c["common_seed"] is False and c["tabpfn_model"] == "/tmp/model.ckpt"
        assert set(c) == set(tfms3.default_config())
        assert (a.obs_dim, a.act_dim) == (4, 2)
        np.testing.assert_array_equal(a.act_high, [1.0, 2.0])


def test_surrogate_weights_and_the_shipped_pfn():
    # pfn: the PFN embedded in the library, loaded at creation, with its sha256.
    with tfms3.Agent(4, 2, [-1, -2], [1, 2], variant="tfms3", surrogate="pfn") as a:
        w = a.surrogate_weights
        assert w["surrogate"] == "pfn" and w["source"] == "shipped"
        assert w["path"] == "embedded:models/tfms3-pfn-v2.ckpt" and len(w["sha256"]) == 64
    with tfms3.Agent(4, 2, [-1, -2], [1, 2], variant="tfms3", surrogate="gp") as a:
        assert a.surrogate_weights is None
    # A named checkpoint that does not exist fails at creation, saying what to do.
    with pytest.raises(tfms3.NotFoundError, match="surrogate = pfn"):
        tfms3.Agent(4, 2, [-1, -2], [1, 2], variant="tfms3", surrogate="tabpfn", tabpfn_model="/nonexistent/x.ckpt")


def test_bad_config_raises_with_key_name():
    with pytest.raises(tfms3.InvalidArgumentError, match="no_such_key"):
        tfms3.Agent(1, 1, -1, 1, no_such_key=3)
    with pytest.raises(tfms3.InvalidArgumentError, match="gamma") as ei:
        tfms3.Agent(1, 1, -1, 1, gamma=1.5)
    assert ei.value.status == 2 and ei.value.status_name == "TFMS3_INVALID_ARGUMENT"
    assert isinstance(ei.value, ValueError)
    with pytest.raises(tfms3.InvalidArgumentError, match="hidden_sizes"):
        tfms3.Agent(1, 1, -1, 1, hidden_sizes=(0, 4))


def test_bad_agent_arguments():
    with pytest.raises(tfms3.DimensionMismatchError):
        tfms3.Agent(3, 2, [-1, -1, -1], [1, 1])
    with pytest.raises(tfms3.NonFiniteError):
        tfms3.Agent(3, 1, -np.inf, 1.0)
    with pytest.raises(tfms3.InvalidArgumentError):  # low >= high: refused by the library
        tfms3.Agent(3, 1, 1.0, -1.0)
    with pytest.raises(tfms3.InvalidArgumentError):
        tfms3.Agent(0, 1, -1.0, 1.0)


# ---- co-simulation and acting ------------------------------------------------------------

def test_step_episode_protocol(agent):
    a0, info = agent.step([0.5])
    assert a0.shape == (1,) and a0.dtype == np.float64 and -1 <= a0[0] <= 1
    assert not info.episode_done and info.env_steps == 0
    a1, info = agent.step([0.4], reward=-0.16)
    assert info.env_steps == 1 and info.episode_length == 1 and info.episode_return == pytest.approx(-0.16)
    a2, info = agent.step([0.3], reward=-0.09, truncated=True)
    assert info.episode_done and np.all(a2 == 0.0)
    s = agent.stats
    assert s.env_steps == 2 and s.episodes == 1 and s.last_episode_length == 2
    assert s.last_episode_return == pytest.approx(-0.25) and s.total_env_steps == 2


def test_act_is_deterministic_and_pure(agent):
    before = agent.stats
    a = agent.act([0.25])
    np.testing.assert_array_equal(a, agent.act(np.array([0.25])))
    assert agent.stats == before


def test_obs_dtype_and_layout_handling():
    with tfms3.Agent(3, 2, -1.0, 1.0, seed=1, **SMALL) as a:
        ref = a.act(np.array([1.0, 2.0, 3.0]))
        np.testing.assert_array_equal(a.act(np.array([1, 2, 3])), ref)  # int: exact conversion
        np.testing.assert_array_equal(a.act(np.array([1, 2, 3], dtype=np.float32)), ref)
        np.testing.assert_array_equal(a.act([1, 2, 3]), ref)
        big = np.array([1.0, 9.0, 2.0, 9.0, 3.0, 9.0])
        assert not big[::2].flags.c_contiguous
        np.testing.assert_array_equal(a.act(big[::2]), ref)
        with pytest.raises(tfms3.DimensionMismatchError, match=r"shape \(3,\)"):
            a.act(np.zeros(4))
        with pytest.raises(tfms3.DimensionMismatchError):
            a.act(np.zeros((1, 3)))
        with pytest.raises(tfms3.InvalidArgumentError, match="dtype"):
            a.act(np.array(["a", "b", "c"]))
        with pytest.raises(tfms3.InvalidArgumentError, match="dtype"):
            a.act(np.array([1 + 1j, 0, 0]))
        with pytest.raises(tfms3.NonFiniteError):
            a.act([0.0, np.nan, 0.0])
        with pytest.raises(tfms3.NonFiniteError):
            a.step([0.0, 0.0, 0.0], reward=np.inf)
        assert a.stats.env_steps == 0


def test_c_side_checks_are_authoritative(agent):
    # Bypass the Python-side checks: the library itself refuses bad lengths and NaN.
    L = _lib.lib()
    dp = ctypes.POINTER(ctypes.c_double)
    obs, out = np.array([np.nan]), np.zeros(1)
    assert L.tfms3_act(agent._handle, obs.ctypes.data_as(dp), 1, out.ctypes.data_as(dp), 1) == 4
    assert "observation" in _lib.last_error()
    obs = np.zeros(2)
    st = L.tfms3_act(agent._handle, obs.ctypes.data_as(dp), 2, out.ctypes.data_as(dp), 1)
    with pytest.raises(tfms3.DimensionMismatchError, match="obs_dim is 1"):
        _lib.check(st)


def test_status_to_exception_mapping():
    names = {1: tfms3.NullPointerError, 2: tfms3.InvalidArgumentError, 3: tfms3.DimensionMismatchError,
             4: tfms3.NonFiniteError, 5: tfms3.CallbackFailedError, 6: tfms3.IoError,
             7: tfms3.CorruptFileError, 8: tfms3.InvalidStateError, 9: tfms3.NotFoundError,
             10: tfms3.PanicError, 11: tfms3.StoppedError}
    L = _lib.lib()
    for status, cls in names.items():
        e = tfms3.errors.error_for_status(status, "msg")
        assert type(e) is cls and isinstance(e, tfms3.Error) and e.status == status
        assert e.status_name == L.tfms3_status_name(status).decode()
        assert "msg" in str(e) and e.status_name in str(e)
    assert tfms3.StoppedError is not InterruptedError and not issubclass(tfms3.StoppedError, InterruptedError)
    assert isinstance(tfms3.errors.error_for_status(99, "x"), tfms3.Error)


# ---- Python env callbacks -------------------------------------------------------------------

def test_train_and_evaluate_through_python_env(agent, pm_env):
    episodes = []
    assert agent.train(pm_env, 500, on_episode=episodes.append) is True
    s = agent.stats
    assert s.env_steps == 500 and s.updates > 0 and s.episodes == len(episodes) == 500 // PointMass.horizon
    assert [e.episode for e in episodes] == list(range(1, len(episodes) + 1))
    assert all(e.length == PointMass.horizon and not e.terminated for e in episodes)
    assert episodes[-1].env_step == len(episodes) * PointMass.horizon
    m1, s1 = agent.evaluate(pm_env, 5, seed=7)
    m2, s2 = agent.evaluate(pm_env, 5, seed=7)
    assert (m1, s1) == (m2, s2) and m1 <= 0 and s1 >= 0
    assert agent.stats == s


def test_plain_python_env_is_wrapped_automatically(agent):
    env = PointMass()
    agent.train(env, 100)
    assert agent.stats.env_steps == 100 and env.steps == 100


def test_callback_exception_reraised_and_agent_unchanged(agent, pm_env):
    agent.train(pm_env, 300)
    before, params = agent.stats, agent.actor_params
    bad = point_mass_env(fail_on_step=17)
    with pytest.raises(tfms3.CallbackFailedError) as ei:
        agent.evaluate(bad, 3, seed=0)
    assert isinstance(ei.value.__cause__, ValueError) and ei.value.original is ei.value.__cause__
    assert "boom from the Python env" in str(ei.value) and "callback" in str(ei.value)
    assert agent.stats == before
    np.testing.assert_array_equal(agent.actor_params, params)

    agent.episode_reset()
    before = agent.stats
    bad = point_mass_env(fail_on_reset=1, exc=RuntimeError("reset failed"))
    with pytest.raises(tfms3.CallbackFailedError) as ei:
        agent.train(bad, 100)
    assert isinstance(ei.value.__cause__, RuntimeError)
    assert agent.stats == before
    np.testing.assert_array_equal(agent.actor_params, params)
    # The agent still works afterwards.
    agent.train(pm_env, 10)
    assert agent.stats.env_steps == before.env_steps + 10


def test_train_failure_midway_keeps_steps_before_it(agent):
    bad = point_mass_env(fail_on_step=25)
    with pytest.raises(tfms3.CallbackFailedError):
        agent.train(bad, 100)
    assert agent.stats.env_steps == 24


def test_keyboard_interrupt_is_not_wrapped(agent):
    with pytest.raises(KeyboardInterrupt):
        agent.evaluate(point_mass_env(fail_on_step=3, exc=KeyboardInterrupt()), 1)


def test_env_returning_bad_observations(agent):
    class WrongSize(PointMass):
        def reset(self, seed):
            return np.zeros(3)

    with pytest.raises(tfms3.CallbackFailedError) as ei:
        agent.evaluate(tfms3.CallbackEnv(WrongSize(), 1, 1), 1)
    assert isinstance(ei.value.__cause__, tfms3.DimensionMismatchError)

    class NaNObs(PointMass):
        def step(self, action):
            obs, r, te, tr = super().step(action)
            return np.array([np.nan]), r, te, tr

    with pytest.raises(tfms3.NonFiniteError):  # checked by the library
        agent.evaluate(tfms3.CallbackEnv(NaNObs(), 1, 1), 1)

    class BadTuple(PointMass):
        def step(self, action):
            return np.zeros(1), 0.0

    with pytest.raises(tfms3.CallbackFailedError, match="must return"):
        agent.evaluate(tfms3.CallbackEnv(BadTuple(), 1, 1), 1)


def test_env_dimension_and_bounds_checked_by_library(agent):
    with pytest.raises(tfms3.DimensionMismatchError):
        agent.evaluate(tfms3.CallbackEnv(PointMass(), 2, 1), 1)
    with pytest.raises(tfms3.InvalidArgumentError, match="bounds"):
        agent.evaluate(tfms3.CallbackEnv(PointMass(), 1, 1, -2.0, 2.0), 1)


def test_on_episode_can_stop_and_errors_propagate(agent, pm_env):
    seen = []

    def stop_after_two(info):
        seen.append(info)
        return len(seen) < 2

    assert agent.train(pm_env, 1000, on_episode=stop_after_two) is False
    assert len(seen) == 2 and agent.stats.env_steps == 2 * PointMass.horizon

    def raising(info):
        raise KeyError("from on_episode")

    with pytest.raises(tfms3.CallbackFailedError) as ei:
        agent.train(pm_env, 1000, on_episode=raising)
    assert isinstance(ei.value.__cause__, KeyError)


# ---- search -------------------------------------------------------------------------------

def test_search_round_on_td3_agent_is_invalid_state(agent, pm_env):
    agent.train(pm_env, 50)
    before = agent.stats
    assert agent.search_due is False
    with pytest.raises(tfms3.InvalidStateError):
        agent.search_round(pm_env)
    assert agent.stats == before


def test_search_log_path_property(agent, tmp_path):
    assert agent.search_log_path is None
    agent.search_log_path = tmp_path / "search.jsonl"
    assert agent.search_log_path == str(tmp_path / "search.jsonl")
    agent.search_log_path = None
    assert agent.search_log_path is None


# ---- parameters and checkpoints --------------------------------------------------------------

def test_actor_params_get_set(agent):
    p = agent.actor_params
    assert p.dtype == np.float32 and p.shape == (agent.actor_param_count,)
    # 1 -> 32 -> 32 -> 1 with biases
    assert agent.actor_param_count == (1 * 32 + 32) + (32 * 32 + 32) + (32 * 1 + 1)
    q = (p * 0.5).astype(np.float64)  # float64 input is accepted (converted to float32)
    agent.actor_params = q
    np.testing.assert_array_equal(agent.actor_params, q.astype(np.float32))
    with pytest.raises(tfms3.DimensionMismatchError):
        agent.actor_params = p[:-1]
    bad = p.copy()
    bad[3] = np.nan
    with pytest.raises(tfms3.NonFiniteError):
        agent.actor_params = bad
    with pytest.raises(tfms3.NonFiniteError):
        agent.actor_params = np.full(p.shape, 1e300)
    np.testing.assert_array_equal(agent.actor_params, q.astype(np.float32))


def test_save_load_bit_identical_and_resume(agent, pm_env, tmp_path):
    agent.train(pm_env, 400)
    path = tmp_path / "agent.tfms3"
    agent.save(path)
    with tfms3.Agent.load(path) as b:
        assert (b.obs_dim, b.act_dim) == (1, 1)
        assert b.stats == agent.stats and b.config == agent.config
        pa, pb = agent.actor_params, b.actor_params
        assert pa.tobytes() == pb.tobytes()
        # Continuing from the checkpoint equals never having stopped.
        agent.train(pm_env, 200)
        b.train(point_mass_env(), 200)
        assert agent.actor_params.tobytes() == b.actor_params.tobytes()
        assert agent.stats == b.stats


def test_load_errors(tmp_path):
    with pytest.raises(tfms3.NotFoundError):
        tfms3.Agent.load(tmp_path / "missing.tfms3")
    junk = tmp_path / "junk.tfms3"
    junk.write_bytes(b"\x00" * 64)
    with pytest.raises(tfms3.CorruptFileError):
        tfms3.Agent.load(junk)


def test_truncated_checkpoint_is_corrupt(agent, tmp_path):
    path = tmp_path / "a.tfms3"
    agent.save(path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(tfms3.CorruptFileError):
        tfms3.Agent.load(path)


def test_save_to_missing_folder_is_io_error(agent, tmp_path):
    with pytest.raises(tfms3.IoError):
        agent.save(tmp_path / "no" / "such" / "dir" / "a.tfms3")


# ---- lifetime -------------------------------------------------------------------------------

def test_close_and_context_manager():
    a = tfms3.Agent(1, 1, -1, 1, **SMALL)
    with a:
        a.act([0.0])
    with pytest.raises(tfms3.InvalidStateError, match="closed"):
        a.act([0.0])
    a.close()  # idempotent
    assert "closed" in repr(a)


def test_del_frees_without_error():
    for _ in range(5):
        a = tfms3.Agent(2, 1, -1, 1, **SMALL)
        a.step([0.0, 0.0])
        del a
    gc.collect()
