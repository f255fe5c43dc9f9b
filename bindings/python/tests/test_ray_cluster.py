"""tfms3.experiments on a Ray cluster of two nodes (``--address``), the path a user with a
cluster takes: a head (``ray start --head``) and a second node (``ray start --address``) on
this machine, loopback only, each with one CPU, then a two-trial grid through the CLI with
``--address``, both trials finished, and the report built from them.

The cluster gets its own temp dir and ports, and only its own processes are stopped at the
end (found by that temp dir): ``ray stop`` would also stop any other Ray instance on the
machine, a running grid's included."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[3]
HOST = ROOT / "build" / "tfms3-mujoco"
ASSETS = ROOT / "build" / "assets"

SPEC = """
    name = "cluster"
    envs = ["HalfCheetah-v5"]
    seeds = [5]
    surrogates = ["gp"]
    [budget]
    steps = 1500
    eval_every = 500
    eval_episodes = 1
    checkpoint_every = 1000
    [set]
    hidden_sizes = [32, 32]
    batch_size = 64
    start_steps = 500
    search_start = 1000
    search_period = 500
    grad_window = 16
    context_size = 4
    inner_iters = 0
    [[variants]]
    variant = "td3"
    [[variants]]
    variant = "random"
"""


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _ray() -> str:
    exe = Path(sys.executable).parent / "ray"
    if not exe.exists():
        pytest.fail(f"no ray CLI next to {sys.executable} (scripts/setup.sh installs ray into the venv)")
    return str(exe)


def _node_args(temp_dir: str) -> list:
    # Every port a node binds by default is made its own (two nodes share this machine).
    return ["--node-ip-address=127.0.0.1", "--num-cpus=1", f"--temp-dir={temp_dir}", "--disable-usage-stats", f"--dashboard-agent-listen-port={_free_port()}",
            f"--dashboard-agent-grpc-port={_free_port()}", f"--runtime-env-agent-port={_free_port()}",
            f"--metrics-export-port={_free_port()}", f"--node-manager-port={_free_port()}",
            f"--object-manager-port={_free_port()}"]


def _own_processes(marker: str) -> list:
    """PIDs of processes whose command line names ``marker`` (the cluster's temp dir)."""
    pids = []
    for p in Path("/proc").iterdir():
        if not p.name.isdigit() or int(p.name) == os.getpid():
            continue
        try:
            cmd = (p / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if marker in cmd:
            pids.append(int(p.name))
    return pids


def _stop_cluster(marker: str) -> None:
    for sig, wait in ((signal.SIGTERM, 10.0), (signal.SIGKILL, 5.0)):
        pids = _own_processes(marker)
        for pid in pids:
            try:
                os.kill(pid, sig)
            except OSError:
                pass
        end = time.time() + wait
        while _own_processes(marker) and time.time() < end:
            time.sleep(0.2)
        if not _own_processes(marker):
            return


def test_two_trials_on_a_two_node_cluster_with_address(tmp_path):
    assert HOST.is_file() and ASSETS.is_dir(), "make tfms3-mujoco envs-check-assets first (make test-python does)"
    ray = _ray()
    # A short path: Ray's Unix sockets live under the temp dir (at most 107 bytes).
    temp_dir = tempfile.mkdtemp(prefix="tfms3ray", dir="/tmp")
    port = _free_port()
    address = f"127.0.0.1:{port}"
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}
    try:
        subprocess.run([ray, "start", "--head", f"--port={port}", "--include-dashboard=false", *_node_args(temp_dir)],
                       env=env, check=True,
                       capture_output=True, timeout=120)
        subprocess.run([ray, "start", f"--address={address}", *_node_args(temp_dir)], env=env, check=True,
                       capture_output=True, timeout=120)
        # Both nodes are up before the grid starts (a node that failed to join would leave one CPU).
        probe = ("import json, ray, sys; ray.init(address=sys.argv[1], log_to_driver=False); "
                 "print(json.dumps(sum(1 for n in ray.nodes() if n['Alive'])))")
        deadline = time.time() + 60
        while True:
            out = subprocess.run([sys.executable, "-c", probe, address], env=env, capture_output=True, text=True,
                                 timeout=120)
            if out.returncode == 0 and out.stdout.strip().splitlines()[-1] == "2":
                break
            assert time.time() < deadline, f"the second node never joined: {out.stdout} {out.stderr}"
            time.sleep(1)

        spec = tmp_path / "cluster.toml"
        spec.write_text(textwrap.dedent(SPEC))
        runs = tmp_path / "runs"
        cli = [sys.executable, "-m", "tfms3.experiments"]
        r = subprocess.run([*cli, "run", str(spec), "--out", str(runs), "--address", address, "--host", str(HOST),
                            "--assets", str(ASSETS), "--progress-every", "5"],
                           env=env, capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, r.stdout + r.stderr
        assert "[2/2] done" in r.stdout, r.stdout
        names = sorted(p.name for p in runs.iterdir() if (p / "trial.json").is_file())
        assert names == ["halfcheetah-random-s5", "halfcheetah-td3-s5"]
        for n in names:
            st = json.loads((runs / n / "status.json").read_text())
            assert st["state"] == "done" and st["returncode"] == 0, st
            ev = (runs / n / "eval.csv").read_text().splitlines()
            assert [int(l.split(",")[0]) for l in ev[1:]] == [0, 500, 1000, 1500]
        rounds = (runs / "halfcheetah-random-s5" / "search.jsonl").read_text().splitlines()
        assert [json.loads(l)["env_step"] for l in rounds] == [1000, 1500]

        rep = subprocess.run([*cli, "report", str(runs), "--out", str(tmp_path / "report")], env=env,
                             capture_output=True, text=True, timeout=300)
        assert rep.returncode == 0, rep.stdout + rep.stderr
        md = (tmp_path / "report" / "report.md").read_text()
        assert "### Table I" in md and "| random |" in md and "| td3 |" in md
    finally:
        _stop_cluster(temp_dir)
        assert not _own_processes(temp_dir), "the cluster's processes are gone"


def test_ray_head_script_starts_a_private_head_and_stops_only_it():
    """scripts/ray_head.sh, the head two grids' drivers share: it starts with the CPUs asked
    for, refuses a second head on the same temp dir and a CPU count that is not one, and
    `stop` ends its own processes (a decoy naming another temp dir lives on)."""
    script = ROOT / "scripts" / "ray_head.sh"
    temp_dir = tempfile.mkdtemp(prefix="tfms3head", dir="/tmp")
    port = _free_port()
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0", "RAY_HEAD_DIR": temp_dir, "RAY_HEAD_PORT": str(port)}
    decoy = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(300)",
                              tempfile.mkdtemp(prefix="tfms3other", dir="/tmp")])
    try:
        bad = subprocess.run(["bash", str(script), "start", "0"], env=env, capture_output=True, text=True,
                             timeout=60)
        assert bad.returncode == 2 and "positive integer" in bad.stderr, bad.stderr
        assert not _own_processes(temp_dir), "a refused start leaves nothing running"
        r = subprocess.run(["bash", str(script), "start", "1"], env=env, capture_output=True, text=True,
                           timeout=180)
        assert r.returncode == 0, r.stdout + r.stderr
        address = r.stdout.strip().splitlines()[-1]
        assert address == f"127.0.0.1:{port}"
        probe = ("import json, ray, sys; ray.init(address=sys.argv[1], log_to_driver=False); "
                 "print(json.dumps(ray.cluster_resources().get('CPU')))")
        out = subprocess.run([sys.executable, "-c", probe, address], env=env, capture_output=True, text=True,
                             timeout=120)
        assert out.returncode == 0 and out.stdout.strip().splitlines()[-1] == "1.0", out.stdout + out.stderr
        again = subprocess.run(["bash", str(script), "start", "1"], env=env, capture_output=True, text=True,
                               timeout=60)
        assert again.returncode == 1 and "already running" in again.stderr, again.stderr
        stop = subprocess.run(["bash", str(script), "stop"], env=env, capture_output=True, text=True, timeout=60)
        assert stop.returncode == 0, stop.stderr
        assert not _own_processes(temp_dir), "stop ends the head's processes"
        assert decoy.poll() is None, "stop ends only its own head's processes"
    finally:
        decoy.kill()
        decoy.wait()
        _stop_cluster(temp_dir)
