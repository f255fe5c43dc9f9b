# tfms3: build, test, install. `make help` lists the targets.
SHELL := /bin/bash
PREFIX ?= /usr/local
BUILD ?= build
CC ?= cc
CXX ?= c++
CARGO ?= cargo
VENV ?= .venv
PY := $(VENV)/bin/python
LIBDIR := target/release
STATICLIB := $(LIBDIR)/libtfms3.a
SHAREDLIB := $(LIBDIR)/libtfms3.so
# System libraries a Rust staticlib needs on Linux (`cargo rustc -- --print native-static-libs`).
NATIVE_LIBS := -lgcc_s -lutil -lrt -lpthread -lm -ldl -lc
CFLAGS ?= -O2 -g -Wall -Wextra -Werror=implicit-function-declaration
VERSION := $(shell sed -n 's/^version = "\(.*\)"/\1/p' Cargo.toml | head -1)
VERSION_MAJOR := $(word 1,$(subst ., ,$(VERSION)))
VERSION_MINOR := $(word 2,$(subst ., ,$(VERSION)))
# build.rs links the cdylib with this SONAME (-Wl,-soname); install names the file
# libtfms3.so.$(VERSION) with the links $(SONAME) and libtfms3.so.
SONAME := libtfms3.so.$(VERSION_MAJOR)
CLI := $(LIBDIR)/tfms3

.PHONY: all lib header check-header clippy fuzz-loader fuzz-long soak test-tch test test-all main-run test-rust test-c test-cpp test-install install uninstall clean help setup main test-wheel

# Sections: MuJoCo C hosts + training CLI, Python bindings, FMUs.
include make/envs.mk
include make/python.mk
include make/fmu.mk
# The Python wheel (make test-wheel).
include make/packaging.mk

all: lib

help:
	@echo "make lib           build target/release/libtfms3.{a,so}"
	@echo "make header        regenerate include/tfms3.h (cbindgen) and bindings/python/tfms3/_structs.py"
	@echo "make check-header  fail if include/tfms3.h or _structs.py is stale"
	@echo "make clippy        cargo clippy of the workspace, every target, warnings (missing docs included) as errors"
	@echo "make test          every test (Rust, C, C++, envs, Python, FMU)"
	@echo "make main          the README's main job (short TFM-S3 training run + plot)"
	@echo "make fmu           build/fmu/TFMS3Controller.fmu and the plant FMUs; make test-fmu"
	@echo "make test-envs-all MuJoCo conformance (2.2.2, wheel, ASan+UBSan); make test-python"
	@echo "make test-tch      the libtorch backend (feature tch): installs libtorch once, parity + interop tests"
	@echo "make install PREFIX=/usr/local  header, libs (stripped), pkg-config + CMake files, CLIs"
	@echo "make test-install  pkg-config (shared, --static) and CMake consumers of an installed tree"
	@echo "make test-wheel    build the Python wheel, install it in a fresh venv, train from outside"
	@echo "make fuzz-long     both loader fuzzers for FUZZ_LONG_SECONDS each (counts for bench/RESULTS.md)"
	@echo "make soak          SOAK_SECONDS of kill -9 and NaN/huge injections; byte-identical resume, no temp files, flat RSS"

lib: $(STATICLIB)

$(STATICLIB) $(SHAREDLIB): $(shell find src crates/tabpfn/src -name '*.rs') Cargo.toml crates/tabpfn/Cargo.toml build.rs
	$(CARGO) build --release --lib
	@touch $(STATICLIB)

# The Python bindings' ctypes structs are generated from the header (stdlib-only script, so no
# venv is needed here); check-header fails when either is stale.
PYTHON3 ?= python3
GEN_STRUCTS := $(PYTHON3) bindings/python/gen_structs.py

