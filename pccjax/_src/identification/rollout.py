"""The rollout (output-error) loss: multiple shooting over windows of the record.

The record is cut into ``S = (T - 1) // W`` windows of ``W`` steps. Each window
is simulated with :func:`pccjax.simulate` (RK4 with the record's own step) from
the measured state at its start, driven by the measured chamber forces played
back by :class:`ForcePlayback` (zero-order hold, ``f[i]`` over
``[t_i, t_{i+1})``, as the simulator itself applies forces), and the simulated
configurations are compared with the measured ones, each coordinate divided by
its scale. A record produced by :func:`pccjax.simulate` is therefore reproduced
exactly by the true parameters.

Short windows keep the loss smooth and the gradient well conditioned on long or
lightly damped records, where one long open-loop rollout drifts. With free
initial states the window starts ``(k0, kd0)`` (S, 3n) each are variables too
(started from the data), tied together by a continuity penalty on the gap
between each window's end and the next window's start.

The gradient comes from forward mode: each window's trajectory depends on the P
log-parameters and on its own 6n-dimensional start only, so ``jax.jacfwd`` with
P (+ 6n) tangents per window, vmapped over the windows, gives the whole residual
Jacobian (:class:`RolloutJacobian`), from which the gradient ``J^T r`` follows.
It is exact, and it compiles much faster than reverse mode through the
checkpointed scans of the simulator.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pccjax._src.control.controller import State
from pccjax._src.model.robot import Robot
from pccjax._src.control.simulation import simulate
from pccjax._src.identification.data import MotionData, savgol
from pccjax._src.identification.params import values_from_log, with_values


class ForcePlayback(NamedTuple):
    """Open-loop controller playing back sampled chamber forces (a pytree).

    At time ``t`` it returns ``f[i]`` with ``i = round((t - t0) / dt)`` clipped to
    ``[0, N - 1]``. :func:`pccjax.simulate` calls the controller at
    ``t_i = t0 + i dt`` exactly, so step ``i`` is driven by ``f[i]`` (held over the
    step by the simulator's zero-order hold).

    Attributes:
      f: (N, 4n) chamber forces [N], one row per step.
      dt: scalar step [s] (the ``dt`` given to :func:`pccjax.simulate`).
      t0: scalar start time [s] (the simulator's ``t0``).
    """

    f: jax.Array
    dt: Any
    t0: Any = 0.0

    def __call__(self, robot: Robot, t, state: State, reference):
        """``(f[i] (4n,), ())``."""
        del robot, state, reference
        f = jnp.asarray(self.f)
        i = jnp.round((t - self.t0) / self.dt).astype(jnp.int32)
        return f[jnp.clip(i, 0, f.shape[0] - 1)], ()


class Windows(NamedTuple):
    """Multiple-shooting layout of a record (arrays; S windows of W steps).

    ``k0``, ``kd0`` are the measured starts (the Savitzky-Golay fit of ``q``
    without a measured ``qd``); ``q_scale`` (3n,) [rad, rad, m per segment] and
    ``v_scale`` (3n,) [the same per s] divide the configuration errors and the
    velocity continuity gaps.
    """

    k0: jax.Array  # (S, 3n) measured state at each window start
    kd0: jax.Array  # (S, 3n)
    f: jax.Array  # (S, W, 4n)
    q: jax.Array  # (S, W + 1, 3n) measured configurations over each window
    q_scale: jax.Array  # (3n,)
    v_scale: jax.Array  # (3n,)
    dt: jax.Array  # ()


def _scale(x):
    """Per-coordinate spread of a (T, m) signal, floored at 1e-6 of the largest."""
    s = np.std(x, axis=0)
    floor = max(1e-6 * float(s.max()), 1e-12)
    return np.maximum(s, floor)


def _error_scales(data_q, qd, q_scale):
    """``(q_scale, v_scale)`` (3n,) dividing the configuration errors and the
    continuity gaps of :func:`rollout_loss`.

    ``q_scale=None``: the spread of each coordinate of the record. Else the given
    scale (a scalar or (3n,), e.g. the sensor noise std), and the velocity gaps
    scaled by the velocity spread times ``q_scale`` / configuration spread, so that
    the continuity penalty keeps its weight against the errors.
    """
    spread_q, spread_v = _scale(data_q), _scale(qd)
    if q_scale is None:
        return spread_q, spread_v
    qs = np.broadcast_to(np.asarray(q_scale, np.float64), spread_q.shape)
    return qs, spread_v * qs / spread_q


def check_q_scale(q_scale, m):
    """Validates ``q_scale`` of :func:`fit_parameters` for ``m = 3n`` coordinates.

    Returns:
      None, or the scale as a float64 array (scalar or (m,)).

    Raises:
      ValueError: not a number or an (m,) array, or not finite and > 0.
    """
    if q_scale is None:
        return None
    try:
        a = np.asarray(q_scale, dtype=np.float64)
    except Exception:  # noqa: BLE001
        raise ValueError(f"q_scale: expected None, a number or a ({m},) array, got {q_scale!r}") from None
    if a.ndim > 1 or (a.ndim == 1 and a.shape[0] != m):
        raise ValueError(f"q_scale: expected None, a number or a ({m},) array, got shape {a.shape}")
    if not (np.all(np.isfinite(a)) and np.all(a > 0)):
        raise ValueError(f"q_scale: must be finite and > 0, got {a}")
    return a


def make_windows(data: MotionData, window: int, dtype, filt, q_scale=None) -> Windows:
    """Cuts a validated record into ``(T - 1) // window`` windows of ``window`` steps.

    Without a measured ``qd`` the window starts are taken from the
    Savitzky-Golay fit of ``q`` (``filt = (filter_window, filter_order)``): the
    smoothed configuration and its derivative, not the raw samples. With noisy
    data the starts should then be free: fixed starts carry the estimation
    error of the smoothed state into every window and bias the parameters,
    the weakly excited ones (the axial damping) most.

    Returns:
      :class:`Windows` of ``dtype`` arrays.

    Raises:
      ValueError: the window is longer than the record.
    """
    T = data.t.shape[0]
    dt = float((data.t[-1] - data.t[0]) / (T - 1))
    S = (T - 1) // window
    if S < 1:
        raise ValueError(f"window: {window} steps is longer than the record ({T - 1} steps)")
    starts = np.arange(S) * window
    if data.qd is not None:
        qd, k_start = data.qd, data.q[starts]
    else:
        # no measured velocity: the window initial states come from the
        # Savitzky-Golay fit, both the configuration (smoothed) and its velocity
        fw, fo = filt
        qs, qd, _ = savgol(data.q, dt, window=min(fw, T - (1 - T % 2)), order=fo)
        k_start = qs[starts]
    idx = starts[:, None] + np.arange(window + 1)[None, :]
    cast = lambda a: jnp.asarray(a, dtype)
    scales = _error_scales(data.q, qd, q_scale)
    return Windows(
        k0=cast(k_start),
        kd0=cast(qd[starts]),
        f=cast(data.f[idx[:, :-1]]),
        q=cast(data.q[idx]),
        q_scale=cast(scales[0]),
        v_scale=cast(scales[1]),
        dt=cast(dt),
    )


def _window_sim(robot0, spec, window, w: Windows):
    """``(u, k_start, kd_start, f) -> (W + 1, 6n)`` simulated ``(k, kd)`` over one window."""

    def sim(u, k_start, kd_start, f):
        robot = with_values(robot0, values_from_log(spec, u))
        traj = simulate(robot, ForcePlayback(f, w.dt), State(k_start, kd_start), dt=w.dt, n_steps=window)
        return jnp.concatenate([traj.k, traj.kd], axis=-1)

    return sim


def rollout_loss(robot0, spec, window, free, continuity, variables, w: Windows):
    """The rollout loss (value only; :func:`rollout_jacobian` gives its gradient).

    ``0.5 * mean(err^2)`` over the scaled configuration errors of every window
    (without the window's first sample when the starts are the data), plus, with
    free starts (``variables = (u, (k0, kd0))``), ``0.5 * continuity`` times the
    mean squared scaled gap between each window's end and the next start.
    Dimensionless.
    """
    u, x0 = variables
    k0, kd0 = (x0 if free else (w.k0, w.kd0))
    m = w.q.shape[-1]
    x = jax.vmap(lambda a, b, f: _window_sim(robot0, spec, window, w)(u, a, b, f))(k0, kd0, w.f)
    k, kd = x[..., :m], x[..., m:]  # (S, W + 1, 3n)
    err = (k - w.q) / w.q_scale[None, None, :]
    if not free:
        err = err[:, 1:]  # k[:, 0] is the data itself
    loss = 0.5 * jnp.mean(err**2)
    if free and k0.shape[0] > 1:
        gap_k = (k[:-1, -1] - k0[1:]) / w.q_scale[None, :]
        gap_v = (kd[:-1, -1] - kd0[1:]) / w.v_scale[None, :]
        loss = loss + 0.5 * continuity * (jnp.mean(gap_k**2) + jnp.mean(gap_v**2))
    return loss


class RolloutJacobian(NamedTuple):
    """Residuals of the rollout loss and their Jacobians, per window.

    ``loss = 0.5 * |err|^2 / err.size + 0.5 * c_gap * |gap|^2`` with
    ``c_gap = continuity / ((S - 1) 3n)``; the gap of window ``s`` also depends
    on the start of window ``s + 1``, through ``-gap_scale`` (diagonal).
    ``x`` stands for a window's own initial state ``(k0, kd0)`` (6n,).
    """

    err: jax.Array  # (S, W', 3n) normalised configuration errors (W' = W + 1 if free else W)
    err_u: jax.Array  # (S, W', 3n, P) d err / d u (log-parameters, spec order)
    err_x: Any  # (S, W', 3n, 6n) d err / d x or None (initial states not free)
    gap: Any  # (S - 1, 6n) normalised continuity gaps (k, kd) or None
    gap_u: Any  # (S - 1, 6n, P)
    gap_x: Any  # (S - 1, 6n, 6n) d gap_s / d x_s
    gap_scale: Any  # (6n,): d gap_s / d x_{s+1} = -diag(gap_scale)
    c_gap: Any  # () weight of |gap|^2


def rollout_jacobian(robot0, spec, window, free, continuity, variables, w: Windows) -> RolloutJacobian:
    """Residuals and their Jacobians by forward mode, one window at a time.

    Each window's trajectory depends on the P log-parameters and on its own
    6n-dimensional start only, so ``jax.jacfwd`` with P (+ 6n) tangents per
    window (vmapped over the windows) gives the whole Jacobian; it compiles
    much faster than reverse mode through the checkpointed scans of
    :func:`pccjax.simulate`, and is exact.
    """
    u, x0 = variables
    k0, kd0 = (x0 if free else (w.k0, w.kd0))
    S, _, m = w.q.shape
    sim = _window_sim(robot0, spec, window, w)

    def sim_twice(*a):  # the trajectory as the aux output too: one primal pass
        y = sim(*a)
        return y, y

    argnums = (0, 1, 2) if free else (0,)
    jac = jax.jacfwd(sim_twice, argnums=argnums, has_aux=True)
    jacs, x = jax.vmap(lambda a, b, f: jac(u, a, b, f))(k0, kd0, w.f)  # x: (S, W + 1, 6n)
    x_u = jnp.concatenate([jacs[0][name] for name in spec.names], axis=-1)  # (S, W + 1, 6n, P)
    x_x = jnp.concatenate([jacs[1], jacs[2]], axis=-1) if free else None  # (S, W + 1, 6n, 6n)
    qs = w.q_scale
    err = (x[..., :m] - w.q) / qs[None, None, :]
    err_u = x_u[..., :m, :] / qs[None, None, :, None]
    err_x = None if x_x is None else x_x[..., :m, :] / qs[None, None, :, None]
    if not free:
        err, err_u = err[:, 1:], err_u[:, 1:]
    gap = gap_u = gap_x = gap_scale = None
    c_gap = jnp.zeros((), err.dtype)
    if free and S > 1:
        gap_scale = 1.0 / jnp.concatenate([qs, w.v_scale])
        x_next = jnp.concatenate([k0[1:], kd0[1:]], axis=-1)
        gap = (x[:-1, -1] - x_next) * gap_scale[None, :]
        gap_u = x_u[:-1, -1] * gap_scale[None, :, None]
        gap_x = x_x[:-1, -1] * gap_scale[None, :, None]
        c_gap = jnp.asarray(continuity / ((S - 1) * m), err.dtype)
    return RolloutJacobian(err, err_u, err_x, gap, gap_u, gap_x, gap_scale, c_gap)


def rollout_value_and_grad(spec, variables, J: RolloutJacobian):
    """Loss and gradient (the pytree of ``variables``) from :class:`RolloutJacobian`."""
    u, x0 = variables
    n_err = J.err.size
    value = 0.5 * jnp.sum(J.err**2) / n_err
    g_u = jnp.einsum("swi,swip->p", J.err, J.err_u) / n_err
    g_x = None
    if J.err_x is not None:
        g_x = jnp.einsum("swi,swij->sj", J.err, J.err_x) / n_err  # (S, 6n)
    if J.gap is not None:
        value = value + 0.5 * J.c_gap * jnp.sum(J.gap**2)
        g_u = g_u + J.c_gap * jnp.einsum("si,sip->p", J.gap, J.gap_u)
        own = J.c_gap * jnp.einsum("si,sij->sj", J.gap, J.gap_x)
        nxt = -J.c_gap * J.gap * J.gap_scale[None, :]
        g_x = g_x + jnp.pad(own, ((0, 1), (0, 0))) + jnp.pad(nxt, ((1, 0), (0, 0)))
    grad_u, i = {}, 0
    for name, size in zip(spec.names, spec.sizes()):
        grad_u[name] = g_u[i : i + size]
        i += size
    if g_x is None:
        return value, (grad_u, None)
    m = x0[0].shape[-1]
    return value, (grad_u, (g_x[:, :m], g_x[:, m:]))
