"""Closed forms of one PCC segment (paper Sec. II-A, eq. 5-7), in the curvature chart.

Every quantity of a segment that the model needs is written here once, as a function
of the segment's own curvature coordinates ``k_i = (kx, ky, dL)`` and rest length
``L0`` (length ``L = L0 + dL``), exact at theta = 0 through the entire functions
``S, C, A`` of ``u = theta^2`` (:func:`pccjax._src.model.special.sca`, the one place of the
theta = 0 series):

- the frame at arc fraction s (:func:`rotation`, :func:`offset`, :func:`segment_rt`):
  with ``X = s kx, Y = s ky, l = s L``, a point of the arc is
  ``l (-X C, -Y C, S)`` and the rotation is ``exp([w]x)``, ``w = (Y, -X, 0)``;
- the arc centroid ``L (-kx A, -ky A, C)`` (:func:`centroid`), exact (no quadrature);
- all of the above with their first derivatives along the segment's own coordinates,
  vectorized over segments and arc fractions (:func:`local`: the chain of frames and
  the dynamics are built from it);
- evenly spaced backbone points by a Chebyshev recurrence (:func:`arc_coordinates`);
- ``alpha^-1 = N / S`` with a numerator ``N`` that is finite at theta = pi, 2 pi
  (:func:`alpha_inv_numerator`), in both charts;
- the chart Jacobian ``dk/dq`` (:func:`dk_dq`).

Shapes: ``k`` (n, 3), ``rest_length`` (n,), ``s`` (m,); c = a segment's 3 coordinates.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from pccjax._src.model.special import sca
from pccjax._src.model.trig import sincos


def rotation(X, Y, S, C):
    """Rotation (..., 3, 3) of the frame at curvature ``(X, Y)`` with ``S, C`` of
    ``X^2 + Y^2``: ``exp([w]x)``, ``w = (Y, -X, 0)``."""
    u = X * X + Y * Y
    return jnp.stack(
        [
            jnp.stack([1 - X * X * C, -X * Y * C, -X * S], axis=-1),
            jnp.stack([-X * Y * C, 1 - Y * Y * C, -Y * S], axis=-1),
            jnp.stack([X * S, Y * S, 1 - u * C], axis=-1),
        ],
        axis=-2,
    )


def offset(X, Y, ell, S, C):
    """Origin (..., 3) of the frame at curvature ``(X, Y)`` and arc length ``ell``."""
    return ell[..., None] * jnp.stack([-X * C, -Y * C, S], axis=-1)


def centroid(kx, ky, L, C, A):
    """Exact arc centroid ``integral_0^1 t(s) ds = L (-kx A, -ky A, C)`` (..., 3)."""
    return L[..., None] * jnp.stack([-kx * A, -ky * A, C], axis=-1)


def segment_rt(k_i, length, s):
    """Rotation and translation of the frame at arc fraction ``s`` of one segment.

    Args:
      k_i: (3,) ``(kx, ky, dL)`` of the segment.
      length: scalar rest length L0 [m].
      s: scalar or (m,) arc fractions in [0, 1].

    Returns:
      R: (*s.shape, 3, 3), t: (*s.shape, 3) [m] in the segment's base frame.
    """
    s = jnp.asarray(s, dtype=k_i.dtype)
    X, Y = s * k_i[0], s * k_i[1]
    ell = s * (length + k_i[2])
    S, C, _ = sca(X * X + Y * Y)[0]
    return rotation(X, Y, S, C), offset(X, Y, ell, S, C)


def arc_centroid(k_i, length):
    """Exact centroid (3,) [m] of one segment's arc in its base frame (:func:`centroid`)."""
    kx, ky = k_i[0], k_i[1]
    _, C, A = sca(kx * kx + ky * ky)[0]
    return centroid(kx, ky, length + k_i[2], C, A)


