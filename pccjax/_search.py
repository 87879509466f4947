"""Certification of a feasible box, and a box search that grows a box face by face.

:func:`certify_box` validates a box ``I(q_lb, q_ub)`` (design.md section 8, last
erratum: Alg. 2 is probabilistic, so an accepted box can still contain infeasible
configurations). It evaluates the "for all" constraints of problem (19) — the
actuation constraint (eq. 18) and the obstacle clearance of the check points — on

1. ``n_samples`` fresh uniform samples (sample ``j`` is
   ``q_lb + (q_ub - q_lb) * uniform(fold_in(key, j), (3n,))``), in fixed-size device
   blocks (``vmap`` in chunks, sharded over ``jax.devices()`` by
   :func:`pccjax.batched`), reduced on the device, so memory does not grow with
   ``n_samples``;
2. every corner (``2^(3n)``; 512 for three segments), every face centre (``2 * 3n``),
   the centre of the box and the ``2 * 16`` points of :func:`aligned_points` (all
   segments bent in one plane, theta at its upper bound);
3. a projected-gradient search for the worst margin inside the box: from the
   ``n_starts`` worst points of each constraint family (actuation, clearance),
   ``pgd_steps`` steps ``q <- clip(q - eta_k (q_ub - q_lb) * sign(grad m(q)))``
   with ``eta_k`` decreasing geometrically (a scale-free step: the margins mix N m,
   m and rad), where ``m`` is the family's smallest margin and the gradient comes
   from :func:`pccjax._feasible.config_margins` by autodiff.

The limits, the singular angles ``theta = pi, 2 pi`` (alpha is singular there, a set
of measure zero that no sample hits) and the target configurations are checked
exactly on the box's bounds; target boxes are reported as reached if any evaluated
point's tip lies in them.

:func:`grow_box` is the better search of issue 4 (item 4): starting from a feasible
anchor (the scenario's target configurations, an IK solution for each target box, or
a given configuration), it extends one face of the box at a time — the ``2 * 3n``
faces in order of decreasing room to the limits — to the largest extent found by
bisection on that face, testing only the new slab (the other coordinates spanning
the current box) with ``n_slab`` samples. The slabs accepted so far tile the box, so
every part of it was sampled when it was added. Final checks of the whole box (a
small :func:`certify_box`, inside the budget: the anchor box's before the growth,
the grown box's after it) cut off any violation they find, or shrink the box back
towards the anchor box.
"""

from __future__ import annotations

import functools
import itertools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import _threefry
from ._batching import batched, host_jit
from ._feasible import config_margins
from ._kinematics import tip_position
from ._planning import constrained_ik
from ._robot import Robot
from ._scenario import Scenario, bucket_size, padded_for_evaluation

STATUS_FOUND = "found"
STATUS_ANCHOR_INFEASIBLE = "anchor infeasible"
SCHEDULES = ("rounds", "greedy")


# --------------------------------------------------------------------------- kernels


def _point_eval(robot: Robot, scenario: Scenario, q):
    """(actuation min, clearance min, reached (n_t + 1,)) of one configuration.

    The extra always-True reached column keeps the output non-empty without targets
    (``lax.map`` with a batch size fails on zero-size outputs).
    """
    m = config_margins(robot, scenario, q)
    act = jnp.min(m.actuation)
    clear = jnp.min(m.clearance, initial=jnp.inf)
    reached = jnp.concatenate([m.target >= 0, jnp.ones((1,), bool)])
    return act, clear, reached


def _family_min(robot, scenario, q, family: int):
    act, clear, _ = _point_eval(robot, scenario, q)
    return act if family == 0 else clear


_points_jit = jax.jit(jax.vmap(_point_eval, in_axes=(None, None, 0)))


def _eval_points(robot, scenario, qs):
    """:func:`_point_eval` of a few configurations (k, 3n), the rows padded to a
    power of two >= 16 (one executable for any k up to 16): host (act, clear, reached)."""
    k = qs.shape[0]
    pad = max(16, bucket_size(k)) - k
    x = jnp.asarray(qs, dtype=robot.dtype)
    x = jnp.concatenate([x, jnp.repeat(x[-1:], pad, axis=0)]) if pad else x
    return tuple(np.asarray(v)[:k] for v in _points_jit(robot, scenario, x))


@functools.lru_cache(maxsize=32)
def _evaluator(chunk_size: int, devices: tuple | None):
    """Batched ``(robot, scenario, q (B, 3n)) -> (act (B,), clear (B,), reached (B, n_t + 1))``."""
    return batched(_point_eval, in_axes=(None, None, 0), chunk_size=chunk_size, devices=devices)


def _uniform_in_box(key, j, q_lb, q_ub):
    """Sample j of a box: ``jax.random.uniform(jax.random.fold_in(key, j), ...)`` bit for
    bit, by the unrolled Threefry of :mod:`pccjax._threefry` (faster to compile and run)."""
    u = _threefry.uniform(_threefry.fold_in(key, j), q_lb.shape, q_lb.dtype)
    return q_lb + (q_ub - q_lb) * u


def _reduce(act, clear, reached, qs, valid, k: int):
    """Device-side reduction of one block (``valid`` (B,) masks padding): per family
    the k worst values and their configurations, the violation count and the
    per-target reached flags."""
    act, clear = jnp.where(valid, act, jnp.inf), jnp.where(valid, clear, jnp.inf)
    out = []
    for v in (act, clear):
        kk = min(k, v.shape[0])
        neg, idx = jax.lax.top_k(-v, kk)
        out.append((-neg, qs[idx]))
    n_bad = jnp.sum(jnp.minimum(act, clear) < 0)
    return out, n_bad, jnp.any(reached & valid[:, None], axis=0)


