#!/usr/bin/env bash
# TD3 on HalfCheetah-v5: tfms3-mujoco vs a PyTorch TD3 on Gymnasium, same budget and seeds.
# usage: bench/halfcheetah_td3/run.sh [steps=100000] [seeds="0 1 2"]   (from the repo root; ~hours on 2 cores)
# Results: runs/bench_hc/{tfms3,torch}/seed*/eval.csv, a summary table on stdout and
# runs/bench_hc/curves.png.
set -euo pipefail
cd "$(dirname "$0")/../.."
STEPS="${1:-100000}"
SEEDS="${2:-0 1 2}"
OUT=runs/bench_hc
VENV=build/venv-bench
bash scripts/setup.sh
make -s lib tfms3-mujoco
if ! "$VENV/bin/python" -c "import torch, gymnasium" 2>/dev/null; then
    python3 -m venv "$VENV"
    "$VENV/bin/pip" install -q --disable-pip-version-check torch numpy "gymnasium[mujoco]==1.4.0"
fi
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
echo "machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs) ($(grep -m1 '^flags' /proc/cpuinfo | tr ' ' '\n' | grep -E '^(fma|avx2|avx512f)$' | xargs || true)), load $(cut -d' ' -f1-3 /proc/loadavg)"
mkdir -p "$OUT"
for s in $SEEDS; do
    t0=$(date +%s)
    build/tfms3-mujoco --env HalfCheetah-v5 --variant td3 --steps "$STEPS" --seed "$s" --force --out "$OUT/tfms3/seed$s" \
        --eval-every 5000 --eval-episodes 10 --quiet
    echo $(( $(date +%s) - t0 )) > "$OUT/tfms3/seed$s/wall_s.txt"
    "$VENV/bin/python" bench/halfcheetah_td3/torch_td3_gym.py --steps "$STEPS" --seed "$s" --out "$OUT/torch/seed$s"
done
python3 - "$OUT" $SEEDS <<'PY'
import csv, statistics, sys
out, seeds = sys.argv[1], sys.argv[2:]
for impl in ("tfms3", "torch"):
    finals, walls = [], []
    for s in seeds:
        rows = list(csv.DictReader(open(f"{out}/{impl}/seed{s}/eval.csv")))
        finals.append(float(rows[-1]["eval_mean"]))
        walls.append(float(open(f"{out}/{impl}/seed{s}/wall_s.txt").read()))
    print(f"{impl:6s} final eval {statistics.mean(finals):8.1f} +- {statistics.pstdev(finals):6.1f}"
          f"  wall {statistics.mean(walls):7.0f} s/seed  ({', '.join(f'{f:.0f}' for f in finals)})")
PY
PYTHONPATH=bindings/python .venv/bin/python -m tfms3.plot "$OUT"/tfms3/seed* "$OUT"/torch/seed* --out "$OUT/curves.png" || true
