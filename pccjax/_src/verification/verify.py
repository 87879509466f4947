"""A proof that a box is feasible: interval enclosures and branch and bound
(docs/feasibility.md §9).

:func:`verify_box` encloses, over a sub-box of configurations, every margin the box
check uses (actuation with the force bound and the singular band, clearance in points
or body mode) by the natural interval extension of the one margins kernel
(:func:`pccjax._src.verification.enclose.enclose` of
:func:`pccjax._src.feasibility.margins.margins`). A sub-box whose enclosures are all
``>= 0`` is proven; one whose centre has an enclosure ``< 0`` (a point interval: a
rigorous statement about the exact margin there) is a counterexample; any other is
split in two along its widest coordinate (scaled by the box's widths). The limits and
the target configurations are checked on the bounds (exactly); a target box is
reached when the enclosure of some evaluated centre's tip depth is ``>= 0``.

The enclosure is of the exact real margins that the kernel's operations define from
the robot's and scenario's floating-point values; a proven box may still show a
float evaluation of ``-1e-16`` at its boundary (round-off of the float kernel).
"""

from __future__ import annotations

import functools
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pccjax._src.common.box import Box, as_box, positive_int
from pccjax._src.common.progress import Progress
from pccjax._src.common.status import Status
from pccjax._src.feasibility.margins import VARIANTS, check_scenario, margins
from pccjax._src.feasibility.scenario import Scenario
from pccjax._src.model.robot import Robot
from pccjax._src.verification.enclose import COMPILER_OPTIONS, enclose
from pccjax._src.verification.interval import Interval
from pccjax._src.common.options import options_or_default


class VerifyOptions(NamedTuple):
    """Settings of :func:`verify_box`.

    Attributes:
      n_boxes: the budget, sub-boxes evaluated (each with its centre); then the
        result is ``UNDECIDED`` unless decided before.
      batch_size: sub-boxes per device call (one compiled shape).
      variant: steady-state wrench variant (see :func:`pccjax.config_margins`).
      n_target_samples: extra random configurations tried per round for the targets
        once every sub-box is proven and a target is still unreached.
    """

    n_boxes: int = 100_000
    batch_size: int = 256
    variant: str = "curvature"
    n_target_samples: int = 256


class Verification(NamedTuple):
    """Result of :func:`verify_box`.

    Attributes:
      status: ``PROVEN`` (every configuration of the box satisfies every margin, the box
        lies in the limits, contains the target configurations and reaches every
        target), ``VIOLATED`` (see ``counterexample`` and ``reason``) or ``UNDECIDED``.
      proven_fraction: volume fraction of the box covered by proven sub-boxes.
      counterexample: (3n,) a configuration of the box whose margin is proven negative
        (the centre of a sub-box), or None.
      reason: one line on how it ended.
      undecided: the sub-boxes left undecided, a :class:`pccjax.Box` of (k, 3n) arrays.
      targets_reached: (n_t,) bool, target boxes proven reached by some configuration.
      n_boxes: sub-boxes evaluated; n_proven: of those, proven.
      min_lower: the smallest lower bound of a margin over the sub-boxes of the last
        round (how far from a proof the undecided ones are), in the unit of that
        margin: N m (actuation) or m (clearance).
      seconds: wall time [s], compiling included.
    """

    status: Status
    proven_fraction: float
    counterexample: np.ndarray | None
    reason: str
    undecided: object
    targets_reached: np.ndarray
    n_boxes: int
    n_proven: int
    min_lower: float
    seconds: float


def check_verify_options(options, name: str = "options") -> VerifyOptions:
    """``options`` (a :class:`VerifyOptions`, or None for the defaults) validated."""
    options = options_or_default(options, VerifyOptions, name)
    for field in ("n_boxes", "batch_size", "n_target_samples"):
        positive_int(f"{name}.{field}", getattr(options, field))
    if options.variant not in VARIANTS:
        raise ValueError(f"{name}.variant: must be one of {VARIANTS}, got {options.variant!r}")
    return options


