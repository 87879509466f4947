"""Optimal control allocation, *sub-map 2* of the paper (Sec. IV, eq. 2, 9-16).

Given the local wrench ``tau_xyz = (tau_x, tau_y, f_z)`` of a segment (obtained from
the generalized forces by *sub-map 1*, ``tau_xyz = alpha^-1 tau``, eq. 7), find the
chamber forces of least norm that produce it (eq. 9)::

    min_f ||f||^2   s.t.   M f = tau_xyz,   lower <= f <= upper

with the paper's chamber matrix ``M`` (eq. 4, :func:`pccjax.chamber_matrix`).

Four chambers: ``M`` has the unit null vector
``n = [1, 1, -1, -1] / 2``; every solution of ``M f = tau`` is ``f0 + z n`` with
``f0 = M^+ tau`` and ``f0 . n = 0``, so ``||f||^2 = ||f0||^2 + z^2``. The box is an
interval ``[z_lo, z_hi]`` of ``z``, the optimum is ``z* = clip(0, z_lo, z_hi)`` and the
wrench is producible iff ``z_lo <= z_hi``. This is the paper's piecewise-linear law:
eq. 15 for vacuum (``f <= 0``, five regions: ``z* = 0`` or one of four chambers at 0)
and eq. 16 for pressure (``f >= 0``). The paper's ``z_i`` of eq. 11 is ``-z/2`` here.

Other layouts (``k`` chambers, ``3 <= k <= 8``): the null space has dimension ``k - 3``
and the problem is solved exactly by enumerating the ``3^k`` active sets (each chamber
free, at its lower or at its upper bound), see :func:`allocate_layout`.

Wrenches that cannot be produced: every allocation function returns the admissible
force that is closest in wrench, ``argmin ||M f - tau||^2`` over the box, and among
those minimizers the one of least norm (the wrench ``M f`` is then the Euclidean
projection of ``tau`` onto the set of producible wrenches; ``(tau_x, tau_y)`` in N m and
``f_z`` in N are compared unweighted), flagged ``feasible = False``. The returned ``f``
is clipped to the box, so it never violates its bounds, not even by round-off.

Everything is pure ``jax.numpy``: ``jit``/``vmap``/``grad``-able, finite values and
gradients also for infinite bounds, in float32 and float64 (the promoted dtype of the
inputs).
"""

from __future__ import annotations

import functools
import itertools
import math

import jax
import jax.numpy as jnp
import numpy as np

from pccjax._src.actuation.chambers import chamber_matrix
from pccjax._src.model.robot import Robot
from pccjax._src.actuation.active_set import LEVI, active_codes_upto2, clip_to, closest_candidates, fixed_values, float_dtype, select_index


# Chamber j at angle a_j (from the local x axis, towards y) of the cross-section, at
# distance d_j: position p_j = d_j (cos a_j, sin a_j), and an axial force f_j produces
# the moment p_j x (0, 0, f_j) = (d_j sin a_j, -d_j cos a_j, 0) f_j. The paper's M
# (eq. 4) is exactly this with chamber 1 on +x, 2 on -x, 3 on +y, 4 on -y:
PAPER_LAYOUT_ANGLES = (0.0, math.pi, 0.5 * math.pi, 1.5 * math.pi)
"""Angles [rad] of the four chambers that reproduce the paper's M (eq. 4) with
:func:`chamber_matrix_from_layout` (all at distance Delta): chamber 1 on +x, 2 on -x,
3 on +y, 4 on -y."""

_NULL4 = (0.5, 0.5, -0.5, -0.5)  # unit null vector of the 4-chamber M
def force_bounds(robot: Robot):
    """Per-chamber force bounds of a robot.

    ``robot.actuation == "vacuum"``: ``-force_bound <= f <= 0``; ``"pressure"``:
    ``0 <= f <= force_bound``; ``force_bound = inf`` gives the paper's one-sided
    constraint (``-inf`` resp. ``+inf``).

    Args:
      robot: the robot (``n`` segments).

    Returns:
      ``(lower, upper)``, each (n, 4), in the robot's dtype.
    """
    fb = jnp.asarray(robot.force_bound)
    ones = jnp.ones(fb.shape + (4,), dtype=fb.dtype)
    bound = fb[:, None] * ones
    zero = jnp.zeros_like(ones)
    if robot.actuation == "vacuum":
        return -bound, zero
    return zero, bound


