"""Shared fixtures of the FMU tests: where the built FMUs and libtfms3.so are, and a ctypes
binding of the few tfms3 functions the reference computations need.

`make test-fmu` sets TFMS3_FMU_DIR (build/fmu), TFMS3_FMU_STAGE (build/fmu/stage) and
TFMS3_LIB (target/release/libtfms3.so); without them the defaults below are used.
"""
import ctypes
import os
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
FMU_DIR = pathlib.Path(os.environ.get("TFMS3_FMU_DIR", ROOT / "build" / "fmu"))
STAGE_DIR = pathlib.Path(os.environ.get("TFMS3_FMU_STAGE", FMU_DIR / "stage"))
LIB = pathlib.Path(os.environ.get("TFMS3_LIB", ROOT / "target" / "release" / "libtfms3.so"))

CONTROLLER = FMU_DIR / "test" / "TFMS3Controller.fmu"  # 17 x 6, library defaults
CONTROLLER_PM = FMU_DIR / "pm" / "TFMS3Controller.fmu"
# The point mass with variant tfms3 (streaming search), its search log next to it.
CONTROLLER_PM_SEARCH = FMU_DIR / "pm_search" / "TFMS3Controller.fmu"
HALF_CHEETAH = FMU_DIR / "HalfCheetah.fmu"
POINT_MASS = FMU_DIR / "PointMass.fmu"
ALL_FMUS = [CONTROLLER, CONTROLLER_PM, CONTROLLER_PM_SEARCH, HALF_CHEETAH, POINT_MASS]


def require(path):
    if not pathlib.Path(path).exists():
        pytest.fail(f"{path} is missing: run 'make fmu' (or 'make test-fmu')")
    return str(path)


class _ConfigHandle:
    """A tfms3_config handle, freed with this object."""

    def __init__(self, lib, h):
        self.lib, self.h = lib, h

    def __del__(self):
        self.lib.tfms3_config_free(self.h)


class Tfms3:
    """ctypes binding of libtfms3.so: the calls the reference computations use."""

    def __init__(self, path):
        self.lib = ctypes.CDLL(require(path))
        L = self.lib
        L.tfms3_last_error_message.restype = ctypes.c_char_p
        L.tfms3_config_new.argtypes = [ctypes.POINTER(ctypes.c_void_p)]
        L.tfms3_config_free.argtypes = [ctypes.c_void_p]
        L.tfms3_config_set.argtypes = [ctypes.c_void_p, ctypes.c_char_p, ctypes.c_char_p]
        L.tfms3_config_get.argtypes = [ctypes.c_void_p, ctypes.c_char_p, ctypes.c_char_p, ctypes.c_size_t]
        L.tfms3_agent_new.argtypes = [ctypes.c_void_p, ctypes.c_uint32, ctypes.c_uint32,
                                      ctypes.POINTER(ctypes.c_double), ctypes.POINTER(ctypes.c_double),
                                      ctypes.POINTER(ctypes.c_void_p)]
        L.tfms3_agent_free.argtypes = [ctypes.c_void_p]
        L.tfms3_act.argtypes = [ctypes.c_void_p, ctypes.POINTER(ctypes.c_double), ctypes.c_uint32,
                                ctypes.POINTER(ctypes.c_double), ctypes.c_uint32]
        L.tfms3_save.argtypes = [ctypes.c_void_p, ctypes.c_char_p]
        L.tfms3_load.argtypes = [ctypes.c_char_p, ctypes.POINTER(ctypes.c_void_p)]
        L.tfms3_actor_param_count.argtypes = [ctypes.c_void_p]
        L.tfms3_actor_param_count.restype = ctypes.c_uint64
        L.tfms3_get_actor_params.argtypes = [ctypes.c_void_p, ctypes.POINTER(ctypes.c_float), ctypes.c_uint64]
        L.tfms3_set_actor_params.argtypes = [ctypes.c_void_p, ctypes.POINTER(ctypes.c_float), ctypes.c_uint64]

    def check(self, status, what):
        if status != 0:
            raise RuntimeError(f"{what}: {self.lib.tfms3_last_error_message().decode()}")

    def config_new(self):
        """tfms3_config_new(): the defaults, freed when the returned object goes."""
        h = ctypes.c_void_p()
        self.check(self.lib.tfms3_config_new(ctypes.byref(h)), "config_new")
        return _ConfigHandle(self.lib, h)

    def config(self, **kv):
        """tfms3_config_new() + variant td3 (like the FMU) + the given keys."""
        cfg = self.config_new()
        for k, v in [("variant", "td3")] + list(kv.items()):
            self.check(self.lib.tfms3_config_set(cfg.h, k.encode(), str(v).encode()), f"set {k}")
        return cfg

    def config_get(self, cfg, key):
        buf = ctypes.create_string_buffer(4096)
        self.check(self.lib.tfms3_config_get(cfg.h, key.encode(), buf, 4096), f"get {key}")
        return buf.value.decode()

    def agent_new(self, cfg, obs_dim, act_dim, low=-1.0, high=1.0):
        lo = (ctypes.c_double * act_dim)(*([low] * act_dim))
        hi = (ctypes.c_double * act_dim)(*([high] * act_dim))
        a = ctypes.c_void_p()
        self.check(self.lib.tfms3_agent_new(cfg.h, obs_dim, act_dim, lo, hi, ctypes.byref(a)), "agent_new")
        return a

    def load(self, path):
        a = ctypes.c_void_p()
        self.check(self.lib.tfms3_load(str(path).encode(), ctypes.byref(a)), "load")
        return a

    def save(self, agent, path):
        self.check(self.lib.tfms3_save(agent, str(path).encode()), "save")

    def act(self, agent, obs, act_dim):
        o = (ctypes.c_double * len(obs))(*obs)
        out = (ctypes.c_double * act_dim)()
        self.check(self.lib.tfms3_act(agent, o, len(obs), out, act_dim), "act")
        return list(out)

    def perturb_actor(self, agent, rng, scale):
        n = self.lib.tfms3_actor_param_count(agent)
        p = (ctypes.c_float * n)()
        self.check(self.lib.tfms3_get_actor_params(agent, p, n), "get params")
        noise = rng.normal(0, scale, n)
        q = (ctypes.c_float * n)(*[p[k] + noise[k] for k in range(n)])
        self.check(self.lib.tfms3_set_actor_params(agent, q, n), "set params")

    def free(self, agent):
        self.lib.tfms3_agent_free(agent)


