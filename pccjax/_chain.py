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
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from ._kinematics import _as_curvature, _segment_rt
from ._robot import Robot
from ._special import cosc_sq, sinc3_sq
from ._trig import sincos


class Segment(NamedTuple):
    """Per-segment quantities in the base frame (c = the segment's 3 coordinates)."""

    omega: jax.Array  # (3, c) angular velocity of S_j per coordinate
    v0: jax.Array  # (3, c) velocity of the point at the origin per coordinate
    nodes: jax.Array  # (m, 3) quadrature node positions
    node_vel: jax.Array  # (m, 3, c) node velocities per own coordinate
    centroid: jax.Array  # (3,) exact arc centroid
    centroid_vel: jax.Array  # (3, c) centroid velocity per own coordinate


def arc_centroid(k_i, length):
    """Exact centroid ``integral_0^1 t(s) ds = L (-kx A, -ky A, C)`` (3,) of one
    segment's arc, in the segment's base frame."""
    kx, ky, dl = k_i[0], k_i[1], k_i[2]
    u = kx * kx + ky * ky
    A, C = sinc3_sq(u), cosc_sq(u)
    return (length + dl) * jnp.stack([-kx * A, -ky * A, C])


def _local(k_i, length, s):
    """Local frame, node positions and exact centroid of one segment."""
    R, t_end = _segment_rt(k_i, length, 1.0)
    _, t_nodes = _segment_rt(k_i, length, s)
    return R, t_end, t_nodes, arc_centroid(k_i, length)


def _dk_dq(q_i):
    """E = dk/dq (3, 3) of one segment in the paper's chart."""
    s, c = sincos(q_i[0])
    th = q_i[1]
    z, o = jnp.zeros_like(th), jnp.ones_like(th)
    return jnp.stack(
        [jnp.stack([-th * s, c, z]), jnp.stack([th * c, s, z]), jnp.stack([z, z, o])]
    )


def _vee(W):
    """(3, 3, c) skew matrices -> (3, c) axial vectors."""
    return jnp.stack([W[2, 1], W[0, 2], W[1, 0]])


def segments(robot: Robot, q, chart: str, s):
    """Base-frame :class:`Segment` data for every segment, base to tip (a list).

    The local (per-segment) work is vectorized over segments; only the chain of
    frames is sequential.
    """
    n = robot.n_segments
    k = _as_curvature(robot, q, chart)
    dtype = k.dtype
    local = lambda kj, length: _local(kj, length, s)
    R, t_end, t_nodes, cen = jax.vmap(local)(k, robot.rest_length)
    dR, dt_end, dt_nodes, dcen = jax.vmap(jax.jacfwd(local))(k, robot.rest_length)
    if chart == "paper":
        E = jax.vmap(_dk_dq)(jnp.asarray(q).reshape(n, 3))
        dR = jnp.einsum("nabc,ncd->nabd", dR, E)
        dt_end = jnp.einsum("nac,ncd->nad", dt_end, E)
        dt_nodes = jnp.einsum("nmac,ncd->nmad", dt_nodes, E)
        dcen = jnp.einsum("nac,ncd->nad", dcen, E)
    omega_local = jax.vmap(lambda dr, r: _vee(jnp.einsum("abc,db->adc", dr, r)))(dR, R)
    Rws, ows = [jnp.eye(3, dtype=dtype)], [jnp.zeros(3, dtype=dtype)]
    for j in range(n):  # frames S_0 .. S_n
        ows.append(ows[j] + Rws[j] @ t_end[j])
        Rws.append(Rws[j] @ R[j])
    Rw, ow, o_end = jnp.stack(Rws[:-1]), jnp.stack(ows[:-1]), jnp.stack(ows[1:])
    omega = jnp.einsum("nab,nbc->nac", Rw, omega_local)
    v_end = jnp.einsum("nab,nbc->nac", Rw, dt_end)
    v0 = v_end - jnp.cross(jnp.swapaxes(omega, 1, 2), o_end[:, None, :]).swapaxes(1, 2)
    nodes = ow[:, None, :] + jnp.einsum("nmb,nab->nma", t_nodes, Rw)
    node_vel = jnp.einsum("nab,nmbc->nmac", Rw, dt_nodes)
    centroid = ow + jnp.einsum("nab,nb->na", Rw, cen)
    centroid_vel = jnp.einsum("nab,nbc->nac", Rw, dcen)
    return [
        Segment(omega[j], v0[j], nodes[j], node_vel[j], centroid[j], centroid_vel[j])
        for j in range(n)
    ]


