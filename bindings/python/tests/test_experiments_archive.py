"""tfms3.experiments.archive: finished trials packed for git and restored on a new machine,
one build per grid, hostile archives refused before anything is written."""

from __future__ import annotations

import io
import json
import lzma
import tarfile
import textwrap
from pathlib import Path

import pytest

from tfms3.experiments import load_spec
from tfms3.experiments.archive import pack, restore
from tfms3.experiments.runner import run_spec, trial_status

SPEC = """
    name = "arch"
    envs = ["HalfCheetah-v5"]
    seeds = [0, 1]
    [budget]
    steps = 2000
    [[variants]]
    variant = "td3"
"""
C1 = "commit " + "1" * 40
C2 = "commit " + "2" * 40


def _grid(tmp_path, commit=C1):
    """A spec with two trials next to its trials/ folder, a run folder whose first trial is
    finished and whose second is half-way (a checkpoint), and a frozen host's BUILD.txt."""
    (tmp_path / "exp").mkdir()
    spec_file = tmp_path / "exp" / "spec.toml"
    spec_file.write_text(textwrap.dedent(SPEC))
    spec = load_spec(spec_file)
    root = tmp_path / "runs"
    for t, state in zip(spec.trials, ("done", "running")):
        d = root / t.name
        d.mkdir(parents=True)
        (d / "trial.json").write_text(json.dumps(t.to_json()))
        (d / "status.json").write_text(json.dumps({"state": state, "cpu": "X (avx2)"}))
        (d / "eval.csv").write_text(f"env_step,eval_mean,eval_std,total_env_steps\n0,1.5,0,0\n2000,{t.seed + 7},0,2000\n")
        (d / "checkpoint.tfms3").write_bytes(b"\0" * 1000)
    (root / "bin").mkdir()
    (root / "bin" / "BUILD.txt").write_text(commit + "\nbuilt x\n")
    return spec, root


def test_pack_keeps_finished_trials_small_files_reproducibly(tmp_path):
    spec, root = _grid(tmp_path)
    dest = tmp_path / "exp" / "trials"
    assert pack(spec, root) == ["halfcheetah-td3-s0"]
    arc = dest / "halfcheetah-td3-s0.tar.xz"
    with tarfile.open(fileobj=io.BytesIO(lzma.decompress(arc.read_bytes()))) as tar:
        assert sorted(tar.getnames()) == ["eval.csv", "status.json", "trial.json"]  # no checkpoint
    assert (dest / "BUILD.txt").read_text().splitlines()[0] == C1
    first = arc.read_bytes()
    (root / "halfcheetah-td3-s0" / "eval.csv").touch()  # same bytes, new mtime: nothing rewritten
    assert pack(spec, root) == [] and arc.read_bytes() == first
    # One grid, one build: a run folder of another commit cannot add to this archive.
    (root / "bin" / "BUILD.txt").write_text(C2 + "\n")
    with pytest.raises(ValueError, match="one grid, one build"):
        pack(spec, root)
    (root / "bin" / "BUILD.txt").write_text(C1 + " (+ local changes)\n")
    with pytest.raises(ValueError, match="uncommitted"):
        pack(spec, root)


def test_restore_on_a_new_machine_then_run_skips_the_archived_trial(tmp_path):
    spec, root = _grid(tmp_path)
    pack(spec, root)
    fresh = tmp_path / "fresh"
    (fresh / "bin").mkdir(parents=True)
    (fresh / "bin" / "BUILD.txt").write_text(C1 + "\n")
    assert restore(spec, fresh, host_build=fresh / "bin" / "BUILD.txt") == ["halfcheetah-td3-s0"]
    assert trial_status(fresh, spec.trials[0]) == "done"
    assert (fresh / "halfcheetah-td3-s0" / "eval.csv").read_text() == (root / "halfcheetah-td3-s0" / "eval.csv").read_text()
    assert not (fresh / spec.trials[1].name).exists()
    assert restore(spec, fresh, host_build=fresh / "bin" / "BUILD.txt") == []  # already there
    # run_spec restores before it schedules: with every trial archived it has nothing to run
    # (and so never starts Ray).
    (root / spec.trials[1].name / "status.json").write_text(json.dumps({"state": "done"}))
    pack(spec, root)
    host = fresh / "bin" / "tfms3-mujoco"
    host.write_text("#!/bin/sh\nexit 3\n")
    host.chmod(0o755)
    assets = tmp_path / "assets"
    assets.mkdir()
    out = io.StringIO()
    assert run_spec(spec, fresh / "grid", host=str(host), assets=str(assets), out=out) == 0
    assert "2 finished trial(s) restored" in out.getvalue() and "(2 done," in out.getvalue()


def test_restore_refuses_another_build_or_a_changed_spec(tmp_path):
    spec, root = _grid(tmp_path)
    pack(spec, root)
    fresh = tmp_path / "fresh"
    fresh.mkdir()
    (fresh / "BUILD.txt").write_text(C2 + "\n")
    with pytest.raises(ValueError, match="mixing builds"):
        restore(spec, fresh / "g", host_build=fresh / "BUILD.txt")
    with pytest.raises(ValueError, match="unknown build"):
        restore(spec, fresh / "g", host_build=fresh / "none.txt")
    assert not (fresh / "g").exists()
    other = load_spec((tmp_path / "exp" / "spec.toml").write_text(textwrap.dedent(SPEC).replace("2000", "3000"))
                      and tmp_path / "exp" / "spec.toml")
    (fresh / "BUILD.txt").write_text(C1 + "\n")
    with pytest.raises(ValueError, match="another configuration"):
        restore(other, fresh / "g", host_build=fresh / "BUILD.txt")
    assert not (fresh / "g").exists()


