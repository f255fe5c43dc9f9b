#!/usr/bin/env bash
# Run (or resume) an experiment grid in the background, resumable after any interruption:
#   scripts/run_experiment.sh docs/experiments/halfcheetah/spec.toml [driver args...]
# Builds the library and tfms3-mujoco, then freezes a copy of both in runs/<name>/bin/ (kept
# across resumes, with the commit it was built from in BUILD.txt), so that rebuilding the
# checkout while the grid runs changes nothing in it. The driver's output goes to
# runs/<name>/driver.log; `python -m tfms3.experiments status SPEC` says where it stands.
# NICE (default 10) lowers the grid's priority so that builds and tests on the same cores
# stay responsive.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
spec="${1:?usage: scripts/run_experiment.sh SPEC.toml [driver args...]}"; shift
bash scripts/setup.sh >/dev/null
make --no-print-directory lib tfms3-mujoco >/dev/null
name="$(.venv/bin/python -c 'import sys, tomllib; print(tomllib.load(open(sys.argv[1], "rb"))["name"])' "$spec")"
run="runs/$name"
mkdir -p "$run/bin"
if [ ! -x "$run/bin/tfms3-mujoco" ]; then
    cp build/tfms3-mujoco target/release/libtfms3.so "$run/bin/"
    { echo "commit $(git rev-parse HEAD)$(git diff --quiet HEAD -- src crates examples_c envs || echo ' (+ local changes)')";
      date -u '+built %Y-%m-%dT%H:%M:%SZ'; sha256sum "$run/bin/tfms3-mujoco"; } > "$run/bin/BUILD.txt"
fi
echo "experiment $name: $run (driver log $run/driver.log)"
TFMS3_LIB="$ROOT/$run/bin/libtfms3.so" PYTHONPATH="$ROOT/bindings/python" nohup nice -n "${NICE:-10}" \
    .venv/bin/python -m tfms3.experiments run "$spec" --out "$run" --host "$run/bin/tfms3-mujoco" "$@" \
    >> "$run/driver.log" 2>&1 < /dev/null &
echo "driver pid $!"
