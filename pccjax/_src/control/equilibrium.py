"""Static equilibria ``K q + G(q) = tau(q, u)`` of chambers and tendons (eq. 1 at rest).

Solved in the curvature chart (smooth through the straight pose, where a tendon-driven
robot starts) by Newton's method with a backtracking line search on ``|F|^2``, after a
load continuation (the actuators' forces raised in ``load_steps`` equal steps from the
start, each solve warm-started from the last), so that the equilibrium found is the one
reached by loading the robot slowly. The solution is differentiable with respect to the
robot's parameters and the forces by the implicit function theorem
(``jax.lax.custom_root``: one linear solve with ``dF/dk`` per tangent, no unrolled
iterations). See ``docs/tendons.md``.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from pccjax._src.actuation.chambers import actuation_matrix
from pccjax._src.actuation.tendons import check_tensions, tendon_jacobian
from pccjax._src.common.batching import host_jit
from pccjax._src.common.options import options_or_default
from pccjax._src.common.status import Status
from pccjax._src.model.charts import from_curvature, to_curvature
from pccjax._src.model.dynamics import gravity_vector, stiffness_diag
from pccjax._src.model.robot import Robot

LINE_SEARCH = 12
"""Static length of the step-size ladder ``2^-j`` of the line search."""


class EquilibriumOptions(NamedTuple):
    """Settings of :func:`static_equilibrium`.

    Attributes:
      max_steps: Newton steps per load step (static).
      load_steps: the forces are raised from 0 in this many equal steps (static).
      tol: convergence when ``|F|_inf <= tol * scale`` (``tol`` at least ``256 eps`` of
        the dtype, so float32 converges), ``scale`` the largest of
        ``|K k|, |G|, |tau|`` (relative to the forces at play).
    """

    max_steps: int = 40
    load_steps: int = 4
    tol: float = 1e-12


class Equilibrium(NamedTuple):
    """A static equilibrium.

    Attributes:
      q: (3n,) configuration in the paper's chart [rad, rad, m].
      k: (3n,) the same in the curvature chart.
      residual: ``|K k + G - tau|_inf`` at the solution [N m or N].
      steps: Newton steps taken in the last load step (int).
      status: int code of ``Status.CONVERGED`` / ``Status.NOT_CONVERGED``
        (``pccjax.Status.of(code)``; an array under ``vmap``).
      min_stiffness: smallest eigenvalue of the symmetric part of ``dF/dk`` [N m]:
        > 0 where the equilibrium is stable (for conservative forces: tendons, gravity).
    """

    q: jax.Array
    k: jax.Array
    residual: jax.Array
    steps: jax.Array
    status: jax.Array
    min_stiffness: jax.Array


def check_equilibrium_options(options, name: str = "options") -> EquilibriumOptions:
    options = options_or_default(options, EquilibriumOptions, name)
    for field in ("max_steps", "load_steps"):
        v = getattr(options, field)
        if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < 1:
            raise ValueError(f"{name}.{field}: must be an int >= 1, got {v!r}")
    if not (isinstance(options.tol, (int, float)) and np.isfinite(options.tol) and options.tol > 0):
        raise ValueError(f"{name}.tol: must be a finite number > 0, got {options.tol!r}")
    return options


def actuator_vector(robot: Robot, chambers=None, tensions=None):
    """The actuator vector ``u`` (4n + m,) of :func:`static_equilibrium` and
    :func:`actuator_forces`: the chamber forces (n, 4) or (4n,) [N] (default 0), then the
    tendon tensions (m,) [N] (default 0)."""
    n, m = robot.n_segments, robot.tendons.count
    f = jnp.zeros((4 * n,), robot.dtype) if chambers is None else jnp.asarray(chambers, robot.dtype)
    if f.shape not in ((n, 4), (4 * n,)):
        raise ValueError(f"chambers: expected shape ({n}, 4) or ({4 * n},), got {f.shape}")
    t = jnp.zeros((m,), robot.dtype) if tensions is None else check_tensions(robot, tensions)
    return jnp.concatenate([f.reshape(-1), t.astype(robot.dtype)])


def check_actuators(robot: Robot, u, name: str = "forces"):
    """Validates an actuator vector (4n + m,): shape, and for concrete values finite,
    chamber forces of the robot's sign (vacuum <= 0, pressure >= 0), tensions >= 0."""
    n, m = robot.n_segments, robot.tendons.count
    u = jnp.asarray(u)
    if u.shape != (4 * n + m,):
        raise ValueError(f"{name}: expected shape ({4 * n + m},): {4 * n} chamber forces, then {m} tendon "
                         f"tensions (pccjax.actuator_vector builds it), got {u.shape}")
    if not isinstance(u, jax.core.Tracer):
        v = np.asarray(u, np.float64)
        if not np.isfinite(v).all():
            raise ValueError(f"{name}: contains NaN or inf")
        f, t = v[: 4 * n], v[4 * n:]
        bad = f > 0 if robot.actuation == "vacuum" else f < 0
        if bad.any():
            sign = "<= 0 (vacuum)" if robot.actuation == "vacuum" else ">= 0 (pressure)"
            raise ValueError(f"{name}[{int(np.argmax(bad))}]: chamber forces must be {sign}, got {f[bad][0]}")
        if (t < 0).any():
            raise ValueError(f"{name}[{4 * n + int(np.argmax(t < 0))}]: a tendon pulls: tensions must be >= 0")
    return u


