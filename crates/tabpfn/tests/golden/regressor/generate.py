#!/usr/bin/env python3
"""Golden data for the Rust TabPFN v2 regressor pipeline (crates/tabpfn/src/{numpy_rng,preprocess,regressor}).

Run by hand (not by CI):

    python3 crates/tabpfn/tests/golden/regressor/generate.py [--venv build/venv-tabpfn-reg] [--out DIR (default: this script's directory)]

If the venv does not exist it is created and `pip install tabpfn==2.2.1` is run in it
(this pulls the PyPI torch build, a few GB; it runs on CPU). The script then re-executes
itself with the venv's python. Everything below uses the official package on CPU, 1 thread.

Outputs (all small text files, format below):
  borders.txt            the checkpoint's z-space borders (so that the post-processing test
                         does not need the checkpoint loader).
  tiny_reg.ckpt          random-weight tiny TabPFN v2 checkpoint written like
                         tabpfn.model_loading.save_tabpfn_model (emsize 32, 2 layers,
                         100 buckets), every weight re-randomized, random borders.
  numpy_rng.txt          numpy Generator(PCG64) integers / choice / permutation streams.
  members_<case>.txt     per-member preprocessed train/test matrices, transformed targets,
                         seeds and kinds from TabPFNRegressor(n_estimators=4).fit
                         (executor_.X_trains / y_trains / preprocessors[i].transform).
  fingerprint.txt        AddFingerprintFeaturesStep on a fixed matrix (train + test columns).
  members_wide500.txt    one member with 500 features (no original columns appended).
  members_post.txt       member matrices of the post.txt fit (8 members).
  post.txt               official raw per-member logits (iter_outputs, before temperature)
                         and final outputs for 16 test rows: tests the post-processing.
  e2e_<case>.txt         inputs and final outputs (mean, median, q10..q90) of
                         TabPFNRegressor(model_path=tiny_reg.ckpt) with defaults and with
                         FINGERPRINT_FEATURE=False; plus default_ulp{0..3}_mean, the official
                         output with every input moved by one ulp (np.nextafter), which
                         measures how far a non-bit-exact pipeline can be expected to be;
                         native_x86_v4 (1 if this numpy dispatched its AVX-512 kernels).

Two numpy configurations. numpy (2.x) evaluates float64 log1p / expm1 / exp / log / power
with AVX-512 (SVML) kernels when the CPU has AVX-512 ("X86_V4" dispatch target), and with
the C library's libm otherwise; the two differ in the last bit for a few percent of inputs,
which moves the Yeo-Johnson lambdas (~1e-7) and so the fingerprint hashes: the official
output itself depends on the CPU. Everything above is recorded with numpy's native dispatch.
The script then re-runs itself in a child process with NPY_DISABLE_CPU_FEATURES set to the
dispatched ones of "X86_V4 AVX512_ICL AVX512_SPR" (numpy then calls libm, checked bit for
bit against Python's math module, i.e. the same libm that Rust's f64 functions call) and
appends to the files:
  e2e_<case>.txt         default_libm_mean / default_libm_median / default_libm_quantiles
                         and nofp_libm_mean: the official outputs under libm.
  members_<case>.txt     libm_m<i>_xtrain_colhash, libm_m<i>_xtest_colhash (one value per
                         member matrix column) and libm_m<i>_ytrain_hash: sha256 of the
                         column's float64 bytes (NaN canonical) -> int % 10**12 / 10**12,
                         the fingerprint's hash, so bit-exactness is checked without a
                         second copy of the matrices.
  members_search.txt, members_wide500.txt: also exact_m<i>_svd_train / exact_m<i>_svd_test
                         for the quantile+SVD members: the features of the exact SVD of
                         the official TruncatedSVD input (50-digit mpmath, eigenvectors of
                         the smaller Gram matrix, sklearn's sign rule), rounded once.
The child reads x_train / y_train / x_test back from the files (the cases are generated
with np.exp / np.sin / **, whose bits depend on the dispatch too). mpmath comes with torch
(via sympy). On a CPU without AVX-512 both configurations coincide. OPENBLAS_NUM_THREADS and
OMP_NUM_THREADS default to 1. OpenBLAS' kernel choice matters as well (ARPACK's noise): with
OPENBLAS_CORETYPE=Haswell instead of this machine's SkylakeX, default_libm_mean of e2e_search
moves by up to 4.9e-3 (relative to its largest value).

Format: a sequence of records, each "name rows cols" on one line and the rows*cols values
(row-major, repr() of float64, 'nan'/'inf'/'-inf') on the next line.
"""
import argparse
import dataclasses
import hashlib
import math
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[5]  # the repository root (for build/)


