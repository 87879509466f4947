"""Chain-structured evaluation of B(q), G(q) and C(q, qd) qd.

A point on segment i depends on q_1..q_i only, and a change of q_j moves every
segment beyond j rigidly, as the twist of frame S_j. So, as in the composite-rigid-
body algorithm, the distal segments enter B and G only through their mass, first
and second moments, summed from the tip; only a segment's own coordinates need its
node-level Jacobians. Everything is in the base frame; for each coordinate
``a`` of segment j:

    omega_ja (3,)  angular velocity of S_j per unit qd_ja,
    v0_ja (3,)     velocity, per unit qd_ja, of the base-frame point at the origin,

so a rigidly carried point x moves with ``v0_ja + omega_ja x x``.

:func:`inertial_force` (with :func:`node_velocities`) gives ``B a + C v`` in the
recursive Newton-Euler form, without forming B: the inverse dynamics that the
derivatives of :func:`pccjax.forward_dynamics` and the controller's compensation use.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from ._kinematics import as_curvature
from ._robot import Robot
from ._special import sca
from ._trig import sincos


class Segment(NamedTuple):
    """Quantities of all n segments in the base frame, stacked along a leading
    segment axis (c = a segment's 3 coordinates, m = quadrature nodes)."""

    omega: jax.Array  # (n, 3, c) angular velocity of S_j per coordinate
    v0: jax.Array  # (n, 3, c) velocity of the point at the origin per coordinate
    nodes: jax.Array  # (n, m, 3) quadrature node positions
    node_vel: jax.Array  # (n, m, 3, c) node velocities per own coordinate
    centroid: jax.Array  # (n, 3) exact arc centroid
    centroid_vel: jax.Array  # (n, 3, c) centroid velocity per own coordinate


def arc_centroid(k_i, length):
    """Exact centroid ``integral_0^1 t(s) ds = L (-kx A, -ky A, C)`` (3,) of one
    segment's arc, in the segment's base frame."""
    kx, ky, dl = k_i[0], k_i[1], k_i[2]
    S, C, A = sca(kx * kx + ky * ky)[0]
    return (length + dl) * jnp.stack([-kx * A, -ky * A, C])


def dk_dq(q_i):
    """E = dk/dq (3, 3) of one segment in the paper's chart."""
    s, c = sincos(q_i[0])
    th = q_i[1]
    z, o = jnp.zeros_like(th), jnp.ones_like(th)
    return jnp.stack(
        [jnp.stack([-th * s, c, z]), jnp.stack([th * c, s, z]), jnp.stack([z, z, o])]
    )


def _mm(A, B):
    """Batched small matrix product (..., a, b) x (..., b, c) as multiply-add (no dot)."""
    out = A[..., :, 0, None] * B[..., None, 0, :]
    for i in range(1, A.shape[-1]):
        out = out + A[..., :, i, None] * B[..., None, i, :]
    return out


def _mv(A, x):
    """Batched small matrix-vector product (..., a, b) x (..., b)."""
    out = A[..., :, 0] * x[..., 0, None]
    for i in range(1, A.shape[-1]):
        out = out + A[..., :, i] * x[..., i, None]
    return out


def _local(k, rest_length, s):
    """Closed-form local quantities of every segment, vectorized over segments.

    Args:
      k: (n, 3) curvature coordinates; rest_length (n,); s: (m,) node fractions.

    Returns (all in each segment's base frame; the last axis of a Jacobian is the
    segment's own curvature coordinate kx, ky, dL):
      rho (n, 3, 3) end rotation, t (n, 3) end offset, dt (n, 3, 3),
      p (n, m, 3) node offsets, dp (n, m, 3, 3), omega (n, 3, 3) angular velocity of
      the end frame, a (n, 3) arc centroid, da (n, 3, 3).

    With X = s kx, Y = s ky, l = s L and U = X^2 + Y^2, a point of the arc is
    ``l (-X C(U), -Y C(U), S(U))``; the end rotation is ``exp([w]x)`` with
    ``w = (ky, -kx, 0)``, so its angular velocity is ``J_l(w) dw`` with the left
    Jacobian ``J_l = I + C [w]x + A [w]x^2``.
    """
    dtype = k.dtype
    sp = jnp.concatenate([jnp.asarray(s, dtype).reshape(-1), jnp.ones(1, dtype)])  # (m+1,)
    kx, ky, dl = k[:, 0], k[:, 1], k[:, 2]
    L = rest_length + dl
    u = kx * kx + ky * ky
    us = (sp * sp)[None, :] * u[:, None]  # (n, m+1); the last column is u exactly
    (S, C, A), (S1, C1, A1) = sca(us, 1)
    X, Y = sp[None, :] * kx[:, None], sp[None, :] * ky[:, None]
    ell = sp[None, :] * L[:, None]
    shape = jnp.stack([-X * C, -Y * C, S], axis=-1)  # (n, m+1, 3)
    P = ell[..., None] * shape
    g = (sp[None, :] * ell)[..., None]
    dP = jnp.stack(
        [
            g * jnp.stack([-C - 2 * X * X * C1, -2 * X * Y * C1, 2 * X * S1], axis=-1),
            g * jnp.stack([-2 * X * Y * C1, -C - 2 * Y * Y * C1, 2 * Y * S1], axis=-1),
            sp[None, :, None] * shape,
        ],
        axis=-1,
    )  # (n, m+1, 3, 3)
    Se, Ce, Ae, Ce1, Ae1 = S[:, -1], C[:, -1], A[:, -1], C1[:, -1], A1[:, -1]
    z = jnp.zeros_like(kx)
    rho = jnp.stack(
        [
            jnp.stack([1 - kx * kx * Ce, -kx * ky * Ce, -kx * Se], axis=-1),
            jnp.stack([-kx * ky * Ce, 1 - ky * ky * Ce, -ky * Se], axis=-1),
            jnp.stack([kx * Se, ky * Se, 1 - u * Ce], axis=-1),
        ],
        axis=-2,
    )
    omega = jnp.stack(
        [
            jnp.stack([Ae * kx * ky, 1 - Ae * kx * kx, z], axis=-1),
            jnp.stack([Ae * ky * ky - 1, -Ae * kx * ky, z], axis=-1),
            jnp.stack([-Ce * ky, Ce * kx, z], axis=-1),
        ],
        axis=-2,
    )
    a = L[:, None] * jnp.stack([-kx * Ae, -ky * Ae, Ce], axis=-1)
    Ln = L[:, None]
    da = jnp.stack(
        [
            Ln * jnp.stack([-Ae - 2 * kx * kx * Ae1, -2 * kx * ky * Ae1, 2 * kx * Ce1], axis=-1),
            Ln * jnp.stack([-2 * kx * ky * Ae1, -Ae - 2 * ky * ky * Ae1, 2 * ky * Ce1], axis=-1),
            jnp.stack([-kx * Ae, -ky * Ae, Ce], axis=-1),
        ],
        axis=-1,
    )
    return rho, P[:, -1], dP[:, -1], P[:, :-1], dP[:, :-1], omega, a, da


def cross_cols(w, x):
    """w x x for the columns of w (..., 3, c) and a vector x (..., 3) -> (..., 3, c)."""
    w0, w1, w2 = w[..., 0, :], w[..., 1, :], w[..., 2, :]
    x0, x1, x2 = x[..., 0, None], x[..., 1, None], x[..., 2, None]
    return jnp.stack([w1 * x2 - w2 * x1, w2 * x0 - w0 * x2, w0 * x1 - w1 * x0], axis=-2)


def _cross(a, b, axis=-1):
    """a x b along ``axis`` (broadcasting), as multiply-adds."""
    a0, a1, a2 = (lax.index_in_dim(a, i, axis, keepdims=False) for i in range(3))
    b0, b1, b2 = (lax.index_in_dim(b, i, axis, keepdims=False) for i in range(3))
    return jnp.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=axis)


