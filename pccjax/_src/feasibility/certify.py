"""Certification of a feasible box: a far larger and sharper check than Algorithm 2.

Alg. 2 is probabilistic, so an accepted box can still contain infeasible
configurations. :func:`certify_box` evaluates the "for all" constraints of problem
(19) — the actuation constraint (eq. 18, at the robot's force bound or the
scenario's singular band) and the obstacle clearance of the check points (or of the
whole body, in the scenario's ``"body"`` clearance mode) — on

1. every corner (``2^(3n)``; 512 for three segments), every face centre (``2 * 3n``),
   the centre of the box and the ``2 * 16`` points of :func:`aligned_points` (all
   segments bent in one plane, theta at its upper bound);
2. ``n_samples`` fresh uniform samples (:func:`pccjax._src.feasibility.sampling.uniform_in_box`), drawn
   and evaluated on the device in fixed-size blocks of the rows executable that the box
   growth shares (:func:`pccjax._src.feasibility.point_search.rows_fn`: ``vmap`` in chunks, sharded over
   the devices), reduced there, so memory does not grow with ``n_samples``;
3. a projected-gradient search (:mod:`pccjax._src.feasibility.point_search`) for the worst margin
   inside the box from the ``n_starts`` worst points of each constraint family.

The limits, the singular angles ``theta = pi, 2 pi`` (alpha is singular there, a set
of measure zero that no sample hits) and the target configurations are checked
exactly on the box's bounds; target boxes are reported as reached if any evaluated
point's tip lies in them. The driver passes one explicit tally (:class:`_Tally`: the
worst points so far, violation count, targets reached) through the three phases.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pccjax._src.common.batching import host_threads, thread_map
from pccjax._src.common.box import as_box, positive_int
from pccjax._src.feasibility.margins import check_scenario
from pccjax._src.feasibility.point_search import CHUNK, TOP_K, eval_points, pgd_search, rows_calls
from pccjax._src.model.robot import Robot
from pccjax._src.feasibility.sampling import aligned_points, box_points, key_data
from pccjax._src.feasibility.scenario import Scenario, padded_for_evaluation
from pccjax._src.common.status import Status
from pccjax._src.common.options import options_or_default


def singular_inside(robot: Robot, box, *, pad: float = 1e-6) -> bool:
    """Whether some segment's theta interval of the box, widened by ``pad`` [rad]
    (default 1e-6), contains a nonzero multiple of pi (alpha is singular there, paper
    eq. 7). ``box``: a :class:`pccjax.Box`, a pair ``(lower, upper)`` or a result."""
    if isinstance(pad, bool) or not isinstance(pad, (int, float, np.floating)) or not pad >= 0:
        raise ValueError(f"pad: must be a number >= 0, got {pad!r}")
    lower, upper = as_box(box, robot)
    n = robot.n_segments
    lo = np.asarray(lower, dtype=np.float64).reshape(n, 3)[:, 1] - pad
    hi = np.asarray(upper, dtype=np.float64).reshape(n, 3)[:, 1] + pad
    k_lo, k_hi = np.ceil(lo / np.pi), np.floor(hi / np.pi)
    return bool(np.any((k_lo <= k_hi) & ~((k_lo == 0) & (k_hi == 0))))



class Certificate(NamedTuple):
    """Result of :func:`certify_box` (NumPy arrays and Python numbers).

    Attributes:
      certified: no violation found: every evaluated point feasible, the box inside
        the limits, no singular angle inside, every target configuration contained
        and every target box reached by some evaluated point.
      all_feasible: every evaluated point (samples, corners, faces, gradient search)
        satisfied the actuation and clearance constraints.
      min_margin: the smallest actuation [N m] or clearance [m] margin found.
      worst_q: (3n,) where it was found.
      violating_q: (3n,) a configuration with a negative margin (the worst one), or
        NaN-filled when none was found.
      actuation_margin, clearance_margin: the smallest of each family (``inf``
        without obstacles).
      within_limits, singular_inside, contains_targets: the exact box checks.
      targets_reached: (n_t,) some evaluated point's tip lies in target box j.
      n_samples, n_points, n_gradient: configurations evaluated: random samples,
        corners + face centres + centre, gradient-search steps.
      n_violating: random samples, corners and faces with a negative margin.
      status: :class:`pccjax.Status`, ``CERTIFIED`` or ``NOT_CERTIFIED`` (``certified``
        as the one status vocabulary).
      max_force: the largest chamber force [N] any evaluated point needs
        (:class:`pccjax.Margins` ``max_force``; the gradient search's end points
        included, its intermediate steps not).
    """

    certified: bool
    all_feasible: bool
    min_margin: float
    worst_q: np.ndarray
    violating_q: np.ndarray
    actuation_margin: float
    clearance_margin: float
    within_limits: bool
    singular_inside: bool
    contains_targets: bool
    targets_reached: np.ndarray
    n_samples: int
    n_points: int
    n_gradient: int
    n_violating: int
    status: Status = Status.NOT_CERTIFIED
    max_force: float = float("nan")


def singular_point(robot: Robot, box, pad: float = 1e-6):
    """A configuration of the box (its centre, with the theta of the first segment
    whose interval widened by ``pad`` holds a nonzero multiple of pi set to that
    multiple, clipped into the box), or None if :func:`singular_inside` is False."""
    lower, upper = (np.asarray(b, dtype=np.float64) for b in as_box(box, robot))
    n = robot.n_segments
    lo, hi = lower.reshape(n, 3)[:, 1], upper.reshape(n, 3)[:, 1]
    for i in range(n):
        k_lo, k_hi = np.ceil((lo[i] - pad) / np.pi), np.floor((hi[i] + pad) / np.pi)
        for k in range(int(k_lo), int(k_hi) + 1):
            if k != 0:
                q = 0.5 * (lower + upper)
                q[3 * i + 1] = np.clip(k * np.pi, lo[i], hi[i])
                return q
    return None


# --------------------------------------------------------------------------- the phases


class _Tally(NamedTuple):
    """What the evaluations so far found: per family (0 actuation, 1 clearance) the k
    worst values (ascending) and their configurations, the violation count, and the
    per-target reached flags (padded targets, then one always-True column) and the
    largest required force [N]."""

    values: tuple  # ((<=k,), (<=k,)) float64
    points: tuple  # ((<=k, 3n), (<=k, 3n)) float64
    n_violating: int
    reached: np.ndarray
    max_force: float = 0.0

    @classmethod
    def empty(cls, m: int, n_targets: int) -> "_Tally":
        none = np.full((0,), np.inf)
        return cls((none, none.copy()), (np.zeros((0, m)), np.zeros((0, m))), 0,
                   np.zeros((n_targets + 1,), dtype=bool))

    def add(self, families, k: int, n_violating=0, reached=None, force=0.0) -> "_Tally":
        """The tally with the (values, points) of each family merged in (stable: among
        equal values the earlier evaluation stays first)."""
        values, points = [], []
        for f, (v, q) in enumerate(families):
            v, q = np.asarray(v, dtype=np.float64), np.asarray(q, dtype=np.float64)
            allv, allq = np.concatenate([self.values[f], v]), np.concatenate([self.points[f], q])
            order = np.argsort(allv, kind="stable")[:k]
            values.append(allv[order])
            points.append(allq[order])
        reached = self.reached if reached is None else self.reached | np.asarray(reached)
        return _Tally(tuple(values), tuple(points), self.n_violating + int(n_violating), reached,
                      max(self.max_force, float(force)))

    def worst(self, family: int) -> float:
        return float(self.values[family][0]) if self.values[family].size else np.inf


class _Setup(NamedTuple):
    """The validated inputs every phase reads."""

    robot: Robot
    scenario: Scenario  # padded, in the robot's dtype
    key: np.ndarray  # raw (2,) uint32
    lb: np.ndarray  # (3n,) float64
    ub: np.ndarray
    lower: np.ndarray  # (3n,) in the robot's dtype
    upper: np.ndarray
    k: int  # worst points kept per family
    rows: dict  # rows_calls' options: the rows executable's chunk and k, the worst rows wanted, devices
    threads: int  # host threads for the sample calls


def _add(tally: _Tally, k: int, o) -> _Tally:
    """The tally with one rows call's reduction (:class:`pccjax._src.feasibility.point_search.Rows`) merged in."""
    values, points = np.asarray(o.low_values), np.asarray(o.low_points)
    return tally.add([(values[f], points[f]) for f in (0, 1)], k, int(o.n_bad), np.asarray(o.reached_any),
                     float(o.max_force))


