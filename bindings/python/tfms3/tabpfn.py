""":class:`TabPFNRegressor`: the pure-Rust TabPFN v2 regressor of libtfms3, sklearn-style.

A port of ``tabpfn.TabPFNRegressor`` (tabpfn 2.2.1) that needs neither torch nor a
download: with ``model_path=None`` it runs the PFN shipped inside libtfms3
(``models/tfms3-pfn-v2.ckpt``); any TabPFN v2 regressor checkpoint (e.g. the official
``tabpfn-v2-regressor.ckpt``) can be given instead. Its predictions are those of
``tfms3 tabpfn-predict`` with the same settings, bit for bit::

    from tfms3 import TabPFNRegressor
    reg = TabPFNRegressor(n_estimators=8, random_state=0).fit(X_train, y_train)
    mean = reg.predict(X_test)
    q = reg.predict(X_test, output_type="quantiles")   # 9 arrays, levels 0.1 ... 0.9
"""

from __future__ import annotations

import ctypes
import math
import os
import threading
from ctypes import byref, c_double, c_size_t
from typing import Any, Dict, List, Optional, Sequence, Union

import numpy as np

from . import _lib
from .errors import DimensionMismatchError, InvalidArgumentError, InvalidStateError, NonFiniteError

__all__ = ["TabPFNRegressor", "QUANTILES"]

#: The quantile levels the regressor reports (tabpfn's default list).
QUANTILES = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)
_MAX_ESTIMATORS = 256  # TFMS3_TABPFN_MAX_ESTIMATORS
_F32_MAX = float(np.finfo(np.float32).max)
_OUTPUT_TYPES = ("mean", "median", "quantiles", "main")

PathLike = Union[str, "os.PathLike[str]"]


def _dp(a: np.ndarray) -> Any:
    return a.ctypes.data_as(ctypes.POINTER(c_double))


def _int_param(name: str, v: Any, lo: int, hi: int) -> int:
    # bools are ints in Python; True as an ensemble size is a mistake, not a 1
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)):
        raise InvalidArgumentError(f"{name} must be an integer, got {v!r}")
    if not lo <= int(v) <= hi:
        raise InvalidArgumentError(f"{name} must be in {lo}..{hi}, got {v}")
    return int(v)


def _check_params(p: Dict[str, Any]) -> None:
    _int_param("n_estimators", p["n_estimators"], 1, _MAX_ESTIMATORS)
    _int_param("random_state", p["random_state"], 0, 2**64 - 1)
    _int_param("n_threads", p["n_threads"], 1, 256)
    mp = p["model_path"]
    if mp is not None:
        if not isinstance(mp, (str, os.PathLike)):
            raise InvalidArgumentError(f"model_path must be a path or None (the shipped model), got {mp!r}")
        if "\0" in os.fspath(mp):
            raise InvalidArgumentError(f"model_path {os.fspath(mp)!r} contains a NUL character")
    if p["members"] not in ("official", "safepower"):
        raise InvalidArgumentError(f"members must be 'official' or 'safepower', got {p['members']!r}")
    for flag in ("fingerprint", "ignore_pretraining_limits"):
        if not isinstance(p[flag], (bool, np.bool_)):
            raise InvalidArgumentError(f"{flag} must be True or False, got {p[flag]!r}")


def _matrix(X: Any, what: str) -> np.ndarray:
    """``X`` as a C-contiguous float64 matrix; NaN (a missing value) stays."""
    a = np.asarray(X)
    if a.dtype.kind not in "fiub":
        raise InvalidArgumentError(f"{what} must be a real numeric array, got dtype {a.dtype}")
    if a.ndim != 2:
        hint = " (reshape a single feature with X.reshape(-1, 1), a single row with X.reshape(1, -1))" \
            if a.ndim == 1 else ""
        raise DimensionMismatchError(f"{what} must be 2-D (rows x features), got shape {a.shape}{hint}")
    a = np.ascontiguousarray(a, dtype=np.float64)
    bad = ~np.isnan(a) & ~(np.abs(a) <= _F32_MAX)
    if bad.any():
        r, c = (int(i) for i in np.argwhere(bad)[0])
        raise NonFiniteError(
            f"{what}[{r}, {c}] is {a[r, c]}: NaN marks a missing value, any other value must be finite "
            "as a 32-bit float (|x| <= 3.4e38)"
        )
    return a


