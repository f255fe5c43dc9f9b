#!/usr/bin/env bash
# Run (or resume) experiment grids in the background, resumable after any interruption:
#   scripts/run_experiment.sh SPEC.toml [SPEC.toml ...] [-- driver args...]
# e.g. scripts/run_experiment.sh docs/experiments/halfcheetah/spec.toml -- --num-cpus 2
# Several specs run one after another. Builds the library and tfms3-mujoco, then freezes a
# copy of both per grid in runs/<name>/bin/ (kept across resumes, with the commit it was built
# from in BUILD.txt), so that rebuilding the checkout while a grid runs changes nothing in it.
# The driver's output goes to runs/driver.log; `python -m tfms3.experiments status SPEC` says
# where a grid stands. Stop it with `pkill -TERM -f "tfms3.experiments run"`: the hosts end
# their episodes and checkpoint, and the queue stops; the same command resumes it.
# Finished trials archived in the spec's trials/ folder (`python -m tfms3.experiments archive
# SPEC`, committed) are restored by the driver and skipped, so a grid continues on a new machine.
# NICE (default 10) lowers the grid's priority so that builds and tests on the same cores
# stay responsive.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
specs=()
while [ $# -gt 0 ] && [ "$1" != "--" ]; do specs+=("$1"); shift; done
[ "${1:-}" = "--" ] && shift
[ ${#specs[@]} -gt 0 ] || { echo "usage: scripts/run_experiment.sh SPEC.toml [SPEC.toml ...] [-- driver args...]" >&2; exit 2; }
bash scripts/setup.sh >/dev/null
make --no-print-directory lib tfms3-mujoco >/dev/null
# One driver process runs the grids in order, each with its own frozen host (its --host).
q() { printf '%q ' "$@"; }
extra=""
[ $# -gt 0 ] && extra="$(q "$@")"
cmd=""
for spec in "${specs[@]}"; do
    name="$(.venv/bin/python -c 'import sys, tomllib; print(tomllib.load(open(sys.argv[1], "rb"))["name"])' "$spec")"
    run="runs/$name"
    mkdir -p "$run/bin"
    # A grid whose finished trials are archived next to its spec (python -m tfms3.experiments
    # archive) continues on the commit they ran on: built here in a git worktree when that is not
    # the checkout's own, so one grid is one program on every machine.
    pinned=""
    pin_file="$(dirname "$spec")/trials/BUILD.txt"
    [ -f "$pin_file" ] && pinned="$(sed -n '1s/^commit \([0-9a-f]\{40\}\)$/\1/p' "$pin_file")"
    if [ ! -x "$run/bin/tfms3-mujoco" ]; then
        if [ -n "$pinned" ] && { [ "$pinned" != "$(git rev-parse HEAD)" ] || ! git diff --quiet HEAD -- src crates examples_c envs; }; then
            src="$run/src"
            [ -d "$src" ] || git worktree add -q --detach "$src" "$pinned"
            echo "experiment $name: building the archived trials' commit ${pinned:0:12} in $src (a few minutes)"
            make --no-print-directory -C "$src" lib tfms3-mujoco >/dev/null
            cp "$src/build/tfms3-mujoco" "$src/target/release/libtfms3.so" "$run/bin/"
            commit="$pinned"
        else
            cp build/tfms3-mujoco target/release/libtfms3.so "$run/bin/"
            commit="$(git rev-parse HEAD)$(git diff --quiet HEAD -- src crates examples_c envs || echo ' (+ local changes)')"
        fi
        { echo "commit $commit"; date -u '+built %Y-%m-%dT%H:%M:%SZ'; sha256sum "$run/bin/tfms3-mujoco"; } > "$run/bin/BUILD.txt"
    fi
    # The driver's own copy of the current library (the Python bindings check its layout; the
    # frozen one in bin/ may be older): only the host binary must stay the grid's own.
    cp target/release/libtfms3.so "$run/bin/driver-libtfms3.so.tmp" && mv "$run/bin/driver-libtfms3.so.tmp" "$run/bin/driver-libtfms3.so"
    cmd+="TFMS3_LIB=$(q "$ROOT/$run/bin/driver-libtfms3.so") PYTHONPATH=$(q "$ROOT/bindings/python") \
nice -n ${NICE:-10} .venv/bin/python -m tfms3.experiments run $(q "$spec") --out $(q "$run") --host $(q "$run/bin/tfms3-mujoco") $extra; rc=\$?; [ \$rc -eq 130 ] && exit 130; "
    echo "experiment $name: $run"
done
mkdir -p runs
nohup bash -c "$cmd" >> runs/driver.log 2>&1 < /dev/null &
echo "driver pid $! (log runs/driver.log)"