@functools.lru_cache(maxsize=32)
def _block_fn(k: int, chunk_size: int, devices: tuple | None):
    """Jitted ``(robot, scenario, qs (B, 3n)) ->`` :func:`_reduce` of the block (one
    compilation per block shape, shared by the samples and the corner/face points)."""
    evaluate = _evaluator(chunk_size, devices)

    @host_jit
    def run(robot, scenario, qs, valid):
        act, clear, reached = evaluate(robot, scenario, qs)
        return _reduce(act, clear, reached, qs, valid, k)

    return run


@functools.partial(jax.jit, static_argnames=("block",))
def _draw(key, q_lb, q_ub, j0, *, block: int):
    """Samples ``j0 .. j0 + block - 1`` of the box: (block, 3n)."""
    j = j0 + jnp.arange(block, dtype=jnp.uint32)
    return jax.vmap(lambda jj: _uniform_in_box(key, jj, q_lb, q_ub))(j)


PGD_STARTS = 2  # starts per call of the gradient search: one executable for every caller


@jax.jit
def _pgd(robot, scenario, q_lb, q_ub, starts, families, eta0, eta1, steps):
    """Projected sign-gradient descent of each start's family margin; returns the best
    (value, configuration) seen along each path and the gradient at the start:
    (S,), (S, 3n), (S, 3n).

    ``steps`` is traced (a while loop), so the slab tests of :func:`grow_box` and the
    searches of :func:`certify_box` share one executable per scenario shape; callers
    pass :data:`PGD_STARTS` starts (see :func:`_pgd_search`). Step k of ``steps``
    moves by ``eta0 (eta1 / eta0)^(k / (steps - 1))`` of the box's widths.
    """
    width = q_ub - q_lb
    span = jnp.maximum(steps - 1, 1).astype(q_lb.dtype)
    value = [functools.partial(_family_min, robot, scenario, family=f) for f in (0, 1)]
    value_grad = [jax.value_and_grad(v) for v in value]

    def one(q0, fam):
        def body(k, carry):
            q, best_v, best_q = carry
            v, g = jax.lax.switch(fam, value_grad, q)
            better = v < best_v
            best_v, best_q = jnp.where(better, v, best_v), jnp.where(better, q, best_q)
            g = jnp.where(jnp.isfinite(g), g, 0.0)
            eta = eta0 * (eta1 / eta0) ** (k.astype(q_lb.dtype) / span)
            q = jnp.clip(q - eta * width * jnp.sign(g), q_lb, q_ub)
            return q, best_v, best_q

        v0, g0 = jax.lax.switch(fam, value_grad, q0)
        q, best_v, best_q = jax.lax.fori_loop(0, steps, body, (q0, v0, q0))
        v_last = jax.lax.switch(fam, value, q)
        better = v_last < best_v
        return jnp.where(better, v_last, best_v), jnp.where(better, q, best_q), g0

    return jax.vmap(one)(starts, families)


def _pgd_search(robot, scenario, q_lb, q_ub, starts, families, eta0, eta1, steps: int):
    """:func:`_pgd` over any number of starts, :data:`PGD_STARTS` per call (the last
    call padded by repeating its last start): host arrays (S,), (S, 3n) and the
    gradients at the starts (S, 3n)."""
    S = starts.shape[0]
    out = []
    for s0 in range(0, S, PGD_STARTS):
        st, fa = starts[s0:s0 + PGD_STARTS], families[s0:s0 + PGD_STARTS]
        pad = PGD_STARTS - st.shape[0]
        if pad:
            st, fa = jnp.concatenate([st, jnp.repeat(st[-1:], pad, 0)]), jnp.concatenate([fa, jnp.repeat(fa[-1:], pad)])
        res = _pgd(robot, scenario, q_lb, q_ub, st, fa, eta0, eta1, steps)
        out.append([np.asarray(r, dtype=np.float64)[:PGD_STARTS - pad] for r in res])
    return tuple(np.concatenate(parts) for parts in zip(*out))


# --------------------------------------------------------------------------- validation


def _check_box(robot: Robot, scenario: Scenario, box, name="box"):
    if not isinstance(box, (tuple, list)) or len(box) != 2:
        raise ValueError(f"{name}: expected a pair (q_lb, q_ub), got {type(box).__name__}")
    m = 3 * robot.n_segments
    if np.shape(scenario.q_lower) != (m,):
        raise ValueError(f"scenario: limits have {np.shape(scenario.q_lower)[0]} entries for a "
                         f"{robot.n_segments}-segment robot (expected {m})")
    lb, ub = (np.asarray(b, dtype=np.float64) for b in box)
    for j, b in enumerate((lb, ub)):
        if b.shape != (m,):
            raise ValueError(f"{name}[{j}]: expected shape ({m},), got {b.shape}")
        if not np.all(np.isfinite(b)):
            raise ValueError(f"{name}[{j}]: contains NaN or inf")
    bad = np.nonzero(lb > ub)[0]
    if bad.size:
        i = int(bad[0])
        raise ValueError(f"{name}: q_lb[{i}] = {lb[i]} is above q_ub[{i}] = {ub[i]}")
    return lb, ub


def _positive_int(name, v, low=1):
    if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < low:
        raise ValueError(f"{name}: must be an int >= {low}, got {v!r}")
    return int(v)


