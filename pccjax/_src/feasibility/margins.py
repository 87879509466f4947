"""Constraint margins of one configuration (paper eq. 18, 19): the per-configuration
kernel behind every feasibility verdict.

``config_margins(robot, scenario, q)`` returns the :class:`Margins` of ``q`` (3n,)
(paper chart): ``actuation`` (n,) the admissible margin [N m]
(:func:`pccjax.admissible_margin`) of the steady-state wrench ``alpha^-1 (K q + G)``
of every segment, ``clearance`` (n_obs + n_sph, 2n) the signed distance [m] of every
check point (middle and end of each segment) outside every obstacle box then sphere,
``target`` (n_t,) the signed depth [m] of the tip inside every target box, and
``limits`` (3n,) ``min(q - lower, upper - q)``; every margin is >= 0 where its
constraint holds. :func:`is_feasible` / :func:`min_margin` reduce the actuation,
clearance and limit margins (not the target ones: a target is reached by *some*
configuration of a box) over trailing axes, so they also take batched margins.

Body clearance (``scenario.clearance == "body"``, docs/feasibility.md §6): instead of
the check points, ``clearance`` is (n_obs + n_sph, n), per obstacle and segment the
certified bound ``min_j sd(p_j) - ds / 2 - r`` of the tube of radius ``r =
robot.radius`` around the arc, from ``body_points`` backbone points ``p_j`` evenly
spaced by ``ds = L / (body_points - 1)`` (:func:`body_clearance`). A bound >= 0
proves the whole segment clear; the bound is exact to ``ds / 2``.

Forces and the singular band: ``max_force`` (n,) is the chamber force [N] each
segment's steady state needs (:func:`pccjax.required_force`: the smallest bound under
which its wrench is producible; ``inf`` where none is). Near theta = pi, 2 pi it grows
like ``1 / |sin theta|``. Feasibility uses the robot's ``force_bound`` where finite and the
scenario's ``singular_force`` (safety value, default 1e4 N) where it is unbounded:
the *band* of a segment is where its need exceeds that bound. Outside the band the
actuation margin is :func:`pccjax.admissible_margin` at that bound; inside it is
evaluated on the wrench scaled back to the band's edge, so it is continuous across
the edge, negative inside, ``-Delta F`` at theta = pi, 2 pi exactly, and no inf or NaN
enters values or gradients.

One kernel, :func:`margins`, serves every verdict: the single configuration
(:func:`config_margins`), the batched checks of Alg. 1 and 2, and the gradient
searches; it is built from the segment closed forms and the chain of frames of the
dynamics (:mod:`pccjax._src.model.segment`, :mod:`pccjax._src.model.chain`).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from pccjax._src.model import chain as _chain
from pccjax._src.actuation.allocation import force_needed, margin_at_bound
from pccjax._src.actuation.tendon_allocation import max_margin_tensions
from pccjax._src.actuation.tendons import tendon_jacobian
from pccjax._src.model.charts import to_curvature
from pccjax._src.model.dynamics import stiffness_diag
from pccjax._src.model.robot import Robot
from pccjax._src.feasibility.scenario import Scenario, padded_for_evaluation, unpadded
from pccjax._src.model.segment import alpha_inv_numerator, arc_coordinates

VARIANTS = ("curvature", "paper")


class Margins(NamedTuple):
    """Constraint margins of one configuration (>= 0 where the constraint holds).

    Attributes:
      actuation: (n,) admissible margin of the steady-state wrench (eq. 18) per
        segment [N m], at the robot's force bound (the scenario's ``singular_force``
        where unbounded); negative in the singular band.
      clearance: ``"points"`` mode: (n_obs + n_sph, 2n) signed distance [m] of each
        check point ``[mid_1, end_1, mid_2, ...]`` outside each obstacle (boxes
        first, then spheres): positive outside, negative inside (exact Euclidean
        signed distance). ``"body"`` mode: (n_obs + n_sph, n), the certified lower
        bound on the clearance of each segment's tube (:func:`body_clearance`).
      target: (n_t,) signed depth [m] of the tip inside each target box: positive
        inside, negative outside (minus the signed distance).
      limits: (3n,) ``min(q - lower, upper - q)`` [rad or m].
      max_force: (n,) the chamber force [N] each segment's steady state needs
        (:func:`pccjax.required_force`); ``inf`` where no force bound produces its
        wrench (outside the cone of unbounded chambers) or ``sin(theta)`` is exactly 0.
      tensions: (m,) the tendon tensions [N] at which ``actuation`` and ``max_force``
        are evaluated: those that maximize the smallest actuation margin (within the
        tension bounds, ``singular_force`` where unbounded; docs/tendons.md §7); (0,)
        without tendons.
    """

    actuation: jax.Array
    clearance: jax.Array
    target: jax.Array
    limits: jax.Array
    max_force: jax.Array
    tensions: jax.Array


def check_scenario(robot: Robot, scenario: Scenario):
    m = jnp.shape(scenario.lower)[0]
    if m != 3 * robot.n_segments:
        raise ValueError(
            f"scenario: limits have {m} entries for a {robot.n_segments}-segment robot "
            f"(expected {3 * robot.n_segments})"
        )


def safe_norm(x, axis=-1):
    """Euclidean norm with finite gradients at 0 (double where)."""
    sq = jnp.sum(x * x, axis=axis)
    pos = sq > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, sq, 1.0)), 0.0)


def box_signed_distance(p, box):
    """Exact signed distance of points to an axis-aligned box.

    Args:
      p: (..., 3) points [m].
      box: (2, 3) min and max corners [m].

    Returns:
      (...,): the Euclidean distance to the box outside it, minus the distance to
      its boundary inside it [m]; ``+inf`` for an empty box (min > max on some
      axis). Finite gradients everywhere (zero for an empty box).
    """
    p = jnp.asarray(p)
    box = jnp.asarray(box)
    shape = (1,) * (p.ndim - 1) + (3,)
    # an empty box (min > max on some axis: the inert padding of padded_for_evaluation)
    # is at +inf; evaluated on a stand-in box so that no inf enters the gradients
    empty = jnp.any(box[0] > box[1])
    safe = jnp.where(empty, jnp.zeros_like(box), box)
    lo, hi = safe[0].reshape(shape), safe[1].reshape(shape)
    d = jnp.maximum(lo - p, p - hi)  # per axis: > 0 outside that slab
    outside = safe_norm(jnp.maximum(d, 0.0))
    inside = jnp.minimum(jnp.max(d, axis=-1), 0.0)
    return jnp.where(empty, jnp.asarray(jnp.inf, outside.dtype), outside + inside)


def clearance(scenario: Scenario, pts):
    """(n_obs + n_sph, P) signed distances of points pts (P, 3)."""
    boxes = jax.vmap(lambda b: box_signed_distance(pts, b))(scenario.obstacles)  # (n_obs, P)
    spheres = safe_norm(pts[None, :, :] - scenario.sphere_centers[:, None, :]) - scenario.sphere_radii[:, None]
    return jnp.concatenate([boxes, spheres], axis=0)


def effective_bound(robot: Robot, singular_force: float):
    """(n,) the force bound [N] feasibility uses: ``force_bound`` where finite, the
    scenario's safety value ``singular_force`` where unbounded."""
    fb = jnp.asarray(robot.force_bound)
    return jnp.where(jnp.isfinite(fb), fb, jnp.asarray(singular_force, fb.dtype))


