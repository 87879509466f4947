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
n_checked, n_accepted, status, n_evaluated, index``; no box: NaN corners, objective
``-inf``, status ``"no candidate passed"``); :func:`trial_box` gives one trial's box and
check key, so that a sequential loop reproduces the draws. Random draws: trial ``t`` of
Alg. 1 uses ``jax.random.fold_in(key, t)``, split into a box key (32 random bits per
coordinate, so float32 and float64 draw the same boxes) and a check key; sample ``j`` of
Alg. 2 with check key ``c`` is ``q_lb + (q_ub - q_lb) * u``, ``u = threefry_2x32(c, j m2 +
arange(m2))[:3n] * 2^-32`` (``m2`` = 3n rounded up to even; 32 random bits per coordinate,
float32 keeps the top 24), so ``n_check * m2`` must stay below 2^32. (These are
``jax.random``'s and ``jax.extend.random``'s functions, computed bit for bit by
:mod:`pccjax._threefry`, whose unrolled rounds compile ~5x faster on CPU.)
Everything is pure and jit/vmap-able except :func:`find_feasible_box`, a host loop over
fixed-size device batches. The batched checks use a fused kernel (:func:`_fast_margins`:
shared S, C, A per segment, gravity by a chain recursion) that computes the same margins
as :func:`config_margins` (to ~1e-14; both are tested against the NumPy reference);
:func:`config_margins` itself is the differentiable path built on the library's
kinematics, for gradient-based searches.

Singular configurations: alpha is singular where ``sin(theta_i) = 0`` with
``theta_i != 0`` (theta = pi, 2 pi). A segment with ``|sin(theta_i) / theta_i| <=
singular_tol`` and ``theta_i > 1`` (default ``sqrt(eps)`` of the dtype) has actuation margin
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

from ._actuation import SINGULAR_MARGIN, alpha_inv_curvature, alpha_inv_paper, default_singular_tol
from ._allocation import admissible_margin
from . import _chain
from ._dynamics import stiffness_diag
from ._kinematics import segment_rt, to_curvature
from ._robot import Robot
from ._scenario import Scenario, padded_for_evaluation as _padded_for_evaluation, unpadded as _unpadded
from ._trig import sincos
from . import _threefry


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
    outside = _safe_norm(jnp.maximum(d, 0.0))
    inside = jnp.minimum(jnp.max(d, axis=-1), 0.0)
    return jnp.where(empty, jnp.asarray(jnp.inf, outside.dtype), outside + inside)


def _clearance(scenario: Scenario, pts):
    """(n_obs + n_sph, P) signed distances of points pts (P, 3)."""
    boxes = jax.vmap(lambda b: box_signed_distance(pts, b))(scenario.obstacles)  # (n_obs, P)
    spheres = _safe_norm(pts[None, :, :] - scenario.sphere_centers[:, None, :]) - scenario.sphere_radii[:, None]
    return jnp.concatenate([boxes, spheres], axis=0)


def _singular(theta, singular_tol: float):
    """(n,) bool: ``|sin(theta) / theta| <= singular_tol`` away from theta = 0."""
    s, _ = sincos(theta)
    return (jnp.abs(s) <= singular_tol * jnp.abs(theta)) & (theta * theta > 1.0)


def _actuation_margin(robot: Robot, q, x, tau, variant: str, singular_tol: float):
    """Admissible margins (n,) of ``alpha^-1 tau`` per segment, x in the variant's chart."""
    n = robot.n_segments
    qs = q.reshape(n, 3)
    th = qs[:, 1]
    singular = _singular(th, singular_tol)
    xs = x.reshape(n, 3)
    if variant == "curvature":
        safe = jnp.stack([jnp.full_like(th, 0.5 * math.pi), jnp.zeros_like(th), xs[:, 2]], axis=-1)
        inv = alpha_inv_curvature
    else:
        safe = jnp.stack([qs[:, 0], jnp.full_like(th, 0.5 * math.pi), qs[:, 2]], axis=-1)
        inv = alpha_inv_paper
    xs_safe = jnp.where(singular[:, None], safe, xs)
    wrench = jax.vmap(lambda xi, length, ti: inv(xi, length) @ ti)(xs_safe, robot.rest_length, tau.reshape(n, 3))
    margin = admissible_margin(robot, wrench)
    return jnp.where(singular, jnp.asarray(SINGULAR_MARGIN, margin.dtype), margin)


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


