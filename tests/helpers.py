"""Shared test helpers: finite differences, relative errors, configurations near the
special curvatures theta = 0, pi, 2 pi, and hypothesis strategies for robots and states.

Only the public namespace ``pccjax`` and the independent NumPy reference
``tests/numpy_reference.py`` are used here, so these helpers do not depend on the
package's internal module layout.

Charts (``pccjax.to_curvature`` / ``pccjax.from_curvature``), per segment ``i``:

- ``chart="paper"``: ``(phi_i, theta_i, dL_i)``; the library's canonical range is
  ``theta >= 0``, ``phi in [0, 2 pi)`` (what ``from_curvature`` returns, and the
  default limits of ``make_robot``);
- ``chart="curvature"``: ``(kx_i, ky_i, dL_i) = (theta cos phi, theta sin phi, dL)``.

A configuration is a flat (3n,) float64 array ``[seg_1, seg_2, ...]``; segment ``i``
has length ``rest_length_i + dL_i``, which the generators keep positive.

Everything is float64 (``tests/conftest.py`` enables x64).
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import strategies as st

import pccjax

import numpy_reference as nr

TWO_PI = 2.0 * math.pi
EPS = float(np.finfo(np.float64).eps)

# ---------------------------------------------------------------------------------------
# Finite differences
# ---------------------------------------------------------------------------------------

FD_REL_STEP = (3.0 * EPS) ** (1.0 / 3.0)  # 8.7e-6: balances truncation and round-off
"""Central-difference step relative to the scale of each coordinate.

For ``D_h f(x) = (f(x + h) - f(x - h)) / (2 h)`` the error is

    |D_h f - f'| <= h^2 / 6 |f'''| + eps |f| / h      (truncation + round-off),

with ``eps`` the float64 epsilon (times a small factor for the round-off of ``f``
itself). If ``f`` varies on the length scale ``s`` of the coordinate
(``|f'''| ~ |f| / s^3``), ``h = (3 eps)^(1/3) s`` minimises the bound, which is then
about ``(3 eps)^(2/3) / 2 |f| / s ~ 5e-11 |f| / s``: relative to the size of a
derivative, ``|f| / s``, about 1e-10. :func:`fd_error_bound` evaluates the bound.
"""


def fd_error_bound(f_scale, x_scale, rel_step=FD_REL_STEP, roundoff=4.0):
    """Bound on the central-difference error for ``f`` of size ``f_scale`` varying on
    the length scale ``x_scale`` (``|f'''| ~ f_scale / x_scale^3``), step
    ``h = rel_step x_scale``; ``roundoff`` multiplies ``eps`` for the error of ``f``."""
    h = rel_step * x_scale
    return h * h / 6.0 * f_scale / x_scale**3 + roundoff * EPS * f_scale / h


def central_difference(f, x, scale=1.0, rel_step=FD_REL_STEP, batched=False):
    """Jacobian of ``f`` at ``x`` by central differences, float64.

    Args:
      f: maps a (d,) float64 array to an array of any shape (NumPy or JAX values);
        with ``batched``, maps (m, d) points to (m, ...) values (evaluated once, on
        all 2 d points).
      x: (d,) point.
      scale: scalar or (d,) length scale of every coordinate (1 for angles and
        curvatures, the segment length for dL); the step is ``rel_step * scale``
        (module docstring, :data:`FD_REL_STEP`, error :func:`fd_error_bound`).

    Returns:
      ``(*f(x).shape, d)`` with entry ``[..., k] = d f / d x_k``.
    """
    x = np.asarray(x, dtype=np.float64)
    d = x.shape[0]
    h = rel_step * np.broadcast_to(np.asarray(scale, dtype=np.float64), (d,))
    E = np.diag(h)
    # the steps actually taken (x + h - x may differ from h by round-off)
    taken = np.diag(x + E) - np.diag(x - E)
    X = np.concatenate([x + E, x - E])  # (2d, d)
    if batched:
        Y = np.asarray(f(X), dtype=np.float64)
    else:
        Y = np.stack([np.asarray(f(xi), dtype=np.float64) for xi in X])
    D = (Y[:d] - Y[d:]) / taken.reshape((d,) + (1,) * (Y.ndim - 1))
    return np.moveaxis(D, 0, -1)


def directional_difference(f, x, v, rel_step=FD_REL_STEP):
    """``d/dt f(x + t v)`` at ``t = 0`` by a central difference with the step
    ``h = rel_step / max(|v|_inf, tiny)`` in ``t`` (so ``x`` moves by ``rel_step`` in
    the max norm: the coordinates are taken to vary on a scale of order 1)."""
    x = np.asarray(x, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    h = rel_step / max(float(np.max(np.abs(v))), 1e-300)
    return (np.asarray(f(x + h * v), dtype=np.float64) - np.asarray(f(x - h * v), dtype=np.float64)) / (2.0 * h)


# ---------------------------------------------------------------------------------------
# Errors
# ---------------------------------------------------------------------------------------


def rel_err(a, b, floor=1e-12):
    """Max-norm relative error of ``a`` against the reference ``b``:
    ``max|a - b| / max(max|b|, floor)``.

    ``floor`` (in the units of ``b``) is the size below which an error counts as
    absolute: pass the physical scale of the quantity (e.g. ``m g L`` for a gravity
    force) so that a nearly vanishing reference does not blow the ratio up.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.shape != b.shape:
        raise ValueError(f"rel_err: shapes differ, {a.shape} vs {b.shape}")
    if a.size == 0:
        return 0.0
    return float(np.max(np.abs(a - b)) / max(float(np.max(np.abs(b))), floor))


