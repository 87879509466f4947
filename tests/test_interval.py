"""Interval arithmetic (pccjax/_src/verification/interval.py) against mpmath at 50 digits.

Every operation on random intervals (fixed seeds) whose endpoints include 0, 1e-300,
pi/2, pi, 3 pi/2, 2 pi and their neighbours, huge values, negative and straddling
intervals: (a) sound: the exact range (mpmath.iv, or mpmath values at the ends, the
critical points and dense samples) lies in the result; (b) tight: the result exceeds the
exact range by at most the padding plus round-off; (c) no NaN. XLA's own sin/cos/sqrt
error is measured again here against the padding.
"""

import math

import jax
import jax.numpy as jnp
import mpmath
import numpy as np
import pytest

jax.config.update("jax_enable_x64", True)

from pccjax._src.verification import interval as I  # noqa: E402

mp = mpmath.mp
mp.dps = 50
iv = mpmath.iv
iv.dps = 50
DTYPES = (np.float64, np.float32)
N = 300
# tightness: each bound within this many ulps of the rounded exact bound (the padding,
# 2 and 4 ulps, plus the rounding of the bound and of the reference), fixed here so that
# a larger padding fails
OP_ULPS = 4
TRIG_ULPS = 6
JIT = {name: jax.jit(getattr(I, name)) for name in
       ("add", "sub", "mul", "div", "scale", "square", "sqrt", "abs", "neg", "minimum", "maximum", "hull",
        "intersect", "sin", "cos", "sca_interval")}


def _mpf(x):
    return mp.mpf(float(x))


def _ends(v):
    """(lo, hi) mpf of an mpmath.iv interval."""
    return mp.mpf(v._mpi_[0]), mp.mpf(v._mpi_[1])


def _iv(lo, hi):
    return iv.mpf([_mpf(lo), _mpf(hi)])


def _out(x, n, dtype, direction):
    """The farthest bound the module's padding of n may give from the float x in dtype,
    in direction (+-1): ``max(n eps |x|, tiny)`` (interval.py's _down/_up), with n eps |x|
    up to 2n ulps, plus the rounding of the padded operation (2n + 2 steps in all); a
    subnormal result is flushed (outward: to 0 or +-tiny)."""
    with np.errstate(over="ignore"):
        x = dtype(x)
    tiny = np.finfo(dtype).tiny
    y = x
    for _ in range(2 * n + 2):
        y = np.nextafter(y, dtype(direction * np.inf))
    if not np.isfinite(x):
        return y
    with np.errstate(over="ignore"):
        z = dtype(x + direction * tiny * 1.0000001)
    if 0 < abs(z) < tiny:  # flushed to zero by XLA: 0 when that is outward, else +-tiny
        z = dtype(0.0) if (z > 0) == (direction < 0) else dtype(direction * tiny)
    return max(y, z) if direction > 0 else min(y, z)


def _specials(dtype):
    big, small = (1e300, 1e-300) if dtype == np.float64 else (1e37, 1e-37)
    base = [0.0, small, 1e-30, 1e-8, 0.5, 1.0, math.pi / 2, math.pi, 3 * math.pi / 2, 2 * math.pi, 10.0, 1e5, big]
    out = []
    for b in base:
        x = dtype(b)
        out += [x, np.nextafter(x, dtype(np.inf)), np.nextafter(x, dtype(-np.inf)),
                np.nextafter(np.nextafter(x, dtype(np.inf)), dtype(np.inf))]
    out = np.array(out, dtype)
    return np.concatenate([out, -out])


def _endpoints(rng, n, dtype):
    big, small = (300, -300) if dtype == np.float64 else (37, -37)
    kind = rng.integers(0, 4, n)
    special = rng.choice(_specials(dtype), n)
    uniform = rng.uniform(-10, 10, n)
    logs = rng.choice([-1.0, 1.0], n) * 10.0 ** rng.uniform(small, big, n)
    wide = rng.uniform(-1e3, 1e3, n)
    return np.select([kind == 0, kind == 1, kind == 2], [special, uniform, logs], wide).astype(dtype)