def _margins(robot: Robot, scenario: Scenario, q, variant: str, singular_tol: float) -> Margins:
    """Unchecked :func:`config_margins` for one configuration (the batched kernel).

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
    return Margins(
        actuation=_actuation_margin(robot, q, x, tau, variant, singular_tol),
        clearance=_clearance(scenario, pts),
        target=-jax.vmap(lambda b: box_signed_distance(pts[2 * n - 1], b))(scenario.targets),
        limits=jnp.minimum(q - scenario.q_lower, scenario.q_upper - q),
    )


# ---------------------------------------------------------------------------------------
# Fast kernel for the batched checks (same quantities, shared trigonometry)
# ---------------------------------------------------------------------------------------
#
# design.md section 11: XLA recomputes transcendental functions in every consumer, so
# the sample check computes S, C, A (and the derivative functions D, E) of every
# segment once, from one sincos(theta / 2), and gets the gravity force from the chain
# recursion below instead of reverse mode over the whole chain.
#
# With the frames (R_j, o_j) of the segment bases, the local end rotation rho_j, end
# offset t_j and arc centroid a_j of segment j (all functions of its own k_j), and
# g_j = R_j^T g, the gravitational energy's dependence on k_j is
#     U_j(k_j) = -g_j . (m_j a_j + M_{>j} t_j + rho_j P_{>j}),
# where M_{>j} is the mass beyond segment j and P_{>j} its first moment in frame j+1,
# P_{>j-1} = m_j a_j + M_{>j} t_j + rho_j P_{>j}, P_{>n-1} = 0. So G_j = dU_j/dk_j needs
# only the local Jacobians of a, t, rho (forward mode, 3 tangents, all segments at once).

_N_SERIES = 10


def _series_coeffs(fn):
    return [fn(k) for k in range(_N_SERIES)]


# Maclaurin coefficients in u = theta^2 (k-th term (-u)^k ...)
_CS = _series_coeffs(lambda k: (-1) ** k / math.factorial(2 * k + 1))  # S
_CC = _series_coeffs(lambda k: (-1) ** k / math.factorial(2 * k + 2))  # C
_CA = _series_coeffs(lambda k: (-1) ** k / math.factorial(2 * k + 3))  # A
# D = (S - 2C)/u = 2 C'(u), E = (C - 3A)/u = 2 A'(u)
_CD = _series_coeffs(lambda k: (-1) ** (k + 1) * (1 / math.factorial(2 * k + 3) - 2 / math.factorial(2 * k + 4)))
_CE = _series_coeffs(lambda k: (-1) ** (k + 1) * (1 / math.factorial(2 * k + 4) - 3 / math.factorial(2 * k + 5)))


def _horner(u, coeffs):
    acc = jnp.full_like(u, coeffs[-1])
    for c in reversed(coeffs[:-1]):
        acc = acc * u + c
    return acc


def _sca_values(u):
    """S, C, A, D, E of u = theta^2 (entire), series below u = 1, closed forms above."""
    small = u < 1.0
    us = jnp.where(u < 2.0, u, 0.0)
    ul = jnp.where(u > 0.5, u, 1.0)
    t = jnp.sqrt(ul)
    sh, ch = sincos(0.5 * t)
    S_l = 2.0 * sh * ch / t
    C_l = 2.0 * sh * sh / ul
    A_l = (t - 2.0 * sh * ch) / (ul * t)
    pick = lambda series, closed: jnp.where(small, series, closed)
    S = pick(_horner(us, _CS), S_l)
    C = pick(_horner(us, _CC), C_l)
    A = pick(_horner(us, _CA), A_l)
    D = pick(_horner(us, _CD), (S_l - 2.0 * C_l) / ul)
    E = pick(_horner(us, _CE), (C_l - 3.0 * A_l) / ul)
    return S, C, A, D, E


@jax.custom_jvp
def _sca(u):
    """(S, C, A) with derivatives S' = -(C - A)/2, C' = D/2, A' = E/2 from one pass."""
    S, C, A, _, _ = _sca_values(u)
    return S, C, A


@_sca.defjvp
def _sca_jvp(primals, tangents):
    (u,), (du,) = primals, tangents
    S, C, A, D, E = _sca_values(u)
    return (S, C, A), (-0.5 * (C - A) * du, 0.5 * D * du, 0.5 * E * du)


def _local_parts(k_i, length):
    """rho (3, 3), t (3,), a (3,) of one segment, and (S, A) for the actuation map."""
    kx, ky, dl = k_i[0], k_i[1], k_i[2]
    L = length + dl
    u = kx * kx + ky * ky
    S, C, A = _sca(u)
    rho = jnp.stack(
        [
            jnp.stack([1 - kx * kx * C, -kx * ky * C, -kx * S]),
            jnp.stack([-kx * ky * C, 1 - ky * ky * C, -ky * S]),
            jnp.stack([kx * S, ky * S, 1 - u * C]),
        ]
    )
    t = L * jnp.stack([-kx * C, -ky * C, S])
    a = L * jnp.stack([-kx * A, -ky * A, C])
    return (rho, t, a), (S, A)