def _tally_points(setup: _Setup, tally: _Tally, pts) -> _Tally:
    """Evaluates the fixed points (P, 3n) by the rows executable (one call per block of
    rows, the last one masked)."""
    run, calls = rows_calls(setup.robot, setup.scenario, pts.shape[0], pts=pts, **setup.rows)
    for a in calls:
        tally = _add(tally, setup.k, run(*a))
    return tally


def _tally_samples(setup: _Setup, tally: _Tally, n_samples: int) -> _Tally:
    """Evaluates the fresh uniform samples ``0 .. n_samples - 1`` of the box, a block of
    the rows executable per call (with one CPU device,
    :func:`pccjax._src.common.batching.host_threads` calls at a time from host threads; merged in
    sample order, so the tally does not depend on the thread count or the block size)."""
    if not n_samples:
        return tally
    run, calls = rows_calls(setup.robot, setup.scenario, n_samples, key=setup.key, lo=setup.lower, hi=setup.upper,
                            **setup.rows)

    def call(a):
        return jax.block_until_ready(run(*a))

    threads = max(1, min(setup.threads, len(calls)))
    for c0 in range(0, len(calls), threads):
        for o in thread_map(call, calls[c0:c0 + threads], threads):
            tally = _add(tally, setup.k, o)
    return tally