def _intervals(rng, n, dtype):
    """(lo, hi) numpy arrays (n,): random, points, narrow, straddling."""
    x, y = _endpoints(rng, n, dtype), _endpoints(rng, n, dtype)
    r = rng.random(n)
    y = np.where(r < 0.15, x, y)
    y = np.where((r >= 0.15) & (r < 0.3), (x + np.abs(x) * dtype(1e-6) * rng.random(n)).astype(dtype), y)
    y = np.where((r >= 0.3) & (r < 0.4), -x, y)
    return np.minimum(x, y), np.maximum(x, y)


def _normal(*arrays):
    """Where every endpoint is 0 or normal: interval() moves subnormal ones outward to
    0 or +-tiny (XLA flushes them), so tightness is asserted only elsewhere."""
    return np.all([(x == 0) | (np.abs(x) >= np.finfo(x.dtype).tiny) for x in arrays], axis=0)


def _check(r, exact, dtype, n_ulps=None, tight=None):
    """r: Interval (N,); exact: list of mpmath.iv enclosures of the exact ranges.
    Sound always; tight (within n_ulps of the rounded exact bounds) where ``tight``."""
    lo, hi = np.asarray(r.lo), np.asarray(r.hi)
    assert lo.dtype == dtype and hi.dtype == dtype
    assert not (np.isnan(lo).any() or np.isnan(hi).any())
    unsound, loose = [], []
    for i, e in enumerate(exact):
        e_lo, e_hi = _ends(e)
        if not (_mpf(lo[i]) <= e_lo and _mpf(hi[i]) >= e_hi):
            unsound.append((i, lo[i], hi[i], e))
        if n_ulps is not None and (tight is None or tight[i]):
            if not (lo[i] >= _out(float(e_lo), n_ulps, dtype, -1) and hi[i] <= _out(float(e_hi), n_ulps, dtype, 1)):
                loose.append((i, lo[i], hi[i], e))
    assert not unsound, unsound[:5]
    assert not loose, loose[:5]


def _pair(seed, dtype):
    rng = np.random.default_rng(seed)
    return _intervals(rng, N, dtype), _intervals(rng, N, dtype)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("op", ["add", "sub", "mul", "div"])
def test_binary_operations_are_sound_and_tight(op, dtype):
    (alo, ahi), (blo, bhi) = _pair(["add", "sub", "mul", "div"].index(op), dtype)
    r = JIT[op](I.interval(alo, ahi), I.interval(blo, bhi))
    through_zero = (blo <= 0) & (bhi >= 0)
    if op == "div":
        assert through_zero.sum() > 20
        assert np.all(np.asarray(r.lo)[through_zero] == -np.inf) and np.all(np.asarray(r.hi)[through_zero] == np.inf)
    f = {"add": lambda a, b: a + b, "sub": lambda a, b: a - b, "mul": lambda a, b: a * b, "div": lambda a, b: a / b}[op]
    exact = [iv.mpf(["-inf", "inf"]) if op == "div" and z else f(_iv(*a), _iv(*b))
             for a, b, z in zip(zip(alo, ahi), zip(blo, bhi), through_zero)]
    _check(r, exact, dtype, OP_ULPS, _normal(alo, ahi, blo, bhi))


@pytest.mark.parametrize("dtype", DTYPES)
def test_scale_square_sqrt_are_sound_and_tight(dtype):
    (alo, ahi), (c, _) = _pair(10, dtype)
    a = I.interval(alo, ahi)
    normal = _normal(alo, ahi, c)
    _check(JIT["scale"](a, c), [_iv(*e) * _mpf(ci) for e, ci in zip(zip(alo, ahi), c)], dtype, OP_ULPS, normal)
    _check(JIT["square"](a), [_iv(*e) ** 2 for e in zip(alo, ahi)], dtype, OP_ULPS, normal)
    straddles = (alo <= 0) & (ahi >= 0)
    assert straddles.sum() > 20 and np.all(np.asarray(JIT["square"](a).lo)[straddles] == 0)
    r = JIT["sqrt"](a)
    _check(r, [iv.sqrt(_iv(max(lo, 0), max(hi, 0))) for lo, hi in zip(alo, ahi)], dtype, OP_ULPS, normal)
    negative = ahi < 0
    assert negative.sum() > 20 and np.all(np.asarray(r.lo)[negative] == 0) and np.all(np.asarray(r.hi)[negative] == 0)