def _margin_vector(robot, scenario, q, variant):
    m = margins(robot, scenario, q, variant)
    return jnp.concatenate([m.actuation, m.clearance.reshape(-1)]), m.target


@functools.partial(jax.jit, static_argnames=("variant",), compiler_options=COMPILER_OPTIONS)
def margin_enclosures(robot, scenario, lo, hi, variant):
    """Over the sub-boxes ``[lo, hi]`` (B, 3n): the lower bounds of the margins (B, k),
    and the lower bounds of the target depths (B, n_t) and upper bounds of the margins
    (B, k)."""

    def one(l, h):
        g = enclose(lambda r, s, q: _margin_vector(r, s, q, variant), robot, scenario, l)
        m, t = g(robot, scenario, Interval(l, h))
        return m.lo, t.lo, m.hi

    return jax.vmap(one)(lo, hi)


def _batch(robot, scenario, lo, hi, size, variant):
    """The enclosures of :func:`margin_enclosures` over the k <= size sub-boxes and, in the
    same call (one compiled shape of 2 size rows), at their centres: (box margin lower
    bounds, centre target lower bounds, centre margin upper bounds)."""
    k = lo.shape[0]
    c = 0.5 * lo + 0.5 * hi
    rows_lo, rows_hi = np.concatenate([lo, c]), np.concatenate([hi, c])
    pad = 2 * size - 2 * k
    if pad:
        rows_lo, rows_hi = (np.concatenate([x, np.repeat(x[:1], pad, 0)]) for x in (rows_lo, rows_hi))
    m_lo, t_lo, m_hi = (np.asarray(x) for x in margin_enclosures(robot, scenario, jax.device_put(rows_lo),
                                                           jax.device_put(rows_hi), variant))
    return m_lo[:k], t_lo[k:2 * k], m_hi[k:2 * k]


def _static_checks(scenario: Scenario, lb, ub):
    """The reason (str) why the box fails the limits or the target configurations,
    with a configuration of the box outside the limits (or None); ``None`` when it
    passes."""
    lo, hi = np.asarray(scenario.lower, np.float64), np.asarray(scenario.upper, np.float64)
    if np.any(lb < lo) or np.any(ub > hi):
        return "the box leaves the configuration limits", np.where(lb < lo, lb, np.where(ub > hi, ub, lb))
    qt = np.asarray(scenario.target_configurations, np.float64).reshape(-1, lb.size)
    if not np.all((qt >= lb) & (qt <= ub)):
        return "the box does not contain every target configuration", None
    return None


