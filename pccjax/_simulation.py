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
at every step), or the reverse pass per RK4 stage of :mod:`pccjax._adjoint`
(``gradient="adjoint"``: the same gradient, faster; it stores every stage's state).
Batch over initial states, references or robot parameters with ``jax.vmap``.
"""

from __future__ import annotations

import functools
import math
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import _adjoint, _chain
from ._batching import host_jit
from ._actuation import alpha_curvature
from ._control import (
    PDController,
    Reference,
    State,
    as_pair,
    as_reference,
    pd_torque,
    to_forces,
)
from ._dynamics import chain_accelerations, node_weights, forward_dynamics
from ._kinematics import check_chart, to_curvature
from ._robot import Robot

# Classical RK4: stage s evaluates the vector field at x + _RK4_A[s] dt k_{s-1}
# (k_{-1} = 0) and the step adds dt * sum_s _RK4_B[s] k_s.
_RK4_A = (0.0, 0.5, 0.5, 1.0)
_RK4_B = (1.0 / 6.0, 1.0 / 3.0, 1.0 / 3.0, 1.0 / 6.0)

GRADIENTS = ("autodiff", "adjoint")  # simulate(gradient=...)


class Trajectory(NamedTuple):
    """Result of :func:`simulate` (``N = steps``, curvature chart throughout).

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


@jax.jit  # eagerly, each op (and the scan's body, per call) would compile on its own
def applied_forces(robot: Robot, k, f):
    """Generalized forces ``tau = g(k) f`` in the curvature chart.

    Equal to ``actuation_matrix(robot, k, chart="curvature") @ f``, evaluated per
    segment as ``alpha_k(k_i) (M_i f_i)``.

    Args:
      k: (3n,) curvature-chart configuration.
      f: (4n,) chamber forces [N].

    Returns:
      (3n,).
    """
    n = robot.n_segments
    return _applied(robot, k, _local_wrench(robot, f).reshape(n, 3))


def _local_wrench(robot: Robot, f):
    """``M_i f_i`` per segment, (n, 3): ``(D (f3 - f4), D (f2 - f1), sum f)``."""
    fs = f.reshape(robot.n_segments, 4)
    D = robot.delta
    return jnp.stack(
        [D * (fs[:, 2] - fs[:, 3]), D * (fs[:, 1] - fs[:, 0]), jnp.sum(fs, axis=1)], axis=-1
    )


def _applied(robot: Robot, k, wrench):
    n = robot.n_segments
    a = jax.vmap(alpha_curvature)(k.reshape(n, 3), robot.rest_length)
    return jnp.einsum("iab,ib->ia", a, wrench).reshape(3 * n)


@jax.jit  # eagerly, each op (and the scan's body, per call) would compile on its own
def plant_derivative(robot: Robot, state: State, f) -> State:
    """Time derivative of the state under chamber forces ``f`` (eq. 1, curvature chart).

    Args:
      state: :class:`State` ``(k, kd)``, (3n,) each.
      f: (4n,) chamber forces [N].

    Returns:
      :class:`State` ``(kd, kdd)``.
    """
    k, kd = state
    n = robot.n_segments
    return _derivative(robot, k, kd, _local_wrench(robot, f).reshape(n, 3))


def _derivative(robot, k, kd, wrench):
    tau = _applied(robot, k, wrench)
    return State(kd, forward_dynamics(robot, k, kd, tau, chart="curvature"))


@jax.jit  # eagerly, each op (and the scan's body, per call) would compile on its own
def rk4_step(robot: Robot, state: State, f, dt) -> State:
    """One classical RK4 step of the plant with ``f`` held constant (zero-order hold).

    The four stages are a ``lax.scan`` over the Butcher coefficients, so the
    dynamics are traced (and compiled) once per step, not four times.

    Args:
      state: :class:`State` ``(k, kd)``, (3n,) each, curvature chart.
      f: (4n,) chamber forces [N], held over the step.
      dt: step [s].

    Returns:
      :class:`State` at ``t + dt``.
    """
    return _rk4(robot, state, f, dt)


def _rk4(robot: Robot, state: State, f, dt, stages: bool = False):
    """:func:`rk4_step`; with ``stages=True`` also the states of stages 2-4,
    :class:`State` of (3, 3n) arrays (stage 1 is ``state`` itself), for the reverse
    pass of :mod:`pccjax._adjoint`."""
    k, kd = state
    n = robot.n_segments
    wrench = _local_wrench(robot, f).reshape(n, 3)
    dtype = jnp.result_type(k, kd)
    coef = (jnp.asarray(_RK4_A, dtype), jnp.asarray(_RK4_B, dtype))

    def stage(carry, ab):
        acc_k, acc_v, prev_k, prev_v = carry
        a, b = ab
        ks, vs = k + (a * dt) * prev_k, kd + (a * dt) * prev_v
        dk, dv = _derivative(robot, ks, vs, wrench)
        return (acc_k + b * dk, acc_v + b * dv, dk, dv), ((ks, vs) if stages else None)

    z = _adjoint.zeros_along(k, k)
    (acc_k, acc_v, _, _), seen = jax.lax.scan(stage, (z, z, z, z), coef)
    nxt = State(k + dt * acc_k, kd + dt * acc_v)
    return (nxt, State(seen[0][1:], seen[1][1:])) if stages else nxt


def _pd_closed_loop_step(robot: Robot, gains, state: State, reference: Reference, dt, stages: bool = False):
    """:func:`closed_loop_step` for ``PDController(gains)`` with the exact model
    (``model=None``): the controller shares the first RK4 stage's chain evaluation.

    Both see the state ``x_i``, so one forward-mode pass over the chain
    (:func:`pccjax._chain.segments` and its derivative along ``kd``) serves both:
    eq. 17 needs ``B(k) kdd_ref + C(k, kd) kd_ref + G(k)`` (Newton-Euler form,
    :func:`pccjax._chain.inertial_force`), eq. 1 ``B(k)``, ``C(k, kd) kd`` and ``G(k)``
    (:func:`pccjax._dynamics.chain_accelerations`). The four stages stay one ``lax.scan``
    (one copy of the dynamics in the executable) whose carry is the chain at the
    stage's own point: stage ``s`` evaluates eq. 1 from it, then the chain at the
    next stage's point (the last stage's is at ``x_i`` again and unused). Same
    equations as ``controller(...)`` followed by :func:`rk4_step` (results agree to
    round-off). The chain at ``x_i`` is thus evaluated twice (before the scan, for
    the controller and the first stage, and again, unused, in the last stage); running
    the controller inside the scan under a ``lax.cond`` on the stage index would avoid
    that, but in reverse mode the cond costs more than the duplicated chain.

    With ``stages=True`` it also returns the states of stages 2-4 (:class:`State` of
    (3, 3n) arrays; stage 1 is ``state``), for the reverse pass of
    :mod:`pccjax._adjoint`.
    """
    k, kd = state
    n = robot.n_segments
    dtype = jnp.result_type(k, kd)
    s, mw = node_weights(robot, dtype)
    chain = lambda x, v: jax.jvp(lambda y: _chain.segments(robot, y, "curvature", s), (x,), (v,))
    segs, dsegs = chain(k, kd)
    compensation = _chain.inertial_gravity_force(robot, segs, dsegs, mw, reference.kd, reference.kdd)
    tau = pd_torque(robot, gains, k, kd, reference.k, reference.kd, compensation, "curvature")
    f, info = to_forces(robot, k, tau)
    wrench = _local_wrench(robot, f).reshape(n, 3)

    def stage(carry, xs):
        acc_k, acc_v, ks, vs, segs, dsegs = carry
        a_next, b = xs
        dv = chain_accelerations("curvature", robot, segs, dsegs, mw, ks, vs, _applied(robot, ks, wrench))
        k_next, v_next = k + (a_next * dt) * vs, kd + (a_next * dt) * dv
        seen = (k_next, v_next) if stages else None
        return (acc_k + b * vs, acc_v + b * dv, k_next, v_next, *chain(k_next, v_next)), seen

    z = _adjoint.zeros_along(k, k)
    xs = (jnp.asarray(_RK4_A[1:] + (0.0,), dtype), jnp.asarray(_RK4_B, dtype))
    (acc_k, acc_v, *_), seen = jax.lax.scan(stage, (z, z, k, kd, segs, dsegs), xs)
    nxt = State(k + dt * acc_k, kd + dt * acc_v)
    if stages:  # the last stage's next point is unused
        return nxt, f, info, State(seen[0][:3], seen[1][:3])
    return nxt, f, info


def closed_loop_step(robot: Robot, controller, state: State, reference: Reference, t, dt):
    """One sampled-data step: ``f = controller(robot, t, state, reference)``, then
    :func:`rk4_step` with ``f`` held.

    Args:
      controller: callable ``(robot, t, state, reference) -> (f (4n,), info)``,
        e.g. :class:`pccjax.PDController`.
      state: :class:`State` (3n,) each; reference: :class:`Reference` (3n,) each.
      t: time [s]; dt: step [s].

    Returns:
      ``(next_state, f, info)``.

    For :class:`pccjax.PDController` with the exact model (``model=None``) the same
    computation runs with the chain evaluation at ``x_i`` (``_chain.segments`` and its
    derivative) shared between the controller and the first RK4 stage
    (``_pd_closed_loop_step``).
    """
    return _closed_loop_step(robot, controller, state, reference, t, dt)


def _is_fused(controller):
    """Whether :func:`closed_loop_step` runs the fused PD step for ``controller``."""
    return type(controller) is PDController and controller.model is None


def _closed_loop_step(robot: Robot, controller, state: State, reference: Reference, t, dt, stages: bool = False):
    """:func:`closed_loop_step`; with ``stages=True`` also the states of RK4 stages 2-4."""
    if _is_fused(controller):
        # the same computation, the chain evaluation at x_i shared with the first stage
        return _pd_closed_loop_step(robot, controller.gains, state, reference, dt, stages)
    f, info = controller(robot, t, state, reference)
    if stages:
        nxt, seen = _rk4(robot, state, f, dt, stages=True)
        return nxt, f, info, seen
    return _rk4(robot, state, f, dt), f, info


# ---------------------------------------------------------------------------
# Entry point
# ---------------------------------------------------------------------------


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
    steps: int,
    reference=None,
    t0=0.0,
    gradient: str = "autodiff",
) -> Trajectory:
    """Closed-loop rollout: controller at every step, RK4 plant, zero-order hold.

    For ``i = 0 .. steps-1``: ``t_i = t0 + i dt``, ``r_i`` the reference at ``t_i``,
    ``(f_i, info_i) = controller(robot, t_i, x_i, r_i)``, and ``x_{i+1}`` is one
    :func:`rk4_step` of ``dt`` with ``f_i`` held. Everything is in the curvature
    chart (use :func:`pccjax.state_from_paper` / :func:`pccjax.reference_from_paper`
    to convert paper-chart data). The rollout is one ``lax.scan`` with a
    ``jax.checkpoint``-ed step, compiled once per (robot structure, controller
    type, reference kind, ``steps``); changing array values does not recompile.
    Called from the host on CPU (not under ``jit``, ``vmap`` or ``grad``) it is
    compiled with :func:`pccjax.compiler_options`; under a transformation the
    enclosing ``jit`` decides (pass the options to it to get the same).

    Args:
      robot: the simulated robot (pytree; differentiable).
      controller: callable ``(robot, t, state, reference) -> (f (4n,), info)``,
        e.g. :class:`pccjax.PDController` or :class:`pccjax.ConstantForces`. Its
        array leaves (if it is a pytree) are traced; anything else (a plain
        function, Python scalars) is static: a new one recompiles.
      x0: :class:`State` ``(k0, kd0)`` (or a pair), (3n,) each, curvature chart.
      dt: step [s], > 0 (a Python float or a scalar array).
      steps: number of steps, a positive Python int (static).
      reference: ``None`` (the straight pose at rest); a :class:`Reference` of
        (3n,) arrays (constant) or of (steps, 3n) arrays (sample ``i`` used at
        ``t_i``); or a pure, jittable function ``t -> Reference`` (e.g. from
        :func:`trajectory_reference`).
      t0: initial time [s].
      gradient: how reverse mode (``jax.grad``, ``jax.vjp``) differentiates the
        rollout; the values are the same either way (static).

        - ``"autodiff"`` (default): JAX's reverse mode through the scan, each step
          rematerialised (``jax.checkpoint``). Every transformation works,
          forward mode (``jax.jvp``, ``jax.jacfwd``) included.
        - ``"adjoint"``: a reverse pass written per RK4 stage
          (:mod:`pccjax._adjoint`): the forward pass also stores the states of
          every RK4 stage, and the reverse pass goes through each stage's
          acceleration and chain once, and, with :class:`pccjax.PDController` on
          the exact model, through the branch the allocation took. Same gradient to
          round-off, faster to run and to compile; reverse mode only (forward mode
          raises).

    Returns:
      :class:`Trajectory`.

    Raises:
      ValueError: on bad shapes, ``dt <= 0``, ``steps`` not a positive int, an
        unknown ``gradient``, or NaN
        / inf in ``x0`` or reference arrays (checked when concrete, i.e. outside
        ``jit``/``vmap``/``grad`` tracing; traced inputs are checked for shape only
        and a blow-up shows in ``Trajectory.finite``).
    """
    if not isinstance(robot, Robot):
        raise ValueError(f"robot: expected a Robot, got {type(robot).__name__}")
    if isinstance(steps, (bool, np.bool_)) or not isinstance(steps, (int, np.integer)) or steps < 1:
        raise ValueError(f"steps: must be a positive int, got {steps!r}")
    steps = int(steps)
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
        out = _closed_loop_step(robot, _merge(ctrl_dyn, ctrl_static), state, r, t, dt, stages)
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
        # the same rollout (the same values), with the reverse pass of pccjax._adjoint
        def control(params, state, r, t):
            robot, ctrl_dyn = params[:2]
            return _merge(ctrl_dyn, ctrl_static)(robot, t, state, r)

        gains = (lambda params: _merge(params[1], ctrl_static).gains) if _is_fused(_merge(ctrl_dyn, ctrl_static)) else None
        problem = _adjoint.Problem(
            forward=rollout, step=step, reference=reference_at, control=control, gains=gains, steps=steps,
            wrench=lambda robot, f: _local_wrench(robot, f).reshape(robot.n_segments, 3), applied=_applied,
            tableau=(_RK4_A, _RK4_B),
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
