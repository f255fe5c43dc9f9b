#!/usr/bin/env bash
# TabPFN v2 regressor benchmark: tfms3 against the official tabpfn 2.2.1 on the same CPU, at
# the same thread count, back to back in one invocation (full-size random-weight checkpoint
# in the official format, 32 context rows, 256 test rows, 15 features, defaults = 8
# members). Prints each run and a summary with the ratios of the minimum wall times.
#
#   crates/tabpfn/bench/forward/run.sh [REPEATS] [THREAD COUNTS...]     (default: 3, "1 2")
#   ROUNDS=N crates/tabpfn/bench/forward/run.sh ...                       (default 2 rounds)
#
# Creates build/venv-tabpfn (tabpfn 2.2.1 + torch from PyPI) and the 44 MB checkpoint
# build/tabpfn-full/full.ckpt when missing. Run it on a quiet machine.
set -euo pipefail
cd "$(dirname "$0")/../../../.."  # the repository root
REPEATS="${1:-3}"
shift || true
THREADS="${*:-1 2}"
ROUNDS="${ROUNDS:-2}"
VENV=build/venv-tabpfn
CKPT="$PWD/build/tabpfn-full/full.ckpt"  # absolute: cargo bench runs in crates/tabpfn
[ -x "$VENV/bin/python" ] || crates/tabpfn/tests/golden/setup.sh "$VENV" >/dev/null
[ -f "$CKPT" ] || "$VENV/bin/python" crates/tabpfn/tests/golden/model/generate.py full >/dev/null
cargo bench -q -p tabpfn-v2 --bench forward --no-run 2>/dev/null
bench() { cargo bench -q -p tabpfn-v2 --bench forward -- "$@" 2>/dev/null; }
PEAK=$(bench peak | sed -n 's/.*measured): \([0-9.]*\) GFLOP.*/\1/p')
echo "machine: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //') ($(grep -m1 '^flags' /proc/cpuinfo | tr ' ' '\n' | grep -E '^(fma|avx2|avx512f|avx512_bf16|amx_tile)$' | xargs || true)), $(nproc) cores, load $(cut -d' ' -f1-3 /proc/loadavg)"
echo "f32 FMA peak of one core at the start (measured): $PEAK GFLOP/s"
min_wall() { sed -n 's/.*wall median [0-9.]* ms, min \([0-9.]*\) ms.*/\1/p'; }
min2() { awk -v a="$1" -v b="$2" 'BEGIN { if (a == "" || b + 0 < a + 0) print b; else print a }'; }
declare -A RW OW GF
# Rounds alternate tfms3 and the official package so that a slow spell of a shared
# machine hits both; each side's minimum over all rounds is reported.
for ROUND in $(seq "$ROUNDS"); do
  for T in $THREADS; do
    R=$(bench "$CKPT" "$REPEATS" predict "$T")
    echo "$R"
    O=$(OMP_NUM_THREADS=$T OPENBLAS_NUM_THREADS=$T MKL_NUM_THREADS=$T \
        "$VENV/bin/python" crates/tabpfn/bench/forward/official.py "$CKPT" "$REPEATS" predict "$T" 2>/dev/null | tail -1)
    echo "$O"
    RW[$T]=$(min2 "${RW[$T]:-}" "$(echo "$R" | min_wall)")
    OW[$T]=$(min2 "${OW[$T]:-}" "$(echo "$O" | min_wall)")
    GF[$T]=$(echo "$R" | sed -n 's/.*; \([0-9.]*\) GFLOP,.*/\1/p')
  done
done
PEAK2=$(bench peak | sed -n 's/.*measured): \([0-9.]*\) GFLOP.*/\1/p')
echo "f32 FMA peak of one core at the end (measured): $PEAK2 GFLOP/s"
PEAK=$(awk -v a="$PEAK" -v b="$PEAK2" 'BEGIN { print (a > b ? a : b) }')
echo
echo "| threads | tfms3 (min wall) | official tabpfn (min wall) | ratio | tfms3 model GFLOP/s vs f32 peak |"
echo "|---|---|---|---|---|"
for T in $THREADS; do
  awk -v t="$T" -v r="${RW[$T]}" -v o="${OW[$T]}" -v g="${GF[$T]}" -v p="$PEAK" 'BEGIN {
    printf "| %d | %.0f ms | %.0f ms | %.2fx | %.0f GFLOP/s = %.0f%% of %d x %.0f |\n", t, r, o, o / r, g / (r / 1000), 100 * g / (r / 1000) / (p * t), t, p }'
done
