"""Entire functions of u = theta^2 that PCC kinematics divides by theta.

  S(u) = sin(theta) / theta                 (f_1)
  C(u) = (1 - cos(theta)) / theta^2         (f_2)
  A(u) = (theta - sin(theta)) / theta^3     (f_3)

with f_k(u) = sum_j (-1)^j u^j / (2j + k)!. :func:`sca` evaluates all three and their
derivatives in u up to a static order in one pass: one square root and one
``sincos(theta / 2)`` serve every function and order. Below u = 1 each is its
Maclaurin series; above, the closed form (written without cancellation), and the
derivatives by the recursion ``f_k^(d+1) = (f_{k-1}^(d) - (k + 2d) f_k^(d)) / (2u)``
(from ``2u f_k' = f_{k-1} - k f_k``, ``f_0 = cos theta``, ``f_0' = -f_1 / 2``). The
branch is picked with guarded arguments, so values are finite and accurate to
round-off at and near theta = 0, and :func:`sca` has a custom JVP (order d's tangent
is order d+1), so derivatives of every order are exact and cheap: automatic
differentiation never goes through the branches. Since the argument is
u = theta^2 (or kx^2 + ky^2), no square root is differentiated at 0.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp

from pccjax._src.model.trig import sincos

_U_SWITCH = 1.0


@functools.lru_cache(maxsize=None)
def _series_coeffs(k: int, d: int):
    """Maclaurin coefficients of f_k^(d)(u), truncated before the first term below
    1e-17 of the leading one (the series is used for u < 1)."""
    coeffs = []
    j = d
    while True:
        c = (-1) ** j * math.factorial(j) / (math.factorial(j - d) * math.factorial(2 * j + k))
        if coeffs and abs(c) < 1e-17 * abs(coeffs[0]) and len(coeffs) > 2:
            return tuple(coeffs)
        coeffs.append(c)
        j += 1


def _horner(u, coeffs):
    acc = coeffs[-1]
    for c in reversed(coeffs[:-1]):
        acc = acc * u + c
    return acc


def _closed(v, order: int):
    """Closed forms of f_1..f_3 and their derivatives up to ``order``, for v >= 0.5."""
    t = jnp.sqrt(v)
    sh, ch = sincos(0.5 * t)
    sin = 2.0 * sh * ch
    one_minus_cos = 2.0 * sh * sh
    f = {0: 1.0 - one_minus_cos, 1: sin / t, 2: one_minus_cos / v, 3: (t - sin) / (v * t)}
    out = [(f[1], f[2], f[3])]
    inv2u = 0.5 / v
    for d in range(order):
        g = {0: -0.5 * f[1]}
        for k in (1, 2, 3):
            g[k] = (f[k - 1] - (k + 2 * d) * f[k]) * inv2u
        f = g
        out.append((f[1], f[2], f[3]))
    return out


def _values(u, order: int):
    small = u < _U_SWITCH
    # The guards overlap the outer test on purpose: XLA may compute u with and without
    # FMA in different copies of the comparison, so each branch is fed its true
    # argument on a neighbourhood of the switch and only the outer test picks.
    series_u = jnp.where(u < 2.0 * _U_SWITCH, u, 0.0)
    closed_u = jnp.where(u > 0.5 * _U_SWITCH, u, _U_SWITCH)
    closed = _closed(closed_u, order)
    return tuple(
        tuple(jnp.where(small, _horner(series_u, _series_coeffs(k, d)), closed[d][k - 1]) for k in (1, 2, 3))
        for d in range(order + 1)
    )


@functools.partial(jax.custom_jvp, nondiff_argnums=(1,))
def sca(u, order: int = 0):
    """``((S, C, A), (S', C', A'), ...)`` of u = theta^2, derivatives in u up to
    ``order`` (static), each of u's shape. Differentiable to every order."""
    return _values(u, order)


@sca.defjvp
def _sca_jvp(order, primals, tangents):
    (u,), (du,) = primals, tangents
    full = sca(u, order + 1)
    return full[: order + 1], tuple(tuple(f * du for f in fs) for fs in full[1:])


def sinc_sq(u):
    """S(u) = sin(theta)/theta with u = theta^2. Shape as u."""
    return sca(u)[0][0]


def cosc_sq(u):
    """C(u) = (1 - cos(theta))/theta^2 with u = theta^2. Shape as u."""
    return sca(u)[0][1]


def sinc3_sq(u):
    """A(u) = (theta - sin(theta))/theta^3 with u = theta^2. Shape as u."""
    return sca(u)[0][2]
