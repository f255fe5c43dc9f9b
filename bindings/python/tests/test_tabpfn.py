"""tfms3.TabPFNRegressor: bit for bit the predictions of ``tfms3 tabpfn-predict``, the official
tabpfn 2.2.1 golden outputs of the tabpfn-v2 crate (the tiny random-weight checkpoint, the
only model with official goldens in the repository), input validation, the scikit-learn
protocol, and an older libtfms3 without the TabPFN entry points."""

from __future__ import annotations

import os
import pickle
import subprocess
import threading
from pathlib import Path

import numpy as np
import pytest

import tfms3
from tfms3 import TabPFNRegressor, _lib

REPO = Path(__file__).resolve().parents[3]
GOLDEN = REPO / "crates/tabpfn/tests/golden/regressor"
TINY = GOLDEN / "tiny_reg.ckpt"
SHIPPED = REPO / "models/tfms3-pfn-v2.ckpt"


def _cli() -> Path:
    p = Path(os.environ.get("TFMS3_CLI", REPO / "target/release/tfms3"))
    if not p.is_file():
        pytest.skip(f"no tfms3 CLI at {p} (cargo build --release --bin tfms3, or set TFMS3_CLI)")
    return p


def _golden(name: str) -> dict:
    """The crate's golden text files: a ``KEY ROWS COLS`` line, then the values on one line."""
    out, lines = {}, (GOLDEN / name).read_text().splitlines()
    for head, vals in zip(lines[::2], lines[1::2]):
        key, r, c = head.split()
        out[key] = np.array([float(v) for v in vals.split()]).reshape(int(r), int(c))
    return out


def _rel_err(a, b) -> float:
    b = np.asarray(b, dtype=float).ravel()
    return float(np.max(np.abs(np.asarray(a).ravel() - b)) / max(np.max(np.abs(b)), 1e-12))


def _spearman(a, b) -> float:
    ra, rb = np.argsort(np.argsort(a)), np.argsort(np.argsort(b))
    return float(np.corrcoef(ra, rb)[0, 1])


def _problem(seed=0, n=40, m=12, d=5):
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(n, d))
    y = 50.0 + 4.0 * x[:, 0] - 3.0 * x[:, 1] * x[:, 2] + 0.1 * rng.normal(size=n)
    xt = rng.normal(size=(m, d))
    x[2, 1] = np.nan  # missing values take the same path in both
    xt[0, 3] = np.nan
    return x, y, xt


def _write_csv(path: Path, x, y=None) -> None:
    names = [f"f{j}" for j in range(x.shape[1])] + (["y"] if y is not None else [])
    rows = [",".join(names)]
    for i, row in enumerate(x):
        # repr() of a float is the shortest text that parses back to the same bits
        cells = [repr(float(v)) for v in row] + ([repr(float(y[i]))] if y is not None else [])
        rows.append(",".join(cells))
    path.write_text("\n".join(rows) + "\n")


def _run_cli(tmp_path: Path, model: Path, x, y, xt, *args: str) -> np.ndarray:
    tr, te, out = tmp_path / "train.csv", tmp_path / "test.csv", tmp_path / "pred.csv"
    _write_csv(tr, x, y)
    _write_csv(te, xt)
    r = subprocess.run([str(_cli()), "tabpfn-predict", "--model", str(model), "--train", str(tr), "--test", str(te),
                        "--out", str(out), *args], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    lines = out.read_text().splitlines()
    assert lines[0] == "mean,median,q10,q20,q30,q40,q50,q60,q70,q80,q90"
    return np.array([[float(c) for c in line.split(",")] for line in lines[1:]])


def _bits(a) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64).view(np.uint64)


# ---- identical to the CLI ----------------------------------------------------------------

