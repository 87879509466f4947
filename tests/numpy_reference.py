"""Independent NumPy float64 reference model of a PCC soft robot (tests, benchmarks).

Written from the paper (Della Santina, Bicchi, Rus 2019, Sec. II-A, eq. 4-8) and
docs/conventions.md §2, docs/model.md §1, docs/model.md §4, docs/actuation.md §1 and docs/feasibility.md §1, without importing or copying ``pccjax``, so that the
library can be checked against it.

Conventions (docs/conventions.md §2):

- ``n`` segments; configurations are batched over a leading axis ``B`` (``B = 1`` is
  fine): ``q`` has shape ``(B, 3n)``, ordered ``[phi_1, theta_1, dL_1, phi_2, ...]``.
- Segment ``i`` has length ``L_i = L0_i + dL_i``; base frame at the origin, ``q = 0``
  is straight along ``+z``.
- Parameters are plain arrays: ``rest_length (n,)``, ``mass (n,)``, ``k_bend (n,)``,
  ``k_axial (n,)``, ``g (3,)``. Nothing else is needed.

Everything is complex-safe so that derivatives are taken by complex-step
differentiation, ``df/dx_k = Im f(x + i h e_k) / h`` with ``h = 1e-30``, which has no
subtractive cancellation and is exact to round-off. The removable singularities of
``sin(theta)/theta`` and friends are evaluated by Maclaurin series in ``u = theta^2``
below ``Re u < 2`` (threshold on the real part, so complex steps take the same branch)
and by closed forms without cancellation above it.

Two independent kinematic formulations are provided:

- the paper's chart, with ``R`` and ``t`` written entry by entry from Sec. II-A;
- the curvature chart ``(kx, ky, dL) = (theta cos phi, theta sin phi, dL)``, where a
  segment is the SE(3) exponential of the constant body twist
  ``omega = (ky, -kx, 0)``, ``v = (0, 0, L)`` (Rodrigues' formula and the left
  Jacobian ``V``). The two are compared in the tests.
"""

from __future__ import annotations

import math

import numpy as np

H_STEP = 1e-30  # complex-step size
_U_SERIES = 2.0  # series branch where Re(theta^2) < _U_SERIES (|theta| < 1.41)
_N_TERMS = 14  # last term < 2^13 / 27! ~ 7e-25 at the threshold

# ---------------------------------------------------------------------------------------
# Entire functions of u = theta^2 (complex-safe)
# ---------------------------------------------------------------------------------------


def _series(u, first):
    """sum_k (-u)^k / (2k + first)!, by Horner's rule; same shape/dtype as ``u``."""
    acc = np.zeros_like(u) + (-1) ** (_N_TERMS - 1) / math.factorial(2 * (_N_TERMS - 1) + first)
    for k in range(_N_TERMS - 2, -1, -1):
        acc = acc * u + (-1) ** k / math.factorial(2 * k + first)
    return acc


def _branch(u, series_first, closed):
    """Series for Re u < threshold, ``closed(u)`` elsewhere (inputs made safe for both)."""
    u = np.asarray(u)
    small = np.real(u) < _U_SERIES
    u_big = np.where(small, 4.0, u)
    u_small = np.where(small, u, 0.0)
    return np.where(small, _series(u_small, series_first), closed(u_big))


def sinc_u(u):
    """S(u) = sin(theta)/theta with u = theta^2. Shape as ``u``."""

    def closed(v):
        t = np.sqrt(v)
        return np.sin(t) / t

    return _branch(u, 1, closed)


def cosc_u(u):
    """C(u) = (1 - cos(theta))/theta^2 = S(u/4)^2 / 2 with u = theta^2. Shape as ``u``."""
    h = sinc_u(np.asarray(u) / 4.0)
    return 0.5 * h * h


def sinc3_u(u):
    """A(u) = (theta - sin(theta))/theta^3 with u = theta^2. Shape as ``u``."""

    def closed(v):
        t = np.sqrt(v)
        return (t - np.sin(t)) / (v * t)

    return _branch(u, 3, closed)


