"""Interval enclosure of a model function by interpreting its jaxpr (docs/feasibility.md §9).

``enclose(fn, *points)`` traces ``fn`` once (with arrays shaped like ``points``) and
returns a function of :class:`Interval` arguments that runs the same jaxpr on interval
values: the natural interval extension of the one model core, with nothing written a
second time. Each primitive maps to a sound rule of
:mod:`pccjax._src.verification.interval`:

- arithmetic (``add, sub, mul, div, neg, abs, sqrt, max, min, integer_pow``) and
  ``sin``/``cos`` through the interval operations (outward padded);
- shape operations (``slice, reshape, broadcast_in_dim, concatenate, ...``) and
  monotone ones (``round, floor, reduce_max, reduce_min``) on both bounds;
- comparisons give three-valued booleans, an :class:`Interval` of bools
  ``(surely, possibly)``; ``select_n`` with an undecided condition returns the
  **hull of both branches** (never one of them);
- the model's own primitives are replaced by their enclosures: ``trig.sincos`` by the
  exact sine and cosine ranges (the fdlibm polynomial is an approximation, so its
  interval extension would not enclose sin), ``special.sca`` by
  :func:`pccjax._src.verification.interval.sca_interval` and, for its derivatives, an
  interval Taylor series with a remainder bound (:func:`sca_derivative_interval`);
- nested ``jit`` / ``custom_jvp`` calls are interpreted recursively.

A primitive without a rule raises ``NotImplementedError`` (naming it): the enclosure
is never silently unsound. The enclosure is of the exact real function that the
jaxpr's operations define (the model's constants are the floats it holds), not of
its floating-point evaluation; see the verifier for how the two are related.
"""

from __future__ import annotations

import math
from fractions import Fraction

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.extend import core as jcore

from pccjax._src.verification import interval as I
from pccjax._src.verification.interval import Interval

# the Taylor series of the derivatives of S, C, A: terms kept, and the largest u for
# which the first omitted term bounds the remainder (its terms decrease from there)
N_TERMS = 24
U_SERIES_MAX = 60.0


def _is_bool(x) -> bool:
    return jnp.asarray(x).dtype == jnp.bool_


def _point(x) -> Interval:
    x = jnp.asarray(x)
    return Interval(x, x)


def _both(f, a: Interval, *args, **kw) -> Interval:
    """A monotone non-decreasing (or structural) operation applied to both bounds."""
    return Interval(f(a.lo, *args, **kw), f(a.hi, *args, **kw))


def _bool_hull(a: Interval, b: Interval) -> Interval:
    return Interval(a.lo & b.lo, a.hi | b.hi)


def _hull(a: Interval, b: Interval) -> Interval:
    return _bool_hull(a, b) if _is_bool(a.lo) else I.hull(a, b)


def _is_point(a: Interval):
    return jnp.all(a.lo == a.hi)


def _unless_points(out: Interval, args) -> Interval:
    """``out`` where every interval of ``args`` is a point (the operation was applied to
    their values exactly), else the whole range of ``out``'s dtype (sound, useless)."""
    ok = jnp.all(jnp.stack([_is_point(a) for a in args])) if args else True
    dtype = out.lo.dtype
    if jnp.issubdtype(dtype, jnp.floating):
        lowest, highest = -jnp.inf, jnp.inf
    elif dtype == jnp.bool_:
        lowest, highest = False, True
    else:
        lowest, highest = jnp.iinfo(dtype).min, jnp.iinfo(dtype).max
    return Interval(jnp.where(ok, out.lo, lowest), jnp.where(ok, out.hi, highest))


# --------------------------------------------------------------------------- S, C, A


def _coefficient_interval(k: int, d: int, j: int, dtype):
    """The exact rational coefficient of u^(j-d) in f_k^(d), enclosed in ``dtype``."""
    c = Fraction((-1) ** j * math.factorial(j), math.factorial(j - d) * math.factorial(2 * j + k))
    x = np.asarray(float(c), dtype)
    lo = np.nextafter(x, -np.inf) if Fraction(float(x)) > c else x
    hi = np.nextafter(x, np.inf) if Fraction(float(x)) < c else x
    return np.asarray(lo, dtype), np.asarray(hi, dtype)


