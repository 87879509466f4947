"""Identification from static equilibria: actuator forces and measured marker positions
(motion capture of a robot held still), fitted by Levenberg-Marquardt through
:func:`pccjax.static_equilibrium` (implicit derivatives) and :func:`pccjax.body_points`.

The parameters are scale factors on a starting robot's values, fitted in log space: a
robot built from its geometry (second moment and area of the cross-section along each
segment, ``docs/tendons.md``) and a nominal material has ``bend_stiffness = E int I ds /
L0^2`` and ``axial_stiffness = E / int ds / A``, so one factor on both is a fitted
Young's modulus, and one on the masses a fitted density.
"""

from __future__ import annotations

import functools
import math
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pccjax._src.common.options import options_or_default
from pccjax._src.common.status import Status
from pccjax._src.control.equilibrium import EquilibriumOptions, check_actuators, check_equilibrium_options
from pccjax._src.control.equilibrium import static_equilibrium
from pccjax._src.identification.solvers import levenberg_marquardt
from pccjax._src.model.kinematics import body_points
from pccjax._src.model.robot import Robot

STATIC_PARAMETERS = {
    "modulus": ("bend_stiffness", "axial_stiffness"),
    "bend_stiffness": ("bend_stiffness",),
    "axial_stiffness": ("axial_stiffness",),
    "density": ("mass",),
}
"""The factors :func:`fit_static` can fit, and the robot fields each one scales."""


class StaticData(NamedTuple):
    """Static equilibria with markers.

    Attributes:
      forces: (R, 4n + m) actuator vector of each record (:func:`pccjax.actuator_vector`).
      s: (M,) arc length of each marker from the base [m].
      offsets: (M, 3) offset of each marker in the body frame [m].
      markers: (R, M, 3) measured positions in the base frame [m].
    """

    forces: np.ndarray
    s: np.ndarray
    offsets: np.ndarray
    markers: np.ndarray


class StaticFitOptions(NamedTuple):
    """Settings of :func:`fit_static`.

    Attributes:
      steps: Levenberg-Marquardt steps at most.
      gtol: stop when the largest gradient entry of ``|r|^2 / 2`` is below it [m^2].
      xtol: stop when the largest log-parameter step is below it.
      equilibrium: the :class:`pccjax.EquilibriumOptions` of every equilibrium.
    """

    steps: int = 60
    gtol: float = 1e-14
    xtol: float = 1e-10
    equilibrium: EquilibriumOptions = EquilibriumOptions()


class StaticFit(NamedTuple):
    """The result of :func:`fit_static`.

    Attributes:
      robot: the fitted robot.
      factors: name -> fitted factor(s) on the start robot's values ((1,) or (n,)).
      rel_std: name -> relative standard deviation of each factor (from the Gauss-Newton
        covariance ``s^2 (J^T J)^-1`` of the log-factors, ``s^2`` the residual variance);
        ``nan`` where the data do not determine it (a singular ``J^T J``).
      predicted: (R, M, 3) the fitted model's markers [m].
      rms_before, rms_after: (M,) per-marker RMS position error over the records [m].
      status: ``Status.CONVERGED`` or ``Status.NOT_CONVERGED`` (the solver, and every
        equilibrium, converged).
      message: how the solver stopped.
      evaluations: residual-and-Jacobian evaluations.
      seconds: wall time, compile included [s].
    """

    robot: Robot
    factors: dict
    rel_std: dict
    predicted: np.ndarray
    rms_before: np.ndarray
    rms_after: np.ndarray
    status: Status
    message: str
    evaluations: int
    seconds: float


