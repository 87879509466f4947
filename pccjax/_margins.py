"""Constraint margins of one configuration (paper eq. 18, 19): the per-configuration
kernel behind every feasibility verdict.

``config_margins(robot, scenario, q)`` returns the :class:`Margins` of ``q`` (3n,)
(paper chart): ``actuation`` (n,) the admissible margin [N m]
(:func:`pccjax.admissible_margin`) of the steady-state wrench ``alpha^-1 (K q + G)``
of every segment, ``clearance`` (n_obs + n_sph, 2n) the signed distance [m] of every
check point (middle and end of each segment) outside every obstacle box then sphere,
``target`` (n_t,) the signed depth [m] of the tip inside every target box, and
``limits`` (3n,) ``min(q - q_lower, q_upper - q)``; every margin is >= 0 where its
constraint holds. :func:`is_feasible` / :func:`min_margin` reduce the actuation,
clearance and limit margins (not the target ones: a target is reached by *some*
configuration of a box) over trailing axes, so they also take batched margins.

Singular configurations: alpha is singular where ``sin(theta_i) = 0`` with
``theta_i != 0`` (theta = pi, 2 pi). A segment with ``|sin(theta_i) / theta_i| <=
singular_tol`` and ``theta_i > 1`` (default ``sqrt(eps)`` of the dtype) has actuation
margin :data:`SINGULAR_MARGIN` (= -1 N m, finite): the configuration is infeasible,
never NaN; its wrench is evaluated at a substitute angle so that no inf or NaN enters
values or gradients, and the margins of the other segments are exact.

Two kernels compute the same margins: :func:`margins` here, differentiable and built
on the model's kinematics (the gradient searches use it), and the fused sample kernel
of :mod:`pccjax._margin_kernel` (the batched Alg. 2 checks), held equal to it by a
test.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from . import _chain
from ._actuation import SINGULAR_MARGIN, alpha_inv_curvature, alpha_inv_paper, default_singular_tol
from ._allocation import admissible_margin
from ._dynamics import stiffness_diag
from ._kinematics import segment_rt, to_curvature
from ._robot import Robot
from ._scenario import Scenario, padded_for_evaluation, unpadded
from ._trig import sincos

VARIANTS = ("curvature", "paper")


class Margins(NamedTuple):
    """Constraint margins of one configuration (>= 0 where the constraint holds).

    Attributes:
      actuation: (n,) admissible margin of the steady-state wrench (eq. 18) per
        segment [N m]; :data:`SINGULAR_MARGIN` at a singular alpha.
      clearance: (n_obs + n_sph, 2n) signed distance [m] of each check point
        ``[mid_1, end_1, mid_2, ...]`` outside each obstacle (boxes first, then
        spheres): positive outside, negative inside (exact Euclidean signed distance).
      target: (n_t,) signed depth [m] of the tip inside each target box: positive
        inside, negative outside (minus the signed distance).
      limits: (3n,) ``min(q - q_lower, q_upper - q)`` [rad or m].
    """

    actuation: jax.Array
    clearance: jax.Array
    target: jax.Array
    limits: jax.Array


def check_scenario(robot: Robot, scenario: Scenario):
    m = jnp.shape(scenario.q_lower)[0]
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


def singular(theta, singular_tol: float):
    """(n,) bool: ``|sin(theta) / theta| <= singular_tol`` away from theta = 0."""
    s, _ = sincos(theta)
    return (jnp.abs(s) <= singular_tol * jnp.abs(theta)) & (theta * theta > 1.0)


def actuation_margin(robot: Robot, q, x, tau, variant: str, singular_tol: float):
    """Admissible margins (n,) of ``alpha^-1 tau`` per segment, x in the variant's chart."""
    n = robot.n_segments
    qs = q.reshape(n, 3)
    th = qs[:, 1]
    is_singular = singular(th, singular_tol)
    xs = x.reshape(n, 3)
    if variant == "curvature":
        safe = jnp.stack([jnp.full_like(th, 0.5 * math.pi), jnp.zeros_like(th), xs[:, 2]], axis=-1)
        inv = alpha_inv_curvature
    else:
        safe = jnp.stack([qs[:, 0], jnp.full_like(th, 0.5 * math.pi), qs[:, 2]], axis=-1)
        inv = alpha_inv_paper
    xs_safe = jnp.where(is_singular[:, None], safe, xs)
    wrench = jax.vmap(lambda xi, length, ti: inv(xi, length) @ ti)(xs_safe, robot.rest_length, tau.reshape(n, 3))
    margin = admissible_margin(robot, wrench)
    return jnp.where(is_singular, jnp.asarray(SINGULAR_MARGIN, margin.dtype), margin)


