# make/fmu.mk - FMI 2.0 Co-Simulation FMUs (fmu/) and their FMPy tests (tests/fmu/).
# Included from the top-level Makefile (which defines BUILD, CC, VENV, PY, STATICLIB, SHAREDLIB,
# NATIVE_LIBS).
#
#   make fmu        $(BUILD)/fmu/TFMS3Controller.fmu (OBS_DIM x ACT_DIM, bounds ACT_LOW/ACT_HIGH),
#                   $(BUILD)/fmu/HalfCheetah.fmu (MuJoCo plant), $(BUILD)/fmu/PointMass.fmu
#                   (make fmu FMU_MUJOCO_PLANTS="HalfCheetah Ant Humanoid" for more plants)
#   make test-fmu   pytest tests/fmu (FMPy: validate, units/date/Booleans, act-mode reproduction,
#                   bad parameters, FMU states, SSP closed loops, compiling from sources/ with
#                   FMPy's CMake build: needs cmake and a C compiler)
#   make test-fmu-asan  the same with the FMUs' C code under AddressSanitizer + UBSan
#                   (built in $(BUILD)/asan/fmu; the sanitizer runtimes are preloaded into Python)
#
# Variables:
#   OBS_DIM, ACT_DIM       controller sizes (default 17, 6: HalfCheetah-v5)
#   ACT_LOW, ACT_HIGH      action bounds, one value or ACT_DIM comma-separated (default -1, 1)
#   CHECKPOINT             a tfms3 checkpoint (tfms3_save) packaged as resources/agent.tfms3;
#                          the FMU loads it when its `checkpoint` parameter is empty
#   FMU_STARTS             start-value overrides, e.g. "hidden_sizes=64,64 mode=1"
#   FMI_INCLUDE            folder with fmi2Functions.h (default: the venv's fmpy/c-code)
#   ENVS_DIR               the MuJoCo env sources (default envs)
#   FMU_ASSET_DIR          folder with the MJCF files (default $(BUILD)/assets, else the venv's
#                          gymnasium assets), copied into the plants' resources/
#   FMU_MUJOCO_PLANTS      MuJoCo plant FMUs to build: HalfCheetah (default), Ant, Humanoid

OBS_DIM ?= 17
ACT_DIM ?= 6
ACT_LOW ?= -1
ACT_HIGH ?= 1
CHECKPOINT ?=
FMU_STARTS ?=
ENVS_DIR ?= envs
FMU_BUILD := $(BUILD)/fmu
FMU_STAGE := $(FMU_BUILD)/stage
FMU_SRC := fmu
FMU_PY = $(PY)
FMI_INCLUDE ?= $(firstword $(wildcard $(VENV)/lib/python3*/site-packages/fmpy/c-code))
FMU_ASSET_DIR ?= $(patsubst %/half_cheetah.xml,%,$(firstword $(wildcard $(BUILD)/assets/half_cheetah.xml \
  $(VENV)/lib/python3*/site-packages/gymnasium/envs/mujoco/assets/half_cheetah.xml)))
# MuJoCo plants to build (any of HalfCheetah Ant Humanoid) and how to link MuJoCo (system 2.2.2).
FMU_MUJOCO_PLANTS ?= HalfCheetah
FMU_MUJOCO_CFLAGS ?=
FMU_MUJOCO_LIBS ?= -lmujoco
FMU_CFLAGS ?= -std=c11 -O2 -g -fPIC -Wall -Wextra -Wshadow
FMU_LDFLAGS := -shared -Wl,-S -Wl,--version-script=$(FMU_SRC)/exports.map -Wl,--gc-sections -Wl,-z,defs
FMU_COMMON := $(FMU_SRC)/fmu_common.c $(FMU_SRC)/fmu_common.h $(FMU_SRC)/exports.map
ENVS_C := $(ENVS_DIR)/gym_env.c $(ENVS_DIR)/half_cheetah.c $(ENVS_DIR)/ant.c $(ENVS_DIR)/humanoid.c
# MuJoCo's XML loader behind a try/catch (envs/mjcf_loader.h): the plants' one C++ unit, so they
# link the C++ runtime (-z defs checks that nothing is left unresolved).
ENVS_CXX := $(ENVS_DIR)/mjcf_loader.cc
ENVS_H := $(ENVS_DIR)/gym_env.h $(ENVS_DIR)/mjcf_loader.h
FMU_CXXFLAGS ?= $(filter-out -std=%,$(FMU_CFLAGS)) -std=c++17
# What each FMU ships in sources/ (FMI 2.0 source code; gen_fmu.py's SOURCES lists the same
# files in <SourceFiles> and pack refuses a stage that lacks one). The generated fmu_model.h is
# added by pack.
FMU_SOURCES_CTRL := $(FMU_SRC)/controller.c $(FMU_SRC)/fmu_common.c $(FMU_SRC)/fmu_common.h include/tfms3.h
FMU_SOURCES_MUJOCO := $(FMU_SRC)/plant.c $(FMU_SRC)/plant_mujoco.c $(FMU_SRC)/fmu_common.c $(FMU_SRC)/fmu_common.h \
  $(FMU_SRC)/plant_env.h $(ENVS_C) $(ENVS_CXX) $(ENVS_H) include/tfms3.h
