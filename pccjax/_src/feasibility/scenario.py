"""Scenarios for the feasible-box search (paper Sec. VI-A, eq. 19; docs/feasibility.md §1).

A :class:`Scenario` holds the environment and task of problem (19):

- axis-aligned obstacle boxes and obstacle spheres ``O`` (base frame, metres) that no
  check point ``h_c(q)`` (middle and end of every segment) may enter;
- tip target boxes ``T_i``: every accepted box of configurations must contain, for each
  target, at least one sampled configuration whose tip lies in it (Alg. 2 lines 8-10);
- target configurations that the box must contain (e.g. the straight robot; a target
  of measure zero such as the paper's ``{theta_i = 0}`` is never hit by random samples,
  docs/feasibility.md §1);
- the configuration limits ``I_q = I(lower, upper)`` (default: the robot's).

It is a frozen dataclass registered as a pytree (like :class:`pccjax.Robot`): the arrays
are leaves, so changing an obstacle never recompiles a jitted function; the counts of
obstacles, spheres, targets and target configurations are static array shapes, and
each may be zero.

:func:`make_scenario` builds one from Python values, :func:`load_scenario` from a TOML
file (stdlib ``tomllib``); both validate and raise ``ValueError`` naming the key and
the reason (and the file).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from pccjax._src.common.box import Box, tiled_limits
from pccjax._src.model.robot import Robot, is_concrete_data


_FIELDS = (
    "obstacles",
    "sphere_centers",
    "sphere_radii",
    "targets",
    "target_configurations",
    "lower",
    "upper",
)
_LEAVES = _FIELDS + ("singular_force",)  # the pytree's arrays
_STATIC = ("clearance", "body_points")

CLEARANCE_MODES = ("points", "body")
"""Clearance modes of a :class:`Scenario`: ``"points"`` keeps the paper's check points
``h_c`` (middle and end of every segment) out of the obstacles; ``"body"`` keeps the
whole body, a tube of radius ``robot.radius`` around every arc, out of them (the
certified bound of :func:`pccjax._src.feasibility.margins.body_clearance`)."""

SINGULAR_FORCE = 1.0e4
"""Default safety force [N] of the singular band: with an unbounded chamber force
(``force_bound = inf``), a configuration whose steady state needs more than this in
some chamber (near theta = pi, 2 pi the need grows like 1 / |sin theta|) is
infeasible. 10 kN is atmospheric pressure on 0.1 m^2, beyond any chamber of the
paper's robot (which needs about 7 N for its Fig. 6 box)."""