def _cone(actuation: str, delta, v):
    tz = v[:, 2] if actuation == "pressure" else -v[:, 2]
    return delta * tz - jnp.abs(v[:, 0]) - jnp.abs(v[:, 1])


def banded_actuation(robot: Robot, w_num, S, singular_force: float, wrench):
    """Actuation margins (n,) [N m] and required forces (n,) [N] of the wrenches
    ``w = w_num / S`` (``w_num`` (n, 3) finite, ``S`` (n,) = sin(theta)/theta).

    ``wrench(band)`` returns the (n, 3) wrenches, evaluated at a stand-in where the
    bool (n,) ``band`` is set (there ``S`` may vanish). The band test uses the
    homogeneity of :func:`pccjax.required_force` and never divides by ``S``:
    ``required_force(sign(S) w_num) >= F |S|``.
    """
    D = jnp.asarray(robot.delta)
    F = effective_bound(robot, singular_force)
    v = jnp.where(S < 0, -1.0, 1.0)[:, None] * w_num  # = |S| w
    aS = jnp.abs(S)
    Fv = force_needed(robot.actuation, D, v)  # = |S| required_force(w)
    band = Fv >= F * aS
    w = wrench(band)
    outside = margin_at_bound(robot.actuation, D, F, w)
    # inside: the margin at c w, c = F |S| / Fv, whose need is exactly F, minus D F (1 - c)
    pos = Fv > 0
    Fv_safe = jnp.where(pos, Fv, 1.0)
    c = jnp.where(pos, F * aS / Fv_safe, 0.0)
    inside = jnp.where(pos, jnp.minimum(F * _cone(robot.actuation, D, v) / Fv_safe, 0.0), 0.0) - D * F * (1.0 - c)
    has_S = aS > 0
    force_in = jnp.where(has_S, Fv / jnp.where(has_S, aS, 1.0), jnp.inf)
    force_out = force_needed(robot.actuation, D, w)
    # outside the cone no force bound produces the wrench: it needs an infinite force
    producible = jnp.where(band, _cone(robot.actuation, D, v), _cone(robot.actuation, D, w)) >= 0
    force = jnp.where(producible, jnp.where(band, force_in, force_out), jnp.inf)
    return jnp.where(band, inside, outside), force