def angle_diff(a, b):
    """Elementwise difference of angles wrapped to ``[-pi, pi]``."""
    d = np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)
    return (d + math.pi) % TWO_PI - math.pi


# ---------------------------------------------------------------------------------------
# Charts (NumPy, independent of pccjax)
# ---------------------------------------------------------------------------------------


def np_to_curvature(q):
    """(..., 3n) paper chart -> curvature chart (via the reference's formula)."""
    q = np.asarray(q, dtype=np.float64)
    return nr.to_curvature(q.reshape(-1, q.shape[-1])).reshape(q.shape)


def np_from_curvature(k):
    """(..., 3n) curvature chart -> paper chart with ``theta = |k| >= 0`` and
    ``phi = atan2(ky, kx)`` in ``[0, 2 pi)`` (``phi = 0`` at ``k = 0``), by ``hypot``."""
    k = np.asarray(k, dtype=np.float64)
    ks = k.reshape(k.shape[:-1] + (-1, 3))
    theta = np.hypot(ks[..., 0], ks[..., 1])
    phi = np.mod(np.arctan2(ks[..., 1], ks[..., 0]), TWO_PI)
    phi = np.where(phi >= TWO_PI, 0.0, phi)
    return np.stack([phi, theta, ks[..., 2]], axis=-1).reshape(k.shape)


def coordinate_scales(robot):
    """(3n,) length scale of every coordinate: 1 for angles / curvatures, the segment
    rest length for dL (the step scale for :func:`central_difference`)."""
    L0 = np.asarray(robot.rest_length, dtype=np.float64)
    return np.stack([np.ones_like(L0), np.ones_like(L0), L0], axis=-1).reshape(-1)


# ---------------------------------------------------------------------------------------
# Configurations near theta = 0, pi, 2 pi
# ---------------------------------------------------------------------------------------

SPECIAL_THETAS = (0.0, math.pi, TWO_PI)
"""The special curvatures: the paper chart's singularity (0) and the singularities of
the actuation map alpha (``sin theta = 0``: pi, 2 pi)."""

SPECIAL_OFFSETS = (0.0, 1e-12, 1e-8, 1e-6, 1e-4, 1e-2)
"""Distances from a special curvature: exactly on it, at round-off distance (1e-12),
small (1e-8 to 1e-4, where removable singularities such as ``sin(theta)/theta`` are
evaluated by series or cancel) and clearly off it (1e-2)."""


def _thetas_near(centers, offsets, signs):
    # theta >= 0 (the canonical paper chart): at 0 only the positive side
    th = np.asarray(centers) + np.asarray(signs) * np.asarray(offsets)
    return np.where(np.asarray(centers) == 0.0, np.abs(th), th)


def special_configurations(n, chart="paper", *, rest_length=1.0, offsets=SPECIAL_OFFSETS, seed=0):
    """Configurations of an n-segment robot whose curvatures are near 0, pi, 2 pi.

    Every combination (special curvature c, offset delta, side) appears for every
    segment: configuration ``j`` gives segment ``i`` the curvature
    ``theta = c + side * delta`` (``|delta|`` at ``c = 0``, so that ``theta >= 0``),
    with the curvature centres rotated across the segments so that straight,
    half-circle and full-circle segments are chained in every order. ``phi`` is
    uniform in ``[0, 2 pi)`` and ``dL`` uniform in ``[-0.5, 0.2] rest_length``
    (seeded, deterministic).

    Args:
      n: number of segments.
      chart: ``"paper"`` (``(phi, theta, dL)``) or ``"curvature"``
        (``(theta cos phi, theta sin phi, dL)``).
      rest_length: scalar or (n,) rest lengths (for the range of dL).
      offsets: distances from the special curvatures.
      seed: seed of the phi and dL draws.

    Returns:
      (m, 3n) float64 array, ``m = 3 * len(offsets) * 2``.
    """
    if chart not in ("paper", "curvature"):
        raise ValueError(f"chart: {chart!r}")
    rng = np.random.default_rng(seed)
    L0 = np.broadcast_to(np.asarray(rest_length, dtype=np.float64), (n,))
    rows = []
    for ci in range(len(SPECIAL_THETAS)):
        for off in offsets:
            for side in (1.0, -1.0):
                centers = [SPECIAL_THETAS[(ci + i) % len(SPECIAL_THETAS)] for i in range(n)]
                theta = _thetas_near(centers, [off] * n, [side] * n)
                phi = rng.uniform(0.0, TWO_PI, n)
                dl = rng.uniform(-0.5, 0.2, n) * L0
                rows.append(np.stack([phi, theta, dl], axis=-1).reshape(-1))
    q = np.asarray(rows)
    return np_to_curvature(q) if chart == "curvature" else q


