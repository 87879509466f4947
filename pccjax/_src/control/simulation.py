"""Closed-loop simulation of eq. 1 driven by chamber forces (paper Fig. 3, the plant).

The plant is integrated in the curvature chart ``k = (kx, ky, dL)`` per segment,
where ``B(k)`` is positive definite everywhere, so trajectories pass through and rest
at the straight configuration. It is driven only by chamber forces: ``tau = g(k) f``
with ``g`` the curvature-chart actuation matrix (:func:`pccjax.actuation_matrix` with
``chart="curvature"``); a controller never sets ``tau`` itself.

Time stepping: fixed-step classical Runge-Kutta 4 with a zero-order hold of the
chamber forces. At ``t_i = t0 + i dt`` the controller sees the state ``x_i`` and the
reference sample ``r_i`` and returns ``f_i``; ``f_i`` is held over
``[t_i, t_{i+1})`` and through all four RK4 stages, while ``g(k)`` is evaluated at
each stage's own configuration (the pressures are held, not the generalized
forces). This is a sampled-data controller at rate ``1/dt``, as on a real robot.

The simulator is a pure function of its array inputs: ``jit``-, ``vmap``- and
``grad``-able. Reverse mode is JAX's through the scan with the step wrapped in
``jax.checkpoint`` (``gradient="autodiff"``, the default: it stores only the state
at every step), or the reverse pass per RK4 stage of :mod:`pccjax._src.control.adjoint`
(``gradient="adjoint"``: the same gradient, faster; it stores every stage's state).
Batch over initial states, references or robot parameters with ``jax.vmap``.
"""

from __future__ import annotations

import math
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pccjax._src.control import adjoint as _adjoint
from pccjax._src.common.batching import host_jit
from pccjax._src.control.controller import (
    Reference,
    State,
    as_pair,
    as_reference,
)
from pccjax._src.model.kinematics import check_chart, to_curvature
from pccjax._src.model.robot import Robot
from pccjax._src.control.stepping import RK4_A, RK4_B, applied_from_wrench, is_fused, local_wrench, step_closed_loop


GRADIENTS = ("autodiff", "adjoint")  # simulate(gradient=...)


class Trajectory(NamedTuple):
    """Result of :func:`simulate` (``N = n_steps``, curvature chart throughout).

    Attributes:
      t: (N + 1,) times ``t0 + i dt`` [s].
      k: (N + 1, 3n) configurations, ``k[0]`` the initial one.
      kd: (N + 1, 3n) velocities.
      f: (N, 4n) chamber forces [N]; ``f[i]`` is held over ``[t[i], t[i + 1])``.
      reference: :class:`Reference` of (N, 3n) arrays, the samples the controller
        saw at ``t[:-1]``.
      info: the controller's per-step info, stacked along a leading axis N (for
        :class:`pccjax.PDController` a :class:`pccjax.ControlInfo`).
      finite: bool scalar, True iff every state is finite (a status flag instead of
        an exception from inside ``jit``).
    """

    t: jax.Array
    k: jax.Array
    kd: jax.Array
    f: jax.Array
    reference: Reference
    info: Any
    finite: jax.Array


def _is_array(x):
    return isinstance(x, (jax.Array, np.ndarray, np.generic))


class _Static:
    """The non-array part of a pytree (its structure and non-array leaves), hashable
    so that it can be a static argument of ``jit``."""

    def __init__(self, treedef, leaves):
        self.treedef, self.leaves = treedef, leaves
        try:
            self._hash = hash((treedef, leaves))
        except TypeError as e:
            raise ValueError(
                f"controller/reference: every non-array leaf must be hashable ({e}); "
                "pass arrays (or a pytree of arrays) for the data"
            ) from None

    def __hash__(self):
        return self._hash

    def __eq__(self, other):
        return isinstance(other, _Static) and (self.treedef, self.leaves) == (other.treedef, other.leaves)


def _split(tree):
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    dynamic = [x if _is_array(x) else None for x in leaves]
    static = tuple(None if _is_array(x) else x for x in leaves)
    return dynamic, _Static(treedef, static)


def _merge(dynamic, static: _Static):
    leaves = [d if s is None else s for d, s in zip(dynamic, static.leaves)]
    return jax.tree_util.tree_unflatten(static.treedef, leaves)