def _sum(x, axis):
    """Sum over a small static axis as a chain of adds (XLA's CPU reductions over
    tiny axes are several times slower than the fused elementwise form)."""
    axis = axis % x.ndim
    out = lax.index_in_dim(x, 0, axis, keepdims=False)
    for i in range(1, x.shape[axis]):
        out = out + lax.index_in_dim(x, i, axis, keepdims=False)
    return out


def _rev_cumsum_exclusive(x):
    """y[j] = sum_{i > j} x[i] over the leading (segment) axis."""
    parts = [jnp.zeros_like(x[0])]
    for j in reversed(range(1, x.shape[0])):
        parts.append(parts[-1] + x[j])
    return jnp.stack(parts[::-1])


def segments(robot: Robot, q, chart: str, s):
    """Base-frame :class:`Segment` data of all segments, stacked along a leading
    segment axis (each field has shape (n, ...)).

    The local (per-segment) work is closed-form and vectorized over segments and
    nodes (:func:`_local`); only the chain of frames is sequential. ``s`` may be
    empty (no nodes: gravity only).
    """
    n = robot.n_segments
    k = as_curvature(robot, q, chart)
    dtype = k.dtype
    rho, t_end, dt_end, t_nodes, dt_nodes, omega_local, cen, dcen = _local(k, robot.rest_length, s)
    if chart == "paper":
        E = jax.vmap(dk_dq)(jnp.asarray(q).reshape(n, 3))  # (n, 3, 3)
        dt_end = _mm(dt_end, E)
        dt_nodes = _mm(dt_nodes, E[:, None])
        omega_local = _mm(omega_local, E)
        dcen = _mm(dcen, E)
    if t_nodes.shape[1]:
        # with nodes (the dynamics), materialise the local quantities once: each feeds
        # many products downstream, and without the barrier XLA fuses (recomputes) them
        # into their consumers. Without nodes (gravity only, the feasibility checks)
        # there are few consumers and the barrier costs more than it saves, so none.
        rho, t_end, dt_end, t_nodes, dt_nodes, omega_local, cen, dcen = lax.optimization_barrier(
            (rho, t_end, dt_end, t_nodes, dt_nodes, omega_local, cen, dcen)
        )
    Rws, ows = [jnp.eye(3, dtype=dtype)], [jnp.zeros(3, dtype=dtype)]
    for j in range(n):  # frames S_0 .. S_n
        ows.append(ows[j] + _mv(Rws[j], t_end[j]))
        if j + 1 < n:
            Rws.append(_mm(Rws[j], rho[j]))
    Rw, ow, o_end = jnp.stack(Rws), jnp.stack(ows[:-1]), jnp.stack(ows[1:])
    omega = _mm(Rw, omega_local)
    v0 = _mm(Rw, dt_end) - cross_cols(omega, o_end)
    nodes = ow[:, None, :] + _mv(Rw[:, None], t_nodes)
    node_vel = _mm(Rw[:, None], dt_nodes)
    centroid = ow + _mv(Rw, cen)
    centroid_vel = _mm(Rw, dcen)
    return Segment(omega, v0, nodes, node_vel, centroid, centroid_vel)


