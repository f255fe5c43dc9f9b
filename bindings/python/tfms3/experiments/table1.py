"""One Table I across several grids (``python -m tfms3.experiments table1 SPEC [SPEC ...]``):
per environment and group, the final return, the steps to 90% of it and the held-out gain per
round, with the paper's Table I beside ours, and per environment the verdict of tfms3 against
td3 at equal training steps and at equal total interactions. Every number is computed from the
grids' archived trials (their ``trials/`` folders), as ``report SPEC`` does; the paper's are
typed in (``paper.py``)."""

from __future__ import annotations

import math
import shutil
import tempfile
from collections import OrderedDict
from pathlib import Path
from typing import Any, Dict, List, Sequence, Tuple

import numpy as np

from . import paper as P
from . import stats as S
from .archive import archive_dir, restore
from .report import (_final_at_total, _final_set, _fmt, _groups, _kind, _mean_at_evaluations,
                     _seed_holdout_gain, _steps, load_trials)
from .spec import Spec

__all__ = ["table1_lines", "archived_trials"]


def archived_trials(spec: Spec, tmp: Path) -> List[Dict[str, Any]]:
    """The grid's archived trials, unpacked under ``tmp`` and loaded (empty when none)."""
    arch = archive_dir(spec)
    if arch is None or not any(arch.glob("*.tar.xz")):
        return []
    root = Path(tmp) / spec.name
    root.mkdir(parents=True)
    restore(spec, root, host_build=arch / "BUILD.txt")
    shutil.copyfile(spec.path, root / "spec.toml")
    return load_trials(root)


def _row(env: str, label: str, rs: List[Dict[str, Any]], shown: str) -> Tuple[str, Dict[str, Any]]:
    use = _final_set(rs)
    kind = _kind(rs)
    steps = sorted({int(r["trial"]["steps"]) for r in rs})
    ref = P.TABLE1.get(env, {}).get(kind)
    paper = f"{_fmt(ref[0])} (std {_fmt(ref[1])}%) | {_steps(ref[2] / 100 * P.TABLE1_STEPS)}" if ref else "| "
    gains = np.array([_seed_holdout_gain(r) for r in use], float)
    gains = gains[np.isfinite(gains)]
    if gains.size:
        m, h = S.mean_ci(gains)
        gain = f"{_fmt(m)} ± {_fmt(h)} (n = {gains.size})"
    else:
        gain = "(no search)" if kind == "td3" else "(not measured)"
    if not use:
        return (f"| {shown} | {label} | 0 of {len(rs)} | (no finished seed) | | {paper} | {gain} |",
                {"kind": kind, "use": use})
    finals = np.array([r["eval"]["eval_mean"][-1] for r in use])
    # One seed has no spread to show: "± 0.0" would read as a measured zero.
    spread = f" ± {_fmt(finals.std(ddof=1))}" if finals.size > 1 else " (one seed, no std)"
    gx, gm = _mean_at_evaluations(use)
    hit = np.nonzero(gm >= 0.9 * gm[-1])[0]
    to90 = _steps(gx[hit[0]]) if hit.size and gm[-1] > 0 else "n/a"
    budget = "/".join(_steps(s) for s in steps)
    return (f"| {shown} | {label} | {len(use)} of {len(rs)} | {_fmt(finals.mean())}{spread} ({budget}) | {to90} | "
            f"{paper} | {gain} |", {"kind": kind, "use": use})


def _verdicts(env: str, rows: "OrderedDict[str, Dict[str, Any]]") -> List[str]:
    out = []
    td3 = [lab for lab, v in rows.items() if v["kind"] == "td3"]
    for a, va in rows.items():
        if va["kind"] == "td3":
            continue
        for b in td3:
            ra, rb = va["use"], rows[b]["use"]
            if len(ra) < 2 or len(rb) < 2:
                out.append(f"| {env} | {a} against {b} | fewer than 2 finished seeds | |")
                continue
            x_total = min(r["eval"]["total_env_steps"][-1] for r in ra + rb)
            cells = []
            for f in (lambda r: r["eval"]["eval_mean"][-1], lambda r: _final_at_total(r, x_total)):
                xa, xb = np.array([f(r) for r in ra]), np.array([f(r) for r in rb])
                _t, _df, p = S.welch(xa, xb)
                d = xa.mean() - xb.mean()
                word = ("better" if d > 0 else "worse") if math.isfinite(p) and p < 0.05 else "no measurable difference"
                cells.append(f"{_fmt(d)} (p = {_fmt(p, 3)}): {word}")
            out.append(f"| {env} | {a} against {b} | {cells[0]} | {cells[1]} at {_steps(x_total)} |")
    return out


