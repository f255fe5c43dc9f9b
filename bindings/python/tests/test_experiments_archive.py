"""tfms3.experiments.archive: finished trials packed for git and restored on a new machine,
one build per grid, hostile archives refused before anything is written."""

from __future__ import annotations

import io
import json
import shutil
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
    # The Humanoid spec copied away from its trials/ folder: a grid with nothing archived, whatever
    # the committed Humanoid grid holds by now.
    empty = tmp_path / "humanoid"
    empty.mkdir()
    shutil.copy(repo / "docs/experiments/humanoid/spec.toml", empty / "spec.toml")
    specs = [load_spec(repo / "docs/experiments/halfcheetah/spec.toml"), load_spec(empty / "spec.toml")]
    md = write_table1(specs, tmp_path / "t1.md").read_text()
    assert "(halfcheetah: 30, humanoid: 0 trials)" in md
    rows = [l for l in md.splitlines() if l.startswith("| HalfCheetah-v5 | td3 |")]
    assert len(rows) == 1 and "5 of 5" in rows[0] and "(300k)" in rows[0] and "9,624.1 (std 39.6%)" in rows[0]
    assert "(no search)" in rows[0]
    verdict = [l for l in md.splitlines() if l.startswith("| HalfCheetah-v5 | tfms3 / tabpfn against td3 |")]
    assert len(verdict) == 1 and "no measurable difference" in verdict[0] and "at 300k" in verdict[0]
    assert "Humanoid-v5" not in md


def _long_grid(tmp_path, seed0_eval: str, name="arch-long", commit=C2):
    """A second spec next to the first, whose td3 runs longer (4000 steps, seeds 0 and 1), with
    both trials finished and archived; ``seed0_eval``: the first 2000 steps of seed 0."""
    d = tmp_path / name
    d.mkdir()
    (d / "spec.toml").write_text(textwrap.dedent(SPEC).replace('name = "arch"', f'name = "{name}"')
                                 .replace("steps = 2000", "steps = 4000"))
    spec = load_spec(d / "spec.toml")
    root = tmp_path / f"runs-{name}"
    for t in spec.trials:
        r = root / t.name
        r.mkdir(parents=True)
        (r / "trial.json").write_text(json.dumps(t.to_json()))
        (r / "status.json").write_text(json.dumps({"state": "done"}))
        head = seed0_eval if t.seed == 0 else f"0,1.5,0,0\n2000,{t.seed + 7},0,2000\n"
        (r / "eval.csv").write_text(f"env_step,eval_mean,eval_std,total_env_steps\n{head}4000,{t.seed + 50},0,4000\n")
    (root / "bin").mkdir()
    (root / "bin" / "BUILD.txt").write_text(commit + "\n")
    pack(spec, root)
    return spec


def test_the_td3_reference_is_checked_when_the_spec_is_loaded(tmp_path):
    from tfms3.experiments import SpecError

    spec_file = tmp_path / "exp" / "spec.toml"
    _grid(tmp_path)
    _long_grid(tmp_path, "0,1.5,0,0\n2000,7,0,2000\n")
    base = spec_file.read_text()

    def with_ref(ref):
        spec_file.write_text(f"td3_reference = {json.dumps(ref)}\n" + base)
        return load_spec(spec_file)

    assert with_ref("../arch-long/spec.toml").td3_reference == spec_file.parent / "../arch-long/spec.toml"
    assert load_spec(tmp_path / "arch-long" / "spec.toml").td3_reference is None
    for ref, message in (("../nowhere/spec.toml", "no such spec file"), ("spec.toml", "this grid itself"),
                         ("", "the path of another spec")):
        with pytest.raises(SpecError, match=message):
            with_ref(ref)
    # A reference that is not longer adds nothing: refused when given, not when reporting.
    (tmp_path / "short").mkdir()
    (tmp_path / "short" / "spec.toml").write_text(textwrap.dedent(SPEC).replace('"arch"', '"short"'))
    with pytest.raises(SpecError, match="not more than this grid's 2,000"):
        with_ref("../short/spec.toml")
    # Two specs naming each other load (the reference's own reference is not followed).
    long_file = tmp_path / "arch-long" / "spec.toml"
    long_file.write_text('td3_reference = "../exp/spec.toml"\n' + long_file.read_text())
    assert with_ref("../arch-long/spec.toml").td3_reference is not None


