"""FMI 2.0 Co-Simulation FMUs of tfms3, exercised through FMPy.

- every FMU passes `fmpy validate`, has unique value references and names, exports all 34
  fmi2 functions and nothing else, and the controller binary does not need libtfms3.so;
- physical variables carry units defined in <UnitDefinitions> (FMI 2.0 base-unit exponents),
  generationDateAndTime is an xs:dateTime in UTC (SOURCE_DATE_EPOCH honoured), flags are
  Booleans that get and set through FMPy, and sources/ holds every <SourceFiles> entry;
- the controller's parameter start values equal the library defaults (tfms3_config_get);
- act mode reproduces tfms3_act exactly, for a fresh agent and for a packaged checkpoint;
- bad parameters fail initialization with a logged reason (no crash);
- FMU states (get/set and serialize) restore the training agent bit for bit.
"""
import ctypes
import datetime
import os
import re
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
import zipfile

import numpy as np
import pytest
from fmpy import read_model_description, extract
from fmpy.fmi2 import FMU2Slave
from fmpy.validation import validate_fmu

from conftest import simulate, ALL_FMUS, CONTROLLER, CONTROLLER_PM, HALF_CHEETAH, POINT_MASS, ROOT, STAGE_DIR, require

FMI2_FUNCTIONS = """CancelStep DeSerializeFMUstate DoStep EnterInitializationMode ExitInitializationMode
FreeFMUstate FreeInstance GetBoolean GetBooleanStatus GetDirectionalDerivative GetFMUstate GetInteger
GetIntegerStatus GetReal GetRealOutputDerivatives GetRealStatus GetStatus GetString GetStringStatus
GetTypesPlatform GetVersion Instantiate Reset SerializeFMUstate SerializedFMUstateSize SetBoolean
SetDebugLogging SetFMUstate SetInteger SetReal SetRealInputDerivatives SetString SetupExperiment
Terminate""".split()


def fmu_ids():
    return [p.parent.name + "/" + p.name if p.parent.name in ("pm", "test") else p.name for p in ALL_FMUS]


@pytest.mark.parametrize("fmu", ALL_FMUS, ids=fmu_ids())
def test_validate(fmu):
    problems = validate_fmu(require(fmu))
    assert problems == [], problems


@pytest.mark.parametrize("fmu", ALL_FMUS, ids=fmu_ids())
def test_unique_value_references_and_names(fmu):
    with zipfile.ZipFile(require(fmu)) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
    svs = list(root.iter("ScalarVariable"))
    vrs = [int(sv.get("valueReference")) for sv in svs]
    names = [sv.get("name") for sv in svs]
    dup_vr = sorted({v for v in vrs if vrs.count(v) > 1})
    dup_names = sorted({n for n in names if names.count(n) > 1})
    assert not dup_vr, f"duplicate value references {dup_vr}"
    assert not dup_names, f"duplicate names {dup_names}"
    # ModelStructure/Outputs lists exactly the outputs, each once.
    outputs = [k + 1 for k, sv in enumerate(svs) if sv.get("causality") == "output"]
    listed = [int(u.get("index")) for u in root.find("ModelStructure/Outputs")]
    assert listed == outputs


@pytest.mark.parametrize("fmu", ALL_FMUS, ids=fmu_ids())
def test_binary_exports_exactly_the_fmi2_functions(fmu, tmp_path):
    md = read_model_description(require(fmu))
    mid = md.coSimulation.modelIdentifier
    with zipfile.ZipFile(fmu) as z:
        z.extract(f"binaries/linux64/{mid}.so", tmp_path)
    so = tmp_path / "binaries" / "linux64" / f"{mid}.so"
    lib = ctypes.CDLL(str(so))
    for name in FMI2_FUNCTIONS:
        assert hasattr(lib, "fmi2" + name), f"fmi2{name} missing"
    nm = shutil.which("nm")
    if nm:
        out = subprocess.run([nm, "-D", "--defined-only", str(so)], capture_output=True, text=True, check=True).stdout
        exported = sorted(line.split()[-1] for line in out.splitlines() if line.split()[1:2] == ["T"])
        assert exported == sorted("fmi2" + n for n in FMI2_FUNCTIONS)
    ldd = subprocess.run(["ldd", str(so)], capture_output=True, text=True).stdout
    assert "tfms3" not in ldd, ldd  # libtfms3.a is linked statically


