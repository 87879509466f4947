"""Actuation map ``tau = g(q) f = alpha(q) M f`` (paper eq. 3-8).

Per segment, ``M`` (eq. 4) maps the four chamber forces to the local wrench
``tau_xyz = (tau_x, tau_y, f_z)`` and ``alpha`` (eq. 5/6) maps that wrench to
generalized forces. In the curvature chart the map is ``alpha_k = (dq/dk)^T alpha``
in closed form (entire in ``(kx, ky)``):

    alpha_k = [[-kx ky A,      1 - ky^2 A, L kx A],
               [-(1 - kx^2 A), kx ky A,    L ky A],
               [0,             0,          S     ]]

with ``S = sin(theta)/theta``, ``A = (theta - sin theta)/theta^3``; its determinant is
``S^2``, so it is invertible everywhere except at ``theta = pi, 2 pi, ...``.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.linalg import block_diag

from pccjax._src.model.dynamics import gravity_vector, stiffness_matrix
from pccjax._src.model.kinematics import check_chart, check_config, from_curvature, to_curvature
from pccjax._src.model.robot import Robot
from pccjax._src.model.segment import alpha_inv_numerator
from pccjax._src.model.special import sinc3_sq, sinc_sq
from pccjax._src.model.trig import sincos

SINGULAR_MARGIN = -1.0
"""Actuation margin [N m] reported for a segment at a singularity of alpha (theta = pi, 2 pi)."""


def default_singular_tol(dtype) -> float:
    """``sqrt(eps)`` of ``dtype``: alpha counts as singular where ``|sin(theta) / theta|``
    is below it (and theta > 1)."""
    return float(np.sqrt(np.finfo(np.dtype(dtype)).eps))


def singular_curvature(k, singular_tol: float):
    """(...,) bool: alpha is singular at the curvature-chart segment configurations
    k (..., 3): ``|sin(theta) / theta| <= singular_tol`` with ``theta^2 = kx^2 + ky^2 > 1``
    (theta = pi, 2 pi, ...; the same test as the feasibility checks' on theta)."""
    u = k[..., 0] * k[..., 0] + k[..., 1] * k[..., 1]
    return (jnp.abs(sinc_sq(u)) <= singular_tol) & (u > 1.0)


def chamber_matrix(delta):
    """The paper's chamber matrix M (eq. 4).

    Args:
      delta: scalar chamber distance Delta from the segment axis [m].

    Returns:
      (3, 4) ``[[0, 0, D, -D], [-D, D, 0, 0], [1, 1, 1, 1]]``.
    """
    d = jnp.asarray(delta)
    z, o = jnp.zeros_like(d), jnp.ones_like(d)
    return jnp.stack(
        [jnp.stack([z, z, d, -d]), jnp.stack([-d, d, z, z]), jnp.stack([o, o, o, o])]
    )


def _segment_config(q_i, chart):
    check_chart(chart)
    q_i = jnp.asarray(q_i)
    if q_i.shape != (3,):
        raise ValueError(f"q_i: expected shape (3,), got {q_i.shape}")
    return q_i


def _alpha_paper(q_i, rest_length):
    phi, th, dl = q_i[0], q_i[1], q_i[2]
    L = rest_length + dl
    u = th * th
    S, A = sinc_sq(u), sinc3_sq(u)
    s, c = sincos(phi)
    z = jnp.zeros_like(th)
    sth = th * S
    return jnp.stack(
        [
            jnp.stack([-c * sth, -s * sth, z]),
            jnp.stack([-s, c, L * th * A]),
            jnp.stack([z, z, S]),
        ]
    )


def alpha_curvature(k_i, rest_length):
    kx, ky, dl = k_i[0], k_i[1], k_i[2]
    L = rest_length + dl
    u = kx * kx + ky * ky
    S, A = sinc_sq(u), sinc3_sq(u)
    z = jnp.zeros_like(kx)
    return jnp.stack(
        [
            jnp.stack([-kx * ky * A, 1 - ky * ky * A, L * kx * A]),
            jnp.stack([-(1 - kx * kx * A), kx * ky * A, L * ky * A]),
            jnp.stack([z, z, S]),
        ]
    )


@functools.partial(jax.jit, static_argnames=("chart",))
def alpha(q_i, rest_length, *, chart: str = "paper"):
    """The kinematic map ``alpha_i`` from ``tau_xyz`` to generalized forces.

    Args:
      q_i: (3,) ``(phi, theta, dL)`` (eq. 5, with the limit eq. 6 at theta = 0),
        or ``(kx, ky, dL)`` with ``chart="curvature"`` (returns ``alpha_k``).
      rest_length: scalar L0 [m].

    Returns:
      (3, 3) ``alpha`` with ``tau_i = alpha @ tau_xyz``.
    """
    q_i = _segment_config(q_i, chart)
    fn = _alpha_paper if chart == "paper" else alpha_curvature
    return fn(q_i, jnp.asarray(rest_length, dtype=q_i.dtype))


def alpha_inv_paper(q_i, rest_length):
    """The paper's generalized inverse (eq. 7) of one segment, ``N / S``
    (:func:`pccjax._src.model.segment.alpha_inv_numerator`)."""
    N, S = alpha_inv_numerator(q_i, rest_length, "paper")
    return N / S


def alpha_inv_curvature(k_i, rest_length):
    """The inverse of ``alpha_k`` of one segment, ``N / S``
    (:func:`pccjax._src.model.segment.alpha_inv_numerator`)."""
    N, S = alpha_inv_numerator(k_i, rest_length, "curvature")
    return N / S


@functools.partial(jax.jit, static_argnames=("chart",))
def alpha_inv(q_i, rest_length, *, chart: str = "paper"):
    """Inverse of ``alpha_i``: ``tau_xyz = alpha_inv @ tau_i``.

    With ``chart="paper"`` this is the paper's generalized inverse (eq. 7): the
    inverse for theta != 0 and ``[[0, -s_phi, 0], [0, c_phi, 0], [0, 0, 1]]`` at
    theta == 0 exactly, so ``alpha @ alpha_inv = diag(0, 1, 1)`` there (eq. 8). It is
    discontinuous at theta = 0: it drops the finite limit of ``tau_phi / sin(theta)``.
    With ``chart="curvature"`` it is the true inverse of
    ``alpha_k``, smooth everywhere except where ``sin(theta) = 0`` with theta != 0.

    Both are unbounded (entries of order ``1/sin(theta)``) near theta = pi, 2 pi.

    Args:
      q_i: (3,) segment configuration in ``chart``.
      rest_length: scalar L0 [m].

    Returns:
      (3, 3).
    """
    q_i = _segment_config(q_i, chart)
    fn = alpha_inv_paper if chart == "paper" else alpha_inv_curvature
    return fn(q_i, jnp.asarray(rest_length, dtype=q_i.dtype))


@functools.partial(jax.jit, static_argnames=("chart",))
def actuation_matrix(robot: Robot, q, *, chart: str = "paper"):
    """The actuation matrix ``g(q)`` (block diagonal, blocks ``alpha_i M_i``).

    Args:
      robot: the robot.
      q: (3n,) configuration in ``chart``.

    Returns:
      (3n, 4n) with ``tau = g(q) f`` (generalized forces in ``chart``).
    """
    q_seg = check_config(robot, q, chart).reshape(-1, 3)
    fn = _alpha_paper if chart == "paper" else alpha_curvature
    blocks = [
        fn(q_seg[i], robot.rest_length[i]) @ chamber_matrix(robot.delta[i])
        for i in range(robot.n_segments)
    ]
    return block_diag(*blocks)


@functools.partial(jax.jit, static_argnames=("chart", "variant"))
def steady_state_wrench(robot: Robot, q, *, chart: str = "paper", variant: str = "curvature"):
    """Steady-state chamber wrench ``tau_xyz = alpha^-1(q) (K q + G(q))`` (eq. 18).

    This is what controller (17) and sub-map 1 demand to hold ``q`` at rest.

    Args:
      q: (3n,) configuration in ``chart``.
      variant: ``"curvature"`` (default): computed in the curvature chart,
        ``alpha_k^-1 (K_k k + G_k(k))``, continuous at theta = 0; ``"paper"``: the
        paper's generalized inverse (eq. 7) applied to ``K q + G(q)`` in the paper's
        chart, which drops the finite limit of ``tau_phi / sin(theta)`` at theta = 0
        exactly and so is discontinuous there.

    Returns:
      (n, 3) ``(tau_x, tau_y, f_z)`` per segment; unbounded near theta = pi.
    """

    if variant not in ("curvature", "paper"):
        raise ValueError(f"variant: must be 'curvature' or 'paper', got {variant!r}")
    q = check_config(robot, q, chart)
    n = robot.n_segments
    work = variant
    if work == "curvature":
        x = to_curvature(q) if chart == "paper" else q
    else:
        x = from_curvature(q) if chart == "curvature" else q
    tau = stiffness_matrix(robot, chart=work) @ x + gravity_vector(robot, x, chart=work)
    inv = alpha_inv_curvature if work == "curvature" else alpha_inv_paper
    xs, ts = x.reshape(n, 3), tau.reshape(n, 3)
    return jnp.stack([inv(xs[i], robot.rest_length[i]) @ ts[i] for i in range(n)])
