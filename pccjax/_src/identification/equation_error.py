"""The equation-error loss: eq. 1 as a regression, affine in the parameter values.

Eq. 1 of the paper, in the curvature chart ``k = (kx, ky, dL)`` per segment::

    g(k) f = B(k) kdd + C(k, kd) kd + G(k) + K k + D kd                    (eq. 1)

``formulation="acceleration"``
  Eq. 1 is evaluated at every sample with ``k``, ``kd``, ``kdd`` from a
  Savitzky-Golay (local polynomial) filter of the measured ``q``
  (:func:`savgol`), and its residual is minimised. A measured ``qd`` is not used
  here: under the zero-order hold the velocity has a kink at every sample, and
  its sampled values alias into the filtered derivative (an O(dt^2) bias),
  whereas ``q`` is smooth enough. Under the hold ``kdd`` jumps at each sample;
  the filter sees the trajectory's smooth part, whose acceleration at ``t_i`` is
  the mean of the held accelerations over ``[t_{i-1}, t_i]``. As eq. 1 is affine
  in ``f`` at fixed ``(k, kd)``, it is paired with the force
  ``(-f[i-2] + 13 f[i-1] + 13 f[i] - f[i+1]) / 24`` (that mean to O(dt^4); the
  plain ``(f[i-1] + f[i]) / 2`` leaves an O(dt^2) bias in the parameters).
  Samples within half a filter window of either end are dropped.

``formulation="momentum"``
  needs no accelerations. With ``p = B(k) kd`` and ``T = kd^T B kd / 2``, and the
  Christoffel ``C``, eq. 1 reads ``dp/dt = h`` with
  ``h = g(k) f - G - K k - D kd + dT/dk``. Integrated against a smooth kernel
  ``w`` that vanishes at both ends (``sin^4`` over ``kernel_window`` samples,
  kernels overlapping by half), ``int (w h + w' p) dt = 0`` by parts: one
  residual per kernel and coordinate, from ``k`` and ``kd`` only (Savitzky-Golay
  value and first derivative, so a narrow filter suffices). The force held over
  each step is integrated with the same 4-point weights as above (exact to
  O(dt^4) here). On noisy records a second derivative of ``q`` amplifies the
  noise, and a filter wide enough to suppress it distorts the motion, so this
  form is the more accurate one on noisy data (``experiments/identify.py``
  compares the two); noise-free, both are exact to the round-off of the fit.

Every parameter fittable by this method enters eq. 1 linearly (``B``, ``C``,
``G`` are linear in each segment's mass, ``K`` in the stiffnesses, ``D`` in the
dampings, ``g f`` in ``delta``), so in both forms the residual is an affine
function ``A z + b`` of the parameter values z (:class:`Regression`). ``A`` is
evaluated once by forward mode and the fit runs on it;
:func:`equation_error_lstsq` solves the same system by linear least squares.
Rows are weighted by the spread of the measured generalized force per
coordinate, so the residual is dimensionless.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pccjax._src.model import chain as _chain
from pccjax._src.control.controller import compensation_torque
from pccjax._src.model.dynamics import damping_diag, node_weights, stiffness_diag
from pccjax._src.model.robot import Robot
from pccjax._src.control.stepping import applied_forces
from pccjax._src.identification.data import MotionData, check_motion_data, savgol
from pccjax._src.identification.options import FitOptions, check_fit_options
from pccjax._src.identification.params import Spec, make_spec, values_from_flat, with_values


class Regression(NamedTuple):
    """Weighted affine residual ``A z + b`` of eq. 1 in the parameter values z (P,)
    (spec order; one entry per shared name), M residual rows, dimensionless."""

    A: jax.Array  # (M, P)
    b: jax.Array  # (M,)


def _eq1_residual(robot: Robot, k, kd, kdd, f):
    """``B kdd + C kd + G + K k + D kd - g f`` at one sample (3n,), curvature chart."""
    lhs = compensation_torque(robot, k, kd, kd, kdd, "curvature")
    lhs = lhs + stiffness_diag(robot, "curvature") * k + damping_diag(robot, k, "curvature") * kd
    return lhs - applied_forces(robot, k, f)


def _residual_all(robot0, spec, z, k, kd, kdd, f, weight):
    """Eq. 1 residuals (N * 3n,) at N samples for the parameter values z, each
    coordinate divided by its row weight (3n,)."""
    robot = with_values(robot0, values_from_flat(spec, z))
    r = jax.vmap(lambda a, b, c, d: _eq1_residual(robot, a, b, c, d))(k, kd, kdd, f)
    return (r / weight[None, :]).reshape(-1)


def _regression_impl(robot0, k, kd, kdd, f, weight, z0, *, spec):
    """:class:`Regression` of the acceleration form: ``A`` column by column by
    forward mode (exact: the residual is affine in z), ``b = r(z0) - A z0``."""
    fn = lambda z: _residual_all(robot0, spec, z, k, kd, kdd, f, weight)
    r0, lin = jax.linearize(fn, z0)
    A = jax.vmap(lin, out_axes=1)(jnp.eye(z0.shape[0], dtype=z0.dtype))
    return Regression(A=A, b=r0 - A @ z0)


_regression_jit = jax.jit(_regression_impl, static_argnames=("spec",))


def _z_from_u(spec, u):
    """Concatenated parameter values z (P,) from the log-space variables."""
    return jnp.concatenate([jnp.exp(u[name]) for name in spec.names])


def equation_error_loss(spec, u, reg: Regression):
    """``0.5 * mean((A z + b)^2)`` at ``z = exp(u)`` (dimensionless)."""
    r = reg.A @ _z_from_u(spec, u) + reg.b
    return 0.5 * jnp.mean(r**2)


def _equation_error_samples(data: MotionData, filt, dtype):
    """Filtered (k, kd, kdd) and paired forces (module docstring) on the interior
    samples, each (N, 3n) or (N, 4n) in ``dtype``."""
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


def regression(robot0: Robot, data: MotionData, spec: Spec, filt, form=("acceleration", 200)):
    """The :class:`Regression` of a validated record.

    Args:
      filt: ``(filter_window, filter_order)`` of the Savitzky-Golay filter.
      form: ``(formulation, kernel_window)`` (module docstring).
    """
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
        robot = with_values(robot0, values_from_flat(spec, z))
        return jax.vmap(lambda a, b, c: _momentum_sample(robot, a, b, c))(k, kd, f)

    (p0, h0), lin = jax.linearize(fn, z0)
    Ap, Ah = jax.vmap(lin, out_axes=-1)(jnp.eye(z0.shape[0], dtype=z0.dtype))
    return Ap, p0 - Ap @ z0, Ah, h0 - Ah @ z0


_momentum_jit = jax.jit(_momentum_impl, static_argnames=("spec",))


def _momentum_regression(robot0: Robot, data: MotionData, spec: Spec, filt, kernel: int, z0):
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
    return Regression(A=cast(A.reshape(-1, A.shape[-1])), b=cast(b.reshape(-1)))


FORMULATIONS = ("acceleration", "momentum")
"""Forms of eq. 1 for ``method="equation_error"`` (module docstring)."""


def check_formulation(formulation, kernel):
    """Validates ``formulation`` (one of :data:`FORMULATIONS`) and ``kernel_window``
    (an int >= 4); raises ValueError."""
    if formulation not in FORMULATIONS:
        raise ValueError(f"formulation: must be one of {FORMULATIONS}, got {formulation!r}")
    if isinstance(kernel, bool) or not isinstance(kernel, (int, np.integer)) or kernel < 4:
        raise ValueError(f"kernel_window: must be an int >= 4, got {kernel!r}")


def equation_error_lstsq(
    robot0: Robot,
    data: MotionData,
    *,
    options: FitOptions | None = None,
) -> Robot:
    """The equation-error fit solved exactly by linear least squares (no optimiser).

    Minimises the same residual as ``fit_parameters`` with
    ``FitOptions(method="equation_error")`` over the parameter values themselves (not
    their logs; nothing keeps them positive). A reference for the gradient fit and an
    initial guess for the rollout fit.

    Args:
      robot0, data: as :func:`fit_parameters`.
      options: :class:`FitOptions`; its ``params``, ``shared``, ``filter_window``,
        ``filter_order``, ``formulation`` and ``kernel_window`` are used (the method
        is the equation error whatever ``method`` says).

    Returns:
      the fitted robot (robot0 with the selected fields replaced).

    Raises:
      ValueError: on bad input (as :func:`fit_parameters`), or if the solution has
        a non-positive value (the record does not identify that parameter).
    """
    o = check_fit_options(options)
    spec = make_spec(robot0, o.params, o.shared, "equation_error")
    check_formulation(o.formulation, o.kernel_window)
    data = check_motion_data(data, robot0.n_segments)
    reg = regression(robot0, data, spec, (o.filter_window, o.filter_order), (o.formulation, o.kernel_window))
    A, b = np.asarray(reg.A, np.float64), np.asarray(reg.b, np.float64)
    z, *_ = np.linalg.lstsq(A, -b, rcond=None)
    vals = values_from_flat(spec, jnp.asarray(z, robot0.dtype))
    for name, v in vals.items():
        if not np.all(np.asarray(v) > 0):
            raise ValueError(f"equation_error_lstsq: fitted {name} = {np.asarray(v)} is not positive")
    return robot0.replace(**vals)
