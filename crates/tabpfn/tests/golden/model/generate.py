#!/usr/bin/env python3
"""Golden data for the Rust TabPFN v2 checkpoint loader and model forward (crate tabpfn-v2, crates/tabpfn).

Run by hand (not by CI) in the venv made by crates/tabpfn/tests/golden/setup.sh, from the repository root:

    build/venv-tabpfn/bin/python crates/tabpfn/tests/golden/model/generate.py tiny  [OUT_DIR]
        -> OUT_DIR (default: this script's directory): tiny.ckpt, model_*.txt, randn.txt
    build/venv-tabpfn/bin/python crates/tabpfn/tests/golden/model/generate.py full  [OUT_DIR]
        -> OUT_DIR (default build/tabpfn-full): full.ckpt (44 MB, do not commit) and
           full_*.txt golden logits for the ignored full-size test and the benchmark.

Checkpoints are written in the official format with the official code: a
tabpfn.architectures.base ModelConfig, the PerFeatureTransformer built by
get_architecture, every weight re-randomized (the default init zeroes some layers),
random increasing bar-distribution borders, and torch.save({"state_dict", "config"})
exactly as tabpfn.model_loading.save_tabpfn_model writes it. Logits come from
tabpfn.model_loading.load_model + model(x, y) under torch.inference_mode on CPU,
with 1 thread.

Golden text format (model_<case>.txt): line 1 "n_train n_test n_features n_out", then
one line each for x (row-major, (n_train+n_test) x n_features, train rows first), y
(n_train) and logits (n_test x n_out, row-major). Numbers are repr() of float32
values; "nan", "inf", "-inf" as such.
"""
import dataclasses
import math
import os
import sys

import numpy as np
import torch

from tabpfn.architectures.base import get_architecture
from tabpfn.architectures.base.config import ModelConfig
from tabpfn.model_loading import get_loss_criterion, get_n_out, load_model

torch.set_num_threads(1)


def make_checkpoint(path, cfg_kwargs, seed):
    cfg = ModelConfig(max_num_classes=0, **cfg_kwargs)
    crit = get_loss_criterion(cfg)
    model = get_architecture(cfg, n_out=get_n_out(cfg, crit), cache_trainset_representation=False)
    g = torch.Generator().manual_seed(seed)
    sd = model.state_dict()  # OrderedDict with _metadata, as save_tabpfn_model writes
    with torch.no_grad():
        for k, v in sd.items():
            fan_in = v.shape[-1] if v.dim() >= 2 else max(1, v.shape[0])
            if "_w_qkv" in k or "_w_out" in k:
                fan_in = v.shape[-1] if "_w_qkv" in k else v.shape[0] * v.shape[1]
            v.copy_(torch.randn(v.shape, generator=g) / math.sqrt(fan_in))
        nb = cfg.num_buckets
        widths = torch.rand(nb, generator=g) + 0.2
        borders = torch.cat([torch.zeros(1), torch.cumsum(widths, 0)])
        borders = (borders - borders.mean()) * (6.0 / (borders[-1] - borders[0]))
        sd["criterion.borders"] = borders.float()
        sd["criterion.losses_per_bucket"] = torch.rand(nb, generator=g)
    torch.save({"state_dict": sd, "config": dataclasses.asdict(cfg)}, path)


def fmt(a):
    out = []
    for v in np.asarray(a, dtype=np.float32).ravel():
        if np.isnan(v):
            out.append("nan")
        elif np.isinf(v):
            out.append("inf" if v > 0 else "-inf")
        else:
            out.append(repr(float(v)))
    return " ".join(out)


def run_case(model, path, x, y, n_train):
    x = np.asarray(x, dtype=np.float32)
    y = np.asarray(y, dtype=np.float32)
    with torch.inference_mode():
        logits = model(torch.from_numpy(x)[:, None, :], torch.from_numpy(y), only_return_standard_out=True)
    logits = logits[:, 0, :].float().numpy()
    n_test = x.shape[0] - n_train
    assert logits.shape[0] == n_test
    with open(path, "w") as f:
        f.write(f"{n_train} {n_test} {x.shape[1]} {logits.shape[1]}\n")
        f.write(fmt(x) + "\n" + fmt(y) + "\n" + fmt(logits) + "\n")
    return logits


