"""Small statistics for the report, on numpy alone (no scipy in the project's venv).

* ``t_ppf`` / ``t_sf``: Student-t quantile and tail, through the regularized incomplete beta
  function (continued fraction, Lentz's method) and bisection.
* ``welch``: Welch's unequal-variance t-test, two-sided.
* ``binom_test`` / ``clopper_pearson``: exact binomial test (two-sided) and exact interval of a
  proportion, through the same incomplete beta.
* ``bootstrap_diff``: percentile bootstrap CI of a difference of means, own RNG (seeded).
* ``spearman``: rank correlation with average ranks for ties.
"""

from __future__ import annotations

import math
from typing import Sequence, Tuple

import numpy as np

__all__ = ["t_sf", "t_ppf", "mean_ci", "welch", "one_sample_t", "binom_test", "clopper_pearson",
           "bootstrap_diff", "spearman", "ranks"]


def _betacf(a: float, b: float, x: float) -> float:
    tiny = 1e-300
    qab, qap, qam = a + b, a + 1.0, a - 1.0
    c, d = 1.0, 1.0 - qab * x / qap
    d = 1.0 / (d if abs(d) > tiny else tiny)
    h = d
    for m in range(1, 400):
        m2 = 2 * m
        aa = m * (b - m) * x / ((qam + m2) * (a + m2))
        d = 1.0 + aa * d
        d = 1.0 / (d if abs(d) > tiny else tiny)
        c = 1.0 + aa / c
        c = c if abs(c) > tiny else tiny
        h *= d * c
        aa = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2))
        d = 1.0 + aa * d
        d = 1.0 / (d if abs(d) > tiny else tiny)
        c = 1.0 + aa / c
        c = c if abs(c) > tiny else tiny
        de = d * c
        h *= de
        if abs(de - 1.0) < 1e-14:
            break
    return h


def betainc(a: float, b: float, x: float) -> float:
    """Regularized incomplete beta I_x(a, b)."""
    if x <= 0.0:
        return 0.0
    if x >= 1.0:
        return 1.0
    lbeta = math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b)
    front = math.exp(lbeta + a * math.log(x) + b * math.log1p(-x))
    if x < (a + 1.0) / (a + b + 2.0):
        return front * _betacf(a, b, x) / a
    return 1.0 - front * _betacf(b, a, 1.0 - x) / b


def t_sf(t: float, df: float) -> float:
    """P(T > t) for Student's t with ``df`` degrees of freedom."""
    if not math.isfinite(t):
        return 0.0 if t > 0 else 1.0
    tail = 0.5 * betainc(df / 2.0, 0.5, df / (df + t * t))
    return tail if t > 0 else 1.0 - tail


def _quantile(cdf, q: float, lo: float, hi: float) -> float:
    """The q-quantile of a continuous distribution given its CDF, by bisection on [lo, hi]."""
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if cdf(mid) < q:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def t_ppf(q: float, df: float) -> float:
    """The q-quantile of Student's t (bisection on ``t_sf``)."""
    return _quantile(lambda t: 1.0 - t_sf(t, df), q, -1e3, 1e3)


def binom_pmf(k: int, n: int, p: float) -> float:
    if k < 0 or k > n:
        return 0.0
    if p <= 0.0 or p >= 1.0:
        return float(k == (0 if p <= 0.0 else n))
    return math.exp(math.lgamma(n + 1) - math.lgamma(k + 1) - math.lgamma(n - k + 1)
                    + k * math.log(p) + (n - k) * math.log1p(-p))


def binom_test(k: int, n: int, p: float) -> float:
    """Two-sided exact binomial test of k successes in n at rate p: the probability of every
    outcome no more likely than k (the usual definition, as R's binom.test)."""
    if n <= 0:
        return float("nan")
    pk = binom_pmf(k, n, p)
    tot = sum(q for q in (binom_pmf(i, n, p) for i in range(n + 1)) if q <= pk * (1 + 1e-7))
    return float(min(1.0, tot))