@pytest.mark.parametrize("dtype", DTYPES)
def test_exact_operations_are_exact(dtype):
    (alo, ahi), (blo, bhi) = _pair(20, dtype)
    a, b = I.interval(alo, ahi), I.interval(blo, bhi)
    alo, ahi, blo, bhi = (np.asarray(x) for x in (*a, *b))  # subnormal bounds moved outward
    expected = {
        "neg": (-ahi, -alo),
        "abs": (np.where((alo <= 0) & (ahi >= 0), 0, np.minimum(abs(alo), abs(ahi))), np.maximum(abs(alo), abs(ahi))),
        "minimum": (np.minimum(alo, blo), np.minimum(ahi, bhi)),
        "maximum": (np.maximum(alo, blo), np.maximum(ahi, bhi)),
        "hull": (np.minimum(alo, blo), np.maximum(ahi, bhi)),
        "intersect": (np.maximum(alo, blo), np.minimum(ahi, bhi)),
    }
    for name, (lo, hi) in expected.items():
        r = JIT[name](a) if name in ("neg", "abs") else JIT[name](a, b)
        np.testing.assert_array_equal(np.asarray(r.lo), lo.astype(dtype), err_msg=name)
        np.testing.assert_array_equal(np.asarray(r.hi), hi.astype(dtype), err_msg=name)
    _check(JIT["abs"](a), [abs(_iv(*e)) for e in zip(alo, ahi)], dtype, 0, _normal(alo, ahi))


def test_helpers_and_edge_cases():
    a = I.interval(jnp.array([-1.0, 0.0, -jnp.inf, 2.0, 0.0]), jnp.array([3.0, jnp.inf, jnp.inf, 2.0, 1.0]))
    np.testing.assert_array_equal(I.width(a), [4.0, np.inf, np.inf, 0.0, 1.0])
    np.testing.assert_array_equal(I.midpoint(a), [1.0, np.inf, 0.0, 2.0, 0.5])
    assert np.all(I.contains(a, I.midpoint(a)))
    inside = I.contains(a, jnp.array([3.0, -1.0, 1e308, 2.0, 1.5]))
    np.testing.assert_array_equal(inside, [True, False, True, True, False])
    p = I.interval(2.5)
    assert p.lo == p.hi == 2.5
    # the disjoint intersection is lo > hi (no empty interval)
    d = I.intersect(I.interval(0.0, 1.0), I.interval(2.0, 3.0))
    assert d.lo > d.hi
    # subnormal endpoints are moved outward; bounds that round to 0 go to +-tiny
    tiny = np.finfo(np.float64).tiny
    s = I.interval(jnp.array([5e-324, -5e-324, 0.0]), jnp.array([5e-324, -5e-324, 0.0]))
    np.testing.assert_array_equal(s.lo, [0.0, -tiny, 0.0])
    np.testing.assert_array_equal(s.hi, [tiny, 0.0, 0.0])
    z = I.mul(I.interval(1e-300), I.interval(1e-300))
    assert z.lo == -tiny and z.hi == tiny
    # 0 * inf is 0, inf / inf is 0 (never NaN), overflow goes to inf
    m = I.mul(I.interval(0.0, 1.0), I.interval(-jnp.inf, jnp.inf))
    assert m.lo == -np.inf and m.hi == np.inf
    m = I.mul(I.interval(0.0, 0.0), I.interval(1.0, jnp.inf))
    assert m.lo <= 0 <= m.hi and m.hi == tiny
    q = I.div(I.interval(1.0, jnp.inf), I.interval(1.0, jnp.inf))
    assert q.lo <= 0 and q.hi == np.inf
    o = I.mul(I.interval(1e200), I.interval(1e200))
    assert o.hi == np.inf and np.isfinite(o.lo) and o.lo > 1e308
    # plain numbers are point intervals, and float32 stays float32
    r = I.add(I.interval(np.float32(1.0), np.float32(2.0)), 1.0)
    assert r.lo.dtype == np.float32 and r.lo < 2 < 3 < r.hi


