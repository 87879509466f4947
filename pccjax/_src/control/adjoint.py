"""Reverse pass of the closed-loop rollout, written per RK4 stage
(``simulate(..., gradient="adjoint")``).

The rollout ``x_{i+1} = Phi(p, x_i, r_i)`` (controller, then one RK4 step with the
chamber forces held) is a ``jax.custom_vjp``: evaluated alone it is the same scan
as the autodiff path (so the same values); differentiated, its forward pass also
stores the states of RK4 stages 2-4 of every step, and its reverse pass runs one
reverse scan over the steps. Per step, with ``lam`` the cotangent of ``x_{i+1}``::

    x_{i+1} = x + dt sum_s b_s K_s,   K_s = (v_s, a_s),   a_s = acc(X_s, wrench),
    X_1 = x,   X_{s+1} = x + a_{s+1} dt K_s

    for s = 4 .. 1:   cK_s = dt b_s lam + a_{s+1} dt cX_{s+1}
                      cX_s = (d acc / d X_s)^T cK_s.v + (0, cK_s.k)   (+ the controller at s = 1)

The stage states are stored, so no stage is integrated twice. Each stage's
cotangent goes through its acceleration (the implicit form of
:func:`pccjax._src.model.dynamics.chain_accelerations`: one solve with the Cholesky factor of
``B``, then the transpose of the inverse dynamics), then through the chain of
frames at the stage's point (:func:`pccjax._src.model.chain.segments` and its derivative
along the velocity). With :class:`pccjax.PDController` on the exact model the
controller at ``x_i`` (eq. 17 and the allocation) shares the chain of stage 1, as in
the forward step, so its cotangent joins stage 1's before the one chain reverse
there; the controller is :func:`pccjax._src.control.controller.to_forces` itself, whose allocation
is differentiated through the branch it took (the closed form where the wrench is
producible, else the one closest active set). Everything else is
``jax.vjp`` of the model's own functions, so the gradient is the derivative of the
same discrete map as the autodiff path's (equal to round-off).

Memory: the states of every step and stage, ``4 (6n)`` numbers a step.
Forward-mode differentiation (``jax.jvp``, ``jax.jacfwd``) of this path is not
available (a ``custom_vjp``): use ``gradient="autodiff"`` for those.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from pccjax._src.common.batching import zeros_along
from pccjax._src.model import chain as _chain
from pccjax._src.control.controller import pd_torque, to_forces
from pccjax._src.model.dynamics import chain_accelerations, node_weights
from pccjax._src.model.robot import Robot


class Problem(NamedTuple):
    """The rollout of :func:`pccjax.simulate` as seen by the reverse pass (static).

    ``params`` is ``(robot, ctrl_dyn, ref_dyn, dt, t0)``.

    Attributes:
      forward: ``(params, state0, samples) -> (states, f, r, info)``, the rollout (the
        values; it is what runs when nothing is differentiated).
      step: ``(params, state, i, sample, stages) -> (next_state, f, info, r[, stage_states])``
        (stage states when ``stages``).
      reference: ``(params, i, sample) -> (r, t)``, the reference the controller sees
        at step ``i`` and its time.
      control: ``(params, state, r, t) -> (f, info)``, the controller.
      gains: ``params -> Gains`` for the fused PD step (PDController, exact model),
        else None.
      steps: the number of steps.
      wrench: ``(robot, f) -> (n, 3)`` local wrenches ``M_i f_i`` (with tendons the pair
        of those and the tensions: any pytree held over the step).
      applied: ``(robot, k, wrench) -> (3n,)`` generalized forces ``alpha_k(k) wrench``
        (minus ``J_l(k)^T T`` with tendons).
      tableau: ``(a, b)``, the RK4 coefficients: stage s is evaluated at
        ``x + a[s] dt K_{s-1}``, the step adds ``dt sum_s b[s] K_s``.
    """

    forward: Callable
    step: Callable
    reference: Callable
    control: Callable
    gains: Any
    steps: int
    wrench: Callable
    applied: Callable
    tableau: tuple


# ---------------------------------------------------------------------------
# Pytree helpers
# ---------------------------------------------------------------------------


def _is_float(x):
    return jnp.issubdtype(jnp.result_type(x), jnp.inexact)


def _add(a, b):
    return jax.tree.map(jnp.add, a, b)


def _zeros(t):
    return jax.tree.map(jnp.zeros_like, t)


class _Split(NamedTuple):
    """A pytree's leaves split into the floating ones (differentiated) and the rest."""

    treedef: Any
    is_float: tuple

    @staticmethod
    def of(tree):
        leaves, treedef = jax.tree.flatten(tree)
        return _Split(treedef, tuple(bool(_is_float(x)) for x in leaves))

    def parts(self, tree):
        leaves = jax.tree.leaves(tree)
        return ([x for x, f in zip(leaves, self.is_float) if f], [x for x, f in zip(leaves, self.is_float) if not f])

    def join(self, floats, others):
        fi, oi = iter(floats), iter(others)
        return jax.tree.unflatten(self.treedef, [next(fi) if f else next(oi) for f in self.is_float])