def clopper_pearson(k: int, n: int, level: float = 0.95) -> Tuple[float, float]:
    """Exact (Clopper-Pearson) confidence interval of a binomial proportion k / n: it holds its
    level at small n and near 0 or 1, where the normal approximation does not."""
    if n <= 0:
        return float("nan"), float("nan")
    a = (1 - level) / 2
    lo = 0.0 if k == 0 else _quantile(lambda x: betainc(k, n - k + 1, x), a, 0.0, 1.0)
    hi = 1.0 if k == n else _quantile(lambda x: betainc(k + 1, n - k, x), 1 - a, 0.0, 1.0)
    return lo, hi


def mean_ci(x: Sequence[float], level: float = 0.95) -> Tuple[float, float]:
    """Mean and the half-width of its t confidence interval (0 for one value)."""
    a = np.asarray(x, dtype=float)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return float("nan"), float("nan")
    if a.size == 1:
        return float(a[0]), 0.0
    return float(a.mean()), float(t_ppf(0.5 + level / 2, a.size - 1) * a.std(ddof=1) / math.sqrt(a.size))


def welch(a: Sequence[float], b: Sequence[float]) -> Tuple[float, float, float]:
    """(t, df, two-sided p) of Welch's test of mean(a) = mean(b)."""
    x, y = np.asarray(a, float), np.asarray(b, float)
    if x.size < 2 or y.size < 2:
        return float("nan"), float("nan"), float("nan")
    vx, vy = x.var(ddof=1) / x.size, y.var(ddof=1) / y.size
    if vx + vy == 0:
        return float("nan"), float("nan"), float("nan")
    t = (x.mean() - y.mean()) / math.sqrt(vx + vy)
    df = (vx + vy) ** 2 / (vx ** 2 / (x.size - 1) + vy ** 2 / (y.size - 1))
    return float(t), float(df), float(2 * t_sf(abs(t), df))


def one_sample_t(a: Sequence[float]) -> Tuple[float, float]:
    """(t, two-sided p) of mean(a) = 0."""
    x = np.asarray(a, float)
    x = x[np.isfinite(x)]
    if x.size < 2 or x.std(ddof=1) == 0:
        return float("nan"), float("nan")
    t = x.mean() / (x.std(ddof=1) / math.sqrt(x.size))
    return float(t), float(2 * t_sf(abs(t), x.size - 1))


def bootstrap_diff(a: Sequence[float], b: Sequence[float], n: int = 10000, seed: int = 0,
                   level: float = 0.95) -> Tuple[float, float]:
    """Percentile bootstrap CI of mean(a) - mean(b) (resampling each group)."""
    x, y = np.asarray(a, float), np.asarray(b, float)
    if x.size == 0 or y.size == 0:
        return float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    dx = x[rng.integers(0, x.size, (n, x.size))].mean(1)
    dy = y[rng.integers(0, y.size, (n, y.size))].mean(1)
    d = dx - dy
    return float(np.quantile(d, (1 - level) / 2)), float(np.quantile(d, (1 + level) / 2))


def ranks(x: Sequence[float]) -> np.ndarray:
    """Ranks 0..n-1, ties sharing their average rank."""
    a = np.asarray(x, float)
    order = np.argsort(a, kind="mergesort")
    r = np.empty(a.size)
    sa = a[order]
    i = 0
    while i < a.size:
        j = i
        while j + 1 < a.size and sa[j + 1] == sa[i]:
            j += 1
        r[order[i:j + 1]] = 0.5 * (i + j)
        i = j + 1
    return r


def spearman(x: Sequence[float], y: Sequence[float]) -> float:
    a, b = np.asarray(x, float), np.asarray(y, float)
    ok = np.isfinite(a) & np.isfinite(b)
    a, b = a[ok], b[ok]
    if a.size < 3:
        return float("nan")
    ra, rb = ranks(a), ranks(b)
    if ra.std() == 0 or rb.std() == 0:
        return float("nan")
    return float(np.corrcoef(ra, rb)[0, 1])
