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

from ._actuation import chamber_matrix
from ._robot import Robot

# Chamber j at angle a_j (from the local x axis, towards y) of the cross-section, at
# distance d_j: position p_j = d_j (cos a_j, sin a_j), and an axial force f_j produces
# the moment p_j x (0, 0, f_j) = (d_j sin a_j, -d_j cos a_j, 0) f_j. The paper's M
# (eq. 4) is exactly this with chamber 1 on +x, 2 on -x, 3 on +y, 4 on -y:
PAPER_LAYOUT_ANGLES = (0.0, math.pi, 0.5 * math.pi, 1.5 * math.pi)
"""Angles [rad] of the four chambers that reproduce the paper's M (eq. 4) with
:func:`chamber_matrix_from_layout` (all at distance Delta): chamber 1 on +x, 2 on -x,
3 on +y, 4 on -y."""

MAX_LAYOUT_CHAMBERS = 8

_NULL4 = (0.5, 0.5, -0.5, -0.5)  # unit null vector of the 4-chamber M
_KAPPA = 256.0  # tolerances are _KAPPA * eps * (a scale of the problem)


def _float_dtype(*xs):
    # sequences (a tuple of angles) as arrays: result_type reads a tuple as a dtype spec
    dt = jnp.result_type(*(np.asarray(x) if isinstance(x, (list, tuple)) else x for x in xs))
    if not jnp.issubdtype(dt, jnp.floating):
        dt = jnp.zeros(()).dtype
    return dt


def _clip(x, lo, hi):
    # like jnp.clip, but on a tie x == hi (an active bound) the whole derivative goes
    # to x (jnp.minimum would split it half and half between x and hi)
    return jnp.where(x > hi, hi, jnp.where(x < lo, lo, x))


def _eps(dtype):
    return float(jnp.finfo(dtype).eps)


# ---------------------------------------------------------------------------
# Bounds and margins (eq. 15/16: the admissible set of wrenches)
# ---------------------------------------------------------------------------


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


def _check_bounds(lower, upper, k):
    for name, b in (("lower", lower), ("upper", upper)):
        if np.shape(b) not in ((), (k,)):
            raise ValueError(f"{name}: expected shape () or ({k},), got {np.shape(b)}")


def _broadcast_bounds(lower, upper, k, dtype):
    return (jnp.broadcast_to(jnp.asarray(lower, dtype=dtype), (k,)),
            jnp.broadcast_to(jnp.asarray(upper, dtype=dtype), (k,)))


def _check_tau(tau):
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
    dtype = _float_dtype(tau_xyz, delta, lower, upper)
    _check_tau(tau_xyz)
    _check_bounds(lower, upper, 4)
    return _segment_margin_jit(tau_xyz, delta, lower, upper, dtype=dtype)


@functools.partial(jax.jit, static_argnames=("dtype",))
def _segment_margin_jit(tau_xyz, delta, lower, upper, *, dtype):
    l, u = _broadcast_bounds(lower, upper, 4, dtype)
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
    codes, oa, ob = _codes_upto2(M.shape[1])
    sg = jax.lax.stop_gradient
    tau_c, M_c, l_c, u_c = sg(tau), sg(M), sg(l), sg(u)
    _, bad_fix, bscale = _fixed_values(codes, l_c, u_c)
    oa, ob = jnp.asarray(oa, M.dtype), jnp.asarray(ob, M.dtype)
    idx = select_index(tau_c, M_c, l_c, u_c, codes, closest_candidates(tau_c, M_c, l_c, u_c, codes, oa, ob), bad_fix, bscale)
    one = lambda c: c[idx][None]
    f_far = closest_candidates(tau, M, l, u, one(jnp.asarray(codes)), one(oa), one(ob))[0]
    return _clip(jnp.where(feasible, f_closed, _clip(f_far, l, u)), l, u)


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
    dtype = _float_dtype(tau_xyz, delta, lower, upper)
    _check_tau(tau_xyz)
    if np.shape(delta) != ():
        raise ValueError(f"delta: expected a scalar, got shape {np.shape(delta)}")
    _check_bounds(lower, upper, 4)
    return _allocate_segment_jit(tau_xyz, delta, lower, upper, dtype=dtype)


