#!/usr/bin/env bash
# The Python wheel as a user gets it (issue 17, item 1): build the platform wheel of
# bindings/python (setuptools-rust compiles libtfms3.so from the Rust crate and bundles it),
# install it into a fresh venv, and train a small TD3 agent from a folder outside the
# checkout with no TFMS3_LIB / TFMS3_PREFIX set: the package must find its own library.
#
# CARGO_TARGET_DIR defaults to target/wheel so that reruns are incremental and never touch
# the target/release libraries the other tests link. PyPI access is needed for the build
# requirements (setuptools, setuptools-rust) and numpy; pip's cache makes reruns quick.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
WORK="${WHEEL_TEST_DIR:-$ROOT/build/wheel-test}"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$ROOT/target/wheel}"
PY="${PYTHON:-python3}"
fail() { echo "test-wheel: FAIL: $*" >&2; exit 1; }

# A fresh venv every run: what a new user has.
rm -rf "$WORK" && mkdir -p "$WORK/dist" "$WORK/outside"
"$PY" -m venv "$WORK/venv"
VPY="$WORK/venv/bin/python"
PIP=("$VPY" -m pip -q --disable-pip-version-check)

t0=$SECONDS
"${PIP[@]}" wheel --no-deps -w "$WORK/dist" "$ROOT/bindings/python" >"$WORK/build.log" 2>&1 \
  || { tail -40 "$WORK/build.log"; fail "wheel build failed (log: $WORK/build.log)"; }
shopt -s nullglob
wheels=("$WORK"/dist/tfms3-*.whl)
[ ${#wheels[@]} -eq 1 ] || fail "expected one wheel in $WORK/dist, found ${#wheels[@]}"
whl="${wheels[0]}"
echo "test-wheel: built $(basename "$whl") ($(du -k "$whl" | cut -f1) kB) in $((SECONDS - t0)) s"
# A platform wheel for any Python 3 (ctypes, no CPython ABI), not py3-none-any.
[[ "$(basename "$whl")" =~ ^tfms3-[0-9.]+-py3-none-linux_[a-z0-9_]+\.whl$ ]] \
  || fail "wheel tag is not py3-none-linux_*: $(basename "$whl")"

"${PIP[@]}" install "$whl" >"$WORK/install.log" 2>&1 \
  || { tail -20 "$WORK/install.log"; fail "pip install of the wheel failed"; }

# From outside the checkout: neither the repository's target/release nor its sources are
# visible, and the environment names no library.
cd "$WORK/outside"
env -u TFMS3_LIB -u TFMS3_PREFIX -u PYTHONPATH "$VPY" - "$WORK/venv" <<'PYEOF'
import importlib.metadata as md
import os
import subprocess
import sys

import numpy as np
import tfms3

venv = os.path.realpath(sys.argv[1])
pkg_dir = os.path.dirname(os.path.realpath(tfms3.__file__))
assert pkg_dir.startswith(venv), f"tfms3 imported from {pkg_dir}, not from the venv {venv}"


class PointMass:
    """1-D point mass: obs (x, v), force in [-1, 1], reward -x^2, 50-step episodes."""

    def reset(self, seed):
        self.rng = np.random.default_rng(seed)
        self.x, self.v, self.t = self.rng.uniform(-1, 1), 0.0, 0
        return np.array([self.x, self.v])

    def step(self, a):
        self.v = 0.9 * self.v + 0.1 * float(a[0])
        self.x += 0.1 * self.v
        self.t += 1
        return np.array([self.x, self.v]), -self.x * self.x, False, self.t >= 50


steps = 400
with tfms3.Agent(2, 1, -1.0, 1.0, seed=0, variant="td3", hidden_sizes=(16, 16),
                 start_steps=100, batch_size=32, buffer_size=10000) as agent:
    assert agent.train(PointMass(), steps) is True
    st = agent.stats
    mean, _ = agent.evaluate(PointMass(), episodes=2, seed=7)

lib = os.path.realpath(tfms3.library_path())
assert lib == os.path.join(pkg_dir, "libtfms3.so"), f"loaded {lib}, not the bundled library"
assert st.env_steps == steps, st
assert st.episodes == steps // 50, st
assert st.updates == steps - 100 and st.actor_updates > 0, st
assert np.isfinite(mean), mean

# The bundled library: versioned SONAME, no DWARF (stripped by the build).
dyn = subprocess.run(["readelf", "-d", lib], capture_output=True, text=True, check=True).stdout
assert "Library soname: [libtfms3.so.0]" in dyn, dyn
sections = subprocess.run(["readelf", "-S", "-W", lib], capture_output=True, text=True, check=True).stdout
assert ".debug_info" not in sections, "bundled libtfms3.so still has debug info"

# The gym extra pulls gymnasium with its MuJoCo dependencies.
reqs = md.requires("tfms3") or []
assert any(r.replace(" ", "").startswith("gymnasium[mujoco]") and 'extra=="gym"' in r.replace(" ", "")
           for r in reqs), reqs
# A missing extra names the extra to install (this venv has numpy only).
import tfms3.plot
try:
    tfms3.plot.plot_runs([], "curves.png")
except ImportError as e:
    assert "pip install 'tfms3[plot]'" in str(e), e
else:
    raise AssertionError("tfms3.plot.plot_runs without matplotlib did not raise ImportError")
print(f"test-wheel: trained {st.env_steps} steps ({st.updates} updates, {st.episodes} episodes, "
      f"eval {mean:.2f}) with {lib} ({os.path.getsize(lib) // 1024} kB)")
PYEOF

# TFMS3_LIB stays an override: a path that does not exist is an error, not a fallback.
if env -u TFMS3_PREFIX TFMS3_LIB=/nonexistent/libtfms3.so "$VPY" -c \
    'import tfms3; tfms3.load_library()' >"$WORK/override.log" 2>&1; then
  fail "TFMS3_LIB=/nonexistent did not fail: the override is ignored"
fi
grep -q "/nonexistent/libtfms3.so (no such file)" "$WORK/override.log" \
  || { cat "$WORK/override.log"; fail "the error does not name TFMS3_LIB's path"; }
echo "test-wheel: ok ($((SECONDS - t0)) s)"