def _gradient_phase(setup: _Setup, tally: _Tally, n_starts: int, pgd_steps: int, eta) -> tuple[_Tally, int]:
    """The gradient search from the ``n_starts`` worst points of each family (finite
    ones): the tally with its results merged in, and the configurations it evaluated."""
    if not (n_starts and pgd_steps):
        return tally, 0
    starts, families = [], []
    for f in (0, 1):
        ok = np.isfinite(tally.values[f])
        starts.append(tally.points[f][ok][:n_starts])
        families += [f] * int(ok[:n_starts].sum())
    starts = np.concatenate(starts)
    if not starts.shape[0]:
        return tally, 0
    v, q, _ = pgd_search(setup.robot, setup.scenario, setup.lower, setup.upper, starts,
                         np.asarray(families, dtype=np.int32), eta[0], eta[1], pgd_steps)
    fam = np.asarray(families)
    force = np.max(eval_points(setup.robot, setup.scenario, np.asarray(q))[3])  # at the search's end points
    return (tally.add([(v[fam == f], q[fam == f]) for f in (0, 1)], setup.k, force=force),
            starts.shape[0] * (pgd_steps + 1))


def _verdict(setup: _Setup, scenario: Scenario, tally: _Tally, n_samples: int, n_points: int,
             n_gradient: int) -> Certificate:
    """The exact box checks and the :class:`Certificate` of everything evaluated."""
    lb, ub, robot = setup.lb, setup.ub, setup.robot
    act_v, clear_v = tally.worst(0), tally.worst(1)
    f_min = 0 if act_v <= clear_v else 1
    min_m = min(act_v, clear_v)
    worst_q = tally.points[f_min][0] if tally.points[f_min].size else 0.5 * (lb + ub)
    all_feasible = bool(min_m >= 0)
    within = bool(np.all(lb >= np.asarray(scenario.lower)) and np.all(ub <= np.asarray(scenario.upper)))
    sing = singular_inside(robot, (lb, ub))
    qt = np.asarray(scenario.target_configurations, dtype=np.float64)
    contains = bool(np.all((qt >= lb[None, :]) & (qt <= ub[None, :])))
    reached_t = tally.reached[: scenario.n_targets]
    certified = all_feasible and within and not sing and contains and bool(np.all(reached_t))
    return Certificate(
        certified=certified,
        all_feasible=all_feasible,
        min_margin=float(min_m),
        worst_q=np.asarray(worst_q),
        violating_q=worst_q.copy() if min_m < 0 else np.full((lb.size,), np.nan),
        actuation_margin=act_v,
        clearance_margin=clear_v,
        within_limits=within,
        singular_inside=sing,
        contains_targets=contains,
        targets_reached=reached_t,
        n_samples=n_samples,
        n_points=n_points,
        n_gradient=n_gradient,
        n_violating=tally.n_violating,
        status=Status.CERTIFIED if certified else Status.NOT_CERTIFIED,
        max_force=tally.max_force,
    )


# --------------------------------------------------------------------------- driver