def admissible_margin(robot: Robot, tau_xyz):
    """Margin of producibility of the local wrenches (the set of eq. 15/16).

    Per segment with ``D = Delta_i``, ``F = force_bound_i``:

    - vacuum (``-F <= f <= 0``)::

        min(-D tau_z - |tau_x| - |tau_y|,             # the cone of eq. 15, F = inf
            D F - |tau_x|,  D F - |tau_y|,
            D (tau_z + 4 F) - |tau_x| - |tau_y|)

    - pressure (``0 <= f <= F``), mirrored (eq. 16)::

        min(D tau_z - |tau_x| - |tau_y|,
            D F - |tau_x|,  D F - |tau_y|,
            D (4 F - tau_z) - |tau_x| - |tau_y|)

    Terms with ``F = inf`` are ``+inf`` and drop out, so for the paper's unbounded
    vacuum robot the margin is exactly ``-Delta tau_z - |tau_x| - |tau_y|``. These are
    the facets of the polytope ``M [lower, upper]^4`` (from ``z_lo <= z_hi``, see
    :func:`segment_margin`). The margin is in N m, concave, piecewise linear, and
    ``>= 0`` exactly when the wrench is producible (non-strict: the boundary is
    admissible). Note that the paper's ``A_i`` ("in R^{3x3}") cannot describe the
    vacuum cone, which has four facets.

    Args:
      robot: the robot.
      tau_xyz: (n, 3) local wrenches ``(tau_x, tau_y, f_z)`` per segment.

    Returns:
      (n,) margins.
    """
    _check_wrenches(robot, tau_xyz)
    return _admissible_margin_jit(robot, tau_xyz)


@jax.jit
def _admissible_margin_jit(robot: Robot, tau_xyz):
    return margin_at_bound(robot.actuation, robot.delta, robot.force_bound, jnp.asarray(tau_xyz))


def margin_at_bound(actuation: str, delta, force_bound, tau):
    """:func:`admissible_margin` of wrenches tau (n, 3) for chamber distances
    ``delta`` (n,) and force bounds ``force_bound`` (n,) [N] (``inf``: unbounded)."""
    D = jnp.asarray(delta)
    F = jnp.asarray(force_bound)
    bounded = jnp.isfinite(F)
    F = jnp.where(bounded, F, 0.0)  # double where: finite gradients for F = inf
    tx, ty, tz = tau[:, 0], tau[:, 1], tau[:, 2]
    ax, ay = jnp.abs(tx), jnp.abs(ty)
    if actuation == "vacuum":
        cone = -D * tz - ax - ay
        far = D * (tz + 4 * F) - ax - ay
    else:
        cone = D * tz - ax - ay
        far = D * (4 * F - tz) - ax - ay
    DF = D * F
    terms = jnp.stack([DF - ax, DF - ay, far])
    terms = jnp.where(bounded[None, :], terms, jnp.inf)
    return jnp.minimum(cone, jnp.min(terms, axis=0))


def required_force(robot: Robot, tau_xyz):
    """The chamber force each local wrench needs: the smallest bound ``F`` [N] at
    which it is producible (``-F <= f <= 0`` for vacuum, ``0 <= f <= F`` for
    pressure), if it is producible at all (the cone of :func:`admissible_margin`
    with ``force_bound = inf``).

    From the facets of :func:`admissible_margin`: ``F = max(|tau_x|, |tau_y|,
    (|tau_x| + |tau_y| -+ Delta f_z) / 4) / Delta`` (``-`` for vacuum). Every
    allocation of the wrench within the bounds needs at least ``F`` in some chamber,
    and :func:`allocate` with ``force_bound = F`` uses exactly ``F`` (the least-norm
    allocation without a bound may use more). Positively homogeneous of degree 1.

    Args:
      robot: the robot (its ``delta`` and ``actuation``).
      tau_xyz: (n, 3) local wrenches per segment.

    Returns:
      (n,) [N], >= 0.
    """
    _check_wrenches(robot, tau_xyz)
    return _required_force_jit(robot, tau_xyz)


