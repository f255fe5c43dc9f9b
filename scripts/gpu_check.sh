#!/usr/bin/env bash
# scripts/gpu_check.sh [OUT_DIR]: the GPU checks of the tch backend, at most 10 minutes.
#   1. the card (nvidia-smi) into OUT_DIR/gpu.txt;
#   2. the CUDA parity tests (ignored everywhere else, so they never count as passed there)
#      into OUT_DIR/parity.txt;
#   3. the timing of the default 8-member predict (32 context rows, 256 candidates, 15
#      features) on cuda next to the pure-Rust cpu forward, into OUT_DIR/bench.txt. One
#      round's screening is 16 fits + predicts of this size; the fit is the pure-Rust
#      preprocessing on the CPU whatever the device.
# The figures go to bench/RESULTS.md with the card's name. Exit status: 0 all passed, 1 a
# check failed, 2 this machine cannot run them (no GPU, no libtorch).
#
# libtorch: $LIBTORCH if set, else scripts/setup_libtorch.sh in `py` mode (the CUDA
# libraries; needs PyPI, or a machine where ~/.cache/tfms3/torch-venv already exists).
set -uo pipefail
cd "$(dirname "$0")/.."
OUT="${1:-${OUT:-build/gpu_check}}"
mkdir -p "$OUT"
if ! nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader > "$OUT/gpu.txt" 2>&1; then
  echo "gpu_check: nvidia-smi failed: no usable NVIDIA GPU here ($(head -1 "$OUT/gpu.txt"))" >&2
  exit 2
fi
echo "gpu_check: $(cat "$OUT/gpu.txt")"
if [ -z "${LIBTORCH:-}" ]; then
  if ! LIBTORCH="$(bash scripts/setup_libtorch.sh "" py)"; then
    echo "gpu_check: no libtorch (set LIBTORCH to a torch 2.15.0 install with its CUDA libraries)" >&2
    exit 2
  fi
fi
export LIBTORCH LIBTORCH_CXX11_ABI=1 TCH_LINK_CUDA=1 CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-target/tch-cuda}"
CKPT="$PWD/build/tabpfn-full/full.ckpt"
if [ ! -f "$CKPT" ]; then
  PY="$(dirname "$LIBTORCH")/../../../bin/python"
  "$PY" crates/tabpfn/tests/golden/model/generate.py full >/dev/null || { echo "gpu_check: cannot make $CKPT" >&2; exit 2; }
fi
status=0
# Only the CUDA tests: they are the ignored ones of tch_parity.
timeout 360 cargo test --release -p tabpfn-v2 --features tch --test tch_parity -- --ignored 2>&1 | tee "$OUT/parity.txt" | tail -5
[ "${PIPESTATUS[0]}" -eq 0 ] || status=1
{
  echo "== 8-member predict: tch on cuda next to the pure-Rust forward"
  timeout 200 cargo bench -q -p tabpfn-v2 --features tch --bench forward -- "$CKPT" 5 tch cuda
} 2>&1 | tee "$OUT/bench.txt" | tail -12
[ "${PIPESTATUS[0]}" -eq 0 ] || status=1
exit $status
