# Python bindings (bindings/python): included by the top-level Makefile, which defines
# VENV, PY (= $(VENV)/bin/python), SHAREDLIB and the `lib` target.
#   make test-python                                 pytest on bindings/python/tests
#   make test-python PYTEST_ARGS="-m 'not slow'"     without the Pendulum training run
# The tests import the package from this checkout (pytest runs in bindings/python) and
# load $(SHAREDLIB) through TFMS3_LIB, so no install is needed; `make python-dev`
# installs the bindings into the venv in editable mode for interactive use.
VENV ?= .venv
PY ?= $(VENV)/bin/python
SHAREDLIB ?= target/release/libtfms3.so
PYTEST_ARGS ?=

.PHONY: test-python python-dev

python-dev:
	$(PY) -m pip install -q -e bindings/python

# $(CLI) too: test_tabpfn.py checks the CLI's predictions and skips without it, which a
# `make test` run must never do.
test-python: lib $(CLI) $(TFMS3_MUJOCO) envs-check-assets
	@test -x $(PY) || { echo "no venv at $(VENV): run scripts/setup.sh"; exit 1; }
	cd bindings/python && TFMS3_LIB=$(abspath $(SHAREDLIB)) $(abspath $(PY)) -m pytest -q tests $(PYTEST_ARGS)