def verify_box(robot: Robot, scenario: Scenario, box, *, options: VerifyOptions | None = None,
               progress: bool | None = None) -> Verification:
    """Proves a box feasible, finds a violating configuration, or says it is undecided
    (module docstring).

    Args:
      robot, scenario: the robot and the scenario (clearance mode, singular force).
      box: a :class:`pccjax.Box`, a ``(lower, upper)`` pair or a result with a
        ``box``; (3n,) each, paper chart [rad, rad, m per segment].
      options: a :class:`VerifyOptions` (default ``VerifyOptions()``).
      progress: a progress line per round on stderr (``None``: after 2 s).

    Returns:
      :class:`Verification` (NumPy arrays and Python numbers). Host loop: not jit-able.
    """
    t0 = time.perf_counter()
    o = check_verify_options(options)
    check_scenario(robot, scenario)
    if robot.tendons.count:
        raise ValueError("verify_box: robots with tendons are not supported yet (their actuation margin is an LP "
                         "over the tensions, which has no interval enclosure here; docs/tendons.md §7)")
    lb, ub = (np.asarray(b, np.float64) for b in as_box(box, robot))
    m = lb.size
    n_t = scenario.n_targets
    reached = np.zeros((n_t,), bool)
    bad = _static_checks(scenario, lb, ub)
    if bad is not None:
        return Verification(Status.VIOLATED, 0.0, bad[1], bad[0], Box(lb[None], ub[None]), reached, 0, 0,
                            -np.inf, time.perf_counter() - t0)
    dtype = np.dtype(robot.dtype)
    scenario = jax.tree.map(lambda x: np.asarray(x, dtype=dtype), scenario)
    width0 = np.where(ub > lb, ub - lb, 1.0)
    volume0 = float(np.prod(np.where(ub > lb, ub - lb, 1.0)))
    queue_lo, queue_hi = [lb[None]], [ub[None]]
    n_boxes = n_proven = 0
    proven_volume, min_lower = 0.0, -np.inf
    bar = Progress(progress, o.n_boxes, "verify_box", unit="sub-box")
    rng = np.random.default_rng(0)
    while True:
        lo, hi = np.concatenate(queue_lo), np.concatenate(queue_hi)
        if lo.shape[0] == 0 or n_boxes >= o.n_boxes:
            break
        take = min(o.batch_size, lo.shape[0], o.n_boxes - n_boxes)
        (blo, bhi), (lo, hi) = (lo[:take], hi[:take]), (lo[take:], hi[take:])
        box_lo, centre_target, centre_hi = _batch(robot, scenario, blo, bhi, o.batch_size, o.variant)
        n_boxes += take
        reached |= np.any(centre_target >= 0, axis=0)
        violated = np.any(centre_hi < 0, axis=1)
        if violated.any():
            i = int(np.argmax(violated))
            bar.close()
            return Verification(Status.VIOLATED, proven_volume / volume0, 0.5 * blo[i] + 0.5 * bhi[i],
                                "a configuration of the box has a negative margin (proven at the counterexample)",
                                Box(np.concatenate([blo, lo]), np.concatenate([bhi, hi])), reached, n_boxes,
                                n_proven, float(box_lo.min()), time.perf_counter() - t0)
        proven = np.all(box_lo >= 0, axis=1)
        min_lower = float(box_lo.min()) if box_lo.size else 0.0
        n_proven += int(proven.sum())
        proven_volume += float(np.sum(np.prod(np.where(ub > lb, bhi[proven] - blo[proven], 1.0), axis=1)))
        split_lo, split_hi = blo[~proven], bhi[~proven]
        axis = np.argmax((split_hi - split_lo) / width0, axis=1)
        rows = np.arange(split_lo.shape[0])
        mid = 0.5 * split_lo[rows, axis] + 0.5 * split_hi[rows, axis]
        left_hi, right_lo = split_hi.copy(), split_lo.copy()
        left_hi[rows, axis], right_lo[rows, axis] = mid, mid
        queue_lo, queue_hi = [lo, split_lo, right_lo], [hi, left_hi, split_hi]
        bar.update(n_boxes, f"proven {proven_volume / volume0:.3%}, {lo.shape[0] + 2 * split_lo.shape[0]} open")
    lo, hi = np.concatenate(queue_lo), np.concatenate(queue_hi)
    while lo.shape[0] == 0 and not reached.all() and n_boxes < o.n_boxes:  # every sub-box proven
        k = min(o.n_target_samples, o.batch_size, o.n_boxes - n_boxes)
        q = lb + (ub - lb) * rng.random((k, m))  # point sub-boxes
        reached |= np.any(_batch(robot, scenario, q, q, o.batch_size, o.variant)[1] >= 0, axis=0)
        n_boxes += k
    bar.close()
    fraction = proven_volume / volume0
    if lo.shape[0] == 0 and reached.all():
        status, reason = Status.PROVEN, "every sub-box proven and every target reached"
    elif lo.shape[0] == 0:
        status, reason = Status.UNDECIDED, "every sub-box proven, but no evaluated configuration proven to reach " \
                                           f"targets {np.flatnonzero(~reached).tolist()}"
    else:
        status, reason = Status.UNDECIDED, f"budget of {o.n_boxes} sub-boxes spent, {lo.shape[0]} undecided"
    return Verification(status, min(fraction, 1.0), None, reason, Box(lo, hi), reached, n_boxes, n_proven, min_lower,
                        time.perf_counter() - t0)