@pytest.mark.parametrize("model_path, cli_model, kwargs, args", [
    (None, SHIPPED, dict(), []),
    (None, SHIPPED, dict(n_estimators=1, random_state=3, members="safepower"),
     ["--n-estimators", "1", "--seed", "3", "--members", "safepower"]),
    (TINY, TINY, dict(n_estimators=5, random_state=42), ["--n-estimators", "5", "--seed", "42"]),
    (str(TINY), TINY, dict(n_estimators=4, random_state=7, fingerprint=False, n_threads=2),
     ["--n-estimators", "4", "--seed", "7", "--no-fingerprint", "--threads", "2"]),
], ids=["shipped-defaults", "shipped-search-settings", "tiny", "tiny-nofp-threads"])
def test_bitwise_identical_to_cli(tmp_path, model_path, cli_model, kwargs, args):
    x, y, xt = _problem()
    reg = TabPFNRegressor(model_path=model_path, **kwargs)
    assert reg.fit(x, y) is reg
    out = reg.predict(xt, output_type="main")
    cli = _run_cli(tmp_path, cli_model, x, y, xt, *args)
    assert np.array_equal(_bits(out["mean"]), _bits(cli[:, 0]))
    assert np.array_equal(_bits(out["median"]), _bits(cli[:, 1]))
    assert np.array_equal(_bits(np.stack(out["quantiles"], axis=1)), _bits(cli[:, 2:]))
    assert np.array_equal(_bits(reg.predict(xt)), _bits(cli[:, 0]))
    assert np.isfinite(out["mean"]).all()


# ---- the official golden predictions ---------------------------------------------------------

@pytest.mark.parametrize("file, n_estimators, seed", [("e2e_search.txt", 8, 0), ("e2e_nan.txt", 5, 42)])
def test_official_golden_predictions(file, n_estimators, seed):
    g = _golden(file)
    xtr, ytr, xte = g["x_train"], g["y_train"].ravel(), g["x_test"]
    # fingerprint off: the whole pipeline agrees with tabpfn 2.2.1 to float noise (~1e-5)
    reg = TabPFNRegressor(model_path=TINY, n_estimators=n_estimators, random_state=seed, fingerprint=False)
    out = reg.fit(xtr, ytr).predict(xte, output_type="main")
    assert _rel_err(out["mean"], g["nofp_mean"]) < 1e-3
    assert _rel_err(out["median"], g["nofp_median"]) < 1e-3
    assert _rel_err(np.stack(out["quantiles"], axis=1), g["nofp_quantiles"]) < 1e-3
    # defaults: the crate's criterion against the libm golden (the fingerprint hashes the
    # SVD columns, which are not bit-exact against ARPACK; crates/tabpfn/tests/tabpfn_regressor.rs)
    mean = TabPFNRegressor(model_path=TINY, n_estimators=n_estimators, random_state=seed).fit(xtr, ytr).predict(xte)
    assert _spearman(mean, g["default_libm_mean"].ravel()) >= 0.999


# ---- validation --------------------------------------------------------------------------------

@pytest.mark.parametrize("kwargs, match", [
    (dict(n_estimators=0), "n_estimators"),
    (dict(n_estimators=257), "n_estimators"),
    (dict(n_estimators=True), "n_estimators"),
    (dict(n_estimators=2.0), "n_estimators"),
    (dict(random_state=-1), "random_state"),
    (dict(random_state=None), "random_state"),
    (dict(members="quantile"), "members"),
    (dict(fingerprint="yes"), "fingerprint"),
    (dict(n_threads=0), "n_threads"),
    (dict(model_path=12), "model_path"),
    (dict(model_path="a\0b"), "NUL"),
])
def test_bad_parameters(kwargs, match):
    with pytest.raises(tfms3.InvalidArgumentError, match=match):
        TabPFNRegressor(**kwargs)
    with pytest.raises(tfms3.InvalidArgumentError, match=match):
        TabPFNRegressor().set_params(**kwargs)


