"""The C types come from the header, not from hand: the generated _structs.py is fresh, the
loaded library reports the same layouts, the generator refuses what it does not know, and
the configuration is an opaque handle reached by key name."""

from __future__ import annotations

import ctypes
import gc
import importlib.util
import json
from pathlib import Path

import pytest

import tfms3
from tfms3 import _lib, _structs
from tfms3.errors import Error, InvalidArgumentError, error_for_status

BINDINGS = Path(__file__).resolve().parents[1]
HEADER = BINDINGS.parent.parent / "include" / "tfms3.h"


def _generator():
    spec = importlib.util.spec_from_file_location("gen_structs", BINDINGS / "gen_structs.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


# ---- the generated structs ------------------------------------------------------------------

def test_structs_py_is_generated_from_the_committed_header():
    if not HEADER.is_file():
        pytest.skip("not in a repository checkout")
    gen = _generator()
    assert (BINDINGS / "tfms3" / "_structs.py").read_text() == gen.generate(HEADER.read_text()), \
        "_structs.py is stale: run `make header`"


def test_the_generator_fails_loudly_on_what_it_does_not_know():
    gen = _generator()
    base = "#define TFMS3_N 4\ntypedef struct tfms3_a { uint32_t x; double y[TFMS3_N]; } tfms3_a;\n"
    out = gen.generate(base)
    assert "('y', (ctypes.c_double * TFMS3_N))" in out and "TFMS3_N = 4" in out
    for bad, what in [
        ("typedef struct tfms3_b { long double z; } tfms3_b;", "unknown C type"),
        ("typedef struct tfms3_b { __int128 z; } tfms3_b;", "unknown C type '__int128'"),
        ("typedef struct tfms3_b { double **z; } tfms3_b;", "pointers to pointers"),
        ("typedef struct tfms3_b { double z[TFMS3_M]; } tfms3_b;", "array size 'TFMS3_M'"),
        ("typedef struct tfms3_b { int a, b; } tfms3_b;", "not a plain declaration"),
        ("typedef union tfms3_u { int a; double b; } tfms3_u;", "typedef this generator does not know"),
        ("typedef uint32_t tfms3_id;", "typedef this generator does not know"),
        ("#define TFMS3_X 1.5", "only integer constants"),
    ]:
        with pytest.raises(gen.HeaderError, match=what):
            gen.generate(base + bad)


def test_the_library_reports_the_generated_layouts():
    if not _lib.has("tfms3_struct_layouts"):
        pytest.skip("library older than tfms3_struct_layouts")
    L = _lib.lib()
    need = ctypes.c_size_t(0)
    _lib.check(L.tfms3_struct_layouts(None, 0, ctypes.byref(need)))
    buf = ctypes.create_string_buffer(need.value)
    _lib.check(L.tfms3_struct_layouts(buf, len(buf), None))
    reported = json.loads(buf.value.decode())
    assert _lib.layout_differences(reported) == []
    assert set(_structs.STRUCTS) <= set(reported)
    # What a library built from another header looks like, and that load_library refuses it.
    bigger = json.loads(buf.value.decode())
    bigger["tfms3_stats"]["size"] += 8
    moved = json.loads(buf.value.decode())
    moved["tfms3_step_info"]["offsets"]["phase"] += 4
    fewer = {k: v for k, v in reported.items() if k != "tfms3_env"}
    assert "tfms3_stats is" in _lib.layout_differences(bigger)[0]
    assert "tfms3_step_info's fields" in _lib.layout_differences(moved)[0]
    assert _lib.layout_differences(fewer) == ["the library has no struct tfms3_env"]

    class Foreign:
        _name = "libforeign.so"

        def __init__(self, layouts):
            self.text = json.dumps(layouts).encode()

        def tfms3_struct_layouts(self, buf, n, needed):
            if buf is None:
                needed._obj.value = len(self.text) + 1
            else:
                ctypes.memmove(buf, self.text + b"\0", len(self.text) + 1)
            return 0

    _lib._check_layout(Foreign(reported))
    with pytest.raises(tfms3.LibraryError, match="libforeign.so: its structs differ.*tfms3_stats"):
        _lib._check_layout(Foreign(bigger))


def test_status_numbers_come_from_the_header():
    for value, name in _structs.TFMS3_STATUS_NAMES.items():
        if value == _structs.TFMS3_OK:
            continue
        e = error_for_status(value, "m")
        assert type(e) is not Error and e.status_name == name, name
        assert _lib.lib().tfms3_status_name(value).decode() == name


# ---- the configuration handle ---------------------------------------------------------------

def test_config_handle_by_key_only():
    if not _lib.has("tfms3_config_new"):
        pytest.skip("library from before the config handle")
    c = _lib.Config()
    assert c.get("variant") == "tfms3" and c.get("hidden_sizes") == "256,256"
    c.set("hidden_sizes", "16,8")
    assert json.loads(c.to_json())["hidden_sizes"] == [16, 8]
    with pytest.raises(InvalidArgumentError, match="no_such_key"):
        c.set("no_such_key", "1")
    with pytest.raises(InvalidArgumentError, match="gamma"):
        c.set("gamma", "7")
    assert c.get("gamma") == "0.99"
    c.set("accept", "validated")
    with pytest.raises(InvalidArgumentError, match="holdout_episodes"):
        c.validate()
    c.set("holdout_episodes", "3")
    c.validate()
    with tfms3.Agent(1, 1, -1.0, 1.0, variant="td3", hidden_sizes=(8,), seed=5) as a:
        assert a.config["seed"] == 5 and a.config["hidden_sizes"] == [8]
        d = _lib.Config(agent=a._h())
        d.set("seed", "6")  # a copy: the agent keeps its own
        assert a.config["seed"] == 5
    del c, d
    gc.collect()  # frees the handles (tfms3_config_free); nothing to see but no crash


def test_no_struct_of_the_config_is_left():
    assert not hasattr(_structs, "TFMS3_PATH_MAX") and not hasattr(_structs, "TFMS3_MAX_HIDDEN")
    assert not getattr(_structs.tfms3_config, "_fields_", None)
