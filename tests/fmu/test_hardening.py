"""Issue 33 through FMPy: FMU states are validated like checkpoints (every field, phase vs
agent present, sizes), paths are never truncated and never a FIFO, a plant never publishes a
non-finite output with OK, and non-finite times and sequence numbers are refused.
"""
import math
import os
import shutil
import struct
import threading

import numpy as np
import pytest
from fmpy import read_model_description

from conftest import simulate, CONTROLLER, CONTROLLER_PM, HALF_CHEETAH, POINT_MASS, require
from test_fmu import make_checkpoint, open_slave

GUID_FIELD = 64
# fmu_common.c's serialized layout: magic, GUID, phase (int32), time, r[], i[] (int32), model length.
PHASE_AT = 4 + GUID_FIELD
TIME_AT = PHASE_AT + 4
# controller.c's model part: a flag (1 = an agent follows), then ctrl_state (x86-64 layout).
CTRL_FIELDS = {"mode": (0, "i"), "sync": (4, "i"), "training": (8, "i"), "phase": (20, "I"),
               "ep_return": (56, "d"), "episodes": (72, "d")}
ST_INSTANTIATED, ST_STEP = 0, 2


def header_size(md):
    n = max(v.valueReference for v in md.modelVariables) + 1
    return 4 + GUID_FIELD + 4 + 8 + 8 * n + 4 * n + 8


def within(secs, fn):
    """fn() on a thread; a call that blocks (a FIFO opened) fails the test instead of hanging it."""
    out = {}

    def run():
        try:
            out["value"] = fn()
        except Exception as e:  # noqa: BLE001 - reported below
            out["error"] = e
    t = threading.Thread(target=run, daemon=True)
    t.start()
    t.join(secs)
    assert not t.is_alive(), f"still blocked after {secs} s"
    return out


def patched(blob, at, fmt, value):
    b = bytearray(blob)
    struct.pack_into("<" + fmt, b, at, value)
    return bytes(b)


def test_a_state_before_initialization_that_claims_step_mode_is_refused(log):
    """It holds no agent: accepted, the next fmi2DoStep dereferenced NULL (SIGSEGV)."""
    fmu, vr, unzipdir = open_slave(require(CONTROLLER_PM), "ctrl", log)
    try:
        state = fmu.getFMUstate()
        blob = bytes(fmu.serializeFMUstate(state))
        fmu.freeFMUstate(state)
        ok = fmu.deSerializeFMUstate(blob)  # the state as it is: accepted
        fmu.freeFMUstate(ok)
        with pytest.raises(Exception):
            fmu.deSerializeFMUstate(patched(blob, PHASE_AT, "i", ST_STEP))
        assert "restores step mode (or terminated) but holds no agent" in log.text(), log.text()
        with pytest.raises(Exception):
            fmu.deSerializeFMUstate(patched(blob, TIME_AT, "d", math.nan))
        assert "time is not finite" in log.text(), log.text()
    finally:
        fmu.freeInstance()
        shutil.rmtree(unzipdir, ignore_errors=True)


