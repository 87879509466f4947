"""The built-in Levenberg-Marquardt solver (``optimizer="levenberg_marquardt"``).

Both losses are sums of squares, ``loss = |r(theta)|^2 / 2``. The solver works
on the residual vector and its Jacobian: for the rollout, the forward-mode
per-window Jacobian (:class:`RolloutJacobian`) assembled into one dense matrix
over the log-parameters and the free window starts; for the equation error,
``A diag(z) / sqrt(M)`` at ``z = exp(theta)``. It uses Marquardt's column
scaling, Nielsen's damping update and a trust region of a factor ``e^0.5`` per
step on the parameters. It runs the one compiled Jacobian function and solves
the small normal equations with NumPy on the host, so nothing else is compiled,
and on these problems it converges in a handful of evaluations.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

from pccjax._src.identification.loss import rollout_eval_fn
from pccjax._src.identification.rollout import RolloutJacobian


LEVENBERG_MARQUARDT = "levenberg_marquardt"
"""``optimizer=`` value selecting the built-in Levenberg-Marquardt solver."""


def _theta(spec, variables):
    """The variables as one NumPy vector: log-parameters (spec order), then the
    window starts ``(k0_s, kd0_s)`` window by window (free initial states)."""
    u, x0 = variables
    parts = [np.asarray(u[name], np.float64).ravel() for name in spec.names]
    if x0 is not None:
        parts.append(np.concatenate([np.asarray(x0[0]), np.asarray(x0[1])], axis=1).ravel())
    return np.concatenate(parts)


def variables_from_theta(spec, theta, like, dtype):
    """Inverse of :func:`_theta` (``like``: variables of the same structure)."""
    u, i = {}, 0
    for name, size in zip(spec.names, spec.sizes()):
        u[name] = jnp.asarray(theta[i : i + size], dtype)
        i += size
    if like[1] is None:
        return u, None
    S, m = like[1][0].shape
    X = theta[i:].reshape(S, 2 * m)
    return u, (jnp.asarray(X[:, :m], dtype), jnp.asarray(X[:, m:], dtype))


def _rollout_residuals(P, J: RolloutJacobian):
    """Dense residual vector r and its Jacobian (loss = |r|^2 / 2) from the
    per-window blocks, columns in the order of :func:`_theta`."""
    err = np.asarray(J.err)
    S, Wp, m = err.shape
    se = 1.0 / math.sqrt(err.size)
    free = J.err_x is not None
    nx = 0 if not free else np.asarray(J.err_x).shape[-1]
    ncol = P + S * nx
    Je = np.zeros((S, Wp * m, ncol))
    Je[:, :, :P] = np.asarray(J.err_u).reshape(S, Wp * m, P) * se
    rows = [err.ravel() * se]
    if free:
        ex = np.asarray(J.err_x).reshape(S, Wp * m, nx) * se
        for s in range(S):
            Je[s, :, P + s * nx : P + (s + 1) * nx] = ex[s]
    blocks = [Je.reshape(S * Wp * m, ncol)]
    if J.gap is not None:
        sg = math.sqrt(float(J.c_gap))
        gap = np.asarray(J.gap)
        Jg = np.zeros((S - 1, nx, ncol))
        Jg[:, :, :P] = np.asarray(J.gap_u) * sg
        gx = np.asarray(J.gap_x) * sg
        nxt = -np.diag(np.asarray(J.gap_scale)) * sg
        for s in range(S - 1):
            Jg[s, :, P + s * nx : P + (s + 1) * nx] = gx[s]
            Jg[s, :, P + (s + 1) * nx : P + (s + 2) * nx] = nxt
        rows.append(gap.ravel() * sg)
        blocks.append(Jg.reshape((S - 1) * nx, ncol))
    return np.concatenate(rows), np.concatenate(blocks, axis=0)


def least_squares_problem(robot0, key, variables, aux):
    """``theta -> (loss, r, J)`` on the host (loss = |r|^2 / 2; r (M,), J (M, N)
    NumPy) and the start theta0 (N,), for the inputs of :func:`prepare`."""
    spec = key.spec
    P = sum(spec.sizes())
    dtype = robot0.dtype
    if key.method == "rollout":
        evaluate = rollout_eval_fn(robot0, key)

        def problem(theta):
            value, _, J = evaluate(variables_from_theta(spec, theta, variables, dtype), aux)
            r, Jm = _rollout_residuals(P, J)
            return float(value), r, Jm

    else:
        reg = aux[1]
        A, b = np.asarray(reg.A, np.float64), np.asarray(reg.b, np.float64)
        sc = 1.0 / math.sqrt(b.shape[0])

        def problem(theta):
            z = np.exp(theta)
            r = (A @ z + b) * sc
            return 0.5 * float(r @ r), r, A * (z * sc)[None, :]

    return problem, _theta(spec, variables)


def levenberg_marquardt(problem, theta, steps, gtol, xtol, n_log, max_log_step=0.5):
    """Levenberg-Marquardt with Marquardt's column scaling and Nielsen's damping
    update. Every step is one evaluation of ``(loss, r, J)``; a rejected trial
    raises the damping and is not an iterate.

    Args:
      problem: ``theta -> (loss, r, J)`` (:func:`least_squares_problem`).
      theta: (N,) start; its first ``n_log`` entries are log-parameters, whose
        step is limited to ``max_log_step`` (a factor ``e^0.5`` by default).
      steps, gtol, xtol: as :func:`fit_parameters`.

    Returns:
      ``(thetas, losses, converged, steps, loss, grad_norm, evals, message,
      nonfinite)``: the accepted iterates (start first) and their losses, then
      the fields of the status (``nonfinite``: stopped because the loss was not
      finite).
    """
    value, r, J = problem(theta)
    evals, lam, nu = 1, 1e-3, 2.0
    thetas, losses = [theta], [value]
    converged, message, k = False, f"stopped after {steps} steps", 0
    nonfinite = False
    gnorm = math.inf
    for k in range(steps):
        if not math.isfinite(value):
            message, nonfinite = f"loss not finite at step {k}", True
            break
        g = J.T @ r
        gnorm = float(np.max(np.abs(g)))
        if gnorm <= gtol:
            converged, message = True, f"gradient below gtol at step {k}"
            break
        d = np.sqrt(np.sum(J**2, axis=0))
        d = np.maximum(d, 1e-12 * max(float(d.max()), 1e-300))
        Js = J / d[None, :]
        A, gs = Js.T @ Js, Js.T @ r
        y = -np.linalg.solve(A + lam * np.eye(A.shape[0]), gs)
        step = y / d
        big = float(np.max(np.abs(step[:n_log]))) / max_log_step
        if big > 1.0:  # a trust region on the log-parameters: at most a factor e^0.5
            y, step = y / big, step / big
        if float(np.max(np.abs(step))) <= xtol:
            converged, message = True, f"step below xtol at step {k}"
            break
        predicted = -(gs @ y) - 0.5 * (y @ A @ y)
        trial = theta + step
        value2, r2, J2 = problem(trial)
        evals += 1
        rho = (value - value2) / predicted if predicted > 0 and math.isfinite(value2) else -1.0
        if rho > 0:
            theta, value, r, J = trial, value2, r2, J2
            thetas.append(theta)
            losses.append(value)
            lam *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
            nu = 2.0
        else:
            lam *= nu
            nu *= 2.0
            if lam > 1e16:
                converged = True
                message = f"no decrease at step {k} (the loss is stationary to round-off)"
                break
    return (thetas, losses, converged, (k + 1 if not converged else k), float(value), gnorm, evals,
            message, nonfinite)