def _numpy_if_concrete(x):
    """``x`` as a NumPy array, or None if it is a tracer (checked before any jnp op,
    which would itself be traced inside an enclosing ``jit``)."""
    if isinstance(x, jax.core.Tracer):
        return None
    return np.asarray(x)


def _check_vector(x, size, name):
    if jnp.shape(x) != (size,):
        raise ValueError(f"{name}: expected shape ({size},), got {jnp.shape(x)}")
    a = _numpy_if_concrete(x)
    if a is not None:
        if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
            raise ValueError(f"{name}: expected real numbers, got dtype {a.dtype}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name}: contains NaN or inf")
    return jnp.asarray(x)


def _check_scalar_time(x, name, positive):
    if isinstance(x, (bool, np.bool_)):
        raise ValueError(f"{name}: expected a real scalar, got {x!r}")
    if jnp.shape(x) != ():
        raise ValueError(f"{name}: expected a scalar, got shape {jnp.shape(x)}")
    a = _numpy_if_concrete(x)
    if a is not None:
        if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
            raise ValueError(f"{name}: expected a real scalar, got dtype {a.dtype}")
        v = float(a)
        if not math.isfinite(v) or (positive and v <= 0):
            raise ValueError(f"{name}: must be finite{' and > 0' if positive else ''}, got {v}")
    return jnp.asarray(x)


def _check_reference(reference, m, steps):
    """-> (mode, payload): 'constant' / 'samples' with a Reference, or 'function'."""
    if reference is None:
        z = jnp.zeros((m,))
        return "constant", Reference(z, z, z)
    if isinstance(reference, (Reference, tuple, list)):
        ref = as_reference(reference)
        arrs = list(ref)
        shape = jnp.shape(arrs[0])
        if shape not in ((m,), (steps, m)):
            raise ValueError(
                f"reference.k: expected shape ({m},) (constant) or ({steps}, {m}) (one sample "
                f"per step), got {shape}"
            )
        for name, a in zip(Reference._fields, arrs):
            if jnp.shape(a) != shape:
                raise ValueError(f"reference.{name}: expected shape {shape}, got {jnp.shape(a)}")
            c = _numpy_if_concrete(a)
            if c is not None and not np.all(np.isfinite(c)):
                raise ValueError(f"reference.{name}: contains NaN or inf")
        return ("constant" if shape == (m,) else "samples"), Reference(*(jnp.asarray(a) for a in arrs))
    if callable(reference):
        return "function", reference
    raise ValueError(
        "reference: expected None, a Reference (arrays (3n,) or (steps, 3n)) or a "
        f"function t -> Reference, got {type(reference).__name__}"
    )


