"""Random and deterministic points of a box: every draw the feasibility checks make.

Random draws are counter-mode Threefry (:mod:`pccjax._src.feasibility.threefry`, bit for bit
``jax.random``'s functions, unrolled because JAX's rolled lowering compiles slowly on
CPU), so a sample is a pure function of (key, index) and any subset of a box's
samples can be evaluated in any order, on any device:

- :func:`check_sample`, Algorithm 2's sample ``j`` with check key ``c``:
  ``lower + (upper - lower) * u``, ``u = threefry_2x32(c, j m2 + arange(m2))[:3n] * 2^-32``
  (``m2`` = 3n rounded up to even; 32 random bits per coordinate, float32 keeps the top
  24), so ``n_check * m2`` must stay below 2^32 (:func:`check_sample_count`);
- :func:`uniform_in_box`, the certification's and the growth's sample ``j``:
  ``jax.random.uniform(jax.random.fold_in(key, j), (3n,))`` bit for bit;
- :func:`host_fold_in` and :func:`host_uniform`, the same rounds on NumPy arrays, for
  the few draws made on the host (the keys of the growth's tests and checks, its IK
  starts): no executable to compile per call site.

Deterministic points: :func:`box_points` (corners, face centres, centre) and
:func:`aligned_points` (every segment bent in one plane), and :func:`aligned_sample`,
which moves a sample onto that plane set.
"""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np

from pccjax._src.feasibility import threefry as _threefry
from pccjax._src.common.box import as_box, positive_int
from pccjax._src.model.robot import Robot


def key_data(key):
    """The raw (2,) uint32 data of a PRNG key (a new-style typed key or a raw one): a
    NumPy array for a concrete key (it goes to the executables as an input, and
    the host-side draws below take it), the traced data under a transformation."""
    if isinstance(key, jax.core.Tracer):
        return jax.random.key_data(key) if jnp.issubdtype(key.dtype, jax.dtypes.prng_key) else key
    if isinstance(key, jax.Array) and jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        key = jax.random.key_data(key)
    return np.asarray(key, dtype=np.uint32)


# --------------------------------------------------------------------------- host-side draws
# The same Threefry rounds (pccjax._src.feasibility.threefry) on NumPy uint32 arrays, for the few draws
# the searches make on the host (keys of the slab tests and final checks, the IK
# starts): bit for bit jax.random's, without compiling an executable per call site.


def _np_words(x):
    return np.atleast_1d(np.asarray(x, dtype=np.uint32))


def host_fold_in(key, data: int) -> np.ndarray:
    """``jax.random.fold_in(key, data)`` of a raw key (2,) uint32 on the host: (2,) uint32."""
    k = _np_words(key)
    a, b = _threefry.rounds(k[0:1], k[1:2], np.zeros(1, np.uint32), _np_words(int(data) % 2**32))
    return np.concatenate([a, b])


def host_uniform(key, shape, dtype) -> np.ndarray:
    """``jax.random.uniform(key, shape, dtype)`` on [0, 1) of a raw key (2,) uint32 on the
    host (:func:`pccjax._src.feasibility.threefry.uniform`'s arithmetic): float32 or float64."""
    k = _np_words(key)
    size = int(np.prod(shape))
    a, b = _threefry.rounds(k[0:1], k[1:2], np.zeros(size, np.uint32), np.arange(size, dtype=np.uint32))
    return _threefry.unit_floats(a, b, dtype, np).reshape(shape)


def bits_to_uniform(bits, dtype):
    """uint32 -> U[0, 1): ``bits * 2^-32`` (float32: the top 24 bits times 2^-24)."""
    if jnp.dtype(dtype) == jnp.float32:
        return (bits >> 8).astype(jnp.float32) * jnp.float32(2.0**-24)
    return bits.astype(dtype) * jnp.asarray(2.0**-32, dtype)


def check_sample(check_key, j, lower, upper):
    """Sample j of Alg. 2 for a box: ``lower + (upper - lower) u`` (3n,).

    ``u = threefry_2x32(check_key, j m2 + [0, ..., m2 - 1])[:3n] * 2^-32`` with
    ``m2 = 3n`` rounded up to even: one counter-mode Threefry hash per sample (as
    ``jax.random.bits`` does internally, without its key derivation), 32 random bits
    per coordinate (float32 keeps the top 24).
    """
    m = lower.shape[0]
    m2 = m + (m % 2)
    counters = jnp.asarray(j, jnp.uint32) * jnp.uint32(m2) + jnp.arange(m2, dtype=jnp.uint32)
    bits = _threefry.threefry_2x32(check_key, counters)[:m]
    return lower + (upper - lower) * bits_to_uniform(bits, lower.dtype)