def test_bad_inputs():
    x, y, xt = _problem()
    reg = TabPFNRegressor(n_estimators=1)
    with pytest.raises(tfms3.InvalidStateError, match="not fitted"):
        reg.predict(xt)
    with pytest.raises(tfms3.DimensionMismatchError, match="2-D.*reshape"):
        reg.fit(x[:, 0], y)
    with pytest.raises(tfms3.DimensionMismatchError, match="40 rows but y has 39"):
        reg.fit(x, y[:-1])
    with pytest.raises(tfms3.DimensionMismatchError, match="at least one row"):
        reg.fit(x[:0], y[:0])
    with pytest.raises(tfms3.InvalidArgumentError, match="dtype"):
        reg.fit(x.astype(str), y)
    for bad in (np.inf, -np.inf, 1e39):
        xb = x.copy()
        xb[3, 2] = bad
        with pytest.raises(tfms3.NonFiniteError, match=r"X\[3, 2\]"):
            reg.fit(xb, y)
    for bad in (np.nan, np.inf, 1e300):
        yb = y.copy()
        yb[5] = bad
        with pytest.raises(tfms3.NonFiniteError, match=r"y\[5\]"):
            reg.fit(x, yb)
    reg.fit(x, y)
    assert reg.n_features_in_ == x.shape[1]
    with pytest.raises(tfms3.DimensionMismatchError, match="4 features, but the regressor was fitted on 5"):
        reg.predict(xt[:, :4])
    xb = xt.copy()
    xb[0, 0] = np.inf
    with pytest.raises(tfms3.NonFiniteError):
        reg.predict(xb)
    with pytest.raises(tfms3.InvalidArgumentError, match="output_type"):
        reg.predict(xt, output_type="mode")
    with pytest.raises(tfms3.InvalidArgumentError, match="quantile 0.25"):
        reg.predict(xt, output_type="quantiles", quantiles=[0.25])
    assert reg.predict(xt[:0]).shape == (0,)
    # the errors are ValueErrors, as scikit-learn's
    assert issubclass(tfms3.NonFiniteError, ValueError) and issubclass(tfms3.DimensionMismatchError, ValueError)


def test_bad_model_files(tmp_path):
    x, y, _ = _problem()
    with pytest.raises(tfms3.NotFoundError):
        TabPFNRegressor(model_path=tmp_path / "nope.ckpt").fit(x, y)
    junk = tmp_path / "junk.ckpt"
    junk.write_bytes(b"PK\x03\x04 not a checkpoint")
    with pytest.raises(tfms3.CorruptFileError):
        TabPFNRegressor(model_path=junk).fit(x, y)
    truncated = tmp_path / "trunc.ckpt"
    truncated.write_bytes(SHIPPED.read_bytes()[:20000])
    with pytest.raises(tfms3.CorruptFileError):
        TabPFNRegressor(model_path=truncated).fit(x, y)
    with pytest.raises(tfms3.InvalidArgumentError, match="directory"):
        TabPFNRegressor(model_path=tmp_path).fit(x, y)


def test_failed_fit_keeps_the_previous_fit():
    x, y, xt = _problem()
    reg = TabPFNRegressor(n_estimators=2).fit(x, y)
    want = reg.predict(xt)
    yb = y.copy()
    yb[0] = np.nan
    with pytest.raises(tfms3.NonFiniteError):
        reg.fit(x, yb)
    reg.n_estimators = 300  # rejected at fit, after the previous fit
    with pytest.raises(tfms3.InvalidArgumentError):
        reg.fit(x, y)
    reg.n_estimators = 2
    assert np.array_equal(_bits(reg.predict(xt)), _bits(want))


# ---- scikit-learn protocol -----------------------------------------------------------------

def test_sklearn_protocol_and_determinism():
    x, y, xt = _problem()
    reg = TabPFNRegressor(n_estimators=2, random_state=5)
    p = reg.get_params()
    assert p == dict(n_estimators=2, model_path=None, random_state=5, members="official", fingerprint=True,
                     n_threads=1, ignore_pretraining_limits=False)
    a = reg.fit(x, y).predict(xt)
    # a clone (what sklearn.base.clone does) predicts the same bits; so does a refit
    b = TabPFNRegressor(**reg.get_params()).fit(x, y).predict(xt)
    assert np.array_equal(_bits(a), _bits(b))
    assert np.array_equal(_bits(reg.fit(x, y).predict(xt)), _bits(a))
    # a fit copies its inputs
    x2 = x.copy()
    reg.fit(x2, y)
    x2[:] = 0.0
    assert np.array_equal(_bits(reg.predict(xt)), _bits(a))
    # set_params changes the ensemble and needs a new fit
    assert reg.set_params(random_state=6) is reg
    with pytest.raises(tfms3.InvalidStateError):
        reg.predict(xt)
    c = reg.fit(x, y).predict(xt)
    assert not np.array_equal(_bits(a), _bits(c))
    with pytest.raises(tfms3.InvalidArgumentError, match="unknown parameter"):
        reg.set_params(device="cuda")
    assert repr(TabPFNRegressor(n_estimators=2)) == "TabPFNRegressor(n_estimators=2)"
    assert -1.0 < reg.score(x, y) <= 1.0
    # quantiles: levels in order, and a chosen subset
    qs = reg.predict(xt, output_type="quantiles")
    assert len(qs) == 9 and all(np.all(lo <= hi) for lo, hi in zip(qs, qs[1:]))
    q5 = reg.predict(xt, output_type="quantiles", quantiles=[0.5])[0]
    assert np.array_equal(_bits(q5), _bits(reg.predict(xt, output_type="median")))
    # lists and integers are accepted as X / y
    reg.fit(x.tolist(), y.tolist())
    reg.fit(np.arange(20).reshape(10, 2), np.arange(10))