@jax.jit
def _required_force_jit(robot: Robot, tau_xyz):
    return force_needed(robot.actuation, robot.delta, jnp.asarray(tau_xyz))


def force_needed(actuation: str, delta, tau):
    """:func:`required_force` of wrenches tau (n, 3) for chamber distances delta (n,)."""
    D = jnp.asarray(delta)
    ax, ay = jnp.abs(tau[:, 0]), jnp.abs(tau[:, 1])
    dz = D * tau[:, 2]
    axial = 0.25 * (ax + ay - dz) if actuation == "vacuum" else 0.25 * (ax + ay + dz)
    return jnp.maximum(jnp.maximum(ax, ay), axial) / D


def check_bounds(lower, upper, k):
    for name, b in (("lower", lower), ("upper", upper)):
        if np.shape(b) not in ((), (k,)):
            raise ValueError(f"{name}: expected shape () or ({k},), got {np.shape(b)}")


def broadcast_bounds(lower, upper, k, dtype):
    return (jnp.broadcast_to(jnp.asarray(lower, dtype=dtype), (k,)),
            jnp.broadcast_to(jnp.asarray(upper, dtype=dtype), (k,)))


def check_tau(tau):
    if np.shape(tau) != (3,):
        raise ValueError(f"tau_xyz: expected shape (3,), got {np.shape(tau)}")


def _check_wrenches(robot: Robot, tau_xyz):
    n = robot.n_segments
    if np.shape(tau_xyz) != (n, 3):
        raise ValueError(f"tau_xyz: expected shape ({n}, 3), got {np.shape(tau_xyz)}")


# The public functions check shapes on the inputs' metadata, then call one jitted core:
# run eagerly, their few hundred small operations would each compile an executable of
# their own on a first call (seconds) and dispatch one by one after it.


# The twelve facets of M [l, u] (4 chambers), from z_lo <= z_hi: with p = 2 D f0, the
# bounds on s = z / 2 (times 2 D) are, from below, 2 D l_i - p_i (i = 1, 2) and
# p_j - 2 D u_j (j = 3, 4), from above 2 D u_i - p_i and p_j - 2 D l_j; each (upper,
# lower) pair gives one inequality (pairs inside a group scaled by 1/2):
#   term = D (B_u u + B_l l) + c_x tau_x + c_y tau_y + c_z D tau_z >= 0.
_FACET_BU = np.array(
    [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 0, 1], [0, 0, 1, 0],
     [2, 0, 2, 0], [2, 0, 0, 2], [0, 2, 2, 0], [0, 2, 0, 2]] + [[0, 0, 0, 0]] * 4,
    dtype=np.float64,
)
_FACET_BL = np.array(
    [[0, -1, 0, 0], [-1, 0, 0, 0], [0, 0, -1, 0], [0, 0, 0, -1]] + [[0, 0, 0, 0]] * 4
    + [[-2, 0, -2, 0], [-2, 0, 0, -2], [0, -2, -2, 0], [0, -2, 0, -2]],
    dtype=np.float64,
)
_FACET_C = np.array(  # columns: tau_x, tau_y, D tau_z
    [[0, 1, 0], [0, -1, 0], [1, 0, 0], [-1, 0, 0],
     [-1, 1, -1], [1, 1, -1], [-1, -1, -1], [1, -1, -1],
     [1, -1, 1], [-1, -1, 1], [1, 1, 1], [-1, 1, 1]],
    dtype=np.float64,
)


def _segment_margin(tau, D, l, u):
    dtype = tau.dtype
    fl, fu = jnp.isfinite(l), jnp.isfinite(u)
    l = jnp.where(fl, l, 0.0)  # double where: finite gradients for infinite bounds
    u = jnp.where(fu, u, 0.0)
    Bu, Bl = jnp.asarray(_FACET_BU, dtype), jnp.asarray(_FACET_BL, dtype)
    t = jnp.stack([tau[0], tau[1], D * tau[2]])
    vals = D * (Bu @ u + Bl @ l) + jnp.asarray(_FACET_C, dtype) @ t
    n_inf = jnp.abs(Bu) @ (~fu).astype(dtype) + jnp.abs(Bl) @ (~fl).astype(dtype)
    return jnp.min(jnp.where(n_inf > 0, jnp.inf, vals))


