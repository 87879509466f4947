"""The configuration box (the paper's ``I(q_lb, q_ub)``, eq. 19) as one type, and its
validation.

A box is ``Box(lower, upper)`` everywhere: the results of the searches carry one in
their ``box`` field, and the limits ``I_q`` of a robot or a scenario are its ``lower``
and ``upper`` fields (``.limits`` gives them as a :class:`Box`). Every function that
takes a box accepts a :class:`Box`, a ``(lower, upper)`` pair, or a result that carries
one (anything with a ``box`` attribute) and turns it into a :class:`Box` with
:func:`as_box`.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import numpy as np


class Box(NamedTuple):
    """An axis-aligned box in configuration space (paper chart), a pytree.

    Attributes:
      lower: (3n,) lower corner (the paper's ``q_lb``) [rad, rad, m per segment].
      upper: (3n,) upper corner (``q_ub``).
    """

    lower: Any
    upper: Any


def is_concrete(x) -> bool:
    """Whether ``x`` holds values (not a tracer inside ``jit``/``vmap``/``grad``)."""
    return not isinstance(x, jax.core.Tracer)


def _pair(box, name: str):
    if isinstance(box, Box):
        return box.lower, box.upper
    if hasattr(box, "box"):  # a result (BoxResult, GrowResult, ...)
        return _pair(box.box, name)
    if isinstance(box, (tuple, list)) and len(box) == 2:
        return box[0], box[1]
    raise ValueError(f"{name}: expected a Box, a pair (lower, upper) or a result with a box, "
                     f"got {type(box).__name__}")


def as_box(box, robot=None, name: str = "box") -> Box:
    """Validates ``box`` and returns it as a :class:`Box`.

    Checks (before any computation): shapes (3n,) when ``robot`` is given (else
    equal 1-D shapes), and, for concrete values, finite entries and
    ``lower <= upper``. Values are returned as given (NumPy arrays for concrete
    inputs, tracers unchanged): callers choose their dtype.

    Raises:
      ValueError: naming ``name`` and the offending entry.
    """
    lb, ub = _pair(box, name)
    lb = lb if not is_concrete(lb) or isinstance(lb, (np.ndarray, jax.Array)) else np.asarray(lb, dtype=np.float64)
    ub = ub if not is_concrete(ub) or isinstance(ub, (np.ndarray, jax.Array)) else np.asarray(ub, dtype=np.float64)
    m = 3 * robot.n_segments if robot is not None else np.shape(lb)[0] if np.ndim(lb) == 1 else None
    for field, x in (("lower", lb), ("upper", ub)):
        if m is None or np.shape(x) != (m,):
            want = f"({m},)" if m is not None else "(3n,)"
            raise ValueError(f"{name}: {field} expected shape {want}, got {np.shape(x)}")
    if is_concrete(lb) and is_concrete(ub):
        lo, hi = np.asarray(lb, dtype=np.float64), np.asarray(ub, dtype=np.float64)
        for field, x in (("lower", lo), ("upper", hi)):
            if not np.all(np.isfinite(x)):
                raise ValueError(f"{name}: {field} contains NaN or inf")
        bad = np.nonzero(lo > hi)[0]
        if bad.size:
            i = int(bad[0])
            raise ValueError(f"{name}: lower[{i}] = {lo[i]} is above upper[{i}] = {hi[i]}")
    return Box(lb, ub)


def positive_int(name: str, v, low: int = 1) -> int:
    """``v`` as an int >= ``low`` (not a bool), else a ValueError naming ``name``."""
    if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < low:
        raise ValueError(f"{name}: must be an int >= {low}, got {v!r}")
    return int(v)


def tiled_limits(name: str, value: Any, default: Any, n: int) -> np.ndarray:
    """Configuration limits (3n,) float64 from ``value``: ``None`` (then ``default``),
    3 per-segment values ``[phi, theta, dL]`` tiled to the n segments, or 3n values;
    a ValueError naming ``name`` otherwise."""
    if value is None:
        return np.asarray(default, dtype=np.float64)
    a = np.asarray(value, dtype=np.float64)
    if a.shape == (3,):
        return np.tile(a, n)
    if a.shape != (3 * n,):
        raise ValueError(
            f"{name}: expected 3 per-segment values [phi, theta, dL] or {3 * n} values, got shape {a.shape}"
        )
    return a
