"""Python bindings of libtfms3 (TD3 with Tabular-Foundation-Model-guided Subspace Search).

Pure Python on top of the C ABI (``include/tfms3.h``) through ctypes::

    import tfms3, tfms3.gym
    run = tfms3.gym.train("Pendulum-v1", variant="td3", steps=20000, out="runs/pendulum")

The shared library is found through :func:`load_library` (explicit path, ``TFMS3_LIB``,
the repository's ``target/release``, or an installed ``PREFIX/lib``); it is loaded on
first use.
"""

from ._lib import BINDINGS_VERSION, candidate_paths, library_path, load_library, version
from .agent import Agent, EpisodeInfo, SearchResult, Stats, StepInfo, config_text, default_config, memory_bytes
from .env import CallbackEnv, PyEnv
from . import callbacks  # noqa: F401  (tfms3.callbacks.BaseCallback without gymnasium)
from .tabpfn import TabPFNRegressor
from . import errors as _errors
from .errors import *  # noqa: F401,F403  (the exception classes, one per status)

__version__ = BINDINGS_VERSION

__all__ = [
    "Agent",
    "CallbackEnv",
    "PyEnv",
    "TabPFNRegressor",
    "Stats",
    "StepInfo",
    "EpisodeInfo",
    "SearchResult",
    "config_text",
    "default_config",
    "memory_bytes",
    "load_library",
    "library_path",
    "candidate_paths",
    "version",
    "BINDINGS_VERSION",
] + [n for n in _errors.__all__ if n != "error_for_status"]
