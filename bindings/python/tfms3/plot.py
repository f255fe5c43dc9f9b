"""Learning curves from run folders.

    python -m tfms3.plot RUN_DIR [RUN_DIR ...] --out curves.png [--label NAME ...] [--x train|total]

Each run folder holds ``eval.csv`` (and ``progress.csv``, ``config.json``) as written by
:func:`tfms3.gym.train`, the C host or the experiments driver. Runs are grouped by label:
``--label`` (one for all folders, or one per folder), or else by everything that differs
between the runs' configurations except the seed (variant, surrogate, any key set
differently: e.g. "tfms3 surrogate=gp"), so runs that differ in more than the variant are
not mixed. The surrogate is ignored for td3 and random, which use none. Per group, the
evaluation return is interpolated onto a common step grid and drawn as the mean over seeds
with a +-1 std band. The x axis is training steps (the paper's axis) unless ``--x total``:
total environment interactions (training plus search rollouts). A second panel shows the
training episode returns (moving average over 10 episodes), when progress.csv exists.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from collections import OrderedDict
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

__all__ = ["read_run", "group_runs", "plot_runs", "main"]


def _read_csv(path: Path) -> Dict[str, np.ndarray]:
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return {}
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0].keys()}


def read_run(run_dir: Path) -> Dict[str, object]:
    """``{"dir", "config", "eval", "progress"}`` of one run folder (``eval`` and
    ``progress`` are column dicts; ``progress`` may be empty)."""
    run_dir = Path(run_dir)
    ev = run_dir / "eval.csv"
    if not ev.is_file():
        raise FileNotFoundError(f"{run_dir}: no eval.csv")
    cfg_path = run_dir / "config.json"
    cfg = json.loads(cfg_path.read_text()) if cfg_path.is_file() else {}
    pr = run_dir / "progress.csv"
    return {
        "dir": run_dir,
        "config": cfg,
        "eval": _read_csv(ev),
        "progress": _read_csv(pr) if pr.is_file() else {},
    }


def _flat_config(run: Dict[str, object]) -> Dict[str, str]:
    """The run's configuration as text, the agent's keys and the run arguments (env, steps)."""
    cfg = dict(run["config"])  # type: ignore[arg-type]
    inner = cfg.pop("config", {}) or {}
    out = {k: json.dumps(v, sort_keys=True) if not isinstance(v, str) else v for k, v in inner.items()}
    for k in ("env", "variant"):
        if k in cfg:
            out[k] = str(cfg[k])
    return out


# Keys that never split groups: the seed, and what only describes where a run wrote.
_IGNORED = {"seed", "tabpfn_model", "tabpfn_threads"}
_NO_SURROGATE = {"td3", "random"}


def group_label(run: Dict[str, object], differing: Sequence[str]) -> str:
    """``variant`` then ``key=value`` for every other key in ``differing``."""
    c = _flat_config(run)
    variant = c.get("variant", "run")
    parts = [variant]
    for k in differing:
        if k in ("variant",) or k not in c:
            continue
        if variant in _NO_SURROGATE and k.startswith(("surrogate", "pfn_", "tabpfn_", "diag_")):
            continue
        parts.append(f"{k}={c[k]}")
    return " ".join(parts)


def group_runs(runs: Sequence[Dict[str, object]], labels: Optional[Sequence[str]] = None) -> "OrderedDict[str, list]":
    """Runs by label (``labels``: one for all, one per run, or ``None`` = by every config
    key that differs between the runs, the seed excepted)."""
    if labels and len(labels) not in (1, len(runs)):
        raise ValueError(f"give one --label, or one per run folder ({len(runs)}), not {len(labels)}")
    flat = [_flat_config(r) for r in runs]
    keys = sorted({k for f in flat for k in f} - _IGNORED)
    differing = [k for k in keys if len({f.get(k) for f in flat}) > 1]
    groups: "OrderedDict[str, list]" = OrderedDict()
    for i, r in enumerate(runs):
        if labels:
            lab = labels[0] if len(labels) == 1 else labels[i]
        else:
            lab = group_label(r, differing)
        groups.setdefault(lab, []).append(r)
    return groups


def _band(xs: List[np.ndarray], ys: List[np.ndarray], n: int = 200) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean and std over runs on a common grid up to the shortest run's last x."""
    hi = min(x[-1] for x in xs)
    lo = max(x[0] for x in xs)
    if len(xs) == 1:
        return xs[0], ys[0], np.zeros_like(ys[0])
    grid = np.linspace(lo, hi, n)
    stack = np.stack([np.interp(grid, x, y) for x, y in zip(xs, ys)])
    return grid, stack.mean(0), stack.std(0)


def _moving_average(y: np.ndarray, k: int) -> np.ndarray:
    if y.size < k:
        return y
    c = np.cumsum(np.insert(y, 0, 0.0))
    head = c[1:k] / np.arange(1, k)
    return np.concatenate([head, (c[k:] - c[:-k]) / k])