def ensure_venv(venv: Path) -> None:
    py = venv / "bin" / "python"
    if Path(sys.prefix).resolve() == venv.resolve():
        return
    if not py.exists():
        subprocess.check_call([sys.executable, "-m", "venv", str(venv)])
    try:
        subprocess.check_call([str(py), "-c", "import tabpfn, torch"], stderr=subprocess.DEVNULL)
    except subprocess.CalledProcessError:
        subprocess.check_call([str(py), "-m", "pip", "install", "tabpfn==2.2.1"])
    os.execv(str(py), [str(py), *sys.argv])


def fmt_vals(a):
    import numpy as np

    out = []
    for v in np.asarray(a, dtype=np.float64).ravel():
        if np.isnan(v):
            out.append("nan")
        elif np.isinf(v):
            out.append("inf" if v > 0 else "-inf")
        else:
            out.append(repr(float(v)))
    return " ".join(out)


class Writer:
    def __init__(self, path, mode="w"):
        self.f = open(path, mode)

    def rec(self, name, a):
        import numpy as np

        a = np.asarray(a, dtype=np.float64)
        if a.ndim == 0:
            a = a.reshape(1, 1)
        elif a.ndim == 1:
            a = a.reshape(1, -1)
        self.f.write(f"{name} {a.shape[0]} {a.shape[1]}\n{fmt_vals(a)}\n")

    def close(self):
        self.f.close()


def make_checkpoint(path, seed=1234):
    import torch
    from tabpfn.architectures.base import get_architecture
    from tabpfn.architectures.base.config import ModelConfig
    from tabpfn.model_loading import get_loss_criterion, get_n_out

    cfg = ModelConfig(max_num_classes=0, num_buckets=100, emsize=32, nhead=4, nlayers=2, nhid_factor=2, features_per_group=2)
    crit = get_loss_criterion(cfg)
    model = get_architecture(cfg, n_out=get_n_out(cfg, crit), cache_trainset_representation=False)
    g = torch.Generator().manual_seed(seed)
    sd = model.state_dict()
    with torch.no_grad():
        for k, v in sd.items():
            fan_in = v.shape[-1] if v.dim() >= 2 else max(1, v.shape[0])
            v.copy_(torch.randn(v.shape, generator=g) * (1.5 / math.sqrt(fan_in)))
        nb = cfg.num_buckets
        # z-space borders: dense in the middle, very wide outer buckets (so that inverse
        # target transforms produce broken borders and exercise the repair path).
        inner = torch.sort(torch.randn(nb - 1, generator=g) * 1.5).values
        borders = torch.cat([torch.tensor([-40.0]), inner, torch.tensor([40.0])])
        sd["criterion.borders"] = borders.float()
        sd["criterion.losses_per_bucket"] = torch.rand(nb, generator=g)
    torch.save({"state_dict": sd, "config": dataclasses.asdict(cfg)}, path)