def actuation_margin(robot: Robot, q, x, tau, variant: str, singular_force: float):
    """Actuation margins (n,), required forces (n,) and tendon tensions (m,) of
    ``alpha^-1 tau`` per segment (eq. 7, ``alpha^-1 = N / S``), x and tau (3n,) in the
    variant's chart; with tendons at the tensions of :func:`with_tendons`."""
    n = robot.n_segments
    chart = "curvature" if variant == "curvature" else "paper"
    N, S = jax.vmap(lambda xi, length: alpha_inv_numerator(xi, length, chart))(x.reshape(n, 3), robot.rest_length)
    taus = tau.reshape(n, 3)
    tensions = jnp.zeros((0,), tau.dtype)
    if robot.tendons.count:
        taus, tensions = with_tendons(robot, x, chart, taus, N, S, singular_force)
    w_num = N[:, :, 0] * taus[:, 0, None] + N[:, :, 1] * taus[:, 1, None] + N[:, :, 2] * taus[:, 2, None]

    def wrench(band):
        return w_num / jnp.where(band, 1.0, S)[:, None]

    return banded_actuation(robot, w_num, S, singular_force, wrench) + (tensions,)


def with_tendons(robot: Robot, x, chart: str, taus, N, S, singular_force):
    """The chambers' demand ``tau_i + (J_l^T T*)_i`` (n, 3) at the tensions ``T*`` (m,)
    that maximize the smallest chamber margin (docs/tendons.md §7), and ``T*``.

    The LP is posed on ``|S| w = sign(S) N (tau + J_l^T T)`` at the bounds ``F |S|``
    (``|S|`` times each segment's margin: no division, finite at theta = pi), whose
    maximum has the sign of the maximum of the margins themselves; unbounded tendons
    take ``singular_force``. ``T*`` is a constant for derivatives (the envelope theorem:
    the derivative of the max-min margin is that of the margins at ``T*``).
    """
    n, m = robot.n_segments, robot.tendons.count
    Jr = tendon_jacobian(robot, x, chart=chart).T.reshape(n, 3, m)
    sign = jnp.where(S < 0, -1.0, 1.0)
    v0 = sign[:, None] * jnp.einsum("iab,ib->ia", N, taus)
    B = sign[:, None, None] * jnp.einsum("iab,ibm->iam", N, Jr)
    F = effective_bound(robot, singular_force) * jnp.abs(S)
    tb = jnp.asarray(robot.tendons.tension_bound, taus.dtype)
    t_max = jnp.where(jnp.isfinite(tb), tb, jnp.asarray(singular_force, taus.dtype))
    T, _, _ = max_margin_tensions(robot.actuation, robot.delta, F, v0, B, t_max, jnp.ones((n,), bool))
    T = jax.lax.stop_gradient(T)
    return taus + jnp.einsum("iam,m->ia", Jr, T), T


