"""Finding and loading libtfms3 through ctypes, and the C declarations of include/tfms3.h.

The shared library is looked up, in this order:

1. the explicit path given to :func:`load_library`;
2. the ``TFMS3_LIB`` environment variable (a file path);
3. ``libtfms3.so`` in this package's folder (the copy a wheel bundles);
4. ``target/release/libtfms3.so`` of the repository checkout this package lives in
   (found by walking up from this file to a folder holding ``Cargo.toml`` and
   ``include/tfms3.h``);
5. an installed copy: ``PREFIX/lib/libtfms3.so`` for PREFIX in ``TFMS3_PREFIX``,
   ``sys.prefix``, ``/usr/local`` and ``/usr``, then ``ctypes.util.find_library``.

The library's ``tfms3_version()`` must equal :data:`BINDINGS_VERSION`.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys
import threading
from ctypes import (
    CFUNCTYPE,
    POINTER,
    Structure,
    c_bool,
    c_char,
    c_char_p,
    c_double,
    c_float,
    c_int,
    c_size_t,
    c_uint32,
    c_uint64,
    c_void_p,
)
from pathlib import Path
from typing import Any, List, Optional, Union

from .errors import Error, LibraryError, error_for_status

#: The library version these bindings were written for.
BINDINGS_VERSION = "0.1.0"

TFMS3_MAX_HIDDEN = 8
TFMS3_PATH_MAX = 1024

if sys.platform == "darwin":
    _LIB_NAME = "libtfms3.dylib"
elif sys.platform == "win32":
    _LIB_NAME = "tfms3.dll"
else:
    _LIB_NAME = "libtfms3.so"


# ---- C structs (field order and types exactly as in include/tfms3.h) -----------------

class Config(Structure):
    """``struct tfms3_config``."""

    _fields_ = [
        ("seed", c_uint64),
        ("start_steps", c_uint64),
        ("batch_size", c_uint32),
        ("policy_delay", c_uint32),
        ("gamma", c_double),
        ("tau", c_double),
        ("lr_actor", c_double),
        ("lr_critic", c_double),
        ("policy_noise", c_double),
        ("noise_clip", c_double),
        ("expl_noise", c_double),
        ("hidden_sizes", c_uint32 * TFMS3_MAX_HIDDEN),
        ("num_hidden", c_uint32),
        ("buffer_size", c_uint64),
        ("variant", c_uint32),
        ("surrogate", c_uint32),
        ("search_start", c_uint64),
        ("search_period", c_uint64),
        ("subspace_rank", c_uint32),
        ("grad_window", c_uint32),
        ("grad_stride", c_uint32),
        ("context_size", c_uint32),
        ("inner_iters", c_uint32),
        ("candidates", c_uint32),
        ("trust_radius", c_double),
        ("sample_sigma", c_double),
        ("episodes_per_candidate", c_uint32),
        ("common_seed", c_uint32),
        ("holdout_episodes", c_uint32),
        ("accept", c_uint32),
        ("tabpfn_n_estimators", c_uint32),
        ("tabpfn_threads", c_uint32),
        ("tabpfn_model", c_char * TFMS3_PATH_MAX),
        ("tabpfn_device", c_uint32),
        ("pfn_n_estimators", c_uint32),
        ("diag_every", c_uint32),
        ("diag_pool", c_uint32),
        ("diag_episodes", c_uint32),
        ("search_to_replay", c_uint32),
        ("search_mode", c_uint32),
        ("stream_window", c_uint64),
        ("stream_store", c_uint32),
        ("stream_critic_updates", c_uint32),
    ]


class CStats(Structure):
    """``struct tfms3_stats``."""

    _fields_ = [
        ("env_steps", c_uint64),
        ("search_env_steps", c_uint64),
        ("episodes", c_uint64),
        ("updates", c_uint64),
        ("actor_updates", c_uint64),
        ("search_rounds", c_uint64),
        ("last_episode_return", c_double),
        ("last_episode_length", c_uint64),
        ("diagnostic_env_steps", c_uint64),
        ("holdout_env_steps", c_uint64),
    ]


# Callbacks take raw addresses (c_void_p) for the arrays: cheaper than POINTER() objects.
RESET_FN = CFUNCTYPE(c_int, c_void_p, c_uint64, c_void_p)
STEP_FN = CFUNCTYPE(c_int, c_void_p, c_void_p, c_void_p, POINTER(c_double), POINTER(c_bool), POINTER(c_bool))


class CEnv(Structure):
    """``struct tfms3_env``."""

    _fields_ = [
        ("user", c_void_p),
        ("obs_dim", c_uint32),
        ("act_dim", c_uint32),
        ("act_low", POINTER(c_double)),
        ("act_high", POINTER(c_double)),
        ("reset", RESET_FN),
        ("step", STEP_FN),
    ]


class CEpisodeInfo(Structure):
    """``struct tfms3_episode_info``."""

    _fields_ = [
        ("env_step", c_uint64),
        ("episode", c_uint64),
        ("episode_return", c_double),
        ("length", c_uint64),
        ("terminated", c_bool),
        ("search_env_steps", c_uint64),
        ("search_rounds", c_uint64),
    ]


EPISODE_FN = CFUNCTYPE(c_int, c_void_p, POINTER(CEpisodeInfo))


class CStepInfo(Structure):
    """``struct tfms3_step_info``."""

    _fields_ = [
        ("episode_done", c_bool),
        ("search_due", c_bool),
        ("env_steps", c_uint64),
        ("episode_return", c_double),
        ("episode_length", c_uint64),
        ("phase", c_uint32),
        ("round", c_uint64),
        ("candidate", c_uint32),
        ("candidates", c_uint32),
        ("candidate_return", c_double),
    ]


class CSearchResult(Structure):
    """``struct tfms3_search_result``."""

    _fields_ = [
        ("base_return", c_double),
        ("y0", c_double),
        ("best_return", c_double),
        ("accepted", c_bool),
        ("rollouts", c_uint32),
        ("env_steps", c_uint64),
        ("holdout_base", c_double),
        ("holdout_best", c_double),
        ("rank", c_uint32),
    ]


class AgentHandle(Structure):
    """Opaque ``struct tfms3_agent``."""


AGENT_P = POINTER(AgentHandle)
_DP = POINTER(c_double)
_FP = POINTER(c_float)

# name: (restype, argtypes); restype c_int = a tfms3_status.
_PROTOTYPES = {
    "tfms3_version": (c_char_p, []),
    "tfms3_last_error_message": (c_char_p, []),
    "tfms3_status_name": (c_char_p, [c_int]),
    "tfms3_config_default": (Config, []),
    "tfms3_config_set": (c_int, [POINTER(Config), c_char_p, c_char_p]),
    "tfms3_config_get": (c_int, [POINTER(Config), c_char_p, POINTER(c_char), c_size_t]),
    "tfms3_config_to_json": (c_int, [POINTER(Config), POINTER(c_char), c_size_t, POINTER(c_size_t)]),
    "tfms3_config_validate": (c_int, [POINTER(Config)]),
    "tfms3_memory_bytes": (c_int, [POINTER(Config), c_uint32, c_uint32, POINTER(c_uint64)]),
    "tfms3_agent_new": (c_int, [POINTER(Config), c_uint32, c_uint32, _DP, _DP, POINTER(AGENT_P)]),
    "tfms3_agent_free": (None, [AGENT_P]),
    "tfms3_agent_config": (c_int, [AGENT_P, POINTER(Config)]),
    "tfms3_agent_stats": (c_int, [AGENT_P, POINTER(CStats)]),
    "tfms3_agent_dims": (c_int, [AGENT_P, POINTER(c_uint32), POINTER(c_uint32), POINTER(c_double), POINTER(c_double)]),
    "tfms3_train": (c_int, [AGENT_P, POINTER(CEnv), c_uint64, EPISODE_FN, c_void_p]),
    "tfms3_step": (c_int, [AGENT_P, _DP, c_uint32, c_double, c_bool, c_bool, _DP, c_uint32, POINTER(CStepInfo)]),
    "tfms3_episode_reset": (c_int, [AGENT_P]),
    "tfms3_act": (c_int, [AGENT_P, _DP, c_uint32, _DP, c_uint32]),
    "tfms3_evaluate": (c_int, [AGENT_P, POINTER(CEnv), c_uint32, c_uint64, _DP, _DP]),
    "tfms3_save": (c_int, [AGENT_P, c_char_p]),
    "tfms3_load": (c_int, [c_char_p, POINTER(AGENT_P)]),
    "tfms3_actor_param_count": (c_uint64, [AGENT_P]),
    "tfms3_get_actor_params": (c_int, [AGENT_P, _FP, c_uint64]),
    "tfms3_set_actor_params": (c_int, [AGENT_P, _FP, c_uint64]),
    "tfms3_search_log_path": (c_int, [AGENT_P, c_char_p]),
    "tfms3_surrogate_weights": (c_int, [AGENT_P, POINTER(c_char), c_size_t, POINTER(c_size_t)]),
    "tfms3_search_due": (c_bool, [AGENT_P]),
    "tfms3_search_round": (c_int, [AGENT_P, POINTER(CEnv), POINTER(CSearchResult)]),
}


class TabPFNHandle(Structure):
    """Opaque ``struct tfms3_tabpfn``."""


TABPFN_P = POINTER(TabPFNHandle)

# Entry points newer than the library a running experiment driver may still load: they are
# bound when present, and only their users fail (with a clear error) when they are not.
_OPTIONAL_PROTOTYPES = {
    "tfms3_tabpfn_new": (c_int, [c_char_p, c_size_t, c_uint64, POINTER(TABPFN_P)]),
    "tfms3_tabpfn_free": (None, [TABPFN_P]),
    "tfms3_tabpfn_set": (c_int, [TABPFN_P, c_char_p, c_char_p]),
    "tfms3_tabpfn_fit": (c_int, [TABPFN_P, _DP, c_size_t, c_size_t, _DP]),
    "tfms3_tabpfn_predict": (c_int, [TABPFN_P, _DP, c_size_t, c_size_t, _DP]),
    "tfms3_tabpfn_predict_full": (c_int, [TABPFN_P, _DP, c_size_t, c_size_t, _DP, _DP, _DP]),
    "tfms3_tabpfn_n_features": (c_int, [TABPFN_P, POINTER(c_size_t)]),
}


# ---- finding and loading --------------------------------------------------------------

def _package_candidates() -> List[Path]:
    """The library a wheel bundles next to this file (setup.py puts it there)."""
    return [Path(__file__).resolve().parent / _LIB_NAME]


def _repo_candidates() -> List[Path]:
    """``target/release`` of every repository checkout above this file."""
    out = []
    here = Path(__file__).resolve().parent
    for d in [here, *here.parents]:
        if (d / "Cargo.toml").is_file() and (d / "include" / "tfms3.h").is_file():
            out.append(d / "target" / "release" / _LIB_NAME)
    return out


def _prefix_candidates() -> List[Path]:
    prefixes = []
    if os.environ.get("TFMS3_PREFIX"):
        prefixes.append(os.environ["TFMS3_PREFIX"])
    prefixes += [sys.prefix, "/usr/local", "/usr"]
    seen, out = set(), []
    for p in prefixes:
        for sub in ("lib", "lib64"):
            c = Path(p) / sub / _LIB_NAME
            if c not in seen:
                seen.add(c)
                out.append(c)
    return out


def candidate_paths(path: Union[str, os.PathLike, None] = None) -> List[str]:
    """Every location :func:`load_library` would try, in order."""
    if path is not None:
        return [os.fspath(path)]
    if os.environ.get("TFMS3_LIB"):
        return [os.environ["TFMS3_LIB"]]
    out = [str(p) for p in _package_candidates() + _repo_candidates() + _prefix_candidates()]
    found = ctypes.util.find_library("tfms3")
    if found:
        out.append(found)
    return out


def _declare(lib: ctypes.CDLL) -> None:
    for name, (restype, argtypes) in _PROTOTYPES.items():
        try:
            fn = getattr(lib, name)
        except AttributeError as e:
            raise LibraryError(f"{lib._name} does not export {name}: not a matching libtfms3") from e
        fn.restype = restype
        fn.argtypes = argtypes
    for name, (restype, argtypes) in _OPTIONAL_PROTOTYPES.items():
        fn = getattr(lib, name, None)
        if fn is not None:
            fn.restype = restype
            fn.argtypes = argtypes


def optional(name: str) -> Any:
    """The optional entry point ``name`` of the loaded library (declared in
    ``_OPTIONAL_PROTOTYPES``).

    Raises:
        LibraryError: the loaded libtfms3 is older than that entry point.
    """
    if name not in _OPTIONAL_PROTOTYPES:
        raise KeyError(name)
    fn = getattr(lib(), name, None)
    if fn is None:
        raise LibraryError(
            f"{_lib_path} does not export {name}: this libtfms3 predates it; rebuild the library "
            "(`cargo build --release --lib` or `make lib`) or point TFMS3_LIB at a newer one"
        )
    return fn


def has(name: str) -> bool:
    """Whether the loaded library exports the optional entry point ``name``."""
    return getattr(lib(), name, None) is not None


def _check_layout(lib: ctypes.CDLL) -> None:
    """Compare a few struct fields with the library's by-name getter: catches a header
    that changed without these bindings following."""
    cfg = lib.tfms3_config_default()
    cfg.seed = 123456789
    cfg.tabpfn_n_estimators = 77
    cfg.trust_radius = 0.125
    cfg.tabpfn_device = 3  # TFMS3_DEVICE_CUDA0 + 2
    cfg.diag_episodes = 7
    cfg.search_to_replay = 1
    cfg.stream_window = 12345
    cfg.stream_critic_updates = 1  # the last field, so a size change shows
    buf = ctypes.create_string_buffer(64)
    for key, want in (("seed", "123456789"), ("tabpfn_n_estimators", "77"), ("trust_radius", "0.125"),
                      ("tabpfn_device", "cuda:2"), ("diag_episodes", "7"),
                      ("search_to_replay", "true"), ("stream_window", "12345"),
                      ("stream_critic_updates", "true")):
        if lib.tfms3_config_get(ctypes.byref(cfg), key.encode(), buf, len(buf)) != 0:
            raise LibraryError(f"{lib._name}: tfms3_config_get('{key}') failed")
        if buf.value.decode() != want:
            raise LibraryError(
                f"{lib._name}: struct tfms3_config layout differs from the Python bindings "
                f"('{key}' reads back as {buf.value.decode()!r}, not {want!r})"
            )


_lock = threading.Lock()
_lib: Optional[ctypes.CDLL] = None
_lib_path: Optional[str] = None


def load_library(path: Union[str, os.PathLike, None] = None) -> ctypes.CDLL:
    """Load libtfms3 (once per process) and return the ``ctypes.CDLL``.

    Args:
        path: an explicit file path; else ``TFMS3_LIB``, the repository build output and
            installed locations are tried (see the module docstring).

    Raises:
        LibraryError: nothing was found, the file is not a loadable libtfms3, or its
            version differs from :data:`BINDINGS_VERSION`.
    """
    global _lib, _lib_path
    with _lock:
        if _lib is not None:
            if path is None or os.path.realpath(os.fspath(path)) == os.path.realpath(_lib_path or ""):
                return _lib
            raise LibraryError(f"libtfms3 is already loaded from {_lib_path}; cannot switch to {path}")
        tried = []
        for cand in candidate_paths(path):
            explicit = path is not None or bool(os.environ.get("TFMS3_LIB"))
            is_file = os.path.isfile(cand)
            if not is_file and os.sep in cand:
                tried.append(f"{cand} (no such file)")
                if explicit:
                    break
                continue
            try:
                lib = ctypes.CDLL(cand)
            except OSError as e:
                tried.append(f"{cand} ({e})")
                if explicit:
                    break
                continue
            try:
                lib.tfms3_version.restype = c_char_p
                lib.tfms3_version.argtypes = []
            except AttributeError:
                raise LibraryError(f"{cand} does not export tfms3_version: not libtfms3") from None
            version = lib.tfms3_version().decode()
            if version != BINDINGS_VERSION:
                raise LibraryError(
                    f"{cand} is libtfms3 {version}, but these Python bindings are for {BINDINGS_VERSION}: "
                    "rebuild the library (cargo build --release --lib) or install matching bindings"
                )
            _declare(lib)
            _check_layout(lib)
            _lib, _lib_path = lib, cand
            return lib
        raise LibraryError(
            "libtfms3 not found. Build it with `cargo build --release --lib` (or `make lib`) in the "
            "repository, or point TFMS3_LIB at the file. Tried:\n  " + "\n  ".join(tried)
        )


def lib() -> ctypes.CDLL:
    """The loaded library (loading it with the default search on first use)."""
    return _lib if _lib is not None else load_library()


def library_path() -> Optional[str]:
    """Where the loaded library came from (``None`` before it is loaded)."""
    return _lib_path


def last_error() -> str:
    """``tfms3_last_error_message()`` of this thread."""
    return lib().tfms3_last_error_message().decode("utf-8", "replace")


def check(status: int) -> None:
    """Raise the :class:`~tfms3.errors.Error` subclass for a non-zero status."""
    if status != 0:
        raise error_for_status(status, last_error())


def version() -> str:
    """The loaded library's version string."""
    return lib().tfms3_version().decode()


__all__ = [
    "BINDINGS_VERSION",
    "load_library",
    "lib",
    "library_path",
    "candidate_paths",
    "check",
    "optional",
    "has",
    "last_error",
    "version",
    "Error",
]