def _steps_label(x: float, _pos: int = 0) -> str:
    """Tick label for a step count: 0, 500, 5k, 1.5M."""
    if abs(x) >= 1e6:
        return f"{x / 1e6:g}M"
    if abs(x) >= 1e3:
        return f"{x / 1e3:g}k"
    return f"{x:g}"


def plot_runs(run_dirs: Sequence[Path], out: Path, labels: Optional[Sequence[str]] = None,
              x: str = "train", title: Optional[str] = None) -> Path:
    """Draw the learning curves of ``run_dirs`` into ``out`` (PNG, PDF, SVG: by suffix)."""
    try:
        import matplotlib
    except ImportError as e:
        raise ImportError("tfms3.plot needs matplotlib: pip install 'tfms3[plot]'") from e

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = [read_run(Path(d)) for d in run_dirs]
    groups = group_runs(runs, labels)
    xcol = "total_env_steps" if x == "total" else "env_step"
    has_progress = any(r["progress"] for r in runs)
    ncols = 2 if has_progress else 1
    fig, axes = plt.subplots(1, ncols, figsize=(6.4 * ncols, 4.6), squeeze=False)
    ax_eval = axes[0][0]
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    envs = sorted({str(r["config"].get("env", "")) for r in runs} - {""})  # type: ignore[union-attr]

    for gi, (lab, rs) in enumerate(groups.items()):
        color = colors[gi % len(colors)]
        xs = [r["eval"][xcol] for r in rs if r["eval"]]  # type: ignore[index]
        ys = [r["eval"]["eval_mean"] for r in rs if r["eval"]]  # type: ignore[index]
        if not xs:
            continue
        gx, gm, gs = _band(xs, ys)
        ax_eval.plot(gx, gm, color=color, lw=2, marker="o" if len(xs) == 1 else None, ms=3.5, label=f"{lab} ({len(xs)} seed{'s' if len(xs) > 1 else ''})")
        if len(xs) > 1:
            ax_eval.fill_between(gx, gm - gs, gm + gs, color=color, alpha=0.2, lw=0)
        if has_progress:
            ax_tr = axes[0][1]
            pxs = [r["progress"]["env_step"] for r in rs if r["progress"]]  # type: ignore[index]
            pys = [_moving_average(r["progress"]["return"], 10) for r in rs if r["progress"]]  # type: ignore[index]
            if pxs:
                tx, tm, ts = _band(pxs, pys)
                ax_tr.plot(tx, tm, color=color, lw=1.5, label=lab)
                if len(pxs) > 1:
                    ax_tr.fill_between(tx, tm - ts, tm + ts, color=color, alpha=0.2, lw=0)

    env_txt = ", ".join(envs) if envs else "tfms3"
    ax_eval.set_title("Evaluation return (deterministic policy)")
    ax_eval.set_xlabel("environment steps (training + search)" if x == "total" else "training environment steps")
    ax_eval.set_ylabel("mean episode return")
    ax_eval.grid(True, alpha=0.3)
    ax_eval.legend(loc="best", fontsize=9)
    if has_progress:
        ax_tr = axes[0][1]
        ax_tr.set_title("Training episodes (moving average of 10)")
        ax_tr.set_xlabel("training environment steps")
        ax_tr.set_ylabel("episode return")
        ax_tr.grid(True, alpha=0.3)
        ax_tr.legend(loc="best", fontsize=9)
    from matplotlib.ticker import FuncFormatter

    for ax in axes[0]:
        ax.xaxis.set_major_formatter(FuncFormatter(_steps_label))
    multi = any(len(rs) > 1 for rs in groups.values())
    fig.suptitle(title or (f"{env_txt}: mean ± std over seeds" if multi else env_txt), fontsize=12)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Command-line entry point."""
    p = argparse.ArgumentParser(prog="python -m tfms3.plot", description=__doc__.split("\n\n")[0])
    p.add_argument("runs", nargs="+", type=Path, help="run folders (each with eval.csv)")
    p.add_argument("--out", type=Path, default=Path("curves.png"), help="output image (default curves.png)")
    p.add_argument("--label", action="append", default=None,
                   help="group label: once for all runs, or once per run folder "
                        "(default: variant + every config key that differs between the runs)")
    p.add_argument("--x", choices=["train", "total"], default="train",
                   help="x axis: training steps (default, the paper's axis) or total env interactions "
                        "(training + search rollouts)")
    p.add_argument("--title", default=None)
    a = p.parse_args(argv)
    try:
        out = plot_runs(a.runs, a.out, a.label, a.x, a.title)
    except (FileNotFoundError, ValueError) as e:
        print(f"tfms3.plot: {e}", file=sys.stderr)
        return 2
    print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