def simulate(
    robot: Robot,
    controller: Callable,
    x0,
    *,
    dt,
    n_steps: int,
    reference=None,
    t0=0.0,
    gradient: str = "autodiff",
) -> Trajectory:
    """Closed-loop rollout: controller at every step, RK4 plant, zero-order hold.

    For ``i = 0 .. n_steps-1``: ``t_i = t0 + i dt``, ``r_i`` the reference at ``t_i``,
    ``(f_i, info_i) = controller(robot, t_i, x_i, r_i)``, and ``x_{i+1}`` is one
    :func:`rk4_step` of ``dt`` with ``f_i`` held. Everything is in the curvature
    chart (use :func:`pccjax.state_from_paper` / :func:`pccjax.reference_from_paper`
    to convert paper-chart data). The rollout is one ``lax.scan`` with a
    ``jax.checkpoint``-ed step, compiled once per (robot structure, controller
    type, reference kind, ``n_steps``); changing array values does not recompile.
    Called from the host on CPU (not under ``jit``, ``vmap`` or ``grad``) it is
    compiled with :func:`pccjax.compiler_options`; under a transformation the
    enclosing ``jit`` decides (pass the options to it to get the same).

    Args:
      robot: the simulated robot (pytree; differentiable).
      controller: callable ``(robot, t, state, reference) -> (f (4n,), info)``,
        e.g. :class:`pccjax.PDController` or :class:`pccjax.ConstantForces`; with m
        tendons ``f`` is the actuator vector (4n + m,), tensions last. Its
        array leaves (if it is a pytree) are traced; anything else (a plain
        function, Python scalars) is static: a new one recompiles.
      x0: :class:`State` ``(k0, kd0)`` (or a pair), (3n,) each, curvature chart.
      dt: step [s], > 0 (a Python float or a scalar array).
      n_steps: number of steps, a positive Python int (static).
      reference: ``None`` (the straight pose at rest); a :class:`Reference` of
        (3n,) arrays (constant) or of (n_steps, 3n) arrays (sample ``i`` used at
        ``t_i``); or a pure, jittable function ``t -> Reference`` (e.g. from
        :func:`trajectory_reference`).
      t0: initial time [s].
      gradient: how reverse mode (``jax.grad``, ``jax.vjp``) differentiates the
        rollout; the values are the same either way (static).

        - ``"autodiff"`` (default): JAX's reverse mode through the scan, each step
          rematerialised (``jax.checkpoint``). Every transformation works,
          forward mode (``jax.jvp``, ``jax.jacfwd``) included.
        - ``"adjoint"``: a reverse pass written per RK4 stage
          (:mod:`pccjax._src.control.adjoint`): the forward pass also stores the states of
          every RK4 stage, and the reverse pass goes through each stage's
          acceleration and chain once, and, with :class:`pccjax.PDController` on
          the exact model, through the branch the allocation took. Same gradient to
          round-off, faster to run and to compile; reverse mode only (forward mode
          raises).

    Returns:
      :class:`Trajectory`.

    Raises:
      ValueError: on bad shapes, ``dt <= 0``, ``n_steps`` not a positive int, an
        unknown ``gradient``, or NaN
        / inf in ``x0`` or reference arrays (checked when concrete, i.e. outside
        ``jit``/``vmap``/``grad`` tracing; traced inputs are checked for shape only
        and a blow-up shows in ``Trajectory.finite``).
    """
    if not isinstance(robot, Robot):
        raise ValueError(f"robot: expected a Robot, got {type(robot).__name__}")
    if isinstance(n_steps, (bool, np.bool_)) or not isinstance(n_steps, (int, np.integer)) or n_steps < 1:
        raise ValueError(f"n_steps: must be a positive int, got {n_steps!r}")
    steps = int(n_steps)
    if gradient not in GRADIENTS:
        raise ValueError(f"gradient: must be one of {GRADIENTS}, got {gradient!r}")
    if not callable(controller):
        raise ValueError(f"controller: must be callable, got {type(controller).__name__}")
    m = 3 * robot.n_segments
    x0 = as_pair(x0, "x0")
    k0 = _check_vector(x0[0], m, "x0.k")
    kd0 = _check_vector(x0[1], m, "x0.kd")
    dt = _check_scalar_time(dt, "dt", positive=True)
    t0 = _check_scalar_time(t0, "t0", positive=False)
    mode, ref = _check_reference(reference, m, steps)
    ctrl_dyn, ctrl_static = _split(controller)
    ref_dyn, ref_static = _split(ref)
    return _simulate(
        robot, ctrl_dyn, ref_dyn, k0, kd0, dt, t0,
        ctrl_static=ctrl_static, ref_static=ref_static, mode=mode, steps=steps, gradient=gradient,
    )


