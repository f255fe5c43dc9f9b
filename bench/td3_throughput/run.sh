#!/usr/bin/env bash
# TD3 training throughput: tfms3 (Rust) vs a plain PyTorch TD3 loop, side by side, 1 thread.
# usage: bench/td3_throughput/run.sh [steps] [warmup] [runs]     (run from the repo root)
# runs > 1 repeats the three programs in turn and ends with the medians of the ratios (the
# figure the README and issue 18 quote: this VM's rates move +-15% between runs).
# Creates build/venv-bench with torch + numpy on first use (large download: torch from PyPI).
set -euo pipefail
cd "$(dirname "$0")/../.."
STEPS="${1:-2000}"
WARMUP="${2:-300}"
RUNS="${3:-1}"
VENV=build/venv-bench
if [ ! -x "$VENV/bin/python" ] || ! "$VENV/bin/python" -c "import torch" 2>/dev/null; then
    python3 -m venv "$VENV"
    "$VENV/bin/pip" install -q --disable-pip-version-check torch numpy
fi
CORES=$(nproc --all)
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 RAYON_NUM_THREADS=1
cargo build -q --release --example td3_throughput
FEATURES=$(grep -m1 '^flags' /proc/cpuinfo | tr ' ' '\n' | grep -E '^(fma|avx2|avx512f|avx512_bf16|amx_tile|amx_bf16)$' | xargs || true)
echo "machine: $CORES cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs) ($FEATURES), load $(cut -d' ' -f1-3 /proc/loadavg)"
RATIOS=()
for run in $(seq 1 "$RUNS"); do
    [ "$RUNS" -gt 1 ] && echo "run $run of $RUNS"
    R=$(target/release/examples/td3_throughput "$STEPS" "$WARMUP" 1)
    T=$("$VENV/bin/python" bench/td3_throughput/torch_td3.py "$STEPS" "$WARMUP")
    # The `threads = 2` update (critics side by side, actor products split): its wall time is what counts.
    R2=$(target/release/examples/td3_throughput "$STEPS" "$WARMUP" 2)
    echo "$R"
    echo "$R2"
    echo "$T"
    RATIOS+=("$(python3 - "$R" "$T" "$R2" <<'PY'
import sys
def kv(s): return {k: v for k, v in (t.split("=") for t in s.split()[1:])}
r, t, r2 = kv(sys.argv[1]), kv(sys.argv[2]), kv(sys.argv[3])
w = lambda d: float(d["wall_steps_per_s"])
print(w(r) / w(t), float(r["cpu_steps_per_s"]) / float(t["cpu_steps_per_s"]), w(r2) / w(t), w(r2) / w(r))
PY
)")
    read -r one cpu two scale <<< "${RATIOS[-1]}"
    printf 'ratio (tfms3 / torch, 1 thread each): wall %.2fx, cpu %.2fx\n' "$one" "$cpu"
    printf 'ratio (tfms3 threads=2 / torch 1 thread): wall %.2fx; threads=2 / threads=1: wall %.2fx\n' "$two" "$scale"
done
if [ "$RUNS" -gt 1 ]; then
    printf '%s\n' "${RATIOS[@]}" | python3 -c '
import statistics, sys
rows = [list(map(float, l.split())) for l in sys.stdin if l.strip()]
med = [statistics.median(c) for c in zip(*rows)]
print("median of %d runs: tfms3 / torch %.2fx (wall), %.2fx (cpu); threads=2 / torch %.2fx; threads=2 / threads=1 %.2fx" % (len(rows), *med))'
fi
