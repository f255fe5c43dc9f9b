#!/usr/bin/env python3
"""Generate bindings/python/tfms3/_structs.py (the ctypes mirror of include/tfms3.h's types).

    python3 bindings/python/gen_structs.py            # write it (`make header` runs this)
    python3 bindings/python/gen_structs.py --check    # exit 1 if it is stale (`make check-header`)

Reads cbindgen's output, which is regular: ``#define NAME <integer>``, ``typedef enum``,
``typedef struct NAME NAME;`` (opaque handles), ``typedef struct NAME { fields } NAME;`` and
``typedef RET (*NAME)(params);``. Function declarations are skipped (_lib.py declares the
prototypes). Anything else, and any C type not in the tables below, is an error: a header
change this script does not understand must stop the build, not produce a wrong layout.

Standard library only, so that `make check-header` needs no virtual environment.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
HEADER = ROOT / "include" / "tfms3.h"
OUT = Path(__file__).resolve().parent / "tfms3" / "_structs.py"

SCALARS = {
    "bool": "ctypes.c_bool",
    "char": "ctypes.c_char",
    "int": "ctypes.c_int",
    "float": "ctypes.c_float",
    "double": "ctypes.c_double",
    "size_t": "ctypes.c_size_t",
    "int8_t": "ctypes.c_int8",
    "uint8_t": "ctypes.c_uint8",
    "int16_t": "ctypes.c_int16",
    "uint16_t": "ctypes.c_uint16",
    "int32_t": "ctypes.c_int32",
    "uint32_t": "ctypes.c_uint32",
    "int64_t": "ctypes.c_int64",
    "uint64_t": "ctypes.c_uint64",
}


class HeaderError(Exception):
    pass


def strip_comments(text: str) -> str:
    text = re.sub(r"/\*.*?\*/", " ", text, flags=re.S)
    return re.sub(r"//[^\n]*", " ", text)


class Types:
    """What the header has declared so far, to map a C declaration onto ctypes."""

    def __init__(self) -> None:
        self.structs: set = set()
        self.opaque: set = set()
        self.enums: set = set()
        self.fnptrs: set = set()
        self.defines: dict = {}

    def ctype(self, decl: str, where: str, callback_param: bool = False) -> tuple:
        """(name, ctypes expression) of one declaration such as ``const double *act_low``.

        In a callback's parameters a pointer to a number is a raw address (``c_void_p``): ctypes
        then builds no pointer object per call, and the callback views the memory itself."""
        m = re.fullmatch(r"\s*(.*?)([A-Za-z_]\w*)\s*(?:\[\s*(\w+)\s*\])?\s*", decl)
        if not m:
            raise HeaderError(f"{where}: cannot parse the declaration '{decl.strip()}'")
        base, name, dim = m.group(1), m.group(2), m.group(3)
        stars = base.count("*")
        words = [w for w in base.replace("*", " ").split() if w not in ("const", "struct", "enum")]
        if len(words) != 1:
            raise HeaderError(f"{where}: unknown C type '{base.strip()}' of '{name}'")
        t = words[0]
        if stars == 0:
            if t in SCALARS:
                expr = SCALARS[t]
            elif t in self.structs or t in self.fnptrs:
                expr = t
            elif t in self.enums:
                expr = "ctypes.c_int"  # C enums are ints; cbindgen's #[repr(C)] enums too
            else:
                raise HeaderError(f"{where}: unknown C type '{t}' of '{name}'")
        elif stars == 1:
            if t == "void":
                expr = "ctypes.c_void_p"
            elif t in SCALARS and callback_param:
                expr = "ctypes.c_void_p"
            elif t == "char":
                expr = "ctypes.c_char_p"
            elif t in SCALARS:
                expr = f"ctypes.POINTER({SCALARS[t]})"
            elif t in self.structs or t in self.opaque:
                expr = f"ctypes.POINTER({t})"
            else:
                raise HeaderError(f"{where}: unknown C type '{t} *' of '{name}'")
        else:
            raise HeaderError(f"{where}: '{base.strip()}' of '{name}': pointers to pointers are not mapped")
        if dim is not None:
            if dim.isdigit():
                n = dim
            elif dim in self.defines:
                n = dim
            else:
                raise HeaderError(f"{where}: array size '{dim}' of '{name}' is not a number or a known #define")
            expr = f"({expr} * {n})"
        return name, expr


PATTERNS = [
    ("define", re.compile(r"^[ \t]*#define[ \t]+(\w+)(?:[ \t]+([^\n]*?))?[ \t]*$", re.M)),
    ("enum", re.compile(r"typedef\s+enum\s+(\w+)\s*\{(.*?)\}\s*(\w+)\s*;", re.S)),
    ("struct", re.compile(r"typedef\s+struct\s+(\w+)\s*\{(.*?)\}\s*(\w+)\s*;", re.S)),
    ("opaque", re.compile(r"typedef\s+struct\s+(\w+)\s+(\w+)\s*;")),
    ("fnptr", re.compile(r"typedef\s+([\w\s\*]+?)\s*\(\s*\*\s*(\w+)\s*\)\s*\((.*?)\)\s*;", re.S)),
]


def generate(header_text: str, header_name: str = "include/tfms3.h") -> str:
    text = strip_comments(header_text)
    items = []
    for kind, pat in PATTERNS:
        for m in pat.finditer(text):
            items.append((m.start(), m.end(), kind, m))
    items.sort(key=lambda x: x[0])
    covered = [(a, b) for a, b, _, _ in items]
    # Every typedef must be one of the forms above.
    for m in re.finditer(r"\btypedef\b", text):
        if not any(a <= m.start() < b for a, b in covered):
            line = text[m.start():].split(";")[0]
            raise HeaderError(f"{header_name}: a typedef this generator does not know: '{' '.join(line.split())}'")

    ty = Types()
    body = []
    consts = []
    for _, _, kind, m in items:
        if kind == "define":
            name, value = m.group(1), (m.group(2) or "").strip()
            if not value:
                continue  # the include guard
            if not re.fullmatch(r"-?(0x[0-9A-Fa-f]+|\d+)", value):
                raise HeaderError(f"{header_name}: #define {name} {value}: only integer constants are mapped")
            ty.defines[name] = value
            consts.append(f"{name} = {value}")
        elif kind == "enum":
            tag, inner, name = m.groups()
            if tag != name:
                raise HeaderError(f"{header_name}: enum {tag} is typedef'd as {name}")
            ty.enums.add(name)
            values = {}
            nxt = 0
            for entry in [e.strip() for e in inner.split(",") if e.strip()]:
                em = re.fullmatch(r"(\w+)(?:\s*=\s*(-?\d+))?", entry)
                if not em:
                    raise HeaderError(f"{header_name}: enum {name}: cannot parse '{entry}'")
                v = int(em.group(2)) if em.group(2) is not None else nxt
                values[em.group(1)] = v
                nxt = v + 1
            consts.append(f"\n# enum {name}")
            consts += [f"{k} = {v}" for k, v in values.items()]
            consts.append(f"{name.upper()}_NAMES = {{\n" + "".join(f"    {v}: {k!r},\n" for k, v in values.items()) + "}")
        elif kind == "opaque":
            tag, name = m.groups()
            if tag != name:
                raise HeaderError(f"{header_name}: struct {tag} is typedef'd as {name}")
            ty.opaque.add(name)
            body.append(f"class {name}(ctypes.Structure):\n    \"\"\"Opaque ``struct {name}`` (only ever behind a pointer).\"\"\"")
        elif kind == "struct":
            tag, inner, name = m.groups()
            if tag != name:
                raise HeaderError(f"{header_name}: struct {tag} is typedef'd as {name}")
            fields = [f for f in inner.split(";") if f.strip()]
            if not fields:
                raise HeaderError(f"{header_name}: struct {name} has no fields")
            lines = []
            for f in fields:
                if "(" in f or "," in f:
                    raise HeaderError(f"{header_name}: struct {name}: field '{' '.join(f.split())}' is not a plain declaration")
                fname, expr = ty.ctype(f, f"struct {name}")
                lines.append(f"        ({fname!r}, {expr}),")
            ty.structs.add(name)
            body.append(f"class {name}(ctypes.Structure):\n    \"\"\"``struct {name}``.\"\"\"\n\n    _fields_ = [\n"
                        + "\n".join(lines) + "\n    ]")
        elif kind == "fnptr":
            ret, name, params = m.groups()
            ret = " ".join(ret.split())
            if ret == "void":
                rexpr = "None"
            elif ret in SCALARS:
                rexpr = SCALARS[ret]
            else:
                raise HeaderError(f"{header_name}: {name}: unknown return type '{ret}'")
            args = []
            for p in [p for p in params.split(",") if p.strip()]:
                if p.strip() == "void":
                    continue
                args.append(ty.ctype(p, f"{name}", callback_param=True)[1])
            ty.fnptrs.add(name)
            body.append(f"{name} = ctypes.CFUNCTYPE({', '.join([rexpr] + args)})")
    if not ty.structs:
        raise HeaderError(f"{header_name}: no struct found: is this tfms3.h?")
    structs = ", ".join(repr(s) for s in sorted(ty.structs)) + ("," if len(ty.structs) == 1 else "")
    return (
        f"# GENERATED by bindings/python/gen_structs.py from {header_name}: do not edit.\n"
        "# After a header change run `make header` (or `python3 bindings/python/gen_structs.py`);\n"
        "# `make check-header` fails while this file is stale.\n"
        "\"\"\"ctypes mirrors of the constants, enums, structs and callback types of include/tfms3.h.\"\"\"\n\n"
        "import ctypes\n\n"
        + "\n".join(consts)
        + "\n\n\n"
        + "\n\n\n".join(body)
        + f"\n\n\n#: The structs passed by pointer (their layout is checked against the library at load).\nSTRUCTS = ({structs})\n"
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--header", type=Path, default=HEADER)
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--check", action="store_true", help="exit 1 if --out differs from what the header gives")
    a = ap.parse_args(argv)
    try:
        want = generate(a.header.read_text())
    except HeaderError as e:
        print(f"gen_structs.py: {e}", file=sys.stderr)
        return 2
    have = a.out.read_text() if a.out.exists() else None
    if a.check:
        if have != want:
            print(f"{a.out} is stale: run 'make header' (or python3 bindings/python/gen_structs.py) and commit it",
                  file=sys.stderr)
            return 1
        print(f"{a.out.name} is up to date")
        return 0
    if have != want:
        a.out.write_text(want)
        print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
