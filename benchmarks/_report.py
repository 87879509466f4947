"""What every benchmark prints and writes: the machine, the dtype, absolute figures, and
ratios that name their baseline; written as JSON to ``benchmarks/results/<name>.json``
(``<name>.quick.json`` for a quick run), atomically (a temporary file in the same
folder, then a rename), for tables generated from these files.

File layout::

    {"benchmark": name, "quick": bool, "argv": [...], "time": ISO 8601 UTC,
     "machine": {...}, "dtype": "float64", "figures": {key: {"value", "unit", "what"}},
     "ratios": {key: {"value", "numerator", "baseline", "same_work"}}, "checks": {...},
     "tables": {key: [row, ...]}}
"""

from __future__ import annotations

import datetime
import json
import os
import platform
import sys
import tempfile
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"


def machine(jax=None) -> dict:
    """The machine and software of this process (jax: the imported module, or None)."""
    import numpy as np

    info = dict(
        platform=platform.platform(),
        processor=platform.processor() or platform.machine(),
        cpu_count=os.cpu_count(),
        load_average_1min=round(os.getloadavg()[0], 2),
        python=platform.python_version(),
        numpy=np.__version__,
        xla_flags=os.environ.get("XLA_FLAGS", ""),
    )
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                info["cpu_model"] = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    if jax is not None:
        devs = jax.devices()
        info.update(jax=jax.__version__, devices=len(devs), device_platform=devs[0].platform,
                    device_kind=devs[0].device_kind, x64=bool(jax.config.jax_enable_x64))
    return info


def machine_line(info: dict) -> str:
    s = (f"machine: {info['platform']}, {info.get('cpu_model', info['processor'])}, {info['cpu_count']} CPUs, "
         f"load average {info['load_average_1min']:.2f} | Python {info['python']}, NumPy {info['numpy']}")
    if "jax" in info:
        s += (f", jax {info['jax']}, {info['devices']} {info['device_platform']} device(s) in this process, "
              f"x64 {info['x64']}")
    if info["xla_flags"]:
        s += f" | XLA_FLAGS={info['xla_flags']}"
    return s


class Report:
    """Collects figures and ratios; :meth:`write` stores them."""

    def __init__(self, name: str, quick: bool, info: dict, dtype: str):
        self.data = dict(benchmark=name, quick=bool(quick), argv=sys.argv[1:],
                         time=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
                         machine=info, dtype=dtype, figures={}, ratios={}, checks={})

    def figure(self, key: str, value, unit: str, what: str):
        self.data["figures"][key] = dict(value=value, unit=unit, what=what)
        return value

    def ratio(self, key: str, numerator: str, baseline: str, same_work: str) -> float:
        """numerator / baseline of two recorded figures (both higher-is-better rates or
        both times: the caller says which way in the printed line)."""
        a = self.data["figures"][numerator]["value"]
        b = self.data["figures"][baseline]["value"]
        value = a / b
        self.data["ratios"][key] = dict(value=value, numerator=numerator, baseline=baseline, same_work=same_work)
        return value

    def check(self, key: str, value):
        """A verification or target verdict (JSON-serializable)."""
        self.data["checks"][key] = value

    def table(self, key: str, rows: list):
        """Rows (dicts) of a per-case table, e.g. one per scenario file."""
        self.data.setdefault("tables", {})[key] = rows

    def write(self, path: str | os.PathLike | None = None) -> Path:
        if path is None:
            path = RESULTS / (self.data["benchmark"] + (".quick" if self.data["quick"] else "") + ".json")
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
        try:
            with os.fdopen(fd, "w") as f:
                json.dump(self.data, f, indent=1, default=_plain)
                f.write("\n")
            os.replace(tmp, path)
        except BaseException:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise
        return path


def _plain(x):
    """JSON for NumPy scalars and arrays."""
    if hasattr(x, "tolist"):
        return x.tolist()
    raise TypeError(f"not JSON serializable: {type(x).__name__}")
