# make/envs.mk - C hosts for Gymnasium HalfCheetah-v5 / Ant-v5 / Humanoid-v5 on the MuJoCo C API
# (envs/) and their tests (tests/c/test_gym_envs.c). Included from the top-level Makefile.
#
#   make envs             objects + $(BUILD)/envs/<variant>/libgym_envs.a
#   make test-envs        tests against Debian's MuJoCo 2.2.2 (/usr/include/mujoco, -lmujoco)
#   make test-envs-wheel  tests against the mujoco wheel's C library (MUJOCO_DIR, default: the .venv's)
#   make test-envs-asan   tests under AddressSanitizer + UBSan (system MuJoCo)
#   make test-envs-all    all three
#
# Variables: MUJOCO_DIR (empty = system MuJoCo; else a folder with include/mujoco/*.h and
# libmujoco.so*, e.g. <site-packages>/mujoco), BUILD (default build). Needs $(BUILD)/assets
# (gymnasium's XMLs) and the venv: run scripts/setup.sh first.

BUILD ?= build
MUJOCO_DIR ?=
CC ?= cc
ENVS_VARIANT ?= $(if $(MUJOCO_DIR),wheel,sys)
ENVS_OUT = $(BUILD)/envs/$(ENVS_VARIANT)
ENVS_SRCDIR := envs
ENVS_SRC := $(ENVS_SRCDIR)/gym_env.c $(ENVS_SRCDIR)/half_cheetah.c $(ENVS_SRCDIR)/ant.c $(ENVS_SRCDIR)/humanoid.c
# The one C++ unit: MuJoCo's XML loader behind a try/catch (envs/mjcf_loader.h), so whatever
# links libgym_envs.a also links the C++ runtime ($(ENVS_CXXLIBS)).
ENVS_CXX_SRC := $(ENVS_SRCDIR)/mjcf_loader.cc
ENVS_HDR := $(ENVS_SRCDIR)/gym_env.h $(ENVS_SRCDIR)/mjcf_loader.h
ENVS_OBJ = $(patsubst $(ENVS_SRCDIR)/%.c,$(ENVS_OUT)/%.o,$(ENVS_SRC)) $(patsubst $(ENVS_SRCDIR)/%.cc,$(ENVS_OUT)/%.o,$(ENVS_CXX_SRC))
ENVS_CXXLIBS ?= -lstdc++
ENVS_LIB = $(ENVS_OUT)/libgym_envs.a
ENVS_TEST = $(ENVS_OUT)/test_gym_envs
ENVS_ASSETS ?= $(BUILD)/assets
ENVS_GOLDEN ?= tests/golden/gym

ENVS_CFLAGS ?= -std=c11 -D_POSIX_C_SOURCE=200809L -O2 -g -Wall -Wextra -Wshadow -Wstrict-prototypes
ENVS_CXXFLAGS ?= -std=c++17 -O2 -g -Wall -Wextra -Wshadow
ENVS_SAN_FLAGS := -fsanitize=address,undefined -fno-sanitize-recover=undefined -fno-omit-frame-pointer
ifeq ($(ENVS_VARIANT),asan)
ENVS_CFLAGS += -O1 $(ENVS_SAN_FLAGS)
ENVS_CXXFLAGS += -O1 $(ENVS_SAN_FLAGS)
ENVS_LDFLAGS += $(ENVS_SAN_FLAGS)
endif

# MuJoCo: the system library, or the one in MUJOCO_DIR (linked by file name, found at run time via rpath).
ifeq ($(strip $(MUJOCO_DIR)),)
MUJOCO_CFLAGS ?=
MUJOCO_LIBS ?= -lmujoco
else
MUJOCO_SO = $(firstword $(wildcard $(MUJOCO_DIR)/libmujoco.so.*) $(wildcard $(MUJOCO_DIR)/libmujoco.so))
MUJOCO_CFLAGS ?= -I$(MUJOCO_DIR)/include
MUJOCO_LIBS ?= $(MUJOCO_SO) -Wl,-rpath,$(abspath $(MUJOCO_DIR))
endif

# The venv's wheel, for test-envs-wheel when MUJOCO_DIR is not given.
ENVS_WHEEL_DIR = $(firstword $(wildcard .venv/lib/python3*/site-packages/mujoco))

.PHONY: envs test-envs test-envs-wheel test-envs-asan test-envs-all envs-check-assets envs-clean

