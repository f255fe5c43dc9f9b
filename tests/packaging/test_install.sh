#!/usr/bin/env bash
# Consumers of an installed tfms3 tree (make test-install, issue 17 item 2): the layout
# (versioned .so with its SONAME and symlinks, stripped libraries, the CLIs), then
# tests/c/test_core.c built and run three ways: plain pkg-config (shared), pkg-config
# --static (archive), and CMake find_package(tfms3) with both imported targets.
#   tests/packaging/test_install.sh PREFIX BUILD_DIR
set -euo pipefail
PREFIX="$(cd "$1" && pwd)"
OUT="$(mkdir -p "$2/install-consumers" && cd "$2/install-consumers" && pwd)"
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
CC="${CC:-cc}"
VERSION="$(sed -n 's/^version = "\(.*\)"/\1/p' "$ROOT/Cargo.toml" | head -1)"
SONAME="libtfms3.so.${VERSION%%.*}"
LIB="$PREFIX/lib"
fail() { echo "test-install: FAIL: $*" >&2; exit 1; }
needed() { readelf -d "$1" | sed -n 's/.*(NEEDED).*\[\(.*\)\]/\1/p'; }

# ---- layout ----
[ -f "$LIB/libtfms3.so.$VERSION" ] && [ ! -L "$LIB/libtfms3.so.$VERSION" ] || fail "no file $LIB/libtfms3.so.$VERSION"
[ "$(readlink "$LIB/$SONAME")" = "libtfms3.so.$VERSION" ] || fail "$SONAME is not a link to libtfms3.so.$VERSION"
[ "$(readlink "$LIB/libtfms3.so")" = "$SONAME" ] || fail "libtfms3.so is not a link to $SONAME"
readelf -d "$LIB/libtfms3.so.$VERSION" | grep -q "Library soname: \[$SONAME\]" || fail "libtfms3.so.$VERSION has no SONAME $SONAME"
for f in "$LIB/libtfms3.so.$VERSION" "$LIB/libtfms3.a" "$PREFIX/bin/tfms3" "$PREFIX/bin/tfms3-mujoco"; do
    [ -f "$f" ] || fail "$f not installed"
    # readelf on an archive prints every member's sections.
    if readelf -S -W "$f" 2>/dev/null | grep -q '\.debug_info'; then fail "$f is not stripped (.debug_info)"; fi
done
"$PREFIX/bin/tfms3" config-keys | grep -q '^| `seed`' || fail "installed tfms3 config-keys does not list the keys"
"$PREFIX/bin/tfms3-mujoco" --help | grep -q 'usage: tfms3-mujoco' || fail "installed tfms3-mujoco --help"
echo "test-install: layout ok: $SONAME -> libtfms3.so.$VERSION ($(du -k "$LIB/libtfms3.so.$VERSION" | cut -f1) kB)," \
     "libtfms3.a ($(du -k "$LIB/libtfms3.a" | cut -f1) kB), bin/tfms3, bin/tfms3-mujoco, stripped"

# ---- pkg-config ----
export PKG_CONFIG_PATH="$LIB/pkgconfig"
[ "$(pkg-config --modversion tfms3)" = "$VERSION" ] || fail "pkg-config --modversion tfms3"
# -lm: test_core.c itself calls sin/fabs; the rpath lets the shared build run from this tree.
# shellcheck disable=SC2046
"$CC" -std=c11 -O2 "$ROOT/tests/c/test_core.c" -I"$ROOT/envs" $(pkg-config --cflags --libs tfms3) -lm \
    -Wl,-rpath,"$LIB" -o "$OUT/test_core_pc_shared"
needed "$OUT/test_core_pc_shared" | grep -qx "$SONAME" || fail "pkg-config --libs: no NEEDED $SONAME (not the shared library)"
# shellcheck disable=SC2046
"$CC" -std=c11 -O2 "$ROOT/tests/c/test_core.c" -I"$ROOT/envs" $(pkg-config --cflags --libs --static tfms3) \
    -o "$OUT/test_core_pc_static"
if needed "$OUT/test_core_pc_static" | grep -q libtfms3; then fail "pkg-config --static: linked against libtfms3.so, not the archive"; fi

# ---- CMake ----
rm -rf "$OUT/cmake"
cmake -S "$ROOT/tests/cmake" -B "$OUT/cmake" -DCMAKE_PREFIX_PATH="$PREFIX" -DTFMS3_SOURCE_DIR="$ROOT" \
    -DCMAKE_BUILD_TYPE=Release -DCMAKE_C_COMPILER="$CC" >"$OUT/cmake.log" 2>&1 \
  || { cat "$OUT/cmake.log"; fail "cmake configure (find_package(tfms3))"; }
cmake --build "$OUT/cmake" >>"$OUT/cmake.log" 2>&1 || { tail -30 "$OUT/cmake.log"; fail "cmake build"; }
needed "$OUT/cmake/test_core_cmake_shared" | grep -qx "$SONAME" || fail "tfms3::tfms3: no NEEDED $SONAME"
if needed "$OUT/cmake/test_core_cmake_static" | grep -q libtfms3; then fail "tfms3::tfms3_static linked the .so"; fi
# A version this package does not satisfy (0.x: another minor) must be refused.
mkdir -p "$OUT/cmake-badver" && printf 'cmake_minimum_required(VERSION 3.16)\nproject(v C)\nfind_package(tfms3 0.99 CONFIG REQUIRED)\n' \
    >"$OUT/cmake-badver/CMakeLists.txt"
if cmake -S "$OUT/cmake-badver" -B "$OUT/cmake-badver/b" -DCMAKE_PREFIX_PATH="$PREFIX" >/dev/null 2>&1; then
    fail "find_package(tfms3 0.99) accepted version $VERSION"
fi

for exe in test_core_pc_shared test_core_pc_static cmake/test_core_cmake_shared cmake/test_core_cmake_static; do
    line="$("$OUT/$exe" | tail -1)" || fail "$exe: $line"
    echo "test-install: $(basename "$exe"): $line"
done
