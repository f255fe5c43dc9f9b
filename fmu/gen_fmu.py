#!/usr/bin/env python3
"""Generate and package the tfms3 FMI 2.0 Co-Simulation FMUs.

Sub-commands (standard library only, no third-party imports):

  describe  write modelDescription.xml and the C header fmu_model.h (variable table, value
            references, GUID, sizes, bounds) for one FMU into --out-dir. The C sources in fmu/
            are compiled against that header, so the binary and the XML agree by construction
            (the GUID is a hash of the XML's variable list and is checked by fmi2Instantiate).
  pack      zip a folder holding modelDescription.xml and binaries/linux64/<id>.so into an
            .fmu, copying resource files (e.g. a trained checkpoint) into resources/.

Kinds (--kind):
  controller   TFMS3Controller: the TD3 / TFM-S3 agent (inputs obs[i], reward, terminated,
               truncated, obs_seq; outputs action[j], act_seq, diagnostics; parameters with the
               key names of tfms3_config_set).
  mujoco       a Gymnasium MuJoCo task (--task HalfCheetah-v5, ...): inputs action[j], act_seq;
               outputs obs[i], reward, terminated, truncated, obs_seq, diagnostics.
  point_mass   the 1-D point mass of envs/point_mass.h (known optimum), same interface.

Value references are unique across all variables of an FMU (vr = position in ModelVariables
minus one). See fmu/README.md for the co-simulation protocol (obs_seq / act_seq handshake).
"""
import argparse
import hashlib
import os
import sys
import uuid
import zipfile
from xml.sax.saxutils import quoteattr

TOOL = "tfms3 fmu/gen_fmu.py"