def mass_matrix(robot: Robot, segs: Segment, mw):
    """B (3n, 3n) from :func:`segments` and the node mass weights mw (n, m).

    Block (j, k), j <= k, of coordinates a of segment j and b of segment k: the
    segments i > k move rigidly under both, so they enter through their composite
    mass M, first moment h and inertia I about the origin,
    ``M v0_a.v0_b + v0_a.(w_b x h) + w_a.(h x v0_b) + w_a^T I w_b``; the nodes of
    segment k add ``v0_a.U_b + w_a.X_b`` (j < k) with ``U = sum w u``,
    ``X = sum w p x u``, or ``sum w u_a.u_b`` (j = k). So every block is
    ``[v0_j; w_j]^T Z_k`` (a contraction of length 6) with
    ``Z_k = [M v0_k + w_k x h + U_k; h x v0_k + I w_k + X_k]`` (U, X dropped on the
    diagonal): computed per block (n (n + 1) / 2 of them) as multiply-adds, the
    lower triangle by symmetry, with no (j, k, 3, a, b) all-pairs intermediate.
    """
    n = robot.n_segments
    p, u = segs.nodes, segs.node_vel  # (n, m, 3), (n, m, 3, c)
    dtype = p.dtype
    W = mw[:, :, None]
    m_seg = _sum(mw, 1)  # (n,)
    h_seg = _sum(W * p, 1)  # (n, 3)
    P_seg = _sum(W[..., None] * p[..., :, None] * p[..., None, :], 1)  # (n, 3, 3)
    M = _rev_cumsum_exclusive(m_seg)  # beyond segment k
    h = _rev_cumsum_exclusive(h_seg)[:, :, None]  # (n, 3, 1)
    P = _rev_cumsum_exclusive(P_seg)
    trP = P[:, 0, 0] + P[:, 1, 1] + P[:, 2, 2]
    inertia = trP[:, None, None] * jnp.eye(3, dtype=dtype)[None] - P  # (n, 3, 3)
    U = _sum(W[..., None] * u, 1)  # (n, 3, c)
    X = _sum(W[..., None] * _cross(p[..., None], u, axis=-2), 1)  # (n, 3, c)
    own = _sum(_sum(W[..., None, None] * u[..., :, None] * u[..., None, :], 2), 1)  # (n, c, c)
    V, O = segs.v0, segs.omega  # (n, 3, c)
    R = M[:, None, None] * V + _cross(O, h, axis=1)
    Q = _cross(h, V, axis=1) + _mm(inertia, O)
    A = jnp.concatenate([V, O], axis=1)  # (n, 6, c) row factors
    Z_diag = jnp.concatenate([R, Q], axis=1)  # (n, 6, c) column factors
    Z_upper = jnp.concatenate([R + U, Q + X], axis=1)

    def block(j, k, Z):  # (c, c) = A_j^T Z_k
        return _sum(A[j][:, :, None] * Z[k][:, None, :], 0)

    T = {}
    for k in range(n):
        T[k, k] = block(k, k, Z_diag) + own[k]
        for j in range(k):
            T[j, k] = block(j, k, Z_upper)
    rows = [jnp.concatenate([T[j, k] if j <= k else T[k, j].T for k in range(n)], axis=1) for j in range(n)]
    return jnp.concatenate(rows, axis=0)


