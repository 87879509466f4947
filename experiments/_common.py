"""Shared plumbing of the experiments: arguments, precision, output folder, metrics.

Every experiment module ``experiments/<name>.py`` defines ``NAME`` and
``run(out, *, seed=0, size="full") -> dict`` (writes its PNG figures and
``metrics.json`` into ``out``) and is runnable as a script or through
``pccjax reproduce``. Sizes: ``"full"`` (the paper's budgets, a few minutes on two
cores), ``"small"`` (seconds to a minute: what the default test run uses).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

SIZES = ("small", "full")

# grow_box settings of every experiment: balanced rounds down to 2^-10 of each face's
# room, and final checks (inside the budget) of as many samples as certify_box's
# block, so that both share one compiled executable; the budget is 1/10 of Alg. 1's
# nominal one at the full size (10^3 trials x 10^3 checks); at the small size it is
# what the anchors (IK for up to four target boxes) and five final checks need
# (~8700) plus about 60 slab tests
GROW = {"small": dict(schedule="rounds", n_bisect=10, final_starts=4, final_pgd_steps=40),
        "full": dict(schedule="rounds", n_bisect=10)}
CERTIFY_BLOCK = {"small": 2**9, "full": 2**12}
GROW_BUDGET = {"small": 16_000, "full": 100_000}


def grow_options(size: str) -> dict:
    """grow_box's keyword arguments at a size: GROW, the budget and the final check's
    sample count (certify_box's block size)."""
    size = check_size(size)
    return {**GROW[size], "n_check_budget": GROW_BUDGET[size], "n_final": CERTIFY_BLOCK[size]}


def setup_precision(float32: bool = False) -> str:
    """Enables float64 unless ``float32``; returns the dtype name in use."""
    import jax

    jax.config.update("jax_enable_x64", not float32)
    return "float32" if float32 else "float64"


def check_size(size: str) -> str:
    if size not in SIZES:
        raise ValueError(f"size: expected one of {SIZES}, got {size!r}")
    return size


def machine() -> dict:
    import jax

    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "jax": jax.__version__,
        "devices": [str(d) for d in jax.devices()],
        "x64": bool(jax.config.jax_enable_x64),
    }


def finite_json(x):
    """``x`` with NumPy scalars/arrays as Python lists and numbers, and non-finite
    floats (``-inf`` objective of "no box", NaN) as ``None`` (strict JSON)."""
    import math

    if isinstance(x, dict):
        return {str(k): finite_json(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [finite_json(v) for v in x]
    if isinstance(x, np.ndarray):
        return finite_json(x.tolist())
    if isinstance(x, (np.bool_, bool)):
        return bool(x)
    if isinstance(x, (np.integer, int)):
        return int(x)
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(float(x)) else None
    return x


def write_metrics(out: Path, metrics: dict) -> Path:
    """``out/metrics.json`` written atomically (strict JSON), with the machine added."""
    from pccjax.cli import write_json_atomic

    path = Path(out) / "metrics.json"
    write_json_atomic(path, finite_json({**metrics, "machine": machine()}))
    return path


class Stopwatch:
    """``with Stopwatch() as sw: ...``; then ``sw.seconds``."""

    def __enter__(self):
        self._t = time.perf_counter()
        return self

    def __exit__(self, *exc):
        self.seconds = time.perf_counter() - self._t
        return False


def progress(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def script_main(module) -> int:
    """``python experiments/<name>.py [--out DIR] [--seed N] [--size small|full] [--float32]``."""
    ap = argparse.ArgumentParser(description=(module.__doc__ or "").split("\n")[0])
    ap.add_argument("--out", default=f"results/{module.NAME}")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--size", choices=SIZES, default="full")
    ap.add_argument("--float32", action="store_true")
    args = ap.parse_args()
    setup_precision(args.float32)
    try:
        metrics = module.run(Path(args.out), seed=args.seed, size=args.size)
    except ValueError as e:
        print(f"{module.NAME}: error: {e}", file=sys.stderr)
        return 2
    print(f"wrote {Path(args.out) / 'metrics.json'}: status {metrics.get('status', 'ok')}")
    return 0
