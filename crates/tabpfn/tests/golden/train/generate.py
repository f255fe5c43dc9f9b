#!/usr/bin/env python3
"""Golden data for the Rust bar-distribution loss (crates/tabpfn/src/torch/train.rs,
`bar_distribution_nll`), from the official tabpfn 2.2.1 `FullSupportBarDistribution.forward`
(tabpfn.architectures.base.bar_distribution) on CPU.

Run by hand from the repository root with the torch venv (bash scripts/setup_libtorch.sh "" tabpfn):

    ~/.cache/tfms3/torch-venv/bin/python crates/tabpfn/tests/golden/train/generate.py [OUT_DIR]
        -> OUT_DIR (default: this script's directory)/bar_nll.txt

Format: records "KEY ROWS COLS" then the values on one line (repr of float32):
  borders (1 x nb+1), logits (n x nb), y (1 x n), nll (1 x n): the per-sample loss.
The targets cover every bucket, both tails (y below borders[0] and above borders[-1]),
values exactly on borders, the two outermost buckets' inner parts, and NaN (ignored: loss 0).
"""
import os
import sys

import numpy as np
import torch

from tabpfn.architectures.base.bar_distribution import FullSupportBarDistribution

torch.set_num_threads(1)


def fmt(a):
    out = []
    for v in np.asarray(a, dtype=np.float32).ravel():
        out.append("nan" if np.isnan(v) else ("inf" if v == np.inf else ("-inf" if v == -np.inf else repr(float(v)))))
    return " ".join(out)


def main():
    out = sys.argv[1] if len(sys.argv) > 1 else os.path.dirname(os.path.abspath(__file__))
    g = torch.Generator().manual_seed(7)
    nb = 10
    widths = torch.rand(nb, generator=g) + 0.1
    borders = torch.cat([torch.zeros(1), torch.cumsum(widths, 0)]) - 2.0
    crit = FullSupportBarDistribution(borders.float())
    ys = [float(borders[0]) - 3.0, float(borders[0]) - 0.01, float(borders[0]), float(borders[1]) - 1e-3,
          float(borders[1]), float(borders[-2]), float(borders[-2]) + 1e-3, float(borders[-1]),
          float(borders[-1]) + 0.01, float(borders[-1]) + 5.0, float("nan")]
    mids = ((borders[1:] + borders[:-1]) / 2).tolist()
    ys += mids + (torch.rand(20, generator=g) * 6 - 3).tolist()
    y = torch.tensor(ys, dtype=torch.float32)
    logits = torch.randn(len(ys), nb, generator=g) * 2
    with torch.no_grad():
        nll = crit(logits[:, None, :], y[:, None])[:, 0]
    assert torch.isnan(y).sum() == 1 and (nll[torch.isnan(y)] == 0).all()
    with open(os.path.join(out, "bar_nll.txt"), "w") as f:
        for key, a in (("borders", borders[None]), ("logits", logits), ("y", y[None]), ("nll", nll[None])):
            a = a.float().numpy()
            f.write(f"{key} {a.shape[0]} {a.shape[1]}\n{fmt(a)}\n")
    print("wrote", os.path.join(out, "bar_nll.txt"), "n", len(ys))


if __name__ == "__main__":
    main()