def _key_data(key):
    key = jnp.asarray(key) if not isinstance(key, jax.Array) else key
    if jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        return jax.random.key_data(key)
    return key


def singular_inside(robot: Robot, q_lb, q_ub, pad: float = 1e-6) -> bool:
    """Whether some segment's theta interval of the box, widened by ``pad`` [rad],
    contains a nonzero multiple of pi (alpha is singular there, paper eq. 7)."""
    n = robot.n_segments
    lo = np.asarray(q_lb, dtype=np.float64).reshape(n, 3)[:, 1] - pad
    hi = np.asarray(q_ub, dtype=np.float64).reshape(n, 3)[:, 1] + pad
    k_lo, k_hi = np.ceil(lo / np.pi), np.floor(hi / np.pi)
    return bool(np.any((k_lo <= k_hi) & ~((k_lo == 0) & (k_hi == 0))))


def box_points(q_lb, q_ub):
    """Corners (2^(3n)), face centres (2 * 3n, lower faces first per coordinate) and
    the centre of a box: (2^(3n) + 6n + 1, 3n)."""
    lb, ub = np.asarray(q_lb, dtype=np.float64), np.asarray(q_ub, dtype=np.float64)
    m = lb.size
    bits = np.array(list(itertools.product((0, 1), repeat=m)), dtype=bool)
    corners = np.where(bits, ub[None, :], lb[None, :])
    mid = 0.5 * (lb + ub)
    faces = np.repeat(mid[None, :], 2 * m, axis=0)
    faces[2 * np.arange(m), np.arange(m)] = lb
    faces[2 * np.arange(m) + 1, np.arange(m)] = ub
    return np.concatenate([corners, faces, mid[None, :]], axis=0)


ALIGNED_PHI = 16  # bending directions of :func:`aligned_points`


def aligned_points(q_lb, q_ub, n_phi: int = ALIGNED_PHI):
    """Every segment bent in one common plane: phi_i = 2 pi k / n_phi (clipped to
    each segment's range), theta_i at its upper bound, and all dL_i at their lower or
    all at their upper bound: (2 n_phi, 3n) in the paper chart (rad, rad, m per
    segment), k-major; ``q_lb``, ``q_ub``: (3n,).

    The moment of gravity on the lower segments is largest when the segments bend in
    one plane, and the actuation cone is narrowest between chambers: these points
    are where the actuation margin tends to be smallest, and neither the corners
    (phi at its bounds) nor uniform samples in 3n dimensions hit them (a violation
    of -0.52 N m at phi_i = 7 pi / 4 escaped 2^16 samples in Fig. 7(a)).
    """
    lb, ub = np.asarray(q_lb, dtype=np.float64), np.asarray(q_ub, dtype=np.float64)
    phi = 2 * np.pi * np.arange(n_phi) / n_phi
    pts = np.repeat(ub[None, :], 2 * n_phi, axis=0)
    pts[:, 0::3] = np.clip(np.repeat(phi, 2)[:, None], lb[None, 0::3], ub[None, 0::3])
    pts[0::2, 2::3] = lb[None, 2::3]
    return pts


# --------------------------------------------------------------------------- certification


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


class _Worst:
    """Running k worst (value, configuration) per family on the host."""

    def __init__(self, k, m):
        self.k = k
        self.v = [np.full((0,), np.inf), np.full((0,), np.inf)]
        self.q = [np.zeros((0, m)), np.zeros((0, m))]

    def add(self, fams):
        for f, (v, q) in enumerate(fams):
            v, q = np.asarray(v, dtype=np.float64), np.asarray(q, dtype=np.float64)
            allv, allq = np.concatenate([self.v[f], v]), np.concatenate([self.q[f], q])
            order = np.argsort(allv, kind="stable")[: self.k]
            self.v[f], self.q[f] = allv[order], allq[order]


