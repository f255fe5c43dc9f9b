"""The report of an experiment folder: markdown + PNGs.

Every number comes from the trials' own files (eval.csv, progress.csv, search.jsonl,
config.json, status.json); nothing is typed in. Finished trials are used where a final value
is needed; a group with unfinished seeds says so. Sections:

1. learning curves against training steps and against total env interactions (mean and 95%
   CI over seeds);
2. Table I: final return mean +- std, std %, steps to 90% of the final mean;
3. the paper's ordering (TFM-S3 >= one-shot >= random >= TD3) with Welch tests and bootstrap
   CIs, at equal training steps and at equal total interactions;
4. search dynamics: the delta-y heatmap and one round;
5. screening quality from the pool diagnostic: the Spearman curve with scatter panels, the
   top-1 percentile table;
6. in-round gain (selection-biased) against held-out gain (theta* and theta_base on fresh
   seeds);
7. cost: wall time, env steps by kind, surrogate seconds.
"""

from __future__ import annotations

import json
import math
from collections import Counter, OrderedDict
from pathlib import Path
from typing import Any, Dict, Iterable, List, Optional, Sequence, Tuple

import numpy as np

from . import paper as PAPER
from ._common import _fmt, _plt, _steps, _top1
from . import reference as REF
from . import signal as SIGNAL
from . import stats as S
from .spec import _text as spec_text_value

__all__ = ["load_trials", "write_report"]

PAPER_ORDER = ("tfms3", "oneshot", "random", "td3")


def _csv(path: Path) -> Dict[str, np.ndarray]:
    import csv

    try:
        with open(path, newline="") as f:
            rows = list(csv.DictReader(f))
    except OSError:
        return {}
    if not rows:
        return {}
    out = {}
    for k in rows[0]:
        try:
            out[k] = np.array([float(r[k]) for r in rows])
        except (TypeError, ValueError):
            pass
    return out


def _jsonl(path: Path) -> List[Dict[str, Any]]:
    out = []
    try:
        with open(path) as f:
            for line in f:
                line = line.strip()
                if line:
                    try:
                        out.append(json.loads(line))
                    except ValueError:
                        pass  # a line cut by a kill
    except OSError:
        pass
    return out


def _unique_rounds(records: Iterable[Dict[str, Any]]) -> List[Dict[str, Any]]:
    """One record per round, the last one written: a host killed after a round but before its
    next checkpoint logged a round that the resumed process ran again (hosts built before
    `--resume` trimmed search.jsonl leave both; the later one is the run's)."""
    by_round: "OrderedDict[Any, Dict[str, Any]]" = OrderedDict()
    for i, r in enumerate(records):
        key = r.get("round", ("line", i))
        by_round.pop(key, None)
        by_round[key] = r
    return sorted(by_round.values(), key=lambda r: (r.get("round") is None, r.get("round") or 0))


def load_trials(root: Path) -> List[Dict[str, Any]]:
    """Every trial folder under ``root`` with its files parsed."""
    trials = []
    for d in sorted(Path(root).iterdir()):
        tj = d / "trial.json"
        if not tj.is_file():
            continue
        t = json.loads(tj.read_text())
        st = {}
        try:
            st = json.loads((d / "status.json").read_text())
        except (OSError, ValueError):
            pass
        cfg = {}
        try:
            cfg = json.loads((d / "config.json").read_text())
        except (OSError, ValueError):
            pass
        records = _jsonl(d / "search.jsonl")
        # Measurement-only records (src/search/measure.rs: a td3 run's probe rounds, the round
        # designs) are not the run's rounds: they never changed its actor.
        kind = lambda r: (r.get("measure") or {}).get("kind")  # noqa: E731
        rounds = _unique_rounds(r for r in records if "iterations" in r and kind(r) is None)
        probes = _unique_rounds(r for r in records if "iterations" in r and kind(r) == "probe")
        designs = list({(r["measure"].get("step"), r["measure"].get("design")): r
                        for r in records if "iterations" in r and kind(r) == "design"}.values())
        trials.append({"dir": d, "trial": t, "status": st, "config": cfg, "eval": _csv(d / "eval.csv"),
                       "progress": _csv(d / "progress.csv"), "rounds": rounds, "probes": probes,
                       "designs": designs, "done": st.get("state") == "done"})
    return trials


def _groups(trials: Sequence[Dict[str, Any]]) -> "OrderedDict[Tuple[str, str], List[Dict[str, Any]]]":
    g: "OrderedDict[Tuple[str, str], List[Dict[str, Any]]]" = OrderedDict()
    for t in trials:
        g.setdefault((t["trial"]["env"], t["trial"]["group"]), []).append(t)
    return g


def _final_set(rs: List[Dict[str, Any]]) -> List[Dict[str, Any]]:
    done = [r for r in rs if r["done"] and r["eval"]]
    return done


def _band(xs: List[np.ndarray], ys: List[np.ndarray], n: int = 120):
    hi, lo = min(x[-1] for x in xs), max(x[0] for x in xs)
    grid = np.linspace(lo, hi, n) if len(xs) > 1 else xs[0]
    stack = np.stack([np.interp(grid, x, y) for x, y in zip(xs, ys)])
    m = stack.mean(0)
    if len(xs) > 1:
        h = S.t_ppf(0.975, len(xs) - 1) * stack.std(0, ddof=1) / math.sqrt(len(xs))
    else:
        h = np.zeros_like(m)
    return grid, m, h


def _kind(group_rs: List[Dict[str, Any]]) -> str:
    return group_rs[0]["trial"]["variant"]


def _curves(env: str, groups, out: Path, ref: Sequence[Dict[str, Any]] = (), ref_label: str = "") -> Tuple[str, float]:
    """The two learning-curve panels; returns the figure name and the common total-interactions x.
    ``ref``: a longer grid's td3 trials (reference.py), drawn on the interactions panel only (on
    the training-steps panel they would only stretch the axis past this grid's budget)."""
    plt = _plt()
    from matplotlib.ticker import FuncFormatter

    fig, axes = plt.subplots(1, 2, figsize=(13, 4.8))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    # The comparisons at equal interactions use finished seeds only, so the common x comes
    # from them (a running trial's progress would pull it down); running trials only when no
    # group has finished one.
    finished = [r for rs in groups.values() for r in _final_set(rs)]
    x_total = min((r["eval"]["total_env_steps"][-1] for r in
                   (finished or [r for rs in groups.values() for r in rs]) if r["eval"]), default=float("nan"))
    for gi, (label, rs) in enumerate(groups.items()):
        use = _final_set(rs)
        running = not use
        use = use or [r for r in rs if r["eval"]]
        if not use:
            continue
        c = colors[gi % len(colors)]
        for ax, col in zip(axes, ("env_step", "total_env_steps")):
            gx, m, h = _band([r["eval"][col] for r in use], [r["eval"]["eval_mean"] for r in use])
            ax.plot(gx, m, color=c, lw=2, ls="--" if running else "-",
                    label=f"{label} (n={len(use)}{', running' if running else ''})")
            ax.fill_between(gx, m - h, m + h, color=c, alpha=0.18, lw=0)
    if ref:
        # The reference's band as the groups' own (same interpolation, same t-interval).
        gx, m, h = _band([r["eval"]["total_env_steps"] for r in ref], [r["eval"]["eval_mean"] for r in ref])
        axes[1].plot(gx, m, color="black", lw=1.5, ls="-.", label=f"{ref_label} (n={len(ref)})")
        axes[1].fill_between(gx, m - h, m + h, color="black", alpha=0.10, lw=0)
        axes[1].legend(fontsize=8, loc="best")
    for ax, xl in zip(axes, ("training env steps", "total env interactions (training + search)")):
        ax.set_xlabel(xl)
        ax.set_ylabel("evaluation return (deterministic policy)")
        ax.grid(True, alpha=0.3)
        ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _p: _steps(v)))
    if math.isfinite(x_total):
        axes[1].axvline(x_total, color="gray", ls=":", lw=1)
    axes[0].legend(fontsize=8, loc="best")
    fig.suptitle(f"{env}: mean and 95% CI over seeds")
    fig.tight_layout()
    name = f"curves_{env.split('-')[0].lower()}.png"
    fig.savefig(out / name, dpi=110)
    plt.close(fig)
    return name, x_total


