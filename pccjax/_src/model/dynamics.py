"""Dynamics (paper eq. 1) of the PCC robot from its energies.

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

from pccjax._src.model.kinematics import as_curvature, check_chart, check_config, points_on_segments
from pccjax._src.model import chain as _chain
from pccjax._src.model.robot import Robot


@functools.lru_cache(maxsize=None)
def _gauss_legendre(order: int):
    x, w = np.polynomial.legendre.leggauss(order)
    return 0.5 * (x + 1.0), 0.5 * w  # nodes on [0, 1], weights summing to 1


def node_weights(robot: Robot, dtype):
    """Mass weight of every quadrature node: (n, m) = m_i * w_j, and nodes (m,)."""
    s, w = _gauss_legendre(robot.quad_order)
    s, w = jnp.asarray(s, dtype=dtype), jnp.asarray(w, dtype=dtype)
    return s, robot.mass[:, None] * w[None, :]


def _mass_points_fn(robot: Robot, chart: str, s):
    """q (3n,) -> positions (n, m, 3) of the quadrature nodes, base frame."""

    def points(q):
        return points_on_segments(robot, as_curvature(robot, q, chart), s)

    return points


def _node_jacobians(robot: Robot, q, chart: str, s):
    """Jacobians (n, m, 3, 3n) of the quadrature nodes at fractions s.

    A node p on segment i moves with ``v0_ja + omega_ja x p`` for a coordinate of
    segment j < i, with its own node velocity for j = i, and not at all for j > i.
    """
    segs = _chain.segments(robot, q, chart, s)
    n, m = robot.n_segments, segs.nodes.shape[1]
    c = segs.node_vel.shape[-1]
    # rigid[i, j] (m, 3, c): motion of the nodes of segment i under the coordinates of j
    rigid = _chain.cross_cols(segs.omega[None, :, None], segs.nodes[:, None]) + segs.v0[None, :, None]
    own = segs.node_vel[:, None] * jnp.eye(n, dtype=segs.nodes.dtype)[:, :, None, None, None]
    i_idx = np.arange(n)
    below = (i_idx[None, :] < i_idx[:, None])[:, :, None, None, None]  # j < i
    J = jnp.where(below, rigid, own)  # (i, j, m, 3, c)
    return jnp.moveaxis(J, 1, 3).reshape(n, m, 3, n * c)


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
    q = check_config(robot, q, chart)
    s, mw = node_weights(robot, q.dtype)
    return _chain.mass_matrix(robot, _chain.segments(robot, q, chart, s), mw)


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
    q = check_config(robot, q, chart)
    qd = check_config(robot, qd, chart, "qd")
    s, mw = node_weights(robot, q.dtype)
    jac = lambda x: _node_jacobians(robot, x, chart, s)
    J, Jd = jax.jvp(jac, (q,), (qd,))
    return jnp.einsum("ij,ijak,ijal->kl", mw, J, Jd)


def _potential_gravity(robot: Robot, q, chart: str):
    """Gravitational energy ``U = -sum_i m_i g . c_i`` [J] with ``c_i`` the exact arc
    centroids (n, 3) of :func:`pccjax._src.model.chain.segments`, the same chain whose
    generalized force :func:`pccjax._src.model.chain.gravity` is ``G = dU/dq``."""
    centroids = _chain.segments(robot, q, chart, jnp.zeros((0,), dtype=q.dtype), materialize=False).centroid
    return -jnp.dot(robot.mass, centroids @ robot.gravity)


@functools.partial(jax.jit, static_argnames=("chart",))
def gravity_vector(robot: Robot, q, *, chart: str = "paper"):
    """Gravity generalized force G(q) = dU_gravity/dq (eq. 1).

    Args:
      q: (3n,) configuration in ``chart``.

    Returns:
      (3n,) [N m for angles and curvatures, N for lengths].
    """
    q = check_config(robot, q, chart)
    no_nodes = jnp.zeros((0,), dtype=q.dtype)  # the exact centroids need no quadrature
    return _chain.gravity(robot, _chain.segments(robot, q, chart, no_nodes, materialize=False))


def _curvature_sq(robot: Robot, q, chart: str):
    """theta_i^2 per segment, (n,)."""
    qs = q.reshape(robot.n_segments, 3)
    if chart == "paper":
        return qs[:, 1] ** 2
    return qs[:, 0] ** 2 + qs[:, 1] ** 2


def stiffness_diag(robot: Robot, chart: str):
    kb, ka = robot.bend_stiffness, robot.axial_stiffness
    first = jnp.zeros_like(kb) if chart == "paper" else kb
    return jnp.stack([first, kb, ka], axis=-1).reshape(-1)


def damping_diag(robot: Robot, q, chart: str):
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
    check_chart(chart)
    return jnp.diag(stiffness_diag(robot, chart))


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
    q = check_config(robot, q, chart)
    return jnp.diag(damping_diag(robot, q, chart))


@functools.partial(jax.jit, static_argnames=("chart",))
def energy(robot: Robot, q, qd, *, chart: str = "paper"):
    """Kinetic and potential energy [J].

    Args:
      q, qd: (3n,) configuration and velocity in ``chart``.

    Returns:
      ``(kinetic, potential)``, scalars; potential = gravity + elastic
      (``1/2 k_bend theta^2 + 1/2 k_axial dL^2`` per segment).
    """
    q = check_config(robot, q, chart)
    qd = check_config(robot, qd, chart, "qd")
    s, mw = node_weights(robot, q.dtype)
    v = jax.jvp(_mass_points_fn(robot, chart, s), (q,), (qd,))[1]
    kinetic = 0.5 * jnp.sum(mw * jnp.sum(v * v, axis=-1))
    dl = q.reshape(robot.n_segments, 3)[:, 2]
    elastic = 0.5 * jnp.sum(
        robot.bend_stiffness * _curvature_sq(robot, q, chart) + robot.axial_stiffness * dl * dl
    )
    return kinetic, _potential_gravity(robot, q, chart) + elastic


def _cholesky(A):
    """Cholesky factor of a small symmetric positive definite ``A`` (k, k), unrolled:
    ``(L, diag)`` with ``L[i][j]`` (j <= i) the entries of ``A = L L^T`` as nested
    lists of scalars and ``diag[j] = L[j][j]``.

    Right-looking, written entry by entry (every entry of ``L`` is its own scalar
    expression, only the lower triangle is formed). Under ``vmap`` every operation is
    then elementwise over the batch, which XLA fuses without recomputation; in the
    column-vector form (``A - l l^T`` on the whole matrix, k times) XLA re-evaluates
    the chain of updates for every output index, which would make the solve the
    largest cost of a simulation step. It differentiates like any other arithmetic.
    """
    k = A.shape[-1]
    a = [[A[i, l] for l in range(i + 1)] for i in range(k)]  # lower triangle, updated in place
    L = [[None] * (i + 1) for i in range(k)]
    diag = []
    for j in range(k):
        d = jnp.sqrt(a[j][j])
        diag.append(d)
        for i in range(j, k):
            L[i][j] = a[i][j] / d
        for i in range(j + 1, k):
            for l in range(j + 1, i + 1):
                a[i][l] = a[i][l] - L[i][j] * L[l][j]
    return L, diag


def _cholesky_apply(factor, b):
    """``A^-1 b`` (k,) from ``factor = _cholesky(A)``: the two triangular solves."""
    L, diag = factor
    k = len(diag)
    y = [b[i] for i in range(k)]
    for j in range(k):  # L y = b
        y[j] = y[j] / diag[j]
        for i in range(j + 1, k):
            y[i] = y[i] - L[i][j] * y[j]
    x = y
    for j in reversed(range(k)):  # L^T x = y
        x[j] = x[j] / diag[j]
        for i in range(j):
            x[i] = x[i] - L[j][i] * x[j]
    return jnp.stack(x)


@functools.partial(jax.jit, static_argnames=("chart",))
def forward_dynamics(robot: Robot, q, qd, tau, *, chart: str = "paper"):
    """Accelerations from eq. (1): ``qdd = B^-1 (tau - C qd - G - K q - D qd)``.

    In the paper's chart B is singular at theta_i = 0 exactly (phi_i has no
    inertia there); the phi_i acceleration of such a segment is then set to 0 (the
    least-norm solution, ignoring tau_phi_i), and so is its derivative (also for
    0 < |theta_i| < 1.5e-154 in float64, where theta_i^2 underflows and B's phi row
    is 0 in floating point). To integrate
    through the straight configuration use ``chart="curvature"``, where B is
    invertible everywhere.

    First derivatives (forward and reverse) come from the implicit equation
    ``ID(q, qd, qdd) = tau`` rather than from the explicit ``B^-1 (...)``: see
    :func:`chain_accelerations`.

    Args:
      q, qd: (3n,) configuration and velocity in ``chart``.
      tau: (3n,) generalized forces in ``chart`` (e.g. ``actuation_matrix @ f``).

    Returns:
      (3n,) accelerations.
    """
    q = check_config(robot, q, chart)
    qd = check_config(robot, qd, chart, "qd")
    tau = check_config(robot, tau, chart, "tau")
    s, mw = node_weights(robot, q.dtype)
    # one forward-mode pass over the chain gives B, G and the node accelerations
    segs, dsegs = jax.jvp(lambda x: _chain.segments(robot, x, chart, s), (q,), (qd,))
    return chain_accelerations(chart, robot, segs, dsegs, mw, q, qd, tau)


def _inverse_dynamics(chart, robot, segs, dsegs, mw, q, qd, qdd):
    """Left-hand side of eq. 1, ``B qdd + C qd + G + K q + D qd`` (3n,), without B
    (:func:`pccjax._src.model.chain.inertial_gravity_force`)."""
    return (
        _chain.inertial_gravity_force(robot, segs, dsegs, mw, qd, qdd)
        + stiffness_diag(robot, chart) * q
        + damping_diag(robot, q, chart) * qd
    )


def _straight_phi(robot: Robot, q, chart: str):
    """(3n,) bool: the phi coordinates of the straight segments (paper chart): theta = 0,
    or so small that theta^2, and with it B's phi row, underflows (|theta| below the
    square root of the dtype's smallest normal number: 1.5e-154 in float64), where the
    solve would divide by zero."""
    straight = jnp.zeros((robot.n_segments, 3), dtype=bool)
    if chart == "paper":
        tiny = float(np.sqrt(np.finfo(np.dtype(q.dtype)).tiny))
        straight = straight.at[:, 0].set(jnp.abs(q.reshape(-1, 3)[:, 1]) < tiny)
    return straight.reshape(-1)


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def chain_accelerations(chart, robot, segs, dsegs, mw, q, qd, tau):
    """``qdd`` (3n,) of eq. 1 at ``(q, qd)`` from the chain at ``q`` (``segs``) and its
    derivative along ``qd`` (``dsegs``) and the node mass weights ``mw`` (n, m).

    Differentiated implicitly: ``qdd`` solves ``ID(q, qd, qdd) = tau`` with the inverse
    dynamics ``ID`` (:func:`_inverse_dynamics`), so its tangent is
    ``B^-1 (dtau - dID)``, ``dID`` the tangent of ``ID`` at fixed ``qdd`` (the same
    Cholesky factor as the value). ``ID`` is a recursive Newton-Euler sum over the
    nodes, so at first order (every gradient and Jacobian) neither ``B``'s assembly
    nor the factorisation is differentiated, which makes gradients cheaper to run and
    to compile than those of the explicit ``B^-1 (...)``; second derivatives
    differentiate this rule, value included, and are exact too. In the paper's chart
    the rows of ``phi_i`` at ``theta_i = 0`` carry ``qdd_phi_i = 0`` and a zero
    tangent (they are dropped from eq. 1, see :func:`forward_dynamics`).
    """
    return _solve_factored(chart, robot, segs, dsegs, mw, q, qd, tau)[0]


def _solve_factored(chart, robot, segs, dsegs, mw, q, qd, tau):
    """``(qdd, Cholesky factor of B, straight-phi mask)`` of eq. 1 (the value of
    :func:`chain_accelerations`)."""
    B = _chain.mass_matrix(robot, segs, mw)
    c = _chain.coriolis_force(robot, segs, mw, _chain.node_accelerations(segs, dsegs, qd))
    G = _chain.gravity(robot, segs)
    rhs = tau - c - G - stiffness_diag(robot, chart) * q - damping_diag(robot, q, chart) * qd
    straight = _straight_phi(robot, q, chart)
    if chart == "paper":
        B = B + jnp.diag(straight.astype(B.dtype))
        rhs = jnp.where(straight, 0.0, rhs)
    # without the barrier XLA fuses B's computation into the solve's many scalar
    # consumers and recomputes it for each of them
    B, rhs = jax.lax.optimization_barrier((B, rhs))
    factor = _cholesky(B)
    return _cholesky_apply(factor, rhs), factor, straight


@chain_accelerations.defjvp
def _accelerations_jvp(chart, primals, tangents):
    robot, segs, dsegs, mw, q, qd, tau = primals
    qdd, factor, straight = _solve_factored(chart, *primals)
    id_at = lambda *x: _inverse_dynamics(chart, *x, qdd)
    _, d_id = jax.jvp(id_at, primals[:6], tangents[:6])
    dr = tangents[6] - d_id
    if chart == "paper":
        dr = jnp.where(straight, 0.0, dr)
    return qdd, _cholesky_apply(factor, dr)
