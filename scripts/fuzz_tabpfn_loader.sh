#!/usr/bin/env bash
# Fuzz the TabPFN checkpoint loader for a bounded time.
#   scripts/fuzz_tabpfn_loader.sh [SECONDS]   (default 60)
# Uses cargo-fuzz (libFuzzer, coverage-guided) when `cargo fuzz` and a nightly toolchain
# are installed; otherwise runs the stable random-mutation fuzzer
# (tests/tabpfn_loader_fuzz.rs) for SECONDS. Exit status is non-zero on a crash.
set -euo pipefail
cd "$(dirname "$0")/.."
SECS="${1:-60}"
if cargo fuzz --version >/dev/null 2>&1 && rustup toolchain list 2>/dev/null | grep -q nightly; then
  mkdir -p fuzz/corpus/tabpfn_loader
  cp tests/data/tabpfn/tiny.ckpt fuzz/corpus/tabpfn_loader/ 2>/dev/null || true
  cd fuzz
  exec cargo +nightly fuzz run tabpfn_loader corpus/tabpfn_loader -- -max_total_time="$SECS" -rss_limit_mb=2048
else
  echo "cargo-fuzz not available: running the stable mutation fuzzer for ${SECS}s" >&2
  # Test profile (not --release): keeps integer-overflow checks on, so overflows panic.
  TABPFN_FUZZ_SECONDS="$SECS" exec cargo test --test tabpfn_loader_fuzz -- --nocapture
fi