def _final_at_total(r: Dict[str, Any], x: float) -> float:
    e = r["eval"]
    return float(np.interp(x, e["total_env_steps"], e["eval_mean"]))


def _mean_at_evaluations(use: List[Dict[str, Any]]) -> Tuple[np.ndarray, np.ndarray]:
    """The seeds' mean return at the training steps every seed evaluated at (the grid's seeds
    share one evaluation schedule). "Steps to 90%" is read off these points, not off the plot's
    interpolation grid, so it is an evaluation step and claims no finer resolution than the
    schedule has. Seeds with no shared step (other schedules) fall back to that grid."""
    steps = [np.asarray(r["eval"]["env_step"], dtype=float) for r in use]
    common = steps[0]
    for x in steps[1:]:
        common = np.intersect1d(common, x)
    if common.size == 0:
        gx, gm, _ = _band(steps, [r["eval"]["eval_mean"] for r in use])
        return gx, gm
    ys = [np.asarray(r["eval"]["eval_mean"], dtype=float)[np.searchsorted(x, common)]
          for x, r in zip(steps, use)]
    return common, np.mean(ys, axis=0)


def _table1(groups) -> List[str]:
    lines = ["| group | seeds done | final return (mean ± std) | std % | steps to 90% of final |",
             "|---|---|---|---|---|"]
    for label, rs in groups.items():
        use = _final_set(rs)
        if not use:
            lines.append(f"| {label} | 0 of {len(rs)} | (no finished seed) | | |")
            continue
        finals = np.array([r["eval"]["eval_mean"][-1] for r in use])
        m, sd = finals.mean(), (finals.std(ddof=1) if finals.size > 1 else 0.0)
        gx, gm = _mean_at_evaluations(use)
        target = 0.9 * gm[-1]
        hit = np.nonzero(gm >= target)[0]
        to90 = _steps(gx[hit[0]]) if hit.size and gm[-1] > 0 else "n/a"
        pct = 100 * sd / abs(m) if m else float("nan")
        lines.append(f"| {label} | {len(use)} of {len(rs)} | {_fmt(m)} ± {_fmt(sd)} | {_fmt(pct)} | {to90} |")
    return lines


def _interactions_note(groups, x_total: float, ref_name: Optional[str] = None) -> List[str]:
    """Where the equal-interactions comparison stands when td3 stops far short of the searching
    groups' interactions: only up to td3's end, and nothing in the grid answers beyond it (issue
    30: a longer td3 run is the reference there; ``ref_name``, when the spec names one)."""
    td3 = [r for lab, rs in groups.items() if _kind(rs) == "td3" for r in _final_set(rs)]
    other = [r for lab, rs in groups.items() if _kind(rs) != "td3" for r in _final_set(rs)]
    if not td3 or not other or not math.isfinite(x_total):
        return []
    end_td3 = max(r["eval"]["total_env_steps"][-1] for r in td3)
    end_other = max(r["eval"]["total_env_steps"][-1] for r in other)
    if end_other < 1.5 * end_td3:
        return []
    return [f"Where the comparison at equal interactions stands: td3's trials end at {_steps(end_td3)} "
            f"interactions (their training steps), the searching groups' at up to {_steps(end_other)}, so the "
            f"comparison is made at {_steps(x_total)}, where the searching groups have trained for fewer steps. "
            + (f"Beyond that, the td3 trials of the `{ref_name}` grid are the reference (below)."
               if ref_name else "Beyond that this grid has no td3 reference: a td3 run as long as the searching "
               "groups' interactions would give it (a spec's `td3_reference` names such a grid)."), ""]


def _paper_table1(env: str, groups) -> List[str]:
    """The paper's Table I row for ``env`` beside ours, when the grid runs the paper's budget
    (1M steps); nothing otherwise (a 300k grid's report says so in its setup)."""
    ref = PAPER.TABLE1.get(env)
    steps = {int(r["trial"].get("steps", 0)) for rs in groups.values() for r in rs}
    if not ref or steps != {PAPER.TABLE1_STEPS}:
        return []
    lines = ["", "The paper's Table I at the same budget (1M steps, 5 seeds; its Std (%) and Steps (%) as printed, "
             "Steps = the fraction of the 1M budget to reach 90% of the final return):", "",
             "| paper | final return (mean) | Std (%) | steps to 90% of final |", "|---|---|---|---|"]
    kinds = [_kind(rs) for rs in groups.values()]
    for v in PAPER_ORDER:
        if v in ref and v in kinds:
            m, sd, st = ref[v]
            lines.append(f"| {v} | {_fmt(m)} | {_fmt(sd)} | {_steps(st / 100 * PAPER.TABLE1_STEPS)} |")
    return lines


NO_ORDERING = "(no two groups of this grid stand along the paper's ordering)"


def _compare(xa: np.ndarray, xb: np.ndarray, up: str, down: str) -> Tuple[str, str]:
    """The table cells ``mean A | mean B | A − B | bootstrap CI | Welch t | p`` of two samples and
    the verdict: ``up`` / ``down`` when the difference is significant (p < 0.05) either way."""
    t, _df, p = S.welch(xa, xb)
    lo, hi = S.bootstrap_diff(xa, xb)
    d = xa.mean() - xb.mean()
    v = (up if d > 0 else down) if math.isfinite(p) and p < 0.05 else "not significant"
    return (f"{_fmt(xa.mean())} | {_fmt(xb.mean())} | {_fmt(d)} | [{_fmt(lo)}, {_fmt(hi)}] | "
            f"{_fmt(t, 2)} | {_fmt(p, 3)}"), v


