"""Trajectories inside a box: linear and quintic profiles between configurations, and waypoint paths that rest at each waypoint (paper Sec. VI-B)."""

from __future__ import annotations


import jax
import jax.numpy as jnp
import numpy as np

from pccjax._src.common.box import as_box


PROFILES = ("linear", "quintic")


def profile_at(tau, profile: str):
    if profile == "linear":
        return tau
    return tau * tau * tau * (10.0 + tau * (-15.0 + 6.0 * tau))


class WaypointPath:
    """Piecewise trajectory ``t -> q(t)`` through waypoints, with dwell (a static callable).

    Timeline (``P = dwell_time + move_time``): hold ``w_0`` on
    ``[t_start, t_start + dwell_time)``, move to ``w_1`` in ``move_time``, hold
    ``w_1`` for ``dwell_time``, ..., then hold the last waypoint for ever (and the
    first before ``t_start``). During move ``k``, ``q = w_k + s(tau) (w_{k+1} - w_k)``,
    ``tau = (t - t_start - dwell_time - k P) / move_time``, with ``s`` the linear
    (paper Sec. VI-B) or the quintic profile. The value is further clamped, with a
    zero-derivative correction, to the segment's bounding box ``[min(w_k, w_{k+1}),
    max(w_k, w_{k+1})]``, so round-off cannot leave the box.

    Use it as ``fn`` in :func:`pccjax.trajectory_reference` (``chart="paper"``): it
    is pure and jittable in ``t``; pass the same object to avoid recompiling.

    Attributes:
      waypoints: (m, 3n) configurations, paper chart.
      move_time, dwell_time, t_start: floats [s].
      profile: ``"linear"`` or ``"quintic"``.
      duration: time from ``t_start`` to the arrival at the last waypoint plus its dwell.
      arrival_times: (m,) times at which each waypoint is reached.
    """

    def __init__(self, waypoints, move_time, dwell_time, profile, t_start):
        self.waypoints = waypoints
        self.move_time = float(move_time)
        self.dwell_time = float(dwell_time)
        self.profile = profile
        self.t_start = float(t_start)

    @property
    def period(self) -> float:
        return self.dwell_time + self.move_time

    @property
    def duration(self) -> float:
        return self.dwell_time + (self.waypoints.shape[0] - 1) * self.period + self.dwell_time

    @property
    def arrival_times(self) -> np.ndarray:
        return self.t_start + np.arange(self.waypoints.shape[0]) * self.period

    def __call__(self, t):
        w = jnp.asarray(self.waypoints)
        t = jnp.asarray(t, dtype=w.dtype)
        u = t - self.t_start - self.dwell_time
        k = jnp.clip(jnp.floor(u / self.period), 0, w.shape[0] - 2).astype(jnp.int32)
        tau = (u - k.astype(w.dtype) * self.period) / self.move_time
        tau = jnp.where(tau < 0, jnp.zeros_like(tau), jnp.where(tau > 1, jnp.ones_like(tau), tau))
        a, b = w[k], w[k + 1]
        s = profile_at(tau, self.profile)
        # exact at both ends: a + s (b - a) for s < 1/2, b - (1 - s) (b - a) above
        q = jnp.where(s < 0.5, a + s * (b - a), b - (1.0 - s) * (b - a))
        safe = jnp.clip(q, jnp.minimum(a, b), jnp.maximum(a, b))
        return q + jax.lax.stop_gradient(safe - q)


def check_inside(w, box, name):
    lb, ub = (np.asarray(b) for b in box)
    wn = np.asarray(w)
    bad = np.argwhere((wn < lb[None, :]) | (wn > ub[None, :]))
    if bad.size:
        k, i = (int(v) for v in bad[0])
        raise ValueError(f"{name}: waypoint {k}, coordinate {i} = {wn[k, i]} is outside the box [{lb[i]}, {ub[i]}]")


