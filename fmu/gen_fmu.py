#!/usr/bin/env python3
"""Generate and package the tfms3 FMI 2.0 Co-Simulation FMUs.

Sub-commands (standard library only, no third-party imports):

  describe  write modelDescription.xml and the C header fmu_model.h (variable table, value
            references, GUID, sizes, bounds) for one FMU into --out-dir. The C sources in fmu/
            are compiled against that header, so the binary and the XML agree by construction
            (the GUID is a hash of the XML's variable list and is checked by fmi2Instantiate).
  pack      zip a folder holding modelDescription.xml, binaries/linux64/<id>.so and sources/
            (the C files, copied there by make) into an .fmu, with the folder's fmu_model.h as
            sources/fmu_model.h, copying resource files (e.g. a trained checkpoint) into
            resources/. Every <SourceFiles> entry of the XML must be in sources/.

Kinds (--kind):
  controller   TFMS3Controller: the TD3 / TFM-S3 agent (inputs obs[i], reward, terminated,
               truncated, obs_seq; outputs action[j], act_seq, diagnostics; parameters with the
               key names of tfms3_config_set).
  mujoco       a Gymnasium MuJoCo task (--task HalfCheetah-v5, ...): inputs action[j], act_seq;
               outputs obs[i], reward, terminated, truncated, obs_seq, diagnostics.
  point_mass   the 1-D point mass of envs/point_mass.h (known optimum), same interface.

Value references are unique across all variables of an FMU (vr = position in ModelVariables
minus one). See fmu/README.md for the co-simulation protocol (obs_seq / act_seq handshake).

generationDateAndTime is SOURCE_DATE_EPOCH (reproducible-builds.org) when set, else now; it
is left out of the GUID's hash, so the GUID depends only on what the binary is compiled
against. generationTool names the tfms3 version of Cargo.toml (or --tool-version).
"""
import argparse
import datetime
import hashlib
import os
import re
import sys
import uuid
import xml.etree.ElementTree as ET
import zipfile
from xml.sax.saxutils import quoteattr

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TOOL = "tfms3 fmu/gen_fmu.py"  # the header comment; the XML's generationTool adds the version

# FMI 2.0 units (section 2.2.2): name -> exponents of the SI base units (and rad).
UNITS = {
    "m": {"m": 1},
    "s": {"s": 1},
    "kg": {"kg": 1},
    "rad": {"rad": 1},
    "m/s": {"m": 1, "s": -1},
    "rad/s": {"rad": 1, "s": -1},
    "N": {"kg": 1, "m": 1, "s": -2},
    "N.m": {"kg": 1, "m": 2, "s": -2},
    "kg.m": {"kg": 1, "m": 1},
    "kg.m2": {"kg": 1, "m": 2},
}
# Dimensionless values (rewards, returns, normalized actions, quaternion components, counters,
# hyperparameters) carry no unit attribute at all: one rule for all of them.
NO_UNIT = None

# Per-task observation layout as (count, unit) runs, from the obs comments of envs/*.c.
# MuJoCo stores spatial vectors (cvel, cfrc_ext) rotation first: [angular(3), linear(3)];
# cinert per body is [inertia xx yy zz xy xz yz (6), mass * com (3), mass (1)]. A free joint's
# quaternion is dimensionless. Actions are the normalized motor controls (ctrl in [-1, 1],
# scaled by the actuator gear inside MuJoCo), hence no unit.
_BODY6 = [(3, "N.m"), (3, "N")]  # cfrc_ext of one body
OBS_UNITS = {
    # qpos[1:9]: rootz, rooty, 6 hinges; qvel[0:9]: rootx/rootz slides, rooty, 6 hinges
    "HalfCheetah-v5": [(1, "m"), (7, "rad"), (2, "m/s"), (7, "rad/s")],
    # qpos[2:15]: z, quaternion, 8 hinges; qvel: 3 linear, 3 angular, 8 hinges; cfrc_ext[1:14]
    "Ant-v5": [(1, "m"), (4, NO_UNIT), (8, "rad"), (3, "m/s"), (3, "rad/s"), (8, "rad/s")] + _BODY6 * 13,
    # qpos[2:24], qvel, cinert[1:14], cvel[1:14], qfrc_actuator[6:23] (hinges: torques), cfrc_ext[1:14]
    "Humanoid-v5": [(1, "m"), (4, NO_UNIT), (17, "rad"), (3, "m/s"), (3, "rad/s"), (17, "rad/s")]
    + [(6, "kg.m2"), (3, "kg.m"), (1, "kg")] * 13 + [(3, "rad/s"), (3, "m/s")] * 13 + [(17, "N.m")] + _BODY6 * 13,
}


