"""Tendon routes: where each tendon of a robot runs (a pytree held by :class:`pccjax.Robot`).

A tendon runs from the base through segments 1..j (``anchor = j``, where it is fixed,
at the end of segment j), at a fixed angle in the body frame's cross-section and at a
distance from the axis that varies linearly along each segment it crosses. The forces
it produces are in :mod:`pccjax._src.actuation.tendons`; the robot-file keys are in
``docs/tendons.md``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np

ROUTE_KEYS = ("anchor", "angle", "distance", "tension_bound")
"""The keys of one route given to :func:`make_tendons` (and of a ``[[robot.tendons]]`` table)."""


@dataclasses.dataclass(frozen=True, eq=False)
class Tendons:
    """The m tendons of an n-segment robot.

    Attributes:
      angle: (m,) angle of each tendon in the cross-section, from the body frame's x axis
        towards its y axis [rad]. The body frame's x and y axes are the base frame's in
        the straight pose (before ``Robot.base_rotation``) and are carried along the
        backbone without twist.
      distance: (m, n, 2) distance of the tendon from the axis at the start and at the
        end of each segment [m], >= 0, linear in arc length in between; entries of the
        segments beyond the anchor are 0 and unused.
      tension_bound: (m,) upper bound on each tension [N], > 0 (``inf``: unbounded).
      anchor: static tuple of m ints, the last segment each tendon crosses (1..n).

    A tendon pulls: its tension is >= 0. Build one with :func:`make_tendons`.
    """

    angle: jax.Array
    distance: jax.Array
    tension_bound: jax.Array
    anchor: tuple = ()

    def __post_init__(self):
        if not isinstance(self.anchor, tuple):
            raise ValueError(f"anchor: expected a tuple of ints, got {self.anchor!r}")
        values = (self.angle, self.distance, self.tension_bound)
        if any(isinstance(v, jax.core.Tracer) or v is None for v in values):
            return
        if not all(isinstance(v, (np.ndarray, jax.Array, list, tuple, float, int)) for v in values):
            return  # abstract leaves (e.g. jax.ShapeDtypeStruct): trust the caller
        angle = np.asarray(self.angle, np.float64)
        distance = np.asarray(self.distance, np.float64)
        bound = np.asarray(self.tension_bound, np.float64)
        m = len(self.anchor)
        if angle.shape != (m,) or bound.shape != (m,) or distance.ndim != 3 or distance.shape[0] != m \
                or distance.shape[2] != 2:
            raise ValueError(
                f"tendons: expected angle ({m},), distance ({m}, n, 2) and tension_bound ({m},), got "
                f"{angle.shape}, {distance.shape} and {bound.shape}"
            )
        n = distance.shape[1]
        for j, a in enumerate(self.anchor):
            if isinstance(a, bool) or not isinstance(a, (int, np.integer)) or not 1 <= a <= n:
                raise ValueError(f"tendons[{j}].anchor: must be a segment number in 1..{n}, got {a!r}")
        if not np.isfinite(angle).all():
            raise ValueError("tendons.angle: must be finite")
        if not np.isfinite(distance).all() or (distance < 0).any():
            raise ValueError(f"tendons.distance: must be finite and >= 0 [m], got {distance.tolist()}")
        if np.isnan(bound).any() or (bound <= 0).any():
            raise ValueError(f"tendons.tension_bound: must be > 0 [N] (inf: unbounded), got {bound.tolist()}")
        dtype = jnp.zeros(()).dtype
        object.__setattr__(self, "angle", jnp.asarray(angle, dtype))
        object.__setattr__(self, "distance", jnp.asarray(distance * self.crossed(n)[..., None], dtype))
        object.__setattr__(self, "tension_bound", jnp.asarray(bound, dtype))
        object.__setattr__(self, "anchor", tuple(int(a) for a in self.anchor))

    @property
    def count(self) -> int:
        """Number of tendons m."""
        return len(self.anchor)

    def crossed(self, n: int) -> np.ndarray:
        """(m, n) bool (static): tendon j crosses segment i (``i < anchor[j]``)."""
        return np.arange(n)[None, :] < np.asarray(self.anchor, dtype=int).reshape(-1, 1)


def _flatten(t: Tendons):
    return (t.angle, t.distance, t.tension_bound), (t.anchor,)


def _flatten_with_keys(t: Tendons):
    keys = ("angle", "distance", "tension_bound")
    return tuple((jax.tree_util.GetAttrKey(k), getattr(t, k)) for k in keys), (t.anchor,)


def _unflatten(aux, children) -> Tendons:
    t = object.__new__(Tendons)
    for k, v in zip(("angle", "distance", "tension_bound"), children):
        object.__setattr__(t, k, v)
    object.__setattr__(t, "anchor", aux[0])
    return t


jax.tree_util.register_pytree_with_keys(Tendons, _flatten_with_keys, _unflatten, _flatten)


def no_tendons(n_segments: int) -> Tendons:
    """The empty set of tendons of an n-segment robot (m = 0)."""
    return Tendons(np.zeros((0,)), np.zeros((0, n_segments, 2)), np.zeros((0,)), ())


def make_tendons(n_segments: int, routes: Sequence[Mapping[str, Any]] | Tendons | None) -> Tendons:
    """Tendons from routes, one mapping per tendon with the keys:

    - ``anchor`` (int, 1..n): the last segment the tendon crosses (it is fixed at its end);
    - ``angle`` [rad]: its angle in the cross-section (from the body x axis towards y);
    - ``distance`` [m], >= 0: a number (the same all along), ``anchor`` numbers (one per
      segment crossed, constant along it), or ``anchor`` pairs ``[start, end]`` (linear
      along each segment);
    - ``tension_bound`` [N], optional (default ``inf``).

    Raises:
      ValueError: naming the route and the key (``tendons[j].distance: ...``).
    """
    if routes is None:
        return no_tendons(n_segments)
    if isinstance(routes, Tendons):
        if routes.distance.shape[1] != n_segments:
            raise ValueError(f"tendons: routed over {routes.distance.shape[1]} segments, the robot has {n_segments}")
        return routes
    if isinstance(routes, Mapping) or not isinstance(routes, Sequence):
        raise ValueError(f"tendons: expected a sequence of routes (mappings), got {type(routes).__name__}")
    angles, distances, bounds, anchors = [], [], [], []
    for j, route in enumerate(routes):
        name = f"tendons[{j}]"
        if not isinstance(route, Mapping):
            raise ValueError(f"{name}: expected a mapping with keys {ROUTE_KEYS}, got {type(route).__name__}")
        unknown = sorted(set(route) - set(ROUTE_KEYS))
        if unknown:
            raise ValueError(f"{name}: unknown key(s) {unknown}; allowed: {list(ROUTE_KEYS)}")
        for key in ("anchor", "angle", "distance"):
            if key not in route:
                raise ValueError(f"{name}: missing key {key!r}")
        anchor = route["anchor"]
        if isinstance(anchor, bool) or not isinstance(anchor, (int, np.integer)) or not 1 <= anchor <= n_segments:
            raise ValueError(f"{name}.anchor: must be a segment number in 1..{n_segments}, got {anchor!r}")
        angle = _number(f"{name}.angle", route["angle"])
        if not math.isfinite(angle):
            raise ValueError(f"{name}.angle: must be finite, got {angle}")
        d = _distance(f"{name}.distance", route["distance"], int(anchor))
        full = np.zeros((n_segments, 2))
        full[:anchor] = d
        bound = _number(f"{name}.tension_bound", route.get("tension_bound", math.inf))
        if not bound > 0:
            raise ValueError(f"{name}.tension_bound: must be > 0 [N] (inf: unbounded), got {bound}")
        angles.append(angle)
        distances.append(full)
        bounds.append(bound)
        anchors.append(int(anchor))
    return Tendons(np.asarray(angles, np.float64).reshape(-1), np.asarray(distances, np.float64).reshape(-1, n_segments, 2),
                   np.asarray(bounds, np.float64).reshape(-1), tuple(anchors))


def _number(name: str, v) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name}: expected a number, got {v!r}")
    x = float(v)
    if math.isnan(x):
        raise ValueError(f"{name}: is NaN")
    return x


def _distance(name: str, v, anchor: int) -> np.ndarray:
    """(anchor, 2) start and end distances of the segments crossed."""
    try:
        a = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a number, {anchor} numbers or {anchor} [start, end] pairs, got {v!r}") from None
    if a.ndim == 0:
        a = np.full((anchor, 2), float(a))
    elif a.shape == (anchor,):
        a = np.repeat(a[:, None], 2, axis=1)
    elif a.shape != (anchor, 2):
        raise ValueError(f"{name}: expected a number, {anchor} numbers or {anchor} [start, end] pairs "
                         f"(one per segment crossed), got shape {a.shape}")
    if not np.isfinite(a).all() or (a < 0).any():
        raise ValueError(f"{name}: must be finite and >= 0 [m], got {a.tolist()}")
    return a