def waypoint_trajectory(
    waypoints,
    *,
    move_time: float,
    dwell_time: float = 0.0,
    profile: str = "quintic",
    t_start: float = 0.0,
    box=None,
) -> WaypointPath:
    """Trajectory through waypoints with a dwell at each (see :class:`WaypointPath`).

    For the paper's tasks: five waypoints along a square (Fig. 8), or
    ``[a, b, a, b, ...]`` to go back and forth between two points (Fig. 9).

    Args:
      waypoints: (m, 3n) configurations, m >= 2, paper chart.
      move_time: time of each move [s] (> 0).
      dwell_time: time spent at each waypoint [s] (>= 0).
      profile: ``"quintic"`` (zero velocity and acceleration at both ends of every
        move) or ``"linear"`` (the paper's constant-velocity interpolation).
      t_start: start time [s].
      box: optional :class:`pccjax.Box` (or a pair ``(lower, upper)``, or a result with
        a ``box``); if given, every waypoint must lie inside it (then the
        whole trajectory does, by convexity).

    Returns:
      A :class:`WaypointPath` ``t -> (3n,)``.
    """
    w = jnp.asarray(waypoints, dtype=jnp.result_type(float))
    if w.ndim != 2 or w.shape[0] < 2:
        raise ValueError(f"waypoints: expected shape (m, 3n) with m >= 2, got {w.shape}")
    if w.shape[1] % 3:
        raise ValueError(f"waypoints: the last axis must be 3n, got {w.shape[1]}")
    if not np.all(np.isfinite(np.asarray(w))):
        raise ValueError("waypoints: contains NaN or inf")
    if profile not in PROFILES:
        raise ValueError(f"profile: must be one of {PROFILES}, got {profile!r}")
    if not (np.isfinite(move_time) and move_time > 0):
        raise ValueError(f"move_time: must be a finite positive number, got {move_time!r}")
    if not (np.isfinite(dwell_time) and dwell_time >= 0):
        raise ValueError(f"dwell_time: must be finite and >= 0, got {dwell_time!r}")
    if not np.isfinite(t_start):
        raise ValueError(f"t_start: must be finite, got {t_start!r}")
    if box is not None:
        box = as_box(box)
        for field, b in zip(("lower", "upper"), box):
            if np.shape(b) != (w.shape[1],):
                raise ValueError(f"box: {field} expected shape ({w.shape[1]},), got {np.shape(b)}")
        check_inside(w, box, "waypoints")
    return WaypointPath(w, move_time, dwell_time, profile, t_start)


def linear_trajectory(q_start, q_end, t_fin: float, *, t_start: float = 0.0, box=None) -> WaypointPath:
    """The paper's ``q_ref(t) = (t_fin - t)/t_fin q_start + t/t_fin q_end`` (Sec. VI-B).

    Constant velocity ``(q_end - q_start) / t_fin`` on ``[t_start, t_start + t_fin]``;
    holds ``q_start`` before and ``q_end`` after.

    Args:
      q_start, q_end: (3n,) configurations, paper chart.
      t_fin: duration [s].
      box: optional box (as in :func:`waypoint_trajectory`) that both ends must lie in.
    """
    w = jnp.stack([jnp.asarray(q_start, dtype=jnp.result_type(float)), jnp.asarray(q_end, dtype=jnp.result_type(float))])
    return waypoint_trajectory(w, move_time=t_fin, dwell_time=0.0, profile="linear", t_start=t_start, box=box)


def quintic_trajectory(q_start, q_end, t_fin: float, *, t_start: float = 0.0, box=None) -> WaypointPath:
    """Quintic time scaling ``s = 10 tau^3 - 15 tau^4 + 6 tau^5`` of the paper's segment.

    Same path as :func:`linear_trajectory`, with zero velocity and acceleration at
    ``t_start`` and ``t_start + t_fin``.
    """
    w = jnp.stack([jnp.asarray(q_start, dtype=jnp.result_type(float)), jnp.asarray(q_end, dtype=jnp.result_type(float))])
    return waypoint_trajectory(w, move_time=t_fin, dwell_time=0.0, profile="quintic", t_start=t_start, box=box)


