"""Robot parameters: a frozen dataclass registered as a pytree.

Arrays are pytree leaves (so changing a value never recompiles a jitted function);
the actuation kind and the quadrature order are static metadata. The segment count
is the static leading dimension of the per-segment arrays.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from pccjax._src.common.box import Box, tiled_limits
from pccjax._src.model.tendon_routes import Tendons, make_tendons, no_tendons

ACTUATIONS = ("vacuum", "pressure")

_PER_SEGMENT = (
    "rest_length",
    "mass",
    "bend_stiffness",
    "axial_stiffness",
    "bend_damping",
    "axial_damping",
    "delta",
    "force_bound",
    "radius",
)
_ARRAY_FIELDS = _PER_SEGMENT + ("gravity", "lower", "upper")
_DATA_FIELDS = _ARRAY_FIELDS + ("base_rotation", "tendons")
_STATIC_FIELDS = ("actuation", "quad_order")


def is_concrete_data(x: Any) -> bool:
    """Whether ``x`` is array data with values (an array, a number or a sequence, not a
    tracer): the fields a constructor can validate. Anything else (tracers, ``None``,
    other pytree leaves) is taken as given."""
    return not isinstance(x, jax.core.Tracer) and isinstance(
        x, (np.ndarray, jax.Array, list, tuple, float, int, np.floating, np.integer)
    )




@dataclasses.dataclass(frozen=True, eq=False)
class Robot:
    """Parameters of an n-segment PCC soft robot (SI units).

    Attributes:
      rest_length: (n,) rest length L0 of each segment [m], > 0.
      mass: (n,) mass of each segment, spread uniformly along its arc [kg], >= 0.
      bend_stiffness: (n,) bending stiffness k_b [N m / rad], >= 0.
      axial_stiffness: (n,) axial stiffness k_a [N / m], >= 0.
      bend_damping: (n,) bending damping d_b [N m s / rad], >= 0.
      axial_damping: (n,) axial damping d_a [N s / m], >= 0.
      delta: (n,) distance Delta of the chambers from the segment axis [m], > 0.
      force_bound: (n,) bound on each chamber force magnitude |f| [N], > 0;
        ``inf`` means unbounded (the paper's case).
      radius: (n,) radius of the body tube around each segment's arc [m], >= 0;
        0 is the paper's centreline (only used by the ``"body"`` clearance mode of a
        :class:`pccjax.Scenario`).
      gravity: (3,) gravity acceleration in the base frame [m / s^2].
      base_rotation: (3, 3) rotation of the robot's mount: the straight pose runs along
        ``base_rotation @ (0, 0, 1)`` and every position, frame and obstacle is in the
        base frame it defines (``None``: the identity, the paper's upright robot).
      tendons: the robot's :class:`pccjax.Tendons` (``None``: none). A tendon is a
        unilateral actuator beside the chambers (:func:`pccjax.tendon_forces`).
      lower, upper: (3n,) configuration limits I_q, ordered
        ``[phi_1, theta_1, dL_1, phi_2, ...]`` [rad, rad, m]; :attr:`limits` gives
        them as a :class:`pccjax.Box`.
      actuation: ``"vacuum"`` (f <= 0) or ``"pressure"`` (f >= 0); static.
      quad_order: number of Gauss-Legendre nodes per segment for the kinetic
        energy; static.

    The constructor converts array-likes to arrays of JAX's default float dtype
    (float64 when ``jax_enable_x64`` is on) and raises ``ValueError`` naming the
    offending field on bad input. Values that are tracers (inside ``jit``/``grad``)
    are not checked. Pytree operations (``tree.map``, gradients) rebuild the
    dataclass without validation, so a gradient with a negative "mass" is fine.
    """

    rest_length: jax.Array
    mass: jax.Array
    bend_stiffness: jax.Array
    axial_stiffness: jax.Array
    bend_damping: jax.Array
    axial_damping: jax.Array
    delta: jax.Array
    force_bound: jax.Array
    radius: jax.Array
    gravity: jax.Array
    lower: jax.Array
    upper: jax.Array
    actuation: str = "vacuum"
    quad_order: int = 8
    base_rotation: Any = None
    tendons: Any = None

    def __post_init__(self):
        if self.actuation not in ACTUATIONS:
            raise ValueError(
                f"actuation: must be one of {ACTUATIONS}, got {self.actuation!r}"
            )
        if not isinstance(self.quad_order, (int, np.integer)) or self.quad_order < 1:
            raise ValueError(f"quad_order: must be a positive int, got {self.quad_order!r}")
        if self.base_rotation is None:
            object.__setattr__(self, "base_rotation", np.eye(3))
        values = {name: getattr(self, name) for name in _ARRAY_FIELDS + ("base_rotation",)}
        if not all(is_concrete_data(v) for v in values.values()):
            if self.tendons is None:
                object.__setattr__(self, "tendons", no_tendons(int(np.shape(self.rest_length)[0])))
            return  # traced or abstract values: trust the caller
        arrays = {}
        for name, v in values.items():
            a = np.asarray(v, dtype=np.float64)
            arrays[name] = a
        n = arrays["rest_length"].shape[0] if arrays["rest_length"].ndim == 1 else -1
        if n < 1:
            raise ValueError(
                f"rest_length: must have shape (n,) with n >= 1, got {arrays['rest_length'].shape}"
            )
        expected = {name: (n,) for name in _PER_SEGMENT}
        expected.update(gravity=(3,), lower=(3 * n,), upper=(3 * n,), base_rotation=(3, 3))
        for name, a in arrays.items():
            if a.shape != expected[name]:
                raise ValueError(f"{name}: expected shape {expected[name]}, got {a.shape}")
            if np.isnan(a).any():
                raise ValueError(f"{name}: contains NaN")
        for name in _PER_SEGMENT:
            if name != "force_bound" and not np.isfinite(arrays[name]).all():
                raise ValueError(f"{name}: must be finite")
        for name in ("gravity", "base_rotation"):
            if not np.isfinite(arrays[name]).all():
                raise ValueError(f"{name}: must be finite")
        check_rotation("base_rotation", arrays["base_rotation"])
        tendons = self.tendons
        if tendons is None:
            tendons = no_tendons(n)
        elif not isinstance(tendons, Tendons):
            raise ValueError(f"tendons: expected a Tendons (see make_tendons), got {type(tendons).__name__}")
        elif tendons.distance.shape[1] != n:
            raise ValueError(f"tendons: routed over {tendons.distance.shape[1]} segments, the robot has {n}")
        object.__setattr__(self, "tendons", tendons)
        for name in ("rest_length", "delta", "force_bound"):
            if (arrays[name] <= 0).any():
                raise ValueError(f"{name}: must be > 0, got {arrays[name]}")
        for name in ("mass", "radius", "bend_stiffness", "axial_stiffness", "bend_damping", "axial_damping"):
            if (arrays[name] < 0).any():
                raise ValueError(f"{name}: must be >= 0, got {arrays[name]}")
        lo, hi = arrays["lower"], arrays["upper"]
        if (lo > hi).any():
            i = int(np.argmax(lo > hi))
            raise ValueError(f"lower: lower[{i}] = {lo[i]} is above upper[{i}] = {hi[i]}")
        dL_lo = lo[2::3]
        if (arrays["rest_length"] + dL_lo <= 0).any():
            raise ValueError("lower: the length limit dL must keep rest_length + dL > 0")
        dtype = jnp.zeros(()).dtype  # float64 with x64 on, float32 otherwise
        for name, a in arrays.items():
            object.__setattr__(self, name, jnp.asarray(a, dtype=dtype))

    @property
    def n_segments(self) -> int:
        """Number of segments n (static: the leading dimension of ``rest_length``)."""
        return int(jnp.shape(self.rest_length)[0])

    @property
    def limits(self) -> Box:
        """The configuration limits I_q as a :class:`pccjax.Box` (``lower``, ``upper``)."""
        return Box(self.lower, self.upper)

    @property
    def dtype(self):
        """The floating dtype of the parameters (float64 or float32)."""
        return jnp.asarray(self.rest_length).dtype

    def replace(self, **changes) -> "Robot":
        """A copy with some fields changed (validated like the constructor)."""
        return dataclasses.replace(self, **changes)


def _flatten_with_keys(r: Robot):
    children = tuple((jax.tree_util.GetAttrKey(k), getattr(r, k)) for k in _DATA_FIELDS)
    return children, tuple(getattr(r, k) for k in _STATIC_FIELDS)


def _flatten(r: Robot):
    return tuple(getattr(r, k) for k in _DATA_FIELDS), tuple(getattr(r, k) for k in _STATIC_FIELDS)


def _unflatten(aux, children) -> Robot:
    r = object.__new__(Robot)  # no validation: leaves may be gradients, tracers, None, ...
    for k, v in zip(_DATA_FIELDS, children):
        object.__setattr__(r, k, v)
    for k, v in zip(_STATIC_FIELDS, aux):
        object.__setattr__(r, k, v)
    return r


jax.tree_util.register_pytree_with_keys(Robot, _flatten_with_keys, _unflatten, _flatten)


def make_robot(
    n_segments: int = 3,
    *,
    rest_length: float | Any = 1.0,
    mass: float | Any = 0.4,
    bend_stiffness: float | Any = 0.1,
    axial_stiffness: float | Any = 100.0,
    bend_damping: float | Any = 0.0,
    axial_damping: float | Any = 0.0,
    delta: float | Any = 0.2,
    force_bound: float | Any = math.inf,
    radius: float | Any = 0.0,
    gravity: Any = (0.0, 0.0, -9.81),
    lower: Any = (0.0, 0.0, -0.5),
    upper: Any = (2 * math.pi, 2 * math.pi, 0.0),
    actuation: str = "vacuum",
    quad_order: int = 8,
    base_rotation: Any = None,
    tendons: Any = None,
) -> Robot:
    """Builds a :class:`Robot`, broadcasting scalars to every segment.

    Args:
      n_segments: number of segments n.
      rest_length, mass, ...: scalars (shared by all segments) or (n,) arrays.
      lower, upper: the configuration limits I_q: 3 per-segment values
        ``[phi, theta, dL]`` tiled to every segment, or (3n,) [rad, rad, m].
      actuation: ``"vacuum"`` or ``"pressure"``.
      quad_order: Gauss-Legendre nodes per segment for the kinetic energy.
      base_rotation: the mount's rotation: (3, 3), or (3,) an axis-angle vector [rad]
        (its direction the axis, its norm the angle); ``None``: the identity.
      tendons: a :class:`pccjax.Tendons` or a sequence of routes for
        :func:`pccjax.make_tendons`; ``None``: no tendons.
    """
    if not isinstance(n_segments, (int, np.integer)) or n_segments < 1:
        raise ValueError(f"n_segments: must be a positive int, got {n_segments!r}")

    def per_segment(name, v):
        a = np.asarray(v, dtype=np.float64)
        if a.ndim == 0:
            return np.full((n_segments,), float(a))
        if a.shape != (n_segments,):
            raise ValueError(f"{name}: expected a scalar or shape ({n_segments},), got {a.shape}")
        return a

    return Robot(
        rest_length=per_segment("rest_length", rest_length),
        mass=per_segment("mass", mass),
        bend_stiffness=per_segment("bend_stiffness", bend_stiffness),
        axial_stiffness=per_segment("axial_stiffness", axial_stiffness),
        bend_damping=per_segment("bend_damping", bend_damping),
        axial_damping=per_segment("axial_damping", axial_damping),
        delta=per_segment("delta", delta),
        force_bound=per_segment("force_bound", force_bound),
        radius=per_segment("radius", radius),
        gravity=np.asarray(gravity, dtype=np.float64),
        lower=tiled_limits("lower", lower, None, n_segments),
        upper=tiled_limits("upper", upper, None, n_segments),
        actuation=actuation,
        quad_order=quad_order,
        base_rotation=None if base_rotation is None else rotation_from("base_rotation", base_rotation),
        tendons=make_tendons(n_segments, tendons),
    )


def check_rotation(name: str, R: np.ndarray) -> None:
    """Raises ``ValueError`` naming ``name`` unless R (3, 3) is a rotation (orthonormal to
    1e-9, determinant +1)."""
    if R.shape != (3, 3):
        raise ValueError(f"{name}: expected shape (3, 3), got {R.shape}")
    err = float(np.max(np.abs(R.T @ R - np.eye(3))))
    if not err <= 1e-9 or np.linalg.det(R) < 0:
        raise ValueError(f"{name}: must be a rotation matrix (R^T R = I to 1e-9, det R = +1); "
                         f"got |R^T R - I| = {err:.2g}, det R = {np.linalg.det(R):.6g}")


def rotation_from(name: str, value) -> np.ndarray:
    """A rotation matrix (3, 3) from a matrix or an axis-angle vector (3,) [rad] (Rodrigues)."""
    a = np.asarray(value, dtype=np.float64)
    if a.shape == (3,):
        if not np.isfinite(a).all():
            raise ValueError(f"{name}: must be finite, got {a.tolist()}")
        angle = float(np.linalg.norm(a))
        if angle == 0.0:
            return np.eye(3)
        x, y, z = a / angle
        W = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
        return np.eye(3) + math.sin(angle) * W + (1.0 - math.cos(angle)) * (W @ W)
    if a.shape != (3, 3):
        raise ValueError(f"{name}: expected a (3, 3) rotation matrix or a (3,) axis-angle vector, got shape {a.shape}")
    check_rotation(name, a)
    return a


def paper_robot(mass_scale: float = 1.0, length_scale: float = 1.0, **overrides) -> Robot:
    """The robot of the paper's Sec. VII.

    Three segments, each ``L0 = 1 m`` (times ``length_scale``), ``m = 0.4 kg``
    (times ``mass_scale``), bending stiffness 0.1 N m/rad, axial stiffness
    100 N/m, ``Delta = 0.2 m``, vacuum actuation (f <= 0), no damping, limits
    ``phi, theta in [0, 2 pi]``, ``dL in [-0.5, 0] m`` per segment. The dL limit
    scales with ``length_scale`` (with half the rest length, the paper's unscaled
    ``dL = -0.5 m`` would shrink a segment to zero length).
    ``overrides`` are passed to :func:`make_robot` (e.g. ``bend_damping=0.05``).
    """
    if not (np.isfinite(mass_scale) and mass_scale > 0):
        raise ValueError(f"mass_scale: must be > 0, got {mass_scale}")
    if not (np.isfinite(length_scale) and length_scale > 0):
        raise ValueError(f"length_scale: must be > 0, got {length_scale}")
    kwargs = dict(
        rest_length=1.0 * length_scale,
        mass=0.4 * mass_scale,
        bend_stiffness=0.1,
        axial_stiffness=100.0,
        delta=0.2,
        lower=(0.0, 0.0, -0.5 * length_scale),
        upper=(2 * math.pi, 2 * math.pi, 0.0),
        actuation="vacuum",
    )
    kwargs.update(overrides)
    return make_robot(3, **kwargs)
