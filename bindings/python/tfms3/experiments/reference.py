"""The td3 reference at equal interactions: another grid's longer td3 trials (``td3_reference``).

A searching trial's rollouts take its total interactions far past its training steps (a 300k
HalfCheetah tfms3 trial ends at about 972k), while the grid's td3 stops at 300k. The
comparison at equal total interactions then stops at td3's end, where the searching groups have
trained for fewer steps, and nothing in the grid answers beyond it. A grid at a longer schedule
(the 1M grid) runs td3 on the same seeds with the same configuration, so its td3 trials are the
continuation of this grid's: the report checks that (their evaluations up to this grid's budget
must equal this grid's td3, bit for bit, seed by seed) and then compares every searching group
with them at the interactions the searching groups reached.
"""

from __future__ import annotations

from typing import Any, Dict, List, Sequence, Tuple

import numpy as np

from ._common import _fmt, _steps

__all__ = ["reference_trials", "identity_lines", "comparison"]


def reference_trials(trials: Sequence[Dict[str, Any]], env: str) -> List[Dict[str, Any]]:
    """The reference grid's finished td3 trials on ``env`` (seed order)."""
    rs = [t for t in trials if t["trial"]["env"] == env and t["trial"]["variant"] == "td3"
          and t["done"] and t["eval"]]
    return sorted(rs, key=lambda t: t["trial"]["seed"])


def _td3_here(groups) -> List[Dict[str, Any]]:
    return [r for rs in groups.values() if rs[0]["trial"]["variant"] == "td3"
            for r in rs if r["done"] and r["eval"]]


def identity_lines(groups, ref: List[Dict[str, Any]], ref_name: str) -> Tuple[List[str], List[Dict[str, Any]]]:
    """Whether each reference trial continues this grid's td3 trial of the same seed: every
    evaluation both have (this grid's schedule) equal, bit for bit. Returns the report's lines
    and the reference trials that may stand in for td3 beyond this grid (those that match, and
    those whose seed this grid has no finished td3 trial for, which the lines say)."""
    here = {r["trial"]["seed"]: r for r in _td3_here(groups)}
    ok, lines = [], []
    for r in ref:
        s = r["trial"]["seed"]
        mine = here.get(s)
        if mine is None:
            lines.append(f"seed {s}: no finished td3 trial of this seed here to check it against")
            ok.append(r)
            continue
        a, b = mine["eval"], r["eval"]
        shared, ia, ib = np.intersect1d(a["env_step"], b["env_step"], return_indices=True)
        same = np.array_equal(a["eval_mean"][ia], b["eval_mean"][ib]) and np.array_equal(
            a["total_env_steps"][ia], b["total_env_steps"][ib])
        if same and shared.size == a["env_step"].size:
            lines.append(f"seed {s}: its {shared.size} evaluations up to {_steps(shared[-1])} equal this grid's "
                         f"td3 seed {s} bit for bit")
            ok.append(r)
        else:
            diff = int(np.sum(a["eval_mean"][ia] != b["eval_mean"][ib]))
            lines.append(f"seed {s}: **differs** from this grid's td3 seed {s} at {diff} of {shared.size} shared "
                         "evaluations, so it is not this grid's td3 continued and is left out")
    mine = [here[r["trial"]["seed"]] for r in ok if r["trial"]["seed"] in here]
    if mine and len(mine) < len(here):
        # A subset of the seeds may sit above or below the grid's mean: say where they stood.
        end = lambda rs: float(np.mean([r["eval"]["eval_mean"][-1] for r in rs]))  # noqa: E731
        lines.append(f"at this grid's budget the reference's seeds scored {_fmt(end(mine))} (mean of {len(mine)}), "
                     f"this grid's td3 {_fmt(end(list(here.values())))} (mean of all {len(here)} seeds): the "
                     "reference stands for td3 only as well as its seeds stand for this grid's")
    return lines, ok


def comparison(groups, ref: List[Dict[str, Any]], ref_name: str, compare) -> Tuple[List[str], List[str]]:
    """Every searching group's final return at equal total interactions against the reference
    td3 at the same interactions: per group, the interactions all its finished seeds reached (a
    group that rolls out less per round reaches fewer), capped by the reference's end.
    ``compare`` is the report's two-sample cell writer. Returns (table lines, verdict lines)."""
    searching = [(lab, [r for r in rs if r["done"] and r["eval"]]) for lab, rs in groups.items()
                 if rs[0]["trial"]["variant"] != "td3"]
    searching = [(lab, rs) for lab, rs in searching if rs]
    if not searching or not ref:
        return [], []
    ref_end = min(r["eval"]["total_env_steps"][-1] for r in ref)
    steps = _steps(ref[0]["trial"]["steps"])
    lines = [f"| claim | at interactions | mean A | mean td3 to {steps} | A − td3 | 95% bootstrap CI | "
             "Welch t | p | verdict |", "|---|---|---|---|---|---|---|---|---|"]
    verdicts = []
    for lab, rs in searching:
        x = min(min(r["eval"]["total_env_steps"][-1] for r in rs), ref_end)
        at = lambda r: float(np.interp(x, r["eval"]["total_env_steps"], r["eval"]["eval_mean"]))  # noqa: E731
        xa, xb = np.array([at(r) for r in rs]), np.array([at(r) for r in ref])
        claim = f"{lab} ≥ td3 ({ref_name}, n={len(ref)})"
        if len(xa) < 2 or len(xb) < 2:
            lines.append(f"| {claim} | {_steps(x)} | {_fmt(xa.mean())} | {_fmt(xb.mean())} | "
                         f"{_fmt(xa.mean() - xb.mean())} | | | | fewer than 2 seeds on a side: no test |")
            continue
        cells, v = compare(xa, xb, "holds (p < 0.05)", "**reversed** (p < 0.05)")
        lines.append(f"| {claim} | {_steps(x)} | {cells} | {v} |")
        verdicts.append(f"{lab} ≥ td3 run to {steps} ({ref_name}) at equal total interactions = {_steps(x)}: {v}")
    return lines, verdicts