class Local(NamedTuple):
    """Local quantities of every segment in its own base frame (leading axis n); the
    last axis of a Jacobian is the segment's own coordinate (kx, ky, dL)."""

    rho: jax.Array  # (n, 3, 3) end rotation
    t: jax.Array  # (n, 3) end offset
    dt: jax.Array  # (n, 3, c)
    p: jax.Array  # (n, m, 3) offsets of the points at the fractions s
    dp: jax.Array  # (n, m, 3, c)
    omega: jax.Array  # (n, 3, c) angular velocity of the end frame (base-frame axes)
    a: jax.Array  # (n, 3) arc centroid
    da: jax.Array  # (n, 3, c)


def local(k, rest_length, s) -> Local:
    """:class:`Local` of every segment: ``k`` (n, 3), ``rest_length`` (n,), ``s`` (m,)
    arc fractions (may be empty).

    The end rotation is ``exp([w]x)`` with ``w = (ky, -kx, 0)``, so its angular
    velocity is ``J_l(w) dw`` with the left Jacobian ``J_l = I + C [w]x + A [w]x^2``.
    The derivatives of ``S, C, A`` in u come from the same :func:`sca` pass.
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
    P = offset(X, Y, ell, S, C)  # (n, m+1, 3)
    g = (sp[None, :] * ell)[..., None]
    dP = jnp.stack(
        [
            g * jnp.stack([-C - 2 * X * X * C1, -2 * X * Y * C1, 2 * X * S1], axis=-1),
            g * jnp.stack([-2 * X * Y * C1, -C - 2 * Y * Y * C1, 2 * Y * S1], axis=-1),
            sp[None, :, None] * jnp.stack([-X * C, -Y * C, S], axis=-1),
        ],
        axis=-1,
    )  # (n, m+1, 3, 3)
    Se, Ce, Ae, Ce1, Ae1 = S[:, -1], C[:, -1], A[:, -1], C1[:, -1], A1[:, -1]
    z = jnp.zeros_like(kx)
    omega = jnp.stack(
        [
            jnp.stack([Ae * kx * ky, 1 - Ae * kx * kx, z], axis=-1),
            jnp.stack([Ae * ky * ky - 1, -Ae * kx * ky, z], axis=-1),
            jnp.stack([-Ce * ky, Ce * kx, z], axis=-1),
        ],
        axis=-2,
    )
    Ln = L[:, None]
    da = jnp.stack(
        [
            Ln * jnp.stack([-Ae - 2 * kx * kx * Ae1, -2 * kx * ky * Ae1, 2 * kx * Ce1], axis=-1),
            Ln * jnp.stack([-2 * kx * ky * Ae1, -Ae - 2 * ky * ky * Ae1, 2 * ky * Ce1], axis=-1),
            jnp.stack([-kx * Ae, -ky * Ae, Ce], axis=-1),
        ],
        axis=-1,
    )
    return Local(
        rho=rotation(kx, ky, Se, Ce), t=P[:, -1], dt=dP[:, -1], p=P[:, :-1], dp=dP[:, :-1],
        omega=omega, a=centroid(kx, ky, L, Ce, Ae), da=da,
    )


def arc_coordinates(k, rest_length, count: int):
    """Backbone points at arc fractions ``j / (count - 1)`` of every segment, in its
    base frame, as their x, y, z coordinates (each (n, count)) [m], and their spacing
    ``ds = L / (count - 1)`` (n,) [m].

    k: (n, 3) curvature coordinates. With ``a = theta / (count - 1)`` the point j is
    ``L [-kx, -ky, 0] (1 - cos j a) / theta^2 + L [0, 0, 1] sin(j a) / theta``; the
    Chebyshev recurrences in ``cos a`` give ``(1 - cos j a) / a^2`` and ``sin(j a) / a``
    from one ``sin a / a`` and ``(1 - cos a) / a^2``: no transcendental per point,
    finite and smooth at theta = 0.
    """
    m = count - 1
    kx, ky = k[:, 0], k[:, 1]
    L = rest_length + k[:, 2]
    S1, C1, _ = sca((kx * kx + ky * ky) / (m * m))[0]  # sin a / a, (1 - cos a) / a^2
    d = (kx * kx + ky * ky) / (m * m) * C1  # 1 - cos a
    zero, one = jnp.zeros_like(kx), jnp.ones_like(kx)

    def step(carry, _):
        v0, v1, u0, u1 = carry  # V = (1 - cos j a) / (1 - cos a), U = sin(j a) / sin(a)
        v2, u2 = 2 * v1 - v0 + 2 - 2 * d * v1, 2 * u1 - u0 - 2 * d * u1
        return (v1, v2, u1, u2), (v2, u2)

    # a loop, not unrolled: XLA would recompute the chain in every point's consumer
    _, (Vs, Us) = jax.lax.scan(step, (zero, one, zero, one), None, length=count - 2)
    V = jnp.concatenate([jnp.stack([zero, one], axis=-1), Vs.T], axis=-1)  # (n, count)
    U = jnp.concatenate([jnp.stack([zero, one], axis=-1), Us.T], axis=-1)
    bend = (L * C1 / (m * m))[:, None] * V  # (1 - cos j a) L / theta^2
    axial = (L * S1 / m)[:, None] * U  # L sin(j a) / theta
    return (-kx[:, None] * bend, -ky[:, None] * bend, axial), L / m


def arc_points(k, rest_length, count: int):
    """:func:`arc_coordinates` as points (n, count, 3) [m], and ds (n,) [m]."""
    xyz, ds = arc_coordinates(k, rest_length, count)
    return jnp.stack(xyz, axis=-1), ds


def dk_dq(q_i):
    """E = dk/dq (3, 3) of one segment in the paper's chart, q_i = (phi, theta, dL)."""
    s, c = sincos(q_i[0])
    th = q_i[1]
    z, o = jnp.zeros_like(th), jnp.ones_like(th)
    return jnp.stack(
        [jnp.stack([-th * s, c, z]), jnp.stack([th * c, s, z]), jnp.stack([z, z, o])]
    )