def test_every_field_of_a_trained_state_is_checked(log):
    md = read_model_description(require(CONTROLLER_PM))
    fmu, vr, unzipdir = open_slave(require(CONTROLLER_PM), "ctrl", log)
    try:
        fmu.setupExperiment(startTime=0)
        fmu.setBoolean([vr["sync"]], [False])
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        for k in range(30):
            fmu.setReal([vr["obs[0]"], vr["reward"]], [0.1 * k, -0.01 * k])
            fmu.doStep(currentCommunicationPoint=0.1 * k, communicationStepSize=0.1)
        state = fmu.getFMUstate()
        blob = bytes(fmu.serializeFMUstate(state))
        fmu.freeFMUstate(state)
        model = header_size(md)
        assert blob[model] == 1  # the agent flag
        ctrl = model + 1
        cases = [
            (patched(blob, PHASE_AT, "i", ST_INSTANTIATED), "holds an agent but restores a phase before"),
            (patched(blob, ctrl + CTRL_FIELDS["mode"][0], "i", 7), "neither 0 nor 1"),
            (patched(blob, ctrl + CTRL_FIELDS["training"][0], "i", 5), "neither 0 nor 1"),
            (patched(blob, ctrl + CTRL_FIELDS["phase"][0], "I", 9), "unknown stream phase"),
            (patched(blob, ctrl + CTRL_FIELDS["ep_return"][0], "d", math.inf), "non-finite"),
            (patched(blob, ctrl + CTRL_FIELDS["episodes"][0], "d", -3.0), "episode count"),
            (blob[:-1] + bytes([blob[-1] ^ 0xFF]), "checksum"),  # the agent's checkpoint bytes
            (blob[:model] + b"\x02" + blob[model + 1:], "agent flag"),
        ]
        for bad, reason in cases:
            with pytest.raises(Exception):
                fmu.deSerializeFMUstate(bad)
            assert reason in log.text(), (reason, log.text())
        # The valid state still restores, and training goes on.
        s2 = fmu.deSerializeFMUstate(blob)
        fmu.setFMUstate(s2)
        fmu.freeFMUstate(s2)
        fmu.doStep(currentCommunicationPoint=3.0, communicationStepSize=0.1)
        # Non-finite times: refused, and the last successful time stays finite.
        for t, h in [(math.nan, 0.1), (3.1, math.inf), (math.inf, 0.1)]:
            with pytest.raises(Exception):
                fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)
        assert "must be finite" in log.text()
        fmu.terminate()
    finally:
        fmu.freeInstance()
        shutil.rmtree(unzipdir, ignore_errors=True)


def test_obs_seq_nan_with_sync_is_refused(log):
    """NaN never equals the last sequence number: every doStep counted as a new observation."""
    fmu, vr, unzipdir = open_slave(require(CONTROLLER_PM), "ctrl", log)
    try:
        fmu.setupExperiment(startTime=0)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        fmu.setReal([vr["obs_seq"]], [math.nan])
        with pytest.raises(Exception):
            fmu.doStep(currentCommunicationPoint=0, communicationStepSize=0.1)
        assert "'obs_seq' = nan is not finite" in log.text(), log.text()
    finally:
        fmu.freeInstance()
        shutil.rmtree(unzipdir, ignore_errors=True)