# ---------------------------------------------------------------------------------------
# Helpers
# ---------------------------------------------------------------------------------------


def _segments(q):
    """(B, 3n) -> (B, n, 3)."""
    q = np.asarray(q)
    return q.reshape(q.shape[0], -1, 3)


def _homogeneous(R, t):
    """R (..., 3, 3), t (..., 3) -> (..., 4, 4)."""
    T = np.zeros(R.shape[:-2] + (4, 4), dtype=np.result_type(R, t))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def gauss_legendre_01(m):
    """Gauss-Legendre rule on [0, 1]: nodes (m,), weights (m,) summing to 1."""
    x, w = np.polynomial.legendre.leggauss(int(m))
    return 0.5 * (x + 1.0), 0.5 * w


def complex_step_jacobian(f, x, h=H_STEP):
    """Jacobian of a batched, complex-safe ``f`` by complex step.

    Args:
      f: maps (N, d) -> (N, *out) (real-analytic, written with complex-safe ops).
      x: (B, d) real points.

    Returns:
      (B, *out, d) with entry ``[..., k] = d f / d x_k``.
    """
    x = np.asarray(x, dtype=np.float64)
    B, d = x.shape
    xc = x[:, None, :] + 1j * h * np.eye(d)[None]  # (B, d, d)
    y = np.asarray(f(xc.reshape(B * d, d)))
    y = y.reshape((B, d) + y.shape[1:])
    return np.moveaxis(y.imag / h, 1, -1)


# ---------------------------------------------------------------------------------------
# Kinematics, paper chart (Sec. II-A)
# ---------------------------------------------------------------------------------------


def segment_rt(phi, theta, length, s=1.0):
    """Rotation and translation of the frame at arc fraction ``s`` of a segment.

    Paper Sec. II-A with ``theta -> s theta``, ``L -> s L``. ``1 - cos`` is written as
    ``2 sin^2(./2)`` and ``(1 - cos x)/x`` as ``x C(x^2)`` so nothing cancels.

    Args:
      phi, theta, length, s: broadcast-compatible arrays (real or complex).

    Returns:
      R (*shape, 3, 3), t (*shape, 3), with ``shape`` the broadcast shape.
    """
    phi, theta, length, s = np.broadcast_arrays(*(np.asarray(a) for a in (phi, theta, length, s)))
    th = s * theta
    ell = s * length
    c, sp = np.cos(phi), np.sin(phi)
    ct, st = np.cos(th), np.sin(th)
    vers = 2.0 * np.sin(0.5 * th) ** 2  # 1 - cos(theta)
    R = np.stack(
        [
            np.stack([1.0 - c * c * vers, -sp * c * vers, -c * st], axis=-1),
            np.stack([-sp * c * vers, c * c * vers + ct, -sp * st], axis=-1),
            np.stack([c * st, sp * st, ct], axis=-1),
        ],
        axis=-2,
    )
    u = th * th
    versc = th * cosc_u(u)  # (1 - cos theta) / theta
    t = ell[..., None] * np.stack([-c * versc, -sp * versc, sinc_u(u)], axis=-1)
    return R, t


def segment_transform(q_i, rest_length, s=1.0):
    """The paper's ``T_{i-1}^i`` at arc fraction ``s``.

    Args:
      q_i: (B, 3) ``(phi, theta, dL)``.
      rest_length: scalar or (B,) rest length L0.
      s: scalar or (B,) arc fraction in [0, 1].

    Returns:
      (B, 4, 4).
    """
    q_i = np.asarray(q_i)
    R, t = segment_rt(q_i[:, 0], q_i[:, 1], rest_length + q_i[:, 2], s)
    return _homogeneous(R, t)