def _fast_margins(robot: Robot, scenario: Scenario, q, variant: str, singular_tol: float) -> Margins:
    """:func:`config_margins` for one configuration, fused (the Alg. 2 kernel)."""
    n = robot.n_segments
    dtype = q.dtype
    qs = q.reshape(n, 3)
    k = to_curvature(q).reshape(n, 3)
    L0 = robot.rest_length
    eye = jnp.eye(3, dtype=dtype)

    def parts_and_jac(k_i, length):
        f = lambda x: _local_parts(x, length)[0]
        primal, tang = jax.vmap(lambda v: jax.jvp(f, (k_i,), (v,)), out_axes=(None, -1))(eye)
        _, (S, A) = _local_parts(k_i, length)
        return primal, tang, S, A

    (rho, t, a), (drho, dt, da), S, A = jax.vmap(parts_and_jac)(k, L0)
    # mid points: the same arc with theta/2, L/2
    Sm, Cm, _ = _sca(0.25 * (k[:, 0] ** 2 + k[:, 1] ** 2))
    Lh = 0.5 * (L0 + k[:, 2])
    t_mid = Lh[:, None] * jnp.stack([-0.5 * k[:, 0] * Cm, -0.5 * k[:, 1] * Cm, Sm], axis=-1)
    # forward chain: frames, check points, gravity in each base frame
    Rw, ow = eye, jnp.zeros(3, dtype=dtype)
    pts, gs = [], []
    for j in range(n):
        gs.append(Rw.T @ robot.gravity)
        pts.append(ow + Rw @ t_mid[j])
        ow = ow + Rw @ t[j]
        pts.append(ow)
        if j + 1 < n:
            Rw = Rw @ rho[j]
    pts = jnp.stack(pts)
    # backward recursion for the gravity force in the curvature chart
    m = robot.mass
    P = jnp.zeros(3, dtype=dtype)
    M = jnp.zeros((), dtype=dtype)
    G = [None] * n
    for j in reversed(range(n)):
        dW = m[j] * da[j] + M * dt[j] + jnp.einsum("abc,b->ac", drho[j], P)  # (3, 3 coords)
        G[j] = -(gs[j] @ dW)
        P = m[j] * a[j] + M * t[j] + rho[j] @ P
        M = M + m[j]
    Gk = jnp.concatenate(G)
    if variant == "curvature":
        x = k.reshape(-1)
        tau = (Gk + stiffness_diag(robot, "curvature") * x).reshape(n, 3)
        singular = _singular(qs[:, 1], singular_tol)
        S_safe = jnp.where(singular, 1.0, S)
        kx, ky = k[:, 0], k[:, 1]
        L = L0 + k[:, 2]
        r = 1.0 / S_safe
        tx, ty, tz = tau[:, 0], tau[:, 1], tau[:, 2]
        wx = (kx * ky * A * tx - (1 - ky * ky * A) * ty + L * A * ky * tz) * r
        wy = ((1 - kx * kx * A) * tx - kx * ky * A * ty - L * A * kx * tz) * r
        wz = tz * r
        margin = admissible_margin(robot, jnp.stack([wx, wy, wz], axis=-1))
        actuation = jnp.where(singular, jnp.asarray(SINGULAR_MARGIN, margin.dtype), margin)
    else:
        E = jax.vmap(_chain.dk_dq)(qs)
        Gq = jnp.einsum("nab,na->nb", E, Gk.reshape(n, 3)).reshape(-1)
        tau = Gq + stiffness_diag(robot, "paper") * q
        actuation = _actuation_margin(robot, q, q, tau, "paper", singular_tol)
    return Margins(
        actuation=actuation,
        clearance=_clearance(scenario, pts),
        target=-jax.vmap(lambda b: box_signed_distance(pts[2 * n - 1], b))(scenario.targets),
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
        generalized inverse, eq. 7, discontinuous at theta = 0; design.md section 5).
      singular_tol: segments with ``|sin(theta)/theta| <= singular_tol`` (theta > 1) are singular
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
    tol = default_singular_tol(q.dtype) if singular_tol is None else float(singular_tol)
    m = _margins_jit(robot, _padded_for_evaluation(scenario), q, variant=variant, singular_tol=tol)
    clearance, target = _unpadded(scenario, m.clearance, m.target)
    return m._replace(clearance=clearance, target=target)


# scenarios padded to bucketed counts share one executable (padded_for_evaluation)
_margins_jit = jax.jit(_margins, static_argnames=("variant", "singular_tol"))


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


