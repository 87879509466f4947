"""One step of the plant and of the closed loop: the chamber forces as generalized forces, the plant derivative (eq. 1 solved for the accelerations) and the RK4 step the simulator repeats."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from pccjax._src.common.batching import zeros_along
from pccjax._src.model import chain as _chain
from pccjax._src.actuation.chambers import alpha_curvature
from pccjax._src.actuation.tendons import tendon_jacobian
from pccjax._src.control.controller import (
    PDController,
    Reference,
    State,
    pd_torque,
    to_forces,
)
from pccjax._src.model.dynamics import chain_accelerations, node_weights, forward_dynamics
from pccjax._src.model.robot import Robot


# Classical RK4: stage s evaluates the vector field at x + RK4_A[s] dt k_{s-1}
# (k_{-1} = 0) and the step adds dt * sum_s RK4_B[s] k_s.
RK4_A = (0.0, 0.5, 0.5, 1.0)
RK4_B = (1.0 / 6.0, 1.0 / 3.0, 1.0 / 3.0, 1.0 / 6.0)

@jax.jit  # eagerly, each op (and the scan's body, per call) would compile on its own
def applied_forces(robot: Robot, k, f):
    """Generalized forces ``tau = g(k) f`` in the curvature chart.

    Equal to ``actuation_matrix(robot, k, chart="curvature") @ f``, evaluated per
    segment as ``alpha_k(k_i) (M_i f_i)``.

    Args:
      k: (3n,) curvature-chart configuration.
      f: (4n,) chamber forces [N]; with m tendons the actuator vector (4n + m,)
        (chamber forces, then tensions), and ``tau = g(k) f - J_l(k)^T T``.

    Returns:
      (3n,).
    """
    return applied_from_wrench(robot, k, local_wrench(robot, f))


def local_wrench(robot: Robot, f):
    """What the actuators hold over a step: ``M_i f_i`` per segment, (n, 3):
    ``(D (f3 - f4), D (f2 - f1), sum f)``; with tendons the pair ``(M_i f_i, T)`` of the
    chambers' wrenches and the tensions (m,) (``f`` is then the actuator vector (4n + m,))."""
    n = robot.n_segments
    fs = f[: 4 * n].reshape(n, 4)
    D = robot.delta
    wrench = jnp.stack(
        [D * (fs[:, 2] - fs[:, 3]), D * (fs[:, 1] - fs[:, 0]), jnp.sum(fs, axis=1)], axis=-1
    )
    return (wrench, f[4 * n:]) if robot.tendons.count else wrench


def applied_from_wrench(robot: Robot, k, wrench):
    """Generalized forces (3n,) at ``k`` of :func:`local_wrench`'s result:
    ``alpha_k(k_i) (M_i f_i)`` per segment, minus ``J_l(k)^T T`` with tendons."""
    n = robot.n_segments
    tensions = None
    if isinstance(wrench, tuple):
        wrench, tensions = wrench
    a = jax.vmap(alpha_curvature)(k.reshape(n, 3), robot.rest_length)
    tau = jnp.einsum("iab,ib->ia", a, wrench).reshape(3 * n)
    if tensions is not None:
        tau = tau - tendon_jacobian(robot, k, chart="curvature").T @ tensions
    return tau


@jax.jit  # eagerly, each op (and the scan's body, per call) would compile on its own
def plant_derivative(robot: Robot, state: State, f) -> State:
    """Time derivative of the state under chamber forces ``f`` (eq. 1, curvature chart).

    Args:
      state: :class:`State` ``(k, kd)``, (3n,) each.
      f: (4n,) chamber forces [N] (with tendons (4n + m,), tensions last).

    Returns:
      :class:`State` ``(kd, kdd)``.
    """
    k, kd = state
    return derivative(robot, k, kd, local_wrench(robot, f))


def derivative(robot, k, kd, wrench):
    tau = applied_from_wrench(robot, k, wrench)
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
    return rk4(robot, state, f, dt)


