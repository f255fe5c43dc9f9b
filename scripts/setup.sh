#!/usr/bin/env bash
# Idempotent project setup (run as root; no stdin; CI-safe).
#  1. Debian's libmujoco-dev (MuJoCo 2.2.2 C headers + libmujoco.so) and cmake, installed only if missing.
#  2. The project venv .venv with scripts/requirements.txt (re-installed only when that file changes).
#  3. Gymnasium's MuJoCo XML assets copied into build/assets/ (git-ignored).
#  4. The clippy component of the Rust toolchain (`make clippy`), added only if missing.
# A second run only checks stamps and takes about a second.
set -euo pipefail
export DEBIAN_FRONTEND=noninteractive
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
BUILD="${BUILD:-build}"
log() { echo "setup: $*"; }

# 1. libmujoco-dev (MuJoCo 2.2.2 on Debian bookworm)
SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo -n"
APT_UPDATED=""
apt_install() {
    [ -n "$APT_UPDATED" ] || { $SUDO apt-get update -qq >/dev/null; APT_UPDATED=1; }
    $SUDO apt-get install -y -qq --no-install-recommends "$@" >/dev/null
}
if ! dpkg -s libmujoco-dev >/dev/null 2>&1 || [ ! -f /usr/include/mujoco/mujoco.h ]; then
    log "installing libmujoco-dev"
    apt_install libmujoco-dev
fi

# CMake: `make test-install` builds a consumer with find_package(tfms3) against the installed tree.
if ! dpkg -s cmake >/dev/null 2>&1; then
    log "installing cmake"
    apt_install cmake
fi

# 2. .venv
REQ=scripts/requirements.txt
STAMP=.venv/.tfms3-requirements.sha256
want="$(sha256sum "$REQ" | cut -d' ' -f1)"
if [ ! -x .venv/bin/python ]; then
    log "creating .venv"
    if ! python3 -m venv .venv >/dev/null 2>&1; then
        # Debian's python3 needs python3-venv for ensurepip
        rm -rf .venv
        apt_install python3-venv
        python3 -m venv .venv
    fi
fi
if [ "$(cat "$STAMP" 2>/dev/null || true)" != "$want" ]; then
    log "pip install -r $REQ"
    .venv/bin/python -m pip install -q --disable-pip-version-check -r "$REQ"
    echo "$want" > "$STAMP"
fi

# 3. gymnasium's MuJoCo assets -> $BUILD/assets
ASSET_STAMP="$BUILD/assets/.stamp"
if [ ! -f "$ASSET_STAMP" ] || [ "$ASSET_STAMP" -ot "$STAMP" ]; then
    src="$(.venv/bin/python -c 'import gymnasium, os; print(os.path.join(os.path.dirname(gymnasium.__file__), "envs", "mujoco", "assets"))')"
    mkdir -p "$BUILD/assets"
    cp "$src"/*.xml "$BUILD/assets/"
    touch "$ASSET_STAMP"
    log "copied $(ls "$src"/*.xml | wc -l) XML assets to $BUILD/assets"
fi
# 4. clippy (`make test` runs `make clippy`)
if ! cargo clippy --version >/dev/null 2>&1; then
    log "rustup component add clippy"
    rustup component add clippy
fi
log "ok"