def expand_units(runs):
    return [u for n, u in runs for _ in range(n)]


# The C files of each kind: what sources/ ships and <SourceFiles> lists (compilation units
# first, then the headers they include besides the generated fmu_model.h). tfms3.h goes
# with every kind: the point mass header includes it for its types (no library needed).
SOURCES = {
    "controller": (["controller.c", "fmu_common.c"], ["fmu_common.h", "tfms3.h"]),
    "mujoco": (["plant.c", "plant_mujoco.c", "fmu_common.c", "gym_env.c", "half_cheetah.c", "ant.c", "humanoid.c",
                "mjcf_loader.cc"],
               ["fmu_common.h", "plant_env.h", "gym_env.h", "mjcf_loader.h", "tfms3.h"]),
    "point_mass": (["plant.c", "plant_point_mass.c", "fmu_common.c"],
                   ["fmu_common.h", "plant_env.h", "point_mass.h", "tfms3.h"]),
}
# What the compile step needs besides sources/ (written to sources/README.txt).
SOURCES_README = {
    "controller": """TFMS3Controller links the tfms3 library (Rust, not in these sources). Build libtfms3.a from
the tfms3 repository (cargo build --release --lib) and link it after the objects, e.g.
with FMPy (0.3.32; its `fmpy compile` command ignores --cmake-options):

    from fmpy import extract
    from fmpy.build import build_platform_binary
    from fmpy.util import create_zip_archive
    d = extract("TFMS3Controller.fmu")
    build_platform_binary(d, cmake_options={"CMAKE_C_STANDARD_LIBRARIES:STRING":
        "/path/to/libtfms3.a -lgcc_s -lutil -lrt -lpthread -lm -ldl -lc"})
    create_zip_archive("TFMS3Controller.fmu", d)

or by hand: cc -shared -fPIC -I. -I<FMI 2.0 headers> controller.c fmu_common.c
libtfms3.a -lgcc_s -lutil -lrt -lpthread -lm -ldl -lc -o TFMS3Controller.so
""",
    "mujoco": """This plant runs on MuJoCo's C API (MuJoCo 2.2.2 or later: <mujoco/mujoco.h>, -lmujoco; Debian:
libmujoco-dev). All files are C but one: mjcf_loader.cc (C++17) keeps C++ exceptions of
MuJoCo's XML loader from unwinding into the host, so the plant links as C++ (or with -lstdc++).
Link -lmujoco after the objects, e.g. with FMPy (0.3.32; its `fmpy compile` command ignores
--cmake-options; CMake links the target as C++, so the libraries go in the CXX variable):

    from fmpy import extract
    from fmpy.build import build_platform_binary
    d = extract("HalfCheetah.fmu")
    build_platform_binary(d, cmake_options={"CMAKE_CXX_STANDARD_LIBRARIES:STRING": "-lmujoco -lm"})

(add -I/-L flags to CMAKE_C_FLAGS, CMAKE_CXX_FLAGS and CMAKE_SHARED_LINKER_FLAGS for a MuJoCo
outside the default paths). With plain `fmpy compile` the link succeeds but the binary does not name
libmujoco and fails to load, unless LDFLAGS="-Wl,--no-as-needed -lmujoco" is set.
""",
    "point_mass": """Pure C (C99 or later, libm only): `fmpy compile PointMass.fmu` builds it as it is.
""",
}


def tfms3_version():
    """The package version of the workspace's Cargo.toml (the first `version = ` line)."""
    path = os.path.join(ROOT, "Cargo.toml")
    try:
        with open(path) as f:
            for line in f:
                m = re.match(r'version\s*=\s*"([^"]+)"', line)
                if m:
                    return m.group(1)
    except OSError as e:
        raise SystemExit(f"cannot read the tfms3 version from {path}: {e}; pass --tool-version")
    raise SystemExit(f"no version line in {path}; pass --tool-version")


