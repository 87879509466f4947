"""Constrained inverse kinematics (paper eq. 20) and trajectories inside a box.

Given the feasible box ``I_ref = I(lower, upper)`` (paper chart, Alg. 1) and a tip
target ``x_ref``, the paper takes the configuration ``q_bar`` as the steady state of

    qdot = J_set^+ e_set + (I - J_set^+ J_set) J^+ (x_ref - h(q))         (eq. 20)

where ``J_set`` (rows of the identity) selects the coordinates that violate the box
and ``e_set`` is +1 for a coordinate below its lower bound, -1 above its upper one.
:func:`constrained_ik` integrates it with a fixed number of
steps (one ``lax.scan`` with a fixed count, so it is jittable and vmappable):

- ``J^+`` is the damped least-squares inverse ``J^T (J J^T + lambda^2 I)^-1``
  (a closed-form 3x3 solve; no SVD), which is well defined at the singular
  straight pose where the phi columns of ``J`` vanish. Its fixed points are the
  stationary points of ``||x_ref - h(q)||^2``, so damping changes the path, not
  the solution.
- The iterate is projected onto the box (``clip``) as the last operation of every
  step, so it never leaves the box; the ``J_set^+ e_set`` term of eq. 20 (moving
  a violating coordinate back at unit rate) is thereby applied at once. A
  coordinate sitting on a bound whose task-space step points outwards is frozen
  for that step, and the step is recomputed on the remaining coordinates (the
  ``(I - J_set^+ J_set)`` projection, applied to the Jacobian's columns as in the
  saturation-in-the-null-space scheme of the paper's ref. [17], so that the
  remaining coordinates compensate).
- Each step is the explicit Euler step ``dt * qdot`` with ``||dq|| <= max_step``,
  chosen among a fixed ladder of step sizes (``dt * 2^-j``, and the same ladder
  below the largest step that keeps every coordinate inside the box) as the
  candidate with the smallest tip error; a step that would not reduce the error is
  not taken. The error is therefore non-increasing and the result is the closest
  point found (a stationary point of the error over the box, or the best point
  after ``n_steps`` steps). Coordinates within 16 ulp of a bound are snapped onto it.
- The paper's chart is singular at ``theta_i = 0`` (the phi columns of ``J``
  vanish): start from a bent configuration (e.g. the box centre), not from exactly
  straight segments on the bound ``theta = 0``, or a segment may stay straight.

The trajectories between waypoints are convex combinations
``q(t) = w_k + s(tau) (w_{k+1} - w_k)`` with ``s`` in [0, 1], so they stay inside the
box (which is convex) whenever the waypoints do. ``s(tau) = tau`` is the paper's
linear interpolation over ``t_fin``; the quintic ``s = 10 tau^3 - 15 tau^4 + 6 tau^5``
has zero velocity and acceleration at both ends, which removes the acceleration
jumps of paper Fig. 10(f).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pccjax._src.common.box import as_box, is_concrete
from pccjax._src.model.kinematics import tip_position
from pccjax._src.model.robot import Robot
from pccjax._src.common.status import Status
from pccjax._src.planning.trajectories import WaypointPath, waypoint_trajectory
from pccjax._src.common.options import options_or_default


# IKResult.status codes: the Status codes of the IK outcomes (an int32 array can hold
# them inside jit/vmap, a string cannot)
IK_REACHED = Status.REACHED.code
IK_NOT_REACHED = Status.NOT_REACHED.code
IK_NONFINITE = Status.NONFINITE.code
IK_STATUS_MESSAGES = tuple(Status.of(c).message for c in (IK_REACHED, IK_NOT_REACHED, IK_NONFINITE))

class IKResult(NamedTuple):
    """Result of :func:`constrained_ik` (a pytree; leading batch axes ``(m,)`` when batched).

    Attributes:
      q: (..., 3n) final configuration, paper chart, inside the box.
      tip: (..., 3) its tip position ``h(q)`` [m].
      error: (...,) tip error ``||x_ref - h(q)||`` [m]; for an unreachable target,
        the distance from the target to the closest point found.
      status: (...,) int32 :class:`pccjax.Status` codes: ``Status.REACHED.code``
        (:data:`IK_REACHED`, 0), ``Status.NOT_REACHED.code`` (:data:`IK_NOT_REACHED`,
        1) or ``Status.NONFINITE.code`` (:data:`IK_NONFINITE`, 2). Codes, not the
        members, since strings cannot live in a jitted array:
        ``pccjax.Status.of(code)`` gives the member (and its ``message``).
      reached: (...,) bool, ``status == IK_REACHED``.
      last_step: (...,) norm of the last step taken [mixed rad/m]; a small value with
        ``status == 1`` means the search stopped at a stationary point (a local
        closest point) rather than running out of steps.
    """

    q: jax.Array
    tip: jax.Array
    error: jax.Array
    status: jax.Array
    reached: jax.Array
    last_step: jax.Array


def ik_status_message(status) -> str:
    """The text of an :class:`IKResult` status code (a Python int or 0-d array):
    ``Status.of(status).message``."""
    return Status.of(status).message


def _check_array(x, shape, name, *, allow_batch=False):
    """Shape (and, when concrete, finiteness) check; returns a jnp array."""
    x = jnp.asarray(x)
    ok = x.shape == shape or (allow_batch and x.ndim == len(shape) + 1 and x.shape[1:] == shape)
    if not ok:
        extra = f" or (m, {', '.join(map(str, shape))})" if allow_batch else ""
        raise ValueError(f"{name}: expected shape {shape}{extra}, got {x.shape}")
    if is_concrete(x) and not np.all(np.isfinite(np.asarray(x))):
        raise ValueError(f"{name}: contains NaN or inf")
    return x


def _solve_spd3(A, b):
    """Solves the 3x3 system ``A x = b`` by the adjugate (A symmetric positive definite)."""
    a, bb, c = A[0, 0], A[0, 1], A[0, 2]
    d, e, f = A[1, 1], A[1, 2], A[2, 2]
    c00 = d * f - e * e
    c01 = c * e - bb * f
    c02 = bb * e - c * d
    c11 = a * f - c * c
    c12 = bb * c - a * e
    c22 = a * d - bb * bb
    det = a * c00 + bb * c01 + c * c02
    adj = jnp.stack(
        [jnp.stack([c00, c01, c02]), jnp.stack([c01, c11, c12]), jnp.stack([c02, c12, c22])]
    )
    return (adj @ b) / det


def _dls_step(J, e, free, lam2):
    """``W J^T (J W J^T + lam2 I)^-1 e`` with ``W = diag(free)``: (3n,)."""
    Jw = J * free[None, :]
    A = Jw @ J.T + lam2 * jnp.eye(3, dtype=J.dtype)
    return Jw.T @ _solve_spd3(A, e)


def _ik_single(robot, lb, ub, x_ref, q0, *, steps, dt, damping, max_step, tol, n_backtrack, n_passes):
    dtype = q0.dtype
    tip = lambda q: tip_position(robot, q)
    lam2 = jnp.asarray(damping, dtype) ** 2
    ladder = jnp.asarray(dt, dtype) * (0.5 ** jnp.arange(n_backtrack, dtype=dtype))
    eps = 16 * jnp.finfo(dtype).eps  # a coordinate this close to a bound counts as on it
    edge_lb, edge_ub = eps * jnp.maximum(1.0, jnp.abs(lb)), eps * jnp.maximum(1.0, jnp.abs(ub))

    def body(carry, _):
        q, err = carry
        e = x_ref - tip(q)
        J = jax.jacfwd(tip)(q)
        free = jnp.ones_like(q)
        at_lb, at_ub = q <= lb + edge_lb, q >= ub - edge_ub
        for _ in range(n_passes):  # active set: freeze coordinates pushing out of the box
            dq = _dls_step(J, e, free, lam2)
            out = (at_lb & (dq < 0)) | (at_ub & (dq > 0))
            free = jnp.where(out, jnp.zeros_like(free), free)
        dq = _dls_step(J, e, free, lam2)
        norm = jnp.sqrt(jnp.sum(dq * dq))
        dq = dq * jnp.minimum(1.0, max_step / jnp.maximum(norm, jnp.finfo(dtype).tiny))
        # largest step that no coordinate leaves the box along (the step to the boundary)
        room = jnp.where(dq > 0, (ub - q) / jnp.where(dq > 0, dq, 1.0), jnp.where(dq < 0, (lb - q) / jnp.where(dq < 0, dq, 1.0), jnp.inf))
        a_max = jnp.minimum(jnp.min(room), ladder[0])
        sizes = jnp.concatenate([ladder, a_max * ladder / ladder[0]])
        cands = q[None, :] + sizes[:, None] * dq[None, :]
        cands = jnp.where(cands <= (lb + edge_lb)[None, :], lb[None, :], cands)  # snap round-off onto
        cands = jnp.where(cands >= (ub - edge_ub)[None, :], ub[None, :], cands)  # the bounds; with the
        cands = jnp.clip(cands, lb[None, :], ub[None, :])  # projection, the last operation of a step
        errs = jax.vmap(lambda qc: jnp.sqrt(jnp.sum((x_ref - tip(qc)) ** 2)))(cands)
        errs = jnp.where(jnp.isfinite(errs), errs, jnp.inf)
        j = jnp.argmin(errs)
        better = errs[j] < err
        q_new = jnp.where(better, cands[j], q)
        step = jnp.where(better, jnp.sqrt(jnp.sum((cands[j] - q) ** 2)), jnp.zeros((), dtype))
        return (q_new, jnp.where(better, errs[j], err)), step

    q_start = jnp.clip(q0, lb, ub)
    err0 = jnp.sqrt(jnp.sum((x_ref - tip(q_start)) ** 2))
    (q, err), step_hist = jax.lax.scan(body, (q_start, err0), None, length=steps)
    p = tip(q)
    finite = jnp.all(jnp.isfinite(q)) & jnp.all(jnp.isfinite(p))
    status = jnp.where(~finite, IK_NONFINITE, jnp.where(err <= tol, IK_REACHED, IK_NOT_REACHED))
    status = status.astype(jnp.int32)
    return IKResult(q, p, err, status, status == IK_REACHED, step_hist[-1] if steps else jnp.zeros((), dtype))


@functools.partial(
    jax.jit, static_argnames=("steps", "n_backtrack", "n_passes", "batch_x", "batch_q")
)
def _ik_jit(robot, lb, ub, x_ref, q0, dt, damping, max_step, tol, *, steps, n_backtrack, n_passes, batch_x, batch_q):
    fn = functools.partial(_ik_single, steps=steps, n_backtrack=n_backtrack, n_passes=n_passes)
    one = lambda x, q: fn(robot, lb, ub, x, q, dt=dt, damping=damping, max_step=max_step, tol=tol)
    if batch_x or batch_q:
        return jax.vmap(one, in_axes=(0 if batch_x else None, 0 if batch_q else None))(x_ref, q0)
    return one(x_ref, q0)


class IKOptions(NamedTuple):
    """Settings of the constrained IK (eq. 20), shared by :func:`constrained_ik`,
    :func:`plan_waypoints` and the anchors of :func:`pccjax.grow_box`.

    Attributes:
      n_steps: number of steps (static).
      dt: Euler step of eq. 20 (1.0 is a damped Gauss-Newton step).
      damping: lambda of the damped least-squares inverse [m].
      max_step: largest step norm [rad and m mixed].
      tol: tip error [m] below which the target counts as reached.
      n_backtrack: static length of the step-size ladder ``dt * 2^-j``.
      n_passes: static number of active-set passes per step.
    """

    n_steps: int = 100
    dt: float = 1.0
    damping: float = 1e-2
    max_step: float = 0.5
    tol: float = 1e-6
    n_backtrack: int = 6
    n_passes: int = 2


def check_ik_options(options, name: str = "options") -> IKOptions:
    """``options`` (an :class:`IKOptions`, or None for the defaults) validated, else a
    ValueError naming the field."""
    options = options_or_default(options, IKOptions, name)
    for field, low in (("n_steps", 1), ("n_backtrack", 1), ("n_passes", 0)):
        v = getattr(options, field)
        if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < low:
            raise ValueError(f"{name}.{field}: must be an int >= {low}, got {v!r}")
    for field in ("dt", "damping", "max_step", "tol"):
        v = getattr(options, field)
        if is_concrete(v) and not (np.isfinite(v) and v > 0):
            raise ValueError(f"{name}.{field}: must be a finite positive number, got {v!r}")
    return options


def constrained_ik(
    robot: Robot,
    box,
    x_ref,
    q0,
    *,
    options: IKOptions | None = None,
) -> IKResult:
    """Configuration in the box whose tip reaches ``x_ref`` (paper eq. 20).

    A fixed number of projected, damped and backtracked Euler steps of eq. 20 (see
    the module docstring); every iterate lies inside the box (``q0`` is first
    clipped into it). Batched over targets (and/or starts) with ``vmap``.

    Args:
      robot: the robot.
      box: :class:`pccjax.Box`, a pair ``(lower, upper)`` or a result with a ``box``
        (e.g. from Alg. 1), (3n,) each, paper chart.
      x_ref: (3,) or (m, 3) tip target(s) [m], base frame.
      q0: (3n,) or (m, 3n) initial configuration(s), paper chart.
      options: :class:`IKOptions` (default ``IKOptions()``).

    Returns:
      :class:`IKResult`; batched fields have a leading ``(m,)`` axis.
    """
    lb, ub = as_box(box, robot)
    n3 = 3 * robot.n_segments
    x_ref = _check_array(x_ref, (3,), "x_ref", allow_batch=True)
    q0 = _check_array(q0, (n3,), "q0", allow_batch=True)
    o = check_ik_options(options)
    batch_x, batch_q = x_ref.ndim == 2, q0.ndim == 2
    if batch_x and batch_q and x_ref.shape[0] != q0.shape[0]:
        raise ValueError(f"x_ref and q0: batch sizes differ ({x_ref.shape[0]} vs {q0.shape[0]})")
    dtype = jnp.result_type(float)
    lb, ub, x_ref, q0 = (jnp.asarray(a, dtype) for a in (lb, ub, x_ref, q0))
    return _ik_jit(
        robot, lb, ub, x_ref, q0, o.dt, o.damping, o.max_step, o.tol,
        steps=int(o.n_steps), n_backtrack=int(o.n_backtrack), n_passes=int(o.n_passes), batch_x=batch_x, batch_q=batch_q,
    )


# --------------------------------------------------------------------------- trajectories


@functools.partial(jax.jit, static_argnames=("steps", "n_backtrack", "n_passes"))
def _sequential_ik(robot, lb, ub, x_targets, q0, dt, damping, max_step, tol, *, steps, n_backtrack, n_passes):
    fn = functools.partial(_ik_single, steps=steps, n_backtrack=n_backtrack, n_passes=n_passes)
    solve = jax.vmap(lambda x, q: fn(robot, lb, ub, x, q, dt=dt, damping=damping, max_step=max_step, tol=tol),
                     in_axes=(None, 0))
    n = robot.n_segments
    turns = jnp.arange(8, dtype=q0.dtype) * (jnp.pi / 4)

    def body(q, x):
        # from the previous solution, and from it with every segment's bending plane
        # turned to one of 8 directions phi (a descent from q alone can end at a
        # straight segment, theta = 0, where the tip no longer depends on phi); the
        # previous solution's result unless it failed and a turned start reached
        turned = jnp.repeat(q[None, :], 8, axis=0).reshape(8, n, 3)
        turned = turned.at[:, :, 0].set(jnp.broadcast_to(turns[:, None], (8, n))).reshape(8, 3 * n)
        starts = jnp.concatenate([q[None, :], jnp.clip(turned, lb[None, :], ub[None, :])])
        r = solve(x, starts)
        j = jnp.where(r.reached[0], 0, jnp.argmin(jnp.where(jnp.isfinite(r.error), r.error, jnp.inf)))
        r = jax.tree.map(lambda v: v[j], r)
        return r.q, r

    _, res = jax.lax.scan(body, q0, x_targets)
    return res


def plan_waypoints(
    robot: Robot,
    box,
    x_targets,
    q0,
    *,
    move_time: float,
    dwell_time: float = 0.0,
    profile: str = "quintic",
    t_start: float = 0.0,
    options: IKOptions | None = None,
) -> tuple[WaypointPath, IKResult]:
    """Plans a tip path through targets: eq. 20 for each target, then a waypoint trajectory.

    Each target's IK starts from the previous target's solution (the first from
    ``q0``), as the paper's steady state of eq. 20 does when the reference moves;
    if that does not reach the target, the best of 8 more starts (the previous
    solution with every segment's bending direction phi turned to k pi / 4) is taken.
    The trajectory starts at ``clip(q0)`` and visits every IK solution (for an
    unreachable target, the closest point found; see the result's ``status``).

    Args:
      robot, box: as in :func:`constrained_ik`.
      x_targets: (m, 3) tip targets [m].
      q0: (3n,) start configuration (clipped into the box).
      move_time, dwell_time, profile, t_start: as in :func:`waypoint_trajectory`.
      options: :class:`IKOptions` of every target's IK (default ``IKOptions()``).

    Returns:
      ``(path, ik)``: a :class:`WaypointPath` with ``m + 1`` waypoints and the
      :class:`IKResult` of every target (leading axis m).
    """
    lb, ub = as_box(box, robot)
    n3 = 3 * robot.n_segments
    x_targets = _check_array(x_targets, (3,), "x_targets", allow_batch=True)
    if x_targets.ndim != 2:
        raise ValueError(f"x_targets: expected shape (m, 3), got {x_targets.shape}")
    q0 = _check_array(q0, (n3,), "q0")
    o = check_ik_options(options)
    dtype = jnp.result_type(float)
    lb, ub, x_targets, q0 = (jnp.asarray(a, dtype) for a in (lb, ub, x_targets, q0))
    q_start = jnp.clip(q0, lb, ub)
    # the targets padded (repeating the last) to a multiple of 8: paths of up to 8
    # targets share one executable; the padded solutions are dropped
    k = x_targets.shape[0]
    padded = jnp.concatenate([x_targets, jnp.repeat(x_targets[-1:], -k % 8, axis=0)])
    ik = _sequential_ik(robot, lb, ub, padded, q_start, o.dt, o.damping, o.max_step, o.tol,
                        steps=int(o.n_steps), n_backtrack=int(o.n_backtrack), n_passes=int(o.n_passes))
    ik = jax.tree.map(lambda x: x[:k], ik)
    w = jnp.concatenate([q_start[None, :], ik.q], axis=0)
    path = waypoint_trajectory(w, move_time=move_time, dwell_time=dwell_time, profile=profile,
                               t_start=t_start, box=(lb, ub))
    return path, ik