def body_clearance(robot: Robot, scenario: Scenario, k, bases):
    """Certified clearance (n_obs + n_sph, n) [m] of every segment's tube (docs/feasibility.md §6): ``min_j sd(p_j) - ds / 2 - radius`` over ``scenario.body_points``
    backbone points ``p_j`` (:func:`pccjax._src.model.segment.arc_coordinates`), for boxes then spheres.

    Every point of the arc is within ``ds / 2`` of some ``p_j`` and the signed distance
    to a convex set is 1-Lipschitz, so the tube is clear of an obstacle where the bound
    is >= 0. ``k``: (n, 3) curvature coordinates; ``bases``: the segments' base
    rotations (n, 3, 3) and origins (n, 3) in the world frame.
    """
    (lx, ly, lz), ds = arc_coordinates(k, robot.rest_length, scenario.body_points)
    R, o = bases
    # world points by multiply-adds per coordinate (a batched 3x3 matmul does not fuse),
    # computed once behind a barrier instead of inside each distance reduction
    xyz = tuple(o[:, a, None] + R[:, a, 0, None] * lx + R[:, a, 1, None] * ly + R[:, a, 2, None] * lz
                for a in range(3))
    pts = jnp.stack(jax.lax.optimization_barrier(xyz), axis=-1)  # (n, count, 3)
    shrink = 0.5 * ds + robot.radius  # (n,)

    def box_min(box):
        # min over the points of the signed distance with one square root per segment:
        # inside points give min(max_axis d, 0) < 0, outside ones a squared distance
        empty = jnp.any(box[0] > box[1])
        safe = jnp.where(empty, jnp.zeros_like(box), box)
        dd = jnp.maximum(safe[0][None, None, :] - pts, pts - safe[1][None, None, :])  # (n, count, 3)
        out_sq = jnp.min(jnp.sum(jnp.maximum(dd, 0.0) ** 2, axis=-1), axis=-1)
        inside = jnp.min(jnp.minimum(jnp.max(dd, axis=-1), 0.0), axis=-1)
        pos = out_sq > 0
        sd = jnp.where(inside < 0, inside, jnp.where(pos, jnp.sqrt(jnp.where(pos, out_sq, 1.0)), 0.0))
        return jnp.where(empty, jnp.asarray(jnp.inf, sd.dtype), sd)

    boxes = jax.vmap(box_min)(scenario.obstacles)  # (n_obs, n)
    diff = pts[None] - scenario.sphere_centers[:, None, None, :]  # (n_sph, n, count, 3)
    sq = jnp.min(jnp.sum(diff * diff, axis=-1), axis=-1)
    pos = sq > 0
    spheres = jnp.where(pos, jnp.sqrt(jnp.where(pos, sq, 1.0)), 0.0) - scenario.sphere_radii[:, None]
    return jnp.concatenate([boxes, spheres], axis=0) - shrink[None, :]


def margins(robot: Robot, scenario: Scenario, q, variant: str) -> Margins:
    """Unchecked :func:`config_margins` for one configuration (no padding, no checks):
    the kernel of every feasibility verdict, single and batched.

    One pass over the chain of frames (:func:`pccjax._src.model.chain.segments`, with the mid
    points of the segments as its nodes) gives the gravity force by the composite-body
    recursion (:func:`pccjax._src.model.chain.gravity`, in the variant's chart: first
    derivatives of the segment closed forms, no derivative of an energy), the check
    points and the segments' base frames.
    """
    n = robot.n_segments
    chart = "curvature" if variant == "curvature" else "paper"
    k = to_curvature(q).reshape(n, 3)
    x = k.reshape(-1) if chart == "curvature" else q
    mid = jnp.full((1,), 0.5, dtype=q.dtype)
    segs = _chain.segments(robot, x, chart, mid, materialize=False)
    tau = _chain.gravity(robot, segs) + stiffness_diag(robot, variant) * x
    actuation, force, tensions = actuation_margin(robot, q, x, tau, variant, scenario.singular_force)
    pts = jnp.stack([segs.nodes[:, 0], segs.o_end], axis=1).reshape(2 * n, 3)  # [mid_1, end_1, ...]
    return assemble(robot, scenario, q, k, actuation, force, pts, (segs.R, segs.o), tensions)