@pytest.mark.parametrize("dtype", DTYPES)
def test_sum_dot_matvec_are_sound(dtype):
    rng = np.random.default_rng(30)
    lo, hi = _intervals(rng, 7 * 40, dtype)
    a = I.interval(lo.reshape(40, 7), hi.reshape(40, 7))
    r = jax.jit(I.sum)(a)
    exact = [sum([_iv(x, y) for x, y in zip(lo.reshape(40, 7)[i], hi.reshape(40, 7)[i])], iv.mpf(0)) for i in range(40)]
    _check(r, exact, dtype)
    # tight up to the padding of the three levels of pairwise sums, relative to sum |x|
    mag = np.sum(np.maximum(abs(lo), abs(hi)).reshape(40, 7).astype(np.float64), axis=1)
    slack = 4 * (I.PAD_ULPS + 1) * np.finfo(dtype).eps * mag + 8 * np.finfo(dtype).tiny
    finite = np.isfinite(mag) & (mag < np.finfo(dtype).max / 8)
    e_lo = np.array([float(_ends(e)[0]) for e in exact])
    e_hi = np.array([float(_ends(e)[1]) for e in exact])
    assert np.all((np.asarray(r.lo, np.float64) >= e_lo - slack)[finite])
    assert np.all((np.asarray(r.hi, np.float64) <= e_hi + slack)[finite])
    np.testing.assert_array_equal(I.sum(I.interval(np.zeros((3, 0), dtype))).lo, np.zeros(3, dtype))
    # a small interval matrix times an interval vector, batched
    m_lo, m_hi = _intervals(rng, 12 * 20, dtype)
    v_lo, v_hi = _intervals(rng, 4 * 20, dtype)
    m = I.interval(m_lo.reshape(20, 3, 4), m_hi.reshape(20, 3, 4))
    v = I.interval(v_lo.reshape(20, 4), v_hi.reshape(20, 4))
    r = jax.jit(I.matvec)(m, v)
    exact = [sum([_iv(m.lo[b, i, j], m.hi[b, i, j]) * _iv(v.lo[b, j], v.hi[b, j]) for j in range(4)], iv.mpf(0))
             for b in range(20) for i in range(3)]
    _check(I.Interval(r.lo.reshape(-1), r.hi.reshape(-1)), exact, dtype)
    d = jax.jit(I.dot)(v, v)
    exact = [sum([_iv(v.lo[b, j], v.hi[b, j]) * _iv(v.lo[b, j], v.hi[b, j]) for j in range(4)], iv.mpf(0))
             for b in range(20)]
    _check(d, exact, dtype)


def _trig_tight_mask(lo, hi, dtype):
    # the peak test is conservative by ~4 eps |x| / (2 pi): within the padding for |x| below
    # about (8 eps)^-1/2 (2e7 in float64); only the float64 bounds are asserted tight
    return (np.maximum(abs(lo), abs(hi)) <= (1e6 if dtype == np.float64 else 0.0)) & _normal(lo, hi)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("name", ["sin", "cos"])
def test_sin_cos_random_intervals(name, dtype):
    lo, hi = _intervals(np.random.default_rng(40 + (name == "cos")), N, dtype)
    r = JIT[name](I.interval(lo, hi))
    f = getattr(iv, name)
    _check(r, [f(_iv(a, b)) for a, b in zip(lo, hi)], dtype, TRIG_ULPS, _trig_tight_mask(lo, hi, dtype))


def _shifted(centres, ks, offsets_ulps=(0,)):
    """Floats next to c + 2 pi k (mpmath), for each centre, k and ulp offset."""
    out = []
    for c in centres:
        for k in ks:
            x = float(c + 2 * mp.pi * k)
            for n in offsets_ulps:
                y = x
                for _ in range(abs(n)):
                    y = np.nextafter(y, np.inf if n > 0 else -np.inf)
                out.append(y)
    return np.array(out)