def _frames(q, rest_length):
    """Lists (length n+1) of base-frame rotations (B, 3, 3) and origins (B, 3)."""
    qs = _segments(q)
    B, n, _ = qs.shape
    L0 = np.asarray(rest_length, dtype=np.float64).reshape(n)
    R_acc = np.broadcast_to(np.eye(3), (B, 3, 3)).astype(qs.dtype)
    o_acc = np.zeros((B, 3), dtype=qs.dtype)
    Rs, os = [R_acc], [o_acc]
    for i in range(n):
        R, t = segment_rt(qs[:, i, 0], qs[:, i, 1], L0[i] + qs[:, i, 2])
        o_acc = o_acc + np.einsum("bxy,by->bx", R_acc, t)
        R_acc = np.einsum("bxy,byz->bxz", R_acc, R)
        Rs.append(R_acc)
        os.append(o_acc)
    return Rs, os


def forward_kinematics(q, rest_length):
    """Frames S_0 .. S_n in the base frame.

    Args:
      q: (B, 3n). rest_length: (n,).

    Returns:
      (B, n+1, 4, 4); entry 0 is the identity.
    """
    Rs, os = _frames(q, rest_length)
    return _homogeneous(np.stack(Rs, axis=1), np.stack(os, axis=1))


def tip_position(q, rest_length):
    """Tip position (origin of S_n): (B, 3)."""
    _, os = _frames(q, rest_length)
    return os[-1]


def backbone_points(q, rest_length, s):
    """Backbone points at arc fractions ``s`` of every segment.

    Args:
      q: (B, 3n) (real or complex). rest_length: (n,). s: (m,) fractions in [0, 1].

    Returns:
      (B, n, m, 3) in the base frame: ``p_i(s) = o_{i-1} + R_{i-1} t_i(s)``.
    """
    qs = _segments(q)
    n = qs.shape[1]
    L0 = np.asarray(rest_length, dtype=np.float64).reshape(n)
    s = np.asarray(s, dtype=np.float64)
    Rs, os = _frames(q, rest_length)
    pts = []
    for i in range(n):
        _, t = segment_rt(
            qs[:, i, 0, None], qs[:, i, 1, None], L0[i] + qs[:, i, 2, None], s[None, :]
        )  # (B, m, 3)
        pts.append(os[i][:, None, :] + np.einsum("bxy,bmy->bmx", Rs[i], t))
    return np.stack(pts, axis=1)


def check_points(q, rest_length):
    """The paper's check points: (B, 2n, 3) ``[mid_1, end_1, mid_2, end_2, ...]``."""
    p = backbone_points(q, rest_length, np.array([0.5, 1.0]))
    return p.reshape(p.shape[0], -1, 3)


# ---------------------------------------------------------------------------------------
# Kinematics, curvature chart (SE(3) exponential of a constant twist)
# ---------------------------------------------------------------------------------------


def to_curvature(q):
    """(B, 3n) ``[phi, theta, dL, ...]`` -> (B, 3n) ``[theta cos phi, theta sin phi, dL, ...]``."""
    qs = _segments(q)
    k = np.stack(
        [qs[..., 1] * np.cos(qs[..., 0]), qs[..., 1] * np.sin(qs[..., 0]), qs[..., 2]], axis=-1
    )
    return k.reshape(qs.shape[0], -1)


def segment_rt_curvature(kx, ky, length, s=1.0):
    """Frame at arc fraction ``s``, curvature chart, as ``exp`` of a constant twist.

    Body twist per unit arc fraction: ``omega = (ky, -kx, 0)``, ``v = (0, 0, L)``;
    ``R = I + S W + C W^2``, ``t = (I + C W + A W^2) v`` with ``W = [s omega]_x``,
    ``u = s^2 (kx^2 + ky^2)``.

    Args:
      kx, ky, length, s: broadcast-compatible arrays (real or complex).

    Returns:
      R (*shape, 3, 3), t (*shape, 3).
    """
    kx, ky, length, s = np.broadcast_arrays(*(np.asarray(a) for a in (kx, ky, length, s)))
    wx, wy = s * ky, -s * kx
    z = np.zeros_like(wx)
    W = np.stack(
        [np.stack([z, z, wy], -1), np.stack([z, z, -wx], -1), np.stack([-wy, wx, z], -1)], -2
    )
    W2 = W @ W
    u = wx * wx + wy * wy
    S, C, A = sinc_u(u), cosc_u(u), sinc3_u(u)
    eye = np.eye(3)
    R = eye + S[..., None, None] * W + C[..., None, None] * W2
    V = eye + C[..., None, None] * W + A[..., None, None] * W2
    t = (s * length)[..., None] * V[..., :, 2]
    return R, t