def start_values(fmu):
    return {v.name: v for v in read_model_description(require(fmu)).modelVariables}


def test_parameter_starts_are_the_library_defaults(tfms3):
    """The controller's hyperparameter start values must equal tfms3_config_new()'s."""
    cfg = tfms3.config_new()
    variables = start_values(CONTROLLER)
    keys = ["seed", "start_steps", "batch_size", "policy_delay", "buffer_size", "gamma", "tau", "lr_actor",
            "lr_critic", "policy_noise", "noise_clip", "expl_noise", "hidden_sizes"]
    for key in keys:
        lib = tfms3.config_get(cfg, key)
        start = variables[key].start
        if variables[key].type == "Real":
            assert float(start) == float(lib), key
        elif variables[key].type == "Integer":
            assert int(start) == int(lib), key
        else:
            assert start.replace(" ", "") == lib.replace(" ", ""), key


def obs_input(rng, n, dim, dt):
    dtype = [("time", np.float64)] + [(f"obs[{i}]", np.float64) for i in range(dim)]
    sig = np.zeros(n, dtype=dtype)
    sig["time"] = np.arange(n) * dt
    obs = rng.normal(0, 1.5, (n, dim))
    for i in range(dim):
        sig[f"obs[{i}]"] = obs[:, i]
    return sig, obs


def simulate_act(fmu, obs_sig, n, dt, act_dim, start, log=None):
    res = simulate(fmu, stop_time=(n - 1) * dt, step_size=dt, output_interval=dt, input=obs_sig,
                       start_values=start, fmi_type="CoSimulation", log=log,
                       output=[f"action[{j}]" for j in range(act_dim)])
    return np.stack([res[f"action[{j}]"] for j in range(act_dim)], axis=1)


def test_act_mode_reproduces_tfms3_act(tfms3):
    """simulate_fmu in act mode gives exactly tfms3_act of an agent built from the same config."""
    n, dt, rng = 40, 0.05, np.random.default_rng(7)
    sig, obs = obs_input(rng, n, 17, dt)
    actions = simulate_act(require(CONTROLLER), sig, n, dt, 6, {"mode": 1, "sync": 0, "seed": 3})
    agent = tfms3.agent_new(tfms3.config(seed=3), 17, 6)
    try:
        ref = np.array([tfms3.act(agent, list(o), 6) for o in obs])
    finally:
        tfms3.free(agent)
    # Recording lag: the row at t_{k+1} shows the action computed from obs(t_k).
    assert actions.shape == (n, 6)
    np.testing.assert_array_equal(actions[1:], ref[:-1])
    assert np.all(actions[0] == 0.0)
    assert np.ptp(ref[:, 0]) > 1e-4  # the observations actually change the action


def make_checkpoint(tfms3, path, obs_dim, act_dim, seed, hidden="32"):
    agent = tfms3.agent_new(tfms3.config(seed=seed, hidden_sizes=hidden), obs_dim, act_dim)
    tfms3.perturb_actor(agent, np.random.default_rng(seed), 0.3)  # a "trained" policy != any fresh one
    tfms3.save(agent, path)
    return agent


def test_packaged_checkpoint_is_loaded_from_resources(tfms3, tmp_path):
    ck = tmp_path / "trained.tfms3"
    agent = make_checkpoint(tfms3, ck, 17, 6, seed=11)
    out = tmp_path / "TFMS3Controller.fmu"
    subprocess.run([sys.executable, str(ROOT / "fmu" / "gen_fmu.py"), "pack", "--dir",
                    str(STAGE_DIR / "TFMS3Controller_test"), "--out", str(out), "--checkpoint", str(ck)], check=True)
    with zipfile.ZipFile(out) as z:
        assert "resources/agent.tfms3" in z.namelist()
    assert validate_fmu(str(out)) == []
    n, dt = 30, 0.1
    sig, obs = obs_input(np.random.default_rng(3), n, 17, dt)
    try:
        ref = np.array([tfms3.act(agent, list(o), 6) for o in obs])
    finally:
        tfms3.free(agent)
    packaged = simulate_act(str(out), sig, n, dt, 6, {"mode": 1, "sync": 0})
    np.testing.assert_array_equal(packaged[1:], ref[:-1])
    # The same checkpoint by absolute path into the plain FMU, and by a resources-relative path.
    absolute = simulate_act(require(CONTROLLER), sig, n, dt, 6, {"mode": 1, "sync": 0, "checkpoint": str(ck)})
    np.testing.assert_array_equal(absolute, packaged)
    relative = simulate_act(str(out), sig, n, dt, 6, {"mode": 1, "sync": 0, "checkpoint": "agent.tfms3"})
    np.testing.assert_array_equal(relative, packaged)