# ---------------------------------------------------------------------------
# Model pieces, as functions of the chain
# ---------------------------------------------------------------------------


def _chain_at(robot: Robot, k, kd):
    """``(segs, dsegs)``: the chain at ``k`` and its derivative along ``kd``, with only
    the derivative's fields that the node accelerations read (as constants the others
    cost nothing in the reverse pass)."""
    s, _ = node_weights(robot, k.dtype)
    segs, dsegs = jax.jvp(lambda y: _chain.segments(robot, y, "curvature", s), (k,), (kd,))
    read = ("omega", "v0", "nodes", "node_vel")
    unused = {f: jnp.zeros(x.shape, k.dtype) for f, x in dsegs._asdict().items() if f not in read}
    return segs, dsegs._replace(**unused)


def _stage_acceleration(prob: Problem, robot: Robot, segs, dsegs, k, kd, wrench):
    """eq. 1 at a stage from its chain: the accelerations under ``tau = g(k) f``."""
    _, mw = node_weights(robot, k.dtype)
    return chain_accelerations("curvature", robot, segs, dsegs, mw, k, kd, prob.applied(robot, k, wrench))


def _pd_control(robot: Robot, gains, k, kd, r, segs, dsegs):
    """Eq. 17 and the allocation from the chain at ``(k, kd)`` (the controller of the
    fused PD step): ``(f, ControlInfo)``."""
    _, mw = node_weights(robot, k.dtype)
    compensation = _chain.inertial_gravity_force(robot, segs, dsegs, mw, r.kd, r.kdd)
    tau = pd_torque(robot, gains, k, kd, r.k, r.kd, compensation, "curvature")
    return to_forces(robot, k, tau)


# ---------------------------------------------------------------------------
# One step backwards
# ---------------------------------------------------------------------------