# ---------------------------------------------------------------------------------------
# Algorithm 2: CheckInclusion
# ---------------------------------------------------------------------------------------


class Inclusion(NamedTuple):
    """Result of Algorithm 2 for one box.

    Attributes:
      included: bool, the box passed: inside the limits, contains every target
        configuration, every sample feasible and every target reached.
      all_feasible: bool, every sample satisfied the actuation (eq. 18), obstacle
        and limit constraints (non-strict, see :func:`is_feasible`).
      reached: (n_t,) bool, some sample's tip lies in target box j.
      contains: bool, every target configuration lies in the box (closed).
      within_limits: bool, the box lies inside the scenario's limits.
      worst_margin: scalar, the smallest :func:`min_margin` over the samples.
    """

    included: jax.Array
    all_feasible: jax.Array
    reached: jax.Array
    contains: jax.Array
    within_limits: jax.Array
    worst_margin: jax.Array


def _raw_key(key):
    key = jnp.asarray(key) if not isinstance(key, jax.Array) else key
    if jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        return jax.random.key_data(key)
    return key


def _bits_to_uniform(bits, dtype):
    """uint32 -> U[0, 1): ``bits * 2^-32`` (float32: the top 24 bits times 2^-24)."""
    if jnp.dtype(dtype) == jnp.float32:
        return (bits >> 8).astype(jnp.float32) * jnp.float32(2.0**-24)
    return bits.astype(dtype) * jnp.asarray(2.0**-32, dtype)


def _sample(check_key, j, q_lb, q_ub):
    """Sample j of Alg. 2 for a box: ``q_lb + (q_ub - q_lb) u`` (3n,).

    ``u = threefry_2x32(check_key, j m2 + [0, ..., m2 - 1])[:3n] * 2^-32`` with
    ``m2 = 3n`` rounded up to even: one counter-mode Threefry hash per sample (as
    ``jax.random.bits`` does internally, without its key derivation), 32 random bits
    per coordinate (float32 keeps the top 24).
    """
    m = q_lb.shape[0]
    m2 = m + (m % 2)
    counters = jnp.asarray(j, jnp.uint32) * jnp.uint32(m2) + jnp.arange(m2, dtype=jnp.uint32)
    bits = _threefry.threefry_2x32(check_key, counters)[:m]
    return q_lb + (q_ub - q_lb) * _bits_to_uniform(bits, q_lb.dtype)


def _check_counter_range(robot: Robot, n_check: int):
    m = 3 * robot.n_segments
    if int(n_check) * (m + m % 2) >= 2**32:
        raise ValueError(f"n_check: at most {(2**32 - 1) // (m + m % 2)} samples per box for {robot.n_segments} segments")


def _sample_verdict(robot, scenario, variant, check_key, j, q_lb, q_ub):
    """(feasible bool, reached (n_t,) bool, min margin) of sample j of a box."""
    q = _sample(check_key, j, q_lb, q_ub)
    m = _fast_margins(robot, scenario, q, variant, default_singular_tol(q.dtype))
    worst = min_margin(m)
    return worst >= 0, targets_reached(m), worst


def _box_checks(scenario, q_lb, q_ub):
    """(contains the target configurations, within the limits) of a box."""
    qt = scenario.target_configurations
    contains = jnp.all((qt >= q_lb[None, :]) & (qt <= q_ub[None, :]))
    within = jnp.all((q_lb >= scenario.q_lower) & (q_ub <= scenario.q_upper) & (q_lb <= q_ub))
    return contains, within


@functools.lru_cache(maxsize=64)
def _sample_evaluator(variant: str, chunk_size: int, devices: tuple | None, one_box: bool = False):
    """Batched (over samples, sharded over devices) verdict function:
    (robot, scenario, keys (S, 2), j (S,), lb (S, 3n), ub (S, 3n)) -> per-sample
    (feasible (S,), reached (S, n_t), worst (S,)). With ``one_box`` the key and the box
    are shared by all samples (not batched): memory is O(S) bytes, not O(S n).
    Called from the host it compiles with :func:`pccjax.compiler_options`
    (:func:`pccjax._batching.host_jit`)."""
    from ._batching import batched, host_jit

    def one(robot, scenario, check_key, j, q_lb, q_ub):
        feasible, reached, worst = _sample_verdict(robot, scenario, variant, check_key, j, q_lb, q_ub)
        # one extra always-True column: lax.map(batch_size=...) fails on zero-size outputs
        return feasible, jnp.concatenate([reached, jnp.ones((1,), bool)]), worst

    axes = (None, None, None, 0, None, None) if one_box else (None, None, 0, 0, 0, 0)
    run = batched(one, in_axes=axes, chunk_size=chunk_size, devices=devices)

    @host_jit
    def evaluate(*args):
        feasible, reached, worst = run(*args)
        return feasible, reached[:, :-1], worst

    return evaluate


