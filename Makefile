# tfms3 top-level Makefile. Sections live in make/*.mk.
BUILD ?= build
MUJOCO_DIR ?=

.PHONY: all
all: envs

# C Gymnasium MuJoCo hosts and their tests (make envs / test-envs / test-envs-wheel / test-envs-asan)
include make/envs.mk