@pytest.mark.parametrize("name", ["sin", "cos"])
def test_sin_cos_extremum_at_an_endpoint(name):
    peaks = [mp.pi / 2, 3 * mp.pi / 2] if name == "sin" else [mp.mpf(0), mp.pi]
    ext = _shifted(peaks, (0, 1, -1, 10, -1000), (0, 1, -1, 3))
    los = np.concatenate([ext, ext - 0.5, ext, ext + 1e-9])
    his = np.concatenate([ext + 0.5, ext, ext, ext + 1.0])
    r = JIT[name](I.interval(los, his))
    f = getattr(iv, name)
    exact = [f(_iv(a, b)) for a, b in zip(los, his)]
    _check(r, exact, np.float64, TRIG_ULPS)
    # where the exact extreme value rounds to +-1, the result is exactly +-1
    e_hi = np.array([float(_ends(e)[1]) for e in exact])
    e_lo = np.array([float(_ends(e)[0]) for e in exact])
    assert np.all(np.asarray(r.hi)[e_hi == 1.0] == 1.0) and np.all(np.asarray(r.lo)[e_lo == -1.0] == -1.0)
    assert (e_hi == 1.0).sum() > 10 and (e_lo == -1.0).sum() > 10


@pytest.mark.parametrize("name", ["sin", "cos"])
def test_sin_cos_width_near_two_pi(name):
    rng = np.random.default_rng(50)
    starts = np.concatenate([rng.uniform(-20, 20, 40), _shifted([mp.pi / 2, mp.pi, mp.mpf(0)], (0, 3), (0, 1))])
    los, his = [], []
    for a in starts:
        b = float(mp.mpf(a) + 2 * mp.pi)
        for d in (-1e-3, -1e-6, 0.0, 1e-9):
            hi = b + d
            for n in (-2, -1, 0, 1):
                h = hi
                for _ in range(abs(n)):
                    h = np.nextafter(h, np.inf if n > 0 else -np.inf)
                los.append(a)
                his.append(h)
    los, his = np.array(los), np.array(his)
    r = JIT[name](I.interval(los, his))
    f = getattr(iv, name)
    _check(r, [f(_iv(a, b)) for a, b in zip(los, his)], np.float64, TRIG_ULPS)
    full = np.array([mp.mpf(b) - mp.mpf(a) >= 2 * mp.pi for a, b in zip(los, his)])
    assert full.sum() > 100 and (~full).sum() > 100
    assert np.all(np.asarray(r.lo)[full] == -1.0) and np.all(np.asarray(r.hi)[full] == 1.0)
    # width 2 pi - 1e-3 from 5e-4 past a peak misses both peaks: the result stays below +1
    a = (math.pi / 2 if name == "sin" else 0.0) + 5e-4
    q = JIT[name](I.interval(np.array([a]), np.array([a + 2 * math.pi - 1e-3])))
    _check(q, [f(_iv(a, a + 2 * math.pi - 1e-3))], np.float64, TRIG_ULPS)
    assert 1.0 - 1.3e-7 < q.hi[0] < 1.0 - 1.2e-7 and q.lo[0] == -1.0


def test_sin_cos_infinite_and_huge_bounds():
    lo = np.array([-np.inf, -np.inf, 0.0, 1e300, -1e300, 1e300, 1e16])
    hi = np.array([np.inf, 0.0, np.inf, 1e300, 1e300, np.nextafter(1e300, np.inf), 1e16])
    for name in ("sin", "cos"):
        r = JIT[name](I.interval(lo, hi))
        assert not (np.isnan(r.lo).any() or np.isnan(r.hi).any())
        np.testing.assert_array_equal(np.asarray(r.lo)[[0, 1, 2, 4, 5]], -1.0)
        np.testing.assert_array_equal(np.asarray(r.hi)[[0, 1, 2, 4, 5]], 1.0)
        f = getattr(iv, name)
        points = I.Interval(np.asarray(r.lo)[[3, 6]], np.asarray(r.hi)[[3, 6]])
        _check(points, [f(_iv(1e300, 1e300)), f(_iv(1e16, 1e16))], np.float64)