def generation_date():
    """xs:dateTime in UTC: SOURCE_DATE_EPOCH (reproducible builds) if set, else now."""
    sde = os.environ.get("SOURCE_DATE_EPOCH")
    if sde is not None and sde != "":
        if not re.fullmatch(r"[0-9]+", sde.strip()):
            raise SystemExit(f"SOURCE_DATE_EPOCH={sde!r}: must be a non-negative integer (seconds since 1970)")
        try:
            t = datetime.datetime.fromtimestamp(int(sde), tz=datetime.timezone.utc)
        except (OverflowError, OSError, ValueError):
            raise SystemExit(f"SOURCE_DATE_EPOCH={sde!r} is out of range")
    else:
        t = datetime.datetime.now(tz=datetime.timezone.utc)
    return t.strftime("%Y-%m-%dT%H:%M:%SZ")


def parse_bool(name, value):
    if isinstance(value, bool):
        return value
    text = str(value).strip().lower()
    if text in ("1", "true"):
        return True
    if text in ("0", "false"):
        return False
    raise SystemExit(f"--start {name}={value}: {name} is a Boolean, use true/false or 1/0")


def parse_int(name, value):
    try:
        return int(value)
    except ValueError:
        raise SystemExit(f"--start {name}={value}: {name} is an Integer")


def parse_real(name, value):
    try:
        return float(value)
    except ValueError:
        raise SystemExit(f"--start {name}={value}: {name} is a Real")

# Library defaults (tfms3_config_new); the test suite checks they match the library.
# Integer parameters, and Boolean ones (a bool start value).
CONTROLLER_INT_PARAMS = [
    # name, start, description
    ("mode", 0, "0 = train (tfms3_step: explore, store, update), 1 = act (tfms3_act: deterministic policy)"),
    ("seed", 0, "seed of a fresh agent (ignored when a checkpoint is loaded)"),
    ("train_steps", 0, "train mode: after this many training transitions, act deterministically from the next episode on (0 = train for the whole run)"),
    # A Boolean (a flag), kept at its place in the list so the value references stay put.
    ("sync", True, "true = obs_seq/act_seq handshake (needed with the SSP Jacobi master), false = every doStep is one env step"),
    ("start_steps", 25000, "tfms3_config key start_steps"),
    ("batch_size", 256, "tfms3_config key batch_size"),
    ("policy_delay", 2, "tfms3_config key policy_delay"),
    ("buffer_size", 1000000, "tfms3_config key buffer_size"),
    # The search (variant tfms3 / oneshot / random): streaming rounds on the FMU's own stream.
    ("search_start", 150000, "tfms3_config key search_start: training step of the first search round"),
    ("search_period", 10000, "tfms3_config key search_period: training steps between search rounds"),
    ("subspace_rank", 15, "tfms3_config key subspace_rank (r)"),
    ("context_size", 16, "tfms3_config key context_size (K, initial candidates of a round)"),
    ("inner_iters", 16, "tfms3_config key inner_iters (T, surrogate-guided candidates of a round)"),
    ("candidates", 256, "tfms3_config key candidates (N, screened per guided candidate)"),
    ("episodes_per_candidate", 1, "tfms3_config key episodes_per_candidate"),
    ("stream_window", 0, "tfms3_config key stream_window: evaluate a candidate over this many steps instead of an episode (0 = episodes)"),
]
CONTROLLER_REAL_PARAMS = [
    ("gamma", 0.99), ("tau", 0.005), ("lr_actor", 3e-4), ("lr_critic", 3e-4),
    ("policy_noise", 0.2), ("noise_clip", 0.5), ("expl_noise", 0.1),
]
CONTROLLER_STRING_PARAMS = [
    ("hidden_sizes", "256,256", "tfms3_config key hidden_sizes (comma-separated widths)"),
    ("variant", "td3", "tfms3_config key variant: td3 (no search), tfms3, oneshot or random"),
    ("surrogate", "pfn", "tfms3_config key surrogate: pfn (the PFN embedded in the library: the same weights on every machine), gp, or tabpfn"),
    ("search_mode", "stream", "tfms3_config key search_mode: stream (rounds on the FMU's own stream, one candidate per episode; the only mode an FMU can run, it owns no second environment)"),
    ("search_log", "", "absolute path of a search.jsonl to append one line per search round to; empty = no log"),
    ("config", "", "more tfms3_config keys as 'key=value;key=value' (applied last)"),
    ("checkpoint", "", "checkpoint to load: absolute path, or relative to the FMU's resources/; empty = resources/agent.tfms3 if packaged, else a fresh agent"),
    ("save_path", "", "absolute path to save the agent (tfms3_save) at fmi2Terminate; empty = do not save"),
]