BAD_CONTROLLER_PARAMS = [
    ({"checkpoint": "/nonexistent/agent.tfms3"}, r"checkpoint file not found: '/nonexistent/agent.tfms3'"),
    ({"checkpoint": "missing.tfms3"}, r"checkpoint file not found: '.*/resources/missing.tfms3'"),
    ({"batch_size": 0}, r"'batch_size' = '0' rejected"),
    ({"hidden_sizes": "abc"}, r"'hidden_sizes' = 'abc' rejected"),
    ({"lr_actor": -1.0}, r"'lr_actor' = '-1' rejected"),
    ({"config": "no_such_key=1"}, r"no_such_key"),
    ({"config": "gamma"}, r"not key=value"),
    ({"mode": 7}, r"'mode' = 7"),
    ({"train_steps": -5}, r"'train_steps' = -5"),
    ({"save_path": "relative/agent.tfms3"}, r"must be an absolute path"),
]


@pytest.mark.parametrize("start,pattern", BAD_CONTROLLER_PARAMS, ids=[str(s) for s, _ in BAD_CONTROLLER_PARAMS])
def test_bad_controller_parameters_fail_initialization(start, pattern, log):
    with pytest.raises(Exception):
        simulate(require(CONTROLLER), stop_time=0.1, step_size=0.1, start_values=start,
                     fmi_type="CoSimulation", log=log)
    assert re.search(pattern, log.text()), log.text()


def test_checkpoint_of_other_sizes_is_refused(tfms3, tmp_path, log):
    ck = tmp_path / "pm.tfms3"
    tfms3.free(make_checkpoint(tfms3, ck, 1, 1, seed=1))
    with pytest.raises(Exception):
        simulate(require(CONTROLLER), stop_time=0.1, step_size=0.1, start_values={"checkpoint": str(ck)},
                     fmi_type="CoSimulation", log=log)
    assert "is for 1 observations / 1 actions, this FMU has 17 / 6" in log.text(), log.text()


def test_corrupt_checkpoint_is_refused(tmp_path, log):
    ck = tmp_path / "bad.tfms3"
    ck.write_bytes(b"not a checkpoint" * 10)
    with pytest.raises(Exception):
        simulate(require(CONTROLLER), stop_time=0.1, step_size=0.1, start_values={"checkpoint": str(ck)},
                     fmi_type="CoSimulation", log=log)
    assert "loading the checkpoint failed" in log.text(), log.text()


@pytest.mark.parametrize("start,pattern", [
    ({"model_path": "/nonexistent/half_cheetah.xml"}, r"cannot load MJCF '/nonexistent/half_cheetah.xml'"),
    ({"max_episode_steps": -1}, r"'max_episode_steps' = -1"),
    ({"seed": -1}, r"'seed' = -1"),
])
def test_bad_plant_parameters_fail_initialization(start, pattern, log):
    with pytest.raises(Exception):
        simulate(require(HALF_CHEETAH), stop_time=0.1, step_size=0.05, start_values=start,
                     fmi_type="CoSimulation", log=log)
    assert re.search(pattern, log.text()), log.text()


