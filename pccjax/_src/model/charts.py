"""The two charts of a PCC configuration and their validation.

Paper chart, per segment: ``q_i = (phi_i, theta_i, dL_i)``.
Curvature chart, per segment: ``k_i = (kx, ky, dL) = (theta cos phi, theta sin phi, dL)``.
Every function of the shape is an entire function of ``(kx, ky)``, so the model is
written once, in the curvature chart (:mod:`pccjax._src.model.segment`, :mod:`pccjax._src.model.chain`),
and the paper's chart is reached through :func:`to_curvature` (which is smooth).
``chart`` arguments are static Python strings.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from pccjax._src.model.robot import Robot
from pccjax._src.model.trig import sincos

CHARTS = ("paper", "curvature")


@jax.jit
def to_curvature(q):
    """Paper chart -> curvature chart.

    Args:
      q: (..., 3n) ``[phi_1, theta_1, dL_1, ...]``.

    Returns:
      (..., 3n) ``[kx_1, ky_1, dL_1, ...]`` with ``kx = theta cos phi``,
      ``ky = theta sin phi``.
    """
    q = jnp.asarray(q)
    qs = q.reshape(q.shape[:-1] + (-1, 3))
    phi, theta, dl = qs[..., 0], qs[..., 1], qs[..., 2]
    s, c = sincos(phi)
    k = jnp.stack([theta * c, theta * s, dl], axis=-1)
    return k.reshape(q.shape)


@jax.jit
def from_curvature(k):
    """Curvature chart -> paper chart, with ``theta >= 0`` and ``phi in [0, 2 pi)``.

    At ``kx = ky = 0`` it returns ``phi = 0``, ``theta = 0``, with finite (zero)
    derivatives there: the paper's chart is singular at the straight pose, so no
    derivative of phi exists at that point.

    Args:
      k: (..., 3n) ``[kx_1, ky_1, dL_1, ...]``.

    Returns:
      (..., 3n) ``[phi_1, theta_1, dL_1, ...]``.
    """
    k = jnp.asarray(k)
    ks = k.reshape(k.shape[:-1] + (-1, 3))
    kx, ky, dl = ks[..., 0], ks[..., 1], ks[..., 2]
    u = kx * kx + ky * ky
    zero = u == 0
    u_safe = jnp.where(zero, 1.0, u)
    theta = jnp.where(zero, 0.0, jnp.sqrt(u_safe))
    phi = jnp.arctan2(jnp.where(zero, 0.0, ky), jnp.where(zero, 1.0, kx))
    phi = jnp.where(phi < 0, phi + 2 * jnp.pi, phi)
    q = jnp.stack([phi, theta, dl], axis=-1)
    return q.reshape(k.shape)


def check_chart(chart: str):
    if chart not in CHARTS:
        raise ValueError(f"chart: must be one of {CHARTS}, got {chart!r}")


def check_config(robot: Robot, q, chart: str, name: str = "q"):
    """Validates the chart name and the shape (3n,) of a configuration."""
    check_chart(chart)
    q = jnp.asarray(q)
    n = robot.n_segments
    if q.shape != (3 * n,):
        raise ValueError(f"{name}: expected shape ({3 * n},) for a {n}-segment robot, got {q.shape}")
    return q


def as_curvature(robot: Robot, q, chart: str):
    """(3n,) config in ``chart`` -> (n, 3) curvature coordinates, shape-checked."""
    q = check_config(robot, q, chart)
    k = to_curvature(q) if chart == "paper" else q
    return k.reshape(robot.n_segments, 3)