def table1_lines(trials_by_grid: Sequence[Tuple[str, List[Dict[str, Any]]]]) -> List[str]:
    """The markdown of the cross-environment Table I for the loaded trials of each grid."""
    table = ["| environment | group | seeds finished (of those archived) | final return, ours (mean ± std, training steps) | steps to 90% of final "
             "| paper: final return (1M steps, 5 seeds) | paper: steps to 90% | held-out gain per round (mean ± 95% CI over seeds) |",
             "|---|---|---|---|---|---|---|---|"]
    verdict = ["| environment | comparison | equal training steps: difference (Welch p) | equal total interactions |",
               "|---|---|---|---|"]
    # An env in several grids (HalfCheetah at 300k and at the paper's 1M) names its grid on each
    # of its rows, so that the two schedules are never read as one group.
    grids_of: Dict[str, set] = {}
    for grid, trials in trials_by_grid:
        for t in trials:
            grids_of.setdefault(t["trial"]["env"], set()).add(grid)
    for grid, trials in trials_by_grid:
        for env in sorted({t["trial"]["env"] for t in trials}):
            shown = f"{env} ({grid})" if len(grids_of[env]) > 1 else env
            rows: "OrderedDict[str, Dict[str, Any]]" = OrderedDict()
            for (e, label), rs in _groups(trials).items():
                if e != env:
                    continue
                line, info = _row(env, label, rs, shown)
                table.append(line)
                rows[label] = info
            verdict += _verdicts(shown, rows)
    return ["## Table I across the paper's environments", "", *table, "",
            "Ours: each grid's finished seeds (the last evaluation, 10 episodes); the training budget is in "
            "brackets (our 300k grids start their rounds at 100k; the paper, like a 1M grid of ours, runs 1M steps with rounds "
            "from 150k), so a 300k row and the paper's columns are not the same experiment: it is the paper's method "
            "early in training. Steps to "
            "90%: the first evaluation step at which the seeds' mean reaches 90% of its final value (the paper's "
            "Steps (%) converted to steps of its 1M budget). Held-out gain: theta* minus theta_base on 10 fresh "
            "seeds after each round, each seed's mean over its rounds.", "",
            "### Each searching group against td3, per environment", "", *verdict, "",
            "Welch's t-test on the finished seeds' final returns (two-sided, uncorrected); equal total interactions: "
            "each trial's evaluation interpolated at the interactions every trial of the pair reached (training plus "
            "search rollouts; the held-out checks with accept = best are measurements, not counted).", ""]


def _shown(p) -> str:
    """A path as the command line in the file shows it: relative to the checkout when inside it
    (so that the file does not depend on where the checkout is)."""
    from .runner import REPO

    try:
        return Path(p).resolve().relative_to(REPO.resolve()).as_posix()
    except ValueError:
        return Path(p).as_posix()


def write_table1(specs: Sequence[Spec], out: Path) -> Path:
    with tempfile.TemporaryDirectory(prefix="tfms3-table1-") as tmp:
        got = [(spec.name, archived_trials(spec, Path(tmp))) for spec in specs]
        lines = ["# Table I across the grids", "",
                 "Generated by `python -m tfms3.experiments table1 "
                 + " ".join(_shown(s.path) for s in specs) + f" --out {_shown(out)}` from the grids' archived trials "
                 f"({', '.join(f'{n}: {len(t)}' for n, t in got)} trials).", "", *table1_lines(got)]
    out = Path(out)
    out.write_text("\n".join(lines) + "\n")
    return out
