"""python -m tfms3.plot on synthetic run folders."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

import tfms3
from tfms3 import plot

PKG_DIR = os.path.dirname(os.path.dirname(os.path.abspath(tfms3.__file__)))


def _write_run(d, variant, offset, search_steps_per_eval=0, n=6):
    d.mkdir(parents=True)
    (d / "config.json").write_text(json.dumps({"variant": variant, "env": "Fake-v0", "seed": 0}))
    lines = ["env_step,eval_mean,eval_std,total_env_steps"]
    for i in range(n):
        step = 1000 * i
        lines.append(f"{step},{-1000 + 150 * i + offset},{10.0},{step + search_steps_per_eval * i}")
    (d / "eval.csv").write_text("\n".join(lines) + "\n")
    prog = ["env_step,episode,return,length,wall_s"]
    for k in range(1, 5 * n):
        prog.append(f"{200 * k},{k},{-1200 + 30 * k + offset},200,{0.1 * k}")
    (d / "progress.csv").write_text("\n".join(prog) + "\n")
    return d


@pytest.fixture
def runs(tmp_path):
    return [
        _write_run(tmp_path / "td3_s0", "td3", 0.0),
        _write_run(tmp_path / "td3_s1", "td3", 40.0),
        _write_run(tmp_path / "s3_s0", "tfms3", 100.0, search_steps_per_eval=300),
    ]


def test_grouping_by_variant_and_label(runs):
    rs = [plot.read_run(d) for d in runs]
    g = plot.group_runs(rs)
    assert list(g) == ["td3", "tfms3"] and [len(v) for v in g.values()] == [2, 1]
    g = plot.group_runs(rs, ["all"])
    assert list(g) == ["all"] and len(g["all"]) == 3
    g = plot.group_runs(rs, ["a", "b", "a"])
    assert [len(v) for v in g.values()] == [2, 1]
    with pytest.raises(ValueError):
        plot.group_runs(rs, ["a", "b"])


def test_band_mean_and_std():
    x = [np.array([0.0, 10.0]), np.array([0.0, 5.0, 10.0])]
    y = [np.array([0.0, 10.0]), np.array([2.0, 7.0, 12.0])]
    gx, m, s = plot._band(x, y, n=3)
    np.testing.assert_allclose(gx, [0, 5, 10])
    np.testing.assert_allclose(m, [1, 6, 11])
    np.testing.assert_allclose(s, [1, 1, 1])


def test_plot_writes_png(runs, tmp_path):
    out = tmp_path / "curves.png"
    assert plot.main([str(d) for d in runs] + ["--out", str(out)]) == 0
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000


def test_plot_cli_and_errors(runs, tmp_path):
    out = tmp_path / "c.png"
    r = subprocess.run([sys.executable, "-m", "tfms3.plot", *map(str, runs), "--out", str(out), "--x", "train",
                        "--label", "x"], capture_output=True, text=True, timeout=120,
                       env={**os.environ, "PYTHONPATH": PKG_DIR})
    assert r.returncode == 0, r.stderr
    assert out.is_file()
    assert plot.main([str(tmp_path / "missing"), "--out", str(out)]) == 2
    assert plot.main([str(runs[0]), str(runs[1]), "--label", "a", "--label", "b", "--label", "c"]) == 2


def test_groups_split_by_every_differing_key_but_the_seed(tmp_path):
    def run(name, variant, seed, **keys):
        d = tmp_path / name
        d.mkdir()
        cfg = {"variant": variant, "surrogate": "gp", "seed": seed, "trust_radius": 0.01, **keys}
        (d / "config.json").write_text(json.dumps({"env": "Fake-v0", "variant": variant, "seed": seed, "config": cfg}))
        (d / "eval.csv").write_text("env_step,eval_mean,eval_std,total_env_steps\n0,1,0,0\n10,2,0,12\n")
        return plot.read_run(d)

    rs = [run("a0", "tfms3", 0), run("a1", "tfms3", 1), run("b0", "tfms3", 0, surrogate="pfn"),
          run("c0", "tfms3", 0, trust_radius=0.02), run("t0", "td3", 0), run("t1", "td3", 1, surrogate="pfn")]
    g = plot.group_runs(rs)
    assert {k: len(v) for k, v in g.items()} == {
        "tfms3 surrogate=gp trust_radius=0.01": 2,
        "tfms3 surrogate=pfn trust_radius=0.01": 1,
        "tfms3 surrogate=gp trust_radius=0.02": 1,
        # td3 uses no surrogate: its runs are one group whatever the key says
        "td3 trust_radius=0.01": 2,
    }