def _rigid_form(omega_a, v0_a, omega_b, v0_b, mass, first, inertia):
    """sum over a rigid point set of (v0_a + w_a x x).(v0_b + w_b x x), (c_a, c_b).

    mass: scalar; first: (3,) sum m x; inertia: (3, 3) sum m (|x|^2 I - x x^T).
    """
    t = mass * v0_a.T @ v0_b
    t = t + v0_a.T @ jnp.cross(omega_b.T, first[None, :]).T
    t = t + (v0_b.T @ jnp.cross(omega_a.T, first[None, :]).T).T
    return t + omega_a.T @ inertia @ omega_b


def mass_matrix(robot: Robot, segs, mw):
    """B (3n, 3n) from :func:`segments` and the node mass weights mw (n, m)."""
    n = robot.n_segments
    dtype = segs[0].nodes.dtype
    eye = jnp.eye(3, dtype=dtype)
    # composite moments of segments i > k, from the tip
    comp = [None] * n
    M, h, P = jnp.zeros((), dtype), jnp.zeros(3, dtype), jnp.zeros((3, 3), dtype)
    for k in reversed(range(n)):
        comp[k] = (M, h, jnp.trace(P) * eye - P)
        p, w = segs[k].nodes, mw[k]
        M = M + jnp.sum(w)
        h = h + w @ p
        P = P + jnp.einsum("m,ma,mb->ab", w, p, p)
    blocks = [[None] * n for _ in range(n)]
    for k in range(n):
        sk, w = segs[k], mw[k]
        U = jnp.einsum("m,mac->ac", w, sk.node_vel)  # sum w u_b
        X = jnp.einsum("m,mac->ac", w, jnp.cross(sk.nodes[:, :, None], sk.node_vel, axis=1))
        for j in range(k + 1):
            sj = segs[j]
            blk = _rigid_form(sj.omega, sj.v0, sk.omega, sk.v0, *comp[k])
            if j < k:
                blk = blk + sj.omega.T @ X + sj.v0.T @ U
            else:
                blk = blk + jnp.einsum("m,mac,mad->cd", w, sk.node_vel, sk.node_vel)
            blocks[j][k] = blk
            blocks[k][j] = blk.T
    return jnp.block(blocks)


def generalized_force(robot: Robot, segs, forces, moments, own):
    """Generalized forces of node forces summed per segment.

    Args:
      forces: list of (3,) total force on segment i; moments: list of (3,) total
        moment about the origin on segment i; own: list of (c,) the segment's own
        generalized force (its node-level term).

    Returns:
      (3n,) with entry (j, a) = omega_ja . N_{>j} + v0_ja . F_{>j} + own_j[a].
    """
    n = robot.n_segments
    out = [None] * n
    F = jnp.zeros_like(forces[0])
    N = jnp.zeros_like(moments[0])
    for j in reversed(range(n)):
        out[j] = segs[j].omega.T @ N + segs[j].v0.T @ F + own[j]
        F, N = F + forces[j], N + moments[j]
    return jnp.concatenate(out)


def gravity(robot: Robot, segs):
    """G (3n,) = dU/dq with U = -sum_i m_i g . centroid_i."""
    forces = [robot.mass[i] * robot.gravity for i in range(robot.n_segments)]
    moments = [jnp.cross(segs[i].centroid, forces[i]) for i in range(robot.n_segments)]
    own = [segs[i].centroid_vel.T @ forces[i] for i in range(robot.n_segments)]
    return -generalized_force(robot, segs, forces, moments, own)


def coriolis_force(robot: Robot, segs, mw, acc):
    """C(q, qd) qd (3n,) = sum_nodes w m J^T (J_dot qd), from the node accelerations
    ``acc`` (n, m, 3) at zero qdd and the node mass weights mw (n, m)."""
    n = robot.n_segments
    forces = [mw[i] @ acc[i] for i in range(n)]
    moments = [mw[i] @ jnp.cross(segs[i].nodes, acc[i]) for i in range(n)]
    own = [jnp.einsum("m,mac,ma->c", mw[i], segs[i].node_vel, acc[i]) for i in range(n)]
    return generalized_force(robot, segs, forces, moments, own)
