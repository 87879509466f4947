"""Tip workspace of a configuration box, ``h([q_lb, q_ub])`` (paper Fig. 6), by sampling.

The workspace of a box is estimated from uniform samples of the box (paper chart)
mapped through :func:`pccjax.tip_position`; its volume by counting occupied voxels
of a cubic grid (an estimator that converges from below as the sample count grows
and depends on the voxel size: both are reported).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from ._kinematics import tip_position
from ._robot import Robot


def _check_box(robot: Robot, q_lb, q_ub):
    m = 3 * robot.n_segments
    lb, ub = np.asarray(q_lb, dtype=float), np.asarray(q_ub, dtype=float)
    for name, a in (("q_lb", lb), ("q_ub", ub)):
        if a.shape != (m,):
            raise ValueError(f"{name}: expected shape ({m},), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name}: contains NaN or inf")
    if np.any(lb > ub):
        i = int(np.argmax(lb > ub))
        raise ValueError(f"q_lb > q_ub at index {i}: {lb[i]} > {ub[i]}")
    return jnp.asarray(lb, robot.dtype), jnp.asarray(ub, robot.dtype)


@functools.partial(jax.jit, static_argnames=("n",))
def _tips(key, robot, lb, ub, n):
    u = jax.random.uniform(key, (n, lb.shape[0]), dtype=lb.dtype)
    q = lb[None, :] + u * (ub - lb)[None, :]
    return jax.vmap(lambda x: tip_position(robot, x))(q)


def tip_workspace(key, robot: Robot, q_lb, q_ub, n: int = 100_000):
    """Tip positions of ``n`` uniform samples of the box ``[q_lb, q_ub]`` (paper chart).

    Args:
      key: PRNG key.
      q_lb, q_ub: (3n_seg,) box bounds.
      n: sample count (static).

    Returns:
      (n, 3) tip positions [m].
    """
    if not isinstance(n, int) or n < 1:
        raise ValueError(f"n: must be a positive int, got {n!r}")
    lb, ub = _check_box(robot, q_lb, q_ub)
    return _tips(key, robot, lb, ub, n)


def voxel_volume(points, voxel: float = 0.05) -> float:
    """Volume [m^3] of the union of the cubic voxels of edge ``voxel`` that contain a point.

    Args:
      points: (m, 3).
      voxel: edge [m], > 0.
    """
    if not voxel > 0:
        raise ValueError(f"voxel: must be > 0, got {voxel}")
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    if pts.shape[0] == 0:
        return 0.0
    cells = np.unique(np.floor(pts / voxel).astype(np.int64), axis=0)
    return float(cells.shape[0] * voxel**3)