def _ordering(groups, x_total: float) -> Tuple[List[str], List[str]]:
    """Pairwise tests along the paper's ordering; returns (table lines, verdict lines)."""
    by_kind: Dict[str, List[str]] = {k: [] for k in PAPER_ORDER}
    for label, rs in groups.items():
        by_kind.setdefault(_kind(rs), []).append(label)
    pairs = []
    for hi_k, lo_k in zip(PAPER_ORDER, PAPER_ORDER[1:]):
        for a in by_kind.get(hi_k, []):
            for b in by_kind.get(lo_k, []):
                pairs.append((a, b))
    for a in by_kind.get("tfms3", []):
        for b in by_kind.get("td3", []):
            pairs.append((a, b))
    if not pairs:
        return [NO_ORDERING], []
    lines = ["| claim | axis | mean A | mean B | A − B | 95% bootstrap CI | Welch t | p | verdict |",
             "|---|---|---|---|---|---|---|---|---|"]
    verdicts = []
    for a, b in pairs:
        ra, rb = _final_set(groups[a]), _final_set(groups[b])
        if len(ra) < 2 or len(rb) < 2:
            lines.append(f"| {a} ≥ {b} | | | | | | | | fewer than 2 finished seeds |")
            continue
        for axis, f in (("training steps", lambda r: r["eval"]["eval_mean"][-1]),
                        (f"total interactions = {_steps(x_total)}", lambda r: _final_at_total(r, x_total))):
            xa, xb = np.array([f(r) for r in ra]), np.array([f(r) for r in rb])
            cells, v = _compare(xa, xb, "holds (p < 0.05)", "**reversed** (p < 0.05)")
            lines.append(f"| {a} ≥ {b} | {axis} | {cells} | {v} |")
            verdicts.append(f"{a} ≥ {b} at equal {axis.split(' =')[0]}: {v}")
    return lines, verdicts


def _holdout_gains(r: Dict[str, Any]) -> List[float]:
    """One trial's held-out gains, theta* minus theta_base on fresh seeds, round by round."""
    return [rd["holdout_best"] - rd["holdout_base"] for rd in r["rounds"]
            if rd.get("holdout_best") is not None and rd.get("holdout_base") is not None]


def _seed_holdout_gain(r: Dict[str, Any]) -> float:
    """One trial's mean held-out gain over its rounds (nan without a held-out check)."""
    g = _holdout_gains(r)
    return float(np.mean(g)) if g else float("nan")


def _measured(ra, rb, f) -> Optional[Tuple[np.ndarray, np.ndarray]]:
    """``f`` of each trial of two sides, non-finite values (not measured) dropped; None when a
    side keeps fewer than 2, too few for a test."""
    xa, xb = np.array([f(r) for r in ra], float), np.array([f(r) for r in rb], float)
    xa, xb = xa[np.isfinite(xa)], xb[np.isfinite(xb)]
    return (xa, xb) if len(xa) >= 2 and len(xb) >= 2 else None


def _test_row(prefix: str, got, up: str, down: str, why: str) -> Tuple[str, Optional[str]]:
    """A table row of a two-sample test (``_compare``'s six cells and the verdict) after the
    ``prefix`` cells, with the verdict; without samples (``got`` None) the six cells empty and
    ``why``, with no verdict."""
    if got is None:
        return f"| {prefix} |" + " |" * 6 + f" {why} |", None
    cells, v = _compare(*got, up, down)
    return f"| {prefix} | {cells} | {v} |", v


def _holdout_ordering(groups) -> Tuple[List[str], List[str]]:
    """The paper's ordering on the honest per-round measure: each searching group's held-out
    gain (its seeds' means) against every group of a lower searching tier (tfms3 against
    oneshot and random, oneshot against random). The final returns mix the search's effect
    with everything TD3 does afterwards; this asks only whether the surrogate picks better
    steps than random search on the same budget. Returns (table lines, verdict lines)."""
    searching = [k for k in PAPER_ORDER if k != "td3"]
    by_kind: Dict[str, List[str]] = {k: [] for k in searching}
    for label, rs in groups.items():
        if _kind(rs) in by_kind:
            by_kind[_kind(rs)].append(label)
    pairs = [(a, b) for i, hi_k in enumerate(searching) for lo_k in searching[i + 1:]
             for a in by_kind[hi_k] for b in by_kind[lo_k]]
    if not pairs:
        return [], []
    lines = ["| claim | mean A | mean B | A − B | 95% bootstrap CI | Welch t | p | verdict |",
             "|---|---|---|---|---|---|---|---|"]
    verdicts = []
    for a, b in pairs:
        line, v = _test_row(f"{a} ≥ {b}", _measured(_final_set(groups[a]), _final_set(groups[b]), _seed_holdout_gain),
                            "holds (p < 0.05)", "**reversed** (p < 0.05)",
                            "fewer than 2 finished seeds with a held-out check")
        lines.append(line)
        if v:
            verdicts.append(f"{a} ≥ {b} on held-out gain per round: {v}")
    return lines, verdicts


def _override_pairs(groups) -> List[Tuple[str, str, str]]:
    """(group, its base group, override name) for every group of an override other than
    ``base`` whose base (the same env, variant and surrogate without the override) is in
    the grid."""
    pairs = []
    for label, rs in groups.items():
        ov = rs[0]["trial"].get("override", "base")
        suffix = f" / {ov}"
        if ov != "base" and label.endswith(suffix) and label[: -len(suffix)] in groups:
            pairs.append((label, label[: -len(suffix)], ov))
    return pairs