def _target(y: Any, n: int) -> np.ndarray:
    a = np.asarray(y)
    if a.dtype.kind not in "fiub":
        raise InvalidArgumentError(f"y must be a real numeric array, got dtype {a.dtype}")
    if a.ndim == 2 and a.shape[1] == 1:
        a = a[:, 0]
    if a.ndim != 1:
        raise DimensionMismatchError(f"y must be 1-D (one target per row), got shape {a.shape}")
    if a.shape[0] != n:
        raise DimensionMismatchError(f"X has {n} rows but y has {a.shape[0]} values")
    a = np.ascontiguousarray(a, dtype=np.float64)
    bad = ~(np.abs(a) <= _F32_MAX)
    if bad.any():
        i = int(np.argmax(bad))
        raise NonFiniteError(f"y[{i}] is {a[i]}: targets must be finite as 32-bit floats (|y| <= 3.4e38)")
    return a


class TabPFNRegressor:
    """TabPFN v2 regression in libtfms3 (pure Rust, CPU), with scikit-learn's interface.

    Args:
        n_estimators: ensemble size (1..256; tabpfn's default 8).
        model_path: a TabPFN v2 regressor checkpoint, or ``None`` for the PFN shipped inside
            libtfms3 (``models/tfms3-pfn-v2.ckpt``).
        random_state: seed of the ensemble configuration (a non-negative integer; tabpfn's
            default 0). The same seed gives the same predictions bit for bit.
        members: ``"official"`` (quantile + SVD and safepower members, as tabpfn 2.2.1) or
            ``"safepower"`` (only safepower members; what tfms3's search runs on the shipped
            PFN, with ``n_estimators=1``).
        fingerprint: the salted row-hash feature of tabpfn (on by default).
        n_threads: threads the ensemble members run on (same result for any value).
        ignore_pretraining_limits: as tabpfn's parameter of that name: lift the limits of
            500 features, 10000 training rows and (on the CPU) 1000 training rows, which a fit
            otherwise refuses with :class:`InvalidArgumentError`
            (``$TABPFN_ALLOW_CPU_LARGE_DATASET=1`` lifts the CPU one alone, as in tabpfn).

    Inputs: ``X`` a 2-D numeric array (rows x features; NaN = a missing value), ``y`` 1-D
    finite. Bad input raises the tfms3 error of its kind (:class:`DimensionMismatchError`,
    :class:`NonFiniteError`, :class:`InvalidArgumentError`, all ``ValueError``\\ s).
    Not ported from tabpfn: categorical features (every column is numerical), devices other
    than the CPU, ``output_type="mode"`` / ``"full"``.

    Raises:
        LibraryError: at :meth:`fit` when the loaded libtfms3 predates the TabPFN entry points.
    """

    def __init__(self, n_estimators: int = 8, model_path: Optional[PathLike] = None, random_state: int = 0,
                 members: str = "official", fingerprint: bool = True, n_threads: int = 1,
                 ignore_pretraining_limits: bool = False) -> None:
        self.n_estimators = n_estimators
        self.model_path = model_path
        self.random_state = random_state
        self.members = members
        self.fingerprint = fingerprint
        self.n_threads = n_threads
        self.ignore_pretraining_limits = ignore_pretraining_limits
        _check_params(self.get_params())
        self._handle: Any = None
        self._handle_model: Optional[str] = None
        # ctypes releases the GIL during a call and the library answers a second concurrent
        # call with TFMS3_BUSY; serializing here makes concurrent use simply wait.
        self._lock = threading.Lock()
        self._train: Optional[tuple] = None
        self._refit = False

    # -- scikit-learn's estimator protocol ------------------------------------------------

    def get_params(self, deep: bool = True) -> Dict[str, Any]:
        """The constructor arguments (scikit-learn's ``get_params``)."""
        return {k: getattr(self, k) for k in ("n_estimators", "model_path", "random_state", "members",
                                              "fingerprint", "n_threads", "ignore_pretraining_limits")}

    def set_params(self, **params: Any) -> "TabPFNRegressor":
        """Change constructor arguments; takes effect at the next :meth:`fit`, which a
        change makes necessary (scikit-learn's ``set_params``)."""
        p = self.get_params()
        for k in params:
            if k not in p:
                raise InvalidArgumentError(f"unknown parameter {k!r} (known: {', '.join(p)})")
        p.update(params)
        _check_params(p)
        for k, v in params.items():
            setattr(self, k, v)
        with self._lock:
            self._train = None
            self.__dict__.pop("n_features_in_", None)
        return self

    def __repr__(self) -> str:
        defaults = TabPFNRegressor.__init__.__defaults__ or ()
        names = ("n_estimators", "model_path", "random_state", "members", "fingerprint", "n_threads",
                 "ignore_pretraining_limits")
        args = [f"{k}={getattr(self, k)!r}" for k, d in zip(names, defaults) if getattr(self, k) != d]
        return f"TabPFNRegressor({', '.join(args)})"

    # -- lifetime ---------------------------------------------------------------------------

    def _free_handle(self) -> None:
        h, self._handle = self._handle, None
        if h:
            _lib.optional("tfms3_tabpfn_free")(h)

    def close(self) -> None:
        """Free the library handle now (also done when the object is collected); a later
        :meth:`fit` makes a new one."""
        with self._lock:
            self._free_handle()
            self._train = None
            self.__dict__.pop("n_features_in_", None)

    def __del__(self) -> None:
        try:
            if self.__dict__.get("_handle"):
                self._free_handle()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass

    def __getstate__(self) -> Dict[str, Any]:
        # A handle cannot be pickled; the training data can, and fitting is cheap
        # (preprocessing only), so an unpickled regressor re-fits on first use.
        state = {k: v for k, v in self.__dict__.items() if k not in ("_handle", "_handle_model", "_lock")}
        return state

    def __setstate__(self, state: Dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._handle, self._handle_model = None, None
        self._lock = threading.Lock()
        self._refit = self._train is not None

    # -- fit / predict --------------------------------------------------------------------

    def _configured_handle(self) -> Any:
        """The handle for the current parameters (the model is loaded once per path)."""
        model = None if self.model_path is None else os.fspath(self.model_path)
        if self._handle is None or self._handle_model != model:
            self._free_handle()
            new = _lib.optional("tfms3_tabpfn_new")
            h = _lib.TABPFN_P()
            _lib.check(new(None if model is None else model.encode(), int(self.n_estimators),
                           int(self.random_state), byref(h)))
            self._handle, self._handle_model = h, model
        setter = _lib.optional("tfms3_tabpfn_set")
        for key, value in (("n_estimators", str(int(self.n_estimators))),
                           ("random_state", str(int(self.random_state))),
                           ("members", self.members),
                           ("fingerprint", "true" if self.fingerprint else "false"),
                           ("n_threads", str(int(self.n_threads))),
                           ("ignore_pretraining_limits", "true" if self.ignore_pretraining_limits else "false")):
            _lib.check(setter(self._handle, key.encode(), value.encode()))
        return self._handle

    def _fit_locked(self, x: np.ndarray, y: np.ndarray) -> None:
        try:
            h = self._configured_handle()
            n, d = x.shape
            _lib.check(_lib.optional("tfms3_tabpfn_fit")(h, _dp(x), n, d, _dp(y)))
        except BaseException:
            # Applying the settings discarded the library's fit; a failed fit keeps the
            # previous one (as in C), so it is redone from its data on the next predict.
            self._refit = self._train is not None
            raise
        self._train = (x, y)
        self._refit = False
        self.n_features_in_ = d

    def fit(self, X: Any, y: Any) -> "TabPFNRegressor":
        """Fit on ``X`` (n x d, NaN = missing) and ``y`` (n finite targets). Only the
        preprocessing runs here; the model runs in :meth:`predict`. Returns ``self``."""
        _check_params(self.get_params())
        x = _matrix(X, "X")
        n, d = x.shape
        if n == 0 or d == 0:
            raise DimensionMismatchError(f"X has shape {x.shape}: at least one row and one feature are needed")
        yv = _target(y, n)
        with self._lock:
            self._fit_locked(x.copy(), yv.copy())
        return self

    def _predict_arrays(self, X: Any) -> Dict[str, np.ndarray]:
        with self._lock:
            if self._train is None:
                raise InvalidStateError("this TabPFNRegressor is not fitted yet: call fit(X, y) first")
            if self._refit or self._handle is None:
                self._fit_locked(*self._train)
            d = self.n_features_in_
            x = _matrix(X, "X")
            if x.shape[1] != d:
                raise DimensionMismatchError(f"X has {x.shape[1]} features, but the regressor was fitted on {d}")
            m = x.shape[0]
            mean, median = np.empty(m), np.empty(m)
            q = np.empty((m, len(QUANTILES)))
            if m:
                _lib.check(_lib.optional("tfms3_tabpfn_predict_full")(
                    self._handle, _dp(x), m, d, _dp(mean), _dp(median), _dp(q)))
        return {"mean": mean, "median": median, "quantiles": q}

    def predict(self, X: Any, output_type: str = "mean",
                quantiles: Optional[Sequence[float]] = None) -> Union[np.ndarray, List[np.ndarray], Dict[str, Any]]:
        """Predict the rows of ``X`` (same features as at fit; NaN = missing).

        Args:
            output_type: ``"mean"`` (default) or ``"median"``: an array of one value per
                row; ``"quantiles"``: a list with one array per quantile level;
                ``"main"``: a dict with ``mean``, ``median`` and ``quantiles``.
            quantiles: the levels for ``"quantiles"`` / ``"main"``, each one of
                :data:`QUANTILES` (default: all of them).
        """
        if output_type not in _OUTPUT_TYPES:
            raise InvalidArgumentError(f"output_type must be one of {', '.join(_OUTPUT_TYPES)}, got {output_type!r}")
        cols = list(range(len(QUANTILES)))
        if quantiles is not None:
            cols = []
            for level in quantiles:
                k = next((i for i, v in enumerate(QUANTILES)
                          if isinstance(level, (int, float, np.floating)) and math.isclose(v, level, abs_tol=1e-9)),
                         None)
                if k is None:
                    raise InvalidArgumentError(f"quantile {level!r} is not one of the reported levels {QUANTILES}")
                cols.append(k)
        out = self._predict_arrays(X)
        qs = [out["quantiles"][:, k].copy() for k in cols]
        if output_type == "mean":
            return out["mean"]
        if output_type == "median":
            return out["median"]
        if output_type == "quantiles":
            return qs
        return {"mean": out["mean"], "median": out["median"], "quantiles": qs}

    def score(self, X: Any, y: Any) -> float:
        """R² of :meth:`predict` on ``X`` against ``y`` (scikit-learn's regressor score)."""
        pred = self.predict(X)
        yv = _target(y, pred.shape[0])
        ss_res = float(np.sum((yv - pred) ** 2))
        ss_tot = float(np.sum((yv - yv.mean()) ** 2))
        return 1.0 - ss_res / ss_tot if ss_tot > 0 else (1.0 if ss_res == 0 else 0.0)