def _validate_box(robot, name_lb, q_lb, name_ub, q_ub):
    m = 3 * robot.n_segments
    for name, x in ((name_lb, q_lb), (name_ub, q_ub)):
        if np.shape(x) != (m,):
            raise ValueError(f"{name}: expected shape ({m},), got {np.shape(x)}")
    if not isinstance(q_lb, jax.core.Tracer) and not isinstance(q_ub, jax.core.Tracer):
        lb, ub = np.asarray(q_lb, dtype=np.float64), np.asarray(q_ub, dtype=np.float64)
        if np.isnan(lb).any() or np.isnan(ub).any():
            raise ValueError(f"{name_lb}/{name_ub}: contain NaN")
        if (lb > ub).any():
            i = int(np.argmax(lb > ub))
            raise ValueError(f"{name_lb}: {name_lb}[{i}] = {lb[i]} is above {name_ub}[{i}] = {ub[i]}")


def check_inclusion(
    key,
    robot: Robot,
    scenario: Scenario,
    q_lb,
    q_ub,
    n_check: int,
    *,
    variant: str = "curvature",
    chunk_size: int = 1024,
    devices=None,
) -> Inclusion:
    """Algorithm 2 (corrected, design.md section 8): is the box I(q_lb, q_ub) feasible?

    Draws ``n_check`` configurations uniformly in the box (sample ``j``: the
    counter-mode Threefry draw of the module docstring) and accepts the box iff every
    sample satisfies the actuation constraint (eq. 18, non-strict: the cone boundary is admissible) and
    keeps every check point out of every obstacle (line 11: *any* point in *any*
    obstacle rejects), every target box is reached by some sample (one flag per
    target, all starting False), the box contains every target configuration and lies
    inside the limits. All samples are evaluated (batched with ``vmap`` in chunks,
    sharded over ``devices``); the result equals the printed loop's early exit.

    Args:
      key: a PRNG key.
      robot, scenario: the robot and the scenario.
      q_lb, q_ub: (3n,) the box's corners (paper chart).
      n_check: number of samples N_check (static int >= 1).
      variant: steady-state wrench variant (see :func:`config_margins`).
      chunk_size: samples per ``vmap`` chunk on each device.
      devices: devices to shard the samples over (default ``jax.devices()``).

    Returns:
      :class:`Inclusion`. Memory is about 15 bytes per sample (the per-sample
      verdicts), so 10^7 samples fit in well under 1 GB.
    """
    if not isinstance(n_check, (int, np.integer)) or n_check < 1:
        raise ValueError(f"n_check: must be a positive int, got {n_check!r}")
    _check_counter_range(robot, n_check)
    if variant not in VARIANTS:
        raise ValueError(f"variant: must be one of {VARIANTS}, got {variant!r}")
    _check_scenario(robot, scenario)
    _validate_box(robot, "q_lb", q_lb, "q_ub", q_ub)
    scenario, padded, q_lb, q_ub = _inclusion_inputs(scenario, q_lb, q_ub, jnp.dtype(robot.dtype))
    key = _raw_key(key)
    check = _inclusion_checker(variant, int(chunk_size), None if devices is None else tuple(devices))
    return check(robot, scenario, padded, key, q_lb, q_ub, n_check=int(n_check))


@functools.lru_cache(maxsize=64)
def _inclusion_checker(variant: str, chunk_size: int, devices: tuple | None):
    """Alg. 2 after the input checks as one executable per ``n_check``: the sample
    indices, the sharded evaluator and the verdict (separately they compiled three
    more small executables, ~0.3 s of the first call). Called from the host it
    compiles with :func:`pccjax.compiler_options` (:func:`pccjax._batching.host_jit`)."""
    from ._batching import host_jit

    evaluate = _sample_evaluator(variant, chunk_size, devices, True)

    @functools.partial(host_jit, static_argnames=("n_check",))
    def check(robot, scenario, padded, key, q_lb, q_ub, n_check):
        j = jnp.arange(n_check, dtype=jnp.uint32)
        feasible, reached, worst = evaluate(robot, padded, key, j, q_lb, q_ub)
        return _inclusion_verdict(scenario, q_lb, q_ub, feasible, reached, worst)

    return check