def test_pickle_round_trip():
    x, y, xt = _problem()
    reg = TabPFNRegressor(n_estimators=2).fit(x, y)
    want = reg.predict(xt)
    back = pickle.loads(pickle.dumps(reg))
    assert back.n_features_in_ == x.shape[1]
    assert np.array_equal(_bits(back.predict(xt)), _bits(want))
    unfitted = pickle.loads(pickle.dumps(TabPFNRegressor(n_estimators=3)))
    assert unfitted.get_params()["n_estimators"] == 3
    with pytest.raises(tfms3.InvalidStateError):
        unfitted.predict(xt)


def test_threads_share_one_regressor():
    x, y, xt = _problem()
    reg = TabPFNRegressor(n_estimators=1).fit(x, y)
    want = reg.predict(xt)
    got, errors = [], []

    def work():
        try:
            for _ in range(5):
                got.append(reg.predict(xt))
        except Exception as e:  # noqa: BLE001 - reported below
            errors.append(e)

    ts = [threading.Thread(target=work) for _ in range(3)]
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    assert not errors, errors
    assert len(got) == 15 and all(np.array_equal(_bits(g), _bits(want)) for g in got)


# ---- an older libtfms3 ------------------------------------------------------------------------

class _OldLibrary:
    """The loaded library minus the TabPFN entry points: what an older libtfms3 looks like."""

    def __init__(self, real):
        self._real = real
        self._name = real._name

    def __getattr__(self, name):
        if name.startswith("tfms3_tabpfn"):
            raise AttributeError(name)
        return getattr(self._real, name)


def test_older_library_without_tabpfn_still_loads(monkeypatch):
    old = _OldLibrary(_lib.lib())
    _lib._declare(old)  # what load_library runs: must not require the optional symbols
    _lib._check_layout(old)
    monkeypatch.setattr(_lib, "_lib", old)
    assert not _lib.has("tfms3_tabpfn_new")
    reg = TabPFNRegressor()  # constructing needs no library
    x, y, _ = _problem()
    with pytest.raises(tfms3.LibraryError, match="does not export tfms3_tabpfn_new.*predates"):
        reg.fit(x, y)
    # the rest of the package works on it
    with tfms3.Agent(1, 1, -1.0, 1.0, variant="td3", hidden_sizes=(8,)) as a:
        assert a.act([0.1]).shape == (1,)


def test_pretraining_limits_as_tabpfn(monkeypatch):
    # tabpfn 2.2.1 refuses more than 1000 training rows on the CPU unless told otherwise.
    monkeypatch.delenv("TABPFN_ALLOW_CPU_LARGE_DATASET", raising=False)
    rng = np.random.default_rng(0)
    X, y = rng.normal(size=(1001, 2)), rng.normal(size=1001)
    with pytest.raises(tfms3.InvalidArgumentError, match="ignore_pretraining_limits"):
        tfms3.TabPFNRegressor(n_estimators=1, members="safepower").fit(X, y)
    reg = tfms3.TabPFNRegressor(n_estimators=1, members="safepower", ignore_pretraining_limits=True).fit(X, y)
    assert reg.predict(X[:3]).shape == (3,)
    with pytest.raises(tfms3.InvalidArgumentError):
        tfms3.TabPFNRegressor(ignore_pretraining_limits="yes")