def _step_backward(prob: Problem, split: _Split, pf, pn, x, i, sample, f, stages, lam, ct_f, ct_r, ct_info):
    """Cotangents ``(params floats, x, sample)`` of one step, given the cotangent
    ``lam`` of the next state and those of the step's outputs ``f``, ``r``, ``info``."""
    params = split.join(pf, pn)
    robot, dt = params[0], params[3]
    dtype = x.k.dtype

    def reference(pf_, smp):
        return prob.reference(split.join(pf_, pn), i, smp)

    (r, t), ref_vjp = jax.vjp(reference, pf, sample)
    wrench = prob.wrench(robot, f)
    ks = jnp.concatenate([x.k[None], stages.k])
    vs = jnp.concatenate([x.kd[None], stages.kd])
    a_next = jnp.asarray(tuple(prob.tableau[0][1:]) + (0.0,), dtype)
    b = jnp.asarray(prob.tableau[1], dtype)
    first = jnp.arange(4) == 0
    lk, lv = lam
    robot_of = lambda pf_: split.join(pf_, pn)[0]

    def controller(operands):
        """Stage 1 only: the controller's cotangents, once every stage's wrench
        cotangent is in."""
        g_w, segs, dsegs = operands
        d_pf_w, d_f = jax.vjp(lambda pf_, f_: prob.wrench(robot_of(pf_), f_), pf, f)[1](g_w)
        cts = (ct_f + d_f, ct_info)
        if prob.gains is not None:
            def ctl(pf_, k_, kd_, r_, sg_, dsg_):
                p_ = split.join(pf_, pn)
                return _pd_control(p_[0], prob.gains(p_), k_, kd_, r_, sg_, dsg_)

            d_pf, d_k, d_kd, d_r, d_sg, d_dsg = jax.vjp(ctl, pf, x.k, x.kd, r, segs, dsegs)[1](cts)
            d_t = jnp.zeros_like(t)
        else:
            def ctl(pf_, k_, kd_, r_, t_):
                return prob.control(split.join(pf_, pn), type(x)(k_, kd_), r_, t_)

            d_pf, d_k, d_kd, d_r, d_t = jax.vjp(ctl, pf, x.k, x.kd, r, t)[1](cts)
            d_sg, d_dsg = _zeros(segs), _zeros(dsegs)
        return _add(d_pf, d_pf_w), d_k, d_kd, d_r, d_t, d_sg, d_dsg

    def no_controller(operands):
        g_w, segs, dsegs = operands
        return _zeros(pf), jnp.zeros_like(x.k), jnp.zeros_like(x.kd), _zeros(r), jnp.zeros_like(t), _zeros(segs), _zeros(dsegs)

    def stage(carry, inp):
        cXk, cXv, g_pf, g_w, g_xk, g_xv, g_r, g_t = carry
        k_s, v_s, an, bs, is_first = inp
        # K_s = (v_s, a_s) enters x_{i+1} (weight dt b_s) and X_{s+1} (weight a_{s+1} dt)
        cKk = (dt * bs) * lk + (an * dt) * cXk
        cKv = (dt * bs) * lv + (an * dt) * cXv
        # the chain at the stage's point, and its reverse (used once the controller's
        # share of stage 1's cotangent is in)
        (segs, dsegs), chain_vjp = jax.vjp(_chain_at, robot, k_s, v_s)

        def acc(pf_, sg_, dsg_, k_, v_, w_):
            return _stage_acceleration(prob, robot_of(pf_), sg_, dsg_, k_, v_, w_)

        a_s, acc_vjp = jax.vjp(acc, pf, segs, dsegs, k_s, v_s, wrench)
        d_pf, d_sg, d_dsg, d_k, d_v, d_w = acc_vjp(cKv)
        # dt: x_{i+1} = x + dt sum b K, X_{s+1} = x + a_{s+1} dt K_s
        g_dt = bs * (jnp.vdot(lk, v_s) + jnp.vdot(lv, a_s)) + an * (jnp.vdot(cXk, v_s) + jnp.vdot(cXv, a_s))
        d_pf = _add(d_pf, split.parts(_dt_cotangent(params, g_dt))[0])
        g_w = _add(g_w, d_w)
        c_pf, c_k, c_kd, c_r, c_t, c_sg, c_dsg = lax.cond(is_first, controller, no_controller, (g_w, segs, dsegs))
        r_rob, r_k, r_v = chain_vjp((_add(d_sg, c_sg), _add(d_dsg, c_dsg)))
        d_pf = _add(_add(d_pf, c_pf), split.parts(_robot_cotangent(params, r_rob))[0])
        cXk_s = d_k + r_k + c_k
        cXv_s = d_v + cKk + r_v + c_kd
        return (cXk_s, cXv_s, _add(g_pf, d_pf), g_w, g_xk + cXk_s, g_xv + cXv_s, _add(g_r, c_r), g_t + c_t), None

    z = zeros_along(x.k, lk)
    init = (z, z, zeros_along(pf, lk), zeros_along(wrench, lk), lk, lv, zeros_along(r, lk), zeros_along(t, lk))
    (_, _, g_pf, _, g_xk, g_xv, g_r, g_t), _ = lax.scan(stage, init, (ks, vs, a_next, b, first), reverse=True)
    d_pf, d_sample = ref_vjp((_add(g_r, ct_r), g_t))
    return _add(g_pf, d_pf), type(x)(g_xk, g_xv), d_sample