@functools.partial(jax.jit, static_argnames=("dtype",))
def _allocate_segment_jit(tau_xyz, delta, lower, upper, *, dtype):
    tau, D = jnp.asarray(tau_xyz, dtype=dtype), jnp.asarray(delta, dtype=dtype)
    l, u = _broadcast_bounds(lower, upper, 4, dtype)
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
    return _allocate_jit(robot, tau_xyz, dtype=_float_dtype(tau_xyz, robot.delta))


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


def _sincos_quadrant(a):
    # sin, cos with the reduction by exact multiples of pi/2, so that the float
    # angles k * pi/2 give exact 0 and +-1 (sin(math.pi) would be 1.2e-16).
    half_pi = jnp.asarray(0.5 * math.pi, dtype=a.dtype)
    k = jnp.round(a / half_pi)
    r = a - k * half_pi
    q = jnp.mod(k, 4)
    s, c = jnp.sin(r), jnp.cos(r)
    sin = jnp.where(q == 0, s, jnp.where(q == 1, c, jnp.where(q == 2, -s, -c)))
    cos = jnp.where(q == 0, c, jnp.where(q == 1, -s, jnp.where(q == 2, -c, s)))
    return sin, cos


def chamber_matrix_from_layout(angles, distances):
    """Chamber matrix of an arbitrary layout (generalizes eq. 4).

    Chamber j sits at angle ``a_j`` (from the segment's local x axis towards y) and
    distance ``d_j`` from the axis; its axial force ``f_j`` produces the moment
    ``(d_j sin a_j, -d_j cos a_j)`` and the axial force ``f_j``. With
    :data:`PAPER_LAYOUT_ANGLES` ``= (0, pi, pi/2, 3 pi/2)`` and all ``d_j = Delta`` this
    is exactly the paper's ``M`` (eq. 4); multiples of ``pi/2`` give exact zeros.

    Args:
      angles: (k,) chamber angles [rad].
      distances: (k,) (or scalar) chamber distances [m].

    Returns:
      (3, k) matrix with ``tau_xyz = M f``.
    """
    dtype = _float_dtype(angles, distances)
    a = jnp.asarray(angles, dtype=dtype)
    if a.ndim != 1:
        raise ValueError(f"angles: expected shape (k,), got {a.shape}")
    d = jnp.asarray(distances, dtype=dtype)
    if d.shape not in ((), a.shape):
        raise ValueError(f"distances: expected shape () or {a.shape}, got {d.shape}")
    d = jnp.broadcast_to(d, a.shape)
    s, c = _sincos_quadrant(a)
    # (+ 0.0 turns the -0.0 of exact zeros into +0.0)
    return jnp.stack([d * s + 0.0, -(d * c) + 0.0, jnp.ones_like(a)])


@functools.lru_cache(maxsize=None)
def _codes(k):
    # every chamber free (0), at its lower (1) or at its upper (2) bound
    return np.array(list(itertools.product((0, 1, 2), repeat=k)), dtype=np.int8)


# Levi-Civita symbol: adj(A)_ij = 1/2 e_imn e_jpq A_pm A_qn (cofactor transpose)
_LEVI = np.zeros((3, 3, 3))
for _i, _j, _k in itertools.permutations(range(3)):
    _LEVI[_i, _j, _k] = np.linalg.det(np.eye(3)[[_i, _j, _k]])


def _adj3(A):
    e = jnp.asarray(_LEVI, A.dtype)
    adj = 0.5 * jnp.einsum("imn,jpq,...pm,...qn->...ij", e, e, A, A)
    det = jnp.einsum("...ij,...ji->...", A, adj) / 3.0
    return adj, det