class CertifyOptions(NamedTuple):
    """Settings of a box certification (:func:`certify_box`; the final checks of
    :func:`pccjax.grow_box` take one too).

    Attributes:
      n_samples: fresh uniform samples (rounded up to whole blocks of ``block_size``;
        all counted).
      n_starts: gradient-search starts per constraint family (the worst points).
      n_pgd_steps: projected-gradient steps per start.
      eta: first and last step, as fractions of the box's widths.
      corners: evaluate the ``2^(3n)`` corners (default). ``False`` keeps the face
        centres, the centre and the aligned points only (a cheaper check, e.g.
        inside a small search budget; not a certification to rely on alone).
      block_size: the block ``n_samples`` is rounded up to. The samples are evaluated
        by the rows executable, one block of ``BLOCK`` rows per device call whatever
        ``block_size`` is (one compiled shape; memory is flat in ``n_samples``).
      chunk_size: samples per ``vmap`` chunk on each device (default None: the rows
        executable's ``CHUNK``, shared with :func:`pccjax.grow_box`; another value
        compiles an executable of its own; the margins do not depend on it).
    """

    n_samples: int = 10**6
    n_starts: int = 8
    n_pgd_steps: int = 100
    eta: tuple = (0.25, 1e-4)
    corners: bool = True
    block_size: int = 2**16
    chunk_size: int | None = None


def check_certify_options(options, name: str = "options") -> CertifyOptions:
    """``options`` (a :class:`CertifyOptions`, or None for the defaults) validated,
    else a ValueError naming the field."""
    o = options_or_default(options, CertifyOptions, name)
    for field, low in (("n_samples", 0), ("n_starts", 0), ("n_pgd_steps", 0), ("block_size", 1)):
        positive_int(f"{name}.{field}", getattr(o, field), low)
    if o.chunk_size is not None:
        positive_int(f"{name}.chunk_size", o.chunk_size)
    if not isinstance(o.corners, (bool, np.bool_)):
        raise ValueError(f"{name}.corners: expected a bool, got {o.corners!r}")
    try:
        eta0, eta1 = (float(e) for e in o.eta)
    except (TypeError, ValueError):
        raise ValueError(f"{name}.eta: expected two numbers, got {o.eta!r}") from None
    if not (0 < eta1 <= eta0 <= 1):
        raise ValueError(f"{name}.eta: expected 0 < last <= first <= 1, got {o.eta}")
    return o


def certify_box(
    key,
    robot: Robot,
    scenario: Scenario,
    box,
    *,
    options: CertifyOptions | None = None,
    devices=None,
) -> Certificate:
    """Validates a box: corners, face centres, aligned points, samples and a gradient
    search (module docstring).

    Args:
      key: a PRNG key (the samples are independent of those of Alg. 1 and 2 for a
        different key).
      robot, scenario: the robot and the scenario.
      box: a :class:`pccjax.Box`, a ``(lower, upper)`` pair or a result with a
        ``box``; (3n,) each, paper chart.
      options: :class:`CertifyOptions` (default ``CertifyOptions()``).
      devices: devices to shard the samples over (default ``jax.devices()``).

    Returns:
      :class:`Certificate`.
    """
    check_scenario(robot, scenario)
    lb, ub = (np.asarray(b, dtype=np.float64) for b in as_box(box, robot))
    o = check_certify_options(options)
    n_samples, block_size, n_starts, pgd_steps, corners = o.n_samples, o.block_size, o.n_starts, o.n_pgd_steps, o.corners
    chunk_size = CHUNK if o.chunk_size is None else o.chunk_size
    if corners and 3 * robot.n_segments > 18:
        raise ValueError(f"certify_box: 2^(3n) corners are too many for n = {robot.n_segments} segments")
    eta0, eta1 = (float(e) for e in o.eta)
    dtype = np.dtype(jax.dtypes.canonicalize_dtype(robot.dtype))
    k = max(n_starts, 1)
    devs = None if devices is None else tuple(devices)
    setup = _Setup(
        robot=robot, scenario=padded_for_evaluation(jax.tree.map(lambda x: jnp.asarray(x, dtype=dtype), scenario)),
        key=key_data(key), lb=lb, ub=ub, lower=lb.astype(dtype), upper=ub.astype(dtype), k=k,
        rows=dict(chunk=chunk_size, k=max(k, TOP_K), n_low=k, devices=devs),  # one executable for n_starts <= TOP_K
        threads=host_threads(devs),
    )
    m = lb.size
    pts = box_points((lb, ub))
    pts = np.concatenate([pts if corners else pts[2**m:], aligned_points((lb, ub))])
    n_blocks = -(-n_samples // block_size) if n_samples else 0
    tally = _Tally.empty(m, setup.scenario.n_targets)
    tally = _tally_points(setup, tally, pts)
    tally = _tally_samples(setup, tally, n_blocks * block_size)
    tally, n_gradient = _gradient_phase(setup, tally, n_starts, pgd_steps, (eta0, eta1))
    return _verdict(setup, scenario, tally, n_blocks * block_size, pts.shape[0], n_gradient)
