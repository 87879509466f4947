"""Fast, differentiable sine and cosine for batched evaluation on CPU.

XLA's CPU ``sin``/``cos`` are comparatively expensive per element and do not speed
up across host devices; this Cody-Waite range reduction plus the fdlibm kernels
(plain multiply-adds that XLA fuses and vectorizes) gives both at once for a fraction
of the cost, within about one ulp of 1 (absolute) of ``jnp.sin``/``jnp.cos`` for
``|x| < 1e5``. Beyond about ``2^19 pi`` the two-term reduction loses accuracy; the
library's angles never come near that.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

# fdlibm __kernel_sin / __kernel_cos coefficients on [-pi/4, pi/4]
_S = (
    -1.66666666666666324348e-01,
    8.33333333332248946124e-03,
    -1.98412698298579493134e-04,
    2.75573137070700676789e-06,
    -2.50507602534068634195e-08,
    1.58969099521155010221e-10,
)
_C = (
    4.16666666666666019037e-02,
    -1.38888888888741095749e-03,
    2.48015872894767294178e-05,
    -2.75573143513906633035e-07,
    2.08757232129817482790e-09,
    -1.13596475577881948265e-11,
)
# pi/2 split so that n * _PIO2_HI is exact (33 leading bits in float64, 12 in float32)
_SPLIT = {
    np.dtype(np.float64): (1.57079632673412561417e00, 6.07710050650619224932e-11),
    np.dtype(np.float32): (1.5703125, 4.8382679e-04),
}


def _horner(z, coeffs):
    acc = coeffs[-1]
    for c in reversed(coeffs[:-1]):
        acc = acc * z + c
    return acc


@jax.custom_jvp
def sincos(x):
    """``(sin(x), cos(x))`` elementwise, for float32 or float64 ``x`` of any shape."""
    x = jnp.asarray(x)
    if not jnp.issubdtype(x.dtype, jnp.floating):
        x = x.astype(jnp.zeros(()).dtype)
    hi, lo = _SPLIT.get(np.dtype(x.dtype), _SPLIT[np.dtype(np.float64)])
    n = jnp.round(x * (2.0 / np.pi))
    r = (x - n * hi) - n * lo
    z = r * r
    s = r + r * z * _horner(z, _S)
    c = 1.0 - 0.5 * z + z * z * _horner(z, _C)
    quadrant = n.astype(jnp.int32) & 3
    sin = jnp.where(quadrant == 0, s, jnp.where(quadrant == 1, c, jnp.where(quadrant == 2, -s, -c)))
    cos = jnp.where(quadrant == 0, c, jnp.where(quadrant == 1, -s, jnp.where(quadrant == 2, -c, s)))
    return sin, cos


@sincos.defjvp
def _sincos_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    s, c = sincos(x)
    return (s, c), (c * dx, -s * dx)


def sin(x):
    """``sin(x)`` via :func:`sincos`."""
    return sincos(x)[0]


def cos(x):
    """``cos(x)`` via :func:`sincos`."""
    return sincos(x)[1]
