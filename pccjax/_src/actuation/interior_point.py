"""Two small dense convex programs solved by primal-dual interior points (Mehrotra's
predictor-corrector), for the allocation with tendons (docs/tendons.md §7).

- :func:`max_min_affine`: ``max_{0 <= T <= T_max} min_k (a_k + G_k . T)``, the largest
  producibility margin over the tendon tensions (an LP in ``m + 1`` variables).
- :func:`least_norm_box`: ``min |x|^2  s.t.  A x = b,  l <= x <= h`` (a QP; bounds may
  be infinite), the least-norm actuator vector.

Both are pure ``jax.numpy`` (``lax.while_loop``, so jit/vmap-able; the iterations carry
no derivatives: callers differentiate at the solution, never through the loop). The
problems are scaled to unit size first, and each stops when its relative duality gap
and residuals are below ``KAPPA eps`` (at most ``max_iter`` iterations).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax

from pccjax._src.actuation.active_set import KAPPA, machine_eps
from pccjax._src.common.batching import zeros_along

STEP = 0.995
"""Fraction of the step to the boundary of the positive orthant."""


def _along(init, anchor):
    """The loop's initial carry made formally dependent on the data (``anchor``, a scalar
    of the inputs): batched under ``vmap`` and device-varying under ``shard_map`` where
    the data are, as the loop body's output is."""
    zeros = zeros_along(init, anchor)
    return jax.tree.map(lambda v, z: (v | z) if v.dtype == jnp.bool_ else v + z, init, zeros)


def _max_step(v, dv):
    """Largest alpha in (0, 1] with v + alpha dv >= 0 (v > 0), over the last axis."""
    ratio = jnp.where(dv < 0, -v / jnp.where(dv < 0, dv, -1.0), jnp.inf)
    return jnp.minimum(1.0, jnp.min(ratio, axis=-1, initial=jnp.inf))


def max_min_affine(a, G, t_max, *, max_iter: int = 60):
    """The largest value of the concave piecewise-linear ``phi(T) = min_k (a_k + G_k . T)``
    over the box ``0 <= T <= t_max``.

    Solved as the LP ``max t  s.t.  a + G T - t >= 0,  0 <= T <= t_max`` in the
    inequality form ``C x + d >= 0`` (``x = (T, t)``), whose Newton system reduces to
    the ``(m + 1)``-square normal equations ``C^T (Y/S) C``. The start is strictly
    feasible for the primal (``T = t_max / 2``, ``t`` below ``phi``) and the dual
    (``sum_k y_k = 1``), so every iterate stays feasible up to round-off and the dual
    objective ``d . y`` bounds the optimum from above.

    Args:
      a: (K,) offsets; G: (K, m) slopes; t_max: (m,) finite positive bounds.

    Returns:
      ``(T, value, bound)``: the maximizer (m,) within the box, ``phi(T)`` evaluated
      exactly there (a lower bound on the optimum, equal to it up to the tolerance)
      and the dual objective (an upper bound up to the round-off in the dual
      residual).
    """
    a, G, t_max = jnp.asarray(a), jnp.asarray(G), jnp.asarray(t_max)
    dtype = jnp.result_type(a, G, t_max)
    K, m = G.shape
    # scale: T = t_max * tau, values / scale
    Gs = G * t_max[None, :]
    scale = jnp.maximum(jnp.max(jnp.abs(a)) + jnp.max(jnp.sum(jnp.abs(Gs), axis=1)), jnp.finfo(dtype).tiny)
    a_s, Gs = a / scale, Gs / scale
    eye = jnp.eye(m, dtype=dtype)
    C = jnp.concatenate([
        jnp.concatenate([Gs, -jnp.ones((K, 1), dtype)], axis=1),
        jnp.concatenate([eye, jnp.zeros((m, 1), dtype)], axis=1),
        jnp.concatenate([-eye, jnp.zeros((m, 1), dtype)], axis=1),
    ])  # (K + 2m, m + 1)
    d = jnp.concatenate([a_s, jnp.zeros((m,), dtype), jnp.ones((m,), dtype)])
    c = jnp.zeros((m + 1,), dtype).at[m].set(1.0)
    eye1 = jnp.eye(m + 1, dtype=dtype)
    tau0 = jnp.full((m,), 0.5, dtype)
    x0 = jnp.concatenate([tau0, (jnp.min(a_s + Gs @ tau0) - 1.0)[None]])
    # dual start: y_k = 1/K on the facets, box multipliers that cancel sum_k y_k G_k
    yk = jnp.full((K,), 1.0 / K, dtype)
    r = yk @ Gs
    y_lo = jnp.maximum(-r, 0.0) + 1.0
    y_hi = y_lo + r
    y0 = jnp.concatenate([yk, y_lo, y_hi])
    eps = machine_eps(dtype)
    tol = KAPPA * eps

    def newton(x, y, s, rc):
        r_d = c + C.T @ y
        r_p = C @ x + d - s
        w = y / s
        H = C.T @ (w[:, None] * C)
        H = H + (tol * jnp.trace(H) / (m + 1)) * eye1  # solvable on a degenerate (flat) optimum
        rhs = r_d + C.T @ ((rc - y * r_p) / s)
        dx = jnp.linalg.solve(H, rhs)
        ds = C @ dx + r_p
        dy = (rc - y * ds) / s
        return dx, dy, ds

    def body(state):
        x, y, s, it, _ = state
        mu = jnp.mean(y * s)
        dx, dy, ds = newton(x, y, s, -y * s)
        al = jnp.minimum(_max_step(s, ds), _max_step(y, dy))
        mu_aff = jnp.mean((y + al * dy) * (s + al * ds))
        sigma = (mu_aff / mu) ** 3
        dx, dy, ds = newton(x, y, s, sigma * mu - y * s - dy * ds)
        al = STEP * jnp.minimum(_max_step(s, ds), _max_step(y, dy))
        x1, y1 = x + al * dx, y + al * dy
        s1 = jnp.maximum(C @ x1 + d, 0.5 * (s + al * ds))  # recomputed: feasible to round-off
        # stop at the tolerance, or where round-off ends the progress (a non-finite step)
        ok = jnp.all(jnp.isfinite(x1)) & jnp.all(jnp.isfinite(y1)) & jnp.all(s1 > 0) & jnp.all(y1 > 0)
        x, y, s = (jnp.where(ok, new, old) for new, old in ((x1, x), (y1, y), (s1, s)))
        # the gap relative to the terms at the iterate (not to the box: an unbounded
        # tendon's safety bound would make that scale far larger than the margins)
        size = jnp.max(jnp.abs(a_s)) + jnp.max(jnp.abs(Gs @ x[:m]))
        done = ~ok | (jnp.sum(y * s) <= tol * size)
        return x, y, s, it + 1, done

    def cond(state):
        return (state[3] < max_iter) & ~state[4]

    s0 = C @ x0 + d
    init = _along((x0, y0, s0, jnp.asarray(0), jnp.asarray(False)), a[0] + G[0, 0] + t_max[0])
    x, y, _, _, _ = lax.while_loop(cond, body, init)
    T = jnp.clip(x[:m], 0.0, 1.0) * t_max
    value = jnp.min(a + G @ T)
    bound = scale * (d @ y)
    return T, value, bound


