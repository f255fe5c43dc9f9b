"""FMI 2.0 Co-Simulation FMUs of tfms3, exercised through FMPy.

- every FMU passes `fmpy validate`, has unique value references and names, exports all 34
  fmi2 functions and nothing else, and the controller binary does not need libtfms3.so;
- the controller's parameter start values equal the library defaults (tfms3_config_get);
- act mode reproduces tfms3_act exactly, for a fresh agent and for a packaged checkpoint;
- bad parameters fail initialization with a logged reason (no crash);
- FMU states (get/set and serialize) restore the training agent bit for bit.
"""
import ctypes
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
    ({"sync": 3}, r"'sync' = 3"),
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
        fmu.setInteger([vr["sync"], vr["start_steps"], vr["batch_size"], vr["seed"]], [0, 50, 16, 4])
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        x, t, h = 0.5, 0.0, 0.1
        ins = [vr["obs[0]"], vr["reward"], vr["terminated"], vr["truncated"]]

        def run(k0, k1, x, first):
            acts = []
            for k in range(k0, k1):
                trunc = 1.0 if (k + 1) % 25 == 0 else 0.0
                fmu.setReal(ins, [x, -x * x if not first else 0.0, 0.0, trunc if not first else 0.0])
                fmu.doStep(currentCommunicationPoint=k * h, communicationStepSize=h)
                a = fmu.getReal([vr["action[0]"]])[0]
                acts.append(a)
                first = False
                x = max(-2.0, min(2.0, x + 0.1 * a)) if trunc == 0.0 else 0.3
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


def test_generator_output_is_deterministic(tmp_path):
    """Same arguments, same XML and GUID (reproducible builds); other sizes, another GUID."""
    def describe(out, *extra):
        subprocess.run([sys.executable, str(ROOT / "fmu" / "gen_fmu.py"), "describe", "--kind", "controller",
                        "--out-dir", str(out), *extra], check=True, capture_output=True)
        return (out / "modelDescription.xml").read_text()
    a, b, c = describe(tmp_path / "a"), describe(tmp_path / "b"), describe(tmp_path / "c", "--obs-dim", "5")
    assert a == b
    guid = lambda xml: re.search(r'guid="([^"]+)"', xml).group(1)
    assert guid(a) != guid(c)
    assert guid(a) == read_model_description(require(CONTROLLER)).guid  # the built FMU: default sizes