@pytest.mark.parametrize("same", [True, False])
def test_report_compares_with_a_longer_grids_td3_only_where_it_continues_this_ones(tmp_path, capsys, same):
    from tfms3.experiments.__main__ import main

    spec, root = _grid(tmp_path)
    # This grid's finished td3 seed 0 scored 7 at 2000 steps; the reference continues it
    # exactly, or (same=False) differs at 2000 steps: another program, left out.
    _long_grid(tmp_path, "0,1.5,0,0\n2000,7,0,2000\n" if same else "0,1.5,0,0\n2000,7.000001,0,2000\n")
    spec_file = tmp_path / "exp" / "spec.toml"
    spec_file.write_text('td3_reference = "../arch-long/spec.toml"\n' + spec_file.read_text())
    pack(spec, root)
    assert main(["report", str(spec_file), "--out", str(tmp_path / "rep")]) == 0
    assert "arch-long (td3 reference): 2 archived td3 trial(s) unpacked" in capsys.readouterr().err
    md = (tmp_path / "rep" / "report.md").read_text()
    assert "### Equal interactions beyond td3: the `arch-long` grid's td3" in md
    if same:
        assert "seed 0: its 2 evaluations up to 2k equal this grid's td3 seed 0 bit for bit" in md
    else:
        assert "seed 0: **differs** from this grid's td3 seed 0 at 1 of 2 shared evaluations" in md
    assert "seed 1: no finished td3 trial of this seed here to check it against" in md
    # A grid without searching groups has nothing to compare: no table, and no verdict.
    assert "| claim | at interactions |" not in md


def test_reference_comparison_per_searching_group_at_its_own_interactions():
    import numpy as np

    from tfms3.experiments.reference import comparison, identity_lines
    from tfms3.experiments.report import _compare

    def run(v, seed, total, ret):
        xs = np.linspace(0, total, 5)
        return {"trial": {"variant": v, "seed": seed, "steps": 1_000_000}, "done": True,
                "eval": {"env_step": np.linspace(0, 300000, 5), "total_env_steps": xs,
                         "eval_mean": ret * xs / total}}

    ref = [run("td3", s, 1e6, 10000 + 100 * s) for s in range(3)]
    groups = {"td3": [run("td3", s, 3e5, 3000 + 30 * s) for s in range(3)],
              "tfms3": [run("tfms3", s, 9e5, 7000 + 50 * s) for s in range(3)],
              "oneshot": [run("oneshot", s, 6e5, 8000) for s in range(1)]}
    lines, verdicts = comparison(groups, ref, "long", _compare)
    rows = {r[0]: r for r in ([c.strip() for c in line.split("|")[1:-1]] for line in lines[2:])}
    # Each group at the interactions all its seeds reached: tfms3 at 900k, where td3 had 9,100.
    assert rows["tfms3 ≥ td3 (long, n=3)"][1:3] == ["900k", "7,050.0"]
    assert rows["tfms3 ≥ td3 (long, n=3)"][3] == "9,090.0" and rows["tfms3 ≥ td3 (long, n=3)"][-1] == "**reversed** (p < 0.05)"
    assert rows["oneshot ≥ td3 (long, n=3)"][1] == "600k" and "no test" in rows["oneshot ≥ td3 (long, n=3)"][-1]
    assert verdicts == ["tfms3 ≥ td3 run to 1M (long) at equal total interactions = 900k: **reversed** (p < 0.05)"]
    # The reference's td3 runs a schedule this grid's td3 does not match (another eval curve up
    # to 300k): left out, with the reason.
    id_lines, ok = identity_lines(groups, ref, "long")
    assert all("differs" in l for l in id_lines[:3]) and ok == []


def test_table1_names_the_grid_of_an_env_that_two_grids_run(tmp_path):
    # HalfCheetah at 300k and at the paper's 1M: one row per grid and group, each naming its
    # grid, so that a 300k td3 and a 1M td3 are never one group.
    from tfms3.experiments.table1 import write_table1

    repo = Path(__file__).resolve().parents[3]
    specs = [load_spec(repo / f"docs/experiments/{g}/spec.toml") for g in ("halfcheetah", "halfcheetah-1m")]
    md = write_table1(specs, tmp_path / "t1.md").read_text()
    short = [l for l in md.splitlines() if l.startswith("| HalfCheetah-v5 (halfcheetah) | td3 |")]
    long = [l for l in md.splitlines() if l.startswith("| HalfCheetah-v5 (halfcheetah-1m) | td3 |")]
    assert len(short) == 1 and "(300k)" in short[0]
    assert len(long) == 1 and "(1M)" in long[0]
    assert not [l for l in md.splitlines() if l.startswith("| HalfCheetah-v5 |")]
