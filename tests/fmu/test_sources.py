"""The FMUs compiled from their sources/ with FMPy's own build (fmpy.build.build_platform_binary,
what `fmpy compile` runs): each FMU is copied without binaries/, compiled, and simulated
against the prebuilt binary; the outputs must agree.

Prerequisites, none optional (a missing one fails with a message): cmake and a C compiler
(FMPy builds with CMake), libmujoco-dev for HalfCheetah (as for `make fmu`), and libtfms3.a
for the controller (TFMS3_STATICLIB, set by `make test-fmu`; default target/release).

- PointMass (pure C) builds with no options, also through the `fmpy compile` command line;
- HalfCheetah links -lmujoco and the controller libtfms3.a + its system libraries, passed as
  CMAKE_C_STANDARD_LIBRARIES (appended after the objects; FMPy 0.3.32's `fmpy compile`
  command ignores --cmake-options, so these two go through the Python function).
"""
import os
import shutil
import subprocess
import sys
import zipfile

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.util import create_zip_archive
from fmpy.validation import validate_fmu

from conftest import simulate, CONTROLLER_PM, HALF_CHEETAH, POINT_MASS, ROOT, require

STATICLIB = os.environ.get("TFMS3_STATICLIB", str(ROOT / "target" / "release" / "libtfms3.a"))
NATIVE_LIBS = os.environ.get("TFMS3_NATIVE_LIBS", "-lgcc_s -lutil -lrt -lpthread -lm -ldl -lc")
MUJOCO_LIBS = os.environ.get("TFMS3_MUJOCO_LIBS", "-lmujoco")


@pytest.fixture(scope="module", autouse=True)
def build_tools():
    if not shutil.which("cmake"):
        pytest.fail("cmake not found: FMPy's compile (fmpy.build.build_platform_binary / `fmpy compile`) "
                    "runs CMake; install cmake (Debian: apt-get install cmake)")
    if not (shutil.which("cc") or shutil.which("gcc") or shutil.which("clang") or os.environ.get("CC")):
        pytest.fail("no C compiler (cc, gcc or clang) for FMPy's CMake build")


def without_binaries(fmu, out):
    """A copy of the FMU zip with binaries/ left out."""
    with zipfile.ZipFile(require(fmu)) as src, zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as dst:
        for info in src.infolist():
            if not info.filename.startswith("binaries/"):
                dst.writestr(info, src.read(info.filename))
    with zipfile.ZipFile(out) as z:
        assert not any(n.startswith("binaries/") for n in z.namelist())
    return out


def compile_fmu(fmu, tmp_path, libs=None):
    """extract + build_platform_binary + create_zip_archive, as `fmpy compile` does."""
    from fmpy.build import build_platform_binary
    src = without_binaries(fmu, tmp_path / "nobin.fmu")
    unzipdir = extract(str(src), unzipdir=str(tmp_path / "unzipped"))
    build_dir = tmp_path / "build"
    build_dir.mkdir()
    # CMake takes a target's standard libraries from its linker language: C for the controller
    # and the point mass, C++ for the MuJoCo plants (their one C++ unit, mjcf_loader.cc).
    options = {"CMAKE_C_STANDARD_LIBRARIES:STRING": libs, "CMAKE_CXX_STANDARD_LIBRARIES:STRING": libs} if libs else None
    try:
        build_platform_binary(unzipdir, build_dir=build_dir, cmake_options=options)
    except subprocess.CalledProcessError as e:
        pytest.fail(f"FMPy's CMake build of {fmu.name} from sources/ failed ({e}); see the captured output")
    mid = read_model_description(unzipdir).coSimulation.modelIdentifier
    assert (tmp_path / "unzipped" / "binaries" / "linux64" / f"{mid}.so").is_file()
    out = tmp_path / f"compiled_{fmu.name}"
    create_zip_archive(str(out), unzipdir)
    assert validate_fmu(str(out)) == []
    return out


def action_signal(n, dt, act_dim, seed):
    rng = np.random.default_rng(seed)
    sig = np.zeros(n, dtype=[("time", np.float64)] + [(f"action[{j}]", np.float64) for j in range(act_dim)])
    sig["time"] = np.arange(n) * dt
    for j in range(act_dim):
        sig[f"action[{j}]"] = rng.uniform(-1, 1, n)
    return sig


