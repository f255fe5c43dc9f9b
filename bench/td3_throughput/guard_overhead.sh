#!/usr/bin/env bash
# Cost of the non-finite guard of the TD3 update (issue 33: at most 2 % of TD3 throughput).
# usage: bench/td3_throughput/guard_overhead.sh [BASE] [steps=1500] [warmup=300] [runs=5]
#        (run from the repo root, on a quiet machine; BASE defaults to 82f302f, the commit
#        before the guard; the first run builds it, a few minutes)
# Builds examples/td3_throughput.rs of BASE (a commit before the guard; a temporary git worktree,
# its own target folder) and of the working tree, runs them alternately `runs` times (1 thread,
# then threads = 2), and prints each run and the medians of the thread-CPU and wall rates with
# the overhead 1 - guarded / base. The guard: the loss and gradient scans, the spare-vector
# swaps of the update (undo), the undo point of each transition and the finite-action check.
set -euo pipefail
cd "$(dirname "$0")/../.."
BASE="${1:-82f302f}"
STEPS="${2:-1500}"
WARMUP="${3:-300}"
RUNS="${4:-5}"
TMP=$(mktemp -d /tmp/tfms3-guard.XXXXXX)
WT="$TMP/base"
trap 'git worktree remove --force "$WT" >/dev/null 2>&1 || true; rm -rf "$TMP"' EXIT
export OMP_NUM_THREADS=1 RAYON_NUM_THREADS=1
# BASE_BIN=path: a td3_throughput binary of BASE built before (e.g. while the machine was busy),
# so that the quiet window is spent measuring, not compiling.
if [ -z "${BASE_BIN:-}" ]; then
    git worktree add --detach "$WT" "$BASE" >/dev/null
    CARGO_TARGET_DIR="$TMP/target" cargo build -q --release --example td3_throughput --manifest-path "$WT/Cargo.toml"
    BASE_BIN="$TMP/target/release/examples/td3_throughput"
fi
cargo build -q --release --example td3_throughput
NEW_BIN=target/release/examples/td3_throughput
echo "machine: $(nproc --all) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs), load $(cut -d' ' -f1-3 /proc/loadavg)"
echo "base: $BASE ($(git rev-parse --short "$BASE")), guarded: working tree ($(git rev-parse --short HEAD)$(git diff --quiet || echo ', modified'))"
for threads in 1 2; do
    ROWS=()
    for run in $(seq 1 "$RUNS"); do
        B=$("$BASE_BIN" "$STEPS" "$WARMUP" "$threads")
        N=$("$NEW_BIN" "$STEPS" "$WARMUP" "$threads")
        echo "threads=$threads run $run: base:    $B"
        echo "threads=$threads run $run: guarded: $N"
        ROWS+=("$B|$N")
    done
    printf '%s\n' "${ROWS[@]}" | python3 -c '
import statistics, sys
def kv(s): return {k: float(v) for k, v in (t.split("=") for t in s.split() if "=" in t and not t.startswith("threads"))}
rows = [tuple(map(kv, l.strip().split("|"))) for l in sys.stdin if l.strip()]
for key in ("cpu_steps_per_s", "wall_steps_per_s"):
    b = statistics.median(r[0][key] for r in rows)
    n = statistics.median(r[1][key] for r in rows)
    ratio = statistics.median(r[1][key] / r[0][key] for r in rows)
    print("threads=%s %s: base %.1f, guarded %.1f, median ratio %.4f, overhead %.2f %%%s"
          % (sys.argv[1], key, b, n, ratio, 100 * (1 - ratio), "  (goal <= 2 %)" if key.startswith("cpu") else ""))
' "$threads"
done