MUJOCO_TASKS = {
    # Gymnasium id: (obs_dim, act_dim, xml file, model identifier)
    "HalfCheetah-v5": (17, 6, "half_cheetah.xml", "HalfCheetah"),
    "Ant-v5": (105, 8, "ant.xml", "Ant"),
    "Humanoid-v5": (348, 17, "humanoid.xml", "Humanoid"),
}


class Var:
    def __init__(self, name, type_, causality, variability, start=None, initial=None, desc="", unit=NO_UNIT):
        self.name, self.type, self.causality, self.variability = name, type_, causality, variability
        self.start, self.initial, self.desc, self.unit = start, initial, desc, unit
        if unit is not None and (type_ != "Real" or unit not in UNITS):
            raise ValueError(f"{name}: unit {unit!r} needs a Real and an entry in UNITS")
        self.vr = None


def controller_vars(obs_dim, act_dim, starts):
    v = []
    for i in range(obs_dim):
        v.append(Var(f"obs[{i}]", "Real", "input", "discrete", 0.0, desc=f"observation component {i}"))
    v.append(Var("reward", "Real", "input", "discrete", 0.0, desc="reward of the transition that led to obs"))
    # Flags are Booleans (FMPy's SSP master connects Boolean connectors as such).
    v.append(Var("terminated", "Boolean", "input", "discrete", False, desc="true = obs is terminal (no bootstrap)"))
    v.append(Var("truncated", "Boolean", "input", "discrete", False, desc="true = episode cut by a time limit (bootstrap)"))
    v.append(Var("obs_seq", "Real", "input", "discrete", 0.0, desc="sequence number of obs (sync = true); 0 = no observation yet"))
    for j in range(act_dim):
        v.append(Var(f"action[{j}]", "Real", "output", "discrete", initial="calculated", desc=f"action component {j}"))
    v.append(Var("act_seq", "Real", "output", "discrete", initial="calculated", desc="obs_seq of the observation the action answers"))
    v.append(Var("training", "Boolean", "output", "discrete", initial="calculated", desc="true while training, false while acting"))
    v.append(Var("env_steps", "Real", "output", "discrete", initial="calculated", desc="training transitions stored so far"))
    v.append(Var("episodes", "Real", "output", "discrete", initial="calculated", desc="episodes finished (train and act)"))
    v.append(Var("last_episode_return", "Real", "output", "discrete", initial="calculated", desc="return of the last finished episode"))
    v.append(Var("search_phase", "Boolean", "output", "discrete", initial="calculated", desc="true = a search round is evaluating a candidate (its actions, no exploration noise), false = training"))
    v.append(Var("search_round", "Real", "output", "discrete", initial="calculated", desc="the search round in progress (1 = the first), 0 while training"))
    v.append(Var("search_candidate", "Real", "output", "discrete", initial="calculated", desc="index of the candidate being evaluated (0-based), 0 while training"))
    v.append(Var("search_rounds", "Real", "output", "discrete", initial="calculated", desc="search rounds completed"))
    for name, start, desc in CONTROLLER_INT_PARAMS:
        if isinstance(start, bool):
            v.append(Var(name, "Boolean", "parameter", "fixed", parse_bool(name, starts.pop(name, start)), desc=desc))
        else:
            v.append(Var(name, "Integer", "parameter", "fixed", parse_int(name, starts.pop(name, start)), desc=desc))
    for name, start in CONTROLLER_REAL_PARAMS:
        v.append(Var(name, "Real", "parameter", "fixed", parse_real(name, starts.pop(name, start)), desc=f"tfms3_config key {name}"))
    for name, start, desc in CONTROLLER_STRING_PARAMS:
        v.append(Var(name, "String", "parameter", "fixed", str(starts.pop(name, start)), desc=desc))
    return v