def actuator_forces(robot: Robot, q, u, *, chart: str = "paper"):
    """Generalized forces of the actuators ``tau = g(q) f - J_l(q)^T T`` (3n,).

    Args:
      q: (3n,) configuration in ``chart``.
      u: (4n + m,) chamber forces, then tendon tensions (:func:`actuator_vector`).
    """
    u = check_actuators(robot, u)
    return _actuator_forces(robot, jnp.asarray(q, robot.dtype), u.astype(robot.dtype), chart)


def _actuator_forces(robot: Robot, x, u, chart: str):
    n = robot.n_segments
    tau = actuation_matrix(robot, x, chart=chart) @ u[: 4 * n]
    if robot.tendons.count:
        tau = tau - tendon_jacobian(robot, x, chart=chart).T @ u[4 * n:]
    return tau


def _residual(robot: Robot, u, k):
    """F(k) = K_k k + G_k(k) - tau_k(k, u) and the scale of its terms."""
    elastic = stiffness_diag(robot, "curvature") * k
    G = gravity_vector(robot, k, chart="curvature")
    tau = _actuator_forces(robot, k, u, "curvature")
    scale = jnp.maximum(jnp.max(jnp.abs(jnp.stack([elastic, G, tau]))), jnp.finfo(k.dtype).tiny)
    return elastic + G - tau, scale


def _newton(robot: Robot, u, k0, options: EquilibriumOptions):
    """Newton's method with backtracking on ``|F|^2``: ``(k, steps, converged, F(k),
    scale)``."""
    alphas = 2.0 ** -jnp.arange(LINE_SEARCH, dtype=k0.dtype)
    F = functools.partial(_residual, robot, u)
    # no tighter than the dtype resolves (the default 1e-12 is below float32's eps)
    tol = max(options.tol, 256 * float(jnp.finfo(k0.dtype).eps))

    def cond(c):
        return (c[3] < options.max_steps) & ~c[4]

    def body(c):
        k, r, _, i, _ = c
        J = jax.jacfwd(lambda x: F(x)[0])(k)
        p = -jnp.linalg.solve(J, r)
        trial = k[None, :] + alphas[:, None] * p[None, :]
        rs, scales = jax.vmap(F)(trial)
        merit = jnp.sum(rs * rs, axis=1)
        ok = jnp.isfinite(merit) & (merit <= (1.0 - 1e-4 * alphas) * jnp.sum(r * r))
        j = jnp.where(ok.any(), jnp.argmax(ok), jnp.argmin(jnp.where(jnp.isfinite(merit), merit, jnp.inf)))
        finite = jnp.isfinite(merit[j])
        k_new = jnp.where(finite, trial[j], k)
        r_new = jnp.where(finite, rs[j], r)
        conv = finite & (jnp.max(jnp.abs(r_new)) <= tol * scales[j])
        return k_new, r_new, scales[j], i + 1, conv

    r0, scale0 = F(k0)
    conv0 = jnp.max(jnp.abs(r0)) <= tol * scale0
    k, r, scale, steps, conv = lax.while_loop(cond, body, (k0, r0, scale0, jnp.zeros((), jnp.int32), conv0))
    return k, steps, conv, r, scale