def cases(rng):
    """(name, x, y, n_train) problems covering shapes, NaN/inf, constant columns."""
    out = []
    n_tr, n_te, f = 32, 64, 15
    x = rng.normal(size=(n_tr + n_te, f)) * rng.uniform(0.5, 3, size=f) + rng.normal(size=f)
    y = x[:n_tr, 0] - 0.5 * x[:n_tr, 3] + 0.1 * rng.normal(size=n_tr)
    out.append(("basic", x, y, n_tr))

    x = rng.normal(size=(24 + 16, 15))
    x[rng.random(x.shape) < 0.1] = np.nan
    x[3, 2] = np.inf
    x[30, 2] = -np.inf
    x[5, 7] = -np.inf
    x[28, 9] = np.inf
    x[:, 4] = np.nan  # all-NaN column
    x[24:, 5] = np.nan  # NaN only in test rows
    x[:24, 6] = np.nan  # NaN only in train rows
    y = rng.normal(size=24)
    out.append(("nan_inf", x, y, 24))

    x = rng.normal(size=(20 + 10, 6))
    x[:, 0] = 3.0  # constant everywhere
    x[:, 3] = 0.0  # constant zero
    x[:20, 4] = -1.5  # constant on train rows only
    x[:, 5] = np.inf  # constant inf
    y = rng.normal(size=20) * 5 + 2
    out.append(("const", x, y, 20))

    x = rng.normal(size=(10 + 5, 7)) * 10
    out.append(("odd7", x, rng.normal(size=10), 10))

    x = rng.normal(size=(8 + 3, 1))
    out.append(("one_feature", x, rng.normal(size=8), 8))

    x = rng.normal(size=(8 + 3, 2))
    x[:, 1] = 7.0
    out.append(("two_one_const", x, rng.normal(size=8), 8))

    x = rng.normal(size=(1 + 4, 3))
    out.append(("one_train", x, rng.normal(size=1), 1))

    x = rng.normal(size=(12 + 6, 5))
    y = rng.normal(size=12)
    y[2] = np.nan
    y[7] = np.inf
    out.append(("y_nan_inf", x, y, 12))

    x = rng.normal(size=(16 + 8, 41)) * 2
    out.append(("wide41", x, rng.normal(size=16), 16))

    x = rng.normal(size=(6 + 40, 4)) * 1e3
    x[:, 1] *= 1e-6
    out.append(("scale", x, rng.normal(size=6), 6))
    return out


def randn_golden(path):
    shapes = [(1, 4), (2, 4), (3, 5), (1, 16), (5, 8), (7, 12), (4, 48), (19, 48), (24, 48)]
    with open(path, "w") as f:
        f.write(f"{len(shapes)}\n")
        for s in shapes:
            torch.manual_seed(0)
            r = torch.randn(s, dtype=torch.float32)
            f.write(f"{s[0]} {s[1]}\n{fmt(r.numpy())}\n")


def main():
    which = sys.argv[1] if len(sys.argv) > 1 else "tiny"
    rng = np.random.default_rng(12345)
    if which == "tiny":
        out = sys.argv[2] if len(sys.argv) > 2 else os.path.dirname(os.path.abspath(__file__))
        os.makedirs(out, exist_ok=True)
        ckpt = os.path.join(out, "tiny.ckpt")
        make_checkpoint(ckpt, dict(emsize=32, nhead=2, nlayers=2, nhid_factor=2, num_buckets=24), seed=1)
        model, _, _ = load_model(path=ckpt, cache_trainset_representation=False)
        for name, x, y, n_tr in cases(rng):
            run_case(model, os.path.join(out, f"model_{name}.txt"), x, y, n_tr)
        randn_golden(os.path.join(out, "randn.txt"))
    elif which == "full":
        out = sys.argv[2] if len(sys.argv) > 2 else "build/tabpfn-full"
        os.makedirs(out, exist_ok=True)
        ckpt = os.path.join(out, "full.ckpt")
        make_checkpoint(ckpt, dict(num_buckets=5000), seed=2)
        model, _, _ = load_model(path=ckpt, cache_trainset_representation=False)
        n_tr, n_te, f = 32, 16, 35
        x = rng.normal(size=(n_tr + n_te, f))
        x[rng.random(x.shape) < 0.05] = np.nan
        run_case(model, os.path.join(out, "full_35f.txt"), x, rng.normal(size=n_tr), n_tr)
        x = rng.normal(size=(20 + 8, 16))
        run_case(model, os.path.join(out, "full_16f.txt"), x, rng.normal(size=20), 20)
    else:
        raise SystemExit(f"unknown mode {which!r} (tiny|full)")


if __name__ == "__main__":
    main()