def test_a_checkpoint_path_too_long_is_an_error_not_a_shorter_path(tfms3, tmp_path, log):
    """A 4,108-byte path was cut to 4,095 bytes, and the FMU loaded whatever the cut path named."""
    d = tmp_path / "d"
    d.mkdir()
    prefix = str(d) + "/"
    name = "ck.tfms3" if (4095 - len(prefix) - len("ck.tfms3")) % 2 == 0 else "ck1.tfms3"
    cut = prefix + "./" * ((4095 - len(prefix) - len(name)) // 2) + name
    assert len(cut) == 4095
    tfms3.free(make_checkpoint(tfms3, d / name, 17, 6, seed=3))
    long_path = cut + "-not-this-one"
    with pytest.raises(Exception):
        simulate(require(CONTROLLER), stop_time=0.1, step_size=0.1, start_values={"checkpoint": long_path},
                 fmi_type="CoSimulation", log=log)
    assert "more than the 4095 a path may have" in log.text(), log.text()


def test_a_search_log_on_a_fifo_fails_initialization_without_blocking(tmp_path, log):
    fifo = tmp_path / "search.jsonl"
    os.mkfifo(fifo)
    out = within(60, lambda: simulate(require(CONTROLLER_PM), stop_time=0.1, step_size=0.1,
                                      start_values={"search_log": str(fifo)}, fmi_type="CoSimulation", log=log))
    assert "error" in out, "initialization must fail"
    assert "is a FIFO" in log.text(), log.text()


@pytest.mark.parametrize("kind", ["fifo", "huge", "long"])
def test_a_plant_model_path_is_checked_before_mujoco_loads_it(tmp_path, log, kind):
    """A FIFO blocked MuJoCo's XML loader forever; a file larger than memory made it throw
    std::bad_alloc through C (abort); a too-long path was truncated."""
    p = tmp_path / "model.xml"
    if kind == "fifo":
        os.mkfifo(p)
        reason = "is not a regular file"
    elif kind == "huge":
        with open(p, "wb") as f:
            f.truncate((16 << 20) + 1)  # sparse: no disk used
        reason = "more than the 16777216 an MJCF file may have"
    else:
        p = "/" + "a/" * 2100 + "model.xml"
        reason = "more than the 4095 a path may have"
    out = within(60, lambda: simulate(require(HALF_CHEETAH), stop_time=0.1, step_size=0.05,
                                      start_values={"model_path": str(p)}, fmi_type="CoSimulation", log=log))
    assert "error" in out, "initialization must fail"
    assert reason in log.text(), log.text()


def test_a_plant_never_publishes_a_non_finite_reward(log):
    """HalfCheetah's control cost of an action of 1e300 is -inf: an error, not an output."""
    fmu, vr, unzipdir = open_slave(require(HALF_CHEETAH), "plant", log)
    try:
        fmu.setupExperiment(startTime=0)
        fmu.setBoolean([vr["sync"]], [False])
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        fmu.setReal([vr[f"action[{j}]"] for j in range(6)], [1e300] + [0.0] * 5)
        with pytest.raises(Exception):
            fmu.doStep(currentCommunicationPoint=0, communicationStepSize=0.05)
        assert "non-finite reward" in log.text(), log.text()
        assert all(np.isfinite(fmu.getReal([vr["reward"]])))
    finally:
        fmu.freeInstance()
        shutil.rmtree(unzipdir, ignore_errors=True)


@pytest.mark.parametrize("reward", [math.nan, math.inf, 1e300])
def test_act_mode_refuses_a_non_finite_reward(log, reward):
    """The episode return became NaN: act mode sums the rewards without the library."""
    fmu, vr, unzipdir = open_slave(require(CONTROLLER_PM), "ctrl", log)
    try:
        fmu.setupExperiment(startTime=0)
        fmu.setBoolean([vr["sync"]], [False])
        fmu.setInteger([vr["mode"]], [1])
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        fmu.setReal([vr["obs[0]"], vr["reward"]], [0.1, 0.0])
        fmu.doStep(currentCommunicationPoint=0, communicationStepSize=0.1)  # the episode's first observation
        fmu.setReal([vr["reward"]], [reward])
        with pytest.raises(Exception):
            fmu.doStep(currentCommunicationPoint=0.1, communicationStepSize=0.1)
        assert "input 'reward' =" in log.text(), log.text()
    finally:
        fmu.freeInstance()
        shutil.rmtree(unzipdir, ignore_errors=True)


def test_a_packaged_checkpoint_that_cannot_be_found_is_an_error(tfms3, tmp_path, log):
    """An FMU packaged with resources/agent.tfms3 but instantiated with a wrong
    resourceLocation trained a fresh agent without a word."""
    import subprocess
    import sys
    from ctypes import byref
    from fmpy import extract
    from fmpy.fmi2 import FMU2Slave, fmi2CoSimulation
    from conftest import ROOT, STAGE_DIR
    ck = tmp_path / "trained.tfms3"
    tfms3.free(make_checkpoint(tfms3, ck, 17, 6, seed=11))
    out = tmp_path / "TFMS3Controller.fmu"
    subprocess.run([sys.executable, str(ROOT / "fmu" / "gen_fmu.py"), "pack", "--dir",
                    str(STAGE_DIR / "TFMS3Controller_test"), "--out", str(out), "--checkpoint", str(ck)], check=True)
    md = read_model_description(str(out))
    unzipdir = extract(str(out))
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir, modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName="c")
    try:
        fmu.callbacks = log.callbacks()
        fmu.component = fmu.fmi2Instantiate(b"c", fmi2CoSimulation, md.guid.encode(), b"file:///nonexistent/resources",
                                            byref(fmu.callbacks), False, False)
        assert fmu.component
        fmu.setupExperiment(startTime=0)
        fmu.enterInitializationMode()
        with pytest.raises(Exception):
            fmu.exitInitializationMode()
        assert "packaged with a checkpoint" in log.text() and "wrong fmuResourceLocation" in log.text(), log.text()
    finally:
        fmu.freeInstance()
        shutil.rmtree(unzipdir, ignore_errors=True)