def _least_norm_lsq(M, free, r, dtype):
    """Least-norm least-squares solution ``f_S = M_S^+ r`` for every free set.

    ``M_S`` is ``M`` with the fixed columns zeroed (``free`` (c, k) of 0/1), and
    ``f_S = M_S^T G^+ r`` with ``G = M_S M_S^T`` (3x3, any rank). The rank is decided
    on the row-normalized ``G`` (invariant to the units of the wrench) from its
    characteristic coefficients; then rank 3: the (normalized) adjugate inverse;
    rank 2: ``G^+ = (t (I - adj(G) / c2) - G) / c2`` (Cayley-Hamilton on the range,
    ``t = tr G``, ``c2 = tr adj G``, ``adj(G) / c2`` the null projector); rank 1:
    ``G^+ = G / t^2``; rank 0: 0. Denominators are guarded in every branch, so
    values and gradients stay finite.
    """
    eps = _eps(dtype)
    tau_rank = eps ** 0.75
    G = jnp.einsum("ik,ck,jk->cij", M, free, M)  # (c, 3, 3)
    row = jnp.sqrt(jnp.sum(M * M, axis=1))
    srow = jnp.where(row > 0, 1.0 / jnp.where(row > 0, row, 1.0), 1.0)  # (3,)
    S2 = srow[:, None] * srow[None, :]
    Gn = G * S2[None]
    adj_n, det_n = _adj3(Gn)
    t1 = jnp.trace(Gn, axis1=-2, axis2=-1)
    t2 = jnp.trace(adj_n, axis1=-2, axis2=-1)
    rank3 = det_n > tau_rank * t1 ** 3
    rank2 = ~rank3 & (t2 > tau_rank * t1 ** 2)
    rank1 = ~rank3 & ~rank2 & (t1 > tau_rank)
    # rank 3: G^-1 = S Gn^-1 S
    inv3 = adj_n * S2[None] / jnp.where(rank3, det_n, 1.0)[:, None, None]
    # adj(G) = S adj(Gn) S / det(S)^2
    adj_g = adj_n * (S2 / jnp.prod(srow) ** 2)[None]
    tg = jnp.trace(G, axis1=-2, axis2=-1)
    c2 = jnp.where(rank2, jnp.trace(adj_g, axis1=-2, axis2=-1), 1.0)[:, None, None]
    eye = jnp.eye(3, dtype=dtype)[None]
    pinv2 = (tg[:, None, None] * (eye - adj_g / c2) - G) / c2
    t_1 = jnp.where(rank1, tg, 1.0)[:, None, None]
    pinv1 = G / (t_1 * t_1)
    Gp = jnp.where(
        rank3[:, None, None], inv3,
        jnp.where(rank2[:, None, None], pinv2, jnp.where(rank1[:, None, None], pinv1, 0.0)),
    )
    nu = jnp.einsum("cij,cj->ci", Gp, r)
    return free * (nu @ M)  # (c, k)


def _fixed_values(codes, l, u):
    at_lo, at_hi = codes == 1, codes == 2
    fin_l, fin_u = jnp.isfinite(l), jnp.isfinite(u)
    l_safe = jnp.where(fin_l, l, 0.0)
    u_safe = jnp.where(fin_u, u, 0.0)
    fixed = jnp.where(at_lo, l_safe[None, :], jnp.where(at_hi, u_safe[None, :], 0.0))
    bad_fix = (at_lo & ~fin_l[None, :]) | (at_hi & ~fin_u[None, :])  # (c, k)
    bscale = jnp.maximum(jnp.max(jnp.abs(l_safe)), jnp.max(jnp.abs(u_safe)))
    return fixed, bad_fix, bscale