FMU_SOURCES_PM := $(FMU_SRC)/plant.c $(FMU_SRC)/plant_point_mass.c $(FMU_SRC)/fmu_common.c $(FMU_SRC)/fmu_common.h \
  $(FMU_SRC)/plant_env.h envs/point_mass.h include/tfms3.h
# Version of generationTool (gen_fmu.py reads it from Cargo.toml).
FMU_DESCRIBE_DEPS := $(FMU_SRC)/gen_fmu.py Cargo.toml
, := ,
CTRL_ARGS = --obs-dim $(OBS_DIM) --act-dim $(ACT_DIM) --low=$(ACT_LOW) --high=$(ACT_HIGH) $(foreach s,$(FMU_STARTS),--start $(s))
# Test variants (independent of OBS_DIM/ACT_DIM/CHECKPOINT/FMU_STARTS): HalfCheetah sizes with
# the library defaults, and the point mass (1 x 1, small networks; strings cannot be set through SSP).
CTRL_PM_ARGS = --obs-dim 1 --act-dim 1 --start hidden_sizes=64$(,)64
# The point mass with TFM-S3 streaming search rounds inside the FMU (its string parameters are
# set here, since SSP parameter sets cannot carry strings; the log goes next to the FMU).
CTRL_PM_SEARCH_ARGS = $(CTRL_PM_ARGS) --start variant=tfms3 --start surrogate=gp \
  --start search_log=$(abspath $(FMU_BUILD))/pm_search/search.jsonl \
  --start "config=grad_window=16;trust_radius=0.05;sample_sigma=0.02"
CTRL_TEST_ARGS = --obs-dim 17 --act-dim 6

.PHONY: fmu test-fmu test-fmu-asan fmu-check-deps fmu-clean

fmu: $(FMU_BUILD)/TFMS3Controller.fmu $(foreach p,$(FMU_MUJOCO_PLANTS),$(FMU_BUILD)/$(p).fmu) $(FMU_BUILD)/PointMass.fmu

fmu-check-deps:
	@test -n "$(FMI_INCLUDE)" -a -f "$(FMI_INCLUDE)/fmi2Functions.h" || \
	  { echo "fmi2Functions.h not found: install fmpy in $(VENV) (scripts/setup.sh) or set FMI_INCLUDE"; exit 1; }

# --- controller ----------------------------------------------------------------------------
# The description depends on the make variables: the .args file changes when they do.
$(FMU_BUILD)/.controller.args: FORCE_FMU_ARGS
	@mkdir -p $(@D)
	@echo "$(CTRL_ARGS) CK=$(CHECKPOINT)" > $@.new
	@cmp -s $@.new $@ || mv $@.new $@; rm -f $@.new
.PHONY: FORCE_FMU_ARGS

# $(call fmu_controller,stage-name,out.fmu,NAME-OF-ARGS-VARIABLE,checkpoint,args-file)
define fmu_controller
$(FMU_STAGE)/$(1)/modelDescription.xml: $(FMU_DESCRIBE_DEPS) $(5) | fmu-check-deps
	$(FMU_PY) $(FMU_SRC)/gen_fmu.py describe --kind controller $$($(3)) --out-dir $(FMU_STAGE)/$(1)
$(FMU_STAGE)/$(1)/binaries/linux64/TFMS3Controller.so: $(FMU_STAGE)/$(1)/modelDescription.xml $(FMU_SRC)/controller.c $(FMU_COMMON) include/tfms3.h $(STATICLIB)
	@mkdir -p $$(@D)
	$(CC) $(FMU_CFLAGS) -I$(FMU_STAGE)/$(1) -I$(FMU_SRC) -I$(FMI_INCLUDE) -Iinclude $(FMU_SRC)/controller.c $(FMU_SRC)/fmu_common.c \
	  $(FMU_LDFLAGS) $(STATICLIB) $(NATIVE_LIBS) -o $$@
	cp $(FMU_SOURCES_CTRL) $(FMU_STAGE)/$(1)/sources/