# The header is a dev step (crates/header runs cbindgen on src/ffi), not part of the build:
# consumers of the crate never run cbindgen. Always regenerated (phony: a second run is an
# up-to-date `cargo run`, well under a second), so the check never compares a stale copy.
.PHONY: $(LIBDIR)/tfms3.h
GEN_HEADER := $(CARGO) run --quiet -p tfms3-header --
$(LIBDIR)/tfms3.h: $(wildcard src/ffi/*.rs) cbindgen.toml crates/header/src/main.rs crates/header/Cargo.toml
	@mkdir -p $(LIBDIR)
	$(GEN_HEADER) $@

header: $(LIBDIR)/tfms3.h
	cp $(LIBDIR)/tfms3.h include/tfms3.h
	$(GEN_STRUCTS)

check-header: $(LIBDIR)/tfms3.h
	@if ! cmp -s $(LIBDIR)/tfms3.h include/tfms3.h; then \
	  echo "include/tfms3.h is stale: run 'make header' and commit it"; \
	  diff -u include/tfms3.h $(LIBDIR)/tfms3.h | head -40; exit 1; \
	else echo "include/tfms3.h is up to date"; fi
	@$(GEN_STRUCTS) --check
	@v=$$(sed -n 's/^#define TFMS3_VERSION_\(MAJOR\|MINOR\|PATCH\) \([0-9][0-9]*\)$$/\2/p' include/tfms3.h | paste -sd.); \
	if [ "$$v" != "$(VERSION)" ]; then \
	  echo "include/tfms3.h: TFMS3_VERSION_* say '$$v', Cargo.toml $(VERSION): update after_includes in cbindgen.toml"; exit 1; fi
	@bad=$$(grep -nE '^#define [A-Za-z_]+|^typedef .* [A-Za-z_]+;$$|^typedef struct [A-Za-z_]+ ' include/tfms3.h \
	  | grep -vE '#define (TFMS3_|tfms3_)|typedef struct tfms3_|typedef .* tfms3_[a-z_]+;$$'); \
	if [ -n "$$bad" ]; then echo "include/tfms3.h exports names outside tfms3_/TFMS3_ (exclude them in cbindgen.toml):"; \
	  echo "$$bad"; exit 1; fi

# ---- tests -------------------------------------------------------------------------
test-rust:
	$(CARGO) test --release
	@# The TabPFN forward once more on the AVX2 path (an AVX-512 CI machine would otherwise
	@# test only its own; the unit tests compare every path bit for bit as well).
	TABPFN_SIMD=avx2 $(CARGO) test --release --test tabpfn_model --test tabpfn_regressor

$(BUILD)/test_core: tests/c/test_core.c envs/point_mass.h include/tfms3.h $(STATICLIB)
	@mkdir -p $(BUILD)
	$(CC) -std=c11 $(CFLAGS) -Iinclude -Ienvs -Itests/c $< $(STATICLIB) $(NATIVE_LIBS) -o $@

$(BUILD)/test_link_cpp: tests/cpp/test_link.cpp envs/point_mass.h include/tfms3.h $(STATICLIB)
	@mkdir -p $(BUILD)
	$(CXX) -std=c++17 -O2 -Wall -Wextra -Werror -Iinclude -Ienvs $< $(STATICLIB) $(NATIVE_LIBS) -o $@

$(BUILD)/test_stream: tests/c/test_stream.c envs/point_mass.h include/tfms3.h $(STATICLIB)
	@mkdir -p $(BUILD)
	$(CC) -std=c11 $(CFLAGS) -D_POSIX_C_SOURCE=200809L -Iinclude -Ienvs -Itests/c $< $(STATICLIB) $(NATIVE_LIBS) -o $@

$(BUILD)/test_threads: tests/c/test_threads.c envs/point_mass.h include/tfms3.h $(STATICLIB)
	@mkdir -p $(BUILD)
	$(CC) -std=c11 $(CFLAGS) -D_POSIX_C_SOURCE=200809L -Iinclude -Ienvs -Itests/c $< $(STATICLIB) $(NATIVE_LIBS) -o $@

# Under ThreadSanitizer (C side; the Rust side is not instrumented on a stable toolchain).
$(BUILD)/test_threads_tsan: tests/c/test_threads.c envs/point_mass.h include/tfms3.h $(STATICLIB)
	@mkdir -p $(BUILD)
	$(CC) -std=c11 -O1 -g -fsanitize=thread -D_POSIX_C_SOURCE=200809L -Iinclude -Ienvs -Itests/c $< $(STATICLIB) $(NATIVE_LIBS) -o $@

$(BUILD)/test_tabpfn: tests/c/test_tabpfn.c include/tfms3.h $(STATICLIB)
	@mkdir -p $(BUILD)
	$(CC) -std=c11 $(CFLAGS) -D_POSIX_C_SOURCE=200809L -Iinclude -Itests/c $< $(STATICLIB) $(NATIVE_LIBS) -o $@

test-c: check-header $(BUILD)/test_core $(BUILD)/test_stream $(BUILD)/test_threads $(BUILD)/test_threads_tsan $(BUILD)/test_tabpfn
	$(BUILD)/test_core
	$(BUILD)/test_tabpfn
	$(BUILD)/test_stream
	$(BUILD)/test_threads
	TSAN_OPTIONS=halt_on_error=1 $(BUILD)/test_threads_tsan

test-cpp: $(BUILD)/test_link_cpp
	$(BUILD)/test_link_cpp

setup:
	bash scripts/setup.sh

# setup first, then a fresh make: its file lookups must see what setup installed.
main: setup
	$(MAKE) --no-print-directory main-run

main-run: lib tfms3-mujoco
	$(CARGO) build --release --bin tfms3
	bash scripts/main_job.sh

$(CLI): $(shell find src crates/tabpfn/src -name '*.rs') Cargo.toml crates/tabpfn/Cargo.toml
	$(CARGO) build --release --bin tfms3

# `make install` into a temporary prefix, then check its layout and build and run
# tests/c/test_core.c against it with pkg-config (shared and --static) and CMake.
test-install: lib
	@rm -rf $(BUILD)/prefix && mkdir -p $(BUILD)/prefix
	$(MAKE) --no-print-directory install PREFIX=$(abspath $(BUILD)/prefix) >/dev/null
	CC="$(CC)" bash tests/packaging/test_install.sh $(BUILD)/prefix $(BUILD)

test: setup
	$(MAKE) --no-print-directory test-all

# Bounded fuzzing of the TabPFN checkpoint loader (libFuzzer via cargo-fuzz or stable Rust, else the
# stable mutation fuzzer in crates/tabpfn/tests/tabpfn_loader_fuzz.rs), of the tfms3 checkpoint
# loader, and of the controller FMU's fmi2DeSerializeFMUstate (fuzz/fmu_state.c, make/fmu.mk).
FUZZ_SECONDS ?= 30
fuzz-loader:
	bash crates/tabpfn/fuzz/run.sh $(FUZZ_SECONDS)
	bash fuzz/run.sh $(FUZZ_SECONDS)
	$(MAKE) --no-print-directory fuzz-fmu-state FUZZ_SECONDS=$(FUZZ_SECONDS)

# Long runs of both loaders (>= 1M executions each on this machine's CPU; the counts go in
# bench/RESULTS.md). Not part of `make test`.
FUZZ_LONG_SECONDS ?= 180
fuzz-long:
	bash crates/tabpfn/fuzz/run.sh $(FUZZ_LONG_SECONDS)
	bash fuzz/run.sh $(FUZZ_LONG_SECONDS)

# Soak test (issue 15): cycles of an uninterrupted run and the same run through random kill -9
# (some timed into a save) and NaN/inf/huge injections, for SOAK_SECONDS of faults; checks
# byte-identical results, no temp files left, flat RSS; figures in runs/soak/summary.json for
# bench/RESULTS.md. Not part of `make test`.
SOAK_SECONDS ?= 1800
soak: lib setup
	$(PY) scripts/soak.py --seconds $(SOAK_SECONDS)

# ---- libtorch backend (optional cargo feature `tch`) ----------------------------------
# scripts/setup_libtorch.sh installs libtorch 2.15.0 (the PyPI torch wheel, with the official
# tabpfn 2.2.1 for the interop checks) into ~/.cache/tfms3/torch-venv once; the feature build
# has its own target folder so that target/release keeps the libtorch-free libraries.
TCH_TARGET ?= target/tch
TCH_TEST_ARGS ?=
test-tch:
	@LIBTORCH="$$(bash scripts/setup_libtorch.sh "" tabpfn)" && export LIBTORCH LIBTORCH_CXX11_ABI=1 && \
	  if [ -z "$$TABPFN_FULL_CKPT" ] && [ ! -f build/tabpfn-full/full.ckpt ]; then \
	    echo "making build/tabpfn-full/full.ckpt (full-size random-weight checkpoint, official tabpfn 2.2.1)"; \
	    "$$(dirname "$$LIBTORCH")/../../../bin/python" crates/tabpfn/tests/golden/model/generate.py full || exit 1; \
	  fi && \
	  CARGO_TARGET_DIR=$(TCH_TARGET) $(CARGO) test --release -p tabpfn-v2 -p tfms3 -p tfms3-pfn --features tabpfn-v2/tch,tfms3/tch,tfms3-pfn/tch $(TCH_TEST_ARGS)

# Lints (warnings are errors; `#![warn(missing_docs)]` in each library crate makes that cover
# the public items' docs). scripts/setup.sh installs the clippy component when it is missing.
clippy:
	$(CARGO) clippy --workspace --all-targets -- -D warnings

test-all: check-header clippy test-rust test-c test-cpp test-install test-envs-all test-tfms3-mujoco test-python test-fmu fuzz-loader test-tch test-wheel

# ---- install -----------------------------------------------------------------------
# Layout (cargo-c's, by hand): lib/libtfms3.so.X.Y.Z with the links libtfms3.so.X (SONAME) and
# libtfms3.so, lib/libtfms3.a, lib/tfms3/static/libtfms3.a (a link: the folder `pkg-config
# --static` searches first, see tfms3.pc.in), lib/pkgconfig/tfms3{,-libdir}.pc,
# lib/cmake/tfms3/ (find_package), bin/tfms3 and bin/tfms3-mujoco. Libraries and CLIs are
# stripped of debug info: the release profile keeps line tables for profiling (debug = 1),
# which makes the archive 60 MB.
INSTALL_LIB = $(DESTDIR)$(PREFIX)/lib
INSTALL_SUBST = sed -e 's|@PREFIX@|$(PREFIX)|g' -e 's|@VERSION@|$(VERSION)|g' -e 's|@SOMAJOR@|$(VERSION_MAJOR)|g' \
  -e 's|@VERSION_MAJOR@|$(VERSION_MAJOR)|g' -e 's|@VERSION_MINOR@|$(VERSION_MINOR)|g' \
  -e 's|@NATIVE_LIBS@|$(NATIVE_LIBS)|g' -e 's|@NATIVE_LIBS_CMAKE@|$(subst $(space),;,$(strip $(NATIVE_LIBS)))|g'
empty :=
space := $(empty) $(empty)

install: lib $(CLI) $(TFMS3_MUJOCO)
	install -d $(DESTDIR)$(PREFIX)/include $(DESTDIR)$(PREFIX)/bin $(INSTALL_LIB)/pkgconfig \
	  $(INSTALL_LIB)/cmake/tfms3 $(INSTALL_LIB)/tfms3/static
	install -m 644 include/tfms3.h $(DESTDIR)$(PREFIX)/include/tfms3.h
	install -m 644 $(STATICLIB) $(INSTALL_LIB)/libtfms3.a
	install -m 755 $(SHAREDLIB) $(INSTALL_LIB)/libtfms3.so.$(VERSION)
	install -m 755 $(CLI) $(DESTDIR)$(PREFIX)/bin/tfms3
	install -m 755 $(TFMS3_MUJOCO) $(DESTDIR)$(PREFIX)/bin/tfms3-mujoco
	strip --strip-debug $(INSTALL_LIB)/libtfms3.a $(INSTALL_LIB)/libtfms3.so.$(VERSION) \
	  $(DESTDIR)$(PREFIX)/bin/tfms3 $(DESTDIR)$(PREFIX)/bin/tfms3-mujoco
	ln -sfn libtfms3.so.$(VERSION) $(INSTALL_LIB)/$(SONAME)
	ln -sfn $(SONAME) $(INSTALL_LIB)/libtfms3.so
	ln -sfn ../../libtfms3.a $(INSTALL_LIB)/tfms3/static/libtfms3.a
	$(INSTALL_SUBST) tfms3.pc.in > $(INSTALL_LIB)/pkgconfig/tfms3.pc
	$(INSTALL_SUBST) tfms3-libdir.pc.in > $(INSTALL_LIB)/pkgconfig/tfms3-libdir.pc
	$(INSTALL_SUBST) cmake/tfms3Config.cmake.in > $(INSTALL_LIB)/cmake/tfms3/tfms3Config.cmake
	$(INSTALL_SUBST) cmake/tfms3ConfigVersion.cmake.in > $(INSTALL_LIB)/cmake/tfms3/tfms3ConfigVersion.cmake
	@echo "installed tfms3 $(VERSION) into $(DESTDIR)$(PREFIX)"

uninstall:
	rm -f $(DESTDIR)$(PREFIX)/include/tfms3.h $(INSTALL_LIB)/libtfms3.a $(INSTALL_LIB)/libtfms3.so \
	  $(INSTALL_LIB)/$(SONAME) $(INSTALL_LIB)/libtfms3.so.$(VERSION) $(INSTALL_LIB)/tfms3/static/libtfms3.a \
	  $(INSTALL_LIB)/pkgconfig/tfms3.pc $(INSTALL_LIB)/pkgconfig/tfms3-libdir.pc \
	  $(INSTALL_LIB)/cmake/tfms3/tfms3Config.cmake $(INSTALL_LIB)/cmake/tfms3/tfms3ConfigVersion.cmake \
	  $(DESTDIR)$(PREFIX)/bin/tfms3 $(DESTDIR)$(PREFIX)/bin/tfms3-mujoco
	-rmdir $(INSTALL_LIB)/tfms3/static $(INSTALL_LIB)/tfms3 $(INSTALL_LIB)/cmake/tfms3 2>/dev/null

clean:
	$(CARGO) clean
	rm -rf $(BUILD)