def backbone_points_curvature(k, rest_length, s):
    """As :func:`backbone_points`, with ``k`` (B, 3n) in the curvature chart."""
    ks = _segments(k)
    B, n, _ = ks.shape
    L0 = np.asarray(rest_length, dtype=np.float64).reshape(n)
    s = np.asarray(s, dtype=np.float64)
    R_acc = np.broadcast_to(np.eye(3), (B, 3, 3)).astype(ks.dtype)
    o_acc = np.zeros((B, 3), dtype=ks.dtype)
    pts = []
    for i in range(n):
        kx, ky, ell = ks[:, i, 0, None], ks[:, i, 1, None], L0[i] + ks[:, i, 2, None]
        _, t = segment_rt_curvature(kx, ky, ell, s[None, :])
        pts.append(o_acc[:, None, :] + np.einsum("bxy,bmy->bmx", R_acc, t))
        R, t1 = segment_rt_curvature(kx[:, 0], ky[:, 0], ell[:, 0])
        o_acc = o_acc + np.einsum("bxy,by->bx", R_acc, t1)
        R_acc = np.einsum("bxy,byz->bxz", R_acc, R)
    return np.stack(pts, axis=1)


def forward_kinematics_curvature(k, rest_length):
    """Frames S_0 .. S_n, (B, n+1, 4, 4), with ``k`` (B, 3n) in the curvature chart."""
    ks = _segments(k)
    B, n, _ = ks.shape
    L0 = np.asarray(rest_length, dtype=np.float64).reshape(n)
    R_acc = np.broadcast_to(np.eye(3), (B, 3, 3)).astype(ks.dtype)
    o_acc = np.zeros((B, 3), dtype=ks.dtype)
    Rs, os = [R_acc], [o_acc]
    for i in range(n):
        R, t = segment_rt_curvature(ks[:, i, 0], ks[:, i, 1], L0[i] + ks[:, i, 2])
        o_acc = o_acc + np.einsum("bxy,by->bx", R_acc, t)
        R_acc = np.einsum("bxy,byz->bxz", R_acc, R)
        Rs.append(R_acc)
        os.append(o_acc)
    return _homogeneous(np.stack(Rs, axis=1), np.stack(os, axis=1))


# ---------------------------------------------------------------------------------------
# Dynamics terms (docs/model.md §4)
# ---------------------------------------------------------------------------------------


def mass_matrix(q, rest_length, mass, quad_order=5):
    """Thin-rod inertia ``B(q) = sum_i m_i sum_j w_j J_ij^T J_ij``.

    ``J_ij = d p_i(s_j) / dq`` (3, 3n) at the Gauss-Legendre nodes ``s_j`` on [0, 1]
    (weights summing to 1), by complex step.

    Args:
      q: (B, 3n). rest_length, mass: (n,). quad_order: nodes per segment.

    Returns:
      (B, 3n, 3n).
    """
    s, w = gauss_legendre_01(quad_order)
    J = complex_step_jacobian(lambda x: backbone_points(x, rest_length, s), q)  # (B,n,m,3,d)
    m = np.asarray(mass, dtype=np.float64)
    return np.einsum("i,j,bijxk,bijxl->bkl", m, w, J, J)


def kinetic_energy(q, qd, rest_length, mass, quad_order=5):
    """``1/2 qd^T B(q) qd``: (B,)."""
    Bq = mass_matrix(q, rest_length, mass, quad_order)
    return 0.5 * np.einsum("bk,bkl,bl->b", qd, Bq, qd)