envs: $(ENVS_LIB)

$(ENVS_OUT)/%.o: $(ENVS_SRCDIR)/%.c $(ENVS_HDR)
	@mkdir -p $(@D)
	$(CC) $(ENVS_CFLAGS) $(MUJOCO_CFLAGS) -I$(ENVS_SRCDIR) -c $< -o $@

$(ENVS_OUT)/%.o: $(ENVS_SRCDIR)/%.cc $(ENVS_HDR)
	@mkdir -p $(@D)
	$(CXX) $(ENVS_CXXFLAGS) $(MUJOCO_CFLAGS) -I$(ENVS_SRCDIR) -c $< -o $@

$(ENVS_LIB): $(ENVS_OBJ)
	@rm -f $@
	ar rcs $@ $^

$(ENVS_OUT)/test_gym_envs.o: tests/c/test_gym_envs.c $(ENVS_HDR)
	@mkdir -p $(@D)
	$(CC) $(ENVS_CFLAGS) $(MUJOCO_CFLAGS) -I$(ENVS_SRCDIR) -c $< -o $@

$(ENVS_TEST): $(ENVS_OUT)/test_gym_envs.o $(ENVS_LIB)
	$(CC) $(ENVS_LDFLAGS) $^ $(MUJOCO_LIBS) $(ENVS_CXXLIBS) -lm -o $@

envs-check-assets:
	@test -f $(ENVS_ASSETS)/half_cheetah.xml -a -f $(ENVS_ASSETS)/ant.xml -a -f $(ENVS_ASSETS)/humanoid.xml || \
	  { echo "missing $(ENVS_ASSETS)/*.xml: run scripts/setup.sh"; exit 1; }

test-envs: $(ENVS_TEST) envs-check-assets
	$(ENVS_TEST) $(ENVS_ASSETS) $(ENVS_GOLDEN)

test-envs-wheel:
	@d="$(or $(MUJOCO_DIR),$(ENVS_WHEEL_DIR))"; \
	  test -n "$$d" -a -f "$$d/include/mujoco/mujoco.h" || { echo "no mujoco wheel found (set MUJOCO_DIR or run scripts/setup.sh)"; exit 1; }; \
	  $(MAKE) --no-print-directory test-envs MUJOCO_DIR="$$d" ENVS_VARIANT=wheel

test-envs-asan:
	ASAN_OPTIONS=detect_leaks=1 UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1 \
	  $(MAKE) --no-print-directory test-envs MUJOCO_DIR= ENVS_VARIANT=asan

test-envs-all: test-envs test-envs-wheel test-envs-asan

envs-clean:
	rm -rf $(BUILD)/envs

# ---- training host (needs the tfms3 library: include/tfms3.h + target/release/libtfms3.a) ----
#   make tfms3-mujoco            -> $(BUILD)/tfms3-mujoco
#   make test-tfms3-mujoco       smoke test: short TD3 run + kill/resume equality (tests/c/test_tfms3_mujoco.sh)
TFMS3_INCLUDE ?= include
TFMS3_LIB ?= target/release/libtfms3.a
TFMS3_NATIVE_LIBS ?= -lgcc_s -lutil -lrt -lpthread -lm -ldl -lc
TFMS3_MUJOCO = $(BUILD)/tfms3-mujoco

.PHONY: tfms3-mujoco test-tfms3-mujoco
tfms3-mujoco: $(TFMS3_MUJOCO)

$(TFMS3_MUJOCO): examples_c/tfms3_mujoco.c $(ENVS_HDR) $(ENVS_LIB) $(TFMS3_LIB) $(wildcard $(TFMS3_INCLUDE)/tfms3.h)
	@mkdir -p $(@D)
	$(CC) $(ENVS_CFLAGS) $(MUJOCO_CFLAGS) -I$(TFMS3_INCLUDE) -I$(ENVS_SRCDIR) $< $(ENVS_LIB) $(TFMS3_LIB) \
	  $(MUJOCO_LIBS) $(ENVS_CXXLIBS) $(TFMS3_NATIVE_LIBS) -o $@

test-tfms3-mujoco: $(TFMS3_MUJOCO) envs-check-assets
	bash tests/c/test_tfms3_mujoco.sh $(TFMS3_MUJOCO) $(ENVS_ASSETS)