# ---------------------------------------------------------------------------------------
# Hypothesis strategies
# ---------------------------------------------------------------------------------------


def _floats(lo, hi):
    # no subnormals: XLA on CPU flushes them to zero, NumPy does not
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False, allow_subnormal=False)


def log_uniform(lo, hi):
    """Floats in ``[lo, hi]``, uniform in log (for parameters spanning decades)."""
    return _floats(math.log(lo), math.log(hi)).map(math.exp)


@st.composite
def thetas(draw):
    """One segment curvature ``theta >= 0``: generic in ``[0, 2.2 pi]`` (0 or above
    1e-100) or near 0, pi, 2 pi (offsets :data:`SPECIAL_OFFSETS`, either side), each
    half the time."""
    if draw(st.booleans()):
        # (below 1e-100 taken as 0: theta^2, the size of the phi inertia, would
        # underflow, which says nothing about the model)
        th = draw(_floats(0.0, 2.2 * math.pi))
        return 0.0 if th < 1e-100 else th
    c = draw(st.sampled_from(SPECIAL_THETAS))
    off = draw(st.sampled_from(SPECIAL_OFFSETS))
    side = draw(st.sampled_from((1.0, -1.0)))
    return float(_thetas_near(c, off, side))


@st.composite
def robots(draw, n_segments=st.integers(1, 4), actuation=st.just("vacuum"), gravity=None):
    """Physically plausible n-segment robots (:func:`pccjax.make_robot`).

    Per segment: rest length 0.05-1.5 m, mass 0.01-2 kg, bending stiffness
    0.005-5 N m/rad, axial stiffness 5-2000 N/m, damping 0-0.5 (both), body radius
    0.005-0.1 m with the chambers at 30-90 % of it (``delta``), force bound
    ``inf`` or 1-200 N. Gravity 9.81 m/s^2 along -z, or (``gravity`` None, half the
    time) along a random direction.

    Only array fields vary: ``quad_order`` stays at its default and ``actuation``
    is drawn from ``actuation`` (default: vacuum only), because both are static
    metadata of the :class:`pccjax.Robot` pytree, and every new value would compile
    every jitted function again.
    """
    n = draw(n_segments)
    per = lambda s: np.array([draw(s) for _ in range(n)])  # noqa: E731
    radius = per(log_uniform(0.005, 0.1))
    delta = radius * per(_floats(0.3, 0.9))
    force_bound = per(st.one_of(st.just(math.inf), log_uniform(1.0, 200.0)))
    if gravity is None:
        if draw(st.booleans()):
            g = np.array([0.0, 0.0, -9.81])
        else:
            v = np.array([draw(_floats(-1.0, 1.0)) for _ in range(3)])
            nv = np.linalg.norm(v)
            g = np.array([0.0, 0.0, -9.81]) if nv < 1e-3 else 9.81 * v / nv
    else:
        g = np.asarray(gravity, dtype=np.float64)
    L0 = per(log_uniform(0.05, 1.5))
    # limits as make_robot's defaults, with the dL range of configurations() (the
    # library requires rest_length + dL > 0 at the lower limit)
    seg_lo = np.stack([np.zeros(n), np.zeros(n), -0.5 * L0], axis=-1).reshape(-1)
    seg_hi = np.stack([np.full(n, TWO_PI), np.full(n, TWO_PI), 0.2 * L0], axis=-1).reshape(-1)
    return pccjax.make_robot(
        n,
        rest_length=L0,
        mass=per(log_uniform(0.01, 2.0)),
        bend_stiffness=per(log_uniform(0.005, 5.0)),
        axial_stiffness=per(log_uniform(5.0, 2000.0)),
        bend_damping=per(_floats(0.0, 0.5)),
        axial_damping=per(_floats(0.0, 0.5)),
        delta=delta,
        force_bound=force_bound,
        radius=radius,
        gravity=g,
        lower=seg_lo,
        upper=seg_hi,
        actuation=draw(actuation),
    )