def test_wrong_guid_is_refused(log):
    md = read_model_description(require(CONTROLLER))
    unzipdir = extract(str(CONTROLLER))
    try:
        fmu = FMU2Slave(guid="{00000000-0000-0000-0000-000000000000}", unzipDirectory=unzipdir,
                        modelIdentifier=md.coSimulation.modelIdentifier, instanceName="c")
        with pytest.raises(Exception):
            fmu.instantiate(callbacks=log.callbacks())
        assert "does not match this binary's" in log.text(), log.text()
    finally:
        shutil.rmtree(unzipdir, ignore_errors=True)


def open_slave(fmu_path, name, log=None):
    md = read_model_description(fmu_path)
    unzipdir = extract(fmu_path)
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir, modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName=name)
    fmu.instantiate(callbacks=log.callbacks() if log else None)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    return fmu, vr, unzipdir


def test_fmu_state_restores_training_exactly():
    """Train mode through FMU2Slave (sync = 0, the point-mass dynamics fed by hand); a state
    taken mid-run and restored (directly and via serialization) replays identical actions."""
    fmu, vr, unzipdir = open_slave(require(CONTROLLER_PM), "ctrl")
    try:
        fmu.setupExperiment(startTime=0)
        fmu.setBoolean([vr["sync"]], [False])
        fmu.setInteger([vr["start_steps"], vr["batch_size"], vr["seed"]], [50, 16, 4])
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        x, t, h = 0.5, 0.0, 0.1
        ins = [vr["obs[0]"], vr["reward"]]
        flags = [vr["terminated"], vr["truncated"]]

        def run(k0, k1, x, first):
            acts = []
            for k in range(k0, k1):
                trunc = (k + 1) % 25 == 0
                fmu.setReal(ins, [x, -x * x if not first else 0.0])
                fmu.setBoolean(flags, [False, trunc and not first])
                fmu.doStep(currentCommunicationPoint=k * h, communicationStepSize=h)
                a = fmu.getReal([vr["action[0]"]])[0]
                acts.append(a)
                first = False
                x = max(-2.0, min(2.0, x + 0.1 * a)) if not trunc else 0.3
            return acts, x

        _, x = run(0, 120, x, True)
        state = fmu.getFMUstate()
        blob = fmu.serializeFMUstate(state)
        after1, _ = run(120, 220, x, False)
        fmu.setFMUstate(state)
        after2, _ = run(120, 220, x, False)
        state2 = fmu.deSerializeFMUstate(blob)
        fmu.setFMUstate(state2)
        after3, _ = run(120, 220, x, False)
        fmu.freeFMUstate(state)
        fmu.freeFMUstate(state2)
        steps = fmu.getReal([vr["env_steps"]])[0]
        fmu.terminate()
    finally:
        fmu.freeInstance()
        shutil.rmtree(unzipdir, ignore_errors=True)
    assert steps == 220 - 1 - 8  # the first call and the 8 after an episode end only start an episode
    assert after1 == after2 == after3
    assert len(set(after1)) > 10  # learning and exploration: actions vary


def test_save_path_writes_a_loadable_checkpoint(tfms3, tmp_path):
    ck = tmp_path / "saved.tfms3"
    n, dt = 12, 0.1
    sig, obs = obs_input(np.random.default_rng(5), n, 17, dt)
    acts = simulate_act(require(CONTROLLER), sig, n, dt, 6, {"mode": 1, "sync": 0, "seed": 9, "save_path": str(ck)})
    agent = tfms3.load(ck)
    try:
        ref = np.array([tfms3.act(agent, list(o), 6) for o in obs])
    finally:
        tfms3.free(agent)
    np.testing.assert_array_equal(acts[1:], ref[:-1])


