#!/usr/bin/env python3
"""Official tabpfn 2.2.1 timing of the problems in main.rs.

    build/venv-tabpfn/bin/python crates/tabpfn/bench/forward/official.py CKPT [REPEATS]                  # member forward, 1 thread
    build/venv-tabpfn/bin/python crates/tabpfn/bench/forward/official.py CKPT REPEATS predict [THREADS]  # fit + predict

THREADS (default 1) sets torch's intra-op threads and the regressor's n_jobs; run.sh also
sets OMP/OpenBLAS/MKL_NUM_THREADS to it before Python starts.
"""
import math
import sys
import time

import numpy as np
import torch

from tabpfn.model_loading import load_model

threads = int(sys.argv[4]) if len(sys.argv) > 4 else 1
torch.set_num_threads(threads)
ckpt = sys.argv[1] if len(sys.argv) > 1 else "build/tabpfn-full/full.ckpt"
repeats = int(sys.argv[2]) if len(sys.argv) > 2 else 5
n_train, n_test, f = 32, 256, 35
i = np.arange((n_train + n_test) * f)
x = (np.sin(0.37 * i) * (1 + i % 7)).astype(np.float32)
x[i % 20 == 3] = np.nan
x = x.reshape(n_train + n_test, f)
y = np.cos(0.11 * np.arange(n_train)).astype(np.float32)
if len(sys.argv) > 3 and sys.argv[3] == "predict":
    # Full regressor fit + predict with the defaults (8 members), 15 raw features.
    from tabpfn import TabPFNRegressor
    n_train, n_test, f = 32, 256, 15
    i = np.arange((n_train + n_test) * f)
    xp = (np.sin(0.37 * i) * (1 + i % 7)).astype(np.float32)
    xp[i % 20 == 3] = np.nan
    xp = xp.reshape(n_train + n_test, f).astype(np.float64)
    k = np.arange(n_train)
    yp = np.cos(0.11 * k) + 0.5 * (0.05 * k)
    times, cpu = [], []
    for r in range(repeats + 1):
        t = time.perf_counter()
        c = time.process_time()
        reg = TabPFNRegressor(model_path=ckpt, device="cpu", random_state=0, n_jobs=threads)
        reg.fit(xp[:n_train], yp)
        mean = reg.predict(xp[n_train:])
        if r > 0:
            cpu.append(time.process_time() - c)
            times.append(time.perf_counter() - t)
    times.sort()
    cpu.sort()
    print(f"official tabpfn fit+predict, 8 members, 15 features, 32+256 rows, {threads} thread(s): wall median "
          f"{times[len(times)//2]*1e3:.1f} ms, min {times[0]*1e3:.1f} ms; process CPU median "
          f"{cpu[len(cpu)//2]*1e3:.1f} ms, min {cpu[0]*1e3:.1f} ms ({repeats} runs; sum of means {mean.sum():.5f})")
    sys.exit(0)
model, _, _ = load_model(path=ckpt, cache_trainset_representation=False)
X = torch.from_numpy(x)[:, None, :]
Y = torch.from_numpy(y)
with torch.inference_mode():
    model(X, Y)  # warm-up
    times, cpu = [], []
    for _ in range(repeats):
        t = time.perf_counter()
        c = time.thread_time()
        out = model(X, Y)
        cpu.append(time.thread_time() - c)
        times.append(time.perf_counter() - t)
times.sort()
cpu.sort()
print(f"official tabpfn member forward: 32+256 rows, 35 features, 1 thread: wall median {times[len(times)//2]*1e3:.1f} ms, "
      f"min {times[0]*1e3:.1f} ms; thread CPU median {cpu[len(cpu)//2]*1e3:.1f} ms, min {cpu[0]*1e3:.1f} ms "
      f"({repeats} runs; logit sum {out.double().sum().item():.4f})")
