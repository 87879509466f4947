"""Dynamics (paper eq. 1) from energies, by autodiff (design.md section 4).

    B(q) qdd + C(q, qd) qd + G(q) + K q + D(q) qd = tau

The mass of each segment is spread uniformly along its arc (thin rod). The kinetic
energy ``T = 1/2 qd^T B qd`` integrates ``1/2 m |p_dot(s)|^2`` along the arc with
``robot.quad_order`` Gauss-Legendre nodes, so ``B = sum_nodes w m J^T J`` with
``J = dp/dq``. The gravitational energy uses the exact centroid of each arc, so it
has no quadrature error. Coriolis terms are the Christoffel symbols of ``B``; for a
metric built from point masses they equal ``C = sum_nodes w m J^T J_dot``, which is
what is computed (one forward-mode pass instead of the third-order tensor dB/dq).

Every function takes ``chart="paper"`` (default; ``q = (phi, theta, dL)`` per
segment) or ``chart="curvature"`` (``(kx, ky, dL)``, singularity-free).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from ._kinematics import (
    _as_curvature,
    _base_frames,
    _check_chart,
    _check_config,
    _points_on_segments,
    _segment_rt,
    to_curvature,
)
from ._robot import Robot
from ._special import cosc_sq, sinc3_sq


@functools.lru_cache(maxsize=None)
def _gauss_legendre(order: int):
    x, w = np.polynomial.legendre.leggauss(order)
    return 0.5 * (x + 1.0), 0.5 * w  # nodes on [0, 1], weights summing to 1


def _node_weights(robot: Robot, dtype):
    """Mass weight of every quadrature node: (n, m) = m_i * w_j, and nodes (m,)."""
    s, w = _gauss_legendre(robot.quad_order)
    s, w = jnp.asarray(s, dtype=dtype), jnp.asarray(w, dtype=dtype)
    return s, robot.mass[:, None] * w[None, :]


def _mass_points_fn(robot: Robot, chart: str, s):
    """q (3n,) -> positions (n, m, 3) of the quadrature nodes, base frame."""

    def points(q):
        return _points_on_segments(robot, _as_curvature(robot, q, chart), s)

    return points


def _segment_local(k_i, length, s):
    """Local frame (R, t at s = 1) and node positions t(s) (m, 3) of one segment."""
    R, t_end = _segment_rt(k_i, length, 1.0)
    _, t_nodes = _segment_rt(k_i, length, s)
    return R, t_end, t_nodes


def _vee_cols(W):
    """(3, 3, c) stack of skew matrices -> (3, c) axial vectors."""
    return jnp.stack([W[2, 1], W[0, 2], W[1, 0]])


def _node_jacobians(robot: Robot, q, chart: str, s):
    """Positions (n, m, 3) and Jacobians (n, m, 3, 3n) of the nodes at fractions s.

    Exploits the chain structure: a node on segment i depends on q_1..q_i only.
    Each segment's local derivatives come from forward mode over its own three
    coordinates; segment j moves every distal node as the rigid twist of S_j,
    ``dp/dq_ja = omega_ja x (p - o_j) + v_ja`` (base frame).
    """
    n = robot.n_segments
    k = _as_curvature(robot, q, chart)
    dtype = k.dtype
    m = s.shape[0]
    Rw = [jnp.eye(3, dtype=dtype)]  # world rotation of S_0..S_n
    ow = [jnp.zeros(3, dtype=dtype)]  # world origin of S_0..S_n
    pts, node_cols, twists = [], [], []
    for j in range(n):
        local = lambda kj: _segment_local(kj, robot.rest_length[j], s)
        R, t_end, t_nodes = local(k[j])
        dR, dt_end, dt_nodes = jax.jacfwd(local)(k[j])
        if chart == "paper":  # chain rule through k_j(q_j), E = dk_j/dq_j
            E = jax.jacfwd(to_curvature)(q.reshape(n, 3)[j])
            dR, dt_end, dt_nodes = dR @ E, dt_end @ E, dt_nodes @ E
        omega = Rw[j] @ _vee_cols(jnp.einsum("abc,db->adc", dR, R))  # (3, 3): column per coordinate
        v = Rw[j] @ dt_end
        pts.append(ow[j][None, :] + t_nodes @ Rw[j].T)
        node_cols.append(jnp.einsum("ab,mbc->mac", Rw[j], dt_nodes))
        ow.append(ow[j] + Rw[j] @ t_end)
        Rw.append(Rw[j] @ R)
        twists.append((omega, v))
    J_rows = []
    for i in range(n):
        blocks = []
        for j in range(n):
            if j < i:
                omega, v = twists[j]
                r = pts[i] - ow[j + 1][None, :]  # (m, 3)
                blocks.append(jnp.cross(omega.T[None, :, :], r[:, None, :]).swapaxes(1, 2) + v[None])
            elif j == i:
                blocks.append(node_cols[i])
            else:
                blocks.append(jnp.zeros((m, 3, 3), dtype=dtype))
        J_rows.append(jnp.concatenate(blocks, axis=-1))
    return jnp.stack(pts), jnp.stack(J_rows)


def _jacobians(robot: Robot, q, chart: str):
    """Node Jacobians J (n, m, 3, 3n) and node mass weights (n, m)."""
    q = _check_config(robot, q, chart)
    s, mw = _node_weights(robot, q.dtype)
    return _node_jacobians(robot, q, chart, s)[1], mw


@functools.partial(jax.jit, static_argnames=("chart",))
def mass_matrix(robot: Robot, q, *, chart: str = "paper"):
    """Inertia matrix B(q) (eq. 1), ``sum_nodes w m J^T J``.

    Symmetric positive semi-definite; in the paper's chart it loses rank at
    theta_i = 0 (no inertia about phi_i), in the curvature chart it is positive
    definite everywhere (for positive masses).

    Args:
      q: (3n,) configuration in ``chart``.

    Returns:
      (3n, 3n) [kg, kg m, kg m^2 entries by coordinate units].
    """
    J, mw = _jacobians(robot, q, chart)
    return jnp.einsum("ij,ijak,ijal->kl", mw, J, J)


@functools.partial(jax.jit, static_argnames=("chart",))
def coriolis_matrix(robot: Robot, q, qd, *, chart: str = "paper"):
    """Coriolis/centrifugal matrix C(q, qd) from the Christoffel symbols of B.

    ``C_ij = sum_k 1/2 (dB_ij/dq_k + dB_ik/dq_j - dB_jk/dq_i) qd_k``, computed as
    ``sum_nodes w m J^T J_dot`` (identical for B built from point masses), so that
    ``dB/dt - 2 C`` is skew-symmetric.

    Args:
      q, qd: (3n,) configuration and velocity in ``chart``.

    Returns:
      (3n, 3n).
    """
    q = _check_config(robot, q, chart)
    qd = _check_config(robot, qd, chart, "qd")
    s, mw = _node_weights(robot, q.dtype)
    jac = lambda x: _node_jacobians(robot, x, chart, s)[1]
    J, Jd = jax.jvp(jac, (q,), (qd,))
    return jnp.einsum("ij,ijak,ijal->kl", mw, J, Jd)


def _bias_terms(robot: Robot, q, qd, chart: str):
    """B (3n, 3n) and the Coriolis vector C(q, qd) qd (3n,) in one pass."""
    s, mw = _node_weights(robot, q.dtype)
    points = _mass_points_fn(robot, chart, s)
    J = _node_jacobians(robot, q, chart, s)[1]
    # second directional derivative d^2 p [qd, qd] = J_dot qd
    velocity = lambda x: jax.jvp(points, (x,), (qd,))[1]
    acc = jax.jvp(velocity, (q,), (qd,))[1]
    B = jnp.einsum("ij,ijak,ijal->kl", mw, J, J)
    c = jnp.einsum("ij,ijak,ija->k", mw, J, acc)
    return B, c


def _potential_gravity(robot: Robot, q, chart: str):
    """Gravitational energy -sum_i m_i g . centroid_i (exact arc centroids)."""
    k = _as_curvature(robot, q, chart)
    Rs, os = _base_frames(robot, k)
    U = jnp.zeros((), dtype=k.dtype)
    for i in range(robot.n_segments):
        kx, ky, dl = k[i, 0], k[i, 1], k[i, 2]
        u = kx * kx + ky * ky
        A, C = sinc3_sq(u), cosc_sq(u)
        # integral_0^1 t(s) ds = L (-kx A, -ky A, C)
        centroid_local = (robot.rest_length[i] + dl) * jnp.stack([-kx * A, -ky * A, C])
        centroid = os[i] + Rs[i] @ centroid_local
        U = U - robot.mass[i] * jnp.dot(robot.gravity, centroid)
    return U


@functools.partial(jax.jit, static_argnames=("chart",))
def gravity_vector(robot: Robot, q, *, chart: str = "paper"):
    """Gravity generalized force G(q) = dU_gravity/dq (eq. 1).

    Args:
      q: (3n,) configuration in ``chart``.

    Returns:
      (3n,) [N m for angles and curvatures, N for lengths].
    """
    q = _check_config(robot, q, chart)
    return jax.grad(_potential_gravity, argnums=1)(robot, q, chart)


def _curvature_sq(robot: Robot, q, chart: str):
    """theta_i^2 per segment, (n,)."""
    qs = q.reshape(robot.n_segments, 3)
    if chart == "paper":
        return qs[:, 1] ** 2
    return qs[:, 0] ** 2 + qs[:, 1] ** 2


def _stiffness_diag(robot: Robot, chart: str):
    kb, ka = robot.bend_stiffness, robot.axial_stiffness
    first = jnp.zeros_like(kb) if chart == "paper" else kb
    return jnp.stack([first, kb, ka], axis=-1).reshape(-1)


def _damping_diag(robot: Robot, q, chart: str):
    db, da = robot.bend_damping, robot.axial_damping
    first = db * _curvature_sq(robot, q, chart) if chart == "paper" else db
    return jnp.stack([first, db, da], axis=-1).reshape(-1)


@functools.partial(jax.jit, static_argnames=("chart",))
def stiffness_matrix(robot: Robot, *, chart: str = "paper"):
    """Elastic stiffness K (eq. 1): elastic force ``K q``.

    Paper chart: ``blockdiag(diag(0, k_bend, k_axial))`` (the energy
    ``1/2 k_bend theta^2`` does not depend on phi). Curvature chart:
    ``blockdiag(diag(k_bend, k_bend, k_axial))``.

    Returns:
      (3n, 3n).
    """
    _check_chart(chart)
    return jnp.diag(_stiffness_diag(robot, chart))


@functools.partial(jax.jit, static_argnames=("chart",))
def damping_matrix(robot: Robot, q, *, chart: str = "paper"):
    """Damping D(q) (eq. 1) from the Rayleigh function
    ``1/2 d_bend |d(kx, ky)/dt|^2 + 1/2 d_axial dL_dot^2``.

    Paper chart: ``blockdiag(diag(d_bend theta^2, d_bend, d_axial))``; curvature
    chart: ``blockdiag(diag(d_bend, d_bend, d_axial))``.

    Args:
      q: (3n,) configuration in ``chart``.

    Returns:
      (3n, 3n).
    """
    q = _check_config(robot, q, chart)
    return jnp.diag(_damping_diag(robot, q, chart))


@functools.partial(jax.jit, static_argnames=("chart",))
def energy(robot: Robot, q, qd, *, chart: str = "paper"):
    """Kinetic and potential energy [J].

    Args:
      q, qd: (3n,) configuration and velocity in ``chart``.

    Returns:
      ``(kinetic, potential)``, scalars; potential = gravity + elastic
      (``1/2 k_bend theta^2 + 1/2 k_axial dL^2`` per segment).
    """
    q = _check_config(robot, q, chart)
    qd = _check_config(robot, qd, chart, "qd")
    s, mw = _node_weights(robot, q.dtype)
    v = jax.jvp(_mass_points_fn(robot, chart, s), (q,), (qd,))[1]
    kinetic = 0.5 * jnp.sum(mw * jnp.sum(v * v, axis=-1))
    dl = q.reshape(robot.n_segments, 3)[:, 2]
    elastic = 0.5 * jnp.sum(
        robot.bend_stiffness * _curvature_sq(robot, q, chart) + robot.axial_stiffness * dl * dl
    )
    return kinetic, _potential_gravity(robot, q, chart) + elastic


@functools.partial(jax.jit, static_argnames=("chart",))
def forward_dynamics(robot: Robot, q, qd, tau, *, chart: str = "paper"):
    """Accelerations from eq. (1): ``qdd = B^-1 (tau - C qd - G - K q - D qd)``.

    In the paper's chart B is singular at theta_i = 0 exactly (phi_i has no
    inertia there); the phi_i acceleration of such a segment is then set to 0 (the
    least-norm solution, ignoring tau_phi_i). To integrate through the straight
    configuration use ``chart="curvature"``, where B is invertible everywhere.

    Args:
      q, qd: (3n,) configuration and velocity in ``chart``.
      tau: (3n,) generalized forces in ``chart`` (e.g. ``actuation_matrix @ f``).

    Returns:
      (3n,) accelerations.
    """
    q = _check_config(robot, q, chart)
    qd = _check_config(robot, qd, chart, "qd")
    tau = _check_config(robot, tau, chart, "tau")
    B, c = _bias_terms(robot, q, qd, chart)
    G = gravity_vector(robot, q, chart=chart)
    rhs = tau - c - G - _stiffness_diag(robot, chart) * q - _damping_diag(robot, q, chart) * qd
    if chart == "paper":
        straight = jnp.zeros((robot.n_segments, 3), dtype=bool)
        straight = straight.at[:, 0].set(q.reshape(-1, 3)[:, 1] == 0).reshape(-1)
        B = B + jnp.diag(straight.astype(B.dtype))
        rhs = jnp.where(straight, 0.0, rhs)
    return jax.scipy.linalg.cho_solve(jax.scipy.linalg.cho_factor(B), rhs)
