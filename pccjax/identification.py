"""Differentiable identification of the robot's parameters from measured motion.

The model is eq. 1 of the paper in the curvature chart ``k = (kx, ky, dL)`` per
segment (the chart of :func:`pccjax.simulate`, design.md section 3)::

    g(k) f = B(k) kdd + C(k, kd) kd + G(k) + K k + D kd                    (eq. 1)

Two ways of fitting it to a record :class:`MotionData` ``(t, q, f, qd)``:

``method="rollout"`` (output error)
  The record is cut into windows of ``window`` steps. Each window is simulated with
  :func:`pccjax.simulate` from the measured state at its start, driven by the
  measured chamber forces played back by :class:`ForcePlayback` (zero-order hold,
  ``f[i]`` over ``[t_i, t_{i+1})``, as :func:`pccjax.simulate` itself applies
  forces), and the simulated configurations are compared with the measured ones.
  Short windows (multiple shooting) keep the loss smooth and the gradient well
  conditioned on long or lightly damped records, where one long open-loop rollout
  drifts. With ``free_initial_states=True`` the window initial states are
  optimisation variables too (started from the data), tied together by a
  continuity penalty on the gap between each window's end and the next window's
  start. Without a measured ``qd`` the window starts are taken from the
  Savitzky-Golay fit of ``q`` (smoothed configuration and its derivative), not
  from the raw samples. With noisy data the starts should be free: fixed starts
  carry the estimation error of the smoothed state into every window and bias
  the parameters (measured on the test record, 1 mm noise, 1 s: axial damping
  -51 % with fixed starts, +3 % free, 0.2 % for the other parameters; free on
  the whole 3 s record, every parameter within 0.72 %). The
  integrator is :func:`pccjax.simulate`'s RK4 with the record's own step, so a
  record produced by :func:`pccjax.simulate` is reproduced exactly by the true
  parameters.

  The gradient is computed by forward mode: each window's trajectory depends on
  the P log-parameters and on its own 6n-dimensional start only, so
  ``jax.jacfwd`` with P (+ 6n) tangents per window, vmapped over the windows,
  gives the whole residual Jacobian, from which the gradient ``J^T r`` follows.
  It is exact, and it compiles several times faster than reverse mode through
  the checkpointed scans of the simulator (measured, one segment, 4 windows of
  50 steps, XLA O0, 2 loaded cores: 12 s trace + 17-31 s compile against 16 s +
  96 s for ``jax.value_and_grad``). The rollout loss is a ``jax.custom_vjp`` so
  that ``jax.grad`` of it (inside an optax line search, say) uses the same
  forward-mode gradient.

``method="equation_error"``
  Eq. 1 is evaluated at every sample with ``k``, ``kd``, ``kdd`` from a
  Savitzky-Golay (local polynomial) filter of the measured ``q`` (:func:`savgol`),
  and its residual is minimised. A measured ``qd`` is not used here: under the
  zero-order hold the velocity has a kink at every sample, and its sampled
  values alias into the filtered derivative (an O(dt^2) bias), whereas ``q`` is
  smooth enough. Under the hold ``kdd`` jumps at each sample; the filter sees the
  trajectory's smooth part, whose acceleration at ``t_i`` is the mean of the
  held accelerations over ``[t_{i-1}, t_i]``. As eq. 1 is affine in ``f`` at
  fixed ``(k, kd)``, it is paired with the force
  ``(-f[i-2] + 13 f[i-1] + 13 f[i] - f[i+1]) / 24`` (that mean to O(dt^4); the
  plain ``(f[i-1] + f[i]) / 2`` leaves an O(dt^2) bias, about 1e-4 relative in
  the parameters at 1 kHz). Samples within half a filter window of either end
  are dropped. Every fittable parameter of this method
  enters eq. 1 linearly (``B``, ``C``, ``G`` are linear in each segment's mass,
  ``K`` in the stiffnesses, ``D`` in the dampings, ``g f`` in ``delta``), so the
  residual is an affine function ``A theta + b`` of the parameter values; ``A``
  is evaluated once by forward mode and the gradient fit runs on it, which is
  fast. The same system solved by linear least squares is
  :func:`equation_error_lstsq` (no optimiser; a reference and an initial guess).

  ``formulation="momentum"`` (the default is ``"acceleration"``, the form above)
  needs no accelerations. With ``p = B(k) kd`` and ``T = kd^T B kd / 2``, and the
  Christoffel ``C``, eq. 1 reads ``dp/dt = h`` with
  ``h = g(k) f - G - K k - D kd + dT/dk``. Integrated against a smooth kernel
  ``w`` that vanishes at both ends (``sin^4`` over ``kernel_window`` samples,
  kernels overlapping by half), ``int (w h + w' p) dt = 0`` by parts: one
  residual per kernel and coordinate, still affine in the parameter values, from
  ``k`` and ``kd`` only (Savitzky-Golay value and first derivative, so a narrow
  filter suffices). The force held over each step is integrated with the same
  4-point weights as above (exact to O(dt^4) here). On noisy records a second
  derivative of ``q`` amplifies the noise, and a filter wide enough to suppress it
  distorts the motion: on the two-segment records of ``experiments/identify.py``
  (1 mm noise) the acceleration form was measured 14-320 % off (base bending
  stiffness, windows 101-301 samples; the weak direction: that stiffness's torque
  is a few percent of the gravity torque of both segments on the base), the
  momentum form 0.5-5 % (filter 21, kernel 200, seeds 0-2). Noise-free, both
  are exact to the round-off of the fit.

Parameters are optimised in log space (``value = exp(u)``, so they stay positive
and the gradient is scale free), any subset of :data:`FITTABLE`, each either per
segment ((n,) values) or shared by all segments (one value). The optimiser is any
optax transformation: Adam by default; :func:`optax.lbfgs` (with its zoom line
search, driven through :func:`optax.value_and_grad_from_state`) converges in far
fewer gradient evaluations on these smooth least-squares losses. Both losses
are sums of squares, and ``optimizer="levenberg_marquardt"`` (the string
:data:`LEVENBERG_MARQUARDT`) selects a built-in Levenberg-Marquardt solver on
the residual Jacobian (the forward-mode one above for the rollout, ``A diag(z)``
for the equation error), with Marquardt's column scaling, Nielsen's damping
update and a trust region of a factor ``e^0.5`` per step on the parameters. It
runs the one compiled Jacobian function and solves the small normal equations
with NumPy on the host, so nothing else is compiled, and it converges in a
handful of evaluations (measured: equation error 5, rollout noise-free 6 with
fixed starts, 30 with free starts from the nominal guess, 9-15 for the noisy
record from the equation-error fit), where L-BFGS needed tens to hundreds and its line
search must be compiled with the loss inside it.

The losses are pure, jittable functions of the parameters; :func:`make_loss`
exposes them. Compiled steps are cached per (method, robot structure, parameter
selection, record and window sizes, optimiser object): fitting a second record of
the same shape with the same optimiser object does not recompile.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from . import _chain
from ._batching import host_jit
from ._control import State, compensation_torque
from ._dynamics import damping_diag, node_weights, stiffness_diag
from ._robot import Robot
from ._simulation import applied_forces, simulate

LINEAR_PARAMETERS = (
    "mass",
    "bend_stiffness",
    "axial_stiffness",
    "bend_damping",
    "axial_damping",
    "delta",
)
"""Parameters that enter eq. 1 linearly (fittable by both methods)."""

FITTABLE = LINEAR_PARAMETERS + ("rest_length",)
"""Parameters :func:`fit_parameters` can fit (``rest_length``: rollout only)."""

DEFAULT_PARAMETERS = ("mass", "bend_stiffness", "axial_stiffness", "bend_damping", "axial_damping")

METHODS = ("rollout", "equation_error")


# ---------------------------------------------------------------------------
# Data
# ---------------------------------------------------------------------------


class MotionData(NamedTuple):
    """A sampled motion record (a pytree), curvature chart.

    Attributes:
      t: (T,) sample times [s], strictly increasing and uniformly spaced.
      q: (T, 3n) measured configurations in the curvature chart ``(kx, ky, dL)``
        per segment [rad, rad, m] (:func:`pccjax.to_curvature` converts paper-chart
        ``(phi, theta, dL)`` data).
      f: (T, 4n) chamber forces [N]; ``f[i]`` is applied over ``[t_i, t_{i+1})``
        (zero-order hold; ``f[T-1]`` is not used by the rollout).
      qd: (T, 3n) measured velocities, or ``None``. Used only by the rollout,
        for the window initial velocities (``None``: estimated by :func:`savgol`
        from ``q``); the equation error differentiates ``q``.
    """

    t: Any
    q: Any
    f: Any
    qd: Any = None


def motion_data_from_trajectory(traj, *, with_velocity: bool = True) -> MotionData:
    """A :class:`MotionData` from a :class:`pccjax.Trajectory`.

    ``traj.f`` has one sample fewer than ``traj.t`` (the force held over each step);
    its last row is repeated so that ``f`` has ``T`` rows.

    Args:
      traj: a :class:`pccjax.Trajectory` (``t`` (N+1,), ``k``, ``kd`` (N+1, 3n),
        ``f`` (N, 4n)).
      with_velocity: keep ``traj.kd`` as the measured velocity (else ``qd=None``).

    Returns:
      :class:`MotionData` with NumPy arrays.
    """
    f = np.asarray(traj.f)
    f = np.concatenate([f, f[-1:]], axis=0)
    return MotionData(
        t=np.asarray(traj.t),
        q=np.asarray(traj.k),
        f=f,
        qd=np.asarray(traj.kd) if with_velocity else None,
    )


def _float_array(x, name):
    try:
        a = np.asarray(x)
    except Exception as e:  # noqa: BLE001
        raise ValueError(f"{name}: not an array ({e})") from None
    if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
        raise ValueError(f"{name}: expected real numbers, got dtype {a.dtype}")
    if np.isnan(a).any():
        raise ValueError(f"{name}: contains NaN")
    if not np.isfinite(a).all():
        raise ValueError(f"{name}: contains inf")
    return a.astype(np.float64)


def check_motion_data(data: MotionData, n_segments: int) -> MotionData:
    """Validates a record for an ``n_segments`` robot (before any computation).

    Returns:
      the record with float64 NumPy arrays.

    Raises:
      ValueError: not a :class:`MotionData`; wrong shapes or mismatched lengths;
        NaN or inf; fewer than 3 samples; times not strictly increasing or not
        uniformly spaced (relative spread of the steps above 1e-6, or above the
        round-off of the times' own dtype).
    """
    if not isinstance(data, MotionData):
        raise ValueError(f"data: expected MotionData(t, q, f, qd), got {type(data).__name__}")
    m = 3 * n_segments
    t_eps = np.finfo(np.asarray(data.t).dtype).eps if np.issubdtype(np.asarray(data.t).dtype, np.floating) else 0.0
    t = _float_array(data.t, "data.t")
    q = _float_array(data.q, "data.q")
    f = _float_array(data.f, "data.f")
    qd = None if data.qd is None else _float_array(data.qd, "data.qd")
    if t.ndim != 1:
        raise ValueError(f"data.t: expected shape (T,), got {t.shape}")
    T = t.shape[0]
    if T < 3:
        raise ValueError(f"data.t: need at least 3 samples, got {T}")
    if q.shape != (T, m):
        raise ValueError(f"data.q: expected shape ({T}, {m}) (len(t) samples of 3n), got {q.shape}")
    if f.shape != (T, 4 * n_segments):
        raise ValueError(
            f"data.f: expected shape ({T}, {4 * n_segments}) (len(t) samples of 4n), got {f.shape}"
        )
    if qd is not None and qd.shape != (T, m):
        raise ValueError(f"data.qd: expected shape ({T}, {m}) or None, got {qd.shape}")
    steps = np.diff(t)
    if not np.all(steps > 0):
        i = int(np.argmax(steps <= 0))
        raise ValueError(f"data.t: must be strictly increasing; t[{i + 1}] = {t[i + 1]} <= t[{i}] = {t[i]}")
    dt = (t[-1] - t[0]) / (T - 1)
    spread = np.abs(steps - dt).max() / dt
    # round-off of the stored times (float32 times of a long record) is not spread
    tol = max(1e-6, 64.0 * t_eps * float(np.abs(t).max()) / dt)
    if spread > tol:
        raise ValueError(
            f"data.t: must be uniformly spaced (relative spread of the steps {spread:.2e} > {tol:.1e})"
        )
    return MotionData(t=t, q=q, f=f, qd=qd)


# ---------------------------------------------------------------------------
# Savitzky-Golay filter (NumPy, host side)
# ---------------------------------------------------------------------------


def _savgol_coefficients(window: int, order: int, at: int):
    """(3, window) weights giving value, 1st and 2nd derivative (per sample^k) of the
    least-squares polynomial of degree ``order`` through ``window`` samples,
    evaluated at sample ``at`` of the window."""
    x = np.arange(window, dtype=np.float64) - at
    V = x[:, None] ** np.arange(order + 1)[None, :]
    P = np.linalg.pinv(V)  # (order+1, window): polynomial coefficients
    c = np.zeros((3, window))
    c[0] = P[0]
    if order >= 1:
        c[1] = P[1]
    if order >= 2:
        c[2] = 2.0 * P[2]
    return c


def savgol(y, dt: float, *, window: int, order: int):
    """Local polynomial (Savitzky-Golay) smoothing and differentiation.

    Each sample gets the least-squares polynomial of degree ``order`` through the
    ``window`` samples centred on it (for the first and last ``window // 2``
    samples, through the first / last ``window`` samples, as ``mode="interp"`` of
    ``scipy.signal.savgol_filter``). Pure NumPy.

    Args:
      y: (T, ...) uniformly sampled signal.
      dt: sample step [s], > 0.
      window: odd number of samples, ``order < window <= T``.
      order: polynomial degree, >= 2.

    Returns:
      ``(y_smooth, yd, ydd)``, each (T, ...): the polynomial's value, first and
      second time derivative at each sample.
    """
    y = np.asarray(y, dtype=np.float64)
    T = y.shape[0]
    if not isinstance(window, (int, np.integer)) or window % 2 != 1 or window < 3:
        raise ValueError(f"window: must be an odd int >= 3, got {window!r}")
    if not isinstance(order, (int, np.integer)) or order < 2 or order >= window:
        raise ValueError(f"order: must be an int with 2 <= order < window, got {order!r}")
    if window > T:
        raise ValueError(f"window: {window} is longer than the record ({T} samples)")
    if not (dt > 0 and math.isfinite(dt)):
        raise ValueError(f"dt: must be finite and > 0, got {dt}")
    h = window // 2
    flat = y.reshape(T, -1)
    out = np.empty((3, T, flat.shape[1]))
    c = _savgol_coefficients(window, order, h)
    # interior: sliding windows (T - 2h, window, m)
    idx = np.arange(T - 2 * h)[:, None] + np.arange(window)[None, :]
    out[:, h : T - h] = np.einsum("dw,iwm->dim", c, flat[idx])
    for i in range(h):
        ce = _savgol_coefficients(window, order, i)
        out[:, i] = ce @ flat[:window]
        ce = _savgol_coefficients(window, order, window - 1 - i)
        out[:, T - 1 - i] = ce @ flat[T - window :]
    out[1] /= dt
    out[2] /= dt * dt
    shape = (T,) + y.shape[1:]
    return out[0].reshape(shape), out[1].reshape(shape), out[2].reshape(shape)


# ---------------------------------------------------------------------------
# Parameter selection and log-space parametrisation
# ---------------------------------------------------------------------------


class _Spec(NamedTuple):
    """Static description of the fitted parameters (hashable)."""

    names: tuple
    shared: tuple  # bool per name
    n: int

    def sizes(self):
        return tuple(1 if s else self.n for s in self.shared)


def _make_spec(robot0: Robot, params, shared, method) -> _Spec:
    if isinstance(params, str):
        params = (params,)
    params = tuple(params)
    if not params:
        raise ValueError("params: select at least one parameter")
    allowed = LINEAR_PARAMETERS if method == "equation_error" else FITTABLE
    for p in params:
        if p not in allowed:
            raise ValueError(
                f"params: {p!r} cannot be fitted by method={method!r}; choose from {allowed}"
            )
    if len(set(params)) != len(params):
        raise ValueError(f"params: duplicated names in {params}")
    if shared is True:
        shared = params
    elif shared is False or shared is None:
        shared = ()
    elif isinstance(shared, str):
        shared = (shared,)
    shared = tuple(shared)
    for s in shared:
        if s not in params:
            raise ValueError(f"shared: {s!r} is not among the fitted params {params}")
    for p in params:
        v = np.asarray(getattr(robot0, p))
        if not np.all(v > 0):
            raise ValueError(
                f"robot0.{p}: initial values must be > 0 to be fitted in log space, got {v}"
            )
    return _Spec(params, tuple(p in shared for p in params), robot0.n_segments)


def _initial_u(robot0: Robot, spec: _Spec):
    """Log-space initial point: a dict name -> (n,) or (1,) (shared: log of the
    geometric mean of robot0's values)."""
    u = {}
    for name, sh in zip(spec.names, spec.shared):
        v = jnp.log(jnp.asarray(getattr(robot0, name)))
        u[name] = jnp.mean(v, keepdims=True) if sh else v
    return u


def _values(spec: _Spec, u):
    """Parameter values (n,) per name from the log-space variables."""
    return {
        name: jnp.broadcast_to(jnp.exp(u[name]), (spec.n,)) if sh else jnp.exp(u[name])
        for name, sh in zip(spec.names, spec.shared)
    }


def _with_values(robot0: Robot, values) -> Robot:
    """robot0 with some fields replaced (no validation: values may be tracers)."""
    r = dataclasses.replace(robot0)  # a copy
    for k, v in values.items():
        object.__setattr__(r, k, v)
    return r


def robot_from_log_parameters(robot0: Robot, u) -> Robot:
    """The robot for log-space variables ``u`` (a dict name -> (n,) or (1,) array),
    as optimised by :func:`fit_parameters` (``value = exp(u)``; a (1,) entry is
    shared by all segments). Jittable."""
    n = robot0.n_segments
    vals = {
        k: jnp.broadcast_to(jnp.exp(jnp.asarray(v)), (n,)) for k, v in u.items()
    }
    return _with_values(robot0, vals)


# ---------------------------------------------------------------------------
# Rollout (output error) loss
# ---------------------------------------------------------------------------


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


class _Windows(NamedTuple):
    """Multiple-shooting layout of a record (arrays; S windows of W steps)."""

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
    continuity gaps of :func:`_rollout_loss`.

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


def _check_q_scale(q_scale, m):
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


def _windows(data: MotionData, window: int, dtype, filt, q_scale=None) -> _Windows:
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
    return _Windows(
        k0=cast(k_start),
        kd0=cast(qd[starts]),
        f=cast(data.f[idx[:, :-1]]),
        q=cast(data.q[idx]),
        q_scale=cast(scales[0]),
        v_scale=cast(scales[1]),
        dt=cast(dt),
    )


def _window_sim(robot0, spec, window, w: _Windows):
    """``(u, k_start, kd_start, f) -> (W + 1, 6n)`` simulated ``(k, kd)`` over one window."""

    def sim(u, k_start, kd_start, f):
        robot = _with_values(robot0, _values(spec, u))
        traj = simulate(robot, ForcePlayback(f, w.dt), State(k_start, kd_start), dt=w.dt, steps=window)
        return jnp.concatenate([traj.k, traj.kd], axis=-1)

    return sim


def _rollout_loss(robot0, spec, window, free, continuity, variables, w: _Windows):
    """The rollout loss (value only; :func:`_rollout_jacobian` gives its gradient)."""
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


class _RolloutJacobian(NamedTuple):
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


def _rollout_jacobian(robot0, spec, window, free, continuity, variables, w: _Windows) -> _RolloutJacobian:
    """Residuals and their Jacobians by forward mode, one window at a time.

    Each window's trajectory depends on the P log-parameters and on its own
    6n-dimensional start only, so ``jax.jacfwd`` with P (+ 6n) tangents per
    window (vmapped over the windows) gives the whole Jacobian; it compiles
    several times faster than reverse mode through the checkpointed scans of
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
    return _RolloutJacobian(err, err_u, err_x, gap, gap_u, gap_x, gap_scale, c_gap)


def _rollout_value_and_grad(spec, variables, J: _RolloutJacobian):
    """Loss and gradient (the pytree of ``variables``) from :class:`_RolloutJacobian`."""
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


# ---------------------------------------------------------------------------
# Equation-error loss
# ---------------------------------------------------------------------------


class _Regression(NamedTuple):
    """Weighted affine residual ``A z + b`` of eq. 1 in the parameter values z."""

    A: jax.Array  # (M, P)
    b: jax.Array  # (M,)


def _eq1_residual(robot: Robot, k, kd, kdd, f):
    """``B kdd + C kd + G + K k + D kd - g f`` at one sample (3n,), curvature chart."""
    lhs = compensation_torque(robot, k, kd, kd, kdd, "curvature")
    lhs = lhs + stiffness_diag(robot, "curvature") * k + damping_diag(robot, k, "curvature") * kd
    return lhs - applied_forces(robot, k, f)


def _flat_values(spec, z):
    """Split the concatenated values z (P,) into (n,) arrays per name."""
    out, i = {}, 0
    for name, size in zip(spec.names, spec.sizes()):
        out[name] = jnp.broadcast_to(z[i : i + size], (spec.n,))
        i += size
    return out


def _residual_all(robot0, spec, z, k, kd, kdd, f, weight):
    robot = _with_values(robot0, _flat_values(spec, z))
    r = jax.vmap(lambda a, b, c, d: _eq1_residual(robot, a, b, c, d))(k, kd, kdd, f)
    return (r / weight[None, :]).reshape(-1)


def _regression_impl(robot0, k, kd, kdd, f, weight, z0, *, spec):
    fn = lambda z: _residual_all(robot0, spec, z, k, kd, kdd, f, weight)
    r0, lin = jax.linearize(fn, z0)
    A = jax.vmap(lin, out_axes=1)(jnp.eye(z0.shape[0], dtype=z0.dtype))
    return _Regression(A=A, b=r0 - A @ z0)


_regression_jit = jax.jit(_regression_impl, static_argnames=("spec",))


def _z_from_u(spec, u):
    return jnp.concatenate([jnp.exp(u[name]) for name in spec.names])


def _equation_error_loss(spec, u, reg: _Regression):
    r = reg.A @ _z_from_u(spec, u) + reg.b
    return 0.5 * jnp.mean(r**2)


def _equation_error_samples(data: MotionData, filt, dtype):
    """Filtered (k, kd, kdd) and paired forces (module docstring) on the interior samples."""
    fw, fo = filt
    T = data.t.shape[0]
    dt = float((data.t[-1] - data.t[0]) / (T - 1))
    if fw > T - 2:
        raise ValueError(f"filter_window: {fw} samples leaves no interior sample of a {T}-sample record")
    h = fw // 2
    ks, kd, kdd = savgol(data.q, dt, window=fw, order=fo)
    lo, hi = max(h, 2), T - max(h, 1)
    f = data.f
    fbar = (
        -f[lo - 2 : hi - 2] + 13.0 * f[lo - 1 : hi - 1] + 13.0 * f[lo:hi] - f[lo + 1 : hi + 1]
    ) / 24.0
    sl = slice(lo, hi)
    cast = lambda a: jnp.asarray(a, dtype)
    return cast(ks[sl]), cast(kd[sl]), cast(kdd[sl]), cast(fbar)


_applied_batch = jax.jit(jax.vmap(applied_forces, in_axes=(None, 0, 0)))


def _regression(robot0: Robot, data: MotionData, spec: _Spec, filt, form=("acceleration", 200)):
    dtype = robot0.dtype
    if form[0] == "momentum":
        z0 = jnp.concatenate(
            [
                jnp.mean(getattr(robot0, n), keepdims=True) if s else jnp.asarray(getattr(robot0, n))
                for n, s in zip(spec.names, spec.shared)
            ]
        ).astype(dtype)
        return _momentum_regression(robot0, data, spec, filt, int(form[1]), z0)
    k, kd, kdd, fbar = _equation_error_samples(data, filt, dtype)
    # row weights: the spread of the measured generalized force per coordinate
    tau = np.asarray(_applied_batch(robot0, k, fbar))
    weight = jnp.asarray(np.sqrt(np.mean(tau**2, axis=0)) + 1e-12, dtype)
    weight = jnp.maximum(weight, 1e-6 * jnp.max(weight))
    z0 = jnp.concatenate(
        [
            jnp.mean(getattr(robot0, n), keepdims=True) if s else jnp.asarray(getattr(robot0, n))
            for n, s in zip(spec.names, spec.shared)
        ]
    ).astype(dtype)
    return _regression_jit(robot0, k, kd, kdd, fbar, weight, z0, spec=spec)


def _momentum_sample(robot: Robot, k, kd, f):
    """``(p, h)`` (3n,) at one sample: the momentum ``p = B(k) kd`` and the force
    ``h = g(k) f - G(k) - K k - D kd + dT/dk`` with ``T = kd^T B(k) kd / 2``, so
    that eq. 1 reads ``dp/dt = h`` (curvature chart)."""
    s, mw = node_weights(robot, k.dtype)
    mass = lambda x: _chain.mass_matrix(robot, _chain.segments(robot, x, "curvature", s), mw)
    segs = _chain.segments(robot, k, "curvature", s)
    B = _chain.mass_matrix(robot, segs, mw)
    dT = jax.grad(lambda x: 0.5 * kd @ (mass(x) @ kd))(k)
    h = (
        applied_forces(robot, k, f)
        - _chain.gravity(robot, segs)
        - stiffness_diag(robot, "curvature") * k
        - damping_diag(robot, k, "curvature") * kd
        + dT
    )
    return B @ kd, h


def _momentum_impl(robot0, k, kd, f, z0, *, spec):
    """Per-sample affine maps of the parameter values: ``p = Ap z + bp``,
    ``h = Ah z + bh`` ((T, 3n, P) and (T, 3n))."""

    def fn(z):
        robot = _with_values(robot0, _flat_values(spec, z))
        return jax.vmap(lambda a, b, c: _momentum_sample(robot, a, b, c))(k, kd, f)

    (p0, h0), lin = jax.linearize(fn, z0)
    Ap, Ah = jax.vmap(lin, out_axes=-1)(jnp.eye(z0.shape[0], dtype=z0.dtype))
    return Ap, p0 - Ap @ z0, Ah, h0 - Ah @ z0


_momentum_jit = jax.jit(_momentum_impl, static_argnames=("spec",))


def _momentum_regression(robot0: Robot, data: MotionData, spec: _Spec, filt, kernel: int, z0):
    """Eq. 1 in momentum form, integrated against smooth kernels (module docstring)."""
    fw, fo = filt
    dtype = robot0.dtype
    T = data.t.shape[0]
    dt = float((data.t[-1] - data.t[0]) / (T - 1))
    lo = max(fw // 2, 2)
    hi = T - 1 - max(fw // 2, 1)  # last usable sample
    if hi - lo < kernel:
        raise ValueError(
            f"kernel_window: {kernel} samples do not fit in the {hi - lo + 1} interior samples of "
            f"the record (filter_window {fw})"
        )
    ks, kd, _ = savgol(data.q, dt, window=fw, order=fo)
    f = data.f
    # sample j carries (-f[j-2] + 13 f[j-1] + 13 f[j] - f[j+1]) / 24: the 4-point rule
    # for the integral of a smooth function times the force held over each step
    fbar = np.zeros_like(f)
    fbar[2:-1] = (-f[:-3] + 13.0 * f[1:-2] + 13.0 * f[2:-1] - f[3:]) / 24.0
    cast = lambda a: jnp.asarray(a, dtype)
    Ap, bp, Ah, bh = (np.asarray(a, np.float64) for a in
                      _momentum_jit(robot0, cast(ks), cast(kd), cast(fbar), z0, spec=spec))
    x = np.arange(kernel + 1) / kernel
    # w = sin^4: w and its first three derivatives vanish at both ends, so the
    # trapezoidal sums below have no end corrections to O(dt^4) (with sin^2 the
    # second derivative at the ends leaves a relative error ~ pi^2 / (6 kernel^2))
    w = np.sin(np.pi * x) ** 4
    wd = 4.0 * np.pi * np.sin(np.pi * x) ** 3 * np.cos(np.pi * x) / (kernel * dt)
    starts = np.arange(lo, hi - kernel + 1, max(kernel // 2, 1))
    idx = starts[:, None] + np.arange(kernel + 1)[None, :]  # (R, kernel + 1)
    # r = int (w h + w' p) dt  (= int w (h - dp/dt) dt: w vanishes at both ends)
    A = dt * (np.einsum("t,rtip->rip", wd, Ap[idx]) + np.einsum("t,rtip->rip", w, Ah[idx]))
    b = dt * (np.einsum("t,rti->ri", wd, bp[idx]) + np.einsum("t,rti->ri", w, bh[idx]))
    # row weights: the spread of the kernel-filtered measured generalized force
    tau = np.asarray(_applied_batch(robot0, cast(ks), cast(fbar)))
    ft = dt * np.einsum("t,rti->ri", w, tau[idx])
    weight = np.sqrt(np.mean(ft**2, axis=0)) + 1e-12
    weight = np.maximum(weight, 1e-6 * weight.max())
    A, b = A / weight[None, :, None], b / weight[None, :]
    return _Regression(A=cast(A.reshape(-1, A.shape[-1])), b=cast(b.reshape(-1)))


FORMULATIONS = ("acceleration", "momentum")
"""Forms of eq. 1 for ``method="equation_error"`` (module docstring)."""


def _check_formulation(formulation, kernel):
    if formulation not in FORMULATIONS:
        raise ValueError(f"formulation: must be one of {FORMULATIONS}, got {formulation!r}")
    if isinstance(kernel, bool) or not isinstance(kernel, (int, np.integer)) or kernel < 4:
        raise ValueError(f"kernel_window: must be an int >= 4, got {kernel!r}")


def equation_error_lstsq(
    robot0: Robot,
    data: MotionData,
    *,
    params=DEFAULT_PARAMETERS,
    shared=(),
    filter_window: int = 21,
    filter_order: int = 4,
    formulation: str = "acceleration",
    kernel_window: int = 200,
) -> Robot:
    """The equation-error fit solved exactly by linear least squares (no optimiser).

    Minimises the same residual as ``fit_parameters(method="equation_error")``
    over the parameter values themselves (not their logs; nothing keeps them
    positive). A reference for the gradient fit and an initial guess for the
    rollout fit.

    Returns:
      the fitted robot (robot0 with the selected fields replaced).

    Raises:
      ValueError: on bad input (as :func:`fit_parameters`), or if the solution has
        a non-positive value (the record does not identify that parameter).
    """
    spec = _make_spec(robot0, params, shared, "equation_error")
    _check_formulation(formulation, kernel_window)
    data = check_motion_data(data, robot0.n_segments)
    reg = _regression(robot0, data, spec, (filter_window, filter_order), (formulation, kernel_window))
    A, b = np.asarray(reg.A, np.float64), np.asarray(reg.b, np.float64)
    z, *_ = np.linalg.lstsq(A, -b, rcond=None)
    vals = _flat_values(spec, jnp.asarray(z, robot0.dtype))
    for name, v in vals.items():
        if not np.all(np.asarray(v) > 0):
            raise ValueError(f"equation_error_lstsq: fitted {name} = {np.asarray(v)} is not positive")
    return robot0.replace(**vals)


# ---------------------------------------------------------------------------
# Losses as functions
# ---------------------------------------------------------------------------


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


class _LossKey(NamedTuple):
    method: str
    spec: _Spec
    window: int
    free: bool
    continuity: float


def _loss_fn(robot_static, key: _LossKey):
    """The loss ``(variables, (robot0, aux)) -> scalar`` for a static key.

    The rollout loss is a ``jax.custom_vjp``: evaluated alone it is a plain
    rollout; differentiated (by :func:`jax.grad` or inside an optimiser's line
    search) its gradient comes from the forward-mode Jacobian of
    :func:`_rollout_jacobian` instead of reverse mode through the simulator.
    """
    if key.method == "rollout":
        args = (key.spec, key.window, key.free, key.continuity)

        @jax.custom_vjp
        def fn(variables, aux):
            robot0, w = aux
            return _rollout_loss(robot0, *args, variables, w)

        def fwd(variables, aux):
            robot0, w = aux
            J = _rollout_jacobian(robot0, *args, variables, w)
            value, grad = _rollout_value_and_grad(key.spec, variables, J)
            return value, (grad, aux)

        def bwd(res, ct):
            grad, aux = res
            return jax.tree.map(lambda g: ct * g, grad), jax.tree.map(jnp.zeros_like, aux)

        fn.defvjp(fwd, bwd)

    else:

        def fn(variables, aux):
            _, reg = aux
            return _equation_error_loss(key.spec, variables[0], reg)

    return fn


def make_loss(
    robot0: Robot,
    data: MotionData,
    *,
    params=DEFAULT_PARAMETERS,
    shared=(),
    method: str = "rollout",
    window: int = 50,
    free_initial_states: bool = False,
    continuity: float = 100.0,
    filter_window: int = 21,
    filter_order: int = 4,
    q_scale=None,
    formulation: str = "acceleration",
    kernel_window: int = 200,
) -> Loss:
    """The loss :func:`fit_parameters` minimises, for inspection and testing.

    Args: as :func:`fit_parameters`.

    Returns:
      :class:`Loss`; ``loss.fn(loss.variables, loss.aux)`` is the loss at robot0.
    """
    key, variables, aux = _prepare(
        robot0, data, params, shared, method, window, free_initial_states, continuity,
        (filter_window, filter_order), q_scale, (formulation, kernel_window),
    )
    fn = _loss_fn(robot0, key)
    spec = key.spec
    to_robot = lambda v: _with_values(robot0, _values(spec, v[0]))
    return Loss(
        fn=fn, variables=variables, aux=aux, to_robot=to_robot,
        value_and_grad=_value_and_grad_fn(robot0, key),
    )


def _prepare(robot0, data, params, shared, method, window, free, continuity, filt, q_scale=None,
             form=("acceleration", 200)):
    if not isinstance(robot0, Robot):
        raise ValueError(f"robot0: expected a Robot, got {type(robot0).__name__}")
    if method not in METHODS:
        raise ValueError(f"method: must be one of {METHODS}, got {method!r}")
    spec = _make_spec(robot0, params, shared, method)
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
    q_scale = _check_q_scale(q_scale, 3 * robot0.n_segments)
    _check_formulation(*form)
    data = check_motion_data(data, robot0.n_segments)
    u0 = _initial_u(robot0, spec)
    if method == "rollout":
        w = _windows(data, int(window), robot0.dtype, filt, q_scale)
        x0 = (w.k0, w.kd0) if free else None
        key = _LossKey(method, spec, int(window), bool(free), float(continuity))
        return key, (u0, x0), (robot0, w)
    reg = _regression(robot0, data, spec, filt, form)
    key = _LossKey(method, spec, 0, False, 0.0)
    return key, (u0, None), (robot0, reg)


# ---------------------------------------------------------------------------
# Optimisation
# ---------------------------------------------------------------------------


class FitStatus(NamedTuple):
    """How :func:`fit_parameters` ended.

    Attributes:
      converged: True if the gradient (inf-norm, log space) fell below ``gtol`` or
        the step below ``xtol``; False if ``steps`` ran out or the loss stopped
        being finite.
      steps: optimiser steps taken.
      loss: the loss at the returned parameters.
      grad_norm: inf-norm of the gradient there.
      grad_evals: loss-and-gradient evaluations (line-search evaluations
        included; Levenberg-Marquardt: residual-Jacobian evaluations, rejected
        trials included).
      message: a one-line reason.
    """

    converged: bool
    steps: int
    loss: float
    grad_norm: float
    grad_evals: int
    message: str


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

_STEP_CACHE: dict = {}


def _uses_linesearch(optimizer, state) -> bool:
    return optax.tree_utils.tree_get(state, "num_linesearch_steps", None) is not None


def _rollout_eval_fn(robot0, key):
    """The cached, jitted ``(variables, aux) -> (loss, grad, _RolloutJacobian)``."""
    cache_key = ("rollout_eval", key, jax.tree_util.tree_structure(robot0), robot0.dtype)
    hit = _STEP_CACHE.get(cache_key)
    if hit is None:
        args = (key.spec, key.window, key.free, key.continuity)

        def evaluate(variables, aux):
            robot0, w = aux
            J = _rollout_jacobian(robot0, *args, variables, w)
            value, grad = _rollout_value_and_grad(key.spec, variables, J)
            return value, grad, J

        hit = _STEP_CACHE[cache_key] = host_jit(evaluate)
    return hit


def _value_and_grad_fn(robot0, key):
    """The cached ``(variables, aux) -> (loss, grad)`` for a static key (jitted;
    for the rollout, a view of :func:`_rollout_eval_fn`: one compilation serves
    the first-order optimisers and Levenberg-Marquardt)."""
    cache_key = ("value_and_grad", key, jax.tree_util.tree_structure(robot0), robot0.dtype)
    hit = _STEP_CACHE.get(cache_key)
    if hit is None:
        if key.method == "rollout":
            evaluate = _rollout_eval_fn(robot0, key)

            def hit(variables, aux):
                value, grad, _ = evaluate(variables, aux)
                return value, grad

        else:
            hit = host_jit(jax.value_and_grad(_loss_fn(robot0, key)))
        _STEP_CACHE[cache_key] = hit
    return hit


def _inf_norm(tree):
    return optax.tree_utils.tree_max(jax.tree.map(jnp.abs, tree))


def _step_fn(robot0, key, optimizer, linesearch):
    """One optimiser step ``(variables, state, aux) -> (new, state, value, |g|, |step|)``.

    Without a line search the loss and its gradient come from the executable of
    :func:`_value_and_grad_fn` (shared with :func:`make_loss`) and the update is
    compiled on its own; with one (``optax.lbfgs``), the line search calls the loss
    inside the update, so both are compiled together.
    """
    cache_key = (key, optimizer, linesearch, jax.tree_util.tree_structure(robot0), robot0.dtype)
    hit = _STEP_CACHE.get(cache_key)
    if hit is not None:
        return hit
    loss = _loss_fn(robot0, key)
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
        vg = _value_and_grad_fn(robot0, key)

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

    _STEP_CACHE[cache_key] = step
    return step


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


def _variables(spec, theta, like, dtype):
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


def _rollout_residuals(P, J: _RolloutJacobian):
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


def _least_squares_problem(robot0, key, variables, aux):
    """``theta -> (loss, r, J)`` on the host (loss = |r|^2 / 2) and theta0."""
    spec = key.spec
    P = sum(spec.sizes())
    dtype = robot0.dtype
    if key.method == "rollout":
        evaluate = _rollout_eval_fn(robot0, key)

        def problem(theta):
            value, _, J = evaluate(_variables(spec, theta, variables, dtype), aux)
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


def _levenberg_marquardt(problem, theta, steps, gtol, xtol, n_log, max_log_step=0.5):
    """Levenberg-Marquardt with Marquardt's column scaling and Nielsen's damping
    update. Every step is one evaluation of ``(loss, r, J)``; a rejected trial
    raises the damping and is not an iterate.

    Returns:
      ``(thetas, losses, status fields)``: the accepted iterates (start first).
    """
    value, r, J = problem(theta)
    evals, lam, nu = 1, 1e-3, 2.0
    thetas, losses = [theta], [value]
    converged, message, k = False, f"stopped after {steps} steps", 0
    gnorm = math.inf
    for k in range(steps):
        if not math.isfinite(value):
            message = f"loss not finite at step {k}"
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
    return thetas, losses, converged, (k + 1 if not converged else k), float(value), gnorm, evals, message


def _fit_lm(robot0, key, variables, aux, steps, gtol, xtol) -> FitResult:
    spec = key.spec
    problem, theta0 = _least_squares_problem(robot0, key, variables, aux)
    thetas, losses, converged, nsteps, value, gnorm, evals, message = _levenberg_marquardt(
        problem, theta0, steps, gtol, xtol, sum(spec.sizes())
    )
    hist = {n: [] for n in spec.names}
    for th in thetas:
        vals = _values(spec, _variables(spec, th, variables, robot0.dtype)[0])
        for n in spec.names:
            hist[n].append(np.asarray(vals[n]))
    best = int(np.nanargmin(np.where(np.isfinite(losses), losses, np.inf)))
    u = _variables(spec, thetas[best], variables, robot0.dtype)[0]
    robot = robot0.replace(**{n: np.asarray(v) for n, v in _values(spec, u).items()})
    status = FitStatus(
        converged=converged, steps=nsteps, loss=float(losses[best]), grad_norm=gnorm,
        grad_evals=evals, message=message,
    )
    return FitResult(robot=robot, losses=np.asarray(losses), status=status,
                     history={n: np.stack(v) for n, v in hist.items()})


def fit_parameters(
    robot0: Robot,
    data: MotionData,
    *,
    params=DEFAULT_PARAMETERS,
    shared=(),
    method: str = "rollout",
    optimizer=None,
    steps: int = 500,
    window: int = 50,
    free_initial_states: bool = False,
    continuity: float = 100.0,
    filter_window: int = 21,
    filter_order: int = 4,
    q_scale=None,
    formulation: str = "acceleration",
    kernel_window: int = 200,
    gtol: float = 1e-10,
    xtol: float = 1e-12,
) -> FitResult:
    """Fits robot parameters to a motion record (eq. 1, curvature chart).

    Args:
      robot0: the initial guess (e.g. the nominal robot); the fields not in
        ``params`` stay as they are.
      data: :class:`MotionData` ``(t (T,), q (T, 3n), f (T, 4n), qd (T, 3n) or
        None)``, curvature chart, uniformly sampled.
      params: names from :data:`FITTABLE` (``rest_length``: rollout only).
      shared: names among ``params`` fitted as one value for all segments (``True``:
        all of them); the start is the geometric mean of robot0's values.
      method: ``"rollout"`` or ``"equation_error"`` (module docstring).
      optimizer: an optax ``GradientTransformation`` on the log-parameters;
        ``None``: Adam (step 0.03, halved every 100 steps). ``optax.lbfgs()``
        converges in far fewer evaluations here. The same object reuses its
        compiled steps across calls. Or ``"levenberg_marquardt"``: the built-in
        Levenberg-Marquardt solver (module docstring), the fastest here; each of
        its ``steps`` is one evaluation of the residual Jacobian, and
        ``losses``/``history`` hold its accepted iterates.
      steps: maximum optimiser steps.
      window: rollout: steps per shooting window (``(T - 1) // window`` windows;
        the trailing samples are not used).
      free_initial_states: rollout: optimise the window initial states too.
      continuity: rollout with free initial states: weight of the continuity
        penalty.
      filter_window, filter_order: Savitzky-Golay window (odd, samples) and degree
        for the derivatives (equation error; rollout initial velocities when
        ``data.qd`` is None).
      formulation: equation error: ``"acceleration"`` (eq. 1 on filtered
        accelerations) or ``"momentum"`` (eq. 1 integrated against smooth
        kernels, velocities only; module docstring).
      kernel_window: ``formulation="momentum"``: samples per kernel (>= 4).
      q_scale: rollout: what each configuration error is divided by. ``None``:
        the spread (std) of that coordinate over the record, so that every
        coordinate weighs alike whatever its units or amplitude. A number or a
        (3n,) array [rad, m]: that scale, e.g. the sensor noise std per
        coordinate, which makes the loss the Gaussian negative log-likelihood
        (maximum likelihood) for independent noise; where the noise is the same
        on every coordinate and the spreads differ, this gives the smaller
        parameter errors (linearised, two segments, 2 s, 1 mm / 1 mrad noise,
        worst parameter: std 0.91 % with the spreads, 0.56 % with the noise
        std). The velocity gaps of the continuity penalty are then divided by
        the velocity spread times ``q_scale`` / configuration spread, so that
        the penalty keeps its weight against the errors.
      gtol: stop when the inf-norm of the gradient (log space; the loss is a
        normalised, dimensionless mean square) is below this.
      xtol: stop when the inf-norm of a step is below this.

    Returns:
      :class:`FitResult` ``(robot, losses, status, history)``.

    Raises:
      ValueError: bad arguments or data (shapes, mismatched lengths, NaN/inf,
        time not strictly increasing or not uniform, non-positive initial
        values), all before any computation.
    """
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 1:
        raise ValueError(f"steps: must be a positive int, got {steps!r}")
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
    key, variables, aux = _prepare(
        robot0, data, params, shared, method, window, free_initial_states, continuity,
        (filter_window, filter_order), q_scale, (formulation, kernel_window),
    )
    spec = key.spec
    if lm:
        return _fit_lm(robot0, key, variables, aux, steps, gtol, xtol)
    state = optimizer.init(variables)
    linesearch = _uses_linesearch(optimizer, state)
    step = _step_fn(robot0, key, optimizer, linesearch)

    losses, hist = [], {n: [] for n in spec.names}
    best = (math.inf, variables, math.inf)
    evals, message, converged, k = 0, f"stopped after {steps} steps", False, 0
    for k in range(steps):
        new, state, value, gnorm, snorm = step(variables, state, aux)
        value, gnorm, snorm = float(value), float(gnorm), float(snorm)
        if linesearch:
            evals += (1 if k == 0 else 0) + int(optax.tree_utils.tree_get(state, "num_linesearch_steps"))
        else:
            evals += 1
        losses.append(value)
        vals = _values(spec, variables[0])
        for n in spec.names:
            hist[n].append(np.asarray(vals[n]))
        if not math.isfinite(value):
            message = f"loss not finite at step {k}"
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
    robot = robot0.replace(**{n: np.asarray(v) for n, v in _values(spec, variables[0]).items()})
    status = FitStatus(
        converged=converged,
        steps=k + 1 if not converged else k,
        loss=value,
        grad_norm=gnorm,
        grad_evals=evals,
        message=message,
    )
    return FitResult(
        robot=robot,
        losses=np.asarray(losses),
        status=status,
        history={n: np.stack(v) for n, v in hist.items()},
    )