def _potential_from_points(p, mass, g, w):
    """p (B, n, m, 3) -> ``-sum_i m_i g . sum_j w_j p_ij``: (B,)."""
    centroid = np.einsum("j,bijx->bix", w, p)
    return -np.einsum("i,x,bix->b", np.asarray(mass, dtype=np.float64), np.asarray(g), centroid)


def segment_centroids(q, rest_length, n_nodes=24):
    """Centroid of every segment's arc, ``int_0^1 p_i(s) ds``: (B, n, 3)."""
    s, w = gauss_legendre_01(n_nodes)
    return np.einsum("j,bijx->bix", w, backbone_points(q, rest_length, s))


def segment_centroids_closed_form(q, rest_length):
    """Same as :func:`segment_centroids` in closed form (for testing the quadrature).

    ``int_0^1 t(s) ds = L [c (S - 1)/theta, s (S - 1)/theta, (1 - cos theta)/theta^2]
    = L [-c theta A, -s theta A, C]``, mapped by the segment's base frame.
    """
    qs = _segments(q)
    n = qs.shape[1]
    L0 = np.asarray(rest_length, dtype=np.float64).reshape(n)
    Rs, os = _frames(q, rest_length)
    out = []
    for i in range(n):
        phi, th, ell = qs[:, i, 0], qs[:, i, 1], L0[i] + qs[:, i, 2]
        u = th * th
        tbar = ell[:, None] * np.stack(
            [-np.cos(phi) * th * sinc3_u(u), -np.sin(phi) * th * sinc3_u(u), cosc_u(u)], -1
        )
        out.append(os[i] + np.einsum("bxy,by->bx", Rs[i], tbar))
    return np.stack(out, axis=1)


def potential_gravity(q, rest_length, mass, g=(0.0, 0.0, -9.81), n_nodes=24):
    """``U = -sum_i m_i g . centroid_i``: (B,).

    The centroid integral uses ``n_nodes`` Gauss-Legendre nodes (24: exact to
    round-off for theta up to several 2 pi).
    """
    s, w = gauss_legendre_01(n_nodes)
    return _potential_from_points(backbone_points(q, rest_length, s), mass, g, w)


def gravity_vector(q, rest_length, mass, g=(0.0, 0.0, -9.81), n_nodes=24):
    """``G(q) = dU/dq`` by complex step: (B, 3n)."""
    return complex_step_jacobian(lambda x: potential_gravity(x, rest_length, mass, g, n_nodes), q)


def stiffness_matrix(k_bend, k_axial):
    """``K = blockdiag(diag(0, k_bend_i, k_axial_i))``: (3n, 3n)."""
    kb = np.asarray(k_bend, dtype=np.float64)
    ka = np.asarray(k_axial, dtype=np.float64)
    return np.diag(np.stack([np.zeros_like(kb), kb, ka], axis=-1).reshape(-1))


def elastic_force(q, k_bend, k_axial):
    """``K q``: (B, 3n)."""
    return np.asarray(q) @ stiffness_matrix(k_bend, k_axial).T


def elastic_energy(q, k_bend, k_axial):
    """``sum_i 1/2 k_bend_i theta_i^2 + 1/2 k_axial_i dL_i^2``: (B,)."""
    qs = _segments(q)
    kb = np.asarray(k_bend, dtype=np.float64)
    ka = np.asarray(k_axial, dtype=np.float64)
    return 0.5 * (kb * qs[..., 1] ** 2 + ka * qs[..., 2] ** 2).sum(-1)


def potential_gravity_curvature(k, rest_length, mass, g=(0.0, 0.0, -9.81), n_nodes=24):
    """:func:`potential_gravity` with ``k`` (B, 3n) in the curvature chart: (B,)."""
    s, w = gauss_legendre_01(n_nodes)
    return _potential_from_points(backbone_points_curvature(k, rest_length, s), mass, g, w)


