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
import numpy as np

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
    return frames(*_local_frames(robot, k), robot.base_rotation)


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
      (n+1, 4, 4) homogeneous transforms; entry 0 is the mount (``robot.base_rotation``
      at the origin; the identity by default).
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


def body_points(robot: Robot, q, s, offsets=None, *, chart: str = "paper"):
    """Points carried by the body: at arc lengths ``s`` from the base, offset in the body
    frame there (markers on rigid arms, a sensor, a tendon's guide).

    Args:
      q: (3n,) configuration in ``chart``.
      s: (m,) arc lengths along the rest backbone from the base, across segments,
        in ``[0, sum(rest_length)]`` [m] (a material point: a stretched segment carries
        it at the same arc fraction).
      offsets: (m, 3) offsets in the body frame at each point [m] (x, y in the
        cross-section, z along the tangent); ``None``: on the backbone.

    Returns:
      (m, 3) positions in the base frame [m].
    """
    k = as_curvature(robot, q, chart)
    s = jnp.asarray(s, dtype=k.dtype)
    if s.ndim != 1:
        raise ValueError(f"s: expected shape (m,), got {s.shape}")
    offsets = jnp.zeros(s.shape + (3,), k.dtype) if offsets is None else jnp.asarray(offsets, k.dtype)
    if offsets.shape != s.shape + (3,):
        raise ValueError(f"offsets: expected shape {s.shape + (3,)}, got {offsets.shape}")
    concrete = not any(isinstance(x, jax.core.Tracer) for x in (s, offsets, robot.rest_length))
    if concrete:
        total = float(np.sum(np.asarray(robot.rest_length)))
        sv = np.asarray(s)
        if not np.isfinite(sv).all() or (sv < 0).any() or (sv > total * (1 + 1e-12)).any():
            raise ValueError(f"s: arc lengths must be finite and in [0, {total:.6g}] m (the rest length), got {sv.tolist()}")
        if not np.isfinite(np.asarray(offsets)).all():
            raise ValueError("offsets: contains NaN or inf")
    return _body_points(robot, k, s, offsets)


@jax.jit
def _body_points(robot: Robot, k, s, offsets):
    Rs, os = base_frames(robot, k)
    ends = jnp.cumsum(robot.rest_length)
    i = jnp.clip(jnp.searchsorted(ends, s, side="left"), 0, robot.n_segments - 1)
    x = jnp.clip((s - (ends[i] - robot.rest_length[i])) / robot.rest_length[i], 0.0, 1.0)
    R, t = jax.vmap(segment_rt)(k[i], robot.rest_length[i], x)
    Rw = jnp.einsum("mab,mbc->mac", Rs[i], R)
    return os[i] + jnp.einsum("mab,mb->ma", Rs[i], t) + jnp.einsum("mab,mb->ma", Rw, offsets)