@pytest.mark.parametrize("name", ["sin", "cos"])
def test_sin_cos_huge_narrow_intervals(name):
    # x / (2 pi) is off by ~eps |x| / (2 pi) (0.35 rad at 4e15): the extremum test must widen
    rng = np.random.default_rng(55)
    lo = rng.choice([-1, 1], 500) * rng.uniform(1e14, 4e15, 500)
    hi = lo + rng.uniform(0, 3, 500)
    # and extrema just inside an end (the float next to them on the inside), |x| ~ 1e13..1e15,
    # kept where the unwidened test (in numpy) would miss them
    k = rng.choice([-1, 1], 6000) * np.floor(10.0 ** rng.uniform(12, 14.5, 6000))
    phase = rng.choice([0.0, 0.25, 0.5, 0.75], 6000)
    ext = [2 * mp.pi * (mp.mpf(int(kk)) + mp.mpf(p)) for kk, p in zip(k, phase)]
    below = np.array([float(x) if float(x) <= x else np.nextafter(float(x), -np.inf) for x in ext])
    above = np.array([float(x) if float(x) >= x else np.nextafter(float(x), np.inf) for x in ext])
    c = 1 / (2 * math.pi)
    miss_lo, miss_hi = np.ceil(below * c - phase) > k, np.floor(above * c - phase) < k
    assert miss_lo.sum() >= 5 and miss_hi.sum() >= 5, (miss_lo.sum(), miss_hi.sum())
    lo = np.concatenate([lo, below[miss_lo], above[miss_hi] - 1.0, below[:100]])
    hi = np.concatenate([hi, below[miss_lo] + 1.0, above[miss_hi], below[:100] + 1.0])
    r = JIT[name](I.interval(lo, hi))
    f = getattr(iv, name)
    _check(r, [f(_iv(a, b)) for a, b in zip(lo, hi)], np.float64)


def _ulp_errors(f, mf, x, dtype):
    r = np.asarray(jax.jit(f)(jnp.asarray(x)))
    errs = []
    for xi, ri in zip(x, r):
        v = mf(_mpf(xi))
        with np.errstate(under="ignore"):
            ulp = float(np.spacing(dtype(abs(float(v)))))
        errs.append(float(abs(_mpf(ri) - v)) / max(ulp, float(np.finfo(dtype).smallest_subnormal)))
    return max(errs)


@pytest.mark.parametrize("dtype", DTYPES)
def test_xla_sin_cos_sqrt_error_is_at_most_a_quarter_of_the_padding(dtype):
    rng = np.random.default_rng(60)
    k = rng.integers(-5000, 5000, 300)
    near = np.array([float(mp.mpf(int(j)) * mp.pi / 2) for j in k])
    x = np.concatenate([rng.uniform(-7, 7, 600), rng.uniform(-1e4, 1e4, 300), near, np.nextafter(near, np.inf),
                        rng.choice([-1, 1], 300) * 10.0 ** rng.uniform(-30, 30 if dtype == np.float32 else 300, 300)])
    x = x.astype(dtype)
    sin_err, cos_err = _ulp_errors(jnp.sin, mp.sin, x, dtype), _ulp_errors(jnp.cos, mp.cos, x, dtype)
    sqrt_err = _ulp_errors(jnp.sqrt, mp.sqrt, np.abs(x), dtype)
    assert 4 * max(sin_err, cos_err) <= I.PAD_TRIG_ULPS, (sin_err, cos_err)
    assert 4 * sqrt_err <= I.PAD_ULPS, sqrt_err


# --- S, C, A ----------------------------------------------------------------------


def _f(k, u):
    """f_k(u) at 50 digits: the series below u = 1, the closed forms above."""
    u = mp.mpf(u)
    if u < 1:
        total, term, j = mp.mpf(0), None, 0
        while term is None or abs(term) > mp.mpf(10) ** -60:
            term = (-1) ** j * u ** j / mp.factorial(2 * j + k)
            total += term
            j += 1
        return total
    t = mp.sqrt(u)
    return {0: mp.cos(t), 1: mp.sin(t) / t, 2: (1 - mp.cos(t)) / u, 3: (t - mp.sin(t)) / (u * t)}[k]


def _u_df(k, u):
    """u f_k'(u) = (f_{k-1}(u) - k f_k(u)) / 2 (f_0 = cos theta)."""
    return (_f(k - 1, u) - k * _f(k, u)) / 2


T1 = mp.findroot(lambda t: mp.tan(t) - t, 4.49)
T2 = mp.findroot(lambda t: mp.tan(t) - t, 7.72)
CRITICAL = [T1 ** 2, 4 * mp.pi ** 2, T2 ** 2, (2 * T1) ** 2]


