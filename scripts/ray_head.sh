#!/usr/bin/env bash
# A private Ray head on this machine, so that two grids' drivers can share its CPUs (one trial
# per core) instead of each starting a local Ray instance that assumes all cores are its own:
#   scripts/ray_head.sh start [CPUS]   # prints the address, e.g. 127.0.0.1:6390
#   scripts/run_experiment.sh docs/experiments/ant/spec.toml -- --address 127.0.0.1:6390 --only ant-tfms3-tabpfn-s4
#   scripts/run_experiment.sh docs/experiments/humanoid/spec.toml -- --address 127.0.0.1:6390 --only humanoid-td3-s0
#   scripts/ray_head.sh stop           # after both drivers have ended
# Loopback only, its own temp dir (RAY_HEAD_DIR, default /tmp/tfms3-ray-head) and ports; `stop`
# ends only the processes that name that temp dir (`ray stop` would end every Ray instance on
# the machine, a running grid's included).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
DIR="${RAY_HEAD_DIR:-/tmp/tfms3-ray-head}"
PORT="${RAY_HEAD_PORT:-6390}"
PY=.venv/bin/python
own() { pgrep -f -- "$DIR" || true; }
case "${1:-}" in
start)
    cpus="${2:-$(nproc)}"
    [[ "$cpus" =~ ^[1-9][0-9]*$ ]] || { echo "ray_head.sh: CPUS must be a positive integer, got '$cpus'" >&2; exit 2; }
    [ -x .venv/bin/ray ] || bash scripts/setup.sh >/dev/null
    if [ -n "$(own)" ]; then echo "ray_head.sh: a head with temp dir $DIR is already running (stop it first)" >&2; exit 1; fi
    mkdir -p "$DIR"
    # Every port a node binds by default is made its own, so that the head does not collide with
    # another Ray instance on this machine (a grid's local one, the cluster test's).
    fp() { "$PY" -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'; }
    .venv/bin/ray start --head --port="$PORT" --node-ip-address=127.0.0.1 --num-cpus="$cpus" \
        --temp-dir="$DIR" --disable-usage-stats --include-dashboard=false \
        --dashboard-agent-listen-port="$(fp)" --dashboard-agent-grpc-port="$(fp)" \
        --runtime-env-agent-port="$(fp)" --metrics-export-port="$(fp)" \
        --node-manager-port="$(fp)" --object-manager-port="$(fp)" > "$DIR/start.log" 2>&1 \
        || { tail -20 "$DIR/start.log" >&2; pids="$(own)"; [ -z "$pids" ] || kill -KILL $pids 2>/dev/null; exit 1; }
    echo "127.0.0.1:$PORT"
    ;;
stop)
    pids="$(own)"
    [ -n "$pids" ] || { echo "ray_head.sh: no head with temp dir $DIR"; exit 0; }
    kill -TERM $pids 2>/dev/null || true
    for _ in $(seq 30); do [ -z "$(own)" ] && exit 0; sleep 1; done
    # What outlived TERM gets KILL, until nothing names the dir: a loaded machine can take a
    # moment to reap them, and the raylet may have started a worker while the rest went down.
    for _ in $(seq 20); do
        pids="$(own)"
        [ -z "$pids" ] && exit 0
        kill -KILL $pids 2>/dev/null || true
        sleep 0.5
    done
    echo "ray_head.sh: processes naming $DIR outlived KILL: $(own | tr '\n' ' ')" >&2
    exit 1
    ;;
*)
    echo "usage: scripts/ray_head.sh start [CPUS] | stop" >&2; exit 2 ;;
esac