def check_static_data(robot: Robot, data: StaticData) -> StaticData:
    """Shapes and finiteness of :class:`StaticData` (ValueError naming the field)."""
    if not isinstance(data, StaticData):
        raise ValueError(f"data: expected a pccjax.identification.StaticData, got {type(data).__name__}")
    forces = np.asarray(data.forces, np.float64)
    s, off, markers = (np.asarray(x, np.float64) for x in (data.s, data.offsets, data.markers))
    if forces.ndim != 2 or forces.shape[0] < 1:
        raise ValueError(f"data.forces: expected shape (R, {4 * robot.n_segments + robot.tendons.count}), got {forces.shape}")
    for i, f in enumerate(forces):
        check_actuators(robot, f, f"data.forces[{i}]")
    R = forces.shape[0]
    if s.ndim != 1 or s.shape[0] < 1:
        raise ValueError(f"data.s: expected shape (M,), got {s.shape}")
    M = s.shape[0]
    for name, a, shape in (("offsets", off, (M, 3)), ("markers", markers, (R, M, 3))):
        if a.shape != shape:
            raise ValueError(f"data.{name}: expected shape {shape}, got {a.shape}")
        if not np.isfinite(a).all():
            raise ValueError(f"data.{name}: contains NaN or inf")
    total = float(np.sum(np.asarray(robot.rest_length)))
    if not np.isfinite(s).all() or (s < 0).any() or (s > total * (1 + 1e-12)).any():
        raise ValueError(f"data.s: arc lengths must be in [0, {total:.6g}] m, got {s.tolist()}")
    return StaticData(forces, s, off, markers)


def _selection(robot: Robot, params, per_segment):
    params = (params,) if isinstance(params, str) else tuple(params)
    per_segment = (per_segment,) if isinstance(per_segment, str) else tuple(per_segment)
    if not params:
        raise ValueError("params: select at least one factor")
    for p in params:
        if p not in STATIC_PARAMETERS:
            raise ValueError(f"params: unknown factor {p!r}; choose from {tuple(STATIC_PARAMETERS)}")
    if len(set(params)) != len(params):
        raise ValueError(f"params: duplicated names in {params}")
    for p in per_segment:
        if p not in params:
            raise ValueError(f"per_segment: {p!r} is not among params {params}")
    fields = [f for p in params for f in STATIC_PARAMETERS[p]]
    if len(set(fields)) != len(fields):
        raise ValueError(f"params: {params} scale a field twice (modulus already scales both stiffnesses)")
    for f in fields:
        if not (np.asarray(getattr(robot, f)) > 0).all():
            raise ValueError(f"robot.{f}: a fitted factor needs a start value > 0, got {np.asarray(getattr(robot, f))}")
    sizes = tuple(robot.n_segments if p in per_segment else 1 for p in params)
    return params, sizes


def scaled_robot(robot: Robot, params, sizes, theta) -> Robot:
    """The robot with its fields scaled by ``exp(theta)`` (log-factors in ``params`` order)."""
    changes, i = {}, 0
    for p, size in zip(params, sizes):
        factor = jnp.exp(theta[i : i + size])
        i += size
        for field in STATIC_PARAMETERS[p]:
            changes[field] = getattr(robot, field) * factor
    return robot.replace(**changes)


@functools.partial(jax.jit, static_argnames=("params", "sizes", "options"))
def _evaluate(robot: Robot, data: StaticData, theta, *, params, sizes, options: EquilibriumOptions):
    """``(r, J, pts, status)`` at the log-factors ``theta``: the residual (R M 3,), its
    Jacobian (R M 3, P), the markers (R, M, 3) and the equilibria's status codes (R,).
    Jitted once per robot structure, data shapes and selection (a second fit of the same
    shapes does not recompile)."""

    def residual(theta):
        r_ = scaled_robot(robot, params, sizes, theta)

        def one(u):
            e = static_equilibrium(r_, u, options=options)
            return body_points(r_, e.q, data.s, data.offsets), e.status

        pts, status = jax.vmap(one)(data.forces)
        r = (pts - data.markers).reshape(-1)
        return r, (r, pts, status)

    J, (r, pts, status) = jax.jacfwd(residual, has_aux=True)(theta)  # one pass: values and Jacobian
    return r, J, pts, status