def least_norm_box(A, b, lower, upper, *, max_iter: int = 80):
    """The least-norm ``x`` with ``A x = b`` and ``lower <= x <= upper``.

    Primal-dual interior points on ``min |x|^2 / 2`` with the slacks ``x - l``, ``h - x``
    of the finite bounds; each Newton step solves the ``r x r`` normal equations
    ``A W^-1 A^T`` (``W = 1 + z_l / s_l + z_h / s_h``), with a relative Tikhonov term
    ``KAPPA eps`` so that rows without a free column (a rank-deficient ``A``) stay
    solvable. The caller must pass a problem with a solution (a ``b`` producible in
    the box): for an empty set the iterates do not converge.

    Args:
      A: (r, p); b: (r,); lower, upper: (p,), ``lower < upper``, entries may be infinite.

    Returns:
      ``(x, converged)``: (p,) clipped to the box, and a bool.
    """
    A, b = jnp.asarray(A), jnp.asarray(b)
    dtype = jnp.result_type(A, b, lower, upper)
    r, p = A.shape
    lower, upper = jnp.asarray(lower, dtype), jnp.asarray(upper, dtype)
    fl, fu = jnp.isfinite(lower), jnp.isfinite(upper)
    eps = machine_eps(dtype)
    tol = KAPPA * eps
    # scale: x = sx * x~, with sx the size of the bounds and of the unconstrained solution
    reg = jnp.eye(r, dtype=dtype) * (tol * jnp.maximum(jnp.trace(A @ A.T) / r, jnp.finfo(dtype).tiny))
    x_free = A.T @ jnp.linalg.solve(A @ A.T + reg, b)
    lo_s, hi_s = jnp.where(fl, lower, 0.0), jnp.where(fu, upper, 0.0)
    sx = jnp.maximum(jnp.maximum(jnp.max(jnp.abs(x_free)), jnp.max(jnp.abs(lo_s))), jnp.max(jnp.abs(hi_s)))
    sx = jnp.where(sx > 0, sx, 1.0)
    l, h, bs = lo_s / sx, hi_s / sx, b / sx
    # interior start: the middle of a finite interval, one unit inside a half-line
    x0 = jnp.where(fl & fu, 0.5 * (l + h), jnp.where(fl, jnp.maximum(l + 1.0, 0.0), jnp.where(fu, jnp.minimum(h - 1.0, 0.0), 0.0)))
    ones = jnp.ones((p,), dtype)
    fl_f, fu_f = fl.astype(dtype), fu.astype(dtype)
    reg_n = jnp.eye(r, dtype=dtype) * tol

    def slacks(x):
        return jnp.where(fl, x - l, 1.0), jnp.where(fu, h - x, 1.0)

    def newton(x, nu, zl, zh, sl, sh, rcl, rch):
        r1 = -(x - A.T @ nu - zl + zh)
        r2 = bs - A @ x
        W = 1.0 + fl_f * zl / sl + fu_f * zh / sh
        rhs1 = r1 + fl_f * rcl / sl - fu_f * rch / sh
        AW = A / W[None, :]
        N = AW @ A.T
        N = N + reg_n * jnp.maximum(jnp.trace(N) / r, jnp.finfo(dtype).tiny)
        dnu = jnp.linalg.solve(N, r2 - AW @ rhs1)
        dx = (rhs1 + A.T @ dnu) / W
        dzl = fl_f * (rcl - zl * dx) / sl
        dzh = fu_f * (rch + zh * dx) / sh
        return dx, dnu, dzl, dzh

    def body(state):
        x, nu, zl, zh, it, _ = state
        sl, sh = slacks(x)
        nb = jnp.maximum(jnp.sum(fl_f) + jnp.sum(fu_f), 1.0)
        mu = (jnp.sum(fl_f * zl * sl) + jnp.sum(fu_f * zh * sh)) / nb
        dx, dnu, dzl, dzh = newton(x, nu, zl, zh, sl, sh, -zl * sl, -zh * sh)
        al_p = jnp.minimum(_max_step(jnp.where(fl, sl, 1.0), jnp.where(fl, dx, 0.0)),
                           _max_step(jnp.where(fu, sh, 1.0), jnp.where(fu, -dx, 0.0)))
        al_d = jnp.minimum(_max_step(jnp.where(fl, zl, 1.0), dzl), _max_step(jnp.where(fu, zh, 1.0), dzh))
        mu_aff = (jnp.sum(fl_f * (zl + al_d * dzl) * (sl + al_p * dx))
                  + jnp.sum(fu_f * (zh + al_d * dzh) * (sh - al_p * dx))) / nb
        sigma = (mu_aff / jnp.maximum(mu, jnp.finfo(dtype).tiny)) ** 3
        dx, dnu, dzl, dzh = newton(x, nu, zl, zh, sl, sh, sigma * mu - zl * sl - dzl * dx,
                                   sigma * mu - zh * sh + dzh * dx)
        al_p = STEP * jnp.minimum(_max_step(jnp.where(fl, sl, 1.0), jnp.where(fl, dx, 0.0)),
                                  _max_step(jnp.where(fu, sh, 1.0), jnp.where(fu, -dx, 0.0)))
        al_d = STEP * jnp.minimum(_max_step(jnp.where(fl, zl, 1.0), dzl), _max_step(jnp.where(fu, zh, 1.0), dzh))
        new = (x + al_p * dx, nu + al_d * dnu, zl + al_d * dzl, zh + al_d * dzh)
        ok = jnp.all(jnp.stack([jnp.all(jnp.isfinite(v)) for v in new]))  # else round-off ended the progress
        x, nu, zl, zh = (jnp.where(ok, v1, v0) for v1, v0 in zip(new, (x, nu, zl, zh)))
        sl, sh = slacks(x)
        gap = jnp.sum(fl_f * zl * sl) + jnp.sum(fu_f * zh * sh)
        res_d = jnp.max(jnp.abs(x - A.T @ nu - zl + zh))
        res_p = jnp.max(jnp.abs(bs - A @ x), initial=0.0)
        size = 1.0 + jnp.max(jnp.abs(x))
        done = (gap <= tol * size * size) & (res_d <= tol * size) & (res_p <= tol * size * (1.0 + jnp.max(jnp.abs(A))))
        return x, nu, zl, zh, it + 1, done | ~ok

    def cond(state):
        return (state[4] < max_iter) & ~state[5]

    init = (x0, jnp.zeros((r,), dtype), fl_f * ones, fu_f * ones, jnp.asarray(0), jnp.asarray(False))
    init = _along(init, A[0, 0] + b[0] + lower[0] + upper[0])
    x, _, _, _, _, converged = lax.while_loop(cond, body, init)
    x = x * sx
    return jnp.clip(x, lower, upper), converged