def test_fmi_api_misuse_is_refused_with_a_reason(log):
    """Calls outside the FMI state machine or on wrong variables return an error, no crash."""
    fmu, vr, unzipdir = open_slave(require(POINT_MASS), "plant", log)
    try:
        with pytest.raises(Exception):
            fmu.doStep(currentCommunicationPoint=0, communicationStepSize=0.1)  # before initialization
        with pytest.raises(Exception):
            fmu.setReal([vr["obs[0]"]], [1.0])  # an output
        with pytest.raises(Exception):
            fmu.setReal([10_000], [1.0])  # unknown value reference
        with pytest.raises(Exception):
            fmu.setInteger([vr["action[0]"]], [1])  # a Real set as Integer
        fmu.setupExperiment(startTime=0)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        with pytest.raises(Exception):
            fmu.setInteger([vr["seed"]], [3])  # fixed parameter after initialization
        with pytest.raises(Exception):
            fmu.doStep(currentCommunicationPoint=0, communicationStepSize=0.0)
        with pytest.raises(Exception):
            fmu.getFMUstate()  # the plants do not support FMU states
        fmu.setReal([vr["action[0]"], vr["act_seq"]], [1.0, 1.0])
        fmu.doStep(currentCommunicationPoint=0, communicationStepSize=0.1)  # the handshake matches: one step
        assert fmu.getReal([vr["obs_seq"]]) == [2.0]
        fmu.terminate()
    finally:
        fmu.freeInstance()
        shutil.rmtree(unzipdir, ignore_errors=True)
    text = log.text()
    for reason in ["fmi2DoStep is not allowed in state 'instantiated'", "is an output and cannot be set",
                   "unknown value reference 10000", "has another type",
                   "fixed parameter 'seed' can only be set before initialization ends",
                   "communication step size 0 must be > 0", "do not support FMU states"]:
        assert reason in text, (reason, text)


@pytest.mark.parametrize("args,message", [
    (["--obs-dim", "0"], "must be >= 1"),
    (["--act-dim", "2", "--low=-1,-1,-1"], "expected 1 or 2 values, got 3"),
    (["--low=1", "--high=1"], "low < high"),
    (["--start", "no_such_param=3"], "unknown variable(s) no_such_param"),
    (["--start", "seed"], "expects name=value"),
])
def test_generator_rejects_bad_sizes_and_starts(args, message, tmp_path):
    r = subprocess.run([sys.executable, str(ROOT / "fmu" / "gen_fmu.py"), "describe", "--kind", "controller",
                        "--out-dir", str(tmp_path)] + args, capture_output=True, text=True)
    assert r.returncode != 0 and message in r.stderr, r.stderr
    assert not (tmp_path / "modelDescription.xml").exists()