def alpha_inv_numerator(x_i, rest_length, chart: str):
    """``(N, S)`` with ``alpha^-1 = N / S`` for one segment (eq. 7): ``N`` (3, 3) finite
    at the singular angles theta = pi, 2 pi, where ``S = sin(theta) / theta`` vanishes.

    ``x_i``: (3,) the segment in ``chart`` (``"curvature"``: ``(kx, ky, dL)``, the
    inverse of ``alpha_k = (dq/dk)^T alpha``; ``"paper"``: ``(phi, theta, dL)``, the
    paper's generalized inverse, with ``S = 1`` at theta = 0 exactly).
    """
    L = rest_length + x_i[2]
    if chart == "curvature":
        kx, ky = x_i[0], x_i[1]
        S, _, A = sca(kx * kx + ky * ky)[0]
        z, o = jnp.zeros_like(kx), jnp.ones_like(kx)
        N = jnp.stack(
            [
                jnp.stack([kx * ky * A, -(1 - ky * ky * A), L * A * ky]),
                jnp.stack([1 - kx * kx * A, -kx * ky * A, -L * A * kx]),
                jnp.stack([z, z, o]),
            ]
        )
        return N, S
    phi, th = x_i[0], x_i[1]
    zero = th == 0
    S, _, A = sca(th * th)[0]
    inv_th = 1.0 / jnp.where(zero, 1.0, th)
    s, c = sincos(phi)
    z, o = jnp.zeros_like(th), jnp.ones_like(th)
    N = jnp.stack(
        [
            jnp.stack([jnp.where(zero, z, -c * inv_th), -s * jnp.where(zero, o, S), jnp.where(zero, z, s * L * th * A)]),
            jnp.stack([jnp.where(zero, z, -s * inv_th), c * jnp.where(zero, o, S), jnp.where(zero, z, -c * L * th * A)]),
            jnp.stack([z, z, o]),
        ]
    )
    return N, jnp.where(zero, o, S)
