"""Sound interval arithmetic in pure JAX: the enclosures of the box verifier.

An :class:`Interval` ``[lo, hi]`` stands for every real x with lo <= x <= hi. Each
operation returns an interval that contains the exact range of the real operation
over its arguments: the exact range is computed in floating point and every bound
is then moved OUTWARD by ``max(n eps |x|, tiny)`` (:func:`_down`, :func:`_up`), which
is at least n and at most 2n ulps for a normal x (a multiply and a max: ``nextafter``
steps, the first version, made the enclosure of the margins a graph of 10^5
operations and a 75 s call):

* ``n = PAD_ULPS = 2`` for ``add, sub, mul, scale, div, square, sqrt, sum``: each
  bound is one IEEE operation, correctly rounded, so within 0.5 ulp of the exact
  value; one ulp would do, two are a 4x margin.
* ``n = PAD_TRIG_ULPS = 4`` for the endpoint values of ``sin``/``cos``: XLA's
  ``sin``/``cos`` on CPU were measured against mpmath (50 digits) on 1.1e5 points per
  dtype (uniform up to |x| = 1e5, log-uniform from 1e-30 to 1e3, the floats at and
  next to k pi / 2 for |k| <= 2e4) and 3e3 more log-uniform up to 1e300 (float32:
  1e38): at most 0.561 ulp (float64) and 0.558 ulp (float32); sqrt 0.500 ulp
  (correctly rounded). 4 ulps is a 7x margin. tests/test_interval.py measures it
  again on the backend that runs it (other backends are not measured here).
* XLA on CPU flushes subnormal results to zero (and reads subnormal inputs as zero),
  so the padding is never less than tiny (the smallest normal number): a subnormal
  step would read as 0. Bounds that land on subnormals are read as 0, which is
  outward too; :func:`interval` moves subnormal endpoints given by the caller outward
  to 0 or +-tiny. An overflowed lower bound (+inf) becomes the largest float.

``abs, neg, minimum, maximum, hull, intersect`` are exact (no padding). Bounds are
extended reals: +-inf are allowed (``lo = +inf`` and ``hi = -inf`` are not). NaN in
gives NaN out; valid input never gives NaN (0 * inf counts as 0 in products, a
denominator containing 0 gives [-inf, inf]).

There is no empty interval: every operation assumes ``lo <= hi``. The one operation
that can produce ``lo > hi`` is :func:`intersect` of disjoint intervals; test
``r.lo <= r.hi`` before using its result. Operations on such a result are meaningless.

Where an operation takes a plain number or array instead of an Interval, it is the
point interval of that floating-point value (in float32 a Python float is rounded to
float32 first, as JAX does; enclose a real constant such as pi with an Interval).
Float32 and float64 are supported. Every function is elementwise over the shape of
its bounds (and broadcasts like jnp) unless it says otherwise, and works under
``jit``, ``vmap`` and ``lax.scan`` (Interval is a pytree; no Python control flow on
values).
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import jax.numpy as jnp
import numpy as np
from jax import lax

PAD_ULPS = 2
PAD_TRIG_ULPS = 4

__all__ = ["Interval", "interval", "width", "midpoint", "hull", "intersect", "contains", "add", "sub", "neg",
           "mul", "scale", "div", "square", "sqrt", "abs", "minimum", "maximum", "sum", "dot", "matvec",
           "sin", "cos", "sca_interval", "PAD_ULPS", "PAD_TRIG_ULPS"]


class Interval(NamedTuple):
    """The closed interval ``[lo, hi]`` elementwise, a pytree.

    Attributes:
      lo: (...) lower bounds, float32 or float64 (may be -inf).
      hi: (...) upper bounds, the same shape and dtype (may be +inf), ``lo <= hi``.
    """

    lo: Any
    hi: Any


def _float(x):
    x = jnp.asarray(x)
    return x if jnp.issubdtype(x.dtype, jnp.floating) else x.astype(jnp.zeros(()).dtype)


def _subnormal(x):
    int_type, tiny_bits = {4: (jnp.int32, 0x00800000), 8: (jnp.int64, 0x0010000000000000)}[x.dtype.itemsize]
    magnitude = lax.bitcast_convert_type(x, int_type) & jnp.array(np.iinfo(int_type).max, int_type)
    return (magnitude > 0) & (magnitude < tiny_bits)


def interval(lo, hi=None) -> Interval:
    """``[lo, hi]`` (the point interval ``[lo, lo]`` when hi is None), lo and hi of
    one shape (or broadcastable), converted to float; subnormal bounds are moved
    outward to 0 or +-tiny. The caller guarantees ``lo <= hi``."""
    lo = _float(lo)
    hi = lo if hi is None else jnp.asarray(hi, jnp.result_type(lo, _float(hi)))
    lo = lo.astype(hi.dtype)
    lo, hi = jnp.broadcast_arrays(lo, hi)
    tiny = jnp.finfo(lo.dtype).tiny
    lo = jnp.where(_subnormal(lo), jnp.where(jnp.signbit(lo), -tiny, 0.0), lo).astype(lo.dtype)
    hi = jnp.where(_subnormal(hi), jnp.where(jnp.signbit(hi), 0.0, tiny), hi).astype(hi.dtype)
    return Interval(lo, hi)


def _iv(x) -> Interval:
    return x if isinstance(x, Interval) else Interval(x, x)


def _finfo(x, field: str):
    return jnp.asarray(getattr(jnp.finfo(x.dtype), field), x.dtype)


def _pad(x, n: int):
    """``max(n eps |x|, tiny)``, the outward step of :func:`_down` and :func:`_up`."""
    return jnp.maximum(jnp.abs(x) * (n * _finfo(x, "eps")), _finfo(x, "tiny"))


def _down(x, n: int = PAD_ULPS):
    """x moved towards -inf by ``max(n eps |x|, tiny)``: at least n ulps (ulp(x) <= eps
    |x|) and at most 2n + 1 for a normal x, never less than tiny (flush to zero: a
    subnormal step would read as 0). A multiply and a max, not ``nextafter``, whose bit
    manipulations made the enclosure of the margins a graph of 10^5 operations.
    -inf stays; +inf (an overflow) becomes the largest float."""
    # an overflowed +inf lower bound becomes the largest float (the exact value is above it)
    return jnp.where(jnp.isinf(x), jnp.where(x > 0, _finfo(x, "max"), x), x - _pad(x, n))


def _up(x, n: int = PAD_ULPS):
    """x moved towards +inf by ``max(n eps |x|, tiny)`` (see :func:`_down`)."""
    return jnp.where(jnp.isinf(x), jnp.where(x < 0, -_finfo(x, "max"), x), x + _pad(x, n))


def _outward(lo, hi, n: int = PAD_ULPS) -> Interval:
    return Interval(_down(lo, n), _up(hi, n))


def width(a: Interval):
    """``hi - lo`` (rounded to nearest, inf for an unbounded interval). Shape of a."""
    return a.hi - a.lo


def midpoint(a: Interval):
    """A point of ``[lo, hi]`` near its centre (0 for [-inf, inf], the infinite bound
    for a half-infinite one). Shape of a; not an enclosure of anything."""
    m = 0.5 * a.lo + 0.5 * a.hi
    m = jnp.where(jnp.isinf(a.lo) & jnp.isinf(a.hi), 0.0, m)
    return jnp.clip(m, a.lo, a.hi)


def hull(a, b) -> Interval:
    """The smallest interval holding a and b (the join: merges the two branches of a
    ``where`` whose condition is undecided). Exact."""
    a, b = _iv(a), _iv(b)
    return Interval(jnp.minimum(a.lo, b.lo), jnp.maximum(a.hi, b.hi))


def intersect(a, b) -> Interval:
    """``[max(lo), min(hi)]``, exact; ``lo > hi`` where a and b are disjoint (see the
    module docstring: there is no empty interval)."""
    a, b = _iv(a), _iv(b)
    return Interval(jnp.maximum(a.lo, b.lo), jnp.minimum(a.hi, b.hi))


def contains(a: Interval, x):
    """``lo <= x <= hi`` elementwise (bool, broadcast shape of a and x)."""
    return (a.lo <= x) & (x <= a.hi)


def add(a, b) -> Interval:
    """a + b."""
    a, b = _iv(a), _iv(b)
    return _outward(a.lo + b.lo, a.hi + b.hi)


def sub(a, b) -> Interval:
    """a - b."""
    a, b = _iv(a), _iv(b)
    return _outward(a.lo - b.hi, a.hi - b.lo)


def neg(a) -> Interval:
    """-a, exact."""
    a = _iv(a)
    return Interval(-a.hi, -a.lo)


def _times(x, y):
    # an endpoint product with 0 * inf is 0 (the limit of the real products near it)
    return jnp.where((x == 0) | (y == 0), jnp.zeros_like(x * y), x * y)


def _min_max(ps):
    lo, hi = ps[0], ps[0]
    for p in ps[1:]:
        lo, hi = jnp.minimum(lo, p), jnp.maximum(hi, p)
    return lo, hi


def mul(a, b) -> Interval:
    """a * b: the min and max of the four endpoint products."""
    a, b = _iv(a), _iv(b)
    return _outward(*_min_max([_times(x, y) for x in (a.lo, a.hi) for y in (b.lo, b.hi)]))


def scale(a, c) -> Interval:
    """c * a for a point c (a number or an array broadcastable with a)."""
    a = _iv(a)
    return _outward(*_min_max([_times(a.lo, c), _times(a.hi, c)]))


def div(a, b) -> Interval:
    """a / b; ``[-inf, inf]`` where b contains 0 (its endpoints included)."""
    a, b = _iv(a), _iv(b)
    through_zero = (b.lo <= 0) & (b.hi >= 0)
    b_lo, b_hi = jnp.where(through_zero, 1.0, b.lo), jnp.where(through_zero, 1.0, b.hi)

    # an endpoint quotient inf / inf is taken as 0, which the closure of the range holds
    def quotient(x, y):
        return jnp.where(jnp.isinf(x) & jnp.isinf(y), jnp.zeros_like(x / y), x / y)

    r = _outward(*_min_max([quotient(x, y) for x in (a.lo, a.hi) for y in (b_lo, b_hi)]))
    return Interval(jnp.where(through_zero, -jnp.inf, r.lo), jnp.where(through_zero, jnp.inf, r.hi))


def square(a) -> Interval:
    """a ** 2, tight: ``[0, max]`` where a straddles 0."""
    a = _iv(a)
    m = jnp.maximum(jnp.abs(a.lo), jnp.abs(a.hi))
    n = jnp.minimum(jnp.abs(a.lo), jnp.abs(a.hi))
    straddles = (a.lo <= 0) & (a.hi >= 0)
    return Interval(jnp.where(straddles, 0.0, jnp.maximum(_down(n * n), 0.0)), _up(m * m))


def sqrt(a) -> Interval:
    """sqrt(max(a, 0)): the square root of the part of a that is >= 0; a fully
    negative a gives ``[0, 0]``. An exact 0 bound stays 0."""
    a = _iv(a)
    lo, hi = jnp.maximum(a.lo, 0.0), jnp.maximum(a.hi, 0.0)
    r_lo = jnp.where(lo == 0, 0.0, jnp.maximum(_down(jnp.sqrt(lo)), 0.0))
    return Interval(r_lo, jnp.where(hi == 0, 0.0, _up(jnp.sqrt(hi))))


def abs(a) -> Interval:  # noqa: A001 (the interval |a|)
    """|a|, exact: ``[0, max]`` where a straddles 0."""
    a = _iv(a)
    straddles = (a.lo <= 0) & (a.hi >= 0)
    lo = jnp.where(straddles, 0.0, jnp.minimum(jnp.abs(a.lo), jnp.abs(a.hi)))
    return Interval(lo, jnp.maximum(jnp.abs(a.lo), jnp.abs(a.hi)))


def minimum(a, b) -> Interval:
    """Elementwise min(a, b), exact."""
    a, b = _iv(a), _iv(b)
    return Interval(jnp.minimum(a.lo, b.lo), jnp.minimum(a.hi, b.hi))


def maximum(a, b) -> Interval:
    """Elementwise max(a, b), exact."""
    a, b = _iv(a), _iv(b)
    return Interval(jnp.maximum(a.lo, b.lo), jnp.maximum(a.hi, b.hi))


def sum(a, axis: int = -1) -> Interval:  # noqa: A001 (the interval sum)
    """The sum over ``axis`` (static) by pairwise interval additions (log2 n levels of
    padding). Shape of a without that axis; an empty axis gives [0, 0]."""
    a = _iv(a)
    lo, hi = jnp.moveaxis(jnp.asarray(a.lo), axis, 0), jnp.moveaxis(jnp.asarray(a.hi), axis, 0)
    if lo.shape[0] == 0:
        return Interval(jnp.zeros(lo.shape[1:], lo.dtype), jnp.zeros(hi.shape[1:], hi.dtype))
    while lo.shape[0] > 1:
        h = lo.shape[0] // 2
        r = add(Interval(lo[:h], hi[:h]), Interval(lo[h:2 * h], hi[h:2 * h]))
        lo, hi = jnp.concatenate([r.lo, lo[2 * h:]]), jnp.concatenate([r.hi, hi[2 * h:]])
    return Interval(lo[0], hi[0])


def dot(a, b) -> Interval:
    """sum(a * b) over the last axis: (..., n) x (..., n) -> (...)."""
    return sum(mul(a, b), axis=-1)


def matvec(m, v) -> Interval:
    """m @ v for an interval (or point) matrix m (..., r, n) and vector v (..., n):
    (..., r). For small fixed matrices (every product is formed)."""
    m, v = _iv(m), _iv(v)
    v = Interval(jnp.expand_dims(jnp.asarray(v.lo), -2), jnp.expand_dims(jnp.asarray(v.hi), -2))
    return sum(mul(m, v), axis=-1)


_INV_2PI = 1.0 / (2.0 * math.pi)


def _hits(lo, hi, phase: float):
    """Whether [lo, hi] may contain 2 pi (k + phase) for an integer k: True when in doubt.

    t = x / (2 pi) - phase is computed with an error below 2 eps (|t| + 1) (the rounded
    1 / (2 pi), the product and the difference), and the test widens by twice that."""
    eps = jnp.finfo(lo.dtype).eps
    t_lo, t_hi = lo * _INV_2PI - phase, hi * _INV_2PI - phase
    k_lo = jnp.ceil(t_lo - 4.0 * eps * (jnp.abs(t_lo) + 1.0))
    k_hi = jnp.floor(t_hi + 4.0 * eps * (jnp.abs(t_hi) + 1.0))
    return k_lo <= k_hi


def _trig(a: Interval, f, peak: float, trough: float) -> Interval:
    # f is monotone between its extrema: the endpoint values, widened to +-1 where a
    # (possibly) holds a peak / trough; width >= 2 pi or an infinite bound holds both
    f_lo, f_hi = f(a.lo), f(a.hi)
    lo = jnp.maximum(_down(jnp.minimum(f_lo, f_hi), PAD_TRIG_ULPS), -1.0)
    hi = jnp.minimum(_up(jnp.maximum(f_lo, f_hi), PAD_TRIG_ULPS), 1.0)
    lo = jnp.where(_hits(a.lo, a.hi, trough), -1.0, lo)
    hi = jnp.where(_hits(a.lo, a.hi, peak), 1.0, hi)
    return Interval(lo.astype(f_lo.dtype), hi.astype(f_lo.dtype))


def sin(a) -> Interval:
    """sin(a), exact up to the padding (peaks at pi/2 + 2 k pi, troughs at -pi/2 + 2 k pi)."""
    a = _iv(a)
    return _trig(Interval(_float(a.lo), _float(a.hi)), jnp.sin, 0.25, 0.75)


def cos(a) -> Interval:
    """cos(a), exact up to the padding (peaks at 2 k pi, troughs at pi + 2 k pi)."""
    a = _iv(a)
    return _trig(Interval(_float(a.lo), _float(a.hi)), jnp.cos, 0.0, 0.5)


# --- S, C, A of u = theta^2 (pccjax/_src/model/special.py) ------------------------
# f_k(u) = sum_j (-1)^j u^j / (2j + k)!, k = 1, 2, 3. Derivatives in t = sqrt(u), with
# h(t) = t cos t - sin t (h < 0 on (0, t1), > 0 on (t1, t2); tan t = t at t1, t2):
#   S' ~ h(t) / t^2:  S decreases on [0, t1^2], increases on [t1^2, t2^2 = 59.68];
#   C' ~ 4 sin(t/2) h(t/2) / t^3:  C decreases on [0, 4 pi^2], increases on
#        [4 pi^2, (2 t1)^2 = 80.76], with C(4 pi^2) = 0;
#   A' ~ g(t) = 3 sin t - t cos t - 2t < 0 for t > 0 (g(0) = g'(0) = 0, g'' = h < 0 on
#        (0, pi]; g <= 3 - t < 0 beyond), so A decreases everywhere.
# Global bounds: S in [S(t1^2) = cos t1, 1], C in [0, 1/2], A in [0, 1/6].
_U_S = "20.19072855642662997452307376537085473587"  # t1^2, t1 = 4.4934094579090641753...
_S_MIN = "-0.217233628211221657408279325562470734223"  # S(t1^2) = cos(t1)
_U_C = "39.47841760435743447533796399950460454125"  # 4 pi^2
_U_TIGHT = 59.0  # below t2^2: on [0, _U_TIGHT] the pieces above are the only ones
_U_SWITCH = 1.0  # point values: the series below, the closed forms above
_N_TERMS = 10  # series terms before the remainder; u^10 / 21! < 2e-20 at u = 1


def _const(decimal: str, dtype) -> tuple:
    """Bounds (lo, hi) of a real constant in dtype: the float64 rounding (0.5 ulp), then
    the dtype rounding (0.5 ulp), so two steps each way hold it."""
    x = np.asarray(float(decimal), dtype)
    return (np.nextafter(np.nextafter(x, -np.inf), -np.inf), np.nextafter(np.nextafter(x, np.inf), np.inf))


def _series_coeffs(dtype) -> list:
    """Per j, bounds (lo, hi) (3,) of (-1)^j / (2j + k)!, k = 1, 2, 3, for j < _N_TERMS,
    then the remainder's coefficient.

    The terms u^j / (2j + k)! decrease from j = J on while u < (2J + k + 1)(2J + k + 2)
    (>= 462 for J = 10), so the tail from J lies between 0 and its first term:
    f_k = sum_{j<J} ... + theta (-1)^J u^J / (2J + k)! with theta in [0, 1]."""
    out = []
    for j in range(_N_TERMS + 1):
        b = np.array([_const(repr((-1) ** j / math.factorial(2 * j + k)), dtype) for k in (1, 2, 3)]).T
        if j == _N_TERMS:
            b[1 if j % 2 else 0] = 0
        out.append(b)
    return out


def _series(v) -> Interval:
    """(f_1, f_2, f_3) (3, ...) at the points v (...) (0 <= v well inside the series'
    range), by Horner in interval arithmetic."""
    shape = (3,) + (1,) * v.ndim
    cs = [b.reshape((2,) + shape) for b in _series_coeffs(v.dtype.type)]
    v = v[None]
    p = Interval(*jnp.broadcast_arrays(cs[-1][0], cs[-1][1], v)[:2])
    for c in reversed(cs[:-1]):
        p = add(_outward(p.lo * v, p.hi * v), Interval(c[0], c[1]))  # v >= 0: products ordered
    return p


def _closed(u: Interval) -> tuple:
    """(S, C, A) over u (u.lo > 0) from the closed forms S = sin t / t,
    C = 2 sin^2(t/2) / u, A = (1 - S) / u."""
    t = sqrt(u)
    half = scale(t, 0.5)
    sines = sin(Interval(jnp.stack([t.lo, half.lo]), jnp.stack([t.hi, half.hi])))
    s = div(Interval(sines.lo[0], sines.hi[0]), t)
    c = scale(square(Interval(sines.lo[1], sines.hi[1])), 2.0)
    a = sub(1.0, s)
    ca = div(Interval(jnp.stack([c.lo, a.lo]), jnp.stack([c.hi, a.hi])),
             Interval(jnp.stack([u.lo, u.lo]), jnp.stack([u.hi, u.hi])))
    return s, Interval(ca.lo[0], ca.hi[0]), Interval(ca.lo[1], ca.hi[1])


def _meets(lo, hi, decimal: str):
    c_lo, c_hi = _const(decimal, lo.dtype.type)
    return (lo <= c_hi) & (hi >= c_lo)


def sca_interval(u) -> tuple:
    """Enclosures ``(S, C, A)`` of S(u) = sin(theta)/theta, C(u) = (1 - cos theta)/theta^2,
    A(u) = (theta - sin theta)/theta^3 over the interval u of u = theta^2.

    Args:
      u: Interval (...) (or a point array); its negative part is ignored (a fully
        negative u is read as [0, 0]).

    Returns:
      Three Intervals of u's shape. Sound for every u >= 0 (+inf included). Tight on
      u <= 59 (theta < 7.68, past 2 pi * 1.2): the values at the two ends (series
      below u = 1, closed forms above) on the monotone pieces, so the result exceeds
      the exact range by at most ~100 eps (|f| + |u f'(u)|) (77 measured, the
      rounding scale of f at u); beyond 59 the closed forms are evaluated in interval
      arithmetic over u (sound, looser: the dependency of sin t and t is lost).
    """
    u = _iv(u)
    lo = jnp.maximum(_float(u.lo), 0.0)
    hi = jnp.maximum(_float(u.hi), 0.0).astype(lo.dtype)
    dtype = lo.dtype.type
    # the two ends of the part in [0, _U_TIGHT] as points, then the part above as a whole
    ends = jnp.stack([jnp.minimum(lo, _U_TIGHT), jnp.minimum(hi, _U_TIGHT)])
    small = ends < _U_SWITCH
    series = _series(jnp.where(small, ends, 0.0))
    guarded = jnp.where(small, _U_SWITCH, ends)
    closed = _closed(Interval(jnp.concatenate([guarded, jnp.maximum(lo, _U_TIGHT)[None]]),
                              jnp.concatenate([guarded, jnp.maximum(hi, _U_TIGHT)[None]])))
    s_min = _const(_S_MIN, dtype)[0]
    bounds = ((s_min, dtype(1)), (dtype(0), dtype(0.5)), (dtype(0), _const(repr(1 / 6), dtype)[1]))
    out = []
    for k, (f, (b_lo, b_hi)) in enumerate(zip(closed, bounds)):
        e_lo = jnp.where(small, series.lo[k], f.lo[:2])
        e_hi = jnp.where(small, series.hi[k], f.hi[:2])
        # S and C: the max at an end, the min at an end or at the critical point; A decreases
        n_lo, n_hi = jnp.minimum(e_lo[0], e_lo[1]), jnp.maximum(e_hi[0], e_hi[1])
        if k == 0:
            n_lo = jnp.where(_meets(ends[0], ends[1], _U_S), s_min, n_lo)
        elif k == 1:
            n_lo = jnp.where(_meets(ends[0], ends[1], _U_C), 0.0, n_lo)
        else:
            n_lo, n_hi = e_lo[1], e_hi[0]
        r_lo = jnp.where(hi <= _U_TIGHT, n_lo, jnp.where(lo >= _U_TIGHT, f.lo[2], jnp.minimum(n_lo, f.lo[2])))
        r_hi = jnp.where(hi <= _U_TIGHT, n_hi, jnp.where(lo >= _U_TIGHT, f.hi[2], jnp.maximum(n_hi, f.hi[2])))
        out.append(Interval(jnp.clip(r_lo, b_lo, b_hi), jnp.clip(r_hi, b_lo, b_hi)))
    return tuple(out)