@dataclasses.dataclass(frozen=True, eq=False)
class Scenario:
    """Obstacles, targets and limits of the feasible-box problem (eq. 19).

    Attributes:
      obstacles: (n_obs, 2, 3) axis-aligned boxes, ``[:, 0]`` the min corner and
        ``[:, 1]`` the max corner, base frame [m].
      sphere_centers: (n_sph, 3) centres of obstacle spheres [m].
      sphere_radii: (n_sph,) their radii [m], >= 0.
      targets: (n_t, 2, 3) tip target boxes (min, max corners) [m].
      target_configurations: (n_tc, 3n) configurations (paper chart) that an
        accepted box must contain.
      lower, upper: (3n,) the configuration limits I_q, ordered
        ``[phi_1, theta_1, dL_1, ...]`` [rad, rad, m]; :attr:`limits` gives them as a
        :class:`pccjax.Box`.
      clearance: ``"points"`` (default, the paper's check points) or ``"body"``
        (the whole tube of radius ``robot.radius`` around every arc, certified with
        ``body_points`` backbone points per segment); static.
      body_points: backbone points per segment in ``"body"`` mode, >= 2 (default
        16); the bound is exact to half their spacing; static.
      singular_force: () safety force [N] > 0 of the singular band for segments with
        an unbounded chamber force (default :data:`SINGULAR_FORCE`); an array leaf,
        so changing it does not recompile.

    The constructor converts array-likes to JAX arrays of the default float dtype and
    validates concrete values (shapes, NaN, min > max, negative radii, lower > upper,
    target configurations outside the limits), raising ``ValueError`` naming the
    field. Traced values are not checked.
    """

    obstacles: jax.Array
    sphere_centers: jax.Array
    sphere_radii: jax.Array
    targets: jax.Array
    target_configurations: jax.Array
    lower: jax.Array
    upper: jax.Array
    clearance: str = "points"
    body_points: int = 16
    singular_force: jax.Array = SINGULAR_FORCE

    def __post_init__(self):
        _check_static(self.clearance, self.body_points)
        object.__setattr__(self, "body_points", int(self.body_points))  # hashable, static
        if is_concrete_data(self.singular_force):
            F = np.asarray(self.singular_force, dtype=np.float64)
            if F.shape != () or not (np.isfinite(F) and F > 0):
                raise ValueError(f"singular_force: must be a finite number > 0 [N], got {self.singular_force!r}")
            object.__setattr__(self, "singular_force", jnp.asarray(F, dtype=jnp.zeros(()).dtype))
        values = {name: getattr(self, name) for name in _FIELDS}
        if not all(is_concrete_data(v) for v in values.values()):
            return  # traced or abstract values: trust the caller
        a = {name: np.asarray(v, dtype=np.float64) for name, v in values.items()}
        lo = a["lower"]
        if lo.ndim != 1 or lo.shape[0] < 3 or lo.shape[0] % 3:
            raise ValueError(f"lower: expected shape (3n,) with n >= 1, got {lo.shape}")
        m = lo.shape[0]
        expected = {
            "upper": (m,),
            "obstacles": (None, 2, 3),
            "sphere_centers": (None, 3),
            "sphere_radii": (None,),
            "targets": (None, 2, 3),
            "target_configurations": (None, m),
        }
        for name, shape in expected.items():
            x = a[name]
            if x.size == 0 and x.ndim < len(shape):  # e.g. [] for "none"
                x = a[name] = np.zeros((0,) + tuple(s for s in shape[1:]), dtype=np.float64)
            if x.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, x.shape)):
                want = "(" + ", ".join("k" if s is None else str(s) for s in shape) + ")"
                raise ValueError(f"{name}: expected shape {want}, got {x.shape}")
        if a["sphere_radii"].shape[0] != a["sphere_centers"].shape[0]:
            raise ValueError(
                f"sphere_radii: {a['sphere_radii'].shape[0]} radii for "
                f"{a['sphere_centers'].shape[0]} sphere centres"
            )
        for name, x in a.items():
            if np.isnan(x).any():
                raise ValueError(f"{name}: contains NaN")
        for name in ("obstacles", "sphere_centers", "sphere_radii", "targets", "target_configurations"):
            if not np.isfinite(a[name]).all():
                raise ValueError(f"{name}: must be finite")
        for name in ("obstacles", "targets"):
            x = a[name]
            bad = x[:, 0] > x[:, 1]
            if bad.any():
                k, j = np.argwhere(bad)[0]
                raise ValueError(
                    f"{name}: box {k} has min[{j}] = {x[k, 0, j]} > max[{j}] = {x[k, 1, j]}"
                )
        if (a["sphere_radii"] < 0).any():
            raise ValueError(f"sphere_radii: must be >= 0, got {a['sphere_radii']}")
        hi = a["upper"]
        if (lo > hi).any():
            i = int(np.argmax(lo > hi))
            raise ValueError(f"lower: lower[{i}] = {lo[i]} is above upper[{i}] = {hi[i]}")
        qt = a["target_configurations"]
        outside = (qt < lo) | (qt > hi)
        if outside.any():
            k, i = np.argwhere(outside)[0]
            raise ValueError(
                f"target_configurations: configuration {k} has q[{i}] = {qt[k, i]} outside "
                f"the limits [{lo[i]}, {hi[i]}] (no box inside the limits can contain it)"
            )
        dtype = jnp.zeros(()).dtype
        for name, x in a.items():
            object.__setattr__(self, name, jnp.asarray(x, dtype=dtype))

    @property
    def n_obstacles(self) -> int:
        """Number of obstacle boxes (static)."""
        return int(jnp.shape(self.obstacles)[0])

    @property
    def n_spheres(self) -> int:
        """Number of obstacle spheres (static)."""
        return int(jnp.shape(self.sphere_radii)[0])

    @property
    def n_targets(self) -> int:
        """Number of tip target boxes (static)."""
        return int(jnp.shape(self.targets)[0])

    @property
    def n_target_configurations(self) -> int:
        """Number of target configurations (static)."""
        return int(jnp.shape(self.target_configurations)[0])

    @property
    def limits(self) -> Box:
        """The configuration limits I_q as a :class:`pccjax.Box` (``lower``, ``upper``)."""
        return Box(self.lower, self.upper)

    def replace(self, **changes) -> "Scenario":
        """A copy with some fields changed (validated like the constructor)."""
        return dataclasses.replace(self, **changes)

    def astype(self, dtype) -> "Scenario":
        """A copy with every array cast to ``dtype`` (e.g. float32), not validated."""
        return jax.tree.map(lambda x: jnp.asarray(x, dtype=dtype), self)