def plant_vars(obs_dim, act_dim, kind, max_steps, starts, obs_units):
    v = []
    for j in range(act_dim):
        v.append(Var(f"action[{j}]", "Real", "input", "discrete", 0.0, desc=f"action component {j}"))
    v.append(Var("act_seq", "Real", "input", "discrete", 0.0, desc="obs_seq the action answers (sync = true)"))
    for i in range(obs_dim):
        v.append(Var(f"obs[{i}]", "Real", "output", "discrete", initial="calculated", desc=f"observation component {i}",
                     unit=obs_units[i]))
    v.append(Var("reward", "Real", "output", "discrete", initial="calculated", desc="reward of the last step (0 after a reset)"))
    v.append(Var("terminated", "Boolean", "output", "discrete", initial="calculated", desc="true = obs is terminal"))
    v.append(Var("truncated", "Boolean", "output", "discrete", initial="calculated", desc="true = time limit reached"))
    v.append(Var("obs_seq", "Real", "output", "discrete", initial="calculated", desc="sequence number of obs (1 = the first reset observation)"))
    v.append(Var("episode_return", "Real", "output", "discrete", initial="calculated", desc="return of the last finished episode"))
    v.append(Var("episodes", "Real", "output", "discrete", initial="calculated", desc="episodes finished"))
    v.append(Var("seed", "Integer", "parameter", "fixed", parse_int("seed", starts.pop("seed", 0)), desc="seed of the reset noise"))
    v.append(Var("sync", "Boolean", "parameter", "fixed", parse_bool("sync", starts.pop("sync", True)), desc="true = step only when act_seq == obs_seq (handshake), false = step at every doStep"))
    if kind == "mujoco":
        v.append(Var("max_episode_steps", "Integer", "parameter", "fixed", parse_int("max_episode_steps", starts.pop("max_episode_steps", max_steps)), desc="TimeLimit (0 = none)"))
        v.append(Var("model_path", "String", "parameter", "fixed", str(starts.pop("model_path", "")), desc="MJCF file; empty = the copy in resources/"))
    return v


def assign_vrs(variables):
    for k, var in enumerate(variables):
        var.vr = k


def xml_start(var):
    if var.start is None:
        return ""
    if var.type == "Real":
        return f" start={quoteattr(repr(float(var.start)))}"
    if var.type == "Integer":
        return f" start=\"{int(var.start)}\""
    if var.type == "Boolean":
        return f" start=\"{'true' if var.start else 'false'}\""
    return f" start={quoteattr(str(var.start))}"


def model_description(model_id, description, variables, guid, can_state, tool, sources, date=None):
    """The XML; date None leaves generationDateAndTime out (the GUID's hash input)."""
    date_attr = f' generationDateAndTime="{date}"' if date else ""
    lines = ['<?xml version="1.0" encoding="UTF-8"?>',
             f'<fmiModelDescription fmiVersion="2.0" modelName={quoteattr(model_id)} guid="{guid}"',
             f'  description={quoteattr(description)} generationTool={quoteattr(tool)}{date_attr}',
             '  variableNamingConvention="structured" numberOfEventIndicators="0">',
             f'  <CoSimulation modelIdentifier="{model_id}" canHandleVariableCommunicationStepSize="true"',
             f'    canGetAndSetFMUstate="{str(can_state).lower()}" canSerializeFMUstate="{str(can_state).lower()}"',
             '    canNotUseMemoryManagementFunctions="true">',
             '    <SourceFiles>']
    lines += [f'      <File name={quoteattr(name)}/>' for name in sources]
    lines += ['    </SourceFiles>',
              '  </CoSimulation>']
    used = sorted({v.unit for v in variables if v.unit})
    if used:  # the schema wants at least one Unit inside UnitDefinitions
        lines.append('  <UnitDefinitions>')
        for name in used:
            exps = " ".join(f'{k}="{e}"' for k, e in UNITS[name].items())
            lines += [f'    <Unit name={quoteattr(name)}>', f'      <BaseUnit {exps}/>', '    </Unit>']
        lines.append('  </UnitDefinitions>')
    lines += ['  <LogCategories>',
             '    <Category name="logStatusError" description="errors, with the tfms3 / MuJoCo message"/>',
             '    <Category name="logStatusWarning" description="warnings"/>',
             '    <Category name="logEvents" description="informational messages (episodes, loading, saving)"/>',
             '  </LogCategories>',
             '  <ModelVariables>']
    for var in variables:
        init = f' initial="{var.initial}"' if var.initial else ""
        lines.append(f'    <!-- index {var.vr + 1} -->')
        lines.append(f'    <ScalarVariable name={quoteattr(var.name)} valueReference="{var.vr}" '
                     f'causality="{var.causality}" variability="{var.variability}"{init} '
                     f'description={quoteattr(var.desc)}>')
        unit = f' unit={quoteattr(var.unit)}' if var.unit else ""
        lines.append(f'      <{var.type}{xml_start(var)}{unit}/>')
        lines.append('    </ScalarVariable>')
    lines.append('  </ModelVariables>')
    lines.append('  <ModelStructure>')
    outs = [v for v in variables if v.causality == "output"]
    lines.append('    <Outputs>')
    lines += [f'      <Unknown index="{v.vr + 1}"/>' for v in outs]
    lines.append('    </Outputs>')
    lines.append('    <InitialUnknowns>')
    lines += [f'      <Unknown index="{v.vr + 1}"/>' for v in outs if v.initial == "calculated"]
    lines.append('    </InitialUnknowns>')
    lines.append('  </ModelStructure>')
    lines.append('</fmiModelDescription>')
    return "\n".join(lines) + "\n"