# Library defaults (tfms3_config_new); the test suite checks they match the library.
CONTROLLER_INT_PARAMS = [
    # name, start, description
    ("mode", 0, "0 = train (tfms3_step: explore, store, update), 1 = act (tfms3_act: deterministic policy)"),
    ("seed", 0, "seed of a fresh agent (ignored when a checkpoint is loaded)"),
    ("train_steps", 0, "train mode: after this many training transitions, act deterministically from the next episode on (0 = train for the whole run)"),
    ("sync", 1, "1 = obs_seq/act_seq handshake (needed with the SSP Jacobi master), 0 = every doStep is one env step"),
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
    def __init__(self, name, type_, causality, variability, start=None, initial=None, desc=""):
        self.name, self.type, self.causality, self.variability = name, type_, causality, variability
        self.start, self.initial, self.desc = start, initial, desc
        self.vr = None


def controller_vars(obs_dim, act_dim, starts):
    v = []
    for i in range(obs_dim):
        v.append(Var(f"obs[{i}]", "Real", "input", "discrete", 0.0, desc=f"observation component {i}"))
    v.append(Var("reward", "Real", "input", "discrete", 0.0, desc="reward of the transition that led to obs"))
    v.append(Var("terminated", "Real", "input", "discrete", 0.0, desc="1 = obs is terminal (no bootstrap), 0 = not"))
    v.append(Var("truncated", "Real", "input", "discrete", 0.0, desc="1 = episode cut by a time limit (bootstrap), 0 = not"))
    v.append(Var("obs_seq", "Real", "input", "discrete", 0.0, desc="sequence number of obs (sync = 1); 0 = no observation yet"))
    for j in range(act_dim):
        v.append(Var(f"action[{j}]", "Real", "output", "discrete", initial="calculated", desc=f"action component {j}"))
    v.append(Var("act_seq", "Real", "output", "discrete", initial="calculated", desc="obs_seq of the observation the action answers"))
    v.append(Var("training", "Real", "output", "discrete", initial="calculated", desc="1 while training, 0 while acting"))
    v.append(Var("env_steps", "Real", "output", "discrete", initial="calculated", desc="training transitions stored so far"))
    v.append(Var("episodes", "Real", "output", "discrete", initial="calculated", desc="episodes finished (train and act)"))
    v.append(Var("last_episode_return", "Real", "output", "discrete", initial="calculated", desc="return of the last finished episode"))
    v.append(Var("search_phase", "Real", "output", "discrete", initial="calculated", desc="0 = training, 1 = a search round is evaluating a candidate (its actions, no exploration noise)"))
    v.append(Var("search_round", "Real", "output", "discrete", initial="calculated", desc="the search round in progress (1 = the first), 0 while training"))
    v.append(Var("search_candidate", "Real", "output", "discrete", initial="calculated", desc="index of the candidate being evaluated (0-based), 0 while training"))
    v.append(Var("search_rounds", "Real", "output", "discrete", initial="calculated", desc="search rounds completed"))
    for name, start, desc in CONTROLLER_INT_PARAMS:
        v.append(Var(name, "Integer", "parameter", "fixed", int(starts.pop(name, start)), desc=desc))
    for name, start in CONTROLLER_REAL_PARAMS:
        v.append(Var(name, "Real", "parameter", "fixed", float(starts.pop(name, start)), desc=f"tfms3_config key {name}"))
    for name, start, desc in CONTROLLER_STRING_PARAMS:
        v.append(Var(name, "String", "parameter", "fixed", str(starts.pop(name, start)), desc=desc))
    return v


def plant_vars(obs_dim, act_dim, kind, max_steps, starts):
    v = []
    for j in range(act_dim):
        v.append(Var(f"action[{j}]", "Real", "input", "discrete", 0.0, desc=f"action component {j}"))
    v.append(Var("act_seq", "Real", "input", "discrete", 0.0, desc="obs_seq the action answers (sync = 1)"))
    for i in range(obs_dim):
        v.append(Var(f"obs[{i}]", "Real", "output", "discrete", initial="calculated", desc=f"observation component {i}"))
    v.append(Var("reward", "Real", "output", "discrete", initial="calculated", desc="reward of the last step (0 after a reset)"))
    v.append(Var("terminated", "Real", "output", "discrete", initial="calculated", desc="1 = obs is terminal"))
    v.append(Var("truncated", "Real", "output", "discrete", initial="calculated", desc="1 = time limit reached"))
    v.append(Var("obs_seq", "Real", "output", "discrete", initial="calculated", desc="sequence number of obs (1 = the first reset observation)"))
    v.append(Var("episode_return", "Real", "output", "discrete", initial="calculated", desc="return of the last finished episode"))
    v.append(Var("episodes", "Real", "output", "discrete", initial="calculated", desc="episodes finished"))
    v.append(Var("seed", "Integer", "parameter", "fixed", int(starts.pop("seed", 0)), desc="seed of the reset noise"))
    v.append(Var("sync", "Integer", "parameter", "fixed", int(starts.pop("sync", 1)), desc="1 = step only when act_seq == obs_seq (handshake), 0 = step at every doStep"))
    if kind == "mujoco":
        v.append(Var("max_episode_steps", "Integer", "parameter", "fixed", int(starts.pop("max_episode_steps", max_steps)), desc="TimeLimit (0 = none)"))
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
    return f" start={quoteattr(str(var.start))}"


def model_description(model_id, description, variables, guid, can_state):
    lines = ['<?xml version="1.0" encoding="UTF-8"?>',
             f'<fmiModelDescription fmiVersion="2.0" modelName={quoteattr(model_id)} guid="{guid}"',
             f'  description={quoteattr(description)} generationTool="{TOOL}"',
             '  variableNamingConvention="structured" numberOfEventIndicators="0">',
             f'  <CoSimulation modelIdentifier="{model_id}" canHandleVariableCommunicationStepSize="true"',
             f'    canGetAndSetFMUstate="{str(can_state).lower()}" canSerializeFMUstate="{str(can_state).lower()}"',
             '    canNotUseMemoryManagementFunctions="true"/>',
             '  <LogCategories>',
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
        lines.append(f'      <{var.type}{xml_start(var)}/>')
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
    vals = [float(x) for x in text.split(",")]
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
        variables = plant_vars(obs_dim, act_dim, "mujoco", 1000, starts)
        extra = {"PLANT_TASK_NAME": c_string(a.task), "PLANT_XML_FILE": c_string(xml)}
        can_state = False
    else:
        obs_dim, act_dim = 1, 1
        model_id = a.model_id or "PointMass"
        desc = "1-D point mass x' = clamp(x + 0.1 a, -2, 2), reward -x'^2, 50-step episodes, self-resetting"
        variables = plant_vars(1, 1, "point_mass", 50, starts)
        can_state = False
    if starts:
        raise SystemExit(f"--start: unknown variable(s) {', '.join(sorted(starts))}")
    assign_vrs(variables)
    # The GUID is a hash of everything the binary is compiled against.
    digest = hashlib.sha256(model_description(model_id, desc, variables, "", can_state).encode()
                            + repr((low, high, extra)).encode()).digest()
    guid = "{" + str(uuid.UUID(bytes=digest[:16])) + "}"
    os.makedirs(a.out_dir, exist_ok=True)
    with open(os.path.join(a.out_dir, "modelDescription.xml"), "w") as f:
        f.write(model_description(model_id, desc, variables, guid, can_state))
    with open(os.path.join(a.out_dir, "fmu_model.h"), "w") as f:
        f.write(c_header(model_id, a.kind, variables, guid, obs_dim, act_dim, low, high, extra))
    print(f"{model_id}: {len(variables)} variables, guid {guid} -> {a.out_dir}")


def cmd_pack(a):
    md = os.path.join(a.dir, "modelDescription.xml")
    if not os.path.isfile(md):
        raise SystemExit(f"{md} missing: run 'describe' first")
    binaries = os.path.join(a.dir, "binaries")
    sos = [os.path.join(r, f) for r, _, fs in os.walk(binaries) for f in fs if f.endswith(".so")]
    if not sos:
        raise SystemExit(f"no binaries/linux64/*.so under {a.dir}")
    os.makedirs(os.path.dirname(os.path.abspath(a.out)), exist_ok=True)
    tmp = a.out + ".tmp"
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
        z.write(md, "modelDescription.xml")
        for so in sos:
            z.write(so, os.path.relpath(so, a.dir))
        for item in a.resource or []:
            src, _, name = item.partition("=")
            if not os.path.isfile(src):
                raise SystemExit(f"resource {src} not found")
            z.write(src, "resources/" + (name or os.path.basename(src)))
        if not a.resource:
            z.writestr("resources/README.txt", "resources of this FMU (none packaged)\n")
    os.replace(tmp, a.out)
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
