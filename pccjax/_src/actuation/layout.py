"""Chamber layouts other than the paper's: the actuation matrix of chambers at given angles and distances, and their exact allocation (allocate_layout)."""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from pccjax._src.actuation.allocation import broadcast_bounds, check_bounds, check_tau
from pccjax._src.actuation.active_set import enumerate_active_sets, float_dtype


MAX_LAYOUT_CHAMBERS = 8

def sincos_quadrant(a):
    # sin, cos with the reduction by exact multiples of pi/2, so that the float
    # angles k * pi/2 give exact 0 and +-1 (sin(math.pi) would be 1.2e-16).
    half_pi = jnp.asarray(0.5 * math.pi, dtype=a.dtype)
    k = jnp.round(a / half_pi)
    r = a - k * half_pi
    q = jnp.mod(k, 4)
    s, c = jnp.sin(r), jnp.cos(r)
    sin = jnp.where(q == 0, s, jnp.where(q == 1, c, jnp.where(q == 2, -s, -c)))
    cos = jnp.where(q == 0, c, jnp.where(q == 1, -s, jnp.where(q == 2, -c, s)))
    return sin, cos


def chamber_matrix_from_layout(angles, distances):
    """Chamber matrix of an arbitrary layout (generalizes eq. 4).

    Chamber j sits at angle ``a_j`` (from the segment's local x axis towards y) and
    distance ``d_j`` from the axis; its axial force ``f_j`` produces the moment
    ``(d_j sin a_j, -d_j cos a_j)`` and the axial force ``f_j``. With
    :data:`PAPER_LAYOUT_ANGLES` ``= (0, pi, pi/2, 3 pi/2)`` and all ``d_j = Delta`` this
    is exactly the paper's ``M`` (eq. 4); multiples of ``pi/2`` give exact zeros.

    Args:
      angles: (k,) chamber angles [rad].
      distances: (k,) (or scalar) chamber distances [m].

    Returns:
      (3, k) matrix with ``tau_xyz = M f``.
    """
    dtype = float_dtype(angles, distances)
    a = jnp.asarray(angles, dtype=dtype)
    if a.ndim != 1:
        raise ValueError(f"angles: expected shape (k,), got {a.shape}")
    d = jnp.asarray(distances, dtype=dtype)
    if d.shape not in ((), a.shape):
        raise ValueError(f"distances: expected shape () or {a.shape}, got {d.shape}")
    d = jnp.broadcast_to(d, a.shape)
    s, c = sincos_quadrant(a)
    # (+ 0.0 turns the -0.0 of exact zeros into +0.0)
    return jnp.stack([d * s + 0.0, -(d * c) + 0.0, jnp.ones_like(a)])


def allocate_layout(tau_xyz, M, lower, upper):
    """Optimal allocation for an arbitrary chamber layout (eq. 9 with a (3, k) M).

    Solves ``min ||f||^2  s.t.  M f = tau_xyz,  lower <= f <= upper`` exactly for
    ``3 <= k <= 8`` chambers by a static enumeration of the ``3^k`` active sets (each
    chamber free, at its lower or at its upper bound): for each, the least-norm
    least-squares solution on the free columns is computed in closed form (3x3
    adjugates, any rank), and the candidates that lie in the box and satisfy the KKT
    conditions of ``min ||M f - tau||^2`` are kept; the one of least norm is the
    solution (for a producible wrench, the unique optimum of eq. 9). For a wrench
    that is not producible this gives the admissible force closest in wrench, of
    least norm among those, flagged infeasible. With the paper's ``M`` it agrees with
    :func:`allocate_segment` (the paper's eq. 10-14 are this enumeration for k = 4).

    Cost: ``3^k`` candidates (6561 for k = 8) of a few hundred flops each per wrench.

    Args:
      tau_xyz: (3,) local wrench.
      M: (3, k) chamber matrix, e.g. from :func:`chamber_matrix_from_layout`.
      lower, upper: (k,) or scalar force bounds, may be infinite.

    Returns:
      ``(f, feasible)``: (k,) forces within the bounds, and a bool scalar (True iff
      the residual ``||M f - tau||`` is zero up to round-off).
    """
    dtype = float_dtype(tau_xyz, M, lower, upper)
    check_tau(tau_xyz)
    shape = np.shape(M)
    if len(shape) != 2 or shape[0] != 3:
        raise ValueError(f"M: expected shape (3, k), got {shape}")
    k = shape[1]
    if not 3 <= k <= MAX_LAYOUT_CHAMBERS:
        raise ValueError(f"M: expected 3 <= k <= {MAX_LAYOUT_CHAMBERS} chambers, got {k}")
    check_bounds(lower, upper, k)
    return _allocate_layout_jit(tau_xyz, M, lower, upper, dtype=dtype)


@functools.partial(jax.jit, static_argnames=("dtype",))
def _allocate_layout_jit(tau_xyz, M, lower, upper, *, dtype):
    M = jnp.asarray(M, dtype=dtype)
    l, u = broadcast_bounds(lower, upper, M.shape[1], dtype)
    return enumerate_active_sets(jnp.asarray(tau_xyz, dtype=dtype), M, l, u)