def assemble(robot: Robot, scenario: Scenario, q, k, actuation, max_force, pts, bases, tensions) -> Margins:
    """:class:`Margins` of configuration ``q`` (3n,) (``k`` (n, 3) its curvature
    coordinates) from the actuation margins and required forces (n,), the check
    points (2n, 3) ``[mid_1, end_1, mid_2, ...]`` and the segments' base frames
    (rotations (n, 3, 3), origins (n, 3)); the clearance follows ``scenario.clearance``."""
    if scenario.clearance == "body":
        clear = body_clearance(robot, scenario, k, bases)
    else:
        clear = clearance(scenario, pts)
    return Margins(
        actuation=actuation,
        clearance=clear,
        target=-jax.vmap(lambda b: box_signed_distance(pts[-1], b))(scenario.targets),
        limits=jnp.minimum(q - scenario.lower, scenario.upper - q),
        max_force=max_force,
        tensions=tensions,
    )


def config_margins(
    robot: Robot,
    scenario: Scenario,
    q,
    *,
    variant: str = "curvature",
) -> Margins:
    """Margins of every constraint of problem (19) at one configuration.

    Args:
      robot: the robot (n segments).
      scenario: obstacles, targets and limits (for the same n).
      q: (3n,) configuration, paper chart ``[phi_1, theta_1, dL_1, ...]``.
      variant: steady-state wrench (:func:`pccjax.steady_state_wrench`):
        ``"curvature"`` (default, continuous at theta = 0) or ``"paper"`` (the paper's
        generalized inverse, eq. 7, discontinuous at theta = 0).

    The scenario's ``clearance`` mode decides what the clearance covers (check points
    or the whole body) and its ``singular_force`` bounds the forces of unbounded
    chambers (module docstring).

    Returns:
      :class:`Margins`; finite everywhere (values and gradients), except
      ``max_force``, which is ``inf`` where no force bound holds the configuration.
    """
    if variant not in VARIANTS:
        raise ValueError(f"variant: must be one of {VARIANTS}, got {variant!r}")
    check_scenario(robot, scenario)
    q = jnp.asarray(q)
    n = robot.n_segments
    if q.shape != (3 * n,):
        raise ValueError(f"q: expected shape ({3 * n},) for a {n}-segment robot, got {q.shape}")
    m = _margins_jit(robot, padded_for_evaluation(scenario), q, variant=variant)
    clearance, target = unpadded(scenario, m.clearance, m.target)
    return m._replace(clearance=clearance, target=target)


# scenarios padded to bucketed counts share one executable (padded_for_evaluation)
_margins_jit = jax.jit(margins, static_argnames=("variant",))


def min_last(x, k):
    axes = tuple(range(-k, 0))
    return jnp.min(x, axis=axes, initial=jnp.inf)


def is_feasible(margins: Margins):
    """Whether the actuation (eq. 18), obstacle and limit constraints hold.

    Non-strict: a margin of exactly 0 is feasible (the boundary of the vacuum cone is
    admissible; obstacles are treated as open sets, so touching one is allowed — a set
    of measure zero). Target margins are not included (see :func:`targets_reached`).

    Args:
      margins: :class:`Margins`, optionally with leading batch axes.

    Returns:
      bool array of the batch shape.
    """
    return min_margin(margins) >= 0


def min_margin(margins: Margins):
    """Smallest actuation, clearance and limit margin (mixed units: N m, m, rad).

    Args:
      margins: :class:`Margins`, optionally with leading batch axes.

    Returns:
      array of the batch shape; ``inf`` if there is no constraint at all.
    """
    return jnp.minimum(
        jnp.minimum(min_last(margins.actuation, 1), min_last(margins.clearance, 2)),
        min_last(margins.limits, 1),
    )


def targets_reached(margins: Margins):
    """Which tip target boxes contain the tip (closed boxes): bool (..., n_t)."""
    return margins.target >= 0


# ---------------------------------------------------------------------------------------
# Algorithm 2: CheckInclusion
# ---------------------------------------------------------------------------------------
