"""The allocation and the producibility margin of robots with tendons (docs/tendons.md §7).

With tendon tensions ``T`` (m,) the chambers of segment i must produce the local wrench

    w_i(T) = alpha_i^-1 (tau_i + (J_l^T T)_i) = w0_i + B_i T        (eq. 7 with tendons)

(``tau = g f - J_l^T T`` at the demand ``tau``), affine in ``T``, and a tendon couples
every segment it crosses. So:

- **Margin.** The producibility margin of the chambers (:func:`pccjax.admissible_margin`)
  is the minimum of twelve affine functions of the wrench per segment
  (:func:`segment_facets`), hence of ``T``; the robot's margin with tendons is
  ``max_{0 <= T <= T_max} min_i margin_i(w_i(T))``, an LP in ``m + 1`` variables
  (:func:`pccjax._src.actuation.interior_point.max_min_affine`). It is ``>= 0`` exactly
  when some admissible tensions and chamber forces produce ``tau``.
- **Allocation.** The least-norm actuator vector ``u = (f, T)``,
  ``min |f|^2 + |T|^2`` (both in N) s.t. ``M_i f_i - B_i T = w0_i`` for every segment and
  the bounds, a QP (:func:`pccjax._src.actuation.interior_point.least_norm_box`). Where
  ``tau`` cannot be produced (the margin is negative), the admissible ``u`` closest in
  wrench, as :func:`pccjax.allocate` does per segment: the wrench closest to the demand
  (a least-squares solution of the equations within the bounds, :func:`closest_producible`)
  is produced by the least-norm ``u`` (the same QP).

Unbounded actuators (``force_bound`` or ``tension_bound`` infinite) enter the margin's
LP with the safety bound :data:`FORCE_CAP` (the scenario's ``singular_force`` in the
feasibility check), so that the LP is bounded. The solution is computed on constants
(no derivative through the iterations) and then recomputed differentiably on its active
set (the free actuators are the least-norm solution of the equations with the others at
their bounds), so derivatives are those of the QP's solution on the branch it took.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from pccjax._src.actuation.active_set import KAPPA, clip_to, machine_eps
from pccjax._src.actuation.allocation import allocate, force_bounds, margin_at_bound
from pccjax._src.actuation.chambers import (
    SINGULAR_MARGIN, chamber_matrix, alpha_inv_curvature, alpha_inv_paper, default_singular_tol, singular_curvature,
)
from pccjax._src.actuation.interior_point import least_norm_box, max_min_affine
from pccjax._src.actuation.tendons import tendon_jacobian
from pccjax._src.model.charts import check_chart, check_config, to_curvature
from pccjax._src.model.robot import Robot

ELASTIC = 1.0e-10
"""Relative weight of ``|u|^2`` against the squared residual where the demand cannot be
produced (the least-squares allocation, ties broken to the least norm)."""

FORCE_CAP = 1.0e4
"""Safety bound [N] that unbounded chambers and tendons take in the controller's LP
(the default ``singular_force`` of a scenario, ``pccjax._src.feasibility.scenario``,
which the feasibility check uses instead)."""


def segment_facets(actuation: str, delta, bound):
    """The twelve facets of :func:`pccjax.admissible_margin` at a finite bound:
    ``margin_at_bound(actuation, D, F, w) = min_k (e_k + C_k . w)``.

    Args:
      delta: (n,) chamber distances D [m]; bound: (n,) finite force bounds F [N].

    Returns:
      ``(C, e)``: (n, 12, 3) and (n, 12).
    """
    D, F = jnp.asarray(delta), jnp.asarray(bound)
    sz = 1.0 if actuation == "pressure" else -1.0
    # rows: the cone (4), -|tau_x| (2), -|tau_y| (2), the far facets (4); columns
    # (tau_x, tau_y, D f_z) and the offset in units of D F
    sx = np.array([-1, -1, 1, 1, -1, 1, 0, 0, -1, -1, 1, 1], np.float64)
    sy = np.array([-1, 1, -1, 1, 0, 0, -1, 1, -1, 1, -1, 1], np.float64)
    szd = np.array([sz] * 4 + [0.0] * 4 + [-sz] * 4)
    off = np.array([0.0] * 4 + [1.0] * 4 + [4.0] * 4)
    ones = jnp.ones_like(D)[:, None]
    C = jnp.stack([ones * sx[None, :], ones * sy[None, :], D[:, None] * szd[None, :]], axis=-1)
    e = (D * F)[:, None] * off[None, :]
    return C, e


def max_margin_tensions(actuation: str, delta, bound, w0, B, t_max, active):
    """Tensions (m,) that maximize ``min_i margin_i(w0_i + B_i T)`` over ``0 <= T <= t_max``
    (segments with ``active`` False left out), and that margin.

    Args:
      delta, bound: (n,) chamber distances and finite force bounds; w0: (n, 3);
      B: (n, 3, m); t_max: (m,) finite; active: (n,) bool.

    Returns:
      ``(T, value, scale)``, computed on constants (no derivatives); ``scale`` is the
      size of the LP's terms (``max |a| + max_k sum_j |G_kj| t_max_j``, N m), for
      round-off tolerances.
    """
    sg = jax.lax.stop_gradient
    C, e = segment_facets(actuation, sg(delta), sg(bound))
    a = e + jnp.einsum("nkj,nj->nk", C, sg(w0))
    G = jnp.einsum("nkj,njm->nkm", C, sg(B))
    # left-out segments: a facet above every other one (never the minimum)
    t_max = sg(t_max)
    scale = jnp.max(jnp.where(active[:, None], jnp.abs(a), 0.0)) + jnp.max(jnp.sum(jnp.abs(G) * t_max[None, None, :], axis=-1))
    a = jnp.where(active[:, None], a, scale + 1.0)
    G = jnp.where(active[:, None, None], G, 0.0)
    T, value, _ = max_min_affine(a.reshape(-1), G.reshape(-1, G.shape[-1]), t_max)
    return T, value, scale


def capped(bound):
    """Finite bounds: :data:`FORCE_CAP` where ``bound`` is infinite."""
    b = jnp.asarray(bound)
    return jnp.where(jnp.isfinite(b), b, jnp.asarray(FORCE_CAP, b.dtype))


def segment_wrench_map(robot: Robot, q, tau, chart: str, singular):
    """``(w0 (n, 3), B (n, 3, m))`` of ``w_i(T) = w0_i + B_i T`` (module docstring) at
    ``q``, ``tau`` (3n,) in ``chart``; zero for the ``singular`` (n,) segments (evaluated
    at a straight stand-in there, so that no inf enters)."""
    n, m = robot.n_segments, robot.tendons.count
    qs = q.reshape(n, 3)
    stand_in = qs.at[:, :2].set(0.0) if chart == "curvature" else qs.at[:, 1].set(0.0)  # straight
    inv = alpha_inv_curvature if chart == "curvature" else alpha_inv_paper
    ainv = jax.vmap(inv)(jnp.where(singular[:, None], stand_in, qs), robot.rest_length)
    w0 = jnp.einsum("iab,ib->ia", ainv, tau.reshape(n, 3))
    if m:
        Jr = tendon_jacobian(robot, q, chart=chart).T.reshape(n, 3, m)  # (J_l^T)_i
        B = jnp.einsum("iab,ibm->iam", ainv, Jr)
    else:
        B = jnp.zeros((n, 3, 0), w0.dtype)
    return jnp.where(singular[:, None], 0.0, w0), jnp.where(singular[:, None, None], 0.0, B)


def chamber_matrices(robot: Robot, dtype):
    """(3n, 4n) block-diagonal ``M_i`` (eq. 4), rows ``(tau_x, tau_y, f_z)`` per segment."""
    n = robot.n_segments
    blocks = jax.vmap(chamber_matrix)(jnp.asarray(robot.delta, dtype))  # (n, 3, 4)
    eye = jnp.eye(n, dtype=dtype)
    return jnp.einsum("ij,iab->iajb", eye, blocks).reshape(3 * n, 4 * n)


def allocate_tendon_robot(robot: Robot, q, tau, chart: str, singular):
    """The allocation with tendons (module docstring), no checks.

    Returns:
      ``(u, wrench, margin, feasible)``: the actuator vector (4n + m,), the wrenches
      ``w_i(T)`` (n, 3) left to the chambers at the tensions used, their margins (n,)
      (:data:`pccjax.SINGULAR_MARGIN` at ``singular`` segments) and the per-segment
      producibility (n,) (all True or all False but for the singular segments).
    """
    n, m = robot.n_segments, robot.tendons.count
    dtype = jnp.result_type(q, tau, robot.rest_length)
    w0, B = segment_wrench_map(robot, q, tau, chart, singular)
    D = jnp.asarray(robot.delta, dtype)
    _, value, scale = max_margin_tensions(robot.actuation, D, capped(robot.force_bound), w0, B,
                                             capped(robot.tendons.tension_bound).astype(dtype), ~singular)
    # producible to round-off (the boundary of the set is admissible)
    feasible = value >= -KAPPA * machine_eps(dtype) * scale
    l_f, h_f = force_bounds(robot)
    lower = jnp.concatenate([l_f.reshape(-1), jnp.zeros((m,), dtype)]).astype(dtype)
    upper = jnp.concatenate([h_f.reshape(-1), jnp.asarray(robot.tendons.tension_bound, dtype)]).astype(dtype)
    A = jnp.concatenate([chamber_matrices(robot, dtype), -B.reshape(3 * n, m)], axis=1)
    b = w0.reshape(-1)
    b = jnp.where(feasible, b, closest_producible(A, b, lower, upper))
    u = _least_norm_on_active_set(A, b, lower, upper)
    T = u[4 * n:]
    wrench = (w0 + jnp.einsum("iam,m->ia", B, T))
    margin = margin_at_bound(robot.actuation, D, robot.force_bound, wrench)
    margin = jnp.where(singular, jnp.asarray(SINGULAR_MARGIN, margin.dtype), margin)
    ok = jnp.broadcast_to(feasible, (n,)) & ~singular
    return u, wrench, margin, ok


def closest_producible(A, b, lower, upper):
    """The producible wrench closest to ``b``: ``A u*`` for ``u*`` a least-squares solution of
    ``A u = b`` within the bounds (unique as a wrench).

    ``u*`` comes from the elastic problem ``min e |u|^2 + |s|^2``, ``A u - s = b``
    (:data:`ELASTIC` relative ``e``), which is the least-norm problem of
    ``z = (sqrt(e) u, s)``, solved on constants; the wrench is then recomputed
    differentiably on its active set: ``A_B u_B`` plus the projection of the rest of
    ``b`` on the range of the free columns (``A_F A_F^+``).
    """
    sg = jax.lax.stop_gradient
    r, p = A.shape
    dtype = A.dtype
    A_c = sg(A)
    root = jnp.sqrt(ELASTIC * jnp.sum(A_c * A_c) / r)
    inf = jnp.full((r,), jnp.inf, dtype)
    z, _ = least_norm_box(jnp.concatenate([A_c / root, -jnp.eye(r, dtype=dtype)], axis=1), sg(b),
                          jnp.concatenate([sg(lower) * root, -inf]), jnp.concatenate([sg(upper) * root, inf]))
    u = z[:p] / root
    at_lo, at_hi, x_b = _active_set(u, lower, upper)
    free = (~at_lo & ~at_hi).astype(dtype)
    AF = A * free[None, :]
    rest = b - A @ x_b
    return A @ x_b + AF @ (jnp.linalg.pinv(AF, rtol=KAPPA * machine_eps(dtype) * r) @ rest)


def active_tol(x_hat):
    return jnp.sqrt(machine_eps(x_hat.dtype)) * (1.0 + jnp.max(jnp.abs(x_hat)))


def _active_set(x_hat, lower, upper):
    """(at_lo, at_hi, x_B): the entries of a solution within ``sqrt(eps)`` of its size
    from their bounds (the interior-point solutions are accurate to 1e-9 or better of
    their size in float64, usually 1e-11)."""
    dtype = x_hat.dtype
    tol = active_tol(x_hat)
    lo_s = jnp.where(jnp.isfinite(lower), lower, 0.0)
    hi_s = jnp.where(jnp.isfinite(upper), upper, 0.0)
    sg = jax.lax.stop_gradient
    at_lo = jnp.isfinite(lower) & (x_hat <= sg(lo_s) + tol)
    at_hi = jnp.isfinite(upper) & (x_hat >= sg(hi_s) - tol) & ~at_lo
    return at_lo, at_hi, jnp.where(at_lo, lo_s, jnp.where(at_hi, hi_s, 0.0))


def _least_norm_on_active_set(A, b, lower, upper):
    """:func:`least_norm_box` on constants, then recomputed differentiably on its active
    set: ``x = x_B + P_F A^T nu`` with ``(A P_F A^T) nu = b - A x_B`` (``P_F`` the free
    actuators, ``x_B`` the others at their bounds). Where that re-solve does not agree
    with the interior-point solution (a degenerate active set), the latter is used (with
    no derivative)."""
    sg = jax.lax.stop_gradient
    x_hat, _ = least_norm_box(sg(A), sg(b), sg(lower), sg(upper))
    dtype = x_hat.dtype
    tol = active_tol(x_hat)
    at_lo, at_hi, x_b = _active_set(x_hat, lower, upper)
    free = (~at_lo & ~at_hi).astype(dtype)
    AF = A * free[None, :]
    nu = jnp.linalg.pinv(AF @ AF.T, rtol=KAPPA * machine_eps(dtype) * A.shape[0]) @ (b - A @ x_b)
    x = x_b + free * (A.T @ nu)
    # a wrong active set moves the re-solve further than the tolerance that chose it
    agree = jnp.max(jnp.abs(sg(x) - x_hat)) <= tol
    return clip_to(jnp.where(agree, x, x_hat), lower, upper)


def singular_segments(q, chart: str):
    """(n,) bool: alpha is singular (theta = pi, 2 pi; :func:`singular_curvature`)."""
    k = q if chart == "curvature" else to_curvature(q)
    ks = k.reshape(-1, 3)
    return singular_curvature(ks, default_singular_tol(ks.dtype))


def allocate_actuators(robot: Robot, q, tau, *, chart: str = "paper"):
    """Least-norm actuator vector that produces generalized forces ``tau`` at ``q``.

    ``min |f|^2 + |T|^2`` over the chamber forces ``f`` (4n,) within the robot's force
    bounds and the tendon tensions ``0 <= T <= tension_bound`` (m,) such that
    ``g(q) f - J_l(q)^T T = tau`` (module docstring, docs/tendons.md §7). Without
    tendons this is sub-map 1 and :func:`pccjax.allocate` (eq. 7, 9). Where ``tau``
    cannot be produced: the least-norm vector among those closest in wrench (least
    squares on the chambers' wrench equations within the bounds), ``feasible`` False. Segments at a singular alpha
    (theta = pi, 2 pi) are released (their chambers at 0) and reported infeasible, as in
    :func:`pccjax.control_forces`.

    Args:
      robot: the robot (n segments, m tendons).
      q: (3n,) configuration in ``chart``.
      tau: (3n,) generalized forces in ``chart`` (the demand, e.g. ``K q + G(q)`` to
        hold ``q``).

    Returns:
      ``(u, feasible)``: (4n + m,) chamber forces then tensions
      (:func:`pccjax.actuator_vector`'s order) and (n,) bools.
    """
    check_chart(chart)
    q = check_config(robot, q, chart)
    tau = check_config(robot, tau, chart, "tau")
    return _allocate_actuators_jit(robot, q, tau, chart=chart)


@functools.partial(jax.jit, static_argnames=("chart",))
def _allocate_actuators_jit(robot: Robot, q, tau, *, chart: str):
    dtype = jnp.result_type(q, tau, robot.rest_length)
    q, tau = q.astype(dtype), tau.astype(dtype)
    singular = singular_segments(q, chart)
    if robot.tendons.count:
        u, _, _, feasible = allocate_tendon_robot(robot, q, tau, chart, singular)
        return u, feasible
    w0, _ = segment_wrench_map(robot, q, tau, chart, singular)
    f, feasible = allocate(robot, w0)
    return f, feasible & ~singular