@st.composite
def configurations(draw, robot, chart="paper"):
    """A (3n,) configuration of ``robot`` in ``chart``: per segment ``phi`` uniform in
    ``[0, 2 pi)``, ``theta`` from :func:`thetas` (generic or near 0, pi, 2 pi),
    ``dL`` in ``[-0.5, 0.2] rest_length``; converted with the reference's
    ``to_curvature`` for ``chart="curvature"``."""
    n = robot.n_segments
    L0 = np.asarray(robot.rest_length)
    rows = []
    for i in range(n):
        phi = draw(_floats(0.0, TWO_PI).filter(lambda x: x < TWO_PI))
        rows.append([phi, draw(thetas()), draw(_floats(-0.5, 0.2)) * L0[i]])
    q = np.asarray(rows, dtype=np.float64).reshape(-1)
    return np_to_curvature(q) if chart == "curvature" else q


def velocities(n, scale=2.0):
    """(3n,) velocities with entries in ``[-scale, scale]``, not all zero."""
    return st.lists(_floats(-scale, scale), min_size=3 * n, max_size=3 * n).map(np.asarray).filter(
        lambda v: np.max(np.abs(v)) > 1e-3
    )


@st.composite
def robot_states(draw, charts=("paper", "curvature"), n_segments=st.integers(1, 4), with_velocity=False):
    """``(robot, chart, q)`` or, with ``with_velocity``, ``(robot, chart, q, qd)``."""
    robot = draw(robots(n_segments=n_segments))
    chart = draw(st.sampled_from(charts))
    q = draw(configurations(robot, chart))
    if not with_velocity:
        return robot, chart, q
    return robot, chart, q, draw(velocities(robot.n_segments))


# ---------------------------------------------------------------------------------------
# Reference quantities composed from tests/numpy_reference.py
# ---------------------------------------------------------------------------------------


def robot_arrays(robot):
    """NumPy copies of the parameters the reference takes."""
    return dict(
        rest_length=np.asarray(robot.rest_length, dtype=np.float64),
        mass=np.asarray(robot.mass, dtype=np.float64),
        g=np.asarray(robot.gravity, dtype=np.float64),
    )


def reference_mass_matrix(robot, q, chart):
    """Thin-rod inertia ``sum_i m_i sum_j w_j J_ij^T J_ij`` of the reference, with
    ``robot.quad_order`` Gauss-Legendre nodes (the same rule as the library's, so the
    two agree to round-off) and the Jacobians by complex step; in the curvature chart
    the points come from the reference's SE(3)-exponential kinematics.

    Args:
      q: (B, 3n) in ``chart``.

    Returns:
      (B, 3n, 3n).
    """
    p = robot_arrays(robot)
    q = np.atleast_2d(np.asarray(q, dtype=np.float64))
    if chart == "paper":
        return nr.mass_matrix(q, p["rest_length"], p["mass"], robot.quad_order)
    s, w = nr.gauss_legendre_01(robot.quad_order)
    J = nr.complex_step_jacobian(lambda x: nr.backbone_points_curvature(x, p["rest_length"], s), q)
    return np.einsum("i,j,bijxk,bijxl->bkl", p["mass"], w, J, J)


def reference_potential(robot, q, chart):
    """Gravitational energy of the reference (exact centroids by 24-node quadrature):
    (B,) for q (B, 3n) in ``chart``."""
    p = robot_arrays(robot)
    q = np.atleast_2d(np.asarray(q))  # complex-safe (complex-step derivatives)
    fn = nr.potential_gravity if chart == "paper" else nr.potential_gravity_curvature
    return fn(q, p["rest_length"], p["mass"], p["g"])


def reference_elastic_energy(robot, q, chart):
    """``sum_i 1/2 k_bend theta_i^2 + 1/2 k_axial dL_i^2``: (B,) for q (B, 3n) in
    ``chart``."""
    q = np.atleast_2d(np.asarray(q, dtype=np.float64))
    kb, ka = np.asarray(robot.bend_stiffness), np.asarray(robot.axial_stiffness)
    if chart == "paper":
        return nr.elastic_energy(q, kb, ka)
    ks = q.reshape(q.shape[0], -1, 3)  # theta^2 = kx^2 + ky^2
    return 0.5 * (kb * (ks[..., 0] ** 2 + ks[..., 1] ** 2) + ka * ks[..., 2] ** 2).sum(-1)


def chamber_bounds(robot):
    """(n, 4) lower and upper chamber forces (vacuum ``[-F, 0]``, pressure ``[0, F]``),
    from the robot's documented fields (not from ``pccjax.force_bounds``)."""
    F = np.asarray(robot.force_bound, dtype=np.float64)[:, None] * np.ones((1, 4))
    zero = np.zeros_like(F)
    return (-F, zero) if robot.actuation == "vacuum" else (zero, F)