# ---------------------------------------------------------------------------------------
# Actuation (paper eq. 4-8, docs/actuation.md §1)
# ---------------------------------------------------------------------------------------


def alpha(q_i, rest_length):
    """The paper's ``alpha_i`` (eq. 5, limit eq. 6 at theta = 0): (B, 3, 3).

    ``L (theta - sin theta)/theta^2 = L theta A(theta^2)``, ``sin theta/theta = S``.

    Args:
      q_i: (B, 3) ``(phi, theta, dL)``. rest_length: scalar or (B,).
    """
    q_i = np.asarray(q_i, dtype=np.float64)
    phi, th, ell = q_i[:, 0], q_i[:, 1], rest_length + q_i[:, 2]
    c, s, st = np.cos(phi), np.sin(phi), np.sin(th)
    u = th * th
    out = np.zeros(q_i.shape[:1] + (3, 3))
    out[:, 0, 0], out[:, 0, 1] = -c * st, -s * st
    out[:, 1, 0], out[:, 1, 1], out[:, 1, 2] = -s, c, ell * th * sinc3_u(u)
    out[:, 2, 2] = sinc_u(u)
    return out


def alpha_inv(q_i, rest_length):
    """The paper's generalized inverse (eq. 7, clean form in docs/actuation.md §1): (B, 3, 3).

    ``theta != 0``: the inverse of ``alpha``; ``theta == 0``:
    ``[[0, -s_phi, 0], [0, c_phi, 0], [0, 0, 1]]``. Note ``L (th - sth)/(th sth) =
    L theta A / S`` and ``th / sth = 1/S``.

    Args:
      q_i: (B, 3). rest_length: scalar or (B,).
    """
    q_i = np.asarray(q_i, dtype=np.float64)
    phi, th, ell = q_i[:, 0], q_i[:, 1], rest_length + q_i[:, 2]
    c, s = np.cos(phi), np.sin(phi)
    zero = th == 0
    st = np.where(zero, 1.0, np.sin(th))
    u = th * th
    S, A = sinc_u(u), sinc3_u(u)
    e13 = ell * th * A / S
    out = np.zeros(q_i.shape[:1] + (3, 3))
    out[:, 0, 0] = np.where(zero, 0.0, -c / st)
    out[:, 1, 0] = np.where(zero, 0.0, -s / st)
    out[:, 0, 1], out[:, 1, 1] = -s, c
    out[:, 0, 2], out[:, 1, 2] = s * e13, -c * e13
    out[:, 2, 2] = 1.0 / S
    return out


def dq_dk_transpose(q_i):
    """``(dq/dk)^T`` for one segment, ``theta != 0``: (B, 3, 3).

    With ``phi = atan2(ky, kx)``, ``theta = |k|``: rows are ``kx, ky, dL``, columns
    ``phi, theta, dL``: ``[[-s/th, c, 0], [c/th, s, 0], [0, 0, 1]]``. Entries for
    ``theta = 0`` are set to 0 (undefined there).
    """
    q_i = np.asarray(q_i, dtype=np.float64)
    phi, th = q_i[:, 0], q_i[:, 1]
    c, s = np.cos(phi), np.sin(phi)
    inv = np.where(th == 0, 0.0, 1.0 / np.where(th == 0, 1.0, th))
    out = np.zeros(q_i.shape[:1] + (3, 3))
    out[:, 0, 0], out[:, 0, 1] = -s * inv, c
    out[:, 1, 0], out[:, 1, 1] = c * inv, s
    out[:, 2, 2] = 1.0
    return out


ALPHA_K_AT_ZERO = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