def segment_margin(tau_xyz, delta, lower, upper):
    """Producibility margin of one 4-chamber segment with per-chamber bounds.

    ``M [lower, upper]`` (eq. 4) is the polytope of the twelve linear inequalities
    obtained from ``z_lo <= z_hi`` (module docstring), one per pair of bounds on ``z``;
    the margin is their minimum (in N m), ``>= 0`` exactly when ``tau_xyz`` is
    producible. Infinite bounds drop their inequalities.

    Args:
      tau_xyz: (3,) local wrench.
      delta: scalar Delta [m].
      lower, upper: (4,) (or scalars) chamber force bounds, ``lower <= upper``,
        entries may be infinite.

    Returns:
      scalar margin.
    """
    dtype = float_dtype(tau_xyz, delta, lower, upper)
    check_tau(tau_xyz)
    check_bounds(lower, upper, 4)
    return _segment_margin_jit(tau_xyz, delta, lower, upper, dtype=dtype)


@functools.partial(jax.jit, static_argnames=("dtype",))
def _segment_margin_jit(tau_xyz, delta, lower, upper, *, dtype):
    l, u = broadcast_bounds(lower, upper, 4, dtype)
    return _segment_margin(jnp.asarray(tau_xyz, dtype=dtype), jnp.asarray(delta, dtype=dtype), l, u)


# ---------------------------------------------------------------------------
# Four chambers: closed form (eq. 15/16)
# ---------------------------------------------------------------------------


def _closed_form4(tau, D, l, u):
    tx, ty, tz = tau[0], tau[1], tau[2]
    a, b, c = tx / (2 * D), ty / (2 * D), tz / 4
    f0 = jnp.stack([c - b, c + b, c + a, c - a])  # M^+ tau
    # f0 + z n in [l, u], n = [1, 1, -1, -1] / 2
    z_lo = jnp.max(jnp.stack([2 * (l[0] - f0[0]), 2 * (l[1] - f0[1]),
                              2 * (f0[2] - u[2]), 2 * (f0[3] - u[3])]))
    z_hi = jnp.min(jnp.stack([2 * (u[0] - f0[0]), 2 * (u[1] - f0[1]),
                              2 * (f0[2] - l[2]), 2 * (f0[3] - l[3])]))
    z = jnp.minimum(jnp.maximum(jnp.zeros_like(z_lo), z_lo), z_hi)
    n = jnp.asarray(_NULL4, dtype=f0.dtype)
    return f0 + z * n, z_lo, z_hi


def _allocate4(tau, D, l, u, feasible):
    """The closed form where the wrench is producible, else the closest admissible
    force (:func:`closest_candidates` and :func:`select_index`). The active set is chosen on constants and only
    its candidate is recomputed differentiably: the same values, and a derivative
    through the branch taken only (not through the 72 candidates)."""
    f_closed, _, _ = _closed_form4(tau, D, l, u)
    M = chamber_matrix(D)
    codes, oa, ob = active_codes_upto2(M.shape[1])
    sg = jax.lax.stop_gradient
    tau_c, M_c, l_c, u_c = sg(tau), sg(M), sg(l), sg(u)
    _, bad_fix, bscale = fixed_values(codes, l_c, u_c)
    oa, ob = jnp.asarray(oa, M.dtype), jnp.asarray(ob, M.dtype)
    idx = select_index(tau_c, M_c, l_c, u_c, codes, closest_candidates(tau_c, M_c, l_c, u_c, codes, oa, ob), bad_fix, bscale)
    one = lambda c: c[idx][None]
    f_far = closest_candidates(tau, M, l, u, one(jnp.asarray(codes)), one(oa), one(ob))[0]
    return clip_to(jnp.where(feasible, f_closed, clip_to(f_far, l, u)), l, u)