def test_getters_and_get_fmu_state_work_in_the_error_state(log):
    """FMI 2.0 allows the getters and fmi2GetFMUstate in the error state."""
    fmu, vr, unzipdir = open_slave(require(CONTROLLER_PM), "ctrl", log)
    try:
        fmu.setupExperiment(startTime=0)
        fmu.setBoolean([vr["sync"]], [False])
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        fmu.setReal([vr["obs[0]"]], [math.nan])
        with pytest.raises(Exception):
            fmu.doStep(currentCommunicationPoint=0, communicationStepSize=0.1)  # a NaN observation: error state
        assert np.isfinite(fmu.getReal([vr["action[0]"]])).all()
        state = fmu.getFMUstate()
        blob = bytes(fmu.serializeFMUstate(state))
        fmu.freeFMUstate(state)
        assert struct.unpack_from("<i", blob, PHASE_AT)[0] == 4  # FMU_ST_ERROR
        fmu.freeFMUstate(fmu.deSerializeFMUstate(blob))  # and it deserializes
        with pytest.raises(Exception):
            fmu.doStep(currentCommunicationPoint=0, communicationStepSize=0.1)  # still nothing steps
    finally:
        fmu.freeInstance()
        shutil.rmtree(unzipdir, ignore_errors=True)


_LOADER_CHILD = r'''
import os, resource, sys
sys.path.insert(0, sys.argv[1])
from conftest import LogCollector
from test_fmu import open_slave
log = LogCollector()
fmu, vr, _ = open_slave(sys.argv[2], "plant", log)
fmu.setupExperiment(startTime=0)
fmu.setString([vr["model_path"]], [sys.argv[3]])
fmu.enterInitializationMode()
pages = int(open("/proc/self/statm").read().split()[0])
cap = pages * os.sysconf("SC_PAGESIZE") + (64 << 20)
resource.setrlimit(resource.RLIMIT_AS, (cap, resource.RLIM_INFINITY))
try:
    fmu.exitInitializationMode()
    outcome = "ok"
except Exception as e:  # FMPy raises on fmi2Error
    outcome = "error"
resource.setrlimit(resource.RLIMIT_AS, (resource.RLIM_INFINITY, resource.RLIM_INFINITY))
print("OUTCOME", outcome)
print(log.text())
'''