def generalized_force(robot: Robot, segs: Segment, forces, moments, own):
    """Generalized forces of node forces summed per segment.

    Args:
      forces: (n, 3) total force on segment i; moments: (n, 3) total moment about the
        origin on segment i; own: (n, c) the segment's own generalized force (its
        node-level term).

    Returns:
      (3n,) with entry (j, a) = omega_ja . N_{>j} + v0_ja . F_{>j} + own_j[a].
    """
    F = _rev_cumsum_exclusive(forces)[:, :, None]
    N = _rev_cumsum_exclusive(moments)[:, :, None]
    return (_sum(segs.omega * N + segs.v0 * F, 1) + own).reshape(-1)


def gravity(robot: Robot, segs: Segment):
    """G (3n,) = dU/dq with U = -sum_i m_i g . centroid_i."""
    forces = robot.mass[:, None] * robot.gravity[None, :]  # (n, 3)
    moments = _cross(segs.centroid, forces)
    own = _sum(segs.centroid_vel * forces[:, :, None], 1)
    return -generalized_force(robot, segs, forces, moments, own)


def coriolis_force(robot: Robot, segs: Segment, mw, acc):
    """C(q, qd) qd (3n,) = sum_nodes w m J^T (J_dot qd), from the node accelerations
    ``acc`` (n, m, 3) at zero qdd and the node mass weights mw (n, m)."""
    W = mw[:, :, None]
    forces = _sum(W * acc, 1)
    moments = _sum(W * _cross(segs.nodes, acc), 1)
    own = _sum(_sum(W[..., None] * segs.node_vel * acc[..., None], 2), 1)
    return generalized_force(robot, segs, forces, moments, own)


