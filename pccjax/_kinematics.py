"""PCC kinematics (paper Sec. II-A) in the paper's chart and the curvature chart.

Paper chart, per segment: ``q_i = (phi_i, theta_i, dL_i)``.
Curvature chart, per segment: ``k_i = (kx, ky, dL) = (theta cos phi, theta sin phi, dL)``.
Every function of the shape is an entire function of
``(kx, ky)``, so all kinematics is implemented once, in the curvature chart, and the
paper's chart is reached through :func:`to_curvature` (which is smooth).

Functions that take a configuration accept ``chart="paper"`` (default) or
``chart="curvature"``; ``chart`` is a static Python string.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from ._robot import Robot
from ._special import sca
from ._trig import sincos

CHARTS = ("paper", "curvature")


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


def segment_rt(k_i, length, s):
    """Rotation and translation of the frame at arc fraction ``s`` of one segment.

    Args:
      k_i: (3,) ``(kx, ky, dL)`` of the segment.
      length: scalar rest length L0.
      s: scalar or (m,) arc fractions in [0, 1].

    Returns:
      R: (*s.shape, 3, 3), t: (*s.shape, 3) in the segment's base frame.
    """
    s = jnp.asarray(s, dtype=k_i.dtype)
    kx, ky = s * k_i[0], s * k_i[1]
    ell = s * (length + k_i[2])
    u = kx * kx + ky * ky
    S, C, _ = sca(u)[0]
    xs, ys = kx * S, ky * S  # cphi sin(th), sphi sin(th)
    R = jnp.stack(
        [
            jnp.stack([1 - kx * kx * C, -kx * ky * C, -xs], axis=-1),
            jnp.stack([-kx * ky * C, 1 - ky * ky * C, -ys], axis=-1),
            jnp.stack([xs, ys, 1 - u * C], axis=-1),
        ],
        axis=-2,
    )
    t = ell[..., None] * jnp.stack([-kx * C, -ky * C, S], axis=-1)
    return R, t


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


def _chain_frames(R, t):
    """Frames S_0..S_n from local frames, as lists of R (3, 3) and origin o (3,)."""
    Rs = [jnp.eye(3, dtype=R.dtype)]
    os = [jnp.zeros(3, dtype=R.dtype)]
    for i in range(R.shape[0]):
        os.append(os[-1] + Rs[-1] @ t[i])
        Rs.append(Rs[-1] @ R[i])
    return Rs, os


def base_frames(robot: Robot, k):
    """Frames S_0..S_n as lists of R (3, 3) and origin o (3,), base frame."""
    return _chain_frames(*_local_frames(robot, k))


def points_on_segments(robot: Robot, k, s):
    """Points at arc fractions ``s`` (m,) of every segment: (n, m, 3), base frame."""
    Rs, os = base_frames(robot, k)
    _, t = jax.vmap(lambda ki, length: segment_rt(ki, length, s))(k, robot.rest_length)
    Rw, ow = jnp.stack(Rs[:-1]), jnp.stack(os[:-1])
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
    Rs, os = base_frames(robot, k)
    return _homogeneous(jnp.stack(Rs), jnp.stack(os))


@functools.partial(jax.jit, static_argnames=("chart",))
def tip_position(robot: Robot, q, *, chart: str = "paper"):
    """The tip position h(q) [m].

    Args:
      q: (3n,) configuration in ``chart``.

    Returns:
      (3,) position of the origin of S_n in the base frame.
    """
    k = as_curvature(robot, q, chart)
    R, t = _local_frames(robot, k)
    o, R_base = t[0], R[0]
    for i in range(1, robot.n_segments):
        o = o + R_base @ t[i]
        if i + 1 < robot.n_segments:  # the tip's own rotation is not needed
            R_base = R_base @ R[i]
    return o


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