def member_cases(np):
    rng = np.random.default_rng(20261212)
    cases = []
    # the search's shape: 15 features, 32 context rows
    x = rng.normal(size=(32 + 32, 15)) * rng.uniform(0.3, 3, 15) + rng.normal(size=15)
    y = np.sin(x[:32, 0]) + 0.3 * x[:32, 1] ** 2 + 0.05 * rng.normal(size=32)
    cases.append(("search", x[:32], y, x[32:], 0))
    # NaNs, constant columns (everywhere / on train rows only)
    x = rng.normal(size=(40 + 24, 6)) * 2
    x[rng.random(x.shape) < 0.1] = np.nan
    x[:, 2] = 1.5
    x[:40, 4] = -2.0
    x[40:, 5] = np.nan
    y = np.nansum(x[:40], axis=1) + rng.normal(size=40)
    cases.append(("nan_const", x[:40], y, x[40:], 7))
    # more rows (n_quantiles, svd components grow), skewed / negative / zero-heavy columns
    x = np.column_stack([
        rng.exponential(size=120 + 20) * 3,
        -rng.exponential(size=140),
        np.where(rng.random(140) < 0.5, 0.0, rng.normal(size=140)),
        rng.normal(size=140) * 100 + 5,
        rng.uniform(-1, 1, size=140) ** 3,
    ])
    y = np.log1p(x[:120, 0]) + x[:120, 1] + rng.normal(size=120) * 0.1
    cases.append(("skewed120", x[:120], y, x[120:], 3))
    # single feature: no SVD
    x = rng.normal(size=(20 + 10, 1))
    y = x[:20, 0] ** 3 + rng.normal(size=20) * 0.1
    cases.append(("one_feature", x[:20], y, x[20:], 1))
    # heavy-tailed target
    x = rng.normal(size=(25 + 10, 4))
    y = np.exp(2 * x[:25, 0]) * 50 + rng.normal(size=25)
    cases.append(("skewed_y", x[:25], y, x[25:], 11))
    # an all-NaN train column (with values in the test rows), very few rows
    x = rng.normal(size=(6 + 5, 3))
    x[:6, 1] = np.nan
    y = rng.normal(size=6)
    cases.append(("all_nan_col", x[:6], y, x[6:], 5))
    # two train rows
    x = rng.normal(size=(2 + 3, 3))
    cases.append(("two_rows", x[:2], np.array([0.5, -1.0]), x[2:], 9))
    return cases


def member_files(np):
    """(file, x_train, y_train, x_test, random_state, n_estimators) of every members_*.txt."""
    files = [(f"members_{name}.txt", xtr, y, xte, rs, 4) for name, xtr, y, xte, rs in member_cases(np)]
    # 500 features: the original columns are no longer appended (append_to_original
    # "auto" -> n_features < 500); one member only, to keep the file small
    rng = np.random.default_rng(500)
    x = rng.normal(size=(6 + 2, 500))
    y = rng.normal(size=6)
    files.append(("members_wide500.txt", x[:6], y, x[6:], 2, 1))
    # the post.txt fit's member matrices (fingerprint on, 8 members)
    xtr, y, xte = post_case(np)
    files.append(("members_post.txt", xtr, y, xte, 0, 8))
    return files


def post_case(np):
    rng = np.random.default_rng(31)
    x = rng.normal(size=(32 + 16, 15))
    y = np.exp(x[:32, 0]) * 3 + x[:32, 1] + rng.normal(size=32) * 0.1
    return x[:32], y, x[32:]


def e2e_cases(np):
    """(name, x_train, y_train, x_test, n_estimators, random_state) of the e2e_*.txt files."""
    rng = np.random.default_rng(777)
    f = 15
    x = rng.normal(size=(32 + 256, f)) * rng.uniform(0.3, 3, f)
    y = np.sin(x[:32, 0]) + 0.3 * x[:32, 1] ** 2 + x[:32, 2] * x[:32, 3] + 0.05 * rng.normal(size=32)
    cases = [("search", x[:32], y, x[32:], 8, 0)]
    rng = np.random.default_rng(99)
    x = rng.normal(size=(40 + 64, 6)) * 2
    x[rng.random(x.shape) < 0.08] = np.nan
    x[:, 3] = 4.0
    y = np.exp(np.nan_to_num(x[:40, 0])) + rng.normal(size=40)
    cases.append(("nan", x[:40], y, x[40:], 5, 42))
    return cases


