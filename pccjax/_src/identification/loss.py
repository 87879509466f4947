"""The fitting losses as functions, and the cache of their compiled evaluations.

:func:`prepare` validates the arguments of :func:`fit_parameters` and turns a
record into the static :class:`LossKey`, the initial variables and the data
pytree (``aux``) a loss reads; :func:`loss_fn` is the loss for a key. Compiled
evaluations are cached in :data:`STEP_CACHE` per (key, robot structure, dtype)
(and per optimiser object for the optimiser steps of ``fit``), so fitting a
second record of the same shape does not recompile.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pccjax._src.common.batching import host_jit
from pccjax._src.model.robot import Robot
from pccjax._src.identification.data import MotionData, check_motion_data
from pccjax._src.identification.equation_error import check_formulation, equation_error_loss, regression
from pccjax._src.identification.options import FitOptions, check_fit_options
from pccjax._src.identification.params import METHODS, Spec, initial_u, make_spec, values_from_log, with_values
from pccjax._src.identification.rollout import check_q_scale, make_windows, rollout_jacobian, rollout_loss, rollout_value_and_grad


class Loss(NamedTuple):
    """A fitting loss and its variables (see :func:`make_loss`).

    Attributes:
      fn: pure, jittable ``fn(variables, aux) -> scalar`` (the compiled steps of
        :func:`fit_parameters` call it with the same ``aux``).
      variables: the initial variables: ``(u, x0)`` with ``u`` a dict
        name -> (n,) or (1,) log-values and ``x0`` ``(k0, kd0)`` (S, 3n) window
        initial states (rollout with ``free_initial_states``) or ``None``.
      aux: the pytree of data arrays the loss reads.
      to_robot: ``variables -> Robot``.
      value_and_grad: the jitted ``(variables, aux) -> (loss, grad)`` that
        :func:`fit_parameters` runs for optimisers without a line search (one
        compilation per static configuration, shared).
    """

    fn: Any
    variables: Any
    aux: Any
    to_robot: Any
    value_and_grad: Any


class LossKey(NamedTuple):
    """The static (hashable) configuration of a loss: what its compiled
    evaluations are cached by (``window``, ``free``, ``continuity``: rollout
    only; 0, False, 0.0 for the equation error)."""

    method: str
    spec: Spec
    window: int
    free: bool
    continuity: float


def loss_fn(robot_static, key: LossKey):
    """The loss ``(variables, (robot0, aux)) -> scalar`` for a static key.

    The rollout loss is a ``jax.custom_vjp``: evaluated alone it is a plain
    rollout; differentiated (by :func:`jax.grad` or inside an optimiser's line
    search) its gradient comes from the forward-mode Jacobian of
    :func:`rollout_jacobian` instead of reverse mode through the simulator.
    """
    if key.method == "rollout":
        args = (key.spec, key.window, key.free, key.continuity)

        @jax.custom_vjp
        def fn(variables, aux):
            robot0, w = aux
            return rollout_loss(robot0, *args, variables, w)

        def fwd(variables, aux):
            robot0, w = aux
            J = rollout_jacobian(robot0, *args, variables, w)
            value, grad = rollout_value_and_grad(key.spec, variables, J)
            return value, (grad, aux)

        def bwd(res, ct):
            grad, aux = res
            return jax.tree.map(lambda g: ct * g, grad), jax.tree.map(jnp.zeros_like, aux)

        fn.defvjp(fwd, bwd)

    else:

        def fn(variables, aux):
            _, reg = aux
            return equation_error_loss(key.spec, variables[0], reg)

    return fn


def make_loss(
    robot0: Robot,
    data: MotionData,
    *,
    options: FitOptions | None = None,
) -> Loss:
    """The loss :func:`fit_parameters` minimises, for inspection and testing.

    Args: as :func:`fit_parameters` (``options``' optimiser fields are not used).

    Returns:
      :class:`Loss`; ``loss.fn(loss.variables, loss.aux)`` is the loss at robot0.
    """
    o = check_fit_options(options)
    key, variables, aux = prepare(
        robot0, data, o.params, o.shared, o.method, o.window, o.free_initial_states, o.continuity,
        (o.filter_window, o.filter_order), o.q_scale, (o.formulation, o.kernel_window),
    )
    fn = loss_fn(robot0, key)
    spec = key.spec
    to_robot = lambda v: with_values(robot0, values_from_log(spec, v[0]))
    return Loss(
        fn=fn, variables=variables, aux=aux, to_robot=to_robot,
        value_and_grad=value_and_grad_fn(robot0, key),
    )


def prepare(robot0, data, params, shared, method, window, free, continuity, filt, q_scale=None,
            form=("acceleration", 200)):
    """Validates the arguments of :func:`fit_parameters` / :func:`make_loss` (all of
    them, before any computation) and builds the loss inputs.

    Args:
      filt: ``(filter_window, filter_order)``.
      form: ``(formulation, kernel_window)``.

    Returns:
      ``(key, variables, aux)``: the :class:`LossKey`, the initial variables
      ``(u0, x0)`` (``x0``: the measured window starts with free initial states,
      else None) and ``aux = (robot0, Windows or Regression)``.

    Raises:
      ValueError: any bad argument or record.
    """
    if not isinstance(robot0, Robot):
        raise ValueError(f"robot0: expected a Robot, got {type(robot0).__name__}")
    if method not in METHODS:
        raise ValueError(f"method: must be one of {METHODS}, got {method!r}")
    spec = make_spec(robot0, params, shared, method)
    fw, fo = filt
    if not isinstance(fw, (int, np.integer)) or fw % 2 != 1 or fw < 3:
        raise ValueError(f"filter_window: must be an odd int >= 3, got {fw!r}")
    if not isinstance(fo, (int, np.integer)) or not 2 <= fo < fw:
        raise ValueError(f"filter_order: must be an int with 2 <= order < filter_window, got {fo!r}")
    if method == "rollout":
        if isinstance(window, bool) or not isinstance(window, (int, np.integer)) or window < 1:
            raise ValueError(f"window: must be a positive int, got {window!r}")
        if not (isinstance(continuity, (int, float)) and continuity >= 0 and math.isfinite(continuity)):
            raise ValueError(f"continuity: must be a finite number >= 0, got {continuity!r}")
    q_scale = check_q_scale(q_scale, 3 * robot0.n_segments)
    check_formulation(*form)
    data = check_motion_data(data, robot0.n_segments)
    u0 = initial_u(robot0, spec)
    if method == "rollout":
        w = make_windows(data, int(window), robot0.dtype, filt, q_scale)
        x0 = (w.k0, w.kd0) if free else None
        key = LossKey(method, spec, int(window), bool(free), float(continuity))
        return key, (u0, x0), (robot0, w)
    reg = regression(robot0, data, spec, filt, form)
    key = LossKey(method, spec, 0, False, 0.0)
    return key, (u0, None), (robot0, reg)


STEP_CACHE: dict = {}
"""Compiled evaluations and optimiser steps, by static configuration (module docstring)."""


def rollout_eval_fn(robot0, key):
    """The cached, jitted ``(variables, aux) -> (loss, grad, RolloutJacobian)``."""
    cache_key = ("rollout_eval", key, jax.tree_util.tree_structure(robot0), robot0.dtype)
    hit = STEP_CACHE.get(cache_key)
    if hit is None:
        args = (key.spec, key.window, key.free, key.continuity)

        def evaluate(variables, aux):
            robot0, w = aux
            J = rollout_jacobian(robot0, *args, variables, w)
            value, grad = rollout_value_and_grad(key.spec, variables, J)
            return value, grad, J

        hit = STEP_CACHE[cache_key] = host_jit(evaluate)
    return hit


def value_and_grad_fn(robot0, key):
    """The cached ``(variables, aux) -> (loss, grad)`` for a static key (jitted;
    for the rollout, a view of :func:`rollout_eval_fn`: one compilation serves
    the first-order optimisers and Levenberg-Marquardt)."""
    cache_key = ("value_and_grad", key, jax.tree_util.tree_structure(robot0), robot0.dtype)
    hit = STEP_CACHE.get(cache_key)
    if hit is None:
        if key.method == "rollout":
            evaluate = rollout_eval_fn(robot0, key)

            def hit(variables, aux):
                value, grad, _ = evaluate(variables, aux)
                return value, grad

        else:
            hit = host_jit(jax.value_and_grad(loss_fn(robot0, key)))
        STEP_CACHE[cache_key] = hit
    return hit