def _dt_cotangent(params, g_dt):
    """A params-shaped cotangent with ``g_dt`` on ``dt`` and zeros elsewhere."""
    robot, ctrl_dyn, ref_dyn, dt, t0 = params
    return (_zeros(robot), _zeros(ctrl_dyn), _zeros(ref_dyn), g_dt.astype(dt.dtype), jnp.zeros_like(t0))


def _robot_cotangent(params, g_robot):
    robot, ctrl_dyn, ref_dyn, dt, t0 = params
    return (g_robot, _zeros(ctrl_dyn), _zeros(ref_dyn), jnp.zeros_like(dt), jnp.zeros_like(t0))


# ---------------------------------------------------------------------------
# The rollout
# ---------------------------------------------------------------------------


def rollout(prob: Problem, params, state0, samples):
    """``(states (N, ...), f, r, info)`` of the rollout (stacked over the N steps),
    with the reverse pass above.

    Args:
      prob: :class:`Problem`.
      params: ``(robot, ctrl_dyn, ref_dyn, dt, t0)``; the floating-point leaves are
        differentiated (the others get zero cotangents).
      state0: the initial :class:`pccjax.State`.
      samples: the per-step reference samples (a pytree with a leading axis N) or None.
    """
    split = _Split.of(params)
    pf, pn = split.parts(params)
    steps = prob.steps

    @jax.custom_vjp
    def run(pf, pn, state0, samples):
        return prob.forward(split.join(pf, pn), state0, samples)

    def fwd(pf, pn, state0, samples):
        params = split.join(pf, pn)

        def body(state, xs):
            i, sample = xs
            nxt, f, info, r, stages = prob.step(params, state, i, sample, True)
            return nxt, ((nxt, f, r, info), stages)

        _, (ys, stages) = lax.scan(body, state0, (jnp.arange(steps), samples))
        return ys, (pf, pn, state0, samples, ys[0], ys[1], stages)

    def bwd(res, ct):
        pf, pn, state0, samples, nxt, f, stages = res
        ct_nxt, ct_f, ct_r, ct_info = ct
        before = jax.tree.map(lambda a, b: jnp.concatenate([a[None], b[:-1]]), state0, nxt)

        def body(carry, inp):
            lam, g_pf = carry
            i, x, smp, f_i, st, c_nxt, c_f, c_r, c_info = inp
            d_pf, d_x, d_smp = _step_backward(
                prob, split, pf, pn, x, i, smp, f_i, st, _add(lam, c_nxt), c_f, c_r, c_info
            )
            return (d_x, _add(g_pf, d_pf)), d_smp

        idx = jnp.arange(steps, dtype=jnp.int32)
        (lam, g_pf), d_samples = lax.scan(
            body, zeros_along((state0, pf), ct_nxt.k), (idx, before, samples, f, stages, ct_nxt, ct_f, ct_r, ct_info),
            reverse=True,
        )
        zero_pn = [np.zeros(jnp.shape(x), jax.dtypes.float0) for x in pn]
        return g_pf, zero_pn, lam, d_samples

    run.defvjp(fwd, bwd)
    return run(pf, pn, state0, samples)