# member files that also get the exact SVD features (50-digit mpmath): a tall (32 x 30)
# and a wide (6 x 1000) SVD input
EXACT_SVD_FILES = ("members_search.txt", "members_wide500.txt")

# numpy's dispatch targets whose float64 log1p/expm1/exp/log/power are SIMD (AVX-512,
# SVML) kernels; with them disabled numpy calls libm for these functions.
LIBM_DISABLE = ("X86_V4", "AVX512_ICL", "AVX512_SPR")


def libm_features(np):
    """The LIBM_DISABLE targets this CPU would dispatch (only those may be disabled)."""
    from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__

    return [f for f in LIBM_DISABLE if f in __cpu_dispatch__ and __cpu_features__.get(f)]


def native_avx512(np):
    from numpy._core._multiarray_umath import __cpu_features__

    return bool(__cpu_features__.get("X86_V4"))


def check_numpy_uses_libm(np):
    """Assert that numpy's float64 transcendental ufuncs give libm's (= math's) bits."""
    from numpy._core._multiarray_umath import __cpu_features__

    assert not __cpu_features__.get("X86_V4"), "numpy still dispatches X86_V4 (AVX-512)"
    rng = np.random.default_rng(0)
    a = np.abs(rng.normal(size=20000)) * 3
    b = rng.normal(size=20000) * 2
    for fn, ref, x in ((np.log1p, math.log1p, a), (np.expm1, math.expm1, b), (np.exp, math.exp, b), (np.log, math.log, a + 1e-3)):
        got = fn(x)
        assert all(g == ref(v) for g, v in zip(got, x)), fn.__name__
    got = np.power(a + 0.1, b)
    assert all(g == math.pow(u, v) for g, u, v in zip(got, a + 0.1, b)), "power"


def col_hash(np, col):
    """sha256 of a column's float64 bytes (NaNs canonical) -> [0, 1), as the fingerprint."""
    c = np.ascontiguousarray(np.where(np.isnan(col), np.nan, col), dtype=np.float64)
    return int(hashlib.sha256(c.tobytes()).hexdigest(), 16) % 10**12 / 10**12


def read_inputs(np, path):
    """x_train, y_train, x_test as written to `path` (so that the child process works on the
    parent's exact inputs: the cases are generated with np.exp / np.sin / **, whose bits
    depend on the dispatch too)."""
    lines = Path(path).read_text().splitlines()
    recs = {}
    for h, v in zip(lines[::2], lines[1::2]):
        k, r, c = h.split()
        recs[k] = np.array([float(t) for t in v.split()], dtype=np.float64).reshape(int(r), int(c))
    return recs["x_train"], recs["y_train"].ravel(), recs["x_test"]


def exact_svd_features(np, x_fit, x_test, k):
    """The TruncatedSVD features of the exact SVD of `x_fit` (50-digit mpmath, eigenvectors
    of the smaller Gram matrix, sklearn's sign rule: largest |component entry| positive),
    rounded once to float64: train `x_fit V` and test `x_test V`."""
    import mpmath

    mpmath.mp.dps = 50
    n, m = x_fit.shape
    X = mpmath.matrix(x_fit.tolist())
    tall = n >= m
    G = X.T * X if tall else X * X.T
    lam, Q = mpmath.eigsy(G)
    order = sorted(range(G.rows), key=lambda i: -lam[i])[:k]
    comps = []
    for c in order:
        if tall:
            v = [Q[j, c] for j in range(m)]
        else:
            sig = mpmath.sqrt(lam[c])
            v = [sum(X[r, j] * Q[r, c] for r in range(n)) / sig for j in range(m)]
        jmax = max(range(m), key=lambda j: abs(v[j]))
        if v[jmax] < 0:
            v = [-t for t in v]
        comps.append(v)

    def feats(a):
        return np.array([[float(mpmath.fsum(mpmath.mpf(float(a[i, j])) * comps[c][j] for j in range(m))) for c in range(k)] for i in range(a.shape[0])])

    return feats(x_fit), feats(x_test)


