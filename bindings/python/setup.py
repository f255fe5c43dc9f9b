"""Builds the tfms3 wheel: the pure-Python package plus ``tfms3/libtfms3.so``.

The library is the cdylib of the repository's Rust crate (``../../Cargo.toml``, package
``tfms3``), compiled by setuptools-rust with ``Binding.NoBinding``: it has no Python
symbols and is loaded through ctypes (``tfms3/_lib.py`` looks in the package folder first).
Everything else is declared in pyproject.toml.
"""

import os
import sys

from setuptools import setup
from setuptools.command.bdist_wheel import bdist_wheel
from setuptools_rust import Binding, RustExtension, Strip
from setuptools_rust.build import build_rust

HERE = os.path.dirname(os.path.abspath(__file__))
CRATE = os.path.relpath(os.path.join(HERE, "..", "..", "Cargo.toml"), HERE)

if sys.platform == "darwin":
    LIB_NAME = "libtfms3.dylib"
elif sys.platform == "win32":
    LIB_NAME = "tfms3.dll"
else:
    LIB_NAME = "libtfms3.so"


class build_rust_plain_name(build_rust):
    """Install the cdylib as ``tfms3/libtfms3.so``, not ``libtfms3.cpython-311-...so``:
    it is not a Python extension module, and the name is what _lib.py looks for."""

    def get_dylib_ext_path(self, ext, target_fname):
        return os.path.join(os.path.dirname(super().get_dylib_ext_path(ext, target_fname)), LIB_NAME)


class bdist_wheel_any_python(bdist_wheel):
    """Tag the wheel py3-none-<platform>: the library depends on the platform only, not on
    the Python version or ABI (ctypes, no CPython symbols)."""

    def get_tag(self):
        _python, _abi, plat = super().get_tag()
        return "py3", "none", plat


setup(
    rust_extensions=[
        RustExtension(
            "tfms3.libtfms3",
            path=CRATE,
            binding=Binding.NoBinding,
            # The release profile keeps line tables (debug = 1) for profiling; the wheel does not
            # need them (22 MB -> a few MB).
            strip=Strip.Debug,
            # Never the abi3 suffix: the file name is fixed by build_rust_plain_name.
            py_limited_api=False,
        )
    ],
    cmdclass={"build_rust": build_rust_plain_name, "bdist_wheel": bdist_wheel_any_python},
)