def _check_static(clearance, body_points):
    if clearance not in CLEARANCE_MODES:
        raise ValueError(f"clearance: must be one of {CLEARANCE_MODES}, got {clearance!r}")
    if isinstance(body_points, bool) or not isinstance(body_points, (int, np.integer)) or body_points < 2:
        raise ValueError(f"body_points: must be an int >= 2, got {body_points!r}")


def bucket_size(n: int) -> int:
    """Padded count of obstacles, spheres or targets: the next power of two >= max(n, 1)."""
    return 1 if n <= 1 else 1 << (n - 1).bit_length()


MIN_TARGETS = 4  # target boxes are cheap to evaluate: 0 to 4 share one kernel


def padded_for_evaluation(scenario: Scenario) -> Scenario:
    """The scenario with obstacle, sphere and target counts padded to
    :func:`bucket_size` (targets: at least :data:`MIN_TARGETS`) by inert entries, so
    that scenarios of similar size share one compiled kernel; verdicts and margins
    of the real entries are unchanged.

    Padding: obstacle boxes from +inf to -inf (empty: at +inf distance, see
    :func:`pccjax.box_signed_distance`), spheres of radius -inf at the origin (at
    +inf), target boxes from -inf to +inf (always reached). The real entries come
    first; the padded ones follow them in each field. The target configurations,
    which no evaluation kernel reads (they are checked on the host against a box's
    bounds), are dropped (shape (0, 3n)), so that scenarios with and without them
    share the kernels too. Not validated (the padding would not pass the
    constructor's checks). Idempotent.
    """
    # NumPy for concrete scenarios: eager jnp ops here compiled ~10 tiny executables
    # on every first call of find_feasible_box / check_inclusion
    concrete = not any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves(scenario))
    xp = np if concrete else jnp
    dtype = np.dtype(jax.dtypes.canonicalize_dtype(np.asarray(scenario.lower).dtype if concrete else scenario.lower.dtype))
    inf = xp.asarray(np.inf, dtype)

    def pad(x, k, fill):
        x = xp.asarray(x)
        extra = k - x.shape[0]
        if extra == 0:
            return x
        return xp.concatenate([x, xp.broadcast_to(fill, (extra,) + x.shape[1:]).astype(dtype)])

    never = xp.stack([xp.full((3,), inf), xp.full((3,), -inf)])
    always = xp.stack([xp.full((3,), -inf), xp.full((3,), inf)])
    fields = dict(
        obstacles=pad(scenario.obstacles, bucket_size(scenario.n_obstacles), never),
        sphere_centers=pad(scenario.sphere_centers, bucket_size(scenario.n_spheres), xp.zeros((3,), dtype)),
        sphere_radii=pad(scenario.sphere_radii, bucket_size(scenario.n_spheres), -inf),
        targets=pad(scenario.targets, max(MIN_TARGETS, bucket_size(scenario.n_targets)), always),
        target_configurations=xp.zeros((0,) + tuple(np.shape(scenario.target_configurations))[1:], dtype),
    )
    leaves = [fields.get(name, getattr(scenario, name)) for name in _LEAVES]
    return jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(scenario), leaves)


def unpadded(scenario: Scenario, clearance, target):
    """The entries of the real obstacles, spheres and targets in per-entry results
    computed on :func:`padded_for_evaluation` ``(scenario)``: ``clearance`` (obstacle
    boxes then spheres on the leading axis) and ``target`` (target boxes)."""
    n_obs, n_sph = scenario.n_obstacles, scenario.n_spheres
    b_obs = bucket_size(n_obs)
    if not any(isinstance(x, jax.core.Tracer) for x in (clearance, target)):
        # on the host: eager slices of these shapes would compile per scenario size
        c, t = np.asarray(clearance), np.asarray(target)
        # (device_put, not jnp.asarray: that stages a NumPy array through an executable per shape)
        return jax.device_put(np.concatenate([c[:n_obs], c[b_obs:b_obs + n_sph]], axis=0)), jax.device_put(
            t[: scenario.n_targets])
    clearance = jnp.concatenate([clearance[:n_obs], clearance[b_obs:b_obs + n_sph]], axis=0)
    return clearance, target[: scenario.n_targets]