def _solve(robot: Robot, u, k0, options: EquilibriumOptions):
    N = options.load_steps
    robot0, u0, k0 = lax.stop_gradient((robot, u, k0))  # the iterations carry no derivatives

    def load(k, frac):
        k, *last = _newton(robot0, frac * u0, k, options)
        return k, last

    fracs = jnp.arange(1, N + 1, dtype=k0.dtype) / N
    k_star, last = lax.scan(load, k0, fracs)
    steps, conv, r, scale = (x[-1] for x in last)  # the last load step: the full forces

    def tangent_solve(g, y):
        return jnp.linalg.solve(jax.jacfwd(g)(y), y)

    # Newton ran above (no gradient); custom_root only adds the implicit derivatives at k*
    k = lax.custom_root(lambda x: _residual(robot, u, x)[0], k_star, lambda f, x0: x0, tangent_solve)
    res = jnp.max(jnp.abs(r))
    Jk = jax.jacfwd(lambda x: _residual(robot0, u0, x)[0])(k_star)
    min_stiff = jnp.linalg.eigvalsh(0.5 * (Jk + Jk.T))[0]
    code = jnp.where(conv, Status.CONVERGED.code, Status.NOT_CONVERGED.code)
    return Equilibrium(from_curvature(k), k, res, steps, code, min_stiff)


def static_equilibrium(robot: Robot, forces, q0=None, *, options: EquilibriumOptions | None = None) -> Equilibrium:
    """The static equilibrium ``K q + G(q) = g(q) f - J_l(q)^T T`` reached by loading
    the robot from ``q0`` (eq. 1 at rest, chambers and tendons).

    Args:
      robot: the robot (its chambers, tendons, mount and gravity).
      forces: (4n + m,) actuator vector: the 4n chamber forces (paper sign: vacuum <= 0)
        then the m tendon tensions (>= 0) [N]; :func:`pccjax.actuator_vector` builds it.
      q0: (3n,) start in the paper's chart (default: the straight pose, zero length change).
      options: :class:`EquilibriumOptions`.

    Returns:
      an :class:`Equilibrium`; differentiable in ``robot`` and ``forces`` (implicit
      function theorem), not in ``q0``.
    """
    options = check_equilibrium_options(options)
    u = check_actuators(robot, forces)
    n = robot.n_segments
    if q0 is None:
        k0 = jnp.zeros((3 * n,), robot.dtype)
    else:
        q0 = jnp.asarray(q0, robot.dtype)
        if q0.shape != (3 * n,):
            raise ValueError(f"q0: expected shape ({3 * n},), got {q0.shape}")
        if not isinstance(q0, jax.core.Tracer) and not np.isfinite(np.asarray(q0)).all():
            raise ValueError("q0: contains NaN or inf")
        k0 = to_curvature(q0)
    return _solve_jit(robot, u.astype(robot.dtype), k0, options)


# compiled with the library's CPU compiler options when called from the host (host_jit)
_solve_jit = host_jit(_solve, static_argnames=("options",))
