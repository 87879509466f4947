"""The configuration box ``I(q_lb, q_ub)`` (paper eq. 19) as one type, and its validation.

Every function that takes a box accepts a :class:`Box`, a ``(q_lb, q_ub)`` pair, or
a result that carries one (``BoxResult``, ``GrowResult``: anything with ``q_lb`` and
``q_ub`` attributes) and turns it into a :class:`Box` with :func:`as_box`.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import numpy as np


class Box(NamedTuple):
    """An axis-aligned box in configuration space (paper chart), a pytree.

    Attributes:
      lower: (3n,) lower corner ``q_lb`` [rad, rad, m per segment].
      upper: (3n,) upper corner ``q_ub``.
    """

    lower: Any
    upper: Any

    @property
    def q_lb(self):
        return self.lower

    @property
    def q_ub(self):
        return self.upper


def is_concrete(x) -> bool:
    """Whether ``x`` holds values (not a tracer inside ``jit``/``vmap``/``grad``)."""
    return not isinstance(x, jax.core.Tracer)


def _pair(box, name: str):
    if isinstance(box, Box):
        return box.lower, box.upper
    if hasattr(box, "q_lb") and hasattr(box, "q_ub"):
        return box.q_lb, box.q_ub
    if isinstance(box, (tuple, list)) and len(box) == 2:
        return box[0], box[1]
    raise ValueError(f"{name}: expected a Box, a pair (q_lb, q_ub) or a result with q_lb/q_ub, "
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
    for field, x in (("q_lb", lb), ("q_ub", ub)):
        if m is None or np.shape(x) != (m,):
            want = f"({m},)" if m is not None else "(3n,)"
            raise ValueError(f"{name}: {field} expected shape {want}, got {np.shape(x)}")
    if is_concrete(lb) and is_concrete(ub):
        lo, hi = np.asarray(lb, dtype=np.float64), np.asarray(ub, dtype=np.float64)
        for field, x in (("q_lb", lo), ("q_ub", hi)):
            if not np.all(np.isfinite(x)):
                raise ValueError(f"{name}: {field} contains NaN or inf")
        bad = np.nonzero(lo > hi)[0]
        if bad.size:
            i = int(bad[0])
            raise ValueError(f"{name}: q_lb[{i}] = {lo[i]} is above q_ub[{i}] = {hi[i]}")
    return Box(lb, ub)


def positive_int(name: str, v, low: int = 1) -> int:
    """``v`` as an int >= ``low`` (not a bool), else a ValueError naming ``name``."""
    if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < low:
        raise ValueError(f"{name}: must be an int >= {low}, got {v!r}")
    return int(v)
