"""Write the fuzzer's seed checkpoints (small, valid, varied): run from the repository root
with the library built, `PYTHONPATH=bindings/python .venv/bin/python fuzz/seeds/make_seeds.py`.
The `regress-*.tfms3` files beside them are not written here: they are inputs that crashed an
earlier build (kept so that every fuzz run replays them)."""
import os
import sys

import numpy as np

import tfms3

here = os.path.dirname(os.path.abspath(__file__))
for name, cfg, steps in [
    ("td3", dict(variant="td3", hidden_sizes=(4,), buffer_size=32, start_steps=8, batch_size=4), 20),
    ("tfms3", dict(variant="tfms3", surrogate="gp", hidden_sizes=(3, 3), buffer_size=24, start_steps=6, batch_size=4,
                   grad_window=2, subspace_rank=2, search_start=1000), 16),
]:
    with tfms3.Agent(2, 1, -1.0, 1.0, seed=1, **cfg) as a:
        rng = np.random.default_rng(0)
        a.step(rng.normal(size=2))
        for t in range(steps):
            a.step(rng.normal(size=2), float(rng.normal()), False, t % 5 == 4)
            if t % 5 == 4:
                a.step(rng.normal(size=2))
        a.save(os.path.join(here, f"{name}.tfms3"))
print("seeds written", file=sys.stderr)