def allocate_segment(tau_xyz, delta, lower, upper):
    """Optimal allocation for one 4-chamber segment (eq. 9, solved as eq. 15/16).

    Solves ``min ||f||^2  s.t.  M f = tau_xyz,  lower <= f <= upper`` exactly, with
    ``M = chamber_matrix(delta)`` (eq. 4), by the closed form ``f = M^+ tau + z* n``,
    ``z* = clip(0, z_lo, z_hi)`` (module docstring).

    If the wrench is not producible, ``f`` is the admissible force closest in wrench
    (least-norm minimizer of ``||M f - tau_xyz||^2`` over the box) and ``feasible``
    is False. It is found exactly by the active-set enumeration of
    :func:`allocate_layout`, restricted to the 72 active sets with at most two free
    chambers (any three columns of eq. 4 are independent, so the free columns at a
    residual minimizer, which satisfy ``M_S^T (M f - tau) = 0``, number at most two).

    Args:
      tau_xyz: (3,) local wrench ``(tau_x, tau_y, f_z)`` [N m, N m, N].
      delta: scalar chamber distance Delta [m], > 0.
      lower, upper: (4,) or scalar force bounds [N]; may be infinite, e.g. vacuum
        ``lower = -inf`` (or ``-f_max``), ``upper = 0``; pressure mirrored.

    Returns:
      ``(f, feasible)``: (4,) chamber forces within the bounds, and a bool scalar,
      True iff :func:`segment_margin` ``>= 0`` (then ``M f = tau_xyz`` up to
      round-off).
    """
    dtype = float_dtype(tau_xyz, delta, lower, upper)
    check_tau(tau_xyz)
    if np.shape(delta) != ():
        raise ValueError(f"delta: expected a scalar, got shape {np.shape(delta)}")
    check_bounds(lower, upper, 4)
    return _allocate_segment_jit(tau_xyz, delta, lower, upper, dtype=dtype)


@functools.partial(jax.jit, static_argnames=("dtype",))
def _allocate_segment_jit(tau_xyz, delta, lower, upper, *, dtype):
    tau, D = jnp.asarray(tau_xyz, dtype=dtype), jnp.asarray(delta, dtype=dtype)
    l, u = broadcast_bounds(lower, upper, 4, dtype)
    feasible = _segment_margin(tau, D, l, u) >= 0
    return _allocate4(tau, D, l, u, feasible), feasible


def allocate(robot: Robot, tau_xyz):
    """Optimal allocation for every segment of a robot (*sub-map 2*, eq. 2 via eq. 9).

    Bounds from :func:`force_bounds` (``robot.actuation``, ``robot.force_bound``),
    chamber distances ``robot.delta``; each segment is solved by
    :func:`allocate_segment` (eq. 15 for vacuum, eq. 16 for pressure).

    Args:
      robot: the robot (n segments).
      tau_xyz: (n, 3) local wrenches per segment.

    Returns:
      ``(f, feasible)``: (4n,) chamber forces ``[f_1,1 .. f_1,4, f_2,1, ...]`` and
      (n,) bools, ``feasible == (admissible_margin(robot, tau_xyz) >= 0)``.
      Infeasible segments get the admissible force closest in wrench.
    """
    _check_wrenches(robot, tau_xyz)
    return _allocate_jit(robot, tau_xyz, dtype=float_dtype(tau_xyz, robot.delta))


@functools.partial(jax.jit, static_argnames=("dtype",))
def _allocate_jit(robot: Robot, tau_xyz, *, dtype):
    n = robot.n_segments
    tau = jnp.asarray(tau_xyz, dtype=dtype)
    lower, upper = force_bounds(robot)
    feasible = admissible_margin(robot, tau) >= 0
    f = jax.vmap(_allocate4)(
        tau,
        jnp.asarray(robot.delta, dtype=dtype),
        lower.astype(dtype),
        upper.astype(dtype),
        feasible,
    )
    return f.reshape(4 * n), feasible


# ---------------------------------------------------------------------------
# General layouts: exact active-set enumeration
# ---------------------------------------------------------------------------


for _i, _j, _k in itertools.permutations(range(3)):
    LEVI[_i, _j, _k] = np.linalg.det(np.eye(3)[[_i, _j, _k]])