def select_index(tau, M, l, u, codes, f, bad_fix, bscale):
    """Index of the candidate (among ``f`` (c, k)) that :func:`_select` picks: the
    least-norm one that lies in the box and satisfies the KKT conditions of
    ``min ||M f - tau||^2`` (gradient ``g = M^T (M f - tau)`` zero on free chambers,
    ``>= 0`` at lower and ``<= 0`` at upper bounds), within round-off tolerances; if
    round-off left no valid candidate, the least violating one."""
    dtype = M.dtype
    k = M.shape[1]
    eps = _eps(dtype)
    free_b, at_lo = codes == 0, codes == 1
    e = f @ M.T - tau[None, :]  # (c, 3)
    g = e @ M  # (c, k)
    # violations in units of the round-off tolerances; valid when none exceeds 1
    tiny = jnp.finfo(dtype).tiny
    m_norm = jnp.sqrt(jnp.sum(M * M))
    tau_norm = jnp.sqrt(jnp.sum(tau * tau))
    fmax = jnp.max(jnp.abs(f), axis=1, keepdims=True)  # (c, 1)
    tol_f = _KAPPA * eps * (fmax + bscale) + tiny
    tol_g = _KAPPA * eps * m_norm * (m_norm * fmax * math.sqrt(k) + tau_norm) + tiny
    g_viol = jnp.where(free_b, jnp.abs(g), jnp.where(at_lo, -g, g))
    v = jnp.maximum(jnp.maximum(l[None, :] - f, f - u[None, :]) / tol_f, g_viol / tol_g)
    viol = jnp.max(jnp.where(bad_fix, jnp.inf, v), axis=1)  # (c,)
    valid = viol <= 1.0
    key = jnp.where(valid, jnp.sum(f * f, axis=1), jnp.inf)
    i_best = jnp.argmin(key)
    return jnp.where(valid[i_best], i_best, jnp.argmin(viol))


def _select(tau, M, l, u, codes, f, bad_fix, bscale):
    """The candidate of :func:`select_index`, clipped to the box, and the
    residual-based producibility flag."""
    dtype = M.dtype
    idx = select_index(tau, M, l, u, codes, f, bad_fix, bscale)
    f_best = _clip(f[idx], l, u)
    e_best = M @ f_best - tau
    res = jnp.sqrt(jnp.sum(e_best * e_best))
    f_norm = jnp.sqrt(jnp.sum(f_best * f_best))
    feasible = res <= _KAPPA * _eps(dtype) * (jnp.sqrt(jnp.sum(M * M)) * f_norm + jnp.sqrt(jnp.sum(tau * tau)))
    return f_best, feasible


def _enumerate(tau, M, l, u):
    """Exact lexicographic solution by enumeration of the ``3^k`` active sets.

    Returns the least-norm minimizer of ``||M f - tau||^2`` over ``l <= f <= u``
    (when ``tau`` is producible: the least-norm ``f`` with ``M f = tau``) and the
    residual-based producibility flag.

    Why this is exact: the solution ``f*`` has a free set ``S`` (the chambers strictly
    inside their bounds) and the others at a bound; restricted to that face it is the
    least-norm least-squares solution on the free columns, which is one candidate.
    Every candidate that lies in the box and satisfies the first-order conditions of
    the residual problem minimizes the residual; among them the one of least norm is
    ``f*`` (the least-norm element of the convex set of minimizers is unique).
    """
    codes = _codes(M.shape[1])
    fixed, bad_fix, bscale = _fixed_values(codes, l, u)
    r = tau[None, :] - fixed @ M.T  # (c, 3)
    free = jnp.asarray(codes == 0, M.dtype)
    f = _least_norm_lsq(M, free, r, M.dtype) + fixed  # (c, k)
    return _select(tau, M, l, u, codes, f, bad_fix, bscale)


@functools.lru_cache(maxsize=None)
def _codes_upto2(k):
    codes = _codes(k)
    codes = codes[(codes == 0).sum(axis=1) <= 2]
    onehot_a = np.zeros(codes.shape)
    onehot_b = np.zeros(codes.shape)
    for c, row in enumerate(codes):
        free = np.flatnonzero(row == 0)
        if len(free) >= 1:
            onehot_a[c, free[0]] = 1.0
        if len(free) == 2:
            onehot_b[c, free[1]] = 1.0
    return codes, onehot_a, onehot_b