def _overrides(groups, x_total: float) -> Tuple[List[str], List[str]]:
    """Each override against its base on the finished seeds: final return at equal training
    steps and at equal total interactions, and the held-out gain (each seed's mean over its
    rounds); returns (table lines, verdict lines), both empty without overrides."""
    pairs = _override_pairs(groups)
    if not pairs:
        return [], []
    lines = ["| override | base | measure | override | base | difference | 95% bootstrap CI | Welch t | p | verdict |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    verdicts = []
    for a, b, ov in pairs:
        ra, rb = _final_set(groups[a]), _final_set(groups[b])
        if len(ra) < 2 or len(rb) < 2:
            lines.append(f"| {ov} | {b} | | | | | | | | fewer than 2 finished seeds |")
            continue
        for what, f in (("final return, equal training steps", lambda r: r["eval"]["eval_mean"][-1]),
                        (f"final return, equal total interactions = {_steps(x_total)}",
                         lambda r: _final_at_total(r, x_total)),
                        ("held-out gain per round", _seed_holdout_gain)):
            line, v = _test_row(f"{ov} | {b} | {what}", _measured(ra, rb, f), "higher (p < 0.05)",
                                "lower (p < 0.05)", "not measured in 2 seeds on both sides")
            lines.append(line)
            if v:
                verdicts.append(f"{a} against {b}, {what.split(' =')[0]}: {v}")
    return lines, verdicts


def _heatmap(env: str, groups, out: Path) -> Optional[str]:
    plt = _plt()
    cells = []
    for label, rs in groups.items():
        if _kind(rs) not in ("tfms3", "oneshot"):
            continue
        per_step: Dict[int, List[List[float]]] = {}
        for r in rs:
            for rd in r["rounds"]:
                dy = [it.get("delta_y") for it in rd.get("iterations", [])]
                if dy:
                    per_step.setdefault(int(rd["env_step"]), []).append([np.nan if v is None else v for v in dy])
        if per_step:
            cells.append((label, per_step))
    if not cells:
        return None
    fig, axes = plt.subplots(1, len(cells), figsize=(4.6 * len(cells), 5.2), squeeze=False)
    for ax, (label, per_step) in zip(axes[0], cells):
        steps = sorted(per_step)
        width = max(len(v) for lst in per_step.values() for v in lst)
        mat = np.full((len(steps), width + 2), np.nan)
        for i, s in enumerate(steps):
            rows = np.full((len(per_step[s]), width), np.nan)
            for j, v in enumerate(per_step[s]):
                rows[j, :len(v)] = v
            mat[i, :width] = np.nanmean(rows, 0)
            mat[i, width + 1] = np.nanmean(np.nanmax(rows, 1))  # the "best" strip
        # A few crashed candidates (Δy near -2000) would set a scale under which every other cell
        # and the "best" strip look alike; clip at the 95th percentile of |Δy| (extend="both").
        lim = float(np.nanpercentile(np.abs(mat), 95)) if np.isfinite(mat).any() else 1.0
        lim = lim if lim > 0 else 1.0
        im = ax.imshow(mat, aspect="auto", cmap="RdBu_r", vmin=-lim, vmax=lim, interpolation="nearest")
        ax.set_yticks(range(len(steps)))
        ax.set_yticklabels([_steps(s) for s in steps], fontsize=7)
        ax.set_xticks(list(range(width)) + [width + 1])
        ax.set_xticklabels([str(i + 1) for i in range(width)] + ["best"], fontsize=7)
        ax.set_xlabel("inner iteration")
        ax.set_ylabel("round (training step)")
        ax.set_title(f"{label}: Δy = y − y0 (mean over seeds)", fontsize=9)
        fig.colorbar(im, ax=ax, fraction=0.046, extend="both")
    fig.tight_layout()
    name = f"delta_y_{env.split('-')[0].lower()}.png"
    fig.savefig(out / name, dpi=110)
    plt.close(fig)
    return name


def _single_round(env: str, groups, out: Path) -> Optional[Tuple[str, str]]:
    plt = _plt()
    for label, rs in groups.items():
        if _kind(rs) != "tfms3":
            continue
        rs = sorted(rs, key=lambda r: r["trial"]["seed"])
        rounds = rs[0]["rounds"] if rs and rs[0]["rounds"] else []
        if not rounds:
            continue
        rd = rounds[len(rounds) // 2]
        act = [it["actual"] for it in rd["iterations"]]
        if not act:
            continue
        fig, ax = plt.subplots(figsize=(6.4, 4.2))
        k = np.arange(1, len(act) + 1)
        ax.plot(k, act, "r-o", ms=3, label="candidate return (guided iteration)")
        ax.axhline(rd["y0"], color="green", ls="--", label="best of the initial context (y0)")
        ax.axhline(rd["base_return"], color="blue", ls="--", label="policy before the round (z = 0)")
        ax.axhline(act[0], color="gold", ls="--", label="after the first guided iteration")
        if rd.get("holdout_base") is not None:
            ax.axhline(rd["holdout_base"], color="blue", ls=":", label="held-out: theta_base")
            ax.axhline(rd["holdout_best"], color="red", ls=":", label="held-out: theta*")
        ax.set_xlabel("inner iteration")
        ax.set_ylabel("episode return")
        ax.set_title(f"{env} {label}, seed {rs[0]['trial']['seed']}, round at {_steps(rd['env_step'])}", fontsize=9)
        ax.legend(fontsize=7)
        ax.grid(True, alpha=0.3)
        fig.tight_layout()
        name = f"single_round_{env.split('-')[0].lower()}.png"
        fig.savefig(out / name, dpi=110)
        plt.close(fig)
        return name, label
    return None


def _diag_rows(rs):
    """(seed, env_step, pred, true_single, true_mean or None) of every diagnostic."""
    out = []
    for r in rs:
        for rd in r["rounds"]:
            d = rd.get("diagnostic")
            if d and d.get("pred_mean"):
                out.append((r["trial"]["seed"], int(rd["env_step"]), np.array(d["pred_mean"], float),
                            np.array(d["true_single"], float),
                            np.array(d["true_mean"], float) if d.get("true_mean") else None))
    return out


def _single_vs_mean(rows):
    """(seed, env_step, Spearman, top-x%) of the round seed's single episode against the fresh-seed
    mean, per diagnostic that has both: how well a surrogate that predicted every single episode
    exactly would rank the pool by the fresh-seed mean. A surrogate can beat it only by pooling
    neighbouring candidates, which pays only where J is smooth in z at the round's radius."""
    return [(s, st, S.spearman(single, mean), _top1(single, mean))
            for (s, st, _p, single, mean) in rows if mean is not None]


def _screening(env: str, groups, out: Path) -> Tuple[Optional[str], List[str]]:
    plt = _plt()
    data = [(label, _diag_rows(rs)) for label, rs in groups.items() if _kind(rs) in ("tfms3", "oneshot")]
    data = [(l, d) for l, d in data if d]
    if not data:
        return None, []
    from matplotlib.ticker import FuncFormatter

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.4))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    table = ["| group | target | diagnostics | Spearman (mean ± 95% CI) | top 0-20% | top 20-40% | top 40-100% |",
             "|---|---|---|---|---|---|---|"]
    def add_row(label, target, vals):
        # vals: (seed, step, Spearman, top-x% of the pick) per diagnostic.
        m, h = S.mean_ci([v[2] for v in vals])
        top = np.array([v[3] for v in vals])
        bins = [np.mean(top < 20) * 100, np.mean((top >= 20) & (top < 40)) * 100, np.mean(top >= 40) * 100]
        table.append(f"| {label} | {target} | {len(vals)} | {_fmt(m, 3)} ± {_fmt(h, 3)} | "
                     f"{_fmt(bins[0])} | {_fmt(bins[1])} | {_fmt(bins[2])} |")

    def add_curve(vals, **style):
        # Mean ± sd over seeds per diagnosed step.
        steps = sorted({v[1] for v in vals})
        axes[0].errorbar(steps, [np.nanmean([v[2] for v in vals if v[1] == s]) for s in steps],
                         yerr=[np.nanstd([v[2] for v in vals if v[1] == s]) for s in steps], ms=3, capsize=2, **style)

    for gi, (label, rows) in enumerate(data):
        c = colors[gi % len(colors)]
        for target, idx in (("single episode, round seed", 3), ("mean of fresh seeds", 4)):
            vals = [(s, st, S.spearman(p, row[idx]), _top1(p, row[idx]))
                    for row in rows for (s, st, p) in [row[:3]] if row[idx] is not None]
            if not vals:
                continue
            add_row(label, target, vals)
            if idx == 3 or all(row[4] is not None for row in rows):
                add_curve(vals, color=c, ls="-" if idx == 3 else "--", marker="o",
                          label=f"{label} ({'single' if idx == 3 else 'mean'})")
        ceil = _single_vs_mean(rows)
        if ceil:
            # The landscape's own limit on a surrogate fed single episodes: how well the round
            # seed's episode ranks the pool by its fresh-seed mean, and where its argmax lands.
            add_row(label, "ceiling: single episode ranks the fresh-seed mean", ceil)
            add_curve(ceil, color=c, ls=":", marker="s", alpha=0.7, label=f"{label} (ceiling: single vs mean)")
    table.append("| random pick | | | 0 | 20.0 | 20.0 | 60.0 |")
    axes[0].axhline(0, color="gray", lw=0.8)
    axes[0].set_xlabel("training step")
    axes[0].xaxis.set_major_formatter(FuncFormatter(lambda v, _p: _steps(v)))
    axes[0].set_ylabel("Spearman(prediction, true return)")
    axes[0].set_title("Screening: rank agreement over training (mean ± sd over seeds)", fontsize=9)
    axes[0].legend(fontsize=7)
    axes[0].grid(True, alpha=0.3)
    # Scatter panels: the first group's earliest and latest diagnostic of its first seed.
    label, rows = data[0]
    seed0 = min(r[0] for r in rows)
    mine = sorted([r for r in rows if r[0] == seed0], key=lambda r: r[1])
    for ax, row in zip(axes[1:], (mine[0], mine[-1])):
        tgt = row[4] if row[4] is not None else row[3]
        ax.scatter(row[2], tgt, s=8, alpha=0.6)
        i = int(np.argmax(row[2]))
        ax.scatter([row[2][i]], [tgt[i]], s=60, marker="*", color="red", label="top-1 pick")
        ax.set_xlabel("predicted return")
        ax.set_ylabel("true return" + (" (mean of fresh seeds)" if row[4] is not None else " (round seed)"))
        ax.set_title(f"{label}, seed {seed0}, step {_steps(row[1])}: ρ = {S.spearman(row[2], tgt):.3f}", fontsize=9)
        ax.legend(fontsize=7)
        ax.grid(True, alpha=0.3)
    fig.tight_layout()
    name = f"spearman_{env.split('-')[0].lower()}.png"
    fig.savefig(out / name, dpi=110)
    plt.close(fig)
    return name, table