# The bookkeeping around the sample evaluator, each as one executable: run eagerly it
# compiled 38 tiny executables on the first call (about 1.5 s of check_inclusion's
# first-call time, measured with jax_log_compiles).
@functools.partial(jax.jit, static_argnames=("dtype",))
def _inclusion_inputs(scenario, q_lb, q_ub, dtype):
    scenario = jax.tree.map(lambda x: jnp.asarray(x, dtype=dtype), scenario)
    q_lb, q_ub = jnp.asarray(q_lb, dtype=dtype), jnp.asarray(q_ub, dtype=dtype)
    return scenario, _padded_for_evaluation(scenario), q_lb, q_ub


def _inclusion_verdict(scenario, q_lb, q_ub, feasible, reached, worst):
    reached = reached[:, : scenario.n_targets]
    contains, within = _box_checks(scenario, q_lb, q_ub)
    all_feasible = jnp.all(feasible)
    reached_any = jnp.any(reached, axis=0)
    included = all_feasible & jnp.all(reached_any) & contains & within
    return Inclusion(included, all_feasible, reached_any, contains, within, jnp.min(worst))


# ---------------------------------------------------------------------------------------
# Algorithm 1: FindFeasibleBox
# ---------------------------------------------------------------------------------------

MODES = ("paper", "anchored")
STATUS_FOUND = "found"
STATUS_NONE = "no candidate passed"


class BoxResult(NamedTuple):
    """Result of :func:`find_feasible_box` (Algorithm 1).

    Attributes:
      q_lb, q_ub: (3n,) the largest accepted box; NaN-filled when no candidate passed
        (the corrected initialization: there is no box to return).
      objective: ``1/2 ||q_ub - q_lb||^2`` of that box, ``-inf`` when none passed.
      n_checked: candidate boxes that the sequential algorithm passes to Alg. 2
        (those larger than the optimum so far, line 6).
      n_accepted: of those, how many passed (each became the new optimum).
      status: ``"found"`` or ``"no candidate passed"``.
      n_evaluated: configurations actually evaluated (the work done: candidates that
        cannot beat the optimum are skipped and a candidate is dropped at its first
        infeasible sample, which changes no result).
      index: the trial index of the returned box (-1 when none).
    """

    q_lb: np.ndarray
    q_ub: np.ndarray
    objective: float
    n_checked: int
    n_accepted: int
    status: str
    n_evaluated: int
    index: int


def _trial_box(key, trial, q_lower, q_upper, anchor, mode: str):
    """Candidate box of trial ``trial`` (Alg. 1 lines 4-5 or anchored) and its check key.

    The trial key ``fold_in(key, trial)`` is split into a box key and a check key;
    ``u = bits(box key, (2, 3n), uint32) * 2^-32`` (``jax.random``'s functions, computed by
    :mod:`pccjax._threefry`, bit for bit) (float32: top 24 bits, so both
    dtypes draw the same boxes up to float32 rounding). Paper: ``lb = qlo + (qhi - qlo) u0``,
    ``ub = lb + (qhi - lb) u1``; anchored: ``lb = qlo + (qT - qlo) u0``,
    ``ub = qT + (qhi - qT) u1``.
    """
    box_key, check_key = _threefry.split2(_threefry.fold_in(key, trial))
    u = _bits_to_uniform(_threefry.bits(box_key, (2,) + q_lower.shape), q_lower.dtype)
    if mode == "paper":
        lb = q_lower + (q_upper - q_lower) * u[0]
        ub = lb + (q_upper - lb) * u[1]
    else:
        lb = q_lower + (anchor - q_lower) * u[0]
        ub = anchor + (q_upper - anchor) * u[1]
    return lb, ub, check_key


def _objective(q_lb, q_ub):
    d = q_ub - q_lb
    return 0.5 * jnp.sum(d * d, axis=-1)


def _trial_boxes(key, trials, scenario: Scenario, anchor, mode: str):
    """Boxes (T, 3n) x 2, check keys (T, 2), objectives (T,), contain flags (T,)."""
    return _trial_boxes_jit(key, trials, scenario.q_lower, scenario.q_upper, scenario.target_configurations, anchor, mode)


@functools.partial(jax.jit, static_argnames=("mode",))
def _trial_boxes_jit(key, trials, q_lower, q_upper, qt, anchor, mode: str):
    # only the arrays it needs: scenarios that differ in obstacles share the executable
    lb, ub, ck = jax.vmap(lambda t: _trial_box(key, t, q_lower, q_upper, anchor, mode))(trials)
    contains = jax.vmap(lambda a, b: jnp.all((qt >= a[None, :]) & (qt <= b[None, :])))(lb, ub)
    return lb, ub, ck, _objective(lb, ub), contains