def _flatten_with_keys(s: Scenario):
    return tuple((jax.tree_util.GetAttrKey(k), getattr(s, k)) for k in _LEAVES), tuple(getattr(s, k) for k in _STATIC)


def _flatten(s: Scenario):
    return tuple(getattr(s, k) for k in _LEAVES), tuple(getattr(s, k) for k in _STATIC)


def _unflatten(aux, children) -> Scenario:
    s = object.__new__(Scenario)  # no validation: leaves may be tracers, gradients, None
    for k, v in zip(_LEAVES, children):
        object.__setattr__(s, k, v)
    for k, v in zip(_STATIC, aux):
        object.__setattr__(s, k, v)
    return s


jax.tree_util.register_pytree_with_keys(Scenario, _flatten_with_keys, _unflatten, _flatten)


def _boxes(name: str, boxes: Any) -> np.ndarray:
    """Sequence of (min, max) pairs or an (k, 2, 3) array -> (k, 2, 3)."""
    if boxes is None:
        return np.zeros((0, 2, 3))
    try:
        a = np.asarray(boxes, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{name}: expected (min, max) pairs of 3-vectors: {e}") from None
    if a.size == 0:
        return np.zeros((0, 2, 3))
    if a.shape[1:] != (2, 3) or a.ndim != 3:
        raise ValueError(f"{name}: expected shape (k, 2, 3) (min, max corners), got {a.shape}")
    return a


def make_scenario(
    robot: Robot,
    *,
    obstacles: Any = None,
    spheres: Sequence[tuple[Any, float]] | None = None,
    targets: Any = None,
    target_configurations: Any = None,
    lower: Any = None,
    upper: Any = None,
    clearance: str = "points",
    body_points: int = 16,
    singular_force: float = SINGULAR_FORCE,
) -> Scenario:
    """Builds a :class:`Scenario` for ``robot``.

    Args:
      robot: the robot (gives the segment count n and the default limits).
      obstacles: obstacle boxes as a sequence of ``(min, max)`` 3-vector pairs or a
        (n_obs, 2, 3) array [m]; ``None`` for none.
      spheres: obstacle spheres as a sequence of ``(center (3,), radius)`` [m].
      targets: tip target boxes, like ``obstacles``.
      target_configurations: (n_tc, 3n) (or one (3n,)) configurations the box must
        contain.
      lower, upper: the limits I_q: ``None`` (the robot's ``lower``/``upper``),
        3 per-segment values ``[phi, theta, dL]`` tiled to every segment, or (3n,).
      clearance, body_points, singular_force: the clearance mode, backbone points
        per segment of the ``"body"`` mode and the singular band's safety force [N]
        (see :class:`Scenario`).

    Returns:
      The validated scenario; ``ValueError`` on bad input.
    """
    n = robot.n_segments
    obs = _boxes("obstacles", obstacles)
    tgt = _boxes("targets", targets)
    if spheres is None or len(spheres) == 0:
        centers, radii = np.zeros((0, 3)), np.zeros((0,))
    else:
        try:
            centers = np.stack([np.asarray(c, dtype=np.float64) for c, _ in spheres])
            radii = np.asarray([float(r) for _, r in spheres])
        except (TypeError, ValueError) as e:
            raise ValueError(f"spheres: expected a sequence of (center, radius): {e}") from None
        if centers.shape[1:] != (3,):
            raise ValueError(f"spheres: each center must have 3 coordinates, got {centers.shape[1:]}")
    if target_configurations is None:
        qt = np.zeros((0, 3 * n))
    else:
        qt = np.asarray(target_configurations, dtype=np.float64)
        if qt.ndim == 1 and qt.shape[0] == 3 * n:
            qt = qt[None]
        if qt.size == 0:
            qt = np.zeros((0, 3 * n))
        if qt.ndim != 2 or qt.shape[1] != 3 * n:
            raise ValueError(f"target_configurations: expected shape (k, {3 * n}), got {qt.shape}")
    lo = tiled_limits("lower", lower, np.asarray(robot.lower), n)
    hi = tiled_limits("upper", upper, np.asarray(robot.upper), n)
    return Scenario(
        obstacles=obs,
        sphere_centers=centers,
        sphere_radii=radii,
        targets=tgt,
        target_configurations=qt,
        lower=lo,
        upper=hi,
        clearance=clearance,
        body_points=body_points,
        singular_force=singular_force,
    )


# ---------------------------------------------------------------------------------------
# TOML files
# ---------------------------------------------------------------------------------------