def alpha_curvature(q_i, rest_length):
    """``alpha_k = (dq/dk)^T alpha`` (docs/actuation.md §1), numerically: (B, 3, 3).

    Built by the matrix product where theta != 0 (no closed form), and set to its
    limit ``[[0, 1, 0], [-1, 0, 0], [0, 0, 1]]`` where theta == 0.

    Args:
      q_i: (B, 3) in the paper's chart. rest_length: scalar or (B,).
    """
    q_i = np.asarray(q_i, dtype=np.float64)
    ak = dq_dk_transpose(q_i) @ alpha(q_i, rest_length)
    return np.where((q_i[:, 1] == 0)[:, None, None], ALPHA_K_AT_ZERO, ak)


def generalized_force_curvature(q, rest_length, mass, k_bend, k_axial, g=(0.0, 0.0, -9.81)):
    """``tau_k = dU_grav/dk + K_k k`` in the curvature chart: (B, n, 3).

    Gravity by complex step through the SE(3)-exponential kinematics in ``k``;
    elastic term ``(k_bend kx, k_bend ky, k_axial dL)``.
    """
    k = to_curvature(q)
    Gk = complex_step_jacobian(lambda x: potential_gravity_curvature(x, rest_length, mass, g), k)
    ks = _segments(k)
    kb = np.asarray(k_bend, dtype=np.float64)
    ka = np.asarray(k_axial, dtype=np.float64)
    elastic = np.stack([kb * ks[..., 0], kb * ks[..., 1], ka * ks[..., 2]], axis=-1)
    return _segments(Gk) + elastic


def steady_state_wrench_curvature(q, rest_length, mass, k_bend, k_axial, g=(0.0, 0.0, -9.81)):
    """Steady-state local wrench ``tau_xyz``, continuous at theta = 0: (B, n, 3).

    Solves ``alpha_k tau_xyz = tau_k`` per segment (docs/actuation.md §1 and docs/feasibility.md §1). Equals
    ``alpha^-1 (K q + G(q))`` wherever theta_i != 0.

    Args:
      q: (B, 3n) paper chart. rest_length, mass, k_bend, k_axial: (n,). g: (3,).
    """
    qs = _segments(q)
    B, n, _ = qs.shape
    L0 = np.asarray(rest_length, dtype=np.float64).reshape(n)
    tau_k = generalized_force_curvature(q, rest_length, mass, k_bend, k_axial, g)
    ak = np.stack([alpha_curvature(qs[:, i], L0[i]) for i in range(n)], axis=1)
    return np.linalg.solve(ak, tau_k[..., None])[..., 0]


def steady_state_wrench_paper(q, rest_length, mass, k_bend, k_axial, g=(0.0, 0.0, -9.81)):
    """The paper's variant ``alpha^-1(q) (K q + G(q))`` with eq. 7: (B, n, 3).

    Discontinuous at theta_i = 0 (docs/actuation.md §1); for comparison.
    """
    qs = _segments(q)
    B, n, _ = qs.shape
    L0 = np.asarray(rest_length, dtype=np.float64).reshape(n)
    tau = _segments(elastic_force(q, k_bend, k_axial) + gravity_vector(q, rest_length, mass, g))
    ainv = np.stack([alpha_inv(qs[:, i], L0[i]) for i in range(n)], axis=1)
    return np.einsum("bixy,biy->bix", ainv, tau)


def chamber_matrix(delta):
    """Eq. 4: (3, 4) ``[[0, 0, D, -D], [-D, D, 0, 0], [1, 1, 1, 1]]``."""
    d = float(delta)
    return np.array([[0.0, 0.0, d, -d], [-d, d, 0.0, 0.0], [1.0, 1.0, 1.0, 1.0]])


def vacuum_margin(tau_xyz, delta):
    """``-delta tau_z - |tau_x| - |tau_y|`` per segment (>= 0 iff ``tau_xyz = M f``
    has a solution with ``f <= 0``).

    Args:
      tau_xyz: (..., n, 3). delta: scalar or (n,).

    Returns:
      (..., n).
    """
    tau_xyz = np.asarray(tau_xyz)
    return (
        -np.asarray(delta) * tau_xyz[..., 2]
        - np.abs(tau_xyz[..., 0])
        - np.abs(tau_xyz[..., 1])
    )
