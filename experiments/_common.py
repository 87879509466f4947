"""Shared plumbing of the experiments: arguments, precision, output folder, metrics.

Every experiment module ``experiments/<name>.py`` defines ``NAME`` and
``run(out, *, seed=0, size="full") -> dict`` (writes its PNG figures and
``metrics.json`` into ``out``) and is runnable as a script or through
``pccjax reproduce``. Sizes: ``"full"`` (the paper's budgets, a few minutes on two
cores), ``"small"`` (seconds to a minute: what the default test run uses).
"""

from __future__ import annotations

import argparse
import functools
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
GROW = {"small": dict(schedule="rounds", n_bisect=10), "full": dict(schedule="rounds", n_bisect=10)}
GROW_FINAL = {"small": dict(n_starts=4, n_pgd_steps=40), "full": {}}  # the final checks' gradient search
CERTIFY_BLOCK = {"small": 2**9, "full": 2**12}
# in evaluation equivalents (grow_box's default accounting: IK and gradient steps at
# their measured cost); the small size pays for the anchors, five final checks and some growth
GROW_BUDGET = {"small": 40_000, "full": 100_000}


def grow_options(size: str):
    """grow_box's options at a size (a :class:`pccjax.GrowOptions`): GROW, the budget
    and the final checks (as many samples as certify_box's block, GROW_FINAL)."""
    from pccjax import CertifyOptions, GrowOptions

    size = check_size(size)
    final = CertifyOptions(n_samples=CERTIFY_BLOCK[size], **GROW_FINAL[size])
    return GrowOptions(**GROW[size], n_check_budget=GROW_BUDGET[size], final=final)


@functools.lru_cache(maxsize=None)
def sample_margins():
    """Jitted ``(robot, scenario, q (B, 3n)) -> (min margin (B,), max force (B,))``:
    :func:`pccjax.min_margin` of :func:`pccjax.config_margins` and the largest chamber
    force [N] any segment needs (``Margins.max_force``), per sample. The robot and the
    scenario are arguments, so robots of one structure (every mass, length or force
    bound) share one executable per sample count and clearance mode."""
    import jax
    import jax.numpy as jnp

    from pccjax import config_margins, min_margin

    def one(r, s, x):
        m = config_margins(r, s, x)
        return min_margin(m), jnp.max(m.max_force)

    return jax.jit(jax.vmap(one, in_axes=(None, None, 0)))


# sizes at which Figs. 7 and 9 add their "body" clearance runs by default: they compile
# the body-mode variants of every search kernel (~35 s on two cores, the runs
# themselves take about a second), too much for the default test tier, which runs the
# small size; the slow tier runs them at the small size (``run(..., body=True)``)
BODY_SIZES = ("full",)


def body_runs(size: str, body: bool | None) -> bool:
    """Whether an experiment adds its body clearance runs: ``body``, or by default
    whether ``size`` is in :data:`BODY_SIZES`."""
    return check_size(size) in BODY_SIZES if body is None else bool(body)


def body_robot(robot):
    """The robot of the ``"body"`` clearance runs (Figs. 7, 9): its body radius set to
    its chamber offset Delta (0.2 m for the paper's robot), the chambers' distance from
    the axis and so a natural lower bound on the body's radius."""
    return robot.replace(radius=robot.delta)


DENSE_POINTS = 200  # backbone points per segment of the dense clearance check
DENSE_SAMPLES = {"small": 2_000, "full": 20_000}  # uniform samples of the box it checks
DENSE_BLOCK = 1024  # configurations per call (one compiled shape)


@functools.lru_cache(maxsize=None)
def _dense_min(num: int):
    """Jitted ``(robot, obstacles (n_o, 2, 3), centres (n_s, 3), radii (n_s,), q (B, 3n))
    -> (B,)``: the smallest signed distance [m] of ``num`` backbone points per segment
    (:func:`pccjax.backbone`, evenly spaced in arc length, base to tip of each segment)
    to every box and sphere obstacle (inf without obstacles)."""
    import jax
    import jax.numpy as jnp

    import pccjax as p
    from pccjax import box_signed_distance

    def one(robot, boxes, centres, radii, q):
        pts = p.backbone(robot, q, num)  # (n num, 3)
        d_box = jax.vmap(lambda b: box_signed_distance(pts, b))(boxes)  # (n_o, n num)
        d_sph = jnp.linalg.norm(pts[None] - centres[:, None, :], axis=-1) - radii[:, None]
        return jnp.minimum(jnp.min(d_box, initial=jnp.inf), jnp.min(d_sph, initial=jnp.inf))

    return jax.jit(jax.vmap(one, in_axes=(None, None, None, None, 0)))


def dense_clearance(key, robot, scenario, box, size: str, *, radius: float, num: int = DENSE_POINTS,
                    extra=None) -> dict:
    """What the check points can miss: the dense-backbone clearance of a box.

    Over ``DENSE_SAMPLES[size]`` uniform samples of ``box`` (a ``(lower, upper)`` pair),
    its corners, face centres, centre and aligned points (:func:`pccjax.box_points`,
    :func:`pccjax.aligned_points`) and the configurations ``extra`` (k, 3n) if given (e.g.
    a certification's violating configuration): the smallest signed distance of ``num`` backbone points
    per segment to the scenario's obstacles (``min_centreline_m``: the paper's line
    body), and minus ``radius`` (``min_body_m``: a tube of that radius; negative means
    that the box lets the body into an obstacle, at ``worst_q``), and the fraction of
    the evaluated configurations whose tube is inside an obstacle. Between points the
    backbone can come closer by at most half their spacing (L / (num - 1) / 2, about
    2.5 mm for 1 m segments at 200 points). ``None`` values without obstacles."""
    import jax
    import jax.numpy as jnp

    from pccjax import aligned_points, box_points

    lb, ub = (np.asarray(b, dtype=np.float64) for b in box)
    n = DENSE_SAMPLES[check_size(size)]
    u = np.asarray(jax.random.uniform(key, (n, lb.size), dtype=jnp.float64))
    extra = np.zeros((0, lb.size)) if extra is None else np.asarray(extra, dtype=np.float64).reshape(-1, lb.size)
    qs = np.concatenate([box_points((lb, ub)), aligned_points((lb, ub)), extra, lb + u * (ub - lb)])
    out = {"points_per_segment": num, "radius_m": float(radius), "n_configurations": int(qs.shape[0]),
           "n_samples": n}
    if scenario.obstacles.shape[0] + scenario.sphere_radii.shape[0] == 0:
        return {**out, "min_centreline_m": None, "min_body_m": None, "fraction_colliding": 0.0,
                "worst_q": None}
    fn = _dense_min(num)
    pad = -qs.shape[0] % DENSE_BLOCK
    qp = np.concatenate([qs, np.repeat(qs[:1], pad, axis=0)])
    args = (robot, jnp.asarray(scenario.obstacles), jnp.asarray(scenario.sphere_centers),
            jnp.asarray(scenario.sphere_radii))
    d = np.concatenate([np.asarray(fn(*args, jnp.asarray(qp[i:i + DENSE_BLOCK])))
                        for i in range(0, qp.shape[0], DENSE_BLOCK)])[: qs.shape[0]]
    j = int(np.argmin(d))
    return {**out, "min_centreline_m": float(d[j]), "min_body_m": float(d[j] - radius),
            "fraction_colliding": float(np.mean(d - radius < 0)), "worst_q": qs[j].tolist()}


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