def test_a_model_that_exhausts_memory_in_mujocos_loader_is_an_fmu_error(tmp_path):
    """Issue 33, req. 3: MuJoCo's XML loader throws std::bad_alloc for a model that needs more
    memory than the process may have; the exception crossed the plant's C code and aborted the
    host. Now fmi2ExitInitializationMode returns fmi2Error with the loader's message. The
    process caps its address space 64 MiB above what it uses and loads an 8 MB MJCF (under the
    16 MiB file limit) of 100,000 bodies."""
    import subprocess
    import sys
    if "asan" in os.environ.get("LD_PRELOAD", ""):
        pytest.skip("RLIMIT_AS cannot cap a process under AddressSanitizer (its shadow memory); "
                    "make test-fmu runs this test")
    xml = tmp_path / "big.xml"
    with open(xml, "w") as f:
        f.write("<mujoco><worldbody>\n")
        for i in range(100_000):
            f.write(f'<body name="b{i}" pos="0 0 {0.01 * i:g}"><geom type="sphere" size="0.1"/></body>\n')
        f.write("</worldbody></mujoco>\n")
    assert xml.stat().st_size < 16 << 20
    here = os.path.dirname(os.path.abspath(__file__))
    r = subprocess.run([sys.executable, "-c", _LOADER_CHILD, here, str(require(HALF_CHEETAH)), str(xml)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, f"the host died (status {r.returncode}): {r.stderr[-2000:]}"
    assert "OUTCOME error" in r.stdout, r.stdout
    assert "creating the environment failed" in r.stdout and "cannot load" in r.stdout, r.stdout


@pytest.mark.parametrize("fmu_path,obs_dim", [(HALF_CHEETAH, 17), (POINT_MASS, 1)], ids=["HalfCheetah", "PointMass"])
def test_plant_outputs_hold_their_initial_values_in_initialization_mode(fmu_path, obs_dim, log):
    """Issue 33, req. 7: a master that reads a plant's outputs before it exits initialization
    (to hand the first observation to a controller) got zeros and obs_seq 0, then other values
    after fmi2ExitInitializationMode. Now they are the initial values throughout, recomputed when
    a parameter is set in initialization mode."""
    fmu, vr, _ = open_slave(require(fmu_path), "plant", log)
    outs = [vr[f"obs[{i}]"] for i in range(obs_dim)] + [vr["obs_seq"], vr["reward"], vr["episodes"]]
    try:
        fmu.setupExperiment(startTime=0)
        fmu.setInteger([vr["seed"]], [3])
        fmu.enterInitializationMode()
        seed3 = fmu.getReal(outs)
        fmu.setInteger([vr["seed"]], [4])  # a fixed parameter may still change here
        seed4 = fmu.getReal(outs)
        fmu.exitInitializationMode()
        after = fmu.getReal(outs)
        fmu.terminate()
    finally:
        fmu.freeInstance()
    assert seed4 == after, "in initialization mode the outputs are the values initialization ends with"
    assert after[obs_dim:] == [1.0, 0.0, 0.0], "obs_seq 1 (the first reset observation), reward 0, no episode"
    if obs_dim == 17:
        assert seed3 != seed4, "the seed's reset noise: the outputs follow a parameter set in initialization mode"


def test_an_invalid_parameter_read_in_initialization_mode_is_the_exit_error(log):
    """The outputs computed in initialization mode from a value that cannot work (seed -1) fail
    there, with the message fmi2ExitInitializationMode gives."""
    from fmpy.fmi1 import FMICallException
    fmu, vr, _ = open_slave(require(HALF_CHEETAH), "plant", log)
    try:
        fmu.setupExperiment(startTime=0)
        fmu.setInteger([vr["seed"]], [-1])
        fmu.enterInitializationMode()
        with pytest.raises(FMICallException):
            fmu.getReal([vr["obs[0]"]])
    finally:
        fmu.freeInstance()
    assert "parameter 'seed' = -1: must be >= 0" in log.text(), log.text()


@pytest.mark.parametrize("kind", ["fifo", "directory", "device"])
def test_a_checkpoint_that_is_not_a_regular_file_says_so(tmp_path, log, kind):
    """Outside suite (issue 33): a checkpoint parameter naming a FIFO, a directory or /dev/zero
    failed fast, but said "checkpoint file not found"."""
    if kind == "fifo":
        p = tmp_path / "agent.tfms3"
        os.mkfifo(p)
    elif kind == "directory":
        p = tmp_path
    else:
        p = "/dev/zero"
    out = within(60, lambda: simulate(require(CONTROLLER), stop_time=0.1, step_size=0.1,
                                      start_values={"checkpoint": str(p)}, fmi_type="CoSimulation", log=log))
    assert "error" in out, "initialization must fail"
    assert "is not a regular file" in log.text() and "not found" not in log.text(), log.text()
