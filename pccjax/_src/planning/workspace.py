"""Tip workspace of a configuration box, ``h([lower, upper])`` (paper Fig. 6), by sampling.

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

from pccjax._src.common.box import as_box
from pccjax._src.model.kinematics import tip_position
from pccjax._src.model.robot import Robot


@functools.partial(jax.jit, static_argnames=("n",))
def _tips(key, robot, lb, ub, n):
    u = jax.random.uniform(key, (n, lb.shape[0]), dtype=lb.dtype)
    q = lb[None, :] + u * (ub - lb)[None, :]
    return jax.vmap(lambda x: tip_position(robot, x))(q)


def tip_workspace(key, robot: Robot, box, *, n_samples: int = 100_000):
    """Tip positions of ``n_samples`` uniform samples of a box (paper chart).

    Args:
      key: PRNG key.
      robot: the robot (n segments).
      box: :class:`pccjax.Box`, a pair ``(lower, upper)`` or a result with a ``box``,
        (3n,) each [rad, rad, m].
      n_samples: sample count (static), default 100 000.

    Returns:
      (n_samples, 3) tip positions [m], base frame.
    """
    n = n_samples
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"n_samples: must be a positive int, got {n!r}")
    lower, upper = as_box(box, robot)
    # through NumPy float64 to the robot's dtype: the samples depend on the box's
    # values only, not on how (or in which dtype) it was passed
    lb = jnp.asarray(np.asarray(lower, dtype=float), robot.dtype)
    ub = jnp.asarray(np.asarray(upper, dtype=float), robot.dtype)
    return _tips(key, robot, lb, ub, int(n))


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
