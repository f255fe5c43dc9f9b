#!/usr/bin/env bash
# TD3 training throughput: tfms3 (Rust) vs a plain PyTorch TD3 loop, side by side, 1 thread.
# usage: bench/td3_throughput/run.sh [steps] [warmup]     (run from the repo root)
# Creates build/venv-bench with torch + numpy on first use (large download: torch from PyPI).
set -euo pipefail
cd "$(dirname "$0")/../.."
STEPS="${1:-2000}"
WARMUP="${2:-300}"
VENV=build/venv-bench
if [ ! -x "$VENV/bin/python" ] || ! "$VENV/bin/python" -c "import torch" 2>/dev/null; then
    python3 -m venv "$VENV"
    "$VENV/bin/pip" install -q --disable-pip-version-check torch numpy
fi
CORES=$(nproc --all)
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 RAYON_NUM_THREADS=1
cargo build -q --release --example td3_throughput
echo "machine: $CORES cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs), load $(cut -d' ' -f1-3 /proc/loadavg)"
R=$(target/release/examples/td3_throughput "$STEPS" "$WARMUP" 1)
T=$("$VENV/bin/python" bench/td3_throughput/torch_td3.py "$STEPS" "$WARMUP")
# The `threads = 2` update (the twin critics side by side): its wall time is what counts.
R2=$(target/release/examples/td3_throughput "$STEPS" "$WARMUP" 2)
echo "$R"
echo "$R2"
echo "$T"
python3 - "$R" "$T" "$R2" <<'PY'
import sys
def kv(s): return {k: v for k, v in (t.split("=") for t in s.split()[1:])}
r, t, r2 = kv(sys.argv[1]), kv(sys.argv[2]), kv(sys.argv[3])
print("ratio (tfms3 / torch, 1 thread each): wall %.2fx, cpu %.2fx" % (
    float(r["wall_steps_per_s"]) / float(t["wall_steps_per_s"]),
    float(r["cpu_steps_per_s"]) / float(t["cpu_steps_per_s"])))
print("ratio (tfms3 threads=2 / torch 1 thread): wall %.2fx; threads=2 / threads=1: wall %.2fx" % (
    float(r2["wall_steps_per_s"]) / float(t["wall_steps_per_s"]),
    float(r2["wall_steps_per_s"]) / float(r["wall_steps_per_s"])))
PY