def c_string(s):
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def c_ident(name):
    return "".join(ch if ch.isalnum() else "_" for ch in name).strip("_").upper()


def c_header(model_id, kind, variables, guid, obs_dim, act_dim, low, high, extra):
    types = {"Real": "FMU_REAL", "Integer": "FMU_INTEGER", "Boolean": "FMU_BOOLEAN", "String": "FMU_STRING"}
    caus = {"parameter": "FMU_PARAMETER", "input": "FMU_INPUT", "output": "FMU_OUTPUT"}
    h = [f"/* GENERATED by {TOOL} for {model_id} ({kind}); do not edit. */",
         "#ifndef FMU_MODEL_H", "#define FMU_MODEL_H",
         f"#define FMU_MODEL_IDENTIFIER {c_string(model_id)}",
         f"#define FMU_GUID {c_string(guid)}",
         f"#define FMU_NUM_VARS {len(variables)}",
         f"#define FMU_OBS_DIM {obs_dim}", f"#define FMU_ACT_DIM {act_dim}"]
    for k, val in extra.items():
        h.append(f"#define {k} {val}")
    seen = set()
    for var in variables:
        base = var.name.split("[")[0]
        if "[" in var.name:
            if base in seen:
                continue
            seen.add(base)
            h.append(f"#define FMU_VR_{c_ident(base)} {var.vr} /* first of {base}[] */")
        else:
            h.append(f"#define FMU_VR_{c_ident(base)} {var.vr}")
    if low is not None:
        h.append("static const double FMU_ACT_LOW[FMU_ACT_DIM] = {" + ", ".join(repr(float(x)) for x in low) + "};")
        h.append("static const double FMU_ACT_HIGH[FMU_ACT_DIM] = {" + ", ".join(repr(float(x)) for x in high) + "};")
    h.append("static const fmu_var FMU_VARS[FMU_NUM_VARS] = {")
    for var in variables:
        sr = float(var.start) if var.type == "Real" and var.start is not None else 0.0
        si = int(var.start) if var.type in ("Integer", "Boolean") and var.start is not None else 0
        ss = c_string(str(var.start)) if var.type == "String" else "NULL"
        h.append(f"    {{{c_string(var.name)}, {types[var.type]}, {caus[var.causality]}, {sr!r}, {si}, {ss}}},")
    h.append("};")
    h.append("#endif")
    return "\n".join(h) + "\n"


def parse_bounds(text, n):
    try:
        vals = [float(x) for x in text.split(",")]
    except ValueError:
        raise SystemExit(f"bounds: {text!r} is not one number or comma-separated numbers")
    if len(vals) == 1:
        vals *= n
    if len(vals) != n:
        raise SystemExit(f"bounds: expected 1 or {n} values, got {len(vals)}")
    return vals