$(2): $(FMU_STAGE)/$(1)/binaries/linux64/TFMS3Controller.so $(4)
	$(FMU_PY) $(FMU_SRC)/gen_fmu.py pack --dir $(FMU_STAGE)/$(1) --out $$@ $(if $(4),--checkpoint $(4))
endef

$(eval $(call fmu_controller,TFMS3Controller,$(FMU_BUILD)/TFMS3Controller.fmu,CTRL_ARGS,$(CHECKPOINT),$(FMU_BUILD)/.controller.args))
$(eval $(call fmu_controller,TFMS3Controller_pm,$(FMU_BUILD)/pm/TFMS3Controller.fmu,CTRL_PM_ARGS,,))
$(eval $(call fmu_controller,TFMS3Controller_pm_search,$(FMU_BUILD)/pm_search/TFMS3Controller.fmu,CTRL_PM_SEARCH_ARGS,,))
$(eval $(call fmu_controller,TFMS3Controller_test,$(FMU_BUILD)/test/TFMS3Controller.fmu,CTRL_TEST_ARGS,,))

# --- plants ----------------------------------------------------------------------------------
# $(call fmu_mujoco_plant,ModelId,Gymnasium-id,asset.xml)
define fmu_mujoco_plant
$(FMU_STAGE)/$(1)/modelDescription.xml: $(FMU_DESCRIBE_DEPS) | fmu-check-deps
	$(FMU_PY) $(FMU_SRC)/gen_fmu.py describe --kind mujoco --task $(2) --out-dir $$(@D)
$(FMU_STAGE)/$(1)/binaries/linux64/$(1).so: $(FMU_STAGE)/$(1)/modelDescription.xml $(FMU_SRC)/plant.c $(FMU_SRC)/plant_mujoco.c $(FMU_SRC)/plant_env.h $(FMU_COMMON) $(ENVS_C) $(ENVS_CXX) $(ENVS_H) include/tfms3.h
	@mkdir -p $$(@D)
	$(CXX) $(FMU_CXXFLAGS) $(FMU_MUJOCO_CFLAGS) -I$(ENVS_DIR) -c $(ENVS_CXX) -o $(FMU_STAGE)/$(1)/mjcf_loader.o
	$(CC) $(FMU_CFLAGS) -D_POSIX_C_SOURCE=200809L $(FMU_MUJOCO_CFLAGS) -I$(FMU_STAGE)/$(1) -I$(FMU_SRC) -I$(FMI_INCLUDE) -I$(ENVS_DIR) \
	  $(FMU_SRC)/plant.c $(FMU_SRC)/plant_mujoco.c $(FMU_SRC)/fmu_common.c $(ENVS_C) $(FMU_STAGE)/$(1)/mjcf_loader.o \
	  $(FMU_LDFLAGS) $(FMU_MUJOCO_LIBS) -lstdc++ -lm -o $$@
	cp $(FMU_SOURCES_MUJOCO) $(FMU_STAGE)/$(1)/sources/
$(FMU_BUILD)/$(1).fmu: $(FMU_STAGE)/$(1)/binaries/linux64/$(1).so
	@test -f "$(FMU_ASSET_DIR)/$(3)" || { echo "$(3) not found in '$(FMU_ASSET_DIR)': run scripts/setup.sh or set FMU_ASSET_DIR"; exit 1; }
	$(FMU_PY) $(FMU_SRC)/gen_fmu.py pack --dir $(FMU_STAGE)/$(1) --out $$@ --resource $(FMU_ASSET_DIR)/$(3)=$(3)
endef
$(eval $(call fmu_mujoco_plant,HalfCheetah,HalfCheetah-v5,half_cheetah.xml))
$(eval $(call fmu_mujoco_plant,Ant,Ant-v5,ant.xml))
$(eval $(call fmu_mujoco_plant,Humanoid,Humanoid-v5,humanoid.xml))

$(FMU_STAGE)/PointMass/modelDescription.xml: $(FMU_DESCRIBE_DEPS) | fmu-check-deps
	$(FMU_PY) $(FMU_SRC)/gen_fmu.py describe --kind point_mass --out-dir $(@D)
$(FMU_STAGE)/PointMass/binaries/linux64/PointMass.so: $(FMU_STAGE)/PointMass/modelDescription.xml $(FMU_SRC)/plant.c $(FMU_SRC)/plant_point_mass.c $(FMU_SRC)/plant_env.h $(FMU_COMMON) envs/point_mass.h include/tfms3.h
	@mkdir -p $(@D)
	$(CC) $(FMU_CFLAGS) -I$(FMU_STAGE)/PointMass -I$(FMU_SRC) -I$(FMI_INCLUDE) -Iinclude -Ienvs \
	  $(FMU_SRC)/plant.c $(FMU_SRC)/plant_point_mass.c $(FMU_SRC)/fmu_common.c $(FMU_LDFLAGS) -lm -o $@
	cp $(FMU_SOURCES_PM) $(FMU_STAGE)/PointMass/sources/
