#!/usr/bin/env bash
# Fuzz the tfms3 checkpoint loader (fuzz/fuzz_targets/checkpoint_loader.rs) for a bounded time:
#   fuzz/run.sh [SECONDS] (default 60). Non-zero exit on a crash (input saved in fuzz/artifacts/).
# Stable Rust with libFuzzer's sancov coverage, overflow checks and debug assertions (as
# crates/tabpfn/fuzz/run.sh); seeded with small valid checkpoints written by
# fuzz/seeds/make_seeds.py (committed: fuzz/seeds/*.tfms3).
set -euo pipefail
cd "$(dirname "$0")"
SECS="${1:-60}"
CORPUS=corpus/checkpoint_loader
mkdir -p "$CORPUS" artifacts
cp seeds/*.tfms3 "$CORPUS/"
HOST=$(rustc -vV | sed -n 's/^host: //p')
RUSTFLAGS="-Cpasses=sancov-module -Cllvm-args=-sanitizer-coverage-level=4 \
-Cllvm-args=-sanitizer-coverage-inline-8bit-counters -Cllvm-args=-sanitizer-coverage-pc-table \
-Cllvm-args=-sanitizer-coverage-trace-compares --cfg fuzzing -Coverflow-checks -Cdebug-assertions" \
  CARGO_TARGET_DIR="$PWD/../target/fuzz" \
  cargo build --quiet --release --manifest-path Cargo.toml --target "$HOST" --bin checkpoint_loader
echo "fuzzing the tfms3 checkpoint loader with libFuzzer (stable, coverage-guided) for ${SECS}s" >&2
rc=0
"../target/fuzz/$HOST/release/checkpoint_loader" "$CORPUS" -max_total_time="$SECS" -rss_limit_mb=2048 \
  -max_len=200000 -artifact_prefix=artifacts/ -print_final_stats=1 2> artifacts/libfuzzer.log || rc=$?
grep -vE '^#[0-9]+' artifacts/libfuzzer.log | tail -n 40
grep -E '^#[0-9]+' artifacts/libfuzzer.log | tail -n 1
exit "$rc"