def _hostile(path, members):
    raw = io.BytesIO()
    with tarfile.open(fileobj=raw, mode="w") as tar:
        for info, data in members:
            tar.addfile(info, io.BytesIO(data) if data is not None else None)
    path.write_bytes(lzma.compress(raw.getvalue()))


def _file(name, data=b"{}"):
    info = tarfile.TarInfo(name)
    info.size = len(data)
    return info, data


def _link(name, target):
    info = tarfile.TarInfo(name)
    info.type, info.linkname = tarfile.SYMTYPE, target
    return info, None


@pytest.mark.parametrize("members, message", [
    ([_file("../../escape.txt")], "unexpected member"),
    ([_file("trial.json"), _link("eval.csv", "/etc/passwd")], "unexpected member"),
    ([_file("trial.json"), _file("trial.json")], "unexpected member"),
    ([_file("eval.csv")], "no trial.json"),
    (None, "not a trial archive"),
])
def test_hostile_archives_are_refused_before_anything_is_written(tmp_path, members, message):
    spec, root = _grid(tmp_path)
    pack(spec, root)
    arc = tmp_path / "exp" / "trials" / "halfcheetah-td3-s0.tar.xz"
    if members is None:
        arc.write_bytes(b"not xz at all")
    else:
        _hostile(arc, members)
    fresh = tmp_path / "fresh"
    fresh.mkdir()
    (fresh / "BUILD.txt").write_text(C1 + "\n")
    with pytest.raises(ValueError, match=message):
        restore(spec, fresh / "g", host_build=fresh / "BUILD.txt")
    assert not (fresh / "g").exists() and not (tmp_path / "escape.txt").exists()


def test_report_of_a_spec_is_built_from_its_archived_trials_alone(tmp_path, capsys):
    # A fresh clone rebuilds the committed report from git: no run folder, nothing under runs/.
    from tfms3.experiments.__main__ import main

    spec, root = _grid(tmp_path)
    spec_file = tmp_path / "exp" / "spec.toml"
    assert main(["report", str(spec_file), "--out", str(tmp_path / "rep")]) == 2
    assert "no archived trials" in capsys.readouterr().err
    pack(spec, root)
    assert main(["report", str(spec_file), "--out", str(tmp_path / "rep")]) == 0
    md = (tmp_path / "rep" / "report.md").read_text()
    assert md.startswith("# arch:") and "trials: 1 (1 finished)" in md
    assert "1 archived trial(s) of 2 unpacked" in capsys.readouterr().err
    # The temporary run folder is gone; the spec's folder holds only what it held.
    assert sorted(p.name for p in (tmp_path / "exp").iterdir()) == ["spec.toml", "trials"]


def test_without_the_library_the_driver_says_so_in_one_message(tmp_path):
    # A fresh clone that has not built libtfms3: the spec's configs cannot be checked. One
    # message with the loader's hint and exit 2, not a traceback (and no second one from
    # Config.__del__ of a Config that never got a handle).
    import os
    import subprocess
    import sys
    from pathlib import Path

    spec_file = tmp_path / "spec.toml"
    spec_file.write_text(textwrap.dedent(SPEC))
    env = dict(os.environ, TFMS3_LIB=str(tmp_path / "no-such-libtfms3.so"),
               PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    p = subprocess.run([sys.executable, "-m", "tfms3.experiments", "status", str(spec_file)],
                       capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120)
    assert p.returncode == 2, p.stderr
    assert p.stderr.startswith("tfms3.experiments: ") and "no-such-libtfms3.so" in p.stderr
    assert "Traceback" not in p.stderr and "Exception ignored" not in p.stderr


def test_table1_across_grids_from_the_committed_archives(tmp_path):
    # The cross-environment Table I is built from the archived trials alone: the committed
    # HalfCheetah grid (30 trials) and a grid with no archive yet (its rows are simply absent).
    from tfms3.experiments import load_spec
    from tfms3.experiments.table1 import write_table1

    repo = Path(__file__).resolve().parents[3]
    specs = [load_spec(repo / "docs/experiments/halfcheetah/spec.toml"), load_spec(repo / "docs/experiments/humanoid/spec.toml")]
    md = write_table1(specs, tmp_path / "t1.md").read_text()
    assert "(halfcheetah: 30, humanoid: 0 trials)" in md
    rows = [l for l in md.splitlines() if l.startswith("| HalfCheetah-v5 | td3 |")]
    assert len(rows) == 1 and "5 of 5" in rows[0] and "(300k)" in rows[0] and "9,624.1 (std 39.6%)" in rows[0]
    assert "(no search)" in rows[0]
    verdict = [l for l in md.splitlines() if l.startswith("| HalfCheetah-v5 | tfms3 / tabpfn against td3 |")]
    assert len(verdict) == 1 and "no measurable difference" in verdict[0] and "at 300k" in verdict[0]
    assert "Humanoid-v5" not in md
