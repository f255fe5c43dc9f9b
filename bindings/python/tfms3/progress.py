"""A training progress display: tqdm when installed, else a plain line printer; off when
stdout is not a terminal (unless asked for explicitly)."""

from __future__ import annotations

import math
import sys
import time
from typing import Any, Optional

__all__ = ["make_progress", "Progress", "NullProgress", "LineProgress", "TqdmProgress"]


class Progress:
    """Interface: ``update(step, **fields)`` (fields: episodes, last_return, eval_return), ``close()``."""

    def __init__(self, total: int) -> None:
        self.total = total
        self.step = 0
        self.fields: dict = {"episodes": 0, "last_return": math.nan, "eval_return": math.nan}
        self.t0 = time.perf_counter()

    def update(self, step: int, **fields: Any) -> None:
        self.step = step
        self.fields.update(fields)
        self._show()

    def _rate(self) -> float:
        dt = time.perf_counter() - self.t0
        return self.step / dt if dt > 0 else 0.0

    def _text(self) -> str:
        f = self.fields
        return (f"ep {f['episodes']}  ret {f['last_return']:.1f}  eval {f['eval_return']:.1f}  "
                f"{self._rate():.0f} steps/s")

    def _show(self) -> None:
        pass

    def close(self) -> None:
        pass


class NullProgress(Progress):
    """Shows nothing."""


class LineProgress(Progress):
    """Rewrites one terminal line at most every 0.5 s."""

    def __init__(self, total: int, stream: Any = None) -> None:
        super().__init__(total)
        self.stream = stream or sys.stdout
        self._last = 0.0

    def _show(self) -> None:
        now = time.perf_counter()
        if now - self._last < 0.5 and self.step != self.total:
            return
        self._last = now
        pct = 100.0 * self.step / self.total if self.total else 100.0
        self.stream.write(f"\r{self.step}/{self.total} ({pct:5.1f}%)  {self._text()}   ")
        self.stream.flush()

    def close(self) -> None:
        self.stream.write("\n")
        self.stream.flush()


class TqdmProgress(Progress):
    """A tqdm bar with the same fields as its postfix."""

    def __init__(self, total: int) -> None:
        super().__init__(total)
        from tqdm import tqdm

        self.bar = tqdm(total=total, unit="step", dynamic_ncols=True, mininterval=0.5)

    def _show(self) -> None:
        f = self.fields
        if self.step > self.bar.n:
            self.bar.update(self.step - self.bar.n)
        if self.bar.n == self.total or self.step % 200 == 0:
            self.bar.set_postfix_str(
                f"ep={f['episodes']} ret={f['last_return']:.1f} eval={f['eval_return']:.1f}", refresh=False
            )

    def close(self) -> None:
        self.bar.close()


def make_progress(total: int, enabled: Optional[bool] = None) -> Progress:
    """A progress display for ``total`` steps; ``enabled=None`` = only on a terminal."""
    if enabled is None:
        enabled = bool(getattr(sys.stdout, "isatty", lambda: False)())
    if not enabled:
        return NullProgress(total)
    try:
        return TqdmProgress(total)
    except ImportError:
        return LineProgress(total)
