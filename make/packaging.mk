# Python wheel (bindings/python: setuptools-rust bundles libtfms3.so): included by the
# top-level Makefile.
#   make test-wheel   build the wheel, install it into a fresh venv (build/wheel-test) and
#                     train a small TD3 agent from outside the checkout, with no TFMS3_LIB
# The Rust build goes to target/wheel (WHEEL_TARGET), so reruns are incremental and the
# target/release libraries the other tests link stay as they are.
WHEEL_TARGET ?= target/wheel

.PHONY: test-wheel

test-wheel:
	CARGO_TARGET_DIR=$(abspath $(WHEEL_TARGET)) bash tests/packaging/test_wheel.sh