def _potential_and_points(robot: Robot, k):
    """Gravitational energy U (exact arc centroids) and the check points (2n, 3).

    k: (n, 3) curvature coordinates. One pass over the chain of frames serves both.
    """
    n = robot.n_segments
    L0 = robot.rest_length
    R, t_end = jax.vmap(lambda ki, length: segment_rt(ki, length, 1.0))(k, L0)
    _, t_mid = jax.vmap(lambda ki, length: segment_rt(ki, length, 0.5))(k, L0)
    cen = jax.vmap(_chain.arc_centroid)(k, L0)
    Rw, ow = jnp.eye(3, dtype=k.dtype), jnp.zeros(3, dtype=k.dtype)
    U = jnp.zeros((), dtype=k.dtype)
    pts = []
    for i in range(n):
        U = U - robot.mass[i] * jnp.dot(robot.gravity, ow + Rw @ cen[i])
        pts.append(ow + Rw @ t_mid[i])
        ow = ow + Rw @ t_end[i]
        pts.append(ow)
        if i + 1 < n:
            Rw = Rw @ R[i]
    return U, jnp.stack(pts)


def margins(robot: Robot, scenario: Scenario, q, variant: str, singular_tol: float) -> Margins:
    """Unchecked :func:`config_margins` for one configuration (no padding, no checks).

    The gravity force ``G = dU/dk`` (reverse mode) and the check points come from one
    pass over the chain of frames, in the curvature chart; the paper's variant maps
    ``G`` to its chart with ``(dk/dq)^T``.
    """
    n = robot.n_segments
    k = to_curvature(q)
    (G, pts) = jax.grad(lambda x: _potential_and_points(robot, x.reshape(n, 3)), has_aux=True)(k)
    if variant == "curvature":
        x = k
    else:
        x = q
        E = jax.vmap(_chain.dk_dq)(q.reshape(n, 3))  # (n, 3, 3) dk/dq per segment
        G = jnp.einsum("nab,na->nb", E, G.reshape(n, 3)).reshape(-1)
    tau = G + stiffness_diag(robot, variant) * x
    return assemble(scenario, q, actuation_margin(robot, q, x, tau, variant, singular_tol), pts)


def assemble(scenario: Scenario, q, actuation, pts) -> Margins:
    """:class:`Margins` from the actuation margins (n,) and the check points (2n, 3)
    ``[mid_1, end_1, mid_2, ...]`` of configuration ``q`` (3n,)."""
    return Margins(
        actuation=actuation,
        clearance=clearance(scenario, pts),
        target=-jax.vmap(lambda b: box_signed_distance(pts[-1], b))(scenario.targets),
        limits=jnp.minimum(q - scenario.q_lower, scenario.q_upper - q),
    )


def config_margins(
    robot: Robot,
    scenario: Scenario,
    q,
    *,
    variant: str = "curvature",
    singular_tol: float | None = None,
) -> Margins:
    """Margins of every constraint of problem (19) at one configuration.

    Args:
      robot: the robot (n segments).
      scenario: obstacles, targets and limits (for the same n).
      q: (3n,) configuration, paper chart ``[phi_1, theta_1, dL_1, ...]``.
      variant: steady-state wrench (:func:`pccjax.steady_state_wrench`):
        ``"curvature"`` (default, continuous at theta = 0) or ``"paper"`` (the paper's
        generalized inverse, eq. 7, discontinuous at theta = 0).
      singular_tol: segments with ``|sin(theta)/theta| <= singular_tol`` (theta > 1) are singular
        (actuation margin :data:`SINGULAR_MARGIN`); default ``sqrt(eps)`` of q's dtype
        (static).

    Returns:
      :class:`Margins`; finite everywhere (values and gradients).
    """
    if variant not in VARIANTS:
        raise ValueError(f"variant: must be one of {VARIANTS}, got {variant!r}")
    check_scenario(robot, scenario)
    q = jnp.asarray(q)
    n = robot.n_segments
    if q.shape != (3 * n,):
        raise ValueError(f"q: expected shape ({3 * n},) for a {n}-segment robot, got {q.shape}")
    tol = default_singular_tol(q.dtype) if singular_tol is None else float(singular_tol)
    m = _margins_jit(robot, padded_for_evaluation(scenario), q, variant=variant, singular_tol=tol)
    clearance, target = unpadded(scenario, m.clearance, m.target)
    return m._replace(clearance=clearance, target=target)


# scenarios padded to bucketed counts share one executable (padded_for_evaluation)
_margins_jit = jax.jit(margins, static_argnames=("variant", "singular_tol"))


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
