"""PD controller with dynamics compensation (paper eq. 17) and the chain of paper Fig. 3.

    tau = KP (q_ref - q) + KD (qd_ref - qd) + K q_ref + D(q) qd_ref
          + B(q) qdd_ref + C(q, qd) qd_ref + G(q)                        (eq. 17)

followed by *sub-map 1* ``tau_xyz_i = alpha_i^-1(q_i) tau_i`` and *sub-map 2*, the
optimal allocation ``tau_xyz -> f`` (:func:`pccjax.allocate`).

Charts. :func:`pd_compensation` evaluates eq. 17 in the chart it is given.
:func:`control_forces` always evaluates the whole chain in the curvature chart
``k = (kx, ky, dL)`` per segment, where ``B`` is invertible and ``alpha_k^-1`` is
smooth at the straight pose; the paper's generalized inverse (eq. 7) is discontinuous
at ``theta = 0`` and is not used. States and references given in the paper's chart
(``chart="paper"``) are converted first:

- state: ``k = to_curvature(q)``, ``kd = (dk/dq) qd`` (a ``jax.jvp`` of
  :func:`pccjax.to_curvature`);
- reference: ``k_ref = to_curvature(q_ref)``, ``kd_ref = (dk/dq) qd_ref``,
  ``kdd_ref = (dk/dq) qdd_ref + d^2k/dq^2 [qd_ref, qd_ref]`` (a second ``jax.jvp``,
  i.e. the exact chain rule for ``k_ref(t) = to_curvature(q_ref(t))``).

The gains are always those of the curvature chart (``(kx, ky, dL)`` per segment),
so a bending gain acts isotropically on the curvature vector; :func:`default_gains`
builds them from the robot's inertia.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from pccjax._src.model import chain as _chain
from pccjax._src.actuation.chambers import SINGULAR_MARGIN, alpha_inv_curvature, default_singular_tol, singular_curvature
from pccjax._src.actuation.allocation import admissible_margin, allocate
from pccjax._src.actuation.tendon_allocation import allocate_tendon_robot
from pccjax._src.model.dynamics import (
    damping_diag,
    node_weights,
    stiffness_diag,
    mass_matrix,
)
from pccjax._src.model.kinematics import check_chart, check_config, to_curvature
from pccjax._src.model.robot import Robot


class Gains(NamedTuple):
    """Diagonal gains of eq. 17 (a pytree: both fields are leaves).

    Attributes:
      kp: (3n,) proportional gains ``diag(K_P)`` [N m / rad, N m / rad, N / m per
        segment in the curvature chart].
      kd: (3n,) derivative gains ``diag(K_D)`` [N m s / rad, ..., N s / m].
    """

    kp: jax.Array
    kd: jax.Array


class State(NamedTuple):
    """Configuration and velocity (a pytree).

    Attributes:
      k: (3n,) configuration (curvature chart ``(kx, ky, dL)`` per segment unless
        a function says otherwise) [rad, rad, m].
      kd: (3n,) its time derivative [rad/s, rad/s, m/s].
    """

    k: jax.Array
    kd: jax.Array


class Reference(NamedTuple):
    """A reference and its first two time derivatives (a pytree).

    Attributes:
      k: (..., 3n) reference configuration (curvature chart unless said otherwise).
      kd: (..., 3n) its velocity.
      kdd: (..., 3n) its acceleration.
    """

    k: jax.Array
    kd: jax.Array
    kdd: jax.Array


class ControlInfo(NamedTuple):
    """What :func:`control_forces` computed on the way to ``f``.

    Attributes:
      tau: (3n,) generalized forces of eq. 17, curvature chart.
      tau_xyz: (n, 3) commanded local wrenches ``alpha_k^-1 tau`` per segment
        ``(tau_x, tau_y, f_z)`` [N m, N m, N]; 0 for a segment at a singular alpha
        (theta = pi, 2 pi), whose chambers are then released.
      margin: (n,) :func:`pccjax.admissible_margin` of ``tau_xyz`` [N m];
        ``>= 0`` iff the segment's wrench is producible;
        :data:`pccjax.SINGULAR_MARGIN` at a singular alpha.
      feasible: (n,) bool, ``margin >= 0``. Where False the segment is saturated:
        ``f`` is the admissible force closest in wrench (zero at a singular alpha),
        and ``g(k) f != tau``.

    With tendons (docs/tendons.md §7) ``f`` is the actuator vector (4n + m,) of the one
    QP over all actuators, ``tau_xyz`` the wrench ``alpha_k^-1 (tau + J_l^T T)`` left to
    the chambers at the tensions ``T`` used, ``margin`` its admissible margin, and
    ``feasible`` whether the robot as a whole produces ``tau`` (the same for every
    segment but singular ones).
    """

    tau: jax.Array
    tau_xyz: jax.Array
    margin: jax.Array
    feasible: jax.Array

    @property
    def saturated(self):
        """(n,) bool: the commanded ``tau_i`` was not produced: the allocation could not
        produce the wrench, or alpha is singular (the segment was released)."""
        return ~self.feasible


def default_gains(robot: Robot, *, bandwidth: float = 5.0, damping_ratio: float = 1.0) -> Gains:
    """Diagonal gains from the robot's inertia at the straight pose (curvature chart).

    With ``b = diag(B(0))`` (curvature chart) and ``K``, ``D`` the stiffness and
    damping diagonals, every coordinate is given the closed-loop natural frequency
    ``bandwidth`` as if it were decoupled (the error dynamics of eq. 17 with an
    exact model are ``B e'' + (KD + D) e' + (KP + K) e = 0``)::

        kp = max(bandwidth^2 b - K, 0),    kd = max(2 damping_ratio bandwidth b - D, 0)

    Coordinates whose own stiffness already exceeds ``bandwidth^2 b`` (for the
    paper's robot: all the axial ones) get no proportional gain. The inertia is
    strongly coupled along the chain, so the true closed-loop modes differ: for the
    paper's robot and ``bandwidth = 5`` the slowest mode decays at about 2.5 s^-1
    and the fastest is about 840 s^-1 (stable under RK4 with dt = 1 ms). This is
    an ordinary host-side helper (not jitted; it evaluates ``B`` once).

    Args:
      robot: the robot.
      bandwidth: closed-loop natural frequency [rad/s], > 0.
      damping_ratio: > 0 (1: critical damping of each decoupled coordinate).

    Returns:
      :class:`Gains` with (3n,) ``kp`` and ``kd``.
    """
    if not bandwidth > 0:
        raise ValueError(f"bandwidth: must be > 0, got {bandwidth}")
    if not damping_ratio > 0:
        raise ValueError(f"damping_ratio: must be > 0, got {damping_ratio}")
    zero = jnp.zeros(3 * robot.n_segments, dtype=robot.dtype)
    b = jnp.diag(mass_matrix(robot, zero, chart="curvature"))
    K = stiffness_diag(robot, "curvature")
    D = damping_diag(robot, zero, "curvature")
    kp = jnp.maximum(bandwidth**2 * b - K, 0.0)
    kd = jnp.maximum(2.0 * damping_ratio * bandwidth * b - D, 0.0)
    return Gains(kp=kp, kd=kd)


def _check_gains(robot: Robot, gains) -> Gains:
    if not isinstance(gains, Gains):
        if isinstance(gains, tuple) and len(gains) == 2:
            gains = Gains(*gains)
        else:
            raise ValueError(f"gains: expected Gains(kp, kd), got {type(gains).__name__}")
    m = 3 * robot.n_segments
    kp, kd = jnp.asarray(gains.kp), jnp.asarray(gains.kd)
    for name, g in (("gains.kp", kp), ("gains.kd", kd)):
        if g.shape != (m,):
            raise ValueError(f"{name}: expected shape ({m},), got {g.shape}")
    return Gains(kp, kd)


def compensation_torque(robot: Robot, q, qd, qd_ref, qdd_ref, chart: str):
    """``B(q) qdd_ref + C(q, qd) qd_ref + G(q)`` in ``chart``, (3n,).

    One forward-mode pass over the chain (pccjax._src.model.chain, along ``qd``), then the
    recursive Newton-Euler sum ``sum_nodes w m J^T (J qdd_ref + J_dot qd_ref)``
    (:func:`pccjax._src.model.chain.inertial_force`; ``C(q, qd) qd_ref`` is the Christoffel form
    of :func:`pccjax.coriolis_matrix`, for a metric built from point masses, and
    ``J_dot qd_ref`` is linear in ``qd_ref``) plus G
    (:func:`pccjax._src.model.chain.inertial_gravity_force`): B itself is never formed, so
    neither is its derivative in a gradient.
    """
    s, mw = node_weights(robot, q.dtype)
    segs, dsegs = jax.jvp(lambda x: _chain.segments(robot, x, chart, s), (q,), (qd,))
    return _chain.inertial_gravity_force(robot, segs, dsegs, mw, qd_ref, qdd_ref)


def _pd_compensation(robot, gains, q, qd, q_ref, qd_ref, qdd_ref, chart):
    compensation = compensation_torque(robot, q, qd, qd_ref, qdd_ref, chart)
    return pd_torque(robot, gains, q, qd, q_ref, qd_ref, compensation, chart)


def pd_torque(robot, gains, q, qd, q_ref, qd_ref, compensation, chart):
    """Eq. 17 given ``compensation = B(q) qdd_ref + C(q, qd) qd_ref + G(q)``."""
    K = stiffness_diag(robot, chart)
    D = damping_diag(robot, q, chart)
    return gains.kp * (q_ref - q) + gains.kd * (qd_ref - qd) + K * q_ref + D * qd_ref + compensation


def pd_compensation(robot: Robot, gains: Gains, q, qd, q_ref, qd_ref, qdd_ref, *, chart: str):
    """The controller of eq. 17, evaluated in ``chart``.

    ``tau = KP (q_ref - q) + KD (qd_ref - qd) + K q_ref + D(q) qd_ref
    + B(q) qdd_ref + C(q, qd) qd_ref + G(q)`` with diagonal ``KP``, ``KD`` and the
    model terms of :mod:`pccjax` (``stiffness_matrix``, ``damping_matrix``,
    ``mass_matrix``, ``coriolis_matrix``, ``gravity_vector``) in the same chart.
    At ``q = q_ref``, ``qd = qd_ref = 0``, ``qdd_ref = 0`` it is exactly the static
    compensation ``K q_ref + G(q_ref)``.

    Args:
      robot: the robot (its model is used for the compensation).
      gains: :class:`Gains` (3n,) diagonals, in ``chart``.
      q, qd: (3n,) configuration and velocity in ``chart``.
      q_ref, qd_ref, qdd_ref: (3n,) reference and its derivatives in ``chart``.
      chart: ``"curvature"`` or ``"paper"`` (required: the arrays are read in it;
        ``"paper"`` is eq. 17 literally in the paper's coordinates; B is singular at theta = 0 there, which eq. 17 does
        not mind, but sub-map 1 does: see :func:`control_forces`).

    Returns:
      (3n,) generalized forces ``tau`` in ``chart``.
    """
    check_chart(chart)
    gains = _check_gains(robot, gains)
    names = ("q", "qd", "q_ref", "qd_ref", "qdd_ref")
    args = [check_config(robot, x, chart, name) for x, name in zip((q, qd, q_ref, qd_ref, qdd_ref), names)]
    return _pd_compensation_jit(robot, gains, *args, chart=chart)


_pd_compensation_jit = jax.jit(_pd_compensation, static_argnames=("chart",))




def state_from_paper(q, qd) -> State:
    """A paper-chart state ``(q, qd)`` in the curvature chart.

    ``k = to_curvature(q)``, ``kd = (dk/dq) qd`` (a ``jax.jvp``). Works on any
    leading batch shape.

    Args:
      q, qd: (..., 3n) paper chart ``(phi, theta, dL)`` per segment.

    Returns:
      :class:`State` ``(k, kd)``, (..., 3n) each.
    """
    q, qd = jnp.asarray(q), jnp.asarray(qd)
    if q.shape != qd.shape or q.ndim < 1 or q.shape[-1] % 3:
        raise ValueError(f"q, qd: expected equal shapes (..., 3n), got {q.shape} and {qd.shape}")
    k, kd = jax.jvp(to_curvature, (q,), (qd,))
    return State(k, kd)


def reference_from_paper(q_ref, qd_ref=None, qdd_ref=None) -> Reference:
    """A paper-chart reference in the curvature chart (exact chain rule).

    ``k_ref = to_curvature(q_ref)``, ``kd_ref = (dk/dq) qd_ref`` and
    ``kdd_ref = (dk/dq) qdd_ref + d^2k/dq^2 [qd_ref, qd_ref]``: the first and second
    time derivatives of ``to_curvature(q_ref(t))``, by two nested ``jax.jvp``.
    Missing derivatives are zero. Works on any leading batch shape (e.g. a sampled
    trajectory (steps, 3n)).

    Args:
      q_ref: (..., 3n) paper chart.
      qd_ref, qdd_ref: (..., 3n) or None.

    Returns:
      :class:`Reference` ``(k, kd, kdd)``, (..., 3n) each.
    """
    q_ref = jnp.asarray(q_ref)
    if q_ref.ndim < 1 or q_ref.shape[-1] % 3:
        raise ValueError(f"q_ref: expected shape (..., 3n), got {q_ref.shape}")
    qd_ref = jnp.zeros_like(q_ref) if qd_ref is None else jnp.asarray(qd_ref)
    qdd_ref = jnp.zeros_like(q_ref) if qdd_ref is None else jnp.asarray(qdd_ref)
    for name, a in (("qd_ref", qd_ref), ("qdd_ref", qdd_ref)):
        if a.shape != q_ref.shape:
            raise ValueError(f"{name}: expected shape {q_ref.shape}, got {a.shape}")
    first = lambda q, v: jax.jvp(to_curvature, (q,), (v,))
    (k, kd), (_, kdd) = jax.jvp(first, (q_ref, qd_ref), (qd_ref, qdd_ref))
    return Reference(k, kd, kdd)


def as_pair(x, name):
    if isinstance(x, State):
        return x
    if isinstance(x, (tuple, list)) and len(x) == 2:
        return State(*x)
    raise ValueError(f"{name}: expected State(k, kd) or a pair, got {type(x).__name__}")


def as_reference(x, name="reference"):
    if isinstance(x, Reference):
        return x
    if isinstance(x, (tuple, list)) and len(x) == 3:
        return Reference(*x)
    raise ValueError(f"{name}: expected Reference(k, kd, kdd) or a triple, got {type(x).__name__}")


def _control_forces_curvature(robot: Robot, gains: Gains, state: State, reference: Reference):
    """The chain of Fig. 3 for curvature-chart state and reference (no checks)."""
    k, kd = state
    tau = _pd_compensation(robot, gains, k, kd, reference.k, reference.kd, reference.kdd, "curvature")
    return to_forces(robot, k, tau)


def to_forces(robot: Robot, k, tau):
    """Sub-map 1 (``tau_xyz_i = alpha_k^-1(k_i) tau_i``) and the allocation: ``(f, info)``.

    Where alpha is singular (theta_i = pi, 2 pi: ``alpha_k^-1`` is unbounded, about
    5e17 N for the paper's robot at theta = pi in float64) no finite wrench produces
    ``tau_i``: that segment's chambers are released (``tau_xyz_i = 0``, so ``f_i = 0``)
    and it is reported saturated (``feasible`` False, ``margin`` =
    :data:`pccjax.SINGULAR_MARGIN`), with ``alpha_k^-1`` evaluated at a stand-in
    configuration so that no inf or NaN enters values or gradients.

    With tendons, :func:`pccjax._src.actuation.tendon_allocation.allocate_tendon_robot`
    (one QP over the chambers and tendons; ``f`` is then (4n + m,)).
    """
    n = robot.n_segments
    ks = k.reshape(n, 3)
    singular = singular_curvature(ks, default_singular_tol(ks.dtype))
    if robot.tendons.count:  # one QP over all actuators (docs/tendons.md §7)
        u, wrench, margin, feasible = allocate_tendon_robot(robot, k, tau, "curvature", singular)
        return u, ControlInfo(tau=tau, tau_xyz=wrench, margin=margin, feasible=feasible)
    stand_in = ks.at[:, :2].set(0.0)  # straight, same length
    ainv = jax.vmap(alpha_inv_curvature)(jnp.where(singular[:, None], stand_in, ks), robot.rest_length)
    tau_xyz = jnp.einsum("iab,ib->ia", ainv, tau.reshape(n, 3))
    tau_xyz = jnp.where(singular[:, None], 0.0, tau_xyz)
    f, feasible = allocate(robot, tau_xyz)
    margin = admissible_margin(robot, tau_xyz)
    margin = jnp.where(singular, jnp.asarray(SINGULAR_MARGIN, margin.dtype), margin)
    return f, ControlInfo(tau=tau, tau_xyz=tau_xyz, margin=margin, feasible=feasible & ~singular)


def _validated_inputs(robot, gains, state, reference, chart):
    check_chart(chart)
    gains = _check_gains(robot, gains)
    state = as_pair(state, "state")
    reference = as_reference(reference)
    q = check_config(robot, state[0], chart, "state.k")
    qd = check_config(robot, state[1], chart, "state.kd")
    ref = [check_config(robot, x, chart, f"reference.{f}") for x, f in zip(reference, Reference._fields)]
    return gains, State(q, qd), Reference(*ref)


def control_forces(robot: Robot, gains: Gains, state, reference, *, chart: str):
    """Chamber forces from eq. 17 through sub-map 1 and the allocation (paper Fig. 3).

    ``tau`` = :func:`pd_compensation` in the curvature chart, then per segment
    ``tau_xyz_i = alpha_k^-1(k_i) tau_i`` (the smooth inverse of
    ``alpha_k = (dq/dk)^T alpha``, with ``alpha`` of eq. 5), then
    :func:`pccjax.allocate` (least-norm ``f`` within the robot's force bounds;
    where ``tau_xyz`` is not producible, the admissible force closest in wrench).
    The result is continuous through the straight pose. At a singular alpha
    (theta_i = pi, 2 pi, to ``sqrt(eps)`` of the dtype in ``|sin(theta) / theta|``:
    about 5e-8 rad in float64, 1e-3 rad in float32) segment i is released instead
    (``f_i = 0``, flagged in ``info``); this is discontinuous with its neighbourhood,
    where the commanded wrench grows like ``1 / sin(theta_i)`` and the allocation
    saturates (for vacuum chambers near theta = pi often at ``f_i = 0`` as well).

    Args:
      robot: the robot.
      gains: :class:`Gains`, curvature chart, (3n,) each.
      state: :class:`State` ``(k, kd)`` (or a pair), (3n,) each, in ``chart``.
      reference: :class:`Reference` ``(k, kd, kdd)`` (or a triple), (3n,) each,
        in ``chart``.
      chart: chart of ``state`` and ``reference`` (required: ``"curvature"``, the
        chart of :class:`State` and of :func:`pccjax.simulate`, or ``"paper"``, which converts both to
        the curvature chart first (:func:`state_from_paper`,
        :func:`reference_from_paper`); the control law and the gains are those of
        the curvature chart either way.

    Returns:
      ``(f, info)``: (4n,) chamber forces [N] and :class:`ControlInfo`.
    """
    gains, state, reference = _validated_inputs(robot, gains, state, reference, chart)
    return _control_forces_jit(robot, gains, state, reference, chart=chart)


@functools.partial(jax.jit, static_argnames=("chart",))
def _control_forces_jit(robot, gains, state, reference, *, chart):
    if chart == "paper":
        state, reference = state_from_paper(*state), reference_from_paper(*reference)
    return _control_forces_curvature(robot, gains, state, reference)


class PDController(NamedTuple):
    """Eq. 17 plus the allocation as a controller for :func:`pccjax.simulate`.

    A pytree (``gains`` and ``model`` are leaves, so changing them does not
    recompile). Calling it evaluates :func:`control_forces` on curvature-chart
    ``state`` and ``reference``.

    Attributes:
      gains: :class:`Gains` (curvature chart).
      model: the robot whose model the controller compensates and allocates with;
        ``None`` (default) uses the simulated robot itself (exact model).
    """

    gains: Gains
    model: Robot | None = None

    def __call__(self, robot: Robot, t, state: State, reference: Reference):
        """``(f (4n,), ControlInfo)`` at time ``t`` [s] (``t`` is unused: eq. 17 is
        time-invariant given the reference)."""
        del t
        model = robot if self.model is None else self.model
        return _control_forces_curvature(model, self.gains, state, reference)


class ConstantForces(NamedTuple):
    """Open loop: the same chamber forces at every step (a pytree).

    ``ConstantForces(jnp.zeros(4 * n))`` is the passive robot.

    Attributes:
      f: (4n,) chamber forces [N] (with m tendons (4n + m,), tensions last).
    """

    f: jax.Array

    def __call__(self, robot: Robot, t, state: State, reference: Reference):
        """``(f (4n,), ())``."""
        del robot, t, state, reference
        return jnp.asarray(self.f), ()
