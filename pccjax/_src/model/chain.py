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

from pccjax._src.model.charts import as_curvature
from pccjax._src.model.robot import Robot
from pccjax._src.model.segment import dk_dq, local


class Segment(NamedTuple):
    """Quantities of all n segments, stacked along a leading segment axis (c = a
    segment's 3 coordinates in the chart asked for, m = nodes). World quantities are
    in the base frame S_0; local ones in each segment's own base frame."""

    omega: jax.Array  # (n, 3, c) angular velocity of S_j per coordinate
    v0: jax.Array  # (n, 3, c) velocity of the point at the origin per coordinate
    nodes: jax.Array  # (n, m, 3) node positions
    node_vel: jax.Array  # (n, m, 3, c) node velocities per own coordinate
    centroid: jax.Array  # (n, 3) exact arc centroid
    R: jax.Array  # (n, 3, 3) rotation of each segment's base frame
    o: jax.Array  # (n, 3) origin of each segment's base frame
    o_end: jax.Array  # (n, 3) origin of each segment's end frame
    rho: jax.Array  # (n, 3, 3) local end rotation
    t: jax.Array  # (n, 3) local end offset
    dt: jax.Array  # (n, 3, c)
    omega_local: jax.Array  # (n, 3, c) local angular velocity of the end frame
    a: jax.Array  # (n, 3) local arc centroid
    da: jax.Array  # (n, 3, c)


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


def frames(rho, t, base):
    """The chain of frames: local end rotations ``rho`` (n, 3, 3) and offsets ``t``
    (n, 3) composed into the frames S_0 .. S_n of the base frame, as rotations
    (n+1, 3, 3) and origins (n+1, 3) (entry 0 is the mount: the rotation ``base``
    (3, 3), ``Robot.base_rotation``, at the origin)."""
    n = rho.shape[0]
    dtype = rho.dtype
    Rs, os = [jnp.asarray(base, dtype=dtype)], [jnp.zeros(3, dtype=dtype)]
    for j in range(n):
        os.append(os[j] + _mv(Rs[j], t[j]))
        Rs.append(_mm(Rs[j], rho[j]))
    return jnp.stack(Rs), jnp.stack(os)


def segments(robot: Robot, q, chart: str, s, *, materialize: bool = True):
    """:class:`Segment` data of all segments (each field has shape (n, ...)), with
    nodes at the arc fractions ``s`` (m,) (may be empty).

    The local work is the closed forms of :func:`pccjax._src.model.segment.local`, vectorized
    over segments and nodes, mapped to ``chart`` by ``dk/dq``; only the chain of frames
    (:func:`frames`) is sequential. ``materialize`` (static) computes the local
    quantities once behind an optimization barrier: with many consumers (the
    dynamics' node terms) XLA would otherwise recompute them in each; with few (the
    margins: gravity and check points) the barrier costs more than it saves.
    """
    n = robot.n_segments
    k = as_curvature(robot, q, chart)
    loc = local(k, robot.rest_length, s)
    rho, t_end, dt_end, t_nodes, dt_nodes, omega_local, cen, dcen = loc
    if chart == "paper":
        E = jax.vmap(dk_dq)(jnp.asarray(q).reshape(n, 3))  # (n, 3, 3)
        dt_end = _mm(dt_end, E)
        dt_nodes = _mm(dt_nodes, E[:, None])
        omega_local = _mm(omega_local, E)
        dcen = _mm(dcen, E)
    if materialize:
        rho, t_end, dt_end, t_nodes, dt_nodes, omega_local, cen, dcen = lax.optimization_barrier(
            (rho, t_end, dt_end, t_nodes, dt_nodes, omega_local, cen, dcen)
        )
    Rs, os = frames(rho, t_end, robot.base_rotation)
    Rw, ow, o_end = Rs[:-1], os[:-1], os[1:]
    omega = _mm(Rw, omega_local)
    v0 = _mm(Rw, dt_end) - cross_cols(omega, o_end)
    nodes = ow[:, None, :] + _mv(Rw[:, None], t_nodes)
    node_vel = _mm(Rw[:, None], dt_nodes)
    centroid = ow + _mv(Rw, cen)
    return Segment(omega, v0, nodes, node_vel, centroid, Rw, ow, o_end, rho, t_end, dt_end, omega_local, cen, dcen)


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
    """G (3n,) = dU/dq with U = -sum_i m_i g . centroid_i, by the composite-body
    recursion in each segment's base frame (first derivatives of the local closed
    forms only).

    With ``g_j = R_j^T g``, the distal mass ``M_{>j}`` and its first moment ``P_{>j}``
    in frame j+1, U depends on segment j's own coordinates through
    ``-g_j . (m_j a_j + M_{>j} t_j + rho_j P_{>j})``, and
    ``P_{>j-1} = m_j a_j + M_{>j} t_j + rho_j P_{>j}``; ``d(rho_j P)/dq_ja`` is
    ``omega_ja x (rho_j P)`` (omega_local: the end frame's angular velocity).
    """
    n = robot.n_segments
    m = robot.mass
    gl = _mv(jnp.swapaxes(segs.R, -1, -2), robot.gravity[None])  # (n, 3) gravity in each base frame
    P = jnp.zeros_like(segs.t[0])
    M = jnp.zeros((), dtype=P.dtype)
    G = [None] * n
    for j in reversed(range(n)):
        rP = _mv(segs.rho[j], P)
        dW = m[j] * segs.da[j] + M * segs.dt[j] + cross_cols(segs.omega_local[j], rP)  # (3, c)
        G[j] = -_sum(gl[j][:, None] * dW, 0)
        P = m[j] * segs.a[j] + M * segs.t[j] + rP
        M = M + m[j]
    return jnp.concatenate(G)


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
