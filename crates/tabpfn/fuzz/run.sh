#!/usr/bin/env bash
# Fuzz the TabPFN checkpoint loader (fuzz/fuzz_targets/tabpfn_loader.rs) for a bounded time.
#   crates/tabpfn/fuzz/run.sh [SECONDS]   (default 60; paths below are relative to crates/tabpfn)
# Exit status is non-zero on a crash (the crashing input is saved under fuzz/artifacts/).
#
# 1. cargo-fuzz with a nightly toolchain, when installed: libFuzzer + AddressSanitizer.
# 2. Otherwise, on stable Rust with a C++ compiler: the same libFuzzer target built with
#    the flags cargo-fuzz uses for its coverage instrumentation (sancov; no ASan, which
#    needs nightly), plus overflow checks and debug assertions, so overflows and failed
#    internal checks crash. Coverage-guided, seeded with the committed tiny checkpoint.
# 3. Otherwise: the stable random-mutation fuzzer tests/tabpfn_loader_fuzz.rs.
set -euo pipefail
cd "$(dirname "$0")/.."  # crates/tabpfn
SECS="${1:-60}"
CORPUS=fuzz/corpus/tabpfn_loader
mkdir -p "$CORPUS" fuzz/artifacts
cp tests/golden/model/tiny.ckpt "$CORPUS/seed_tiny.ckpt"
if cargo fuzz --version >/dev/null 2>&1 && rustup toolchain list 2>/dev/null | grep -q nightly; then
  cd fuzz
  exec cargo +nightly fuzz run tabpfn_loader corpus/tabpfn_loader -- -max_total_time="$SECS" -rss_limit_mb=2048
fi
if command -v c++ >/dev/null 2>&1; then
  HOST=$(rustc -vV | sed -n 's/^host: //p')
  # --target keeps these flags off build scripts and proc macros (as cargo-fuzz does).
  RUSTFLAGS="-Cpasses=sancov-module -Cllvm-args=-sanitizer-coverage-level=4 \
-Cllvm-args=-sanitizer-coverage-inline-8bit-counters -Cllvm-args=-sanitizer-coverage-pc-table \
-Cllvm-args=-sanitizer-coverage-trace-compares --cfg fuzzing -Coverflow-checks -Cdebug-assertions" \
    CARGO_TARGET_DIR="$PWD/../../target/fuzz" \
    cargo build --quiet --release --manifest-path fuzz/Cargo.toml --target "$HOST" --bin tabpfn_loader
  echo "fuzzing the TabPFN loader with libFuzzer (stable, coverage-guided) for ${SECS}s" >&2
  # libFuzzer's progress lines go to fuzz/artifacts/libfuzzer.log; its summary (or the
  # crash report) is printed.
  rc=0
  "../../target/fuzz/$HOST/release/tabpfn_loader" "$CORPUS" -max_total_time="$SECS" -rss_limit_mb=2048 \
    -max_len=400000 -artifact_prefix=fuzz/artifacts/ -print_final_stats=1 2> fuzz/artifacts/libfuzzer.log || rc=$?
  grep -vE '^#[0-9]+' fuzz/artifacts/libfuzzer.log | tail -n 40
  grep -E '^#[0-9]+' fuzz/artifacts/libfuzzer.log | tail -n 1
  exit "$rc"
fi
echo "no C++ compiler for libFuzzer: running the stable mutation fuzzer for ${SECS}s" >&2
# Test profile (not --release): keeps integer-overflow checks on, so overflows panic.
TABPFN_FUZZ_SECONDS="$SECS" exec cargo test -p tabpfn-v2 --test tabpfn_loader_fuzz -- --nocapture
