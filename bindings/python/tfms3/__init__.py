"""Python bindings of libtfms3 (TD3 with Tabular-Foundation-Model-guided Subspace Search).

Pure Python on top of the C ABI (``include/tfms3.h``) through ctypes::

    import tfms3, tfms3.gym
    run = tfms3.gym.train("Pendulum-v1", variant="td3", steps=20000, out="runs/pendulum")

The shared library is found through :func:`load_library` (explicit path, ``TFMS3_LIB``,
the repository's ``target/release``, or an installed ``PREFIX/lib``); it is loaded on
first use.
"""

from ._lib import BINDINGS_VERSION, candidate_paths, library_path, load_library, version
from .agent import Agent, EpisodeInfo, SearchResult, Stats, StepInfo, config_text, default_config
from .env import CallbackEnv, PyEnv
from .errors import (
    CallbackFailedError,
    CorruptFileError,
    DimensionMismatchError,
    Error,
    InvalidArgumentError,
    InvalidStateError,
    IoError,
    LibraryError,
    NonFiniteError,
    NotFoundError,
    NullPointerError,
    PanicError,
    StoppedError,
)

__version__ = BINDINGS_VERSION

__all__ = [
    "Agent",
    "CallbackEnv",
    "PyEnv",
    "Stats",
    "StepInfo",
    "EpisodeInfo",
    "SearchResult",
    "config_text",
    "default_config",
    "load_library",
    "library_path",
    "candidate_paths",
    "version",
    "BINDINGS_VERSION",
    "Error",
    "LibraryError",
    "NullPointerError",
    "InvalidArgumentError",
    "DimensionMismatchError",
    "NonFiniteError",
    "CallbackFailedError",
    "IoError",
    "CorruptFileError",
    "InvalidStateError",
    "NotFoundError",
    "PanicError",
    "StoppedError",
]