def check_sample_count(robot: Robot, n_check: int):
    m = 3 * robot.n_segments
    if int(n_check) * (m + m % 2) >= 2**32:
        raise ValueError(f"n_check: at most {(2**32 - 1) // (m + m % 2)} samples per box for {robot.n_segments} segments")



def uniform_in_box(key, j, lower, upper):
    """Sample j of a box: ``jax.random.uniform(jax.random.fold_in(key, j), ...)`` bit for
    bit, by the unrolled Threefry of :mod:`pccjax._src.feasibility.threefry` (faster to compile and run)."""
    u = _threefry.uniform(_threefry.fold_in(key, j), lower.shape, lower.dtype)
    return lower + (upper - lower) * u



def box_points(box):
    """Corners (2^(3n)), face centres (2 * 3n, lower faces first per coordinate) and
    the centre of a box: (2^(3n) + 6n + 1, 3n). ``box``: a :class:`pccjax.Box`, a pair
    ``(lower, upper)`` or a result."""
    lb, ub = (np.asarray(b, dtype=np.float64) for b in as_box(box))
    m = lb.size
    bits = np.array(list(itertools.product((0, 1), repeat=m)), dtype=bool)
    corners = np.where(bits, ub[None, :], lb[None, :])
    mid = 0.5 * (lb + ub)
    faces = np.repeat(mid[None, :], 2 * m, axis=0)
    faces[2 * np.arange(m), np.arange(m)] = lb
    faces[2 * np.arange(m) + 1, np.arange(m)] = ub
    return np.concatenate([corners, faces, mid[None, :]], axis=0)


ALIGNED_PHI = 16  # bending directions of :func:`aligned_points`


def aligned_points(box, *, n_phi: int = ALIGNED_PHI):
    """Every segment bent in one common plane: phi_i = 2 pi k / n_phi (clipped to
    each segment's range), theta_i at its upper bound, and all dL_i at their lower or
    all at their upper bound: (2 n_phi, 3n) in the paper chart (rad, rad, m per
    segment), k-major; ``box``: a :class:`pccjax.Box`, a pair or a result, (3n,)
    corners; ``n_phi`` default :data:`ALIGNED_PHI`.

    The moment of gravity on the lower segments is largest when the segments bend in
    one plane, and the actuation cone is narrowest between chambers: these points
    are where the actuation margin tends to be smallest, and neither the corners
    (phi at its bounds) nor uniform samples in 3n dimensions come near them.
    """
    n_phi = positive_int("n_phi", n_phi)
    lb, ub = (np.asarray(b, dtype=np.float64) for b in as_box(box))
    phi = 2 * np.pi * np.arange(n_phi) / n_phi
    pts = np.repeat(ub[None, :], 2 * n_phi, axis=0)
    pts[:, 0::3] = np.clip(np.repeat(phi, 2)[:, None], lb[None, 0::3], ub[None, 0::3])
    pts[0::2, 2::3] = lb[None, 2::3]
    return pts


# --------------------------------------------------------------------------- certification


def aligned_sample(q, lo, hi):
    """The configuration ``q`` (3n,) of a box ``[lo, hi]`` moved onto the set that
    :func:`aligned_points` probes on a grid: every segment bent in one plane at its
    largest angle, towards a diagonal between chambers, ``phi_i = pi / 4 + k pi / 2``
    (``k`` from ``q``'s first ``phi``, its position in its range; clipped to each
    segment's range), ``theta_i`` at its upper bound, and every ``dL_i`` at its lower
    or every one at its upper bound (by ``q``'s first ``theta``). The actuation cone
    ``|tau_x| + |tau_y| <= -Delta tau_z`` (eq. 15, vacuum) is narrowest along the diagonals,
    and the moment of gravity largest when the segments bend in one plane."""
    w0, w1 = hi[0] - lo[0], hi[1] - lo[1]
    u = jnp.where(w0 > 0, (q[0] - lo[0]) / jnp.where(w0 > 0, w0, 1.0), 0.0)
    phi = jnp.clip(jnp.pi / 4 + (jnp.pi / 2) * jnp.minimum(jnp.floor(4 * u), 3), lo[0::3], hi[0::3])
    upper = (q[1] - lo[1]) >= 0.5 * w1
    # assembled by a stack, not by scatters (``.at[].set``: slow in a batched kernel)
    return jnp.stack([phi, hi[1::3], jnp.where(upper, hi[2::3], lo[2::3])], axis=-1).reshape(q.shape)