def trial_box(key, scenario: Scenario, trial: int, *, mode: str = "paper", anchor=None):
    """The candidate box and check key of one trial of :func:`find_feasible_box`.

    ``check_inclusion(check_key, robot, scenario, q_lb, q_ub, n_check)`` then gives that
    trial's Alg. 2 verdict; this is how the sequential reference reproduces the draws.

    Returns:
      ``(q_lb (3n,), q_ub (3n,), check_key)``.
    """
    anchor = _resolve_anchor(scenario, mode, anchor)
    lb, ub, ck, _, _ = _trial_boxes(_raw_key(key), jnp.array([trial], dtype=jnp.uint32), scenario, anchor, mode)
    return lb[0], ub[0], ck[0]


def _resolve_anchor(scenario: Scenario, mode: str, anchor):
    if mode not in MODES:
        raise ValueError(f"mode: must be one of {MODES}, got {mode!r}")
    m = jnp.shape(scenario.q_lower)[0]
    dtype = np.asarray(scenario.q_lower).dtype
    if mode == "paper":
        return np.zeros((m,), dtype=dtype)
    if anchor is None:
        if scenario.n_target_configurations == 0:
            raise ValueError("anchor: mode 'anchored' needs an anchor or a scenario target configuration")
        anchor = scenario.target_configurations[0]
    a = np.asarray(anchor, dtype=np.float64)
    if a.shape != (m,):
        raise ValueError(f"anchor: expected shape ({m},), got {a.shape}")
    lo, hi = np.asarray(scenario.q_lower), np.asarray(scenario.q_upper)
    if np.isnan(a).any() or (a < lo).any() or (a > hi).any():
        raise ValueError("anchor: must lie inside the scenario's limits (and not be NaN)")
    return a.astype(dtype)


def _rounds(n_check: int, first: int = 8, growth: int = 8):
    """Sample ranges [a, b) evaluated in turn, so a candidate is dropped early."""
    out, a, size = [], 0, first
    while a < n_check:
        b = min(n_check, a + size)
        out.append((a, b))
        a, size = b, size * growth
    return out


class _Progress:
    def __init__(self, enabled, total, label="find_feasible_box"):
        import sys
        import time

        self.enabled, self.total, self.label = enabled, total, label
        self.t0, self.time, self.stream = time.perf_counter(), time.perf_counter, sys.stderr
        self.shown = False

    def update(self, done, best, n_checked):
        elapsed = self.time() - self.t0
        if self.enabled is False or (self.enabled is None and elapsed < 2.0):
            return
        pct = 100.0 * done / max(self.total, 1)
        self.stream.write(
            f"\r{self.label}: trial {done}/{self.total} ({pct:5.1f}%), "
            f"checked {n_checked}, best {best:.4g}, {elapsed:.1f} s"
        )
        self.stream.flush()
        self.shown = True

    def close(self):
        if self.shown:
            self.stream.write("\n")
            self.stream.flush()