def sca_derivative_interval(u: Interval, k: int, d: int) -> Interval:
    """f_k^(d)(u) (k = 1, 2, 3: S, C, A of special.py; d >= 1 derivatives in u) over the
    interval u >= 0 (a negative part is clamped to 0): the Taylor series
    ``sum_j (-1)^j j! / ((j - d)! (2j + k)!) u^(j - d)`` to ``N_TERMS`` terms by interval
    Horner, plus the first omitted term as a remainder bound (the series alternates and
    its terms decrease from there on ``u <= U_SERIES_MAX``); ``[-inf, inf]`` above that."""
    lo = jnp.maximum(u.lo, 0.0)
    hi = jnp.maximum(u.hi, 0.0)
    v = Interval(lo, hi)
    dtype = np.dtype(lo.dtype)
    js = range(d, d + N_TERMS)
    acc = Interval(*(jnp.asarray(c) for c in _coefficient_interval(k, d, js[-1], dtype)))
    for j in reversed(js[:-1]):
        acc = I.add(I.mul(acc, v), Interval(*(jnp.asarray(c) for c in _coefficient_interval(k, d, j, dtype))))
    j = js[-1] + 1  # first omitted term, |c_j| u^(j - d) at the largest u
    c = Fraction(math.factorial(j), math.factorial(j - d) * math.factorial(2 * j + k))
    c_up = float(c) * (1 + 4 * np.finfo(np.float64).eps)  # an upper bound of |c_j|
    power = _up_pow(hi, j - d)
    rem = I.mul(Interval(jnp.asarray(c_up, dtype), jnp.asarray(c_up, dtype)), Interval(power, power)).hi
    out = I.add(acc, Interval(-rem, rem))
    ok = hi <= U_SERIES_MAX
    return Interval(jnp.where(ok, out.lo, -jnp.inf), jnp.where(ok, out.hi, jnp.inf))


def _up_pow(x, p: int):
    """An upper bound of x^p for x >= 0 (repeated padded products)."""
    acc = jnp.ones_like(x)
    for _ in range(p):
        acc = I.mul(Interval(acc, acc), Interval(x, x)).hi
    return acc


def _sca_rule(u: Interval, order: int):
    values = I.sca_interval(u)
    out = [tuple(values)]
    for d in range(1, order + 1):
        out.append(tuple(sca_derivative_interval(u, k, d) for k in (1, 2, 3)))
    return [x for group in out for x in group]


def _sincos_rule(x: Interval):
    return [I.sin(x), I.cos(x)]


# --------------------------------------------------------------------------- rules


def _compare(name, a: Interval, b: Interval) -> Interval:
    """(surely, possibly) of ``a <name> b`` over the intervals."""
    if name == "lt":
        return Interval(a.hi < b.lo, a.lo < b.hi)
    if name == "le":
        return Interval(a.hi <= b.lo, a.lo <= b.hi)
    if name == "gt":
        return Interval(a.lo > b.hi, a.hi > b.lo)
    if name == "ge":
        return Interval(a.lo >= b.hi, a.hi >= b.lo)
    same = (a.lo == a.hi) & (b.lo == b.hi) & (a.lo == b.lo)
    overlap = (a.lo <= b.hi) & (b.lo <= a.hi)
    if name == "eq":
        return Interval(same, overlap)
    return Interval(~overlap, ~same)  # ne


def _select(pred: Interval, cases: list[Interval]) -> Interval:
    if _is_bool(pred.lo):
        false, true = cases
        both = _hull(false, true)
        pick = lambda s, p, f, t, b: jnp.where(s, t, jnp.where(~p, f, b))  # noqa: E731
        return Interval(pick(pred.lo, pred.hi, false.lo, true.lo, both.lo), pick(pred.lo, pred.hi, false.hi, true.hi, both.hi))
    # an integer index: the hull of the cases it may take
    out = None
    for i, c in enumerate(cases):
        may = (pred.lo <= i) & (i <= pred.hi)
        if out is None:
            out = c
            continue
        merged = _hull(out, c)
        only = (pred.lo == i) & (pred.hi == i)
        out = Interval(jnp.where(only, c.lo, jnp.where(may, merged.lo, out.lo)),
                       jnp.where(only, c.hi, jnp.where(may, merged.hi, out.hi)))
    first = (pred.lo == 0) & (pred.hi == 0)
    return Interval(jnp.where(first, cases[0].lo, out.lo), jnp.where(first, cases[0].hi, out.hi))