def _gains(env: str, groups, out: Path) -> Tuple[Optional[str], List[str]]:
    plt = _plt()
    table = ["| group | rounds | in-round gain y* − y(z=0) | held-out gain (mean ± 95% CI over seeds) | "
             "held-out > 0 | t-test of the seeds' mean held-out gain (p) |", "|---|---|---|---|---|---|"]
    pts = []
    for label, rs in groups.items():
        if _kind(rs) == "td3":
            continue
        inr, hold, per_seed = [], [], []
        for r in rs:
            inr += [rd["y_best"] - rd["base_return"] for rd in r["rounds"]
                    if rd.get("y_best") is not None and rd.get("base_return") is not None]
            mine = _holdout_gains(r)
            hold += mine
            if mine:
                per_seed.append(float(np.mean(mine)))
        if not inr:
            continue
        m_h, h_h = S.mean_ci(per_seed)
        _t, p = S.one_sample_t(per_seed)
        table.append(f"| {label} | {len(inr)} | {_fmt(np.mean(inr))} | {_fmt(m_h)} ± {_fmt(h_h)} | "
                     f"{_fmt(100 * np.mean(np.array(hold) > 0) if hold else float('nan'))}% | {_fmt(p, 3)} |")
        pts.append((label, np.mean(inr), m_h, h_h))
    if not pts:
        return None, []
    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    xs = np.arange(len(pts))
    ax.bar(xs - 0.2, [p[1] for p in pts], width=0.4, label="in-round gain (best of K+T, same seed)")
    ax.bar(xs + 0.2, [p[2] for p in pts], width=0.4, yerr=[p[3] for p in pts], capsize=3,
           label="held-out gain (theta* − theta_base, fresh seeds)")
    ax.axhline(0, color="gray", lw=0.8)
    ax.set_xticks(xs)
    ax.set_xticklabels([p[0] for p in pts], rotation=20, fontsize=8)
    ax.set_ylabel("return gain per round")
    ax.set_title(f"{env}: what a round finds vs what holds up", fontsize=10)
    ax.legend(fontsize=7)
    ax.grid(True, axis="y", alpha=0.3)
    fig.tight_layout()
    name = f"gains_{env.split('-')[0].lower()}.png"
    fig.savefig(out / name, dpi=110)
    plt.close(fig)
    return name, table


def _cost(groups) -> List[str]:
    lines = ["| group | wall, min (median; range over seeds) | training steps | search steps | held-out steps | "
             "diagnostic steps | rounds | surrogate s | rollout s |", "|---|---|---|---|---|---|---|---|---|"]
    for label, rs in groups.items():
        # Finished seeds only; a group with none yet shows its started trials, marked, and a
        # trial that has not started is left out (its zeros would pull the means down).
        use = _final_set(rs)
        if not use:
            use = [r for r in rs if r["progress"] or r["eval"] or r["rounds"]]
            label = f"{label} ({len(use)} running)" if use else f"{label} (not started)"
        walls, tr, se, ho, di, nr, su, ro = [], [], [], [], [], [], [], []
        for r in use:
            p = r["progress"]
            walls.append(p["wall_s"][-1] / 60 if p else float("nan"))
            e = r["eval"]
            tr.append(e["env_step"][-1] if e else float("nan"))
            last = r["rounds"][-1] if r["rounds"] else {}
            se.append(last.get("search_env_steps", 0))
            ho.append(last.get("holdout_env_steps", 0))
            di.append(last.get("diagnostic_env_steps", 0))
            nr.append(len(r["rounds"]))
            su.append(sum((rd.get("time_s") or {}).get("surrogate") or 0.0 for rd in r["rounds"]))
            ro.append(sum((rd.get("time_s") or {}).get("rollouts") or 0.0 for rd in r["rounds"]))
        def f(v, nd=0):
            a = np.asarray(v, float)
            return _fmt(float(np.mean(a[np.isfinite(a)])), nd) if np.isfinite(a).any() else "n/a"

        w = np.asarray(walls, float)
        w = w[np.isfinite(w)]
        # The median and the range: on a shared machine a trial that ran beside other work can
        # take 3x as long, and one such seed would move a mean a long way.
        wall = (f"{np.median(w):.1f} ({w.min():.1f}-{w.max():.1f})" if len(w) > 1
                else f"{w[0]:.1f}" if len(w) else "n/a")
        lines.append(f"| {label} | {wall} | {f(tr)} | {f(se)} | {f(ho)} | {f(di)} | {f(nr, 1)} | "
                     f"{f(su, 2)} | {f(ro, 1)} |")
    return lines


# Gymnasium v5's TimeLimit for all three tasks (envs/gym_env.c, max_episode_steps): an episode
# shorter than this ended because the task terminated it (the torso left its healthy z-range).
TIME_LIMIT = 1000
# The window in which "late" episodes are counted: the policy the grid ends with, not the early
# falls every learner goes through.
LATE_STEPS = 50_000


