"""Report sections for grids with measurement-only data (src/search/measure.rs): the paper's
ranking figure and top-1 table at the paper's steps, where the signal is (the landscape's
spread against the surrogate's ranking), and the round designs. Each section is empty for
trials that carry no such data, so older reports are unchanged.

Ground truths of a pool diagnostic (all N screened candidates rolled out):
* ``true_single``: one episode on the round's seed (what the round itself sees);
* ``true_mean``: the mean of E fresh seeds; ``true_fresh`` keeps each (n x E).
Two halves of the fresh seeds are two independent ground truths of the same pool: their rank
correlation (split-half) says how well *any* ranking could agree with a 2-seed truth, and the
Spearman-Brown step-up 2 rho / (1 + rho) estimates it for the E-seed mean. A surrogate far below
that ceiling is the surrogate's limit; a ceiling near 0 is the landscape's.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

from . import paper as P
from ._common import _fmt, _plt, _steps, _top1
from . import stats as S

__all__ = ["diagnostics", "ranking_section", "signal_section", "designs_section", "split_half"]


def _std(x: Sequence[float]) -> float:
    a = np.asarray(x, float)
    return float(a.std(ddof=1)) if a.size > 1 else float("nan")


def split_half(fresh: np.ndarray) -> Tuple[float, float]:
    """(rho of the first half of the fresh seeds' mean against the second half's, its
    Spearman-Brown step-up to the mean of all of them) for an n x E array (E >= 2)."""
    if fresh.ndim != 2 or fresh.shape[1] < 2:
        return float("nan"), float("nan")
    h = fresh.shape[1] // 2
    rho = S.spearman(fresh[:, :h].mean(1), fresh[:, h:2 * h].mean(1))
    return rho, (2 * rho / (1 + rho) if math.isfinite(rho) and rho > -1 else float("nan"))


def diagnostics(r: Dict[str, Any]) -> List[Dict[str, Any]]:
    """Every pool diagnostic of trial ``r`` (its rounds', and a td3 run's probe rounds'), as
    dicts: seed, step, pred, single, mean (or None), fresh (n x E or None), floor (or None)."""
    out = []
    for rd in list(r.get("rounds", [])) + list(r.get("probes", [])):
        d = rd.get("diagnostic")
        if not d or not d.get("pred_mean"):
            continue
        n, e = len(d["pred_mean"]), int(d.get("episodes") or 0)
        fresh = None
        if d.get("true_fresh") and e > 0 and len(d["true_fresh"]) == n * e:
            fresh = np.array(d["true_fresh"], float).reshape(n, e)
        out.append({"seed": r["trial"]["seed"], "step": int(rd["env_step"]), "pred": np.array(d["pred_mean"], float),
                    "single": np.array(d["true_single"], float),
                    "mean": np.array(d["true_mean"], float) if d.get("true_mean") else None,
                    "fresh": fresh, "floor": d.get("floor"), "probe": bool(rd.get("measure"))})
    return sorted(out, key=lambda x: (x["seed"], x["step"]))


def _group_diags(groups) -> List[Tuple[str, List[Dict[str, Any]]]]:
    data = []
    for label, rs in groups.items():
        rows = [d for r in rs for d in diagnostics(r)]
        if rows:
            name = f"{label} (probe rounds)" if all(d["probe"] for d in rows) else label
            data.append((name, rows))
    return data


def _has_floor(groups) -> bool:
    return any(d["floor"] for _, rows in _group_diags(groups) for d in rows)


def _nearest(rows: List[Dict[str, Any]], step: int) -> Optional[Dict[str, Any]]:
    if not rows:
        return None
    best = min(rows, key=lambda d: abs(d["step"] - step))
    return best if abs(best["step"] - step) <= 10_000 else None


def _p(p: float) -> str:
    """"p = 0.012", or "p < 1e-4" where two digits would print 0."""
    return "p = n/a" if not math.isfinite(p) else f"p = {p:.2g}" if p >= 1e-4 else "p < 1e-4"


def _spearman_verdict(vals: Sequence[float], want: float) -> Tuple[str, str]:
    """The seeds' Spearman at one of the paper's steps against the paper's value: the mean, its
    95% t-interval and a one-sample t-test where there are two seeds or more. Returns the
    section's sentence and the summary's short answer."""
    v = np.asarray(vals, float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return "Spearman undefined (a constant prediction or return).", "undefined"
    m, h = S.mean_ci(v)
    if v.size == 1:
        word = "at or above it" if m >= want else "below it"
        return (f"Spearman {_fmt(m, 3)} (1 seed: no interval, no test) against the paper's {want:.3f}: {word}.",
                f"{word} ({_fmt(m, 3)}, 1 seed, no test)")
    _, p = S.one_sample_t(v - want)
    # One triage for both texts, so that the sentence and the short answer cannot disagree.
    answer, word = (("no", "does not reach it") if m + h < want else ("yes", "reaches it") if m >= want
                    else ("not ruled out", "below it, but the seeds cannot rule it out (the interval holds it)"))
    return (f"Spearman {_fmt(m, 3)} ± {_fmt(h, 3)} (95% CI over {v.size} seeds) against the paper's {want:.3f}: "
            + word + f" (one-sample t-test against {want:.3f}, two-sided: {_p(p)}).",
            f"{answer} ({_fmt(m, 3)} over {v.size} seeds, {_p(p)})")


def ranking_section(env: str, groups, out: Path) -> Tuple[List[str], List[str]]:
    """The paper's ranking figure (Spearman over training, mean ± sd over seeds, the paper's
    two points drawn on it; scatter panels at 190k and 490k) and its top-1 table with the
    paper's column, and the short answers for the report's verdicts (does the Spearman reach
    the paper's values, does the top-1 table match). Only for grids whose diagnostics carry the
    signal floor (the paper-schedule grids)."""
    if not _has_floor(groups):
        return [], []
    plt = _plt()
    from matplotlib.ticker import FuncFormatter

    data = _group_diags(groups)
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.4))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    table = ["| group | ground truth | diagnostics | top 0-20% | top 20-40% | top 40-100% |", "|---|---|---|---|---|---|"]
    verdict: List[str] = []
    short: List[str] = []
    for gi, (label, rows) in enumerate(data):
        c = colors[gi % len(colors)]
        for target, key, ls in (("mean of fresh seeds", "mean", "-"), ("single episode, round seed", "single", ":")):
            use = [d for d in rows if d[key] is not None]
            if not use:
                continue
            steps = sorted({d["step"] for d in use})
            rho = {s: [S.spearman(d["pred"], d[key]) for d in use if d["step"] == s] for s in steps}
            ms = [float(np.nanmean(rho[s])) for s in steps]
            sd = [float(np.nanstd(rho[s])) for s in steps]
            axes[0].errorbar(steps, ms, yerr=sd, color=c, ls=ls, marker="o", ms=3, capsize=2,
                             label=f"{label} ({'mean of fresh' if key == 'mean' else 'single'})")
            top = np.array([_top1(d["pred"], d[key]) for d in use])
            bins = [np.mean(top < 20) * 100, np.mean((top >= 20) & (top < 40)) * 100, np.mean(top >= 40) * 100]
            table.append(f"| {label} | {target} | {len(use)} | {_fmt(bins[0])} | {_fmt(bins[1])} | {_fmt(bins[2])} |")
            if key == "mean":
                for s, want in P.SPEARMAN_PANELS.items():
                    near = [d for d in use if abs(d["step"] - s) <= 10_000]
                    vals = [S.spearman(d["pred"], d["mean"]) for d in near]
                    if vals:
                        long, answer = _spearman_verdict(vals, want)
                        verdict.append(f"- {label} at {_steps(s)}: " + long)
                        short.append(f"{env}, {label}: Spearman reaches the paper's {want:.3f} at {_steps(s)}: {answer}")
                n20 = int(np.sum(top < 20))
                k = top.size
                # Each diagnostic is one pick; the exact interval and tests hold at these small counts.
                lo, hi = S.clopper_pearson(n20, k)
                p_paper = S.binom_test(n20, k, P.TOP1[0] / 100)
                p_rand = S.binom_test(n20, k, P.TOP1_RANDOM[0] / 100)
                share = n20 / k
                short.append(f"{env}, {label}: the top-1 pick lands in the pool's top 20% as often as the paper's "
                             f"{P.TOP1[0]}%: " + ("no" if p_paper < 0.05 else "not ruled out")
                             + f" ({100 * share:.1f}% of {k}, {_p(p_paper)}); more often than a random pick's "
                             f"{P.TOP1_RANDOM[0]:.0f}%: "
                             + ("yes" if p_rand < 0.05 and share > P.TOP1_RANDOM[0] / 100 else
                                "no, less often" if p_rand < 0.05 else "not significant")
                             + f" ({_p(p_rand)})")
                verdict.append(f"- {label}: the pick lands in the pool's top 20% in {100 * n20 / k:.1f}% of {k} diagnostics "
                               f"(95% CI {100 * lo:.0f}-{100 * hi:.0f}%, exact); against the paper's {P.TOP1[0]}%: "
                               f"{_p(p_paper)}, against a random pick's "
                               f"{P.TOP1_RANDOM[0]:.0f}%: {_p(p_rand)} "
                               "(exact binomial tests, two-sided, each diagnostic one pick).")
    table.append(f"| paper: TFM-S3 | rollouts (3 seeds, all steps) | | {P.TOP1[0]} | {P.TOP1[1]} | {P.TOP1[2]} |")
    table.append(f"| random pick | | | {P.TOP1_RANDOM[0]} | {P.TOP1_RANDOM[1]} | {P.TOP1_RANDOM[2]} |")
    ps = sorted(P.SPEARMAN_PANELS)
    axes[0].plot(ps, [P.SPEARMAN_PANELS[s] for s in ps], "k*", ms=12, label="paper (190k, 490k)")
    axes[0].axhline(0, color="gray", lw=0.8)
    axes[0].set_xlabel("training step")
    axes[0].xaxis.set_major_formatter(FuncFormatter(lambda v, _p: _steps(v)))
    axes[0].set_ylabel("Spearman(prediction, true return)")
    axes[0].set_title("Ranking over training (mean ± sd over seeds)", fontsize=9)
    axes[0].legend(fontsize=7)
    axes[0].grid(True, alpha=0.3)
    # The paper's two panels: the searching group's first seed (else the first group's).
    label, rows = next(((lab, r) for lab, r in data if "probe" not in lab), data[0])
    seed0 = min(d["seed"] for d in rows)
    mine = [d for d in rows if d["seed"] == seed0]
    for ax, s in zip(axes[1:], ps):
        d = _nearest(mine, s)
        if d is None:
            ax.set_axis_off()
            ax.set_title(f"no diagnostic near {_steps(s)}", fontsize=9)
            continue
        tgt = d["mean"] if d["mean"] is not None else d["single"]
        ax.scatter(d["pred"], tgt, s=8, alpha=0.6)
        i = int(np.argmax(d["pred"]))
        ax.scatter([d["pred"][i]], [tgt[i]], s=60, marker="*", color="red", label="top-1 pick")
        ax.set_xlabel("predicted return")
        ax.set_ylabel("true return (mean of fresh seeds)" if d["mean"] is not None else "true return (round seed)")
        ax.set_title(f"{label}, seed {seed0}, step {_steps(d['step'])}: ρ = {S.spearman(d['pred'], tgt):.3f} "
                     f"(paper {P.SPEARMAN_PANELS[s]:.3f})", fontsize=9)
        ax.legend(fontsize=7)
        ax.grid(True, alpha=0.3)
    fig.tight_layout()
    name = f"ranking_{env.split('-')[0].lower()}.png"
    fig.savefig(out / name, dpi=110)
    plt.close(fig)
    return (["### The paper's ranking figure and top-1 table", "", f"![ranking]({name})", "", *table, "",
            "Left: Spearman between the surrogate's predictions and the true returns of the N screened candidates "
            "over training (solid: against the mean of the fresh seeds; dotted: against the single episode on the "
            "round's seed), mean ± sd over seeds, with the paper's two values (black stars). Middle and right: the "
            "paper's two panels, 190k and 490k. Table: where the surrogate's top-1 pick ranks in the pool by true "
            "return, over every diagnostic of every seed. A td3 run's rows come from its probe rounds (a tfms3 round "
            "on TD3's actor, never applied).", "", *verdict, ""], short)


def _floor_row(d: Dict[str, Any]) -> Dict[str, float]:
    f = d["floor"] or {}
    pert = f.get("perturbed") or []
    rho_sh, ceiling = split_half(d["fresh"]) if d["fresh"] is not None else (float("nan"), float("nan"))
    return {
        "base": _std(f.get("base_fresh") or []),
        "floor6": _std(pert[0]) if len(pert) > 0 else float("nan"),
        "floor4": _std(pert[1]) if len(pert) > 1 else float("nan"),
        "pool_single": _std(d["single"]),
        "pool_mean": _std(d["mean"]) if d["mean"] is not None else float("nan"),
        "split": rho_sh, "ceiling": ceiling,
        "single_vs_mean": S.spearman(d["single"], d["mean"]) if d["mean"] is not None else float("nan"),
        "surrogate": S.spearman(d["pred"], d["mean"] if d["mean"] is not None else d["single"]),
    }


SIGNAL_KEYS = ("base", "floor6", "floor4", "pool_single", "pool_mean", "split", "ceiling", "single_vs_mean", "surrogate")


def signal_section(env: str, groups, out: Path) -> List[str]:
    """Where the signal is, at every diagnostic: (a) theta_base's spread over fresh seeds, (b) the
    chaotic floor (spread of 1e-6 / 1e-4 perturbations on the round's seed), (c) the pool's spread,
    (d) the ranking's ceiling (split-half), against the surrogate's Spearman."""
    if not _has_floor(groups):
        return []
    plt = _plt()
    from matplotlib.ticker import FuncFormatter

    data = _group_diags(groups)
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.4))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    table = ["| group | step | seeds | (a) base spread | (b) floor 1e-6 | (b) floor 1e-4 | (c) pool spread, single | "
             "(c) pool spread, mean of fresh | (d) split-half ρ | ceiling (E seeds) | single vs mean ρ | surrogate ρ |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    summary = []
    for gi, (label, rows) in enumerate(data):
        use = [d for d in rows if d["floor"]]
        if not use:
            continue
        c = colors[gi % len(colors)]
        steps = sorted({d["step"] for d in use})
        per = {s: [_floor_row(d) for d in use if d["step"] == s] for s in steps}
        mean = {k: [float(np.nanmean([row[k] for row in per[s]])) for s in steps] for k in SIGNAL_KEYS}
        for k, ls, name in (("base", "-", "(a) base over fresh seeds"), ("floor6", ":", "(b) floor 1e-6"),
                            ("floor4", "-.", "(b) floor 1e-4"), ("pool_mean", "--", "(c) pool, mean of fresh")):
            axes[0].plot(steps, mean[k], color=c, ls=ls, marker="o", ms=3, label=f"{label}: {name}")
        for k, ls, name in (("ceiling", "--", "(d) ceiling"), ("surrogate", "-", "surrogate"),
                            ("single_vs_mean", ":", "single vs mean")):
            axes[1].plot(steps, mean[k], color=c, ls=ls, marker="o", ms=3, label=f"{label}: {name}")
        for i, s in enumerate(steps):
            table.append(f"| {label} | {_steps(s)} | {len(per[s])} | " + " | ".join(
                _fmt(mean[k][i], 3 if k in ("split", "ceiling", "single_vs_mean", "surrogate") else 0) for k in SIGNAL_KEYS) + " |")
        allrows = [row for s in steps for row in per[s]]
        ratio = float(np.nanmedian([row["pool_single"] / row["floor6"] for row in allrows if row["floor6"] > 0] or [np.nan]))
        ceil = float(np.nanmean([row["ceiling"] for row in allrows]))
        sur = float(np.nanmean([row["surrogate"] for row in allrows]))
        where = ("the landscape: even two independent ground truths of the same pool barely agree"
                 if ceil < 0.3 else
                 "the surrogate: the pool can be ranked (the ceiling is high) and it ranks far below that"
                 if sur < 0.5 * ceil else "neither alone: the surrogate reaches a fair share of the ceiling")
        # Each diagnostic is one pool (its own step and seed): paired over them, the gap to the
        # ceiling and the surrogate's ranking against none at all.
        gap = [row["ceiling"] - row["surrogate"] for row in allrows]
        _, p_gap = S.one_sample_t(gap)
        _, p_sur = S.one_sample_t([row["surrogate"] for row in allrows])
        summary.append(f"- {label}: over {len(allrows)} diagnostics the pool's spread on the round's seed is "
                       f"{_fmt(ratio, 2)}x the chaotic floor at 1e-6 (median); the ranking's ceiling averages "
                       f"{_fmt(ceil, 3)} and the surrogate's Spearman {_fmt(sur, 3)} (the gap, paired over the "
                       f"diagnostics: {_p(p_gap)}; the surrogate against no ranking, ρ = 0: {_p(p_sur)}; "
                       f"t-tests, two-sided). What limits the ranking: {where}.")
    for ax in axes:
        ax.set_xlabel("training step")
        ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _p: _steps(v)))
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=6)
    axes[0].set_yscale("log")  # the floor and the pool's spread can differ by orders of magnitude
    axes[0].set_ylabel("std of the return (log scale)")
    axes[0].set_title("(a)-(c): spreads (mean over seeds)", fontsize=9)
    axes[1].axhline(0, color="gray", lw=0.8)
    axes[1].set_ylabel("Spearman")
    axes[1].set_title("(d): the ranking's ceiling against the surrogate", fontsize=9)
    fig.tight_layout()
    name = f"signal_{env.split('-')[0].lower()}.png"
    fig.savefig(out / name, dpi=110)
    plt.close(fig)
    return ["### Where the signal is", "", f"![signal]({name})", "", *table, "",
            "(a) std of theta_base's return over the floor's fresh seeds; (b) std over the perturbations of norm 1e-6 "
            "and 1e-4 in the round's subspace, all on the round's seed (common random numbers: nothing to rank, only "
            "the closed loop's chaos); (c) std of the pool's true returns at the round's radius; (d) Spearman between "
            "two halves of the fresh seeds (the same pool, independent episodes) and its Spearman-Brown step-up to "
            "all E seeds: the best any surrogate can agree with the E-seed mean. Surrogate ρ: against the E-seed mean. "
            "A pool spread near the floor means the radius moves the return no more than a 1e-6 nudge does.", "",
            *summary, ""]


def designs_section(env: str, groups) -> List[str]:
    """The round designs (``design_steps``): per trust-radius scale x episodes per candidate x
    picker, the held-out gain of theta* over theta_base and the gain per 1,000 rollout steps,
    over every seed and design step; each picker against random at the same radius and episodes
    (paired on seed and step)."""
    recs = []
    for label, rs in groups.items():
        for r in rs:
            for rd in r.get("designs", []):
                m = rd["measure"]
                recs.append({"group": label, "seed": r["trial"]["seed"], "step": int(m["step"]),
                             "scale": float(m["radius_scale"]), "eps": int(m["episodes_per_candidate"]),
                             "picker": m["picker"], "gain": float(m["holdout_gain"]) if m.get("holdout_gain") is not None else float("nan"),
                             "steps": float(m["rollout_steps"]),
                             # theta* = theta_base: no evaluated candidate beat z = 0 on the round's seed
                             "kept": rd.get("z_best_norm") is not None and float(rd["z_best_norm"]) == 0.0})
    if not recs:
        return []
    table = ["| radius x | episodes | picker | rounds | kept theta_base | rollout steps per round | held-out gain (mean ± 95% CI) | "
             "gain per 1k rollout steps | against random, same cost (paired diff, p) |", "|---|---|---|---|---|---|---|---|---|"]
    cells = sorted({(d["scale"], d["eps"], d["picker"]) for d in recs}, key=lambda c: (c[0], c[1], ["pfn", "gp", "random"].index(c[2]) if c[2] in ("pfn", "gp", "random") else 9))
    best = None
    beats = []
    kept_by_scale: Dict[float, List[int]] = {}
    for scale, eps, picker in cells:
        xs = [d for d in recs if (d["scale"], d["eps"], d["picker"]) == (scale, eps, picker)]
        kept = sum(d["kept"] for d in xs)
        kb = kept_by_scale.setdefault(scale, [0, 0])
        kb[0], kb[1] = kb[0] + kept, kb[1] + len(xs)
        g = np.array([d["gain"] for d in xs])
        m, h = S.mean_ci(g)
        st = float(np.mean([d["steps"] for d in xs]))
        per_k = 1000.0 * m / st if st > 0 else float("nan")
        cmp = ""
        if picker != "random":
            rnd = {(d["group"], d["seed"], d["step"]): d["gain"] for d in recs
                   if (d["scale"], d["eps"], d["picker"]) == (scale, eps, "random")}
            diffs = [d["gain"] - rnd[k] for d in xs if (k := (d["group"], d["seed"], d["step"])) in rnd]
            if diffs:
                _t, p = S.one_sample_t(diffs)
                cmp = f"{_fmt(float(np.mean(diffs)))} (p = {_fmt(p, 2)}, n = {len(diffs)})"
                beats.append((scale, eps, picker, float(np.mean(diffs)), p))
        if best is None or (math.isfinite(per_k) and per_k > best[3]):
            best = (scale, eps, picker, per_k, m, h)
        table.append(f"| {scale:g} | {eps} | {picker} | {len(xs)} | {kept} | {_fmt(st, 0)} | {_fmt(m)} ± {_fmt(h)} | {_fmt(per_k, 2)} | {cmp} |")
    lines = ["### Round designs at fixed checkpoints", "", *table, "",
             "Every design ran once per seed after each of the design steps "
             f"({', '.join(_steps(s) for s in sorted({d['step'] for d in recs}))}), from the same theta_base, basis and "
             "common reset seed; theta* and theta_base met the same fresh seeds (`holdout_episodes`). Radius x scales "
             "trust_radius and sample_sigma alike; random is K + T random subspace points, best kept, at the same "
             "budget. Gain per 1k rollout steps: the mean held-out gain over the rollout steps the round spent (held-out "
             "check not counted). Kept theta_base: rounds where no evaluated candidate beat z = 0 on the round's seed, "
             "so theta* = theta_base and the held-out gain is 0. Paired differences: the same seed and step, t-test of "
             "the differences (two-sided, uncorrected).", ""]
    if any(k for k, _n in kept_by_scale.values()):
        lines.append("- Rounds that kept theta_base (no candidate beat it on the round's seed), by radius: "
                     + ", ".join(f"x{sc:g} {k} of {n}" for sc, (k, n) in sorted(kept_by_scale.items()))
                     + ". Where nearly every round keeps it, every step of that size lowers the return: the radius is "
                     "too large to gain anything.")
    if best:
        lines.append(f"- Most honest gain per interaction: radius x{best[0]:g}, {best[1]} episode(s) per candidate, "
                     f"{best[2]} picker: {_fmt(best[3], 2)} per 1k rollout steps (held-out gain {_fmt(best[4])} ± {_fmt(best[5])}).")
    sig = [b for b in beats if math.isfinite(b[4]) and b[4] < 0.05]
    if beats:
        pos = [b for b in sig if b[3] > 0]
        neg = [b for b in sig if b[3] <= 0]
        cite = lambda bs: "; ".join(f"x{b[0]:g}/{b[1]} ep/{b[2]}: {_fmt(b[3])}, p = {_fmt(b[4], 3)}" for b in bs)  # noqa: E731
        lines.append(f"- A surrogate's pick against a random pick at equal cost: {sum(1 for b in beats if b[3] > 0)} of "
                     f"{len(beats)} cells favour the surrogate; {len(pos)} do so with p < 0.05"
                     + (f" ({cite(pos)})" if pos else "") + f", {len(neg)} favour random with p < 0.05"
                     + (f" ({cite(neg)})" if neg else "") + ".")
    return lines + [""]
