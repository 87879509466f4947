"""A one-line progress report on stderr for the library's long host loops."""

from __future__ import annotations

import sys
import time


class Progress:
    """Rewrites one stderr line ``label: trial done/total (pct%), detail, elapsed``.

    Args:
      enabled: ``True`` (always), ``False`` (never) or ``None`` (only once the run has
        taken 2 s, so short runs stay quiet).
      total: the number of units of work.
      label: the line's prefix.
    """

    def __init__(self, enabled: bool | None, total: int, label: str, unit: str = "trial"):
        self.enabled, self.total, self.label, self.unit = enabled, total, label, unit
        self.t0 = time.perf_counter()
        self.shown = False

    def update(self, done: int, detail: str = "") -> None:
        elapsed = time.perf_counter() - self.t0
        if self.enabled is False or (self.enabled is None and elapsed < 2.0):
            return
        pct = 100.0 * done / max(self.total, 1)
        extra = f", {detail}" if detail else ""
        sys.stderr.write(f"\r{self.label}: {self.unit} {done}/{self.total} ({pct:5.1f}%){extra}, {elapsed:.1f} s")
        sys.stderr.flush()
        self.shown = True

    def close(self) -> None:
        if self.shown:
            sys.stderr.write("\n")
            sys.stderr.flush()
