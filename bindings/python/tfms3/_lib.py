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
import json
import os
import sys
import threading
from ctypes import (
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

from . import _structs
from .errors import Error, LibraryError, error_for_status

#: The library version these bindings were written for.
BINDINGS_VERSION = "0.1.0"

if sys.platform == "darwin":
    _LIB_NAME = "libtfms3.dylib"
elif sys.platform == "win32":
    _LIB_NAME = "tfms3.dll"
else:
    _LIB_NAME = "libtfms3.so"


# ---- C types: generated from include/tfms3.h (gen_structs.py writes _structs.py) ------

CStats = _structs.tfms3_stats
CEnv = _structs.tfms3_env
CEpisodeInfo = _structs.tfms3_episode_info
CStepInfo = _structs.tfms3_step_info
CSearchResult = _structs.tfms3_search_result
RESET_FN = _structs.tfms3_reset_fn
STEP_FN = _structs.tfms3_step_fn
EPISODE_FN = _structs.tfms3_episode_fn
AgentHandle = _structs.tfms3_agent
TabPFNHandle = _structs.tfms3_tabpfn

AGENT_P = POINTER(AgentHandle)
TABPFN_P = POINTER(TabPFNHandle)
_DP = POINTER(c_double)
_FP = POINTER(c_float)

# A `tfms3_config *` is declared c_void_p: the same declarations then take the handle of this
# library and the address of the by-value struct of a library from before it (_LegacyConfig).
_CFG = c_void_p

# name: (restype, argtypes); restype c_int = a tfms3_status.
_PROTOTYPES = {
    "tfms3_version": (c_char_p, []),
    "tfms3_last_error_message": (c_char_p, []),
    "tfms3_status_name": (c_char_p, [c_int]),
    "tfms3_config_set": (c_int, [_CFG, c_char_p, c_char_p]),
    "tfms3_config_get": (c_int, [_CFG, c_char_p, POINTER(c_char), c_size_t]),
    "tfms3_config_to_json": (c_int, [_CFG, POINTER(c_char), c_size_t, POINTER(c_size_t)]),
    "tfms3_config_validate": (c_int, [_CFG]),
    "tfms3_memory_bytes": (c_int, [_CFG, c_uint32, c_uint32, POINTER(c_uint64)]),
    "tfms3_agent_new": (c_int, [_CFG, c_uint32, c_uint32, _DP, _DP, POINTER(AGENT_P)]),
    "tfms3_agent_free": (None, [AGENT_P]),
    # tfms3_config ** (a new handle), or tfms3_config * (the struct to fill) before the handle.
    "tfms3_agent_config": (c_int, [AGENT_P, c_void_p]),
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
    "tfms3_search_round_parallel": (c_int, [AGENT_P, POINTER(CEnv), c_size_t, POINTER(CSearchResult)]),
    "tfms3_train_parallel": (c_int, [AGENT_P, POINTER(CEnv), POINTER(CEnv), c_size_t, c_uint64, EPISODE_FN, c_void_p]),
}


class _LegacyConfig(Structure):
    """The ``struct tfms3_config`` that a library from before the config handle returns by
    value (``tfms3_config_default``). Nothing here reads it: it only goes back by address to
    the by-name functions, so no field is mirrored. Those structs were at most 1288 bytes;
    8 KiB holds any of them (a larger buffer than the callee's struct is harmless)."""

    _fields_ = [("_opaque", c_uint64 * 1024)]


# Entry points newer than the library a running experiment driver may still load (the grids
# freeze a copy of the library they started with, the bindings come from the checkout): they
# are bound when present, and only their users fail (with a clear error) when they are not.
_OPTIONAL_PROTOTYPES = {
    "tfms3_config_new": (c_int, [POINTER(c_void_p)]),
    "tfms3_config_clone": (c_int, [_CFG, POINTER(c_void_p)]),
    "tfms3_config_free": (None, [_CFG]),
    "tfms3_struct_layouts": (c_int, [POINTER(c_char), c_size_t, POINTER(c_size_t)]),
    # Only in a library from before the config handle.
    "tfms3_config_default": (_LegacyConfig, []),
    "tfms3_tabpfn_new": (c_int, [c_char_p, c_size_t, c_uint64, POINTER(TABPFN_P)]),
    "tfms3_tabpfn_free": (None, [TABPFN_P]),
    "tfms3_tabpfn_set": (c_int, [TABPFN_P, c_char_p, c_char_p]),
    "tfms3_tabpfn_fit": (c_int, [TABPFN_P, _DP, c_size_t, c_size_t, _DP]),
    "tfms3_tabpfn_predict": (c_int, [TABPFN_P, _DP, c_size_t, c_size_t, _DP]),
    "tfms3_tabpfn_predict_full": (c_int, [TABPFN_P, _DP, c_size_t, c_size_t, _DP, _DP, _DP]),
    "tfms3_tabpfn_n_features": (c_int, [TABPFN_P, POINTER(c_size_t)]),
}


class Config:
    """A ``tfms3_config`` of the loaded library, changed and read by key name only; freed
    with this object. Pass it where the C API takes a ``tfms3_config *`` (ctypes uses
    ``_as_parameter_``).

    Args:
        agent: a ``tfms3_agent *``: the agent's configuration as used
            (``tfms3_agent_config``); ``None``: the defaults (``tfms3_config_new``).
    """

    def __init__(self, agent: Any = None) -> None:
        L = lib()
        self._L = L
        self._h: Optional[c_void_p] = None
        if getattr(L, "tfms3_config_new", None) is not None:
            h = c_void_p()
            if agent is None:
                check(L.tfms3_config_new(ctypes.byref(h)))
            else:
                check(L.tfms3_agent_config(agent, ctypes.byref(h)))
            self._h = h
            self._as_parameter_: Any = h
        else:
            blob = L.tfms3_config_default() if agent is None else _LegacyConfig()
            if agent is not None:
                check(L.tfms3_agent_config(agent, ctypes.byref(blob)))
            self._blob = blob
            self._as_parameter_ = ctypes.addressof(blob)

    def set(self, key: str, text: str) -> None:
        """``tfms3_config_set``: raises the library's error (naming the key) on a bad one."""
        check(self._L.tfms3_config_set(self, key.encode(), text.encode()))

    def get(self, key: str) -> str:
        """``tfms3_config_get``: the key's value as text."""
        buf = ctypes.create_string_buffer(4096)
        check(self._L.tfms3_config_get(self, key.encode(), buf, len(buf)))
        return buf.value.decode()

    def to_json(self) -> str:
        """``tfms3_config_to_json``."""
        needed = c_size_t(0)
        check(self._L.tfms3_config_to_json(self, None, 0, ctypes.byref(needed)))
        buf = ctypes.create_string_buffer(needed.value)
        check(self._L.tfms3_config_to_json(self, buf, len(buf), ctypes.byref(needed)))
        return buf.value.decode()

    def validate(self) -> None:
        """``tfms3_config_validate``: the rules across keys."""
        check(self._L.tfms3_config_validate(self))

    def __del__(self) -> None:
        # getattr: when the library cannot be loaded, __init__ raises before _h exists, and a
        # second traceback ("Exception ignored in __del__") would bury the real message.
        h = getattr(self, "_h", None)
        self._h = None
        if h is not None and h.value is not None:
            self._L.tfms3_config_free(h)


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


def layout_differences(reported: dict) -> List[str]:
    """How the structs of _structs.py (generated from include/tfms3.h) differ from the layouts
    a library reports (``tfms3_struct_layouts``): size, alignment and each field's offset.
    Structs only the library has are not differences (a minor release may add some)."""
    out = []
    for name in _structs.STRUCTS:
        cls = getattr(_structs, name)
        r = reported.get(name)
        if r is None:
            out.append(f"the library has no struct {name}")
            continue
        if r.get("size") != ctypes.sizeof(cls) or r.get("align") != ctypes.alignment(cls):
            out.append(f"{name} is {r.get('size')} bytes aligned to {r.get('align')} in the library, "
                       f"{ctypes.sizeof(cls)} aligned to {ctypes.alignment(cls)} here")
        ours = {f[0]: getattr(cls, f[0]).offset for f in cls._fields_}
        if r.get("offsets") != ours:
            out.append(f"{name}'s fields and offsets are {r.get('offsets')} in the library, {ours} here")
    return out


def _check_layout(lib: ctypes.CDLL) -> None:
    """The second line of defence behind the generated structs: `make check-header` keeps
    _structs.py equal to include/tfms3.h, this compares it with the loaded library, which
    may have been built from another header of the same version (a grid's frozen copy, a
    stale build). A library older than ``tfms3_struct_layouts`` is not checked."""
    fn = getattr(lib, "tfms3_struct_layouts", None)
    if fn is None:
        return
    need = c_size_t(0)
    buf = None
    if fn(None, 0, ctypes.byref(need)) == 0:
        buf = ctypes.create_string_buffer(need.value)
        if fn(buf, len(buf), None) != 0:
            buf = None
    if buf is None:
        raise LibraryError(f"{lib._name}: tfms3_struct_layouts failed")
    diff = layout_differences(json.loads(buf.value.decode()))
    if diff:
        raise LibraryError(
            f"{lib._name}: its structs differ from these bindings' (generated from include/tfms3.h): "
            + "; ".join(diff) + ". Rebuild the library or use the bindings of its checkout"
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