def cmd_describe(a):
    starts = {}
    for item in a.start or []:
        if "=" not in item:
            raise SystemExit(f"--start expects name=value, got {item!r}")
        k, val = item.split("=", 1)
        starts[k] = val
    low = high = None
    extra = {}
    if a.kind == "controller":
        if a.obs_dim < 1 or a.act_dim < 1:
            raise SystemExit("--obs-dim and --act-dim must be >= 1")
        obs_dim, act_dim = a.obs_dim, a.act_dim
        low, high = parse_bounds(a.low, act_dim), parse_bounds(a.high, act_dim)
        if any(not (lo < hi) for lo, hi in zip(low, high)):
            raise SystemExit("every action bound needs low < high")
        model_id = a.model_id or "TFMS3Controller"
        desc = f"tfms3 TD3/TFM-S3 controller, {obs_dim} observations, {act_dim} actions"
        variables = controller_vars(obs_dim, act_dim, starts)
        can_state = True
    elif a.kind == "mujoco":
        if a.task not in MUJOCO_TASKS:
            raise SystemExit(f"unknown --task {a.task!r}; known: {', '.join(MUJOCO_TASKS)}")
        obs_dim, act_dim, xml, mid = MUJOCO_TASKS[a.task]
        model_id = a.model_id or mid
        desc = f"Gymnasium {a.task} on the MuJoCo C API (tfms3 envs/), self-resetting"
        variables = plant_vars(obs_dim, act_dim, "mujoco", 1000, starts, expand_units(OBS_UNITS[a.task]))
        extra = {"PLANT_TASK_NAME": c_string(a.task), "PLANT_XML_FILE": c_string(xml)}
        can_state = False
    else:
        obs_dim, act_dim = 1, 1
        model_id = a.model_id or "PointMass"
        desc = "1-D point mass x' = clamp(x + 0.1 a, -2, 2), reward -x'^2, 50-step episodes, self-resetting"
        variables = plant_vars(1, 1, "point_mass", 50, starts, ["m"])  # x: a position
        can_state = False
    if starts:
        raise SystemExit(f"--start: unknown variable(s) {', '.join(sorted(starts))}")
    assign_vrs(variables)
    tool = f"tfms3 {a.tool_version or tfms3_version()} (fmu/gen_fmu.py)"
    date = generation_date()
    units, headers = SOURCES[a.kind]
    # The GUID is a hash of everything the binary is compiled against (not of the date).
    digest = hashlib.sha256(model_description(model_id, desc, variables, "", can_state, tool, units).encode()
                            + repr((low, high, extra)).encode()).digest()
    guid = "{" + str(uuid.UUID(bytes=digest[:16])) + "}"
    os.makedirs(os.path.join(a.out_dir, "sources"), exist_ok=True)
    with open(os.path.join(a.out_dir, "modelDescription.xml"), "w") as f:
        f.write(model_description(model_id, desc, variables, guid, can_state, tool, units, date))
    with open(os.path.join(a.out_dir, "fmu_model.h"), "w") as f:
        f.write(c_header(model_id, a.kind, variables, guid, obs_dim, act_dim, low, high, extra))
    # sources/: make copies the C files here; pack adds fmu_model.h and checks the list.
    with open(os.path.join(a.out_dir, "sources", "README.txt"), "w") as f:
        f.write(f"Sources of {model_id} (FMI 2.0 Co-Simulation). Compile: {' '.join(units)}\n"
                f"(headers: fmu_model.h {' '.join(headers)}; the FMI 2.0 headers come from the importing tool).\n\n"
                + SOURCES_README[a.kind])
    print(f"{model_id}: {len(variables)} variables, guid {guid} -> {a.out_dir}")


def zip_time():
    """Timestamp of the zip entries: SOURCE_DATE_EPOCH if set (zip cannot go before 1980)."""
    sde = os.environ.get("SOURCE_DATE_EPOCH")
    if not sde:
        return None
    t = datetime.datetime.strptime(generation_date(), "%Y-%m-%dT%H:%M:%SZ")
    return max(t.timetuple()[:6], (1980, 1, 1, 0, 0, 0))