def test_reference_and_the_monotone_pieces():
    # the two reference formulas agree where both are accurate
    for u in (mp.mpf("0.5"), mp.mpf("0.999")):
        t = mp.sqrt(u)
        assert abs(_f(3, u) - (t - mp.sin(t)) / (u * t)) < mp.mpf(10) ** -40
        assert abs(_f(2, u) - (1 - mp.cos(t)) / u) < mp.mpf(10) ** -40
    # the signs of the derivatives that the module's monotone pieces rely on
    grid = [mp.mpf(i) / 16 for i in range(1, 16 * 80)]
    for u in grid:
        s, c, a = (_u_df(k, u) for k in (1, 2, 3))
        assert (s < 0) == (u < CRITICAL[0]) or u > CRITICAL[2]
        assert (c < 0) == (u < CRITICAL[1]) or u > CRITICAL[3]
        assert a < 0


def _sca_intervals():
    pts = [0.0, 1e-300, 1e-30, 1e-16, 1e-8, 0.25, 0.5, 0.99, np.nextafter(1.0, 0), 1.0, 1.01, 2.0, math.pi ** 2, 10.0,
           float(CRITICAL[0]), 30.0, 4 * math.pi ** 2, 4 * math.pi ** 2 * 1.1, 50.0, 58.9, 59.0]
    rng = np.random.default_rng(70)
    centres = np.concatenate([[p for p in pts if p >= 1e-30], [float(c) for c in CRITICAL[:2]], rng.uniform(0, 59, 40),
                              10 ** rng.uniform(-30, 0, 10)])
    wide = [(0, 1e-30), (0, 1e-8), (0, 0.5), (0, 0.99), (0, 1.01), (0.99, 1.01), (1e-8, 1.01), (9, 10.5), (19, 22),
            (20, 20.4), (38, 41), (39.4, 39.6), (0, 4 * math.pi ** 2 * 1.1), (0, 59), (30, 59)]
    lo = np.concatenate([pts, centres * (1 - 5e-7), [w[0] for w in wide]])
    hi = np.concatenate([pts, centres * (1 + 5e-7), [w[1] for w in wide]])
    return lo, hi, len(pts)


def _samples(lo, hi, n):
    lo, hi = max(mp.mpf(float(lo)), 0), max(mp.mpf(float(hi)), 0)
    inner = [lo + (hi - lo) * i / (n + 1) for i in range(1, n + 1)] if hi > lo else []
    crit = [c for c in CRITICAL if lo <= c <= hi]
    return [lo, hi] + crit, inner


SCA_BATCH = 128


def _sca(lo, hi):
    """sca_interval at a batch padded to SCA_BATCH (one compilation per dtype), as numpy."""
    pad = SCA_BATCH - len(lo)
    r = JIT["sca_interval"](I.interval(np.pad(lo, (0, pad)), np.pad(hi, (0, pad))))
    return tuple(I.Interval(np.asarray(x.lo)[:len(lo)], np.asarray(x.hi)[:len(lo)]) for x in r)


def _sca_check(lo, hi, dtype, n_samples=24, tight_ulps=None):
    """Sound against ends, critical points and samples; optionally excess width within
    tight_ulps * eps * max(|f| + |u f'|) over the ends (the value's rounding scale)."""
    r = _sca(lo, hi)
    eps = np.finfo(dtype).eps
    ratios = []
    for k, rk in zip((1, 2, 3), r):
        r_lo, r_hi = np.asarray(rk.lo), np.asarray(rk.hi)
        assert r_lo.dtype == dtype and not (np.isnan(r_lo).any() or np.isnan(r_hi).any())
        for i in range(len(lo)):
            ends, inner = _samples(lo[i], hi[i], n_samples)
            vals = [_f(k, u) for u in ends]
            sampled = vals + [_f(k, u) for u in inner]
            assert _mpf(r_lo[i]) <= min(sampled) and _mpf(r_hi[i]) >= max(sampled), (k, lo[i], hi[i], r_lo[i], r_hi[i])
            if tight_ulps is not None and hi[i] <= 59.0:
                scale = max(abs(_f(k, u)) + abs(_u_df(k, u)) for u in ends[:2])
                excess = (_mpf(r_hi[i]) - _mpf(r_lo[i])) - (max(vals) - min(vals))
                ratios.append(float(excess / (eps * scale)))
                assert excess <= tight_ulps * eps * scale, (k, lo[i], hi[i], float(excess / (eps * scale)))
    return ratios