$(FMU_BUILD)/PointMass.fmu: $(FMU_STAGE)/PointMass/binaries/linux64/PointMass.so
	$(FMU_PY) $(FMU_SRC)/gen_fmu.py pack --dir $(FMU_STAGE)/PointMass --out $@

# --- tests -----------------------------------------------------------------------------------
FMU_TEST_FMUS = $(FMU_BUILD)/test/TFMS3Controller.fmu $(FMU_BUILD)/pm/TFMS3Controller.fmu \
  $(FMU_BUILD)/pm_search/TFMS3Controller.fmu $(FMU_BUILD)/HalfCheetah.fmu $(FMU_BUILD)/PointMass.fmu
# The compile-from-sources test (tests/fmu/test_sources.py) links the controller with these.
FMU_TEST_ENV = TFMS3_STATICLIB=$(abspath $(STATICLIB)) TFMS3_NATIVE_LIBS="$(NATIVE_LIBS)" \
  TFMS3_MUJOCO_LIBS="$(FMU_MUJOCO_LIBS)"
test-fmu: $(FMU_TEST_FMUS) $(SHAREDLIB)
	$(FMU_TEST_ENV) TFMS3_FMU_DIR=$(abspath $(FMU_BUILD)) TFMS3_LIB=$(abspath $(SHAREDLIB)) TFMS3_FMU_STAGE=$(abspath $(FMU_STAGE)) \
	  $(PY) -m pytest -q -p no:cacheprovider tests/fmu

# Extra flags of the recursive make (e.g. "-f Makefile -f make/fmu.mk" when fmu.mk is not included).
FMU_SUBMAKE_FLAGS ?=
FMU_SAN_CFLAGS := -std=c11 -O1 -g -fPIC -fsanitize=address,undefined -fno-sanitize-recover=undefined -fno-omit-frame-pointer
test-fmu-asan: $(SHAREDLIB)
	$(MAKE) $(FMU_SUBMAKE_FLAGS) $(patsubst $(FMU_BUILD)/%,$(BUILD)/asan/fmu/%,$(FMU_TEST_FMUS)) \
	  BUILD=$(BUILD)/asan FMU_CFLAGS="$(FMU_SAN_CFLAGS)"
	$(FMU_TEST_ENV) LD_PRELOAD="$$($(CC) -print-file-name=libasan.so) $$($(CC) -print-file-name=libubsan.so)" ASAN_OPTIONS=detect_leaks=0 \
	  TFMS3_FMU_DIR=$(abspath $(BUILD)/asan/fmu) TFMS3_LIB=$(abspath $(SHAREDLIB)) TFMS3_FMU_STAGE=$(abspath $(BUILD)/asan/fmu/stage) \
	  $(PY) -m pytest -q -p no:cacheprovider tests/fmu

# Crafted bytes for the controller's fmi2DeSerializeFMUstate (fuzz/fmu_state.c), under ASan + UBSan,
# for FUZZ_SECONDS; part of `make fuzz-loader`.
FUZZ_SECONDS ?= 30
FUZZ_FMU_STATE := $(FMU_BUILD)/fuzz_fmu_state
$(FUZZ_FMU_STATE): fuzz/fmu_state.c $(FMU_STAGE)/TFMS3Controller_pm/modelDescription.xml $(FMU_SRC)/controller.c $(FMU_COMMON) include/tfms3.h $(STATICLIB)
	$(CC) $(FMU_SAN_CFLAGS) -D_POSIX_C_SOURCE=200809L -I$(FMU_STAGE)/TFMS3Controller_pm -I$(FMU_SRC) -I$(FMI_INCLUDE) -Iinclude \
	  fuzz/fmu_state.c $(FMU_SRC)/controller.c $(FMU_SRC)/fmu_common.c $(STATICLIB) $(NATIVE_LIBS) -fsanitize=address,undefined -o $@
.PHONY: fuzz-fmu-state
fuzz-fmu-state: $(FUZZ_FMU_STATE)
	@mkdir -p fuzz/artifacts
	ASAN_OPTIONS=detect_leaks=1 TMPDIR=$${TMPDIR:-/tmp} $(FUZZ_FMU_STATE) $(FUZZ_SECONDS)

fmu-clean:
	rm -rf $(FMU_BUILD)
