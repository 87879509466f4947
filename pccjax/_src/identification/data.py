"""Motion records: the :class:`MotionData` container, its validation, and the
Savitzky-Golay filter (:func:`savgol`) that smooths and differentiates the
measured configurations on the host (NumPy).

A record holds uniformly sampled times, configurations in the curvature chart
``k = (kx, ky, dL)`` per segment, the chamber forces held over each step
(zero-order hold, as :func:`pccjax.simulate` applies them) and optionally the
measured velocities.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np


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
