#!/usr/bin/env python3
"""Interoperability check (run by crates/tabpfn/tests/tabpfn_interop.rs, feature `tch`): the
official tabpfn 2.2.1 loads a checkpoint written by tabpfn_v2::writer and predicts.

    TFMS3_TORCH_PY check.py --ckpt FILE.ckpt --data DATA.txt --out OUT.txt --n-estimators N --random-state R

DATA.txt: records "KEY ROWS COLS" + one line of values (x_train, y_train, x_test), the format of
crates/tabpfn/tests/common/golden.rs. OUT.txt, same format: default_mean / default_median (the
official defaults) and nofp_mean (FINGERPRINT_FEATURE=False) of
TabPFNRegressor(model_path=FILE, device="cpu", n_estimators=N, random_state=R, n_jobs=1).

The checkpoint is first read with torch.load(weights_only=True) (its structure is checked), then
through the official TabPFNRegressor. Like regressor/generate.py's libm goldens, numpy runs on its
libm code paths (NPY_DISABLE_CPU_FEATURES for the AVX-512 dispatch targets, set by re-executing
this script), the configuration against which the Rust pipeline is bit-exact but for the SVD
columns; 1 thread, telemetry off.
"""
import argparse
import os
import subprocess
import sys

LIBM_DISABLE = ("X86_V4", "AVX512_ICL", "AVX512_SPR")

if os.environ.get("TFMS3_INTEROP_CHILD") != "1":
    probe = (
        "from numpy._core._multiarray_umath import __cpu_dispatch__ as d, __cpu_features__ as f;"
        f"print(' '.join(x for x in {LIBM_DISABLE!r} if x in d and f.get(x)))"
    )
    feats = subprocess.check_output([sys.executable, "-c", probe], text=True).strip()
    env = dict(os.environ, TFMS3_INTEROP_CHILD="1", TABPFN_DISABLE_TELEMETRY="1",
               OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
    if feats:
        env["NPY_DISABLE_CPU_FEATURES"] = feats
    sys.exit(subprocess.call([sys.executable, __file__, *sys.argv[1:]], env=env))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from tabpfn import TabPFNRegressor  # noqa: E402

torch.set_num_threads(1)


def read_recs(path):
    out = {}
    with open(path) as f:
        lines = f.read().splitlines()
    for h, v in zip(lines[::2], lines[1::2]):
        key, r, c = h.split()
        out[key] = np.array([float(t) for t in v.split()], dtype=np.float64).reshape(int(r), int(c))
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--ckpt", required=True)
    ap.add_argument("--data", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--n-estimators", type=int, default=8)
    ap.add_argument("--random-state", type=int, default=0)
    a = ap.parse_args()

    ck = torch.load(a.ckpt, map_location="cpu", weights_only=True)
    assert set(ck) == {"state_dict", "config"}, list(ck)
    sd = ck["state_dict"]
    assert "criterion.borders" in sd and "criterion.losses_per_bucket" in sd
    assert all(v.dtype == torch.float32 and v.is_contiguous() for v in sd.values())
    assert len(sd["criterion.borders"]) == ck["config"]["num_buckets"] + 1

    d = read_recs(a.data)
    xtr, ytr, xte = d["x_train"], d["y_train"].ravel(), d["x_test"]
    recs = []
    for tag, icfg in (("default", None), ("nofp", {"FINGERPRINT_FEATURE": False})):
        r = TabPFNRegressor(model_path=a.ckpt, device="cpu", n_estimators=a.n_estimators,
                            random_state=a.random_state, n_jobs=1, inference_config=icfg)
        r.fit(xtr, ytr)
        o = r.predict(xte, output_type="main")
        recs.append((f"{tag}_mean", o["mean"]))
        if icfg is None:
            recs.append((f"{tag}_median", o["median"]))
    with open(a.out, "w") as f:
        for k, v in recs:
            v = np.asarray(v, dtype=np.float64).ravel()
            f.write(f"{k} 1 {len(v)}\n" + " ".join(repr(float(x)) for x in v) + "\n")
    print("official predictions written to", a.out, "numpy libm dispatch:", os.environ.get("NPY_DISABLE_CPU_FEATURES", "(native = libm)"))


if __name__ == "__main__":
    main()
