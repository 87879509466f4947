"""PCC kinematics (paper Sec. II-A) in the paper's chart and the curvature chart.

The charts are those of :mod:`pccjax._src.model.charts` (re-exported here); a segment's frame
is :func:`pccjax._src.model.segment.segment_rt` and the chain of frames
:func:`pccjax._src.model.chain.frames`, the same functions the dynamics and the feasibility
margins use.

Functions that take a configuration accept ``chart="paper"`` (default) or
``chart="curvature"``; ``chart`` is a static Python string.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from pccjax._src.model.chain import frames
from pccjax._src.model.charts import CHARTS, as_curvature, check_chart, check_config, from_curvature, to_curvature
from pccjax._src.model.robot import Robot
from pccjax._src.model.segment import segment_rt

__all__ = [
    "CHARTS", "as_curvature", "check_chart", "check_config", "from_curvature", "to_curvature",
    "segment_rt", "segment_transform", "base_frames", "points_on_segments", "forward_kinematics",
    "tip_position", "check_points", "backbone",
]


def _homogeneous(R, t):
    top = jnp.concatenate([R, t[..., None]], axis=-1)
    bottom = jnp.broadcast_to(jnp.array([0, 0, 0, 1], dtype=R.dtype), top.shape[:-2] + (1, 4))
    return jnp.concatenate([top, bottom], axis=-2)


@functools.partial(jax.jit, static_argnames=("chart",))
def segment_transform(q_i, rest_length, s=1.0, *, chart: str = "paper"):
    """The paper's ``T_{i-1}^i`` (Sec. II-A) at arc fraction ``s``.

    Args:
      q_i: (3,) ``(phi, theta, dL)`` (or ``(kx, ky, dL)`` with ``chart="curvature"``).
      rest_length: scalar rest length L0 [m].
      s: scalar fraction of arc length in [0, 1] (``theta -> s theta``, ``L -> s L``).

    Returns:
      (4, 4) homogeneous transform from S_{i-1} to the frame at ``s``.
    """
    check_chart(chart)
    q_i = jnp.asarray(q_i)
    if q_i.shape != (3,):
        raise ValueError(f"q_i: expected shape (3,), got {q_i.shape}")
    k_i = to_curvature(q_i) if chart == "paper" else q_i
    R, t = segment_rt(k_i, jnp.asarray(rest_length, dtype=k_i.dtype), s)
    return _homogeneous(R, t)


def _local_frames(robot: Robot, k):
    """R (n, 3, 3), t (n, 3) of every segment's end in its own base, vectorized."""
    return jax.vmap(lambda ki, length: segment_rt(ki, length, 1.0))(k, robot.rest_length)


def base_frames(robot: Robot, k):
    """Frames S_0..S_n of the curvature coordinates k (n, 3): rotations (n+1, 3, 3)
    and origins (n+1, 3), base frame (:func:`pccjax._src.model.chain.frames`)."""
    return frames(*_local_frames(robot, k))


def points_on_segments(robot: Robot, k, s):
    """Points at arc fractions ``s`` (m,) of every segment: (n, m, 3), base frame."""
    Rs, os = base_frames(robot, k)
    _, t = jax.vmap(lambda ki, length: segment_rt(ki, length, s))(k, robot.rest_length)
    Rw, ow = Rs[:-1], os[:-1]
    return ow[:, None, :] + jnp.einsum("nmb,nab->nma", t, Rw)


@functools.partial(jax.jit, static_argnames=("chart",))
def forward_kinematics(robot: Robot, q, *, chart: str = "paper"):
    """Frames S_0 ... S_n in the base frame.

    Args:
      robot: the robot.
      q: (3n,) configuration in ``chart``.

    Returns:
      (n+1, 4, 4) homogeneous transforms; entry 0 is the identity (base).
    """
    k = as_curvature(robot, q, chart)
    return _homogeneous(*base_frames(robot, k))


@functools.partial(jax.jit, static_argnames=("chart",))
def tip_position(robot: Robot, q, *, chart: str = "paper"):
    """The tip position h(q) [m].

    Args:
      q: (3n,) configuration in ``chart``.

    Returns:
      (3,) position of the origin of S_n in the base frame.
    """
    k = as_curvature(robot, q, chart)
    return base_frames(robot, k)[1][-1]


@functools.partial(jax.jit, static_argnames=("chart",))
def check_points(robot: Robot, q, *, chart: str = "paper"):
    """The paper's check points h_c: middle and end of every segment, base to tip.

    Args:
      q: (3n,) configuration in ``chart``.

    Returns:
      (2n, 3) ``[mid_1, end_1, mid_2, end_2, ...]`` [m].
    """
    k = as_curvature(robot, q, chart)
    s = jnp.array([0.5, 1.0], dtype=k.dtype)
    return points_on_segments(robot, k, s).reshape(-1, 3)


@functools.partial(jax.jit, static_argnames=("chart", "num"))
def backbone(robot: Robot, q, num: int = 20, *, chart: str = "paper"):
    """Points along the backbone for drawing.

    Args:
      q: (3n,) configuration in ``chart``.
      num: static number of points per segment, at ``s = linspace(0, 1, num)``
        (so each segment's polyline starts at its base and ends at its tip).

    Returns:
      (n * num, 3) points [m], base to tip.
    """
    if not isinstance(num, int) or num < 2:
        raise ValueError(f"num: must be an int >= 2, got {num!r}")
    k = as_curvature(robot, q, chart)
    s = jnp.linspace(0.0, 1.0, num, dtype=k.dtype)
    return points_on_segments(robot, k, s).reshape(-1, 3)