def _simulate_impl(robot, ctrl_dyn, ref_dyn, k0, kd0, dt, t0, *, ctrl_static, ref_static, mode, steps, gradient):
    dtype = jnp.result_type(k0, kd0, robot.rest_length)
    state0 = State(k0.astype(dtype), kd0.astype(dtype))
    dt, t0 = dt.astype(dtype), t0.astype(dtype)
    params = (robot, ctrl_dyn, ref_dyn, dt, t0)

    def reference_at(params, i, sample):
        """The reference the controller sees at step ``i``, and ``t_i``."""
        _, _, ref_dyn, dt, t0 = params
        t = t0 + i.astype(dtype) * dt
        if mode == "constant":
            r = _merge(ref_dyn, ref_static)
        elif mode == "samples":
            r = sample
        else:
            r = as_reference(_merge(ref_dyn, ref_static)(t))
        return Reference(*(jnp.broadcast_to(jnp.asarray(x, dtype), k0.shape) for x in r)), t

    def step(params, state, i, sample, stages=False):
        """``(next_state, f, info, r[, stage states])`` of step ``i``."""
        robot, ctrl_dyn, _, dt, _ = params
        r, t = reference_at(params, i, sample)
        out = step_closed_loop(robot, _merge(ctrl_dyn, ctrl_static), state, r, t, dt, stages)
        return out[:3] + (r,) + out[3:]

    def rollout(params, state0, samples):
        """``(states, f, refs, info)`` stacked over the steps."""

        @jax.checkpoint
        def body(state, xs):
            i, sample = xs
            nxt, f, info, r = step(params, state, i, sample)
            return nxt, (nxt, f, r, info)

        return jax.lax.scan(body, state0, (jnp.arange(steps), samples))[1]

    samples = _merge(ref_dyn, ref_static) if mode == "samples" else None
    if gradient == "autodiff":
        states, f, refs, info = rollout(params, state0, samples)
    else:
        # the same rollout (the same values), with the reverse pass of pccjax._src.control.adjoint
        def control(params, state, r, t):
            robot, ctrl_dyn = params[:2]
            return _merge(ctrl_dyn, ctrl_static)(robot, t, state, r)

        gains = (lambda params: _merge(params[1], ctrl_static).gains) if is_fused(_merge(ctrl_dyn, ctrl_static)) else None
        problem = _adjoint.Problem(
            forward=rollout, step=step, reference=reference_at, control=control, gains=gains, steps=steps,
            wrench=local_wrench, applied=applied_from_wrench,
            tableau=(RK4_A, RK4_B),
        )
        states, f, refs, info = _adjoint.rollout(problem, params, state0, samples)
    k = jnp.concatenate([state0.k[None], states.k])
    kd = jnp.concatenate([state0.kd[None], states.kd])
    t = t0 + jnp.arange(steps + 1, dtype=dtype) * dt
    finite = jnp.all(jnp.isfinite(k)) & jnp.all(jnp.isfinite(kd))
    return Trajectory(t=t, k=k, kd=kd, f=f, reference=refs, info=info, finite=finite)


# called from the host: compiled with pccjax.compiler_options() (faster to compile and
# run on CPU); under a transformation the enclosing jit decides
_simulate = host_jit(_simulate_impl, static_argnames=("ctrl_static", "ref_static", "mode", "steps", "gradient"))


def trajectory_reference(fn: Callable, *, chart: str = "paper"):
    """A reference ``t -> Reference`` from a configuration trajectory ``fn(t)``.

    The derivatives are exact, by forward mode in ``t``: ``k_ref(t) = c(fn(t))``,
    ``kd_ref = d/dt k_ref``, ``kdd_ref = d^2/dt^2 k_ref`` with ``c`` =
    :func:`pccjax.to_curvature` for ``chart="paper"`` (the chain rule through the
    chart change, as in :func:`pccjax.reference_from_paper`) or the identity for
    ``chart="curvature"``.

    Args:
      fn: pure, jittable ``t (scalar) -> (3n,)`` configuration in ``chart``. The
        returned function closes over it, so :func:`simulate` treats it as
        static (pass the same function object to avoid recompiling).
      chart: ``"paper"`` or ``"curvature"``.

    Returns:
      ``t -> Reference`` with (3n,) fields.
    """
    check_chart(chart)
    if not callable(fn):
        raise ValueError(f"fn: must be callable, got {type(fn).__name__}")
    return _TimeReference(fn, chart)


class _TimeReference:
    """Hashable (by the wrapped function and chart) reference ``t -> Reference``."""

    def __init__(self, fn, chart):
        self.fn, self.chart = fn, chart

    def __hash__(self):
        return hash((self.fn, self.chart))

    def __eq__(self, other):
        return isinstance(other, _TimeReference) and (self.fn, self.chart) == (other.fn, other.chart)

    def __call__(self, t):
        t = jnp.asarray(t)
        conv = to_curvature if self.chart == "paper" else (lambda q: q)
        pos = lambda s: conv(jnp.asarray(self.fn(s)))
        vel = lambda s: jax.jvp(pos, (s,), (jnp.ones_like(s),))
        (k, kd), (_, kdd) = jax.jvp(vel, (t,), (jnp.ones_like(t),))
        return Reference(k, kd, kdd)