def cmd_pack(a):
    md = os.path.join(a.dir, "modelDescription.xml")
    if not os.path.isfile(md):
        raise SystemExit(f"{md} missing: run 'describe' first")
    binaries = os.path.join(a.dir, "binaries")
    sos = sorted(os.path.join(r, f) for r, _, fs in os.walk(binaries) for f in fs if f.endswith(".so"))
    if not sos:
        raise SystemExit(f"no binaries/linux64/*.so under {a.dir}")
    # sources/: the folder's files (copied there by make) plus the generated header; every
    # <SourceFiles> entry must be among them, or the FMU could not be compiled from them.
    srcdir = os.path.join(a.dir, "sources")
    header = os.path.join(a.dir, "fmu_model.h")
    if not os.path.isfile(header):
        raise SystemExit(f"{header} missing: run 'describe' first")
    sources = {"fmu_model.h": header}
    if os.path.isdir(srcdir):
        for name in sorted(os.listdir(srcdir)):
            if os.path.isfile(os.path.join(srcdir, name)) and name != "fmu_model.h":
                sources[name] = os.path.join(srcdir, name)
    try:
        declared = [f.get("name") for f in ET.parse(md).getroot().iterfind("CoSimulation/SourceFiles/File")]
    except ET.ParseError as e:
        raise SystemExit(f"{md}: {e}")
    missing = [n for n in declared if n not in sources]
    if missing:
        raise SystemExit(f"{srcdir} lacks {', '.join(missing)} (listed in <SourceFiles>): copy the C sources "
                         "there first (make fmu does)")
    resources = []
    for item in a.resource or []:
        src, _, name = item.partition("=")
        if not os.path.isfile(src):
            raise SystemExit(f"resource {src} not found")
        resources.append((src, "resources/" + (name or os.path.basename(src))))
    os.makedirs(os.path.dirname(os.path.abspath(a.out)), exist_ok=True)
    when = zip_time()

    def add(z, arcname, path=None, data=None):
        if path is not None:
            with open(path, "rb") as f:
                data = f.read()
        if when:
            info = zipfile.ZipInfo(arcname, date_time=when)
        elif path is not None:
            info = zipfile.ZipInfo.from_file(path, arcname)
        else:
            info = zipfile.ZipInfo(arcname, date_time=datetime.datetime.now().timetuple()[:6])
        info.compress_type = zipfile.ZIP_DEFLATED
        info.external_attr = (0o755 if arcname.endswith(".so") else 0o644) << 16
        z.writestr(info, data)

    tmp = a.out + ".tmp"
    try:
        with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
            add(z, "modelDescription.xml", md)
            for so in sos:
                add(z, os.path.relpath(so, a.dir).replace(os.sep, "/"), so)
            for name, path in sources.items():
                add(z, "sources/" + name, path)
            for src, arcname in resources:
                add(z, arcname, src)
            if not resources:
                add(z, "resources/README.txt", data=b"resources of this FMU (none packaged)\n")
        os.replace(tmp, a.out)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
    print(f"packed {a.out}")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    d = sub.add_parser("describe", help="write modelDescription.xml + fmu_model.h")
    d.add_argument("--kind", choices=["controller", "mujoco", "point_mass"], required=True)
    d.add_argument("--obs-dim", type=int, default=17)
    d.add_argument("--act-dim", type=int, default=6)
    d.add_argument("--low", default="-1", help="lower action bound(s): one value or act-dim comma-separated")
    d.add_argument("--high", default="1", help="upper action bound(s)")
    d.add_argument("--task", default="HalfCheetah-v5")
    d.add_argument("--model-id", default=None)
    d.add_argument("--start", action="append", help="override a start value: name=value (repeatable)")
    d.add_argument("--out-dir", required=True)
    d.add_argument("--tool-version", default=None, help="tfms3 version for generationTool (default: Cargo.toml's)")
    k = sub.add_parser("pack", help="zip a described + compiled FMU folder")
    k.add_argument("--dir", required=True)
    k.add_argument("--out", required=True)
    k.add_argument("--resource", action="append", help="file[=name]: copy into resources/ (repeatable)")
    k.add_argument("--checkpoint", help="a tfms3 checkpoint, packaged as resources/agent.tfms3")
    a = p.parse_args(argv)
    if a.cmd == "describe":
        cmd_describe(a)
    else:
        if a.checkpoint:
            a.resource = (a.resource or []) + [a.checkpoint + "=agent.tfms3"]
        cmd_pack(a)


if __name__ == "__main__":
    sys.exit(main())
