#!/usr/bin/env bash
# Wall time of real search rounds on HalfCheetah-v5 with their rollouts on 1 env instance and
# on N at once (tfms3-mujoco --search-envs), side by side in one invocation, and a check that
# both runs logged the same rounds (timings aside).
#   bench/search_round/parallel.sh [N=2] [ROUNDS=2]      (from the repo root; needs make tfms3-mujoco)
# Each run trains 3000 steps (small nets), then runs ROUNDS rounds of the paper's budget
# (K = T = 16, N = 256 candidates, GP) of 1000-step rollouts, plus a 10-episode held-out check.
# Prints the CPU, then per round: rollouts' seconds, the round's wall seconds, and the ratio.
set -euo pipefail
cd "$(dirname "$0")/../.."
N="${1:-2}"; ROUNDS="${2:-2}"
BIN=build/tfms3-mujoco
[ -x "$BIN" ] || { echo "build $BIN first (make tfms3-mujoco)" >&2; exit 2; }
TMP="$(mktemp -d)"; trap 'rm -rf "$TMP"' EXIT
echo "machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs), $(grep -m1 '^flags' /proc/cpuinfo | tr ' ' '\n' | grep -E '^(fma|avx2|avx512f)$' | xargs || true), load $(cut -d' ' -f1-3 /proc/loadavg)"
steps=$((2000 + 1000 * ROUNDS))
ARGS=(--env HalfCheetah-v5 --variant tfms3 --surrogate gp --seed 0 --assets build/assets --eval-every 0 --quiet
      --set hidden_sizes=256,256 --set start_steps=1000 --set grad_window=64 --set search_start=3000
      --set search_period=1000 --set holdout_episodes=10 --steps "$steps")
for n in 1 "$N"; do
    "$BIN" "${ARGS[@]}" --search-envs "$n" --out "$TMP/n$n"
done
untimed() { sed -E 's/"time_s":\{[^}]*\}//g; s/"wall_s":[-0-9.e+]+//g' "$1"; }
if diff <(untimed "$TMP/n1/search.jsonl") <(untimed "$TMP/n$N/search.jsonl") >/dev/null; then same=yes; else same=NO; fi
python3 - "$TMP/n1/search.jsonl" "$TMP/n$N/search.jsonl" "$N" "$same" <<'PY'
import json, sys
a = [json.loads(l) for l in open(sys.argv[1])]
b = [json.loads(l) for l in open(sys.argv[2])]
n = sys.argv[3]
print(f"| round | rollouts (s), 1 env | rollouts (s), {n} envs | round wall (s), 1 env | round wall (s), {n} envs | wall ratio |")
print("|---|---|---|---|---|---|")
for x, y in zip(a, b):
    print(f"| {x['round']} | {x['time_s']['rollouts']:.2f} | {y['time_s']['rollouts']:.2f} | {x['wall_s']:.2f} | "
          f"{y['wall_s']:.2f} | {x['wall_s'] / y['wall_s']:.2f}x |")
print(f"same rounds (candidates, returns, held-out) in both runs: {sys.argv[4]}")
PY
