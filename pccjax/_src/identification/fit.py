"""The fitting driver: :func:`fit_parameters`, its result types, and the optimiser loops.

Parameters are optimised in log space (``value = exp(u)``), any subset of
:data:`FITTABLE`. The optimiser is any optax transformation (Adam by default;
:func:`optax.lbfgs`, with its zoom line search driven through
:func:`optax.value_and_grad_from_state`, converges in far fewer gradient
evaluations on these smooth least-squares losses) or the built-in
Levenberg-Marquardt solver of ``solvers``. Compiled optimiser steps are cached
per (loss key, optimiser object, robot structure), so a second fit with the same
optimiser object and a record of the same shape does not recompile.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from pccjax._src.common.batching import host_jit
from pccjax._src.model.robot import Robot
from pccjax._src.common.status import Status
from pccjax._src.identification.data import MotionData
from pccjax._src.identification.options import FitOptions, check_fit_options
from pccjax._src.identification.loss import STEP_CACHE, loss_fn, prepare, value_and_grad_fn
from pccjax._src.identification.params import values_from_log
from pccjax._src.identification.solvers import LEVENBERG_MARQUARDT, least_squares_problem, levenberg_marquardt, variables_from_theta


class FitStatus(NamedTuple):
    """How :func:`fit_parameters` ended.

    Attributes:
      converged: True if the gradient (inf-norm, log space) fell below ``gtol`` or
        the step below ``xtol`` (Levenberg-Marquardt also: no decrease left to
        round-off); False if ``steps`` ran out or the loss stopped being finite.
      steps: optimiser steps taken.
      loss: the loss at the returned parameters (dimensionless).
      grad_norm: inf-norm of the gradient there (log space).
      grad_evals: loss-and-gradient evaluations (line-search evaluations
        included; Levenberg-Marquardt: residual-Jacobian evaluations, rejected
        trials included).
      message: a one-line reason, specific to this run (which tolerance, at
        which step).
      status: the same outcome in the project's :class:`pccjax.Status`
        vocabulary: ``CONVERGED`` when ``converged``, ``NONFINITE`` when the fit
        stopped because the loss stopped being finite, ``NOT_CONVERGED``
        otherwise (the step budget ran out).
    """

    converged: bool
    steps: int
    loss: float
    grad_norm: float
    grad_evals: int
    message: str
    status: Status


def _outcome(converged: bool, nonfinite: bool) -> Status:
    """The :class:`Status` of a fit that ended as ``converged`` / ``nonfinite`` say."""
    if converged:
        return Status.CONVERGED
    return Status.NONFINITE if nonfinite else Status.NOT_CONVERGED


class FitResult(NamedTuple):
    """Result of :func:`fit_parameters`.

    Attributes:
      robot: the fitted robot (robot0 with the selected fields replaced).
      losses: (E,) NumPy loss at every evaluated iterate, the start first
        (Levenberg-Marquardt: at every accepted iterate).
      status: :class:`FitStatus`.
      history: dict name -> (E, n) NumPy parameter values at the same iterates.
    """

    robot: Robot
    losses: np.ndarray
    status: FitStatus
    history: dict


_DEFAULT_ADAM = optax.adam(optax.exponential_decay(3e-2, transition_steps=100, decay_rate=0.5))
"""The default optimiser: Adam on the log-parameters, step 0.03 halved every 100
steps (one module-level object, so its compiled steps are reused)."""


def _uses_linesearch(optimizer, state) -> bool:
    """Whether an optax state carries a line search (``optax.lbfgs``'s zoom)."""
    return optax.tree_utils.tree_get(state, "num_linesearch_steps", None) is not None


def _inf_norm(tree):
    """Largest absolute entry of a pytree."""
    return optax.tree_utils.tree_max(jax.tree.map(jnp.abs, tree))


def _step_fn(robot0, key, optimizer, linesearch):
    """One optimiser step ``(variables, state, aux) -> (new, state, value, |g|, |step|)``.

    Without a line search the loss and its gradient come from the executable of
    :func:`value_and_grad_fn` (shared with :func:`make_loss`) and the update is
    compiled on its own; with one (``optax.lbfgs``), the line search calls the loss
    inside the update, so both are compiled together.
    """
    cache_key = (key, optimizer, linesearch, jax.tree_util.tree_structure(robot0), robot0.dtype)
    hit = STEP_CACHE.get(cache_key)
    if hit is not None:
        return hit
    loss = loss_fn(robot0, key)
    extra = isinstance(optimizer, optax.GradientTransformationExtraArgs)

    if linesearch:

        @host_jit
        def step(variables, state, aux):
            f = lambda v: loss(v, aux)
            value, grad = optax.value_and_grad_from_state(f)(variables, state=state)
            updates, new_state = optimizer.update(
                grad, state, variables, value=value, grad=grad, value_fn=f
            )
            new = optax.apply_updates(variables, updates)
            return new, new_state, value, _inf_norm(grad), _inf_norm(updates)

    else:
        vg = value_and_grad_fn(robot0, key)

        @host_jit
        def update(variables, state, value, grad):
            if extra:
                updates, new_state = optimizer.update(grad, state, variables, value=value, grad=grad)
            else:
                updates, new_state = optimizer.update(grad, state, variables)
            new = optax.apply_updates(variables, updates)
            return new, new_state, _inf_norm(grad), _inf_norm(updates)

        def step(variables, state, aux):
            value, grad = vg(variables, aux)
            new, new_state, gnorm, snorm = update(variables, state, value, grad)
            return new, new_state, value, gnorm, snorm

    STEP_CACHE[cache_key] = step
    return step


def _fit_lm(robot0, key, variables, aux, steps, gtol, xtol) -> FitResult:
    """:func:`fit_parameters` with ``optimizer="levenberg_marquardt"``, on the
    inputs of :func:`prepare`; the best accepted iterate is returned."""
    spec = key.spec
    problem, theta0 = least_squares_problem(robot0, key, variables, aux)
    thetas, losses, converged, nsteps, value, gnorm, evals, message, nonfinite = levenberg_marquardt(
        problem, theta0, steps, gtol, xtol, sum(spec.sizes())
    )
    hist = {n: [] for n in spec.names}
    for th in thetas:
        vals = values_from_log(spec, variables_from_theta(spec, th, variables, robot0.dtype)[0])
        for n in spec.names:
            hist[n].append(np.asarray(vals[n]))
    best = int(np.nanargmin(np.where(np.isfinite(losses), losses, np.inf)))
    u = variables_from_theta(spec, thetas[best], variables, robot0.dtype)[0]
    robot = robot0.replace(**{n: np.asarray(v) for n, v in values_from_log(spec, u).items()})
    status = FitStatus(
        converged=converged, steps=nsteps, loss=float(losses[best]), grad_norm=gnorm,
        grad_evals=evals, message=message, status=_outcome(converged, nonfinite),
    )
    return FitResult(robot=robot, losses=np.asarray(losses), status=status,
                     history={n: np.stack(v) for n, v in hist.items()})


def fit_parameters(
    robot0: Robot,
    data: MotionData,
    *,
    options: FitOptions | None = None,
) -> FitResult:
    """Fits robot parameters to a motion record (eq. 1, curvature chart).

    Args:
      robot0: the initial guess (e.g. the nominal robot); the fields not in
        ``params`` stay as they are.
      data: :class:`MotionData` ``(t (T,), q (T, 3n), f (T, 4n), qd (T, 3n) or
        None)``, curvature chart, uniformly sampled.
      options: :class:`FitOptions` (default ``FitOptions()``): the parameters, the
        method and its settings, the optimiser and its stopping rules.

    Returns:
      :class:`FitResult` ``(robot, losses, status, history)``.

    Raises:
      ValueError: bad arguments or data (shapes, mismatched lengths, NaN/inf,
        time not strictly increasing or not uniform, non-positive initial
        values), all before any computation.
    """
    o = check_fit_options(options)
    optimizer, lm = _check_fit_arguments(o.optimizer, o.n_steps, o.gtol, o.xtol)
    key, variables, aux = prepare(
        robot0, data, o.params, o.shared, o.method, o.window, o.free_initial_states, o.continuity,
        (o.filter_window, o.filter_order), o.q_scale, (o.formulation, o.kernel_window),
    )
    if lm:
        return _fit_lm(robot0, key, variables, aux, o.n_steps, o.gtol, o.xtol)
    return _fit_optax(robot0, key, variables, aux, optimizer, o.n_steps, o.gtol, o.xtol)


def _check_fit_arguments(optimizer, steps, gtol, xtol):
    """Validates the optimiser arguments of :func:`fit_parameters`.

    Returns:
      ``(optimizer, lm)``: the optax transformation (``None``: the default Adam)
      or the string :data:`LEVENBERG_MARQUARDT`, and whether it is the latter.
    """
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 1:
        raise ValueError(f"n_steps: must be a positive int, got {steps!r}")
    for name, v in (("gtol", gtol), ("xtol", xtol)):
        if not (isinstance(v, (int, float)) and v >= 0):
            raise ValueError(f"{name}: must be a number >= 0, got {v!r}")
    if optimizer is None:
        optimizer = _DEFAULT_ADAM
    lm = isinstance(optimizer, str) and optimizer == LEVENBERG_MARQUARDT
    if not lm and not isinstance(optimizer, optax.GradientTransformation):
        raise ValueError(
            f"optimizer: expected an optax GradientTransformation or {LEVENBERG_MARQUARDT!r}, "
            f"got {type(optimizer).__name__}"
        )
    return optimizer, lm


def _fit_optax(robot0, key, variables, aux, optimizer, steps, gtol, xtol) -> FitResult:
    """:func:`fit_parameters` with an optax transformation, on the inputs of
    :func:`prepare`: one compiled step per iteration (:func:`_step_fn`), stopped on
    ``gtol``/``xtol``, a non-finite loss or the step budget; the best evaluated
    iterate is returned."""
    spec = key.spec
    state = optimizer.init(variables)
    linesearch = _uses_linesearch(optimizer, state)
    step = _step_fn(robot0, key, optimizer, linesearch)

    losses, hist = [], {n: [] for n in spec.names}
    best = (math.inf, variables, math.inf)
    evals, message, converged, k = 0, f"stopped after {steps} steps", False, 0
    nonfinite = False
    for k in range(steps):
        new, state, value, gnorm, snorm = step(variables, state, aux)
        value, gnorm, snorm = float(value), float(gnorm), float(snorm)
        if linesearch:
            evals += (1 if k == 0 else 0) + int(optax.tree_utils.tree_get(state, "num_linesearch_steps"))
        else:
            evals += 1
        losses.append(value)
        vals = values_from_log(spec, variables[0])
        for n in spec.names:
            hist[n].append(np.asarray(vals[n]))
        if not math.isfinite(value):
            message, nonfinite = f"loss not finite at step {k}", True
            break
        if value < best[0]:
            best = (value, variables, gnorm)
        if gnorm <= gtol:
            converged, message = True, f"gradient below gtol at step {k}"
            break
        if snorm <= xtol:
            converged, message = True, f"step below xtol at step {k}"
            break
        variables = new
    value, variables, gnorm = best
    robot = robot0.replace(**{n: np.asarray(v) for n, v in values_from_log(spec, variables[0]).items()})
    status = FitStatus(
        converged=converged,
        steps=k + 1 if not converged else k,
        loss=value,
        grad_norm=gnorm,
        grad_evals=evals,
        message=message,
        status=_outcome(converged, nonfinite),
    )
    return FitResult(
        robot=robot,
        losses=np.asarray(losses),
        status=status,
        history={n: np.stack(v) for n, v in hist.items()},
    )
