"""Threefry-2x32 (Salmon et al. 2011, 20 rounds) written out as plain integer arithmetic.

The feasibility checks draw every sample and every trial box from counter-mode
Threefry. JAX's own ``threefry2x32`` primitive lowers on CPU to a rolled ``while``
loop over its five 4-round blocks, which XLA's CPU compiler is slow to compile at
every call site; the same rounds unrolled here with constant rotations compile
faster and run faster.

Bit-identical to ``jax.extend.random.threefry_2x32`` and, for raw threefry keys
``(2,) uint32``, to ``jax.random.fold_in``, ``jax.random.split(key, 2)`` and
``jax.random.bits(key, shape, uint32)`` under JAX's default
``jax_threefry_partitionable=True`` (tests/test_feasible.py checks all four), so the
draws of the feasibility checks are JAX's own; they do not depend on that flag.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

_ROTATIONS = ((13, 15, 26, 6), (17, 29, 16, 24))
_PARITY = np.uint32(0x1BD11BDA)


def rounds(k0, k1, x0, x1):
    """The 20-round Threefry-2x32 block function on uint32 words (broadcasting)."""
    ks = (k0, k1, k0 ^ k1 ^ _PARITY)
    x0 = x0 + ks[0]
    x1 = x1 + ks[1]
    for i in range(5):
        for r in _ROTATIONS[i % 2]:
            x0 = x0 + x1
            x1 = (x1 << np.uint32(r)) | (x1 >> np.uint32(32 - r))
            x1 = x1 ^ x0
        x0 = x0 + ks[(i + 1) % 3]
        x1 = x1 + ks[(i + 2) % 3] + np.uint32(i + 1)
    return x0, x1


def threefry_2x32(key, count):
    """``jax.extend.random.threefry_2x32(key, count)``: key (2,) uint32, count (...) uint32
    -> (...) uint32 (the flat count split in halves as the two words, odd sizes padded)."""
    key = jnp.asarray(key, jnp.uint32)
    flat = jnp.asarray(count, jnp.uint32).reshape(-1)
    odd = flat.shape[0] % 2
    if odd:
        flat = jnp.concatenate([flat, jnp.zeros(1, jnp.uint32)])
    half = flat.shape[0] // 2
    a, b = rounds(key[0], key[1], flat[:half], flat[half:])
    out = jnp.concatenate([a, b])
    return (out[:-1] if odd else out).reshape(jnp.shape(count))


def fold_in(key, data):
    """``jax.random.fold_in`` of a raw key (2,) uint32 and a uint32 scalar -> (2,)."""
    key = jnp.asarray(key, jnp.uint32)
    a, b = rounds(key[0], key[1], jnp.uint32(0), jnp.asarray(data, jnp.uint32))
    return jnp.stack([a, b])


def split2(key):
    """``jax.random.split(key)`` (two keys) of a raw key (2,) uint32 -> (2, 2)."""
    key = jnp.asarray(key, jnp.uint32)
    a, b = rounds(key[0], key[1], jnp.zeros(2, jnp.uint32), jnp.arange(2, dtype=jnp.uint32))
    return jnp.stack([a, b], axis=-1)


def bits(key, shape):
    """``jax.random.bits(key, shape, uint32)`` of a raw key (2,) uint32 (fewer than 2^32
    words)."""
    key = jnp.asarray(key, jnp.uint32)
    size = int(np.prod(shape))
    if size >= 2**32:
        raise ValueError(f"bits: at most 2^32 - 1 words, got shape {shape}")
    a, b = rounds(key[0], key[1], jnp.zeros(size, jnp.uint32), jnp.arange(size, dtype=jnp.uint32))
    return (a ^ b).reshape(shape)


def uniform(key, shape, dtype):
    """``jax.random.uniform(key, shape, dtype)`` on [0, 1) of a raw key (2,) uint32:
    the top mantissa bits of 64 (float64) or 32 (float32) random bits under an
    exponent of 1, minus 1."""
    key = jnp.asarray(key, jnp.uint32)
    size = int(np.prod(shape))
    a, b = rounds(key[0], key[1], jnp.zeros(size, jnp.uint32), jnp.arange(size, dtype=jnp.uint32))
    return unit_floats(a, b, dtype, jnp).reshape(shape)


def unit_floats(a, b, dtype, xp):
    """:func:`uniform`'s floats on [0, 1) from the two words ``a``, ``b`` (size,) uint32
    of each draw, in ``xp`` (``jax.numpy``, or ``numpy`` for draws on the host)."""
    dtype = np.dtype(dtype)
    if dtype == np.float64:
        bits, uint = (a.astype(np.uint64) << np.uint64(32)) | b.astype(np.uint64), np.uint64
    elif dtype == np.float32:
        bits, uint = a ^ b, np.uint32
    else:
        raise ValueError(f"uniform: float32 or float64, got {dtype}")
    nbits, nmant = np.finfo(dtype).bits, np.finfo(dtype).nmant
    one = np.array(1.0, dtype).view(uint)
    raw = (bits >> uint(nbits - nmant)) | one
    floats = (raw.view(dtype) if xp is np else jax.lax.bitcast_convert_type(raw, dtype)) - dtype.type(1.0)
    return xp.maximum(dtype.type(0.0), floats)
