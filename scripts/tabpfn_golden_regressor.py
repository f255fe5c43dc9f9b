#!/usr/bin/env python3
"""Golden data for the Rust TabPFN v2 regressor pipeline (src/tabpfn/{numpy_rng,preprocess,regressor}.rs).

Run by hand (not by CI):

    python3 scripts/tabpfn_golden_regressor.py [--venv build/venv-tabpfn-reg] [--out tests/data/tabpfn_reg]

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
                         measures how far a non-bit-exact pipeline can be expected to be.

Format: a sequence of records, each "name rows cols" on one line and the rows*cols values
(row-major, repr() of float64, 'nan'/'inf'/'-inf') on the next line.
"""
import argparse
import dataclasses
import math
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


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
    def __init__(self, path):
        self.f = open(path, "w")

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
    ap.add_argument("--out", default=str(ROOT / "tests" / "data" / "tabpfn_reg"))
    args = ap.parse_args()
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
    make_checkpoint(ckpt)
    ck = torch.load(ckpt, map_location="cpu", weights_only=True)
    w = Writer(out / "borders.txt")
    w.rec("borders", ck["state_dict"]["criterion.borders"].numpy())
    w.close()

    def reg(**kw):
        icfg = kw.pop("inference_config", None)
        return TabPFNRegressor(model_path=str(ckpt), device="cpu", n_jobs=1, inference_config=icfg, **kw)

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
    for name, xtr, y, xte, rs in member_cases(np):
        r = reg(n_estimators=4, random_state=rs)
        r.fit(xtr, y)
        w = Writer(out / f"members_{name}.txt")
        w.rec("x_train", xtr)
        w.rec("y_train", y)
        w.rec("x_test", xte)
        w.rec("random_state", [rs])
        dump_members(np, r, w, xte)
        w.close()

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
    rng = np.random.default_rng(777)
    f = 15
    x = rng.normal(size=(32 + 256, f)) * rng.uniform(0.3, 3, f)
    y = np.sin(x[:32, 0]) + 0.3 * x[:32, 1] ** 2 + x[:32, 2] * x[:32, 3] + 0.05 * rng.normal(size=32)
    xtr, xte = x[:32], x[32:]
    w = Writer(out / "e2e_search.txt")
    w.rec("x_train", xtr)
    w.rec("y_train", y)
    w.rec("x_test", xte)
    for tag, icfg in (("default", None), ("nofp", {"FINGERPRINT_FEATURE": False})):
        NEST, RS = 8, 0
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
    w.close()

    rng = np.random.default_rng(99)
    x = rng.normal(size=(40 + 64, 6)) * 2
    x[rng.random(x.shape) < 0.08] = np.nan
    x[:, 3] = 4.0
    y = np.exp(np.nan_to_num(x[:40, 0])) + rng.normal(size=40)
    xtr, xte = x[:40], x[40:]
    w = Writer(out / "e2e_nan.txt")
    w.rec("x_train", xtr)
    w.rec("y_train", y)
    w.rec("x_test", xte)
    for tag, icfg in (("default", None), ("nofp", {"FINGERPRINT_FEATURE": False})):
        NEST, RS = 5, 42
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
    w.close()

    # 500 features: the original columns are no longer appended (append_to_original
    # "auto" -> n_features < 500); one member only, to keep the file small
    rng = np.random.default_rng(500)
    x = rng.normal(size=(6 + 2, 500))
    y = rng.normal(size=6)
    r = reg(n_estimators=1, random_state=2)
    r.fit(x[:6], y)
    w = Writer(out / "members_wide500.txt")
    w.rec("x_train", x[:6])
    w.rec("y_train", y)
    w.rec("x_test", x[6:])
    w.rec("random_state", [2])
    dump_members(np, r, w, x[6:])
    w.close()

    # post-processing from official raw member logits (32 test rows, defaults)
    rng = np.random.default_rng(31)
    x = rng.normal(size=(32 + 16, 15))
    y = np.exp(x[:32, 0]) * 3 + x[:32, 1] + rng.normal(size=32) * 0.1
    xtr, xte = x[:32], x[32:]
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
    # the same fit's member matrices (fingerprint on, 8 members)
    w = Writer(out / "members_post.txt")
    w.rec("x_train", xtr)
    w.rec("y_train", y)
    w.rec("x_test", xte)
    w.rec("random_state", [0])
    dump_members(np, r, w, xte)
    w.close()
    print("wrote", out)


if __name__ == "__main__":
    main()
