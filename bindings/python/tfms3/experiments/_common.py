"""Formatting and plotting helpers shared by the report's modules (report, signal, table1)."""

from __future__ import annotations

import math

import numpy as np


def _fmt(x: float, nd: int = 1) -> str:
    return "n/a" if x is None or not math.isfinite(x) else f"{x:,.{nd}f}"


def _steps(x: float) -> str:
    # Four significant digits: episodes that end early (Ant, Humanoid) leave odd interaction
    # counts, and 802.289k claims a precision nobody reads.
    return f"{x / 1e6:.4g}M" if abs(x) >= 1e6 else (f"{x / 1e3:.4g}k" if abs(x) >= 1e3 else f"{x:.4g}")


def _plt():
    try:
        import matplotlib
    except ImportError as e:
        raise ImportError("the experiment report draws with matplotlib: pip install 'tfms3[experiments]'") from e

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _top1(pred: np.ndarray, true: np.ndarray) -> float:
    """Top-x% position of the argmax-predicted candidate's true return (0 = the best)."""
    i = int(np.argmax(pred))
    return 100.0 * float(np.sum(true > true[i])) / true.size
