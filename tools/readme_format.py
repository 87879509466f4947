"""Formatting and file access shared by the README generator's blocks (tools/readme.py)."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class Sources:
    """Where the blocks' files are (paths relative to the current directory)."""

    results: Path = Path("results")
    small: Path | None = None  # default: <results>/small
    bench: Path = Path("benchmarks/results")

    @property
    def small_dir(self) -> Path:
        return self.small if self.small is not None else self.results / "small"


class ReadmeError(ValueError):
    """A README or source file the generator cannot use (a one-line message)."""


# ---------------------------------------------------------------------------- formatting


def fmt_g(x, spec=".3g") -> str:
    if x is None:
        return "-"
    if isinstance(x, float) and math.isinf(x):
        return "inf" if x > 0 else "-inf"
    if spec == ".3g" and isinstance(x, (int, float)) and 1e3 <= abs(x) < 1e9:
        return f"{float(format(x, '.3g')):.0f}"  # 2180, not 2.18e+03
    return format(x, spec)


def fmt_num(x) -> str:
    """A benchmark figure: thousands separators for large values, 3 significant digits else."""
    if x is None:
        return "-"
    if isinstance(x, bool):
        return str(x)
    if isinstance(x, (int, float)) and math.isfinite(x) and (abs(x) >= 1e4 or float(x).is_integer()):
        return f"{x:,.0f}"
    return fmt_g(x)


def fmt_mm(x) -> str:
    return "-" if x is None else f"{fmt_g(x * 1e3)} mm"


def duration(s: float) -> str:  # whole seconds first: 299.6 s is 5 min 00 s, not 4 min 60 s
    return f"{round(s) // 60} min {round(s) % 60:02d} s" if round(s) >= 60 else f"{s:.0f} s"


def value_range(values, fmt=fmt_g, unit="") -> str:
    vals = [v for v in values if v is not None]
    if not vals:
        return "-"
    lo, hi = min(vals), max(vals)
    u = f" {unit}" if unit else ""
    return f"{fmt(lo)}{u}" if fmt(lo) == fmt(hi) else f"{fmt(lo)}-{fmt(hi)}{u}"


def get_path(data: dict, path: str, where: str):
    cur = data
    for part in path.split("/"):
        if not isinstance(cur, dict) or part not in cur:
            raise ReadmeError(f"{where}: no {path!r} (the experiment changed: update pccjax/_readme.py)")
        cur = cur[part]
    return cur


def load_json(path: Path):
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        return None
    except json.JSONDecodeError as exc:
        raise ReadmeError(f"{path}: not valid JSON ({exc})") from None