def libm_append(out, np, reg):
    """Child process (numpy with AVX-512 dispatch disabled): append the libm records."""
    check_numpy_uses_libm(np)
    for name, _xtr, _y, _xte, nest, rs in e2e_cases(np):
        xtr, y, xte = read_inputs(np, out / f"e2e_{name}.txt")
        w = Writer(out / f"e2e_{name}.txt", mode="a")
        for tag, icfg in (("default", None), ("nofp", {"FINGERPRINT_FEATURE": False})):
            r = reg(n_estimators=nest, random_state=rs, inference_config=icfg)
            r.fit(xtr, y)
            o = r.predict(xte, output_type="main")
            w.rec(f"{tag}_libm_mean", o["mean"])
            if icfg is None:
                w.rec(f"{tag}_libm_median", o["median"])
                w.rec(f"{tag}_libm_quantiles", np.stack(o["quantiles"], axis=1))
        w.close()
    import sklearn.decomposition

    # observe the inputs of the official TruncatedSVD steps (fit and transform)
    svd_seen = []
    fit_transform, transform = sklearn.decomposition.TruncatedSVD.fit_transform, sklearn.decomposition.TruncatedSVD.transform

    def spy_fit_transform(self, X, y=None):
        svd_seen.append((self, np.array(X, dtype=np.float64), []))
        return fit_transform(self, X, y)

    def spy_transform(self, X):
        for obj, _, tests in svd_seen:
            if obj is self:
                tests.append(np.array(X, dtype=np.float64))
        return transform(self, X)

    sklearn.decomposition.TruncatedSVD.fit_transform = spy_fit_transform
    sklearn.decomposition.TruncatedSVD.transform = spy_transform
    for fname, _xtr, _y, _xte, rs, nest in member_files(np):
        xtr, y, xte = read_inputs(np, out / fname)
        svd_seen.clear()
        r = reg(n_estimators=nest, random_state=rs)
        r.fit(xtr, y)
        ex = r.executor_
        w = Writer(out / fname, mode="a")
        for i, (pre, mtr, mytr) in enumerate(zip(ex.preprocessors, ex.X_trains, ex.y_trains)):
            mtr = np.asarray(mtr, dtype=np.float64)
            mte = np.asarray(pre.transform(xte).X, dtype=np.float64)
            w.rec(f"libm_m{i}_xtrain_colhash", [col_hash(np, mtr[:, j]) for j in range(mtr.shape[1])])
            w.rec(f"libm_m{i}_xtest_colhash", [col_hash(np, mte[:, j]) for j in range(mte.shape[1])])
            w.rec(f"libm_m{i}_ytrain_hash", [col_hash(np, np.asarray(mytr, dtype=np.float64))])
        if fname in EXACT_SVD_FILES:
            # the quantile members create their TruncatedSVD in member order
            svd_members = [i for i, c in enumerate(ex.ensemble_configs) if c.preprocess_config.name == "quantile_uni"]
            assert len(svd_members) == len(svd_seen), (fname, len(svd_seen))
            for i, (obj, x_fit, tests) in zip(svd_members, svd_seen):
                tr, te = exact_svd_features(np, x_fit, tests[-1], obj.n_components)
                w.rec(f"exact_m{i}_svd_train", tr)
                w.rec(f"exact_m{i}_svd_test", te)
        w.close()


def write_member_file(np, reg, path, xtr, y, xte, rs, nest):
    """Fit the official regressor and write its inputs and per-member matrices to `path`."""
    r = reg(n_estimators=nest, random_state=rs)
    r.fit(xtr, y)
    w = Writer(path)
    w.rec("x_train", xtr)
    w.rec("y_train", y)
    w.rec("x_test", xte)
    w.rec("random_state", [rs])
    dump_members(np, r, w, xte)
    w.close()