def find_feasible_box(
    key,
    robot: Robot,
    scenario: Scenario,
    *,
    n_trials: int,
    n_check: int,
    mode: str = "paper",
    anchor=None,
    variant: str = "curvature",
    chunk_size: int = 1024,
    trials_per_step: int = 4096,
    samples_per_call: int = 32768,
    progress: bool | None = None,
    devices=None,
) -> BoxResult:
    """Algorithm 1 (corrected, design.md section 8): a large feasible box.

    For trial ``t = 0 .. n_trials - 1`` a candidate box is drawn (:func:`trial_box`;
    ``mode="paper"``: lines 4-5, ``lb ~ U(q_lower, q_upper)``, ``ub ~ U(lb, q_upper)``;
    ``mode="anchored"``: ``lb ~ U(q_lower, q_T)``, ``ub ~ U(q_T, q_upper)`` around the
    anchor ``q_T``); if it is larger than the optimum so far (line 6) it is checked by
    Algorithm 2 (:func:`check_inclusion` with the trial's check key) and, if included,
    becomes the optimum (lines 9-10, with the erratum ``q_ub^opt <- q~_ub``). The
    optimum starts as "no box" (objective ``-inf``), not as the limits.

    The result equals that sequential loop for the same key (tested), but the work is
    batched: trials are drawn ``trials_per_step`` at a time; a trial that cannot beat
    the optimum of the previous steps is skipped (it would be skipped by line 6), and
    the samples of the others are evaluated in rounds (8, 64, 512, ... samples) in
    fixed-size device calls (``samples_per_call``, ``vmap`` in chunks of ``chunk_size``,
    sharded over ``devices``), dropping a trial at its first infeasible round; the
    sequential bookkeeping (line 6, counts) is then replayed on the host. Memory does
    not grow with ``n_trials``. Host loop: not jit-able.

    Args:
      key: a PRNG key.
      robot, scenario: the robot and the scenario.
      n_trials: N_trials (>= 1).
      n_check: N_check per box (>= 1).
      mode: ``"paper"`` or ``"anchored"``.
      anchor: (3n,) q_T for ``"anchored"``; default the scenario's first target
        configuration.
      variant: steady-state wrench variant (see :func:`config_margins`).
      chunk_size: samples per ``vmap`` chunk on each device.
      trials_per_step: trials drawn per host step.
      samples_per_call: samples per device call (one compiled shape).
      progress: print a progress line to stderr after each step: ``True``, ``False``,
        or ``None`` (default: only once the run has taken 2 s).
      devices: devices to shard over (default ``jax.devices()``).

    Returns:
      :class:`BoxResult` (NumPy arrays and Python numbers).
    """
    for name, v in (("n_trials", n_trials), ("n_check", n_check), ("chunk_size", chunk_size),
                    ("trials_per_step", trials_per_step), ("samples_per_call", samples_per_call)):
        if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < 1:
            raise ValueError(f"{name}: must be a positive int, got {v!r}")
    if variant not in VARIANTS:
        raise ValueError(f"variant: must be one of {VARIANTS}, got {variant!r}")
    _check_counter_range(robot, n_check)
    _check_scenario(robot, scenario)
    scenario = jax.tree.map(lambda x: np.asarray(x, dtype=robot.dtype), scenario)
    anchor = _resolve_anchor(scenario, mode, anchor)
    key = _raw_key(key)
    evaluate = _sample_evaluator(variant, int(chunk_size), None if devices is None else tuple(devices))
    padded = _padded_for_evaluation(scenario)
    n_t = scenario.n_targets
    m = jnp.shape(scenario.q_lower)[0]
    S = int(samples_per_call)
    T = int(trials_per_step)
    rounds = _rounds(int(n_check))

    best, best_lb, best_ub, best_index = -np.inf, None, None, -1
    n_checked = n_accepted = n_evaluated = 0
    bar = _Progress(progress, n_trials)
    for t0 in range(0, n_trials, T):
        count = min(T, n_trials - t0)
        trials = np.arange(t0, t0 + T, dtype=np.uint32)  # fixed shape; extra trials ignored
        lb, ub, ck, obj, contains = (np.asarray(x) for x in _trial_boxes(key, trials, scenario, anchor, mode))
        lb, ub, ck, obj, contains = lb[:count], ub[:count], ck[:count], obj[:count].astype(np.float64), contains[:count]
        alive = (obj > best) & contains  # others are skipped by line 6 or fail for sure
        reached = np.zeros((count, n_t), dtype=bool)
        for a, b in rounds:
            live = np.nonzero(alive)[0]
            r = b - a
            per_group = max(1, S // r)  # trials per group: about S sample tasks at a time
            for g0 in range(0, live.size, per_group):
                idx = live[g0:g0 + per_group]
                tr = np.repeat(idx, r)  # sample tasks, trial-major
                js = np.tile(np.arange(a, b, dtype=np.uint32), idx.size)
                feas = np.empty(tr.size, dtype=bool)
                reach = np.empty((tr.size, n_t), dtype=bool)
                for c0 in range(0, tr.size, S):
                    sl = slice(c0, min(c0 + S, tr.size))
                    tt, jj = tr[sl], js[sl]
                    pad = S - tt.size
                    if pad:
                        tt = np.concatenate([tt, np.repeat(tt[-1:], pad)])
                        jj = np.concatenate([jj, np.repeat(jj[-1:], pad)])
                    # NumPy inputs go to their shards directly (device arrays compiled resharding copies)
                    f, rch, _ = evaluate(robot, padded, ck[tt], jj, lb[tt], ub[tt])
                    n_evaluated += S - pad
                    feas[sl] = np.asarray(f)[: S - pad]
                    reach[sl] = np.asarray(rch)[: S - pad, :n_t]
                alive[idx] = feas.reshape(idx.size, r).all(axis=1)
                reached[idx] |= reach.reshape(idx.size, r, n_t).any(axis=1)
        included = alive & reached.all(axis=1)
        for i in range(count):  # replay lines 6-10 in order
            if obj[i] > best:
                n_checked += 1
                if included[i]:
                    n_accepted += 1
                    best, best_lb, best_ub, best_index = float(obj[i]), lb[i], ub[i], t0 + i
        bar.update(t0 + count, best, n_checked)
    bar.close()
    if best_index < 0:
        nan = np.full((m,), np.nan)
        return BoxResult(nan, nan.copy(), -np.inf, n_checked, n_accepted, STATUS_NONE, n_evaluated, -1)
    return BoxResult(best_lb, best_ub, best, n_checked, n_accepted, STATUS_FOUND, n_evaluated, best_index)
