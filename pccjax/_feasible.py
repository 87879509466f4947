"""Constraint margins (eq. 18, 19) and the feasible-box search (Algorithms 1, 2).

API summary. ``config_margins(robot, scenario, q, *, variant="curvature")`` returns the
:class:`Margins` of one configuration ``q`` (3n,) (paper chart): ``actuation`` (n,) the
admissible margin (N m, :func:`pccjax.admissible_margin`) of the steady-state wrench
``alpha^-1 (K q + G)`` of every segment, ``clearance`` (n_obs + n_sph, 2n) the signed
distance [m] of every check point (middle and end of each segment) outside every obstacle
box then sphere, ``target`` (n_t,) the signed depth [m] of the tip inside every target
box, and ``limits`` (3n,) ``min(q - q_lower, q_upper - q)``; every margin is >= 0 where
its constraint holds. ``is_feasible(m)`` / ``min_margin(m)`` reduce the actuation,
clearance and limit margins (not the target ones: a target is reached by *some*
configuration of a box) over trailing axes, so they also take batched margins.
``check_inclusion(key, robot, scenario, q_lb, q_ub, n_check)`` is Algorithm 2 (an
:class:`Inclusion`), ``find_feasible_box(key, robot, scenario, *, n_trials, n_check,
mode, ...)`` is Algorithm 1 (a :class:`BoxResult` with ``q_lb, q_ub, objective,
n_checked, n_accepted, status, n_evaluated``). Random draws: trial ``t`` of Alg. 1 uses
``jax.random.fold_in(key, t)``, split into a box key and a check key; sample ``j`` of
Alg. 2 with check key ``c`` is ``q_lb + (q_ub - q_lb) * uniform(fold_in(c, j), (3n,))``.
Everything is pure and jit/vmap-able except the two search drivers, which loop over
fixed-size device batches on the host.

Singular configurations: alpha is singular where ``sin(theta_i) = 0`` with
``theta_i != 0`` (theta = pi, 2 pi). A segment with ``|sin(theta_i) / theta_i| <=
singular_tol`` (default ``sqrt(eps)`` of the dtype) has actuation margin
:data:`SINGULAR_MARGIN` (= -1 N m, finite): the configuration is infeasible, never NaN;
its wrench is evaluated at a substitute angle so that no inf or NaN enters values or
gradients, and the margins of the other segments are exact.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._actuation import _alpha_inv_curvature, _alpha_inv_paper
from ._allocation import admissible_margin
from ._dynamics import gravity_vector, stiffness_matrix
from ._kinematics import check_points, to_curvature
from ._robot import Robot
from ._scenario import Scenario
from ._special import sinc_sq

SINGULAR_MARGIN = -1.0
"""Actuation margin [N m] reported for a segment at a singularity of alpha (theta = pi, 2 pi)."""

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


def _default_singular_tol(dtype) -> float:
    return float(np.sqrt(np.finfo(np.dtype(dtype)).eps))


def _check_scenario(robot: Robot, scenario: Scenario):
    m = jnp.shape(scenario.q_lower)[0]
    if m != 3 * robot.n_segments:
        raise ValueError(
            f"scenario: limits have {m} entries for a {robot.n_segments}-segment robot "
            f"(expected {3 * robot.n_segments})"
        )


def _safe_norm(x, axis=-1):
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
      its boundary inside it [m]; finite gradients everywhere.
    """
    p = jnp.asarray(p)
    shape = (1,) * (p.ndim - 1) + (3,)
    lo, hi = box[0].reshape(shape), box[1].reshape(shape)
    d = jnp.maximum(lo - p, p - hi)  # per axis: > 0 outside that slab
    outside = _safe_norm(jnp.maximum(d, 0.0))
    inside = jnp.minimum(jnp.max(d, axis=-1), 0.0)
    return outside + inside


def _clearance(scenario: Scenario, pts):
    """(n_obs + n_sph, P) signed distances of points pts (P, 3)."""
    boxes = jax.vmap(lambda b: box_signed_distance(pts, b))(scenario.obstacles)  # (n_obs, P)
    spheres = _safe_norm(pts[None, :, :] - scenario.sphere_centers[:, None, :]) - scenario.sphere_radii[:, None]
    return jnp.concatenate([boxes, spheres], axis=0)


def _actuation_margin(robot: Robot, q, variant: str, singular_tol: float):
    n = robot.n_segments
    qs = q.reshape(n, 3)
    th = qs[:, 1]
    singular = jnp.abs(sinc_sq(th * th)) <= singular_tol
    if variant == "curvature":
        x = to_curvature(q)
        xs = x.reshape(n, 3)
        safe = jnp.stack([jnp.full_like(th, 0.5 * math.pi), jnp.zeros_like(th), xs[:, 2]], axis=-1)
        inv = _alpha_inv_curvature
    else:
        x, xs = q, qs
        safe = jnp.stack([qs[:, 0], jnp.full_like(th, 0.5 * math.pi), qs[:, 2]], axis=-1)
        inv = _alpha_inv_paper
    tau = stiffness_matrix(robot, chart=variant) @ x + gravity_vector(robot, x, chart=variant)
    ts = tau.reshape(n, 3)
    xs_safe = jnp.where(singular[:, None], safe, xs)
    wrench = jnp.stack([inv(xs_safe[i], robot.rest_length[i]) @ ts[i] for i in range(n)])
    margin = admissible_margin(robot, wrench)
    return jnp.where(singular, jnp.asarray(SINGULAR_MARGIN, margin.dtype), margin)


@functools.partial(jax.jit, static_argnames=("variant", "singular_tol"))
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
        generalized inverse, eq. 7, discontinuous at theta = 0; design.md section 5).
      singular_tol: segments with ``|sin(theta)/theta| <= singular_tol`` are singular
        (actuation margin :data:`SINGULAR_MARGIN`); default ``sqrt(eps)`` of q's dtype
        (static).

    Returns:
      :class:`Margins`; finite everywhere (values and gradients).
    """
    if variant not in VARIANTS:
        raise ValueError(f"variant: must be one of {VARIANTS}, got {variant!r}")
    _check_scenario(robot, scenario)
    q = jnp.asarray(q)
    n = robot.n_segments
    if q.shape != (3 * n,):
        raise ValueError(f"q: expected shape ({3 * n},) for a {n}-segment robot, got {q.shape}")
    tol = _default_singular_tol(q.dtype) if singular_tol is None else float(singular_tol)
    pts = check_points(robot, q)  # (2n, 3), the tip is the last one
    return Margins(
        actuation=_actuation_margin(robot, q, variant, tol),
        clearance=_clearance(scenario, pts),
        target=-jax.vmap(lambda b: box_signed_distance(pts[-1], b))(scenario.targets),
        limits=jnp.minimum(q - scenario.q_lower, scenario.q_upper - q),
    )


def _min_last(x, k):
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
        jnp.minimum(_min_last(margins.actuation, 1), _min_last(margins.clearance, 2)),
        _min_last(margins.limits, 1),
    )


def targets_reached(margins: Margins):
    """Which tip target boxes contain the tip (closed boxes): bool (..., n_t)."""
    return margins.target >= 0
