#!/usr/bin/env bash
# Train the shipped PFN from a seed, resumable: scripts/train_pfn.sh [OUT] [pfn-train flags...]
#
# Installs libtorch once (scripts/setup_libtorch.sh), builds pfn-train (feature tch), runs it in
# OUT (default runs/pfn; an existing run there is continued from its last checkpoint, so the
# same command after any interruption picks up where it stopped), then draws OUT/loss.png.
# The shipped models/tfms3-pfn-v2.ckpt came from (see models/MODEL_CARD.md):
#   scripts/train_pfn.sh runs/pfn-v2 --seed 0 --steps 6000 --linear-warm 2000 --linear-share 0.25 --ramp 2000 \
#       --warmup 300 --emsize 48 --nlayers 4 --nhead 4 --threads 1
# and the earlier v1 (models/tfms3-pfn-v1.ckpt, kept for comparison) from:
#   scripts/train_pfn.sh runs/pfn --seed 0 --steps 5000 --ramp 1500 --warmup 300 --emsize 48 --nlayers 4 --nhead 4
# For a long run: nohup scripts/train_pfn.sh runs/pfn ... > runs/pfn.out 2>&1 &
set -euo pipefail
cd "$(dirname "$0")/.."
OUT="${1:-runs/pfn}"
shift || true
LIBTORCH="$(bash scripts/setup_libtorch.sh)"
export LIBTORCH LIBTORCH_CXX11_ABI=1
CARGO_TARGET_DIR=target/tch cargo build --release --quiet -p tfms3-pfn --features tch --bin pfn-train
target/tch/release/pfn-train --out "$OUT" "$@"
if [ -x .venv/bin/python ]; then
    .venv/bin/python crates/pfn/plot_train.py "$OUT"
else
    echo "train_pfn: no .venv (run scripts/setup.sh) - loss curve not drawn"
fi
