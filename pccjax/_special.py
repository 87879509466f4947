"""Entire functions of u = theta^2 that PCC kinematics divides by theta.

Each function is evaluated by its Maclaurin series for u < 1 and by the closed form
(written without cancellation) for u >= 1, chosen with the double-``where`` trick so
that values and all derivatives are finite and accurate to round-off at and near
theta = 0. The series is truncated where the next term is below 1e-17 at u = 1.
Since the argument is u = theta^2 (or kx^2 + ky^2), no square root is
differentiated at 0.

  S(u) = sin(theta) / theta
  C(u) = (1 - cos(theta)) / theta^2
  A(u) = (theta - sin(theta)) / theta^3
"""

from __future__ import annotations

import math

import jax.numpy as jnp

from ._trig import sincos

_U_SWITCH = 1.0
_N_TERMS = 9


def _series(u, first_factorial_index):
    # sum_k (-1)^k u^k / (2k + first)!  by Horner's rule
    coeffs = [(-1) ** k / math.factorial(2 * k + first_factorial_index) for k in range(_N_TERMS)]
    acc = jnp.full_like(u, coeffs[-1])
    for c in reversed(coeffs[:-1]):
        acc = acc * u + c
    return acc


def _switch(u, series_fn, closed_fn):
    # The inner guards overlap the outer test on purpose: XLA may compute u with and
    # without FMA in different copies of the comparison, so at u within an ulp of the
    # switch the copies can disagree. Each branch is therefore fed its true argument
    # on a neighbourhood of the switch, and only the outer test picks a branch.
    small = u < _U_SWITCH
    series_u = jnp.where(u < 2.0 * _U_SWITCH, u, 0.0)
    closed_u = jnp.where(u > 0.5 * _U_SWITCH, u, _U_SWITCH)
    return jnp.where(small, series_fn(series_u), closed_fn(closed_u))


def _half_angle(v):
    t = jnp.sqrt(v)
    sh, ch = sincos(0.5 * t)
    return t, sh, ch


def sinc_sq(u):
    """S(u) = sin(theta)/theta with u = theta^2. Shape as u."""

    def closed(v):
        t, sh, ch = _half_angle(v)
        return 2.0 * sh * ch / t

    return _switch(u, lambda v: _series(v, 1), closed)


def cosc_sq(u):
    """C(u) = (1 - cos(theta))/theta^2 with u = theta^2. Shape as u."""

    def closed(v):
        _, sh, _ = _half_angle(v)
        return 2.0 * sh * sh / v

    return _switch(u, lambda v: _series(v, 2), closed)


def sinc3_sq(u):
    """A(u) = (theta - sin(theta))/theta^3 with u = theta^2. Shape as u."""

    def closed(v):
        t, sh, ch = _half_angle(v)
        return (t - 2.0 * sh * ch) / (v * t)

    return _switch(u, lambda v: _series(v, 3), closed)