def _episodes(groups) -> List[str]:
    """Training episodes, search rollouts and held-out episodes: how many the task terminates and
    how long they run. Empty where no training episode terminates (HalfCheetah), so that grids
    on such a task keep their reports."""
    rows, any_fell = [], False
    for label, rs in groups.items():
        use = _final_set(rs) or [r for r in rs if r["progress"]]
        n_all = fell_all = n_late = fell_late = 0
        late_len: List[float] = []
        roll_steps = rolls = hold_steps = holds = 0
        for r in use:
            p = r["progress"]
            if p and "length" in p:
                step, length = p["env_step"], p["length"]
                # The last row may be the episode the budget cut short (its length says nothing
                # about falling): leave it out when it ends exactly on the budget.
                keep = ~((step >= r["trial"]["steps"]) & (length < TIME_LIMIT))
                step, length = step[keep], length[keep]
                fell = length < TIME_LIMIT
                late = step > (step.max() if len(step) else 0) - LATE_STEPS
                n_all += len(length)
                fell_all += int(fell.sum())
                n_late += int(late.sum())
                fell_late += int((fell & late).sum())
                late_len += list(length[late])
            for rd in r["rounds"]:
                roll_steps += rd.get("round_env_steps") or 0
                rolls += rd.get("rollouts") or 0
                h = rd.get("holdout_episodes") or 0
                if h and rd.get("round_holdout_env_steps"):
                    hold_steps += rd["round_holdout_env_steps"]
                    holds += 2 * h
        any_fell |= fell_all > 0
        if not use:
            continue
        pct = lambda a, b: f"{100 * a / b:.0f}%" if b else "n/a"  # noqa: E731
        per = lambda a, b: _fmt(a / b, 0) if b else "n/a"  # noqa: E731
        med = _fmt(float(np.median(late_len)), 0) if late_len else "n/a"
        rows.append(f"| {label} | {len(use)} | {n_all:,} | {pct(fell_all, n_all)} | {n_late:,} | "
                    f"{pct(fell_late, n_late)} | {med} | {per(roll_steps, rolls)} | {per(hold_steps, holds)} |")
    if not any_fell:
        return []
    return ["### Episodes and termination", "",
            "| group | seeds | training episodes | terminated | episodes in the last 50k steps | "
            "terminated | median length, last 50k | search rollout, mean steps | held-out episode, mean steps |",
            "|---|---|---|---|---|---|---|---|---|", *rows, "",
            f"Terminated: the episode ended before the TimeLimit ({TIME_LIMIT:,} steps) because the torso left "
            "its healthy z-range (Ant 0.2-1.0, Humanoid 1.0-2.0: the robot fell, or on Ant also bounced too high). A terminated episode forfeits the "
            "rest of its reward, so whether a candidate's one episode ends early can outweigh what the candidate "
            "is worth, which a task that never terminates (HalfCheetah) does not know; short rollouts also make "
            "a round cheaper in interactions. Search rollouts: the round's K + T "
            "candidates (steps / rollouts over all rounds); held-out episodes: theta_base and theta* on the fresh "
            "seeds. The episode the budget cut short is left out.", "", *_pool_episodes(groups)]


def _mean_ci_n(v: Sequence[float]) -> str:
    """'mean ± half-width (n)', or n/a for no values."""
    if not v:
        return "n/a"
    m, h = S.mean_ci(v)
    return f"{_fmt(m, 3)} ± {_fmt(h, 3)} ({len(v)})"


def _pool_episodes(groups) -> List[str]:
    """How termination shapes the pool diagnostic's single episodes (their `single_steps`, logged
    since the Humanoid grid): the share that fell, how much the length alone orders the returns,
    and the single-episode ceiling among the candidates whose episode ran to the TimeLimit (so
    that falling is out of it). Empty where no diagnostic logged its lengths."""
    rows = []
    for label, rs in groups.items():
        n_diag, n_ep, n_fell = 0, 0, 0
        rho_len, rho_full = [], []
        for r in rs:
            for rd in r["rounds"]:
                d = rd.get("diagnostic") or {}
                if not d.get("single_steps") or not d.get("true_single"):
                    continue
                steps, single = np.array(d["single_steps"], float), np.array(d["true_single"], float)
                n_diag += 1
                n_ep += len(steps)
                n_fell += int((steps < TIME_LIMIT).sum())
                if np.ptp(steps) > 0:
                    rho_len.append(S.spearman(steps, single))
                full = steps >= TIME_LIMIT
                if d.get("true_mean") and full.sum() >= 10:
                    rho_full.append(S.spearman(single[full], np.array(d["true_mean"], float)[full]))
        if not n_diag:
            continue
        rows.append(f"| {label} | {n_diag} | {n_ep:,} | {100 * n_fell / n_ep:.0f}% | {_mean_ci_n(rho_len)} | {_mean_ci_n(rho_full)} |")
    if not rows:
        return []
    return ["| group | diagnostics | pool episodes (round seed) | terminated | Spearman(length, return) | "
            "ceiling among those that ran to the limit |", "|---|---|---|---|---|---|", *rows, "",
            "Pool episodes: each diagnosed candidate's one episode on the round's seed (the screening "
            "table's single-episode target). Spearman(length, return): how much whether and when the episode "
            "ended orders the pool by itself (mean ± 95% CI over the diagnostics whose lengths differ, their "
            "number in brackets). The last column is the screening table's ceiling (single episode against "
            "the fresh-seed mean) over the candidates whose episode ran to the TimeLimit, in diagnostics with "
            "at least 10 of them: where it is well above the full pool's ceiling, falling is what hides the "
            "candidates' differences.", ""]


def _round_shape(variant: str, cfg: Dict[str, Any]) -> Optional[str]:
    """A round's rollouts as the variant spends them (src/search/search_round.rs): tfms3 K + T,
    oneshot K + T - 1 then 1, random K + T and no guided one. The config keys alone would read
    K = 16, T = 16 for the equal-budget oneshot, which runs 31 + 1."""
    k, t = cfg.get("context_size"), cfg.get("inner_iters")
    if k is None or t is None:
        return None
    ctx, guided = {"tfms3": (k, t), "oneshot": (max(k + t - 1, 1), 1 if k + t > 1 else 0),
                   "random": (k + t, 0)}.get(variant, (k, t))
    return f"{ctx} + {guided}"


#: (label in the report, resolved config key) of the search schedule.
SCHEDULE_KEYS = [("search_start", "search_start"), ("search_period", "search_period"),
                 ("rollouts per round", "_round_shape"), ("N =", "candidates"),
                 ("r =", "subspace_rank"), ("trust_radius", "trust_radius"),
                 ("sample_sigma", "sample_sigma"), ("episodes_per_candidate", "episodes_per_candidate"),
                 ("holdout_episodes", "holdout_episodes"), ("accept =", "accept"),
                 ("search_to_replay", "search_to_replay"), ("diag_every", "diag_every"),
                 ("diag_pool", "diag_pool"), ("diag_episodes", "diag_episodes")]