def fit_static(robot: Robot, data: StaticData, params=("modulus", "density"), per_segment=(), *,
               options: StaticFitOptions | None = None) -> StaticFit:
    """Fits factors on ``robot``'s parameters to static equilibria with markers.

    Minimizes the sum over records and markers of the squared distance between the
    measured positions and :func:`pccjax.body_points` at :func:`pccjax.static_equilibrium`
    of each record's forces, by Levenberg-Marquardt on the log-factors (exact Jacobian:
    forward mode through the implicit derivatives of the equilibria).

    Args:
      robot: the start robot (its mount, tendons and geometry-derived values).
      data: :class:`StaticData`.
      params: factors among :data:`STATIC_PARAMETERS` (``"modulus"``: both
        stiffnesses; ``"density"``: the masses; ``"bend_stiffness"``,
        ``"axial_stiffness"``).
      per_segment: the names of ``params`` fitted with one factor per segment (the
        others: one factor for all segments).
      options: :class:`StaticFitOptions`.

    Returns:
      a :class:`StaticFit`.
    """
    options = options_or_default(options, StaticFitOptions, "options", "pccjax.identification")
    check_equilibrium_options(options.equilibrium, "options.equilibrium")
    if not (isinstance(options.steps, int) and options.steps >= 1):
        raise ValueError(f"options.steps: must be an int >= 1, got {options.steps!r}")
    data = check_static_data(robot, data)
    params, sizes = _selection(robot, params, per_segment)
    t0 = time.perf_counter()
    arrays = StaticData(*(jnp.asarray(x, robot.dtype) for x in data))
    evaluate = functools.partial(_evaluate, robot, arrays, params=params, sizes=sizes, options=options.equilibrium)
    evaluated = {}  # theta bytes -> (r, J, pts, status): the start and the end are evaluated by the solver

    def at(theta):
        theta = np.asarray(theta, np.float64)
        key = theta.tobytes()
        if key not in evaluated:
            evaluated[key] = tuple(np.asarray(x) for x in evaluate(jnp.asarray(theta, robot.dtype)))
        return evaluated[key]

    def problem(theta):
        r, J, _, _ = at(theta)
        r, J = r.astype(np.float64), J.astype(np.float64)
        return 0.5 * float(r @ r), r, J

    P = sum(sizes)
    theta0 = np.zeros(P)
    thetas, _, converged, _, _, _, _, message, _ = levenberg_marquardt(
        problem, theta0, options.steps, options.gtol, options.xtol, P)
    theta = thetas[-1]
    r0 = at(theta0)[0].reshape(data.markers.shape)
    r, J, pts, status = at(theta)
    all_converged = bool(np.all(status == Status.CONVERGED.code))
    N = r.size
    s2 = float(r @ r) / max(N - P, 1)
    try:
        cov = s2 * np.linalg.inv(J.T @ J)
        std = np.sqrt(np.maximum(np.diag(cov), 0.0))
        if not np.isfinite(std).all() or np.linalg.cond(J.T @ J) > 1e14:
            raise np.linalg.LinAlgError
    except np.linalg.LinAlgError:
        std = np.full(P, math.nan)
    factors, rel_std, i = {}, {}, 0
    for p, size in zip(params, sizes):
        factors[p] = np.exp(theta[i : i + size])
        rel_std[p] = np.expm1(std[i : i + size])  # one standard deviation of the log-factor, as a relative change
        i += size
    scaled = scaled_robot(robot, params, sizes, jnp.asarray(theta, robot.dtype))
    fitted = robot.replace(**{f: np.asarray(getattr(scaled, f)) for p in params for f in STATIC_PARAMETERS[p]})
    rms = lambda e: np.sqrt(np.mean(np.sum(e * e, axis=-1), axis=0))  # noqa: E731
    ok = converged and all_converged
    if not all_converged:
        message += "; some equilibria did not converge"
    return StaticFit(fitted, factors, rel_std, pts, rms(r0), rms(r.reshape(data.markers.shape)),
                     Status.CONVERGED if ok else Status.NOT_CONVERGED, message, len(evaluated),
                     time.perf_counter() - t0)