def rk4(robot: Robot, state: State, f, dt, stages: bool = False):
    """:func:`rk4_step`; with ``stages=True`` also the states of stages 2-4,
    :class:`State` of (3, 3n) arrays (stage 1 is ``state`` itself), for the reverse
    pass of :mod:`pccjax._src.control.adjoint`."""
    k, kd = state
    wrench = local_wrench(robot, f)
    dtype = jnp.result_type(k, kd)
    coef = (jnp.asarray(RK4_A, dtype), jnp.asarray(RK4_B, dtype))

    def stage(carry, ab):
        acc_k, acc_v, prev_k, prev_v = carry
        a, b = ab
        ks, vs = k + (a * dt) * prev_k, kd + (a * dt) * prev_v
        dk, dv = derivative(robot, ks, vs, wrench)
        return (acc_k + b * dk, acc_v + b * dv, dk, dv), ((ks, vs) if stages else None)

    z = zeros_along(k, k)
    (acc_k, acc_v, _, _), seen = jax.lax.scan(stage, (z, z, z, z), coef)
    nxt = State(k + dt * acc_k, kd + dt * acc_v)
    return (nxt, State(seen[0][1:], seen[1][1:])) if stages else nxt


def pd_closed_loop_step(robot: Robot, gains, state: State, reference: Reference, dt, stages: bool = False):
    """:func:`closed_loop_step` for ``PDController(gains)`` with the exact model
    (``model=None``): the controller shares the first RK4 stage's chain evaluation.

    Both see the state ``x_i``, so one forward-mode pass over the chain
    (:func:`pccjax._src.model.chain.segments` and its derivative along ``kd``) serves both:
    eq. 17 needs ``B(k) kdd_ref + C(k, kd) kd_ref + G(k)`` (Newton-Euler form,
    :func:`pccjax._src.model.chain.inertial_force`), eq. 1 ``B(k)``, ``C(k, kd) kd`` and ``G(k)``
    (:func:`pccjax._src.model.dynamics.chain_accelerations`). The four stages stay one ``lax.scan``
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
    :mod:`pccjax._src.control.adjoint`.
    """
    k, kd = state
    dtype = jnp.result_type(k, kd)
    s, mw = node_weights(robot, dtype)
    chain = lambda x, v: jax.jvp(lambda y: _chain.segments(robot, y, "curvature", s), (x,), (v,))
    segs, dsegs = chain(k, kd)
    compensation = _chain.inertial_gravity_force(robot, segs, dsegs, mw, reference.kd, reference.kdd)
    tau = pd_torque(robot, gains, k, kd, reference.k, reference.kd, compensation, "curvature")
    f, info = to_forces(robot, k, tau)
    wrench = local_wrench(robot, f)

    def stage(carry, xs):
        acc_k, acc_v, ks, vs, segs, dsegs = carry
        a_next, b = xs
        dv = chain_accelerations("curvature", robot, segs, dsegs, mw, ks, vs, applied_from_wrench(robot, ks, wrench))
        k_next, v_next = k + (a_next * dt) * vs, kd + (a_next * dt) * dv
        seen = (k_next, v_next) if stages else None
        return (acc_k + b * vs, acc_v + b * dv, k_next, v_next, *chain(k_next, v_next)), seen

    z = zeros_along(k, k)
    xs = (jnp.asarray(RK4_A[1:] + (0.0,), dtype), jnp.asarray(RK4_B, dtype))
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
    computation runs with the chain evaluation at ``x_i`` (``chain.segments`` and its
    derivative) shared between the controller and the first RK4 stage
    (``pd_closed_loop_step``).
    """
    return step_closed_loop(robot, controller, state, reference, t, dt)


def is_fused(controller):
    """Whether :func:`closed_loop_step` runs the fused PD step for ``controller``."""
    return type(controller) is PDController and controller.model is None


def step_closed_loop(robot: Robot, controller, state: State, reference: Reference, t, dt, stages: bool = False):
    """:func:`closed_loop_step`; with ``stages=True`` also the states of RK4 stages 2-4."""
    if is_fused(controller):
        # the same computation, the chain evaluation at x_i shared with the first stage
        return pd_closed_loop_step(robot, controller.gains, state, reference, dt, stages)
    f, info = controller(robot, t, state, reference)
    if stages:
        nxt, seen = rk4(robot, state, f, dt, stages=True)
        return nxt, f, info, seen
    return rk4(robot, state, f, dt), f, info


# ---------------------------------------------------------------------------
# Entry point
# ---------------------------------------------------------------------------