@pytest.fixture(scope="session")
def tfms3():
    return Tfms3(LIB)


# FMPy 0.3.32's native logger proxy (fmpy/logging) keeps ONE global pointer to the Python
# logger, set by every addLoggerProxy call; simulate_fmu(logger=f) points it at a temporary
# ctypes thunk that is freed when the call returns, and a later FMU that logs through FMPy's
# default callbacks (e.g. inside simulate_ssp) then jumps into freed memory (segfault).
# restore_default_logger() re-points the global at a thunk that lives for the whole session.
def _print_log(env, instance, status, category, message):
    print(f"[{status}] {instance.decode(errors='replace')}: {message.decode(errors='replace')}")


def _make_default_logger():
    from fmpy.fmi2 import fmi2CallbackFunctions, fmi2CallbackLoggerTYPE
    return fmi2CallbackFunctions(), fmi2CallbackLoggerTYPE(_print_log)


_DEFAULT_CB, _DEFAULT_THUNK = _make_default_logger()


def restore_default_logger():
    from fmpy.logging import addLoggerProxy
    _DEFAULT_CB.logger = _DEFAULT_THUNK
    addLoggerProxy(ctypes.byref(_DEFAULT_CB))


def simulate(*args, log=None, **kwargs):
    """fmpy.simulate_fmu with a logger (a LogCollector or the session's printer), leaving
    FMPy's global logger pointer valid afterwards (see restore_default_logger)."""
    from fmpy import simulate_fmu
    try:
        return simulate_fmu(*args, logger=log if log is not None else _print_log, **kwargs)
    finally:
        restore_default_logger()


class LogCollector:
    """An FMI logger callback for fmpy.simulate_fmu(logger=...), keeping every message."""

    def __init__(self):
        self.messages = []

    def __call__(self, env, instance, status, category, message):
        self.messages.append((status, category.decode(errors="replace"), message.decode(errors="replace")))

    def callbacks(self):
        """fmi2CallbackFunctions for FMU2Slave.instantiate(callbacks=...), as simulate_fmu builds them."""
        from ctypes import byref
        from fmpy.fmi2 import (fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, fmi2CallbackAllocateMemoryTYPE,
                               fmi2CallbackFreeMemoryTYPE, calloc, free)
        from fmpy.logging import addLoggerProxy
        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(self)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        addLoggerProxy(byref(cb))
        self._keep = cb  # the callbacks must outlive the instance
        return cb

    def text(self):
        return "\n".join(m for _, _, m in self.messages)


@pytest.fixture
def log():
    yield LogCollector()
    restore_default_logger()


@pytest.fixture(autouse=True)
def _valid_fmpy_logger():
    restore_default_logger()
    yield