def closest_candidates(tau, M, l, u, codes, oa, ob):
    """Least-squares candidates (c, k) of the active sets ``codes`` (c, k) with at
    most two free chambers, marked by the one-hot rows ``oa``, ``ob`` (c, k): on each
    face the residual ``||M f - tau||`` is minimized by a 2x2 (or 1x1) solve in
    closed form.

    This is :func:`_enumerate` restricted to at most two free chambers: at a wrench
    that cannot be produced the residual ``e != 0`` satisfies ``M_S^T e = 0`` on the
    free set, so ``rank M_S <= 2``; when no three chambers are collinear in the
    cross-section (the paper's layout: any three columns of eq. 4 are independent) the
    free set has at most two chambers. Exact for the infeasible case only.
    """
    fixed, _, _ = _fixed_values(codes, l, u)
    r = tau[None, :] - fixed @ M.T  # (c, 3)
    a, b = oa @ M.T, ob @ M.T  # free columns (zero when absent), (c, 3)
    ma, mb = jnp.any(oa > 0, axis=1), jnp.any(ob > 0, axis=1)
    aa, ab, bb = jnp.sum(a * a, 1), jnp.sum(a * b, 1), jnp.sum(b * b, 1)
    ar, br = jnp.sum(a * r, 1), jnp.sum(b * r, 1)
    det = jnp.where(mb, aa * bb - ab * ab, 1.0)
    det = jnp.where(det != 0, det, 1.0)
    aa_s = jnp.where(ma, aa, 1.0)
    aa_s = jnp.where(aa_s != 0, aa_s, 1.0)
    x = jnp.where(mb, (bb * ar - ab * br) / det, jnp.where(ma, ar / aa_s, 0.0))
    y = jnp.where(mb, (aa * br - ab * ar) / det, 0.0)
    return fixed + x[:, None] * oa + y[:, None] * ob


def allocate_layout(tau_xyz, M, lower, upper):
    """Optimal allocation for an arbitrary chamber layout (eq. 9 with a (3, k) M).

    Solves ``min ||f||^2  s.t.  M f = tau_xyz,  lower <= f <= upper`` exactly for
    ``3 <= k <= 8`` chambers by a static enumeration of the ``3^k`` active sets (each
    chamber free, at its lower or at its upper bound): for each, the least-norm
    least-squares solution on the free columns is computed in closed form (3x3
    adjugates, any rank), and the candidates that lie in the box and satisfy the KKT
    conditions of ``min ||M f - tau||^2`` are kept; the one of least norm is the
    solution (for a producible wrench, the unique optimum of eq. 9). For a wrench
    that is not producible this gives the admissible force closest in wrench, of
    least norm among those, flagged infeasible. With the paper's ``M`` it agrees with
    :func:`allocate_segment` (the paper's eq. 10-14 are this enumeration for k = 4).

    Cost: ``3^k`` candidates (6561 for k = 8) of a few hundred flops each per wrench.

    Args:
      tau_xyz: (3,) local wrench.
      M: (3, k) chamber matrix, e.g. from :func:`chamber_matrix_from_layout`.
      lower, upper: (k,) or scalar force bounds, may be infinite.

    Returns:
      ``(f, feasible)``: (k,) forces within the bounds, and a bool scalar (True iff
      the residual ``||M f - tau||`` is zero up to round-off).
    """
    dtype = _float_dtype(tau_xyz, M, lower, upper)
    _check_tau(tau_xyz)
    shape = np.shape(M)
    if len(shape) != 2 or shape[0] != 3:
        raise ValueError(f"M: expected shape (3, k), got {shape}")
    k = shape[1]
    if not 3 <= k <= MAX_LAYOUT_CHAMBERS:
        raise ValueError(f"M: expected 3 <= k <= {MAX_LAYOUT_CHAMBERS} chambers, got {k}")
    _check_bounds(lower, upper, k)
    return _allocate_layout_jit(tau_xyz, M, lower, upper, dtype=dtype)


@functools.partial(jax.jit, static_argnames=("dtype",))
def _allocate_layout_jit(tau_xyz, M, lower, upper, *, dtype):
    M = jnp.asarray(M, dtype=dtype)
    l, u = _broadcast_bounds(lower, upper, M.shape[1], dtype)
    return _enumerate(jnp.asarray(tau_xyz, dtype=dtype), M, l, u)