def certify_box(
    key,
    robot: Robot,
    scenario: Scenario,
    box,
    *,
    n_samples: int = 10**6,
    chunk_size: int = 1024,
    block_size: int = 2**16,
    n_starts: int = 8,
    pgd_steps: int = 100,
    eta: tuple[float, float] = (0.25, 1e-4),
    corners: bool = True,
    devices=None,
) -> Certificate:
    """Validates a box: samples, corners, face centres and a gradient search (module docstring).

    Args:
      key: a PRNG key (the samples are independent of those of Alg. 1 and 2 for a
        different key).
      robot, scenario: the robot and the scenario.
      box: ``(q_lb, q_ub)``, (3n,) each, paper chart.
      n_samples: fresh uniform samples (rounded up to whole blocks; all counted).
      chunk_size: samples per ``vmap`` chunk on each device.
      block_size: samples per device call (one compiled shape; memory is flat in
        ``n_samples``).
      n_starts: gradient-search starts per constraint family (the worst points).
      pgd_steps: projected-gradient steps per start.
      eta: first and last step, as fractions of the box's widths.
      corners: evaluate the ``2^(3n)`` corners (default). ``False`` keeps the face
        centres, the centre and the aligned points only (a cheaper check, e.g.
        inside a small search budget; not a certification to rely on alone).
      devices: devices to shard the samples over (default ``jax.devices()``).

    Returns:
      :class:`Certificate`.
    """
    lb, ub = _check_box(robot, scenario, box)
    n_samples = _positive_int("n_samples", n_samples, 0)
    block_size = _positive_int("block_size", block_size)
    n_starts = _positive_int("n_starts", n_starts, 0)
    pgd_steps = _positive_int("pgd_steps", pgd_steps, 0)
    chunk_size = _positive_int("chunk_size", chunk_size)
    if corners and 3 * robot.n_segments > 18:
        raise ValueError(f"certify_box: 2^(3n) corners are too many for n = {robot.n_segments} segments")
    eta0, eta1 = (float(e) for e in eta)
    if not (0 < eta1 <= eta0 <= 1):
        raise ValueError(f"eta: expected 0 < last <= first <= 1, got {eta}")
    dtype = robot.dtype
    devs = None if devices is None else tuple(devices)
    scen = padded_for_evaluation(jax.tree.map(lambda x: jnp.asarray(x, dtype=dtype), scenario))
    key = _key_data(key)
    m = lb.size
    k = max(n_starts, 1)
    worst = _Worst(k, m)
    n_viol = 0
    reached = np.zeros((scen.n_targets + 1,), dtype=bool)  # padded targets, then the extra column
    q_lb, q_ub = jnp.asarray(lb, dtype=dtype), jnp.asarray(ub, dtype=dtype)

    run = _block_fn(max(k, 16), chunk_size, devs)  # one executable for n_starts <= 16
    pts = box_points(lb, ub)
    pts = np.concatenate([pts if corners else pts[2**m:], aligned_points(lb, ub)])
    for p0 in range(0, pts.shape[0], block_size):  # padded to the block shape: one compilation
        chunk = pts[p0:p0 + block_size]
        pad = block_size - chunk.shape[0]
        padded = np.concatenate([chunk, np.repeat(chunk[-1:], pad, axis=0)]) if pad else chunk
        valid = np.arange(block_size) < chunk.shape[0]
        fams, nv, rch = run(robot, scen, jnp.asarray(padded, dtype=dtype), jnp.asarray(valid))
        worst.add(fams)
        n_viol += int(nv)
        reached |= np.asarray(rch)

    n_blocks = -(-n_samples // block_size) if n_samples else 0
    all_valid = jnp.ones((block_size,), bool)
    for b in range(n_blocks):
        qs = _draw(key, q_lb, q_ub, jnp.asarray(b * block_size, dtype=jnp.uint32), block=block_size)
        fams, nv, rch = run(robot, scen, qs, all_valid)
        worst.add(fams)
        n_viol += int(nv)
        reached |= np.asarray(rch)

    n_grad = 0
    if n_starts and pgd_steps:
        starts, families = [], []
        for f in (0, 1):
            ok = np.isfinite(worst.v[f])
            starts.append(worst.q[f][ok][:n_starts])
            families += [f] * int(ok[:n_starts].sum())
        starts = np.concatenate(starts)
        if starts.shape[0]:
            v, q, _ = _pgd_search(robot, scen, q_lb, q_ub, jnp.asarray(starts, dtype=dtype),
                                  jnp.asarray(families, dtype=jnp.int32), eta0, eta1, pgd_steps)
            n_grad = starts.shape[0] * (pgd_steps + 1)
            fam = np.asarray(families)
            worst.add([(v[fam == f], q[fam == f]) for f in (0, 1)])

    act_v, clear_v = float(worst.v[0][0]) if worst.v[0].size else np.inf, float(worst.v[1][0]) if worst.v[1].size else np.inf
    f_min = 0 if act_v <= clear_v else 1
    min_m = min(act_v, clear_v)
    worst_q = worst.q[f_min][0] if worst.q[f_min].size else 0.5 * (lb + ub)
    all_feasible = bool(min_m >= 0)
    within = bool(np.all(lb >= np.asarray(scenario.q_lower)) and np.all(ub <= np.asarray(scenario.q_upper)))
    sing = singular_inside(robot, lb, ub)
    qt = np.asarray(scenario.target_configurations, dtype=np.float64)
    contains = bool(np.all((qt >= lb[None, :]) & (qt <= ub[None, :])))
    reached_t = reached[: scenario.n_targets]
    certified = all_feasible and within and not sing and contains and bool(np.all(reached_t))
    violating = worst_q.copy() if min_m < 0 else np.full((m,), np.nan)
    return Certificate(
        certified=certified,
        all_feasible=all_feasible,
        min_margin=float(min_m),
        worst_q=np.asarray(worst_q),
        violating_q=violating,
        actuation_margin=act_v,
        clearance_margin=clear_v,
        within_limits=within,
        singular_inside=sing,
        contains_targets=contains,
        targets_reached=reached_t,
        n_samples=n_blocks * block_size,
        n_points=pts.shape[0],
        n_gradient=n_grad,
        n_violating=n_viol,
    )


# --------------------------------------------------------------------------- growing a box


class GrowResult(NamedTuple):
    """Result of :func:`grow_box`; the fields of :class:`pccjax._feasible.BoxResult`
    (``q_lb, q_ub, objective, n_checked, n_accepted, status, n_evaluated``) plus the
    anchor box.

    Attributes:
      q_lb, q_ub: (3n,) the grown box (NaN-filled if the anchor box is infeasible).
      objective: ``1/2 ||q_ub - q_lb||^2`` (``-inf`` when no box).
      n_checked: slab tests run (candidate extensions checked).
      n_accepted: slab tests passed.
      status: ``"found"`` or ``"anchor infeasible"``.
      n_evaluated: configurations evaluated (the checks used, the budget's unit).
      anchor_lb, anchor_ub: (3n,) the starting box (hull of the anchors).
      n_repairs: shrinks made by the final check (cuts and bisection steps).
    """

    q_lb: np.ndarray
    q_ub: np.ndarray
    objective: float
    n_checked: int
    n_accepted: int
    status: str
    n_evaluated: int
    anchor_lb: np.ndarray
    anchor_ub: np.ndarray
    n_repairs: int


def _aligned_sample(q, lo, hi):
    """The configuration ``q`` (3n,) of a box ``[lo, hi]`` moved onto the set that
    :func:`aligned_points` probes on a grid: every segment bent in one plane at its
    largest angle, towards a diagonal between chambers, ``phi_i = pi / 4 + k pi / 2``
    (``k`` from ``q``'s first ``phi``, its position in its range; clipped to each
    segment's range), ``theta_i`` at its upper bound, and every ``dL_i`` at its lower
    or every one at its upper bound (by ``q``'s first ``theta``). The actuation cone
    ``|tau_x| + |tau_y| <= -Delta tau_z`` (eq. 16) is narrowest along the diagonals,
    and the moment of gravity largest when the segments bend in one plane."""
    w0, w1 = hi[0] - lo[0], hi[1] - lo[1]
    u = jnp.where(w0 > 0, (q[0] - lo[0]) / jnp.where(w0 > 0, w0, 1.0), 0.0)
    phi = jnp.clip(jnp.pi / 4 + (jnp.pi / 2) * jnp.minimum(jnp.floor(4 * u), 3), lo[0::3], hi[0::3])
    upper = (q[1] - lo[1]) >= 0.5 * w1
    return q.at[0::3].set(phi).at[1::3].set(hi[1::3]).at[2::3].set(jnp.where(upper, hi[2::3], lo[2::3]))


@functools.partial(jax.jit, static_argnames=("n",))
def _slab_samples(robot, scenario, key, lo, hi, *, n: int):
    """n samples of a box: (worst margin, where, the worst sample of each family
    (2, 3n), reached (n_t,)). The first ``n - n // 4`` are uniform, the last
    ``n // 4`` uniform samples moved onto the aligned set (:func:`_aligned_sample`),
    which uniform samples in 3n dimensions rarely come near."""
    j = jnp.arange(n, dtype=jnp.uint32)
    qs = jax.vmap(lambda jj: _uniform_in_box(key, jj, lo, hi))(j)
    n_aligned = n // 4
    if n_aligned:
        tail = jax.vmap(lambda q: _aligned_sample(q, lo, hi))(qs[n - n_aligned:])
        qs = jnp.concatenate([qs[: n - n_aligned], tail])
    act, clear, reached = jax.vmap(lambda q: _point_eval(robot, scenario, q))(qs)
    worst = jnp.minimum(act, clear)
    i = jnp.argmin(worst)
    starts = jnp.stack([qs[jnp.argmin(act)], qs[jnp.argmin(clear)]])
    return worst[i], qs[i], starts, jnp.any(reached, axis=0)[:-1]


def _slab_test(robot, scenario, key, lo, hi, n: int, pgd_steps: int):
    """Test of a box by n uniform samples, then ``pgd_steps`` projected-gradient steps
    from the worst sample of each constraint family: (worst margin, where, reached
    (n_t,)) as host values."""
    w, q, starts, reached = _slab_samples(robot, scenario, key, lo, hi, n=n)
    w, q = float(w), np.asarray(q, dtype=np.float64)
    if pgd_steps:
        v, qp, _ = _pgd_search(robot, scenario, lo, hi, starts, jnp.array([0, 1], dtype=jnp.int32), 0.5, 1e-3,
                               pgd_steps)  # one start per family
        k = int(np.argmin(v))
        if v[k] < w:
            w, q = float(v[k]), qp[k]
    return w, q, np.asarray(reached)


_tips_jit = jax.jit(jax.vmap(tip_position, in_axes=(None, 0)))


def _ik_candidates(robot, scenario, key, t, bases, n_starts):
    """IK solutions (inside the limits) with the tip at target box t's centre, from
    starts near the base anchors (theta nudged off 0, where the paper chart is
    singular; the straight segments bent towards the target, the best of 8
    directions phi) and random ones: (k, 3n), only those that reached it."""
    lo, hi = np.asarray(scenario.q_lower, dtype=np.float64), np.asarray(scenario.q_upper, dtype=np.float64)
    m = lo.size
    box = np.asarray(scenario.targets[t], dtype=np.float64)
    x = 0.5 * (box[0] + box[1])
    u = np.asarray(jax.random.uniform(jax.random.fold_in(key, t), (n_starts, m), dtype=jnp.float64))
    q0 = lo[None, :] + (hi - lo)[None, :] * (0.1 + 0.8 * u)  # away from theta = 0 and the limits
    nudge = np.tile([0.0, 0.05, 0.0], m // 3)
    for j, b in enumerate(bases[: n_starts // 2]):
        c = np.repeat(np.clip(b + nudge, lo, hi)[None, :], 8, axis=0)
        straight = np.abs(b[1::3]) < 1e-9
        c[:, 0::3] = np.where(straight[None, :], np.clip(np.arange(8)[:, None] * (np.pi / 4), lo[0::3], hi[0::3]),
                              c[:, 0::3])
        tips = np.asarray(_tips_jit(robot, jnp.asarray(c, dtype=robot.dtype)))
        q0[j] = c[np.argmin(np.sum((tips - x) ** 2, axis=1))]
    res = constrained_ik(robot, (lo, hi), np.repeat(x[None, :], n_starts, axis=0), q0, steps=60, tol=1e-6)
    return np.asarray(res.q, dtype=np.float64)[np.asarray(res.reached)]


def grow_box(
    key,
    robot: Robot,
    scenario: Scenario,
    anchor=None,
    *,
    n_check_budget: int = 20000,
    n_slab: int = 64,
    n_pgd: int = 24,
    n_bisect: int = 6,
    n_final: int = 2048,
    final_starts: int = 8,
    final_pgd_steps: int = 100,
    schedule: str = "rounds",
    max_repairs: int = 8,
    n_shrink: int = 4,
    final_reserve: int = 4,
    n_ik_starts: int = 16,
    max_hull_tests: int = 4,
    final_corners: bool = True,
) -> GrowResult:
    """A large feasible box grown from a feasible anchor, face by face (module docstring).

    The anchor box is the bounding box of ``anchor`` (if given), the scenario's
    target configurations and, for each target box, an IK solution reaching its centre
    (:func:`pccjax._planning.constrained_ik` from ``n_ik_starts`` starts, the IK itself
    not counted as checks), feasible and with the smallest hull with the other anchors
    that passes a test. The anchor box must pass a test of ``n_slab`` samples.
    Then the faces grow (``schedule``). ``"rounds"`` (default): in rounds over the
    faces (in order of decreasing room to the limits), each face tries a step of its
    own size, first half its room; a passed step is kept, a failed one halves that
    face's step, until every step is below ``2^-n_bisect`` of the face's initial room
    or the budget is spent — every face grows a little before any grows a lot, which
    keeps the box from being spent on the first faces (e.g. a full phi range at a
    single dL). ``"greedy"``: each face in turn is pushed to its largest extent, the
    whole room first, then ``n_bisect`` bisection steps. Each test draws ``n_slab``
    samples in the new slab only, then runs ``n_pgd`` projected-gradient steps from
    the worst sample of each constraint family, and passes when every margin seen is
    >= 0 (actuation and clearance).

    Final checks (``n_final > 0``): a :func:`certify_box` of the box with ``n_final``
    samples, its corners, face centres and aligned points, and ``final_starts``
    gradient searches per family of ``final_pgd_steps`` steps. The anchor box gets one before the growth
    (failing it gives ``"anchor infeasible"``); the growth stops while the budget
    still pays for ``final_reserve`` more. Then the grown box is checked; a violation
    found is cut off by moving the face across which the margin improves fastest
    (never into the anchor box) past the violating configuration, by 10 % of the
    box's width, and the box checked again (at most ``max_repairs`` cuts, while more
    than ``min(n_shrink, 2)`` final checks remain affordable); if the cuts do not
    clear it, the box is shrunk towards the anchor box (at most ``n_shrink``
    bisection steps on the segment between them) to the largest one whose final
    check passes. Every evaluation — IK candidates, slab tests and
    final checks — counts against ``n_check_budget``, and no test or check starts
    that the budget cannot pay for, so ``n_evaluated <= n_check_budget``; when it is
    spent the last box that passed a final check is returned (at worst the anchor
    box). A ``"found"`` box has passed its final check.

    Args:
      key: a PRNG key.
      robot, scenario: the robot and the scenario.
      anchor: optional (3n,) feasible configuration the box must contain.
      n_check_budget: configurations the search may evaluate, final checks included
        (must pay for ``1 + final_reserve`` final checks).
      n_slab: samples per slab test (static shape).
      n_bisect: bisection steps per face (``"greedy"``); the smallest step is
        ``2^-n_bisect`` of the face's room (``"rounds"``).
      schedule: ``"rounds"`` or ``"greedy"`` (above).
      n_final: samples of each final check of the whole box (0 to skip the final
        checks: the box then only passed its slab tests).
      final_starts, final_pgd_steps: the final checks' gradient search.
      final_corners: whether the final checks evaluate the ``2^(3n)`` corners
        (:func:`certify_box`'s ``corners``; ``False`` for budgets that cannot pay
        for them: 512 configurations per check for three segments).
      max_repairs: most cuts made by the final check (before the bisection towards the anchor box).
      n_shrink: bisection steps towards the anchor box when the cuts did not clear it.
      final_reserve: final checks of the grown box the growth leaves budget for.
      n_ik_starts: IK starts per target box.
      max_hull_tests: feasible IK solutions tried per target box (smallest hull with
        the other anchors first; the first whose hull passes a test is kept).

    Returns:
      :class:`GrowResult` (``n_evaluated`` counts every evaluated configuration).
    """
    if schedule not in SCHEDULES:
        raise ValueError(f"schedule: must be one of {SCHEDULES}, got {schedule!r}")
    n_check_budget = _positive_int("n_check_budget", n_check_budget)
    n_slab = _positive_int("n_slab", n_slab)
    n_pgd = _positive_int("n_pgd", n_pgd, 0)
    n_bisect = _positive_int("n_bisect", n_bisect, 0)
    n_final = _positive_int("n_final", n_final, 0)
    max_repairs = _positive_int("max_repairs", max_repairs, 0)
    n_shrink = _positive_int("n_shrink", n_shrink, 0)
    final_reserve = _positive_int("final_reserve", final_reserve, 1)
    final_starts = _positive_int("final_starts", final_starts, 0)
    final_pgd_steps = _positive_int("final_pgd_steps", final_pgd_steps, 0)
    n_ik_starts = _positive_int("n_ik_starts", n_ik_starts)
    m = 3 * robot.n_segments
    # most configurations one final check evaluates (certify_box's counts)
    n_points = (2**m if final_corners else 0) + 2 * m + 1 + 2 * ALIGNED_PHI  # box_points and aligned_points
    final_cost = n_final + n_points + 2 * final_starts * (final_pgd_steps + 1) if n_final else 0
    test_cost = n_slab + 2 * n_pgd
    n_t = scenario.n_targets
    # the anchors' cost: IK candidates and hull tests per target box, the anchor points, the anchor box
    anchor_cost = (n_t * (n_ik_starts + max_hull_tests * test_cost) + (anchor is not None)
                   + scenario.n_target_configurations + n_t + test_cost)
    need = anchor_cost + (1 + final_reserve) * final_cost
    if n_check_budget < need:
        raise ValueError(f"n_check_budget: {n_check_budget} does not pay for the anchor box ({anchor_cost} "
                         f"configurations at most) and 1 + final_reserve = {1 + final_reserve} final checks of "
                         f"{final_cost} (n_final + 2^(3n) corners + face centres + aligned points + gradient "
                         f"steps): {need} in all; "
                         f"raise it or lower n_final, final_starts or final_pgd_steps")
    lo, hi = _check_box(robot, scenario, (scenario.q_lower, scenario.q_upper), "scenario limits")
    dtype = robot.dtype
    scen = padded_for_evaluation(jax.tree.map(lambda x: jnp.asarray(x, dtype=dtype), scenario))
    key = _key_data(key)
    anchors = []
    if anchor is not None:
        a = np.asarray(anchor, dtype=np.float64)
        if a.shape != (m,) or not np.all(np.isfinite(a)):
            raise ValueError(f"anchor: expected a finite (3n,) = ({m},) configuration, got shape {a.shape}")
        if np.any(a < lo) or np.any(a > hi):
            raise ValueError("anchor: must lie inside the scenario's limits")
        anchors.append(a)
    anchors += list(np.asarray(scenario.target_configurations, dtype=np.float64))
    if not anchors and not n_t:
        raise ValueError("grow_box: needs an anchor, a target configuration or a target box")
    counter = itertools.count()
    n_eval = n_tests = n_pass = 0

    def test(t_lo, t_hi):
        nonlocal n_eval, n_tests, n_pass
        k = jax.random.fold_in(key, next(counter))
        w, q, rch = _slab_test(robot, scen, k, jnp.asarray(t_lo, dtype=dtype), jnp.asarray(t_hi, dtype=dtype),
                               n_slab, n_pgd)
        n_eval += test_cost
        n_tests += 1
        ok = w >= 0
        n_pass += ok
        return ok, w, q, rch[:n_t]

    # for each target box, a feasible IK solution whose hull with the anchors so far
    # passes a slab test (all these evaluations are counted)
    ik_key = jax.random.fold_in(key, 2**31 - 1)
    for t in range(n_t):
        cands = _ik_candidates(robot, scenario, ik_key, t, anchors, n_ik_starts)
        if not cands.shape[0]:
            continue
        act, clear, _ = _eval_points(robot, scen, cands)
        n_eval += cands.shape[0]
        cands = cands[np.minimum(act, clear) >= 0]
        # smallest hull with the anchors so far first; the first hull that passes is kept
        base = np.stack(anchors) if anchors else cands[:1]
        size = [np.sum((np.maximum(base.max(0), q) - np.minimum(base.min(0), q)) ** 2) for q in cands]
        for i in np.argsort(size)[:max_hull_tests]:
            H = np.concatenate([base, cands[i][None, :]])
            ok, *_ = test(H.min(axis=0), H.max(axis=0))
            if ok:
                anchors.append(cands[i])
                break
    if not anchors:
        nan = np.full((m,), np.nan)
        return GrowResult(nan, nan.copy(), -np.inf, n_tests, n_pass, STATUS_ANCHOR_INFEASIBLE, n_eval, nan, nan, 0)
    A = np.stack(anchors)
    a_lb, a_ub = np.clip(A.min(axis=0), lo, hi), np.clip(A.max(axis=0), lo, hi)
    # the anchors themselves, then the anchor box
    act, clear, rch = _eval_points(robot, scen, A)
    n_eval += A.shape[0]
    anchors_ok = bool(np.all(np.minimum(act, clear) >= 0))
    reached = rch[:, :n_t].any(axis=0)
    ok_box, _, _, rch_box = test(a_lb, a_ub)
    ok_box = anchors_ok and ok_box and np.all(reached | rch_box)

    def final_check(b_lb, b_ub):
        nonlocal n_eval
        c = certify_box(jax.random.fold_in(key, next(counter)), robot, scenario, (b_lb, b_ub), n_samples=n_final,
                        block_size=n_final, n_starts=final_starts, pgd_steps=final_pgd_steps,
                        corners=final_corners)
        n_eval += c.n_samples + c.n_points + c.n_gradient
        return c

    if ok_box and n_final:
        ok_box = final_check(a_lb, a_ub).all_feasible
    if not ok_box:
        nan = np.full((m,), np.nan)
        return GrowResult(nan, nan.copy(), -np.inf, n_tests, n_pass, STATUS_ANCHOR_INFEASIBLE, n_eval, a_lb, a_ub, 0)
    grow_limit = n_check_budget - final_reserve * final_cost  # what the growth may spend
    can_test = lambda: n_eval + test_cost <= grow_limit  # noqa: E731

    lb, ub = a_lb.copy(), a_ub.copy()
    faces = [(i, side) for i in range(m) for side in (0, 1)]
    room = lambda f: (lb[f[0]] - lo[f[0]]) if f[1] == 0 else (hi[f[0]] - ub[f[0]])
    faces.sort(key=lambda f: -room(f))

    def slab_box(i, side, d):
        s_lo, s_hi = lb.copy(), ub.copy()
        if side == 0:
            s_lo[i], s_hi[i] = lb[i] - d, lb[i]
        else:
            s_lo[i], s_hi[i] = ub[i], ub[i] + d
        return s_lo, s_hi

    def extend(i, side, d):
        if side == 0:
            lb[i] = max(lo[i], lb[i] - d)
        else:
            ub[i] = min(hi[i], ub[i] + d)

    if schedule == "greedy":
        for i, side in faces:
            r = room((i, side))
            if r <= 0:
                continue
            if not can_test():
                break
            good, bad = 0.0, r
            ok, *_ = test(*slab_box(i, side, r))
            if ok:
                good = r
            else:
                for _ in range(n_bisect):
                    if not can_test():
                        break
                    mid = 0.5 * (good + bad)
                    ok, *_ = test(*slab_box(i, side, mid))
                    if ok:
                        good = mid
                    else:
                        bad = mid
            if good > 0:
                extend(i, side, good)
    else:  # "rounds": every face in turn tries a step; a failed step halves that face's step
        step = {f: 0.5 * room(f) for f in faces}
        floor = {f: room(f) * 2.0**-n_bisect for f in faces}
        while can_test():
            live = [f for f in faces if room(f) > 0 and step[f] >= floor[f] and step[f] > 0]
            if not live:
                break
            for f in live:
                if not can_test():
                    break
                d = min(step[f], room(f))
                ok, *_ = test(*slab_box(f[0], f[1], d))
                if ok:
                    extend(f[0], f[1], d)
                else:
                    step[f] = 0.5 * d

    n_repairs = 0
    if n_final:
        checks_left = lambda: (n_check_budget - n_eval) // final_cost  # noqa: E731
        keep = min(n_shrink, 2)  # checks kept for the bisection

        def graded_check(b_lb, b_ub):
            c = final_check(b_lb, b_ub)
            return c, None if c.all_feasible else c.violating_q

        # the reserve pays for the first check
        lb, ub, c, n_repairs = _cut_violations(robot, scen, lb, ub, a_lb, a_ub, graded_check, graded_check(lb, ub),
                                               max_repairs, lambda: checks_left() > keep)
        if not c.all_feasible:
            # the largest box on the segment from the anchor box (t = 0, passed its
            # final check) to this one that passes (bisection while the budget lasts)
            g_lb, g_ub = lb, ub

            def toward_anchor(t):
                return a_lb + t * (g_lb - a_lb), a_ub + t * (g_ub - a_ub)

            good, bad = 0.0, 1.0
            for _ in range(n_shrink):
                if checks_left() < 1:
                    break
                t = 0.5 * (good + bad)
                if final_check(*toward_anchor(t)).all_feasible:
                    good = t
                else:
                    bad = t
                n_repairs += 1
            lb, ub = toward_anchor(good)
    d = ub - lb
    return GrowResult(lb, ub, float(0.5 * d @ d), n_tests, n_pass, STATUS_FOUND, n_eval, a_lb, a_ub, n_repairs)


def _cut_violations(robot, scenario, lb, ub, a_lb, a_ub, check, first, max_cuts: int, can_check=lambda: True):
    """Cuts the violating configuration a check found out of the box ``[lb, ub]``
    (:func:`_cut`, never into the anchor box ``[a_lb, a_ub]``) and checks again, at
    most ``max_cuts`` times and while ``can_check()``.

    ``check(lb, ub) -> (result, violating configuration (3n,) or None)``; ``first`` is
    its value on ``[lb, ub]`` (padded ``scenario``). Returns ``(lb, ub, result, cuts)``
    of the last box checked."""
    result, q = first
    cuts = 0
    while q is not None and cuts < max_cuts and can_check():
        lb, ub = _cut(robot, scenario, lb, ub, a_lb, a_ub, q)
        cuts += 1
        result, q = check(lb, ub)
    return lb, ub, result, cuts


def _cut(robot, scenario, lb, ub, a_lb, a_ub, q, frac=0.1):
    """Moves one face to exclude the violating q, never into the anchor box [a_lb, a_ub]:
    the face across which the margin improves fastest (largest ``|dm/dq_i| (ub_i - lb_i)``;
    the lower face if the margin grows with q_i, else the upper one), to ``q_i`` plus
    ``frac`` of the width."""
    act, clear, _ = _eval_points(robot, scenario, q[None, :])
    fam = 0 if act[0] <= clear[0] else 1  # the smaller family margin's gradient at q
    dtype = robot.dtype
    g = _pgd_search(robot, scenario, jnp.asarray(lb, dtype=dtype), jnp.asarray(ub, dtype=dtype),
                    jnp.asarray(q[None, :], dtype=dtype), jnp.array([fam], dtype=jnp.int32), 0.5, 1e-3, 0)[2][0]
    w = ub - lb
    order = np.argsort(-np.abs(g) * w)
    for i in order:
        if g[i] == 0 or w[i] == 0:
            break
        nl, nu = lb.copy(), ub.copy()
        if g[i] > 0 and q[i] < a_lb[i]:  # larger q_i is better: raise the lower face
            nl[i] = min(a_lb[i], q[i] + frac * w[i])
            return nl, nu
        if g[i] < 0 and q[i] > a_ub[i]:
            nu[i] = max(a_ub[i], q[i] - frac * w[i])
            return nl, nu
    return 0.5 * (lb + a_lb), 0.5 * (ub + a_ub)  # no such face: shrink towards the anchors