def _setup(trials, spec_text: Optional[str]) -> List[str]:
    t0 = trials[0]
    weights = sorted({json.dumps(t["config"].get("surrogate_weights")) for t in trials
                      if t["config"].get("surrogate_weights")})
    lines = [
        f"- trials: {len(trials)} ({sum(t['done'] for t in trials)} finished); envs "
        f"{', '.join(sorted({t['trial']['env'] for t in trials}))}; seeds "
        f"{', '.join(str(s) for s in sorted({t['trial']['seed'] for t in trials}))}",
        f"- budget: {t0['trial']['steps']:,} training steps, evaluation every {t0['trial']['eval_every']:,} steps "
        f"on {t0['trial']['eval_episodes']} episodes (deterministic policy, seeds seed+100...)",
    ]
    # The schedule from the resolved configs (a variant's defaults included, e.g. oneshot's
    # K + 1): a value every searching trial shares goes on the schedule line, one that differs
    # goes on each group's line. Screening keys are read off the screening variants only (the
    # random variant screens nothing). td3 trials carry no search keys.
    searching = [t for t in trials if t["trial"]["variant"] != "td3"]
    screening = [t for t in searching if t["trial"]["variant"] in ("tfms3", "oneshot")]

    def value(t, key):
        # As spec text (spec._text, the form the spec's own keys have): the resolved config of
        # a trial that has started; for one that has not (a partial grid), the keys its spec
        # sets, so that an override not yet run is not reported as sharing the base's value.
        cfg = t["config"].get("config")
        if cfg:
            v = _round_shape(t["trial"]["variant"], cfg) if key == "_round_shape" else cfg.get(key)
            return None if v is None else spec_text_value(key, v)
        return None if key == "_round_shape" else t["trial"]["sets"].get(key)

    def fmt(key, v):
        return f"{int(v):,}" if key in ("search_start", "search_period") and v.isdigit() else v

    per_group: Dict[str, List[str]] = {}
    shared = []
    no_diag = False
    for label, key in SCHEDULE_KEYS:
        if no_diag and key in ("diag_pool", "diag_episodes"):
            continue  # meaningless without a pool diagnostic
        src = screening if key.startswith("diag_") else searching
        vals = {}
        for t in src:
            v = value(t, key)
            if v is not None:
                vals.setdefault(t["trial"]["group"], fmt(key, v))
        if not vals:
            continue  # none of these trials has the key (an older build, or no searching trial)
        if len(set(vals.values())) == 1:
            v = next(iter(vals.values()))
            no_diag = no_diag or (key == "diag_every" and v == "0")
            shared.append("no pool diagnostic" if key == "diag_every" and v == "0" else f"{label} {v}")
        else:
            shared.append(f"{label} per group")
            for g, v in vals.items():
                per_group.setdefault(g, []).append((key, f"{label} {v}"))
    if shared:
        lines.append("- schedule: " + ", ".join(shared) + " (rollouts per round: initial context + guided)")
    groups = OrderedDict()
    for t in trials:
        groups.setdefault(t["trial"]["group"], t["trial"])
    common = None
    for g in groups.values():
        items = set(g["sets"].items())
        common = items if common is None else common & items
    lines.append("- groups (the config keys each sets beyond the keys every trial shares): " + "; ".join(
        f"**{name}**: variant {g['variant']}" + (f", surrogate {g['surrogate']}" if g["surrogate"] else "")
        + "".join(f", {k} = {v}" for k, v in sorted(set(g["sets"].items()) - (common or set())))
        + (f" ({', '.join(text for key, text in shown)})"
           if (shown := [kv for kv in per_group.get(name, []) if kv[0] not in g["sets"]]) else "")
        for name, g in groups.items()))
    for w in weights:
        lines.append(f"- surrogate weights: `{w}`")
    # Trials of one grid may run on several machines (a grid outlives a machine here), and the
    # kernels dispatch at run time, so the same seed on another CPU is another sample.
    cpus = Counter(t["status"].get("cpu", "not recorded") for t in trials if t["done"])
    if cpus:
        lines.append("- machines (finished trials per CPU): " + "; ".join(f"{c}: {n}" for c, n in sorted(cpus.items())))
    if t0["config"].get("mujoco_version"):
        lines.append(f"- host: tfms3-mujoco (C, MuJoCo {t0['config']['mujoco_version']}), tfms3 "
                     f"{t0['config'].get('tfms3_version')}")
    return lines


def _reference_section(groups, ref_all, ref_name: str, ref_missing: Optional[str]) -> Tuple[List[str], List[str], List[Dict[str, Any]]]:
    """The td3 reference's subsection (reference.py): returns (lines, verdicts, the reference
    trials that stand in for td3)."""
    md = [f"### Equal interactions beyond td3: the `{ref_name}` grid's td3", ""]
    if ref_missing:
        return md + [ref_missing, ""], [], []
    if not ref_all:
        return md + [f"(the `{ref_name}` grid has no finished td3 trial on this task yet)", ""], [], []
    id_lines, ok = REF.identity_lines(groups, ref_all, ref_name)
    md += [f"The `{ref_name}` grid runs td3 longer on the same seeds and configuration, so its trials are "
           "this grid's td3 continued, checked seed by seed:", "", *[f"- {l}" for l in id_lines], ""]
    lines, verdicts = REF.comparison(groups, ok, ref_name, _compare)
    if lines:
        md += ["Each searching group's return against the reference td3's at the same total interactions: "
               "the interactions all the group's finished seeds reached (the dash-dotted curve of the "
               "interactions panel is this reference):", "", *lines, "",
               "Welch's t-test (two-sided) on the seeds' returns interpolated at that point; percentile "
               "bootstrap CI of the difference. The reference's seeds are a subset of this grid's, so "
               "with few of them only a large difference can show.", ""]
    return md, verdicts, ok