def _integer_pow(a: Interval, y: int) -> Interval:
    if y == 2:
        return I.square(a)
    if y == 1:
        return a
    if y < 0:
        return I.div(_point(jnp.ones_like(a.lo)), _integer_pow(a, -y))
    half = _integer_pow(a, y // 2)
    sq = I.square(half)
    return I.mul(sq, a) if y % 2 else sq


def _convert(a: Interval, new_dtype) -> Interval:
    new_dtype = np.dtype(new_dtype)
    old = np.dtype(a.lo.dtype)
    lo, hi = a.lo.astype(new_dtype), a.hi.astype(new_dtype)
    if np.issubdtype(new_dtype, np.floating) and np.issubdtype(old, np.floating) and new_dtype.itemsize < old.itemsize:
        lo = jnp.where(lo.astype(old) > a.lo, jnp.nextafter(lo, jnp.full_like(lo, -jnp.inf)), lo)
        hi = jnp.where(hi.astype(old) < a.hi, jnp.nextafter(hi, jnp.full_like(hi, jnp.inf)), hi)
    return Interval(lo, hi)


def _is_finite(a: Interval) -> Interval:
    surely = jnp.isfinite(a.lo) & jnp.isfinite(a.hi)
    possibly = ~((a.lo == a.hi) & jnp.isinf(a.lo))
    return Interval(surely, possibly)


def _logical(name, args):
    if name == "not":
        (a,) = args
        if _is_bool(a.lo):
            return Interval(~a.hi, ~a.lo)
    if all(_is_bool(x.lo) for x in args):
        f = {"and": jnp.logical_and, "or": jnp.logical_or}[name]
        return Interval(f(args[0].lo, args[1].lo), f(args[0].hi, args[1].hi))
    return None  # integer bitwise: only on points (below)


_STRUCTURAL = {"slice", "squeeze", "broadcast_in_dim", "reshape", "concatenate", "stack", "transpose", "expand_dims", "rev",
               "pad", "copy", "copy_p", "dynamic_slice", "gather"}
_IDENTITY = {"optimization_barrier", "stop_gradient"}


def _apply(eqn, args: list[Interval]) -> list[Interval]:
    name, params = eqn.primitive.name, eqn.params
    if name in ("pjit", "jit", "closed_call", "core_call", "remat", "checkpoint"):
        inner = params.get("jaxpr") or params.get("call_jaxpr")
        return interpret(inner, args)
    if name in ("custom_jvp_call", "custom_vjp_call", "custom_vjp_call_jaxpr"):
        inner = params.get("call_jaxpr") or params.get("fun_jaxpr")
        fname = getattr(getattr(inner, "jaxpr", inner).debug_info, "func_name", "")
        if fname == "sincos":
            return _sincos_rule(args[-1])
        if fname == "sca":
            order = len(eqn.outvars) // 3 - 1
            return _sca_rule(args[-1], order)
        return interpret(inner, args)
    if name in _IDENTITY:
        return list(args)
    if not args:  # iota and other constants
        out = eqn.primitive.bind(**params)
        return [_point(o) for o in (out if eqn.primitive.multiple_results else [out])]
    if name in _STRUCTURAL:
        if name in ("concatenate", "stack"):
            return [Interval(eqn.primitive.bind(*[a.lo for a in args], **params),
                             eqn.primitive.bind(*[a.hi for a in args], **params))]
        if name in ("dynamic_slice", "gather"):  # exact for point indices, else the whole range
            idx = args[1:]
            out = Interval(eqn.primitive.bind(args[0].lo, *[i.lo for i in idx], **params),
                           eqn.primitive.bind(args[0].hi, *[i.lo for i in idx], **params))
            return [_unless_points(out, idx)]
        if name == "pad":
            a, pv = args
            return [Interval(eqn.primitive.bind(a.lo, pv.lo, **params), eqn.primitive.bind(a.hi, pv.hi, **params))]
        (a,) = args
        return [Interval(eqn.primitive.bind(a.lo, **params), eqn.primitive.bind(a.hi, **params))]
    if name in ("round", "floor", "ceil", "sign", "reduce_max", "reduce_min"):
        (a,) = args
        return [Interval(eqn.primitive.bind(a.lo, **params), eqn.primitive.bind(a.hi, **params))]
    if name in ("reduce_or", "reduce_and"):
        (a,) = args
        return [Interval(eqn.primitive.bind(a.lo, **params), eqn.primitive.bind(a.hi, **params))]
    if name == "reduce_sum":
        (a,) = args
        out = a
        for ax in sorted(params["axes"], reverse=True):
            out = I.sum(out, axis=ax)
        return [out]
    if name == "convert_element_type":
        return [_convert(args[0], params["new_dtype"])]
    if name in ("lt", "le", "gt", "ge", "eq", "ne"):
        return [_compare(name, *args)]
    if name == "select_n":
        return [_select(args[0], list(args[1:]))]
    if name == "is_finite":
        return [_is_finite(args[0])]
    if name in ("and", "or", "not"):
        r = _logical(name, args)
        if r is not None:
            return [r]
    floats = all(jnp.issubdtype(a.lo.dtype, jnp.floating) for a in args)
    if floats:
        rule = {"add": I.add, "sub": I.sub, "mul": I.mul, "div": I.div, "max": I.maximum, "min": I.minimum}.get(name)
        if rule is not None:
            return [rule(*args)]
        unary = {"neg": I.neg, "abs": I.abs, "sqrt": I.sqrt, "sin": I.sin, "cos": I.cos, "square": I.square}.get(name)
        if unary is not None:
            return [unary(args[0])]
        if name == "integer_pow":
            return [_integer_pow(args[0], int(params["y"]))]
    else:  # integers (and bools in arithmetic): exact on points only
        if name in ("add", "sub", "mul", "max", "min", "neg", "and", "or", "not", "xor", "shift_right_logical",
                    "shift_left", "rem", "div", "abs"):
            out = eqn.primitive.bind(*[a.lo for a in args], **params)
            return [_unless_points(Interval(out, out), args)]
    raise NotImplementedError(f"enclose: no interval rule for the primitive {name!r}")


def interpret(closed, args: list[Interval]) -> list[Interval]:
    """Runs a (closed) jaxpr on interval arguments; returns the output intervals."""
    jaxpr = getattr(closed, "jaxpr", closed)
    consts = list(getattr(closed, "consts", []))
    env = {}

    def read(v):
        if isinstance(v, jcore.Literal):
            return _point(v.val)
        return env[v]

    for v, c in zip(jaxpr.constvars, consts):
        env[v] = _point(c)
    for v, a in zip(jaxpr.invars, args):
        env[v] = a
    for eqn in jaxpr.eqns:
        outs = _apply(eqn, [read(v) for v in eqn.invars])
        for v, o in zip(eqn.outvars, outs):
            env[v] = o
    return [read(v) for v in jaxpr.outvars]


# XLA's fusion passes copy a producer into each of its consumers; over an interval
# graph, where every value feeds both bounds of several operations, the copies compound
# (the one-segment margins ran 75 s a call fused, 2 ms unfused): compile without them
COMPILER_OPTIONS = {"xla_disable_hlo_passes": "fusion"}


def enclose(fn, *points):
    """``fn`` (a function of pytrees of arrays, returning a pytree of arrays) as a
    function of the same arguments, where an :class:`Interval` argument stands for the
    box of its values and any other argument for its own (point) values; it returns
    ``fn``'s output pytree with an :class:`Interval` at each leaf, an enclosure of its
    range (module docstring). Traced here with arguments shaped like ``points``
    (tracers allowed); the result is jittable and vmappable (compile it with
    :data:`COMPILER_OPTIONS`)."""
    closed, shape = jax.make_jaxpr(fn, return_shape=True)(*points)
    treedef = jax.tree.structure(shape)

    def run(*args):
        flat = []
        for a in args:
            if isinstance(a, Interval):
                flat += [Interval(jnp.asarray(lo), jnp.asarray(hi)) for lo, hi in zip(jax.tree.leaves(a.lo), jax.tree.leaves(a.hi))]
            else:
                flat += [_point(x) for x in jax.tree.leaves(a)]
        return jax.tree.unflatten(treedef, interpret(closed, flat))

    return run