def _cumsum_exclusive(x):
    """y[i] = sum_{j < i} x[j] over the leading (segment) axis."""
    parts = [jnp.zeros_like(x[0])]
    for j in range(x.shape[0] - 1):
        parts.append(parts[-1] + x[j])
    return jnp.stack(parts)


def node_accelerations(segs: Segment, dsegs: Segment, qd):
    """Node accelerations at zero qdd, ``J_dot qd`` (n, m, 3), from the segments and
    their derivative ``dsegs`` along ``qd`` (``jax.jvp`` of :func:`segments`).

    A node p of segment i moves with ``v = Vc_i + Wc_i x p + u_i qd_i``, where
    ``Wc_i = sum_{j<i} omega_j qd_j`` and ``Vc_i = sum_{j<i} v0_j qd_j``; so
    ``a = dVc_i + dWc_i x p + Wc_i x p_dot + du_i qd_i``.
    """
    n = segs.omega.shape[0]
    qs = qd.reshape(n, -1)[:, None, :]  # (n, 1, c)
    Wc = _cumsum_exclusive(_sum(segs.omega * qs, 2))  # (n, 3)
    dWc = _cumsum_exclusive(_sum(dsegs.omega * qs, 2))
    dVc = _cumsum_exclusive(_sum(dsegs.v0 * qs, 2))
    q_nodes = qs[:, None]  # (n, 1, 1, c)
    own = _sum(dsegs.node_vel * q_nodes, 3)  # (n, m, 3)
    return dVc[:, None] + _cross(dWc[:, None], segs.nodes) + _cross(Wc[:, None], dsegs.nodes) + own


def node_velocities(segs: Segment, v):
    """Node velocities ``J v`` (n, m, 3) for a generalized velocity ``v`` (3n,):
    ``Vc_i + Wc_i x p + u_i v_i`` (see :func:`node_accelerations`)."""
    n = segs.omega.shape[0]
    vs = v.reshape(n, -1)[:, None, :]  # (n, 1, c)
    Wc = _cumsum_exclusive(_sum(segs.omega * vs, 2))
    Vc = _cumsum_exclusive(_sum(segs.v0 * vs, 2))
    own = _sum(segs.node_vel * vs[:, None], 3)
    return Vc[:, None] + _cross(Wc[:, None], segs.nodes) + own


def inertial_force(robot: Robot, segs: Segment, dsegs: Segment, mw, v, a):
    """``B(q) a + C(q, qd) v`` (3n,) without forming B: ``sum_nodes w m J^T (J a + J_dot v)``
    (the recursive Newton-Euler form), from the chain at ``q`` and its derivative
    ``dsegs`` along ``qd``. With ``v = qd``, ``a = qdd`` it is the inertial part of the
    inverse dynamics of eq. 1."""
    acc = node_accelerations(segs, dsegs, v) + node_velocities(segs, a)
    return coriolis_force(robot, segs, mw, acc)


def inertial_gravity_force(robot: Robot, segs: Segment, dsegs: Segment, mw, v, a):
    """``B(q) a + C(q, qd) v + G(q)`` (3n,): :func:`inertial_force` plus :func:`gravity`,
    the model terms of eq. 1 that need the chain. With ``v = qd_ref``, ``a = qdd_ref``
    it is the compensation of eq. 17; with ``v = qd``, ``a = qdd`` the inverse dynamics
    of eq. 1 less its diagonal ``K q + D qd``."""
    return inertial_force(robot, segs, dsegs, mw, v, a) + gravity(robot, segs)