def write_report(root: Path, out: Optional[Path] = None, title: Optional[str] = None,
                 td3_reference: Optional[Tuple[str, Optional[Path]]] = None) -> Path:
    """Write ``report.md`` and its PNGs into ``out`` (default: ``root``); returns report.md.
    ``td3_reference``: (grid name, folder of its trials, or None when it has none archived)."""
    root = Path(root)
    out = Path(out) if out else root
    out.mkdir(parents=True, exist_ok=True)
    trials = load_trials(root)
    if not trials:
        raise FileNotFoundError(f"{root}: no trial folders (trial.json) found")
    spec_p = root / "spec.toml"
    spec_text = spec_p.read_text() if spec_p.is_file() else None
    if spec_text is not None and out != root:
        (out / "spec.toml").write_text(spec_text)
    md = [f"# {title or root.name}: TFM-S3 experiment report", "",
          "Generated by `python -m tfms3.experiments report` from the trial folders; every number below "
          "is computed from the trials' own logs.", "", "## Setup", ""]
    md += _setup(trials, spec_text)
    ref_name, ref_trials, ref_missing = None, [], None
    if td3_reference is not None:
        ref_name, ref_root = td3_reference
        if ref_root is None:
            ref_missing = f"(the `{ref_name}` grid has no archived trial yet)"
        else:
            ref_trials = load_trials(ref_root)
    all_verdicts, override_verdicts, holdout_verdicts, has_ordering = [], [], [], False
    ranking_verdicts: List[str] = []
    for env in sorted({t["trial"]["env"] for t in trials}):
        groups = OrderedDict((lab, rs) for (e, lab), rs in _groups(trials).items() if e == env)
        md += ["", f"## {env}", "", "### Learning curves", ""]
        ref_all = REF.reference_trials(ref_trials, env)
        ref_md, ref_verdicts, ref_ok = (_reference_section(groups, ref_all, ref_name, ref_missing)
                                        if ref_name else ([], [], []))
        name, x_total = _curves(env, groups, out, ref_ok, f"td3 ({ref_name} grid)")
        md += [f"![learning curves]({name})", "",
               "Left: against training steps (the paper's axis). Right: against total environment "
               "interactions (training + the search rounds' rollouts; held-out checks with accept = best "
               "and pool diagnostics are measurements and are not counted). Bands: 95% t-interval of "
               f"the mean over seeds. The dotted line marks {_steps(x_total) if math.isfinite(x_total) else 'n/a'}, "
               "the interactions every finished trial reached. Dashed: a group with no finished seed yet "
               "(its running trials).", ""]
        md += _interactions_note(groups, x_total, ref_name)
        md += ref_md
        all_verdicts += [f"{env}: {v}" for v in ref_verdicts]
        md += ["### Table I", ""]
        md += _table1(groups)
        md += _paper_table1(env, groups)
        md += ["", "Final return = the last evaluation of each finished seed; std % = std / mean; steps to 90% = the first evaluation step at which the seeds' mean return reaches 90% of its final value.",
               "", "### The paper's ordering: TFM-S3 ≥ one-shot ≥ random ≥ TD3", ""]
        lines, verdicts = _ordering(groups, x_total)
        has_ordering |= lines != [NO_ORDERING]
        md += lines
        all_verdicts += [f"{env}: {v}" for v in verdicts]
        md += ["", "Welch's t-test on the finished seeds' final returns (two-sided); the CI is a percentile "
               "bootstrap of the difference (10,000 resamples, seed 0). The p-values are per comparison, "
               "not corrected for the table's many: one p just under 0.05 among them is weak evidence.", ""]
        lines, verdicts = _overrides(groups, x_total)
        if lines:
            md += ["### Overrides against their base", "", *lines, "",
                   "Each override's finished seeds against those of its base (the same variant and surrogate "
                   "without the override, the same seeds): the final return at equal training steps and at equal "
                   "total interactions (an override that rolls out more, such as 2 episodes per candidate or a "
                   "validated accept, reaches fewer training steps by then), and the held-out gain (theta* minus "
                   "theta_base on fresh seeds, each seed's mean over its rounds; with accept = validated it is "
                   "measured on the seeds that decide the round, so it is the candidate's gain, not the actor's). "
                   "Welch's t-test, two-sided; percentile bootstrap CI of the difference. The p-values are "
                   "uncorrected, one per row.", ""]
            override_verdicts += [f"{env}: {v}" for v in verdicts]
        md += ["### Search dynamics", ""]
        hm = _heatmap(env, groups, out)
        if hm:
            md += [f"![delta-y heatmap]({hm})", "",
                   "Δy = y − y0 per guided rollout (y0 = best return of the round's initial context, the same "
                   "reset seed for every candidate); the strip on the right is the round's best Δy; the colour scale is clipped at the 95th percentile of |Δy| so that a few crashed candidates do not wash out the rest. This is the "
                   "paper's in-round view: it measures on the round's own seed, so it is biased upwards by "
                   "selection (see the held-out gains below).", ""]
        sr = _single_round(env, groups, out)
        if sr:
            md += [f"![one round]({sr[0]})", ""]
        md += ["### Screening quality (pool diagnostic)", ""]
        sp, table = _screening(env, groups, out)
        if sp:
            md += [f"![Spearman]({sp})", "", *table, "",
                   "At every diagnostic round the first guided iteration's N screened candidates (the pool, "
                   "`diag_pool` of them) are all rolled out: on the round's seed and, with `diag_episodes`, "
                   "as a mean over fresh seeds. Spearman: prediction vs true return over the pool. Top-x%: "
                   "where the candidate the surrogate would pick (the argmax) ranks by its true return. Ceiling: "
                   "the round seed's single episode used as the prediction of the fresh-seed mean (dotted in "
                   "the figure). The surrogate's context holds such single episodes, so a ceiling near 0 says "
                   "one episode tells next to nothing about a candidate's mean at this radius; a surrogate can "
                   "beat it only by pooling neighbouring candidates. The few fresh seeds in the mean hold it "
                   "down too.", ""]
        else:
            md += ["(no pool diagnostics in these trials: set `diag_every`)", ""]
        # Grids with measurement-only data (probe rounds, the signal floor, round designs).
        rank_md, rank_verdicts = SIGNAL.ranking_section(env, groups, out)
        md += rank_md
        ranking_verdicts += rank_verdicts
        md += SIGNAL.signal_section(env, groups, out)
        md += SIGNAL.designs_section(env, groups)
        md += ["### In-round gain against held-out gain", ""]
        gn, table = _gains(env, groups, out)
        if gn:
            md += [f"![gains]({gn})", "", *table, "",
                   "In-round gain: best return found in the round minus the policy's return before it, both on "
                   "the round's seed (what the paper's heatmap shows; best-of-K+T, so positive even for pure "
                   "noise). Held-out gain: theta* minus theta_base on `holdout_episodes` fresh seeds (the "
                   "honest Δy). The test is across seeds (each seed's mean over its rounds).", ""]
        lines, verdicts = _holdout_ordering(groups)
        if lines:
            md += ["Held-out gain along the paper's ordering (does the surrogate pick better steps than "
                   "the tier below it, on the same rollout budget?):", "", *lines, "",
                   "Welch's t-test on the seeds' mean held-out gains (two-sided, per comparison, not "
                   "corrected for the table's many); percentile bootstrap CI of the difference.", ""]
            holdout_verdicts += [f"{env}: {v}" for v in verdicts]
        md += _episodes(groups)
        md += ["### Cost", ""]
        md += _cost(groups)
        md += ["", "Wall time is the host's, summed over resumes (it includes evaluation, held-out checks "
               "and diagnostics); it depends on what else the machine ran, so compare the rounds' own "
               "timers (surrogate / rollout seconds, means over seeds) across groups rather than wall times.", ""]
    summary = ["## Verdicts", "", "Along the paper's ordering (details per task below):", ""]
    summary += [f"- {v}" for v in all_verdicts] or [
        "- (no pair with two finished seeds on both sides yet)" if has_ordering else f"- {NO_ORDERING}"]
    if holdout_verdicts:
        summary += ["", "The same ordering on the held-out gain per round (searching variants only):", "",
                    *[f"- {v}" for v in holdout_verdicts]]
    if override_verdicts:
        summary += ["", "Overrides against their base:", "", *[f"- {v}" for v in override_verdicts]]
    if ranking_verdicts:
        summary += ["", "The paper's ranking claims (Spearman at its two panels against the mean of fresh seeds; "
                    "its top-1 table):", "", *[f"- {v}" for v in ranking_verdicts]]
    i = md.index("## Setup")
    md[i:i] = summary + [""]
    path = out / "report.md"
    path.write_text("\n".join(md) + "\n")
    return path