def dump_members(np, reg, w, x_test):
    ex = reg.executor_
    w.rec("n_members", [len(ex.X_trains)])
    for i, (cfg, pre, xtr, ytr) in enumerate(zip(ex.ensemble_configs, ex.preprocessors, ex.X_trains, ex.y_trains)):
        name = cfg.preprocess_config.name
        kind = 0 if name == "quantile_uni" else 1 if name == "safepower" else -1
        assert kind >= 0, name
        xte = pre.transform(x_test).X
        # seed: the random_state of the member's steps
        seed = None
        salt = -1
        for step in pre.steps:
            if hasattr(step, "rnd_salt_"):
                salt = step.rnd_salt_
            if seed is None and hasattr(step, "random_state") and isinstance(step.random_state, (int, np.integer)):
                seed = int(step.random_state)
        w.rec(f"m{i}_meta", [seed, kind, 0 if cfg.target_transform is None else 1, salt])
        w.rec(f"m{i}_xtrain", np.asarray(xtr, dtype=np.float64))
        w.rec(f"m{i}_ytrain", np.asarray(ytr, dtype=np.float64))
        w.rec(f"m{i}_xtest", np.asarray(xte, dtype=np.float64))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--venv", default=str(ROOT / "build" / "venv-tabpfn-reg"))
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent))
    ap.add_argument("--libm-append", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    # one BLAS thread: OpenBLAS' threaded kernels may sum in another order
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    ensure_venv(Path(args.venv))

    import numpy as np
    import torch
    from tabpfn import TabPFNRegressor
    from tabpfn.preprocessors.add_fingerprint_features_step import AddFingerprintFeaturesStep

    torch.set_num_threads(1)
    os.environ.setdefault("TABPFN_DISABLE_TELEMETRY", "1")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    ckpt = out / "tiny_reg.ckpt"

    def reg(**kw):
        icfg = kw.pop("inference_config", None)
        return TabPFNRegressor(model_path=str(ckpt), device="cpu", n_jobs=1, inference_config=icfg, **kw)

    if args.libm_append:
        libm_append(out, np, reg)
        return
    make_checkpoint(ckpt)
    ck = torch.load(ckpt, map_location="cpu", weights_only=True)
    w = Writer(out / "borders.txt")
    w.rec("borders", ck["state_dict"]["criterion.borders"].numpy())
    w.close()

    # numpy Generator streams: every method the pipeline uses, plus the code paths the
    # default pipeline does not reach (64-bit ranges, tail-shuffle choice, big seeds)
    w = Writer(out / "numpy_rng.txt")
    for seed in (0, 1, 12345, 2**31 - 2, 2**40 + 7):
        g = np.random.default_rng(seed)
        w.rec(f"s{seed}_int31", g.integers(0, 2**31 - 1, size=6))
        w.rec(f"s{seed}_int1000", [g.integers(0, 1000) for _ in range(5)])
        w.rec(f"s{seed}_int16", g.integers(0, 2**16, size=3))
        w.rec(f"s{seed}_int_big", [g.integers(-(2**40), 2**50) for _ in range(4)])
        w.rec(f"s{seed}_choice8", g.choice(8, size=8, replace=False))
        w.rec(f"s{seed}_choice_small", g.choice(100, size=7, replace=False))
        w.rec(f"s{seed}_choice_tail", g.choice(20000, size=600, replace=False)[:50])
        w.rec(f"s{seed}_perm", g.permutation(37))
        w.rec(f"s{seed}_after", g.integers(0, 10, size=5))
    w.close()

    # (a) member preprocessing
    for fname, xtr, y, xte, rs, nest in member_files(np)[:-2]:
        write_member_file(np, reg, out / fname, xtr, y, xte, rs, nest)

    # fingerprint step on a fixed matrix (with a duplicate row -> collision path, NaNs)
    rng = np.random.default_rng(5)
    m = rng.normal(size=(12, 5))
    m[4] = m[1]
    m[7, 2] = np.nan
    m[9] = np.nan
    fp = AddFingerprintFeaturesStep(random_state=12345)
    tr = fp.fit_transform(m, []).X
    te = fp.transform(m).X
    w = Writer(out / "fingerprint.txt")
    w.rec("x", m)
    w.rec("seed", [12345])
    w.rec("salt", [fp.rnd_salt_])
    w.rec("train_hash", tr[:, -1])
    w.rec("test_hash", te[:, -1])
    w.close()

    # (b) end-to-end with the tiny checkpoint
    for name, xtr, y, xte, NEST, RS in e2e_cases(np):
        w = Writer(out / f"e2e_{name}.txt")
        w.rec("x_train", xtr)
        w.rec("y_train", y)
        w.rec("x_test", xte)
        for tag, icfg in (("default", None), ("nofp", {"FINGERPRINT_FEATURE": False})):
            r = reg(n_estimators=NEST, random_state=RS, inference_config=icfg)
            r.fit(xtr, y)
            o = r.predict(xte, output_type="main")
            w.rec(f"{tag}_mean", o["mean"])
            w.rec(f"{tag}_median", o["median"])
            w.rec(f"{tag}_quantiles", np.stack(o["quantiles"], axis=1))
            if icfg is None:
                # the official pipeline's own sensitivity: every input moved by one ulp
                # (all up, all down, two random up/down patterns)
                for k in range(4):
                    if k < 2:
                        d = np.inf if k == 0 else -np.inf
                        ptr, pte = np.nextafter(xtr, d), np.nextafter(xte, d)
                    else:
                        pr = np.random.default_rng(k)
                        ptr = np.nextafter(xtr, np.where(pr.random(xtr.shape) < 0.5, np.inf, -np.inf))
                        pte = np.nextafter(xte, np.where(pr.random(xte.shape) < 0.5, np.inf, -np.inf))
                    r = reg(n_estimators=NEST, random_state=RS, inference_config=icfg)
                    r.fit(ptr, y)
                    w.rec(f"{tag}_ulp{k}_mean", r.predict(pte))
        w.rec("native_x86_v4", [1 if native_avx512(np) else 0])
        w.close()

    # 500 features (one member) and the post.txt fit's member matrices
    for fname, xtr, y, xte, rs, nest in member_files(np)[-2:]:
        write_member_file(np, reg, out / fname, xtr, y, xte, rs, nest)

    # post-processing from official raw member logits (16 test rows, defaults)
    xtr, y, xte = post_case(np)
    r = reg(n_estimators=8, random_state=0)
    r.fit(xtr, y)
    o = r.predict(xte, output_type="main")
    w = Writer(out / "post.txt")
    w.rec("x_train", xtr)
    w.rec("y_train", y)
    w.rec("x_test", xte)
    with torch.inference_mode():
        outs = list(r.executor_.iter_outputs(xte, devices=r.devices_, autocast=False))
    w.rec("n_members", [len(outs)])
    for i, (lo, _cfg) in enumerate(outs):
        w.rec(f"m{i}_logits", lo.float().numpy().reshape(xte.shape[0], -1))
    w.rec("mean", o["mean"])
    w.rec("median", o["median"])
    w.rec("quantiles", np.stack(o["quantiles"], axis=1))
    w.close()

    # the same records under numpy's libm code paths, appended by a child process
    # (NPY_DISABLE_CPU_FEATURES must be set before numpy is imported)
    feats = libm_features(np)
    env = dict(os.environ)
    if feats:
        env["NPY_DISABLE_CPU_FEATURES"] = " ".join(feats)
    subprocess.check_call([sys.executable, __file__, "--venv", args.venv, "--out", str(out), "--libm-append"], env=env)
    print("wrote", out)


if __name__ == "__main__":
    main()
