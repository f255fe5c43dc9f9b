#!/usr/bin/env bash
# The README's main job: a short TFM-S3 training run on HalfCheetah-v5 (a few minutes on
# 2 cores) with the search starting early, then its learning-curve plot.
# Environment overrides: STEPS (default 50000), SEED (0), OUT (runs/main), SURROGATE
# (tabpfn: the official weights when found, else the shipped PFN; pfn; gp).
set -euo pipefail
cd "$(dirname "$0")/.."
STEPS="${STEPS:-50000}"
SEED="${SEED:-0}"
OUT="${OUT:-runs/main}"
# tabpfn: the official TabPFN v2 weights when `tfms3 tabpfn-locate` finds them, else the PFN
# that ships with tfms3 (embedded in the library); the run prints which ("surrogate weights").
# HOLDOUT (default 5): fresh-seed episodes of the held-out check after every round. The in-round
# gain (best - y0) is mostly best-of-32 selection on one episode; the held-out gain (theta* -
# theta_base on HOLDOUT fresh seeds) is the honest one. With accept = best it only measures:
# its episodes count in holdout_env_steps, not in the search budget, and training is unchanged.
SURROGATE="${SURROGATE:-tabpfn}"
HOLDOUT="${HOLDOUT:-5}"
rm -rf "$OUT"
mkdir -p "$(dirname "$OUT")"
echo "main: TFM-S3 ($SURROGATE surrogate) on HalfCheetah-v5, $STEPS steps, seed $SEED -> $OUT"
build/tfms3-mujoco --env HalfCheetah-v5 --variant tfms3 --surrogate "$SURROGATE" --steps "$STEPS" --seed "$SEED" \
    --out "$OUT" --eval-every 5000 --eval-episodes 5 \
    --set start_steps=10000 --set search_start=25000 --set search_period=5000 --set holdout_episodes="$HOLDOUT"
PYTHONPATH=bindings/python .venv/bin/python -m tfms3.plot "$OUT" --out "$OUT/curves.png"
echo "main: rounds logged in $OUT/search.jsonl:"
.venv/bin/python - "$OUT/search.jsonl" <<'PY'
import json, sys
for line in open(sys.argv[1]):
    r = json.loads(line)
    if "skipped" in r:
        print(f"  step {r['env_step']}: skipped ({r['skipped']})"); continue
    if r.get("measure"):  # a measurement-only round (probe_every / design_steps): not the run's
        continue
    w = r.get("weights") or {}
    held = ""
    if r.get("holdout_base") is not None and r.get("holdout_best") is not None:
        held = (f"  held-out gain {r['holdout_best'] - r['holdout_base']:+.1f}"
                f" (theta* vs theta_base on {r['holdout_episodes']} fresh seeds, not counted)")
    print(f"  step {r['env_step']}: [{r.get('surrogate')}{' ' + w['sha256'][:12] if w else ''}] base {r['base_return']:.1f}  y0 {r['y0']:.1f}  best {r['y_best']:.1f}"
          f"  (in-round gain best - y0 = {r['y_best'] - r['y0']:+.1f}, {r['rollouts']} rollouts, {r['time_s']['total']:.1f} s){held}")
PY
echo "main: done. Run folder: $OUT  plot: $OUT/curves.png"