def test_sca_interval_float64_sound_and_tight():
    lo, hi, n_pts = _sca_intervals()
    ratios = _sca_check(lo, hi, np.float64, tight_ulps=250)
    # point intervals: at most 150 eps (|f| + |u f'|) (77 measured), most far fewer
    points = np.array(ratios).reshape(3, -1)[:, :n_pts]
    assert points.max() <= 150, points.max()


def test_sca_interval_far_negative_and_unbounded_inputs():
    lo = np.array([59.5, 60.0, 100.0, 1e3, 50.0, 60.0, 0.0, -1.0, -3.0])
    hi = np.array([59.5, 60.0, 100.0, 1e3, 70.0, 200.0, 1e4, 0.5, -1.0])
    _sca_check(lo, hi, np.float64, n_samples=200)
    # negative parts are ignored: [-1, 0.5] is [0, 0.5], [-3, -1] is [0, 0]
    r = _sca(lo, hi)
    r0 = _sca(np.array([0.0, 0.0]), np.array([0.5, 0.0]))
    for a, b in zip(r, r0):
        np.testing.assert_array_equal(np.asarray(a.lo)[-2:], b.lo)
        np.testing.assert_array_equal(np.asarray(a.hi)[-2:], b.hi)
    inf = _sca(np.array([0.0, 100.0, 0.0]), np.array([np.inf, np.inf, 0.0]))
    for rk in inf:
        assert not (np.isnan(rk.lo).any() or np.isnan(rk.hi).any())
    s, c, a = inf
    assert s.lo[0] <= -0.2172336282112216 and s.hi[0] == 1.0 and c.hi[0] == 0.5 and s.lo[1] <= 0 <= s.hi[1]
    assert s.hi[2] == 1.0 and s.lo[2] >= 1 - 8e-16 and a.hi[2] >= 1 / 6


def test_sca_interval_float32_sound():
    lo, hi, _ = _sca_intervals()
    lo32, hi32 = lo.astype(np.float32), hi.astype(np.float32)
    _sca_check(lo32, hi32, np.float32, n_samples=8)


def test_jit_vmap_scan_float32_batches():
    rng = np.random.default_rng(80)
    lo, hi = _intervals(rng, 1000, np.float64)
    x = I.interval(lo, hi)
    for name in ("sin", "cos", "square", "sqrt"):
        batched = jax.jit(jax.vmap(getattr(I, name)))(x)
        whole = JIT[name](x)
        np.testing.assert_array_equal(batched.lo, whole.lo)
        np.testing.assert_array_equal(batched.hi, whole.hi)
    u = I.interval(*np.sort(rng.uniform(0, 60, (2, 1000)), axis=0))
    batched = jax.jit(jax.vmap(I.sca_interval))(u)
    whole = JIT["sca_interval"](u)
    for b, w in zip(batched, whole):
        np.testing.assert_array_equal(b.lo, w.lo)
        np.testing.assert_array_equal(b.hi, w.hi)
    sel = rng.choice(1000, 20, replace=False)
    _sca_check(np.asarray(u.lo)[sel], np.asarray(u.hi)[sel], np.float64, n_samples=8)

    # an interval carry through lax.scan: the sum of sin over 50 intervals
    def step(acc, xi):
        return I.add(acc, I.sin(xi)), None

    xs = I.interval(lo[:50], hi[:50])
    total, _ = jax.jit(lambda xs: jax.lax.scan(step, I.interval(jnp.zeros(())), xs))(xs)
    exact = sum([iv.sin(_iv(a, b)) for a, b in zip(lo[:50], hi[:50])], iv.mpf(0))
    _check(I.Interval(total.lo[None], total.hi[None]), [exact], np.float64)

    # float32: sound against the mpmath truth at the float32 endpoints
    (alo, ahi), (blo, bhi) = _pair(90, np.float32)
    a, b = I.interval(alo, ahi), I.interval(blo, bhi)
    pairs = list(zip(zip(alo, ahi), zip(blo, bhi)))
    _check(jax.jit(jax.vmap(I.mul))(a, b), [_iv(*p) * _iv(*q) for p, q in pairs], np.float32)
    _check(jax.jit(jax.vmap(I.sin))(a), [iv.sin(_iv(*p)) for p, _ in pairs], np.float32)