def describe(out, *extra, kind="controller", epoch=None):
    env = dict(os.environ)
    env.pop("SOURCE_DATE_EPOCH", None)
    if epoch is not None:
        env["SOURCE_DATE_EPOCH"] = str(epoch)
    r = subprocess.run([sys.executable, str(ROOT / "fmu" / "gen_fmu.py"), "describe", "--kind", kind,
                        "--out-dir", str(out), *extra], capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr
    return (out / "modelDescription.xml").read_text()


def guid_of(xml):
    return re.search(r'guid="([^"]+)"', xml).group(1)


def test_generator_output_is_deterministic(tmp_path):
    """Same arguments and SOURCE_DATE_EPOCH, same XML (reproducible builds); the GUID does not
    depend on the date; other sizes, another GUID."""
    a = describe(tmp_path / "a", epoch=1700000000)
    b = describe(tmp_path / "b", epoch=1700000000)
    c = describe(tmp_path / "c", "--obs-dim", "5", epoch=1700000000)
    d = describe(tmp_path / "d", epoch=1800000000)
    assert a == b
    assert guid_of(a) != guid_of(c)
    assert a != d and guid_of(a) == guid_of(d)
    assert guid_of(a) == read_model_description(require(CONTROLLER)).guid  # the built FMU: default sizes


# ---- units, generation date, Booleans, sources (issue 17 item 8) --------------------------

# The SI exponents each unit must have (written here independently of gen_fmu.py's table).
BASE_UNITS = {
    "m": {"m": 1}, "s": {"s": 1}, "kg": {"kg": 1}, "rad": {"rad": 1},
    "m/s": {"m": 1, "s": -1}, "rad/s": {"rad": 1, "s": -1},
    "N": {"kg": 1, "m": 1, "s": -2}, "N.m": {"kg": 1, "m": 2, "s": -2},
    "kg.m": {"kg": 1, "m": 1}, "kg.m2": {"kg": 1, "m": 2},
}
BASE_UNIT_ATTRS = ["kg", "m", "s", "A", "K", "mol", "cd", "rad"]
# HalfCheetah-v5: qpos[1:9] (rootz, rooty, 6 hinges), qvel (2 slides, rooty, 6 hinges).
HALF_CHEETAH_OBS_UNITS = ["m"] + ["rad"] * 7 + ["m/s"] * 2 + ["rad/s"] * 7
FLAGS = {"terminated", "truncated", "training", "search_phase", "sync"}


def xml_root(fmu):
    with zipfile.ZipFile(require(fmu)) as z:
        return ET.fromstring(z.read("modelDescription.xml"))


@pytest.mark.parametrize("fmu", ALL_FMUS, ids=fmu_ids())
def test_units_are_defined_and_consistent(fmu):
    root = xml_root(fmu)
    defined = {}
    for u in root.iterfind("UnitDefinitions/Unit"):
        base = u.find("BaseUnit")
        assert base is not None, f"unit {u.get('name')} has no BaseUnit"
        assert set(base.attrib) <= set(BASE_UNIT_ATTRS) | {"factor", "offset"}, base.attrib
        exps = {k: int(v) for k, v in base.attrib.items() if k in BASE_UNIT_ATTRS and int(v) != 0}
        assert u.get("name") not in defined, f"unit {u.get('name')} defined twice"
        defined[u.get("name")] = exps
        assert float(base.get("factor", "1")) == 1.0 and float(base.get("offset", "0")) == 0.0
    for name, exps in defined.items():
        assert name in BASE_UNITS and exps == BASE_UNITS[name], (name, exps)
    used = {}
    for sv in root.iter("ScalarVariable"):
        typ = next(iter(sv))
        if "unit" in typ.attrib:
            assert typ.tag == "Real", f"{sv.get('name')}: unit on a {typ.tag}"
            assert typ.get("unit") in defined, f"{sv.get('name')}: unit {typ.get('unit')} not in UnitDefinitions"
            used[sv.get("name")] = typ.get("unit")
    assert set(used.values()) == set(defined), "every defined unit is used"
    # Dimensionless values carry no unit: rewards, returns, normalized actions, flags, counters.
    for name in used:
        assert name.startswith("obs["), f"{name} should be dimensionless"
    md = read_model_description(require(fmu), validate=True)  # FMPy's schema validation
    assert {u.name for u in md.unitDefinitions} == set(defined)
    for u in md.unitDefinitions:
        assert {k: getattr(u.baseUnit, k) for k in BASE_UNIT_ATTRS if getattr(u.baseUnit, k)} == BASE_UNITS[u.name]
    if fmu == HALF_CHEETAH:
        assert [used.get(f"obs[{i}]") for i in range(17)] == HALF_CHEETAH_OBS_UNITS
        assert {v.name: v.unit for v in md.modelVariables}["obs[8]"] == "m/s"
    elif fmu == POINT_MASS:
        assert used == {"obs[0]": "m"}
    else:  # the controller is generic: its signals are whatever plant it is wired to
        assert used == {} and root.find("UnitDefinitions") is None


def test_ant_and_humanoid_unit_layouts(tmp_path):
    """The bigger MuJoCo observations: units per component, forces and torques included."""
    ant = ET.fromstring(describe(tmp_path / "ant", "--task", "Ant-v5", kind="mujoco"))
    units = [next(iter(sv)).get("unit") for sv in ant.iter("ScalarVariable") if sv.get("name").startswith("obs[")]
    assert len(units) == 105
    assert units[:13] == ["m"] + [None] * 4 + ["rad"] * 8  # z, quaternion, hinges
    assert units[13:27] == ["m/s"] * 3 + ["rad/s"] * 11
    assert units[27:] == (["N.m"] * 3 + ["N"] * 3) * 13  # cfrc_ext: torque, then force
    hum = ET.fromstring(describe(tmp_path / "hum", "--task", "Humanoid-v5", kind="mujoco"))
    units = [next(iter(sv)).get("unit") for sv in hum.iter("ScalarVariable") if sv.get("name").startswith("obs[")]
    assert len(units) == 348
    assert units[45:55] == ["kg.m2"] * 6 + ["kg.m"] * 3 + ["kg"]  # cinert of the first body
    assert units[253:270] == ["N.m"] * 17  # qfrc_actuator of the hinges
    for root in (ant, hum):
        assert validate_model_description_xml(root, tmp_path) == []


def validate_model_description_xml(root, tmp_path):
    from fmpy.validation import validate_model_description
    path = tmp_path / "md.xml"
    path.write_bytes(ET.tostring(root))
    md = read_model_description(str(path), validate=True)
    return validate_model_description(md, validate_variable_names=True)


def cargo_version():
    return re.search(r'^version = "([^"]+)"', (ROOT / "Cargo.toml").read_text(), re.M).group(1)


@pytest.mark.parametrize("fmu", ALL_FMUS, ids=fmu_ids())
def test_generation_date_and_tool(fmu):
    md = read_model_description(require(fmu), validate=True)
    text = md.generationDateAndTime
    assert re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\dZ", text or ""), text
    t = datetime.datetime.strptime(text, "%Y-%m-%dT%H:%M:%SZ").replace(tzinfo=datetime.timezone.utc)
    assert t.year >= 1970
    assert md.generationTool == f"tfms3 {cargo_version()} (fmu/gen_fmu.py)"


def test_source_date_epoch_sets_the_generation_date(tmp_path):
    epoch = 1797609600  # 2026-12-18T16:00:00Z
    xml = describe(tmp_path / "a", kind="point_mass", epoch=epoch)
    assert 'generationDateAndTime="2026-12-18T16:00:00Z"' in xml
    assert datetime.datetime.fromtimestamp(epoch, tz=datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ") \
        == "2026-12-18T16:00:00Z"
    before = datetime.datetime.now(tz=datetime.timezone.utc).replace(microsecond=0)
    now = describe(tmp_path / "b", kind="point_mass")  # unset: the current time
    t = datetime.datetime.strptime(re.search(r'generationDateAndTime="([^"]+)"', now).group(1),
                                   "%Y-%m-%dT%H:%M:%SZ").replace(tzinfo=datetime.timezone.utc)
    assert before <= t <= datetime.datetime.now(tz=datetime.timezone.utc)
    for bad in ["yesterday", "-5", "1.5"]:
        env = dict(os.environ, SOURCE_DATE_EPOCH=bad)
        r = subprocess.run([sys.executable, str(ROOT / "fmu" / "gen_fmu.py"), "describe", "--kind", "point_mass",
                            "--out-dir", str(tmp_path / "bad")], capture_output=True, text=True, env=env)
        assert r.returncode != 0 and "SOURCE_DATE_EPOCH" in r.stderr, r.stderr


def test_pack_is_reproducible_with_source_date_epoch(tmp_path):
    """The same stage packed twice under SOURCE_DATE_EPOCH gives the same bytes."""
    env = dict(os.environ, SOURCE_DATE_EPOCH="1797609600")
    outs = []
    for k in range(2):
        out = tmp_path / f"pm{k}.fmu"
        subprocess.run([sys.executable, str(ROOT / "fmu" / "gen_fmu.py"), "pack", "--dir",
                        str(STAGE_DIR / "PointMass"), "--out", str(out)], check=True, capture_output=True, env=env)
        outs.append(out.read_bytes())
    assert outs[0] == outs[1]
    with zipfile.ZipFile(tmp_path / "pm0.fmu") as z:
        assert {i.date_time for i in z.infolist()} == {(2026, 12, 18, 16, 0, 0)}


@pytest.mark.parametrize("fmu", ALL_FMUS, ids=fmu_ids())
def test_flags_are_booleans(fmu):
    md = read_model_description(require(fmu), validate=True)
    types = {v.name: v.type for v in md.modelVariables}
    present = FLAGS & set(types)
    assert {"terminated", "truncated", "sync"} <= present
    for name in present:
        assert types[name] == "Boolean", (name, types[name])
    starts = {v.name: v.start for v in md.modelVariables}
    assert starts["sync"] in ("true", True)


def test_booleans_get_and_set_through_fmpy(log):
    """Plant: sync = false set with fmi2SetBoolean, truncated read with fmi2GetBoolean at the
    50-step time limit; wrong-type access to a Boolean is refused with a reason."""
    fmu, vr, unzipdir = open_slave(require(POINT_MASS), "plant", log)
    try:
        fmu.setupExperiment(startTime=0)
        fmu.setBoolean([vr["sync"]], [False])
        assert fmu.getBoolean([vr["sync"]]) == [False]
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        assert fmu.getBoolean([vr["terminated"], vr["truncated"]]) == [False, False]
        seen = []
        for k in range(51):
            fmu.setReal([vr["action[0]"]], [0.5])
            fmu.doStep(currentCommunicationPoint=k * 0.1, communicationStepSize=0.1)
            seen.append(fmu.getBoolean([vr["truncated"]])[0])  # FMPy returns fmi2Boolean: 0 / 1
        assert seen[:49] == [0] * 49 and seen[49] == 1 and seen[50] == 0  # then the reset
        with pytest.raises(Exception):
            fmu.setBoolean([vr["truncated"]], [True])  # an output
        with pytest.raises(Exception):
            fmu.getReal([vr["truncated"]])  # a Boolean read as Real
        with pytest.raises(Exception):
            fmu.getBoolean([vr["reward"]])  # a Real read as Boolean
        with pytest.raises(Exception):
            fmu.getBoolean([10_000])
        fmu.terminate()
    finally:
        fmu.freeInstance()
        shutil.rmtree(unzipdir, ignore_errors=True)
    text = log.text()
    assert "'truncated' is an output and cannot be set" in text
    assert "(truncated) has another type" in text and "(reward) has another type" in text
    assert "unknown value reference 10000" in text


def test_controller_boolean_inputs_end_episodes():
    """terminated/truncated set with fmi2SetBoolean end the controller's episodes; training
    (fmi2GetBoolean) is true in train mode and false in act mode."""
    for mode, training in ((0, True), (1, False)):
        fmu, vr, unzipdir = open_slave(require(CONTROLLER_PM), "ctrl")
        try:
            fmu.setupExperiment(startTime=0)
            fmu.setBoolean([vr["sync"]], [False])
            fmu.setInteger([vr["mode"]], [mode])
            fmu.enterInitializationMode()
            fmu.exitInitializationMode()
            for k in range(12):
                fmu.setReal([vr["obs[0]"], vr["reward"]], [0.1 * k, -1.0])
                fmu.setBoolean([vr["terminated"], vr["truncated"]], [k == 5, k == 10])
                fmu.doStep(currentCommunicationPoint=k * 0.1, communicationStepSize=0.1)
            assert fmu.getBoolean([vr["training"], vr["search_phase"]]) == [training, False]
            assert fmu.getReal([vr["episodes"]]) == [2.0]
            fmu.terminate()
        finally:
            fmu.freeInstance()
            shutil.rmtree(unzipdir, ignore_errors=True)


@pytest.mark.parametrize("fmu", ALL_FMUS, ids=fmu_ids())
def test_sources_folder_holds_every_source_file(fmu):
    root = xml_root(fmu)
    declared = [f.get("name") for f in root.iterfind("CoSimulation/SourceFiles/File")]
    # C units, and the MuJoCo plants' one C++ unit (envs/mjcf_loader.cc: MuJoCo's loader behind a try/catch)
    assert declared and all(n.endswith((".c", ".cc")) for n in declared)
    with zipfile.ZipFile(require(fmu)) as z:
        names = set(z.namelist())
        for n in declared + ["fmu_model.h", "fmu_common.h", "README.txt"]:
            assert f"sources/{n}" in names, n
        header = z.read("sources/fmu_model.h").decode()
    assert root.get("guid") in header  # the header the binary was compiled against


def test_pack_refuses_a_stage_without_sources(tmp_path):
    stage = tmp_path / "stage"
    shutil.copytree(STAGE_DIR / "PointMass", stage)
    (stage / "sources" / "plant.c").unlink()
    r = subprocess.run([sys.executable, str(ROOT / "fmu" / "gen_fmu.py"), "pack", "--dir", str(stage),
                        "--out", str(tmp_path / "x.fmu")], capture_output=True, text=True)
    assert r.returncode != 0 and "lacks plant.c" in r.stderr, r.stderr
    assert not (tmp_path / "x.fmu").exists() and not (tmp_path / "x.fmu.tmp").exists()
