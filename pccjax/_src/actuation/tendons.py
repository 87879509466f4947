"""Tendons: length, its Jacobian and the generalized forces of tension (virtual work).

A tendon at angle ``a`` in the cross-section and distance ``d(x)`` from the axis
(``x in [0, 1]`` the arc fraction of a segment, ``d`` linear from ``d0`` to ``d1``) runs
along the curve ``p(x) + R(x) d(x) (cos a, sin a, 0)`` of a segment. With the segment's
frame ``R(x) = exp([x w]x)``, ``w = (ky, -kx, 0)`` (``docs/model.md``), its tangent is
``R(x) (d' cos a, d' sin a, L + d(x) c)`` with ``c = kx cos a + ky sin a``,
``d' = d1 - d0``, ``L = L0 + dL``, so the segment adds the length

    l_i = integral_0^1 sqrt(d'^2 + (L + c d(x))^2) dx,

exact for PCC (no torsion: the cross-section axes are carried without twist), computed
with Gauss-Legendre nodes (the integrand is analytic and nearly linear in x). Its
derivatives along ``(kx, ky, dL)`` are ``integral h(x) (d cos a, d sin a, 1) dx`` with
``h = (L + c d) / sqrt(d'^2 + (L + c d)^2)``. A tension ``T >= 0`` does the virtual work
``-T dl``, so its generalized force is ``tau = -J_l^T T`` (``J_l = dl/dq``) in every
segment the tendon crosses. See ``docs/tendons.md``.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from pccjax._src.model.charts import as_curvature, check_config
from pccjax._src.model.robot import Robot
from pccjax._src.model.segment import dk_dq
from pccjax._src.model.trig import sincos

QUAD_NODES = 8
"""Gauss-Legendre nodes per segment for the tendon length (error below 1e-15 relative
for slopes ``|d'| < L``)."""


def _nodes(dtype):
    x, w = np.polynomial.legendre.leggauss(QUAD_NODES)
    return jnp.asarray(0.5 * (x + 1.0), dtype), jnp.asarray(0.5 * w, dtype)


def _segment_terms(robot: Robot, k):
    """Per tendon and segment (m, n): the length and its derivatives along (kx, ky, dL)
    (m, n, 3), zero in the segments a tendon does not cross. ``k`` (n, 3)."""
    t = robot.tendons
    x, w = _nodes(k.dtype)
    x, w = x[None, None, :], w[None, None, :]
    sa, ca = sincos(t.angle)  # (m,)
    d0, d1 = t.distance[..., 0], t.distance[..., 1]  # (m, n)
    L = robot.rest_length + k[:, 2]  # (n,)
    c = ca[:, None] * k[None, :, 0] + sa[:, None] * k[None, :, 1]  # (m, n)
    d = d0[..., None] + (d1 - d0)[..., None] * x  # (m, n, q)
    y = L[None, :, None] + c[..., None] * d
    slope2 = ((d1 - d0) ** 2)[..., None]
    root = jnp.sqrt(slope2 + y * y)
    h = y / root
    length = jnp.sum(w * root, axis=-1)
    hd = jnp.sum(w * h * d, axis=-1)
    grad = jnp.stack([ca[:, None] * hd, sa[:, None] * hd, jnp.sum(w * h, axis=-1)], axis=-1)
    crossed = jnp.asarray(t.crossed(robot.n_segments), k.dtype)
    return length * crossed, grad * crossed[..., None]


def check_tensions(robot: Robot, tensions, name: str = "tensions"):
    """Validates tensions (m,): shape, and for concrete values finite and >= 0."""
    m = robot.tendons.count
    tensions = jnp.asarray(tensions)
    if tensions.shape != (m,):
        raise ValueError(f"{name}: expected shape ({m},) for a robot with {m} tendons, got {tensions.shape}")
    if not isinstance(tensions, jax.core.Tracer):
        v = np.asarray(tensions)
        if not np.isfinite(v).all() or (v < 0).any():
            raise ValueError(f"{name}: a tendon pulls: tensions must be finite and >= 0 [N], got {v.tolist()}")
    return tensions


@functools.partial(jax.jit, static_argnames=("chart",))
def tendon_lengths(robot: Robot, q, *, chart: str = "paper"):
    """Length of every tendon from the base to its anchor.

    Args:
      robot: the robot, with its :class:`pccjax.Tendons`.
      q: (3n,) configuration in ``chart``.

    Returns:
      (m,) lengths [m].
    """
    k = as_curvature(robot, q, chart)
    return jnp.sum(_segment_terms(robot, k)[0], axis=1)


def _jacobian(robot: Robot, q, chart: str):
    n = robot.n_segments
    k = as_curvature(robot, q, chart)  # (checks the chart and the shape)
    grad = _segment_terms(robot, k)[1]  # (m, n, 3) along (kx, ky, dL)
    if chart == "paper":
        E = jax.vmap(dk_dq)(jnp.asarray(q).reshape(n, 3))  # (n, 3, 3) dk/dq
        grad = jnp.einsum("mnk,nkq->mnq", grad, E)
    return grad.reshape(grad.shape[0], 3 * n)


@functools.partial(jax.jit, static_argnames=("chart",))
def tendon_jacobian(robot: Robot, q, *, chart: str = "paper"):
    """``J_l = dl/dq``, the Jacobian of the tendon lengths.

    Args:
      q: (3n,) configuration in ``chart``.

    Returns:
      (m, 3n) [m per unit of each coordinate].
    """
    return _jacobian(robot, q, chart)


def tendon_forces(robot: Robot, q, tensions, *, chart: str = "paper"):
    """Generalized forces of the tendon tensions, ``tau = -J_l(q)^T T`` (virtual work).

    Args:
      q: (3n,) configuration in ``chart``.
      tensions: (m,) tensions T >= 0 [N], one per tendon of ``robot.tendons``.

    Returns:
      (3n,) generalized forces in ``chart`` [N m for angles and curvatures, N for lengths],
      in the convention of eq. 1 (``K q + G(q) = tau`` at rest).
    """
    check_config(robot, q, chart)
    return _tendon_forces_jit(robot, q, check_tensions(robot, tensions), chart=chart)


@functools.partial(jax.jit, static_argnames=("chart",))
def _tendon_forces_jit(robot: Robot, q, tensions, *, chart: str):
    return -(_jacobian(robot, q, chart).T @ tensions.astype(robot.dtype))