def assert_same(a, b, names):
    for name in names:
        if a[name].dtype == np.bool_:
            np.testing.assert_array_equal(a[name], b[name], err_msg=name)
        else:
            np.testing.assert_allclose(a[name], b[name], rtol=1e-12, atol=1e-12, err_msg=name)


PLANT_OUTPUTS = ["reward", "terminated", "truncated", "obs_seq", "episode_return", "episodes"]


def run_plant(fmu, n, dt, act_dim, obs_dim, start):
    return simulate(str(fmu), stop_time=(n - 1) * dt, step_size=dt, output_interval=dt,
                    input=action_signal(n, dt, act_dim, 3), start_values=start, fmi_type="CoSimulation",
                    output=[f"obs[{i}]" for i in range(obs_dim)] + PLANT_OUTPUTS)


def test_point_mass_compiles_from_sources(tmp_path):
    compiled = compile_fmu(POINT_MASS, tmp_path)
    start = {"sync": False, "seed": 7}
    ref = run_plant(POINT_MASS, 120, 0.1, 1, 1, start)
    got = run_plant(compiled, 120, 0.1, 1, 1, start)
    assert_same(ref, got, ["obs[0]"] + PLANT_OUTPUTS)
    assert ref["episodes"][-1] == 2  # two 50-step episodes: resets are compared too


def test_point_mass_compiles_with_the_fmpy_command(tmp_path):
    """`python -m fmpy compile X.fmu` (no options) rebuilds the pure C plant in place."""
    fmu = without_binaries(POINT_MASS, tmp_path / "PointMass.fmu")
    r = subprocess.run([sys.executable, "-m", "fmpy", "compile", str(fmu)], capture_output=True, text=True,
                       cwd=tmp_path)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    with zipfile.ZipFile(fmu) as z:
        assert "binaries/linux64/PointMass.so" in z.namelist()
    start = {"sync": False, "seed": 2}
    assert_same(run_plant(POINT_MASS, 60, 0.1, 1, 1, start), run_plant(fmu, 60, 0.1, 1, 1, start),
                ["obs[0]"] + PLANT_OUTPUTS)


def test_half_cheetah_compiles_from_sources(tmp_path):
    compiled = compile_fmu(HALF_CHEETAH, tmp_path, libs=f"{MUJOCO_LIBS} -lm")
    start = {"sync": False, "seed": 5, "max_episode_steps": 25}
    ref = run_plant(HALF_CHEETAH, 60, 0.05, 6, 17, start)
    got = run_plant(compiled, 60, 0.05, 6, 17, start)
    assert_same(ref, got, [f"obs[{i}]" for i in range(17)] + PLANT_OUTPUTS)
    assert ref["episodes"][-1] == 2 and np.ptp(ref["obs[8]"]) > 0.1  # it moved and reset


def test_controller_compiles_from_sources_and_libtfms3(tmp_path):
    if not os.path.isfile(STATICLIB):
        pytest.fail(f"{STATICLIB} missing: the controller's sources link libtfms3.a (make lib, or set TFMS3_STATICLIB)")
    compiled = compile_fmu(CONTROLLER_PM, tmp_path, libs=f"{STATICLIB} {NATIVE_LIBS}")
    n, dt = 80, 0.1
    rng = np.random.default_rng(11)
    sig = np.zeros(n, dtype=[("time", np.float64), ("obs[0]", np.float64), ("reward", np.float64)])
    sig["time"] = np.arange(n) * dt
    sig["obs[0]"] = rng.uniform(-1, 1, n)
    sig["reward"] = -sig["obs[0]"] ** 2
    # Train mode: random start steps, then TD3 updates (batch 8), all inside libtfms3.
    start = {"sync": False, "seed": 4, "start_steps": 20, "batch_size": 8}
    outs = ["action[0]", "act_seq", "training", "env_steps", "search_phase"]

    def run(fmu):
        return simulate(str(fmu), stop_time=(n - 1) * dt, step_size=dt, output_interval=dt, input=sig,
                        start_values=start, fmi_type="CoSimulation", output=outs)
    ref, got = run(CONTROLLER_PM), run(compiled)
    assert_same(ref, got, outs)
    assert ref["env_steps"][-1] == n - 2 and np.all(ref["training"][1:])
    assert len(set(ref["action[0]"][30:])) > 10  # updates happened: the policy moves
