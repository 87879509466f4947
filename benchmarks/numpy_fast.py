"""NumPy baselines written for speed: the benchmarks' reference for "the same work in
plain NumPy" (docs/performance.md §3).

Everything is vectorized over a leading batch axis (evaluated in cache-sized chunks),
in float64, with closed-form (analytic) derivatives: no complex step, no automatic
differentiation, no quadrature where the model has none. It does not import
``pccjax``; ``robot`` and ``scenario`` arguments are only read through their array
attributes (``np.asarray``), so any object with the same fields works.

Feasibility (:func:`margins`, :func:`verdicts`, :func:`inclusion`): the margins of
``pccjax.config_margins`` in its default ``variant="curvature"`` and ``"points"``
clearance mode: the actuation margin of every segment's steady-state wrench
``alpha_k^-1 (K_k k + G_k)`` in the curvature chart, with the singular band of
unbounded chambers at ``scenario.singular_force``, the signed distances of the check
points (middle and end of every segment) to the obstacle boxes and spheres, the tip's
depth in the target boxes, and the limits. Gravity is the chain recursion over exact
arc centroids (as ``pccjax._src.model.chain.gravity``): with the base frame ``(R_j, o_j)`` of
segment j, its end rotation ``rho_j``, end offset ``t_j``, centroid ``a_j`` and
``g_j = R_j^T g``, ``U_j(k_j) = -g_j . (m_j a_j + M_{>j} t_j + rho_j P_{>j})``; the
gradient of each term is written out by hand (scalar expressions in kx, ky, dL).

Dynamics (:func:`forward_dynamics` and its terms): eq. 1 in the paper's chart,
``B qdd = tau - C(q, qd) qd - G - K q - D qd``, with ``B = sum_nodes w m J^T J`` over
``robot.quad_order`` Gauss-Legendre nodes per segment (as the library), ``C qd =
sum_nodes w m J^T (J_dot qd)`` from the node accelerations at zero ``qdd`` (second
time derivatives propagated along the chain of frames, closed form), ``G`` from the
exact centroids, and the library's rule at ``theta = 0`` exactly (the phi row
dropped, its acceleration 0).

The functions ``S(u) = sin(t)/t``, ``C(u) = (1 - cos t)/t^2``, ``A(u) = (t - sin t)/t^3``
of ``u = t^2`` and their u-derivatives use the Maclaurin series below ``u = 1`` and
the closed forms above (as ``pccjax._src.model.special``); a chunk that lies on one side only
evaluates that side.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

U_SWITCH = 1.0
CHUNK = 4096


# ------------------------------------------------------------------------ S, C, A
def _series_coeffs(k: int, d: int):
    """Maclaurin coefficients of f_k^(d)(u), f_k(u) = sum_j (-1)^j u^j / (2j + k)!,
    truncated before the first term below 1e-17 of the leading one (u < 1)."""
    coeffs, j = [], d
    while True:
        c = (-1) ** j * math.factorial(j) / (math.factorial(j - d) * math.factorial(2 * j + k))
        if coeffs and abs(c) < 1e-17 * abs(coeffs[0]) and len(coeffs) > 2:
            return tuple(coeffs)
        coeffs.append(c)
        j += 1


_COEFFS = {(k, d): _series_coeffs(k, d) for k in (1, 2, 3) for d in range(3)}


def _horner(u, coeffs):
    acc = np.full_like(u, coeffs[-1])
    for c in reversed(coeffs[:-1]):
        acc *= u
        acc += c
    return acc


def _series(u, order):
    return [tuple(_horner(u, _COEFFS[k, d]) for k in (1, 2, 3)) for d in range(order + 1)]


def _closed(u, order):
    t = np.sqrt(u)
    sh, ch = np.sin(0.5 * t), np.cos(0.5 * t)
    sin = 2.0 * sh * ch
    omc = 2.0 * sh * sh
    f = {0: 1.0 - omc, 1: sin / t, 2: omc / u, 3: (t - sin) / (u * t)}
    out = [(f[1], f[2], f[3])]
    inv2u = 0.5 / u
    for d in range(order):
        g = {0: -0.5 * f[1]}
        for k in (1, 2, 3):
            g[k] = (f[k - 1] - (k + 2 * d) * f[k]) * inv2u
        f = g
        out.append((f[1], f[2], f[3]))
    return out


def sca(u, order: int = 0):
    """``[(S, C, A), (S', C', A'), ...]`` of u = theta^2 >= 0 up to the u-derivative
    ``order``, each of u's shape; accurate to round-off at and near u = 0."""
    u = np.asarray(u, dtype=np.float64)
    small = u < U_SWITCH
    if small.all():
        return _series(u, order)
    if not small.any():
        return _closed(u, order)
    ser = _series(np.where(small, u, 0.0), order)
    clo = _closed(np.where(small, U_SWITCH, u), order)
    return [tuple(np.where(small, a, b) for a, b in zip(s, c)) for s, c in zip(ser, clo)]


def _chunks(n, chunk):
    for i in range(0, n, chunk):
        yield slice(i, min(i + chunk, n))


# ------------------------------------------------------------------------ feasibility
class FeasibleModel(NamedTuple):
    """The arrays of a robot and a (points-mode) scenario the margins need, float64."""

    rest_length: np.ndarray  # (n,)
    mass: np.ndarray
    k_bend: np.ndarray
    k_axial: np.ndarray
    delta: np.ndarray
    force: np.ndarray  # (n,) effective bound: force_bound where finite, singular_force where not
    vacuum: bool
    gravity: np.ndarray  # (3,)
    obstacles: np.ndarray  # (n_obs, 2, 3)
    sphere_centers: np.ndarray  # (n_sph, 3)
    sphere_radii: np.ndarray  # (n_sph,)
    targets: np.ndarray  # (n_t, 2, 3)
    lower: np.ndarray  # (3n,)
    upper: np.ndarray


def feasible_model(robot, scenario) -> FeasibleModel:
    """:class:`FeasibleModel` from a ``pccjax.Robot`` and ``pccjax.Scenario``."""
    if getattr(scenario, "clearance", "points") != "points":
        raise ValueError("numpy_fast: only the check-point clearance mode")
    if robot.tendons.count:
        raise ValueError("numpy_fast: chambers only (no tendons)")
    f = lambda x: np.asarray(x, dtype=np.float64)
    fb = f(robot.force_bound)
    force = np.where(np.isfinite(fb), fb, float(f(scenario.singular_force)))
    return FeasibleModel(
        f(robot.rest_length), f(robot.mass), f(robot.bend_stiffness), f(robot.axial_stiffness),
        f(robot.delta), force, robot.actuation == "vacuum", f(robot.gravity),
        f(scenario.obstacles).reshape(-1, 2, 3), f(scenario.sphere_centers).reshape(-1, 3),
        f(scenario.sphere_radii).reshape(-1), f(scenario.targets).reshape(-1, 2, 3),
        f(scenario.lower), f(scenario.upper),
    )


def _signed_distance(px, py, pz, box):
    """Exact signed distance (same shape as px) of the points (px, py, pz) to the box
    (2, 3), by coordinates (NumPy reductions over a length-3 axis are slow)."""
    dx = np.maximum(box[0, 0] - px, px - box[1, 0])
    dy = np.maximum(box[0, 1] - py, py - box[1, 1])
    dz = np.maximum(box[0, 2] - pz, pz - box[1, 2])
    ox, oy, oz = np.maximum(dx, 0.0), np.maximum(dy, 0.0), np.maximum(dz, 0.0)
    return np.sqrt(ox * ox + oy * oy + oz * oz) + np.minimum(np.maximum(np.maximum(dx, dy), dz), 0.0)


def _margins_chunk(q, mdl: FeasibleModel):
    B, m = q.shape
    n = m // 3
    L0, D, F = mdl.rest_length, mdl.delta, mdl.force
    phi, th, dl = q[:, 0::3], q[:, 1::3], q[:, 2::3]  # (B, n)
    kx, ky = th * np.cos(phi), th * np.sin(phi)
    L = L0 + dl
    u = kx * kx + ky * ky
    (S, C, A), (S1, C1, A1) = sca(u, 1)
    Sm, Cm, _ = sca(0.25 * u)[0]
    kxS, kyS, kxC, kyC = kx * S, ky * S, kx * C, ky * C
    # end rotation rho, end offset t, centroid a, mid offset tm (each segment's base frame)
    rho = ((1 - kx * kxC, -kx * kyC, -kxS), (-kx * kyC, 1 - ky * kyC, -kyS), (kxS, kyS, 1 - u * C))
    t = (-L * kxC, -L * kyC, L * S)
    a = (-L * kx * A, -L * ky * A, L * C)
    Lq = 0.25 * L
    tm = (-Lq * kx * Cm, -Lq * ky * Cm, 0.5 * L * Sm)
    # forward chain: base frames, check points, gravity in each base frame
    g = mdl.gravity
    R = None  # identity
    o = [np.zeros(B)] * 3
    gs, pts = [], []
    for j in range(n):
        if R is None:
            gs.append((np.full(B, g[0]), np.full(B, g[1]), np.full(B, g[2])))
            pts.append([tm[c][:, j] for c in range(3)])
            o = [t[c][:, j] for c in range(3)]
            R = [[rho[r][c][:, j] for c in range(3)] for r in range(3)]
        else:
            gs.append(tuple(R[0][c] * g[0] + R[1][c] * g[1] + R[2][c] * g[2] for c in range(3)))
            pts.append([o[r] + R[r][0] * tm[0][:, j] + R[r][1] * tm[1][:, j] + R[r][2] * tm[2][:, j] for r in range(3)])
            o = [o[r] + R[r][0] * t[0][:, j] + R[r][1] * t[1][:, j] + R[r][2] * t[2][:, j] for r in range(3)]
            if j + 1 < n:
                rj = [[rho[r][c][:, j] for c in range(3)] for r in range(3)]
                R = [[R[r][0] * rj[0][c] + R[r][1] * rj[1][c] + R[r][2] * rj[2][c] for c in range(3)] for r in range(3)]
        pts.append(o)
    # backward recursion: G_j = -grad_kj g_j . (m_j a_j + M t_j + rho_j P), P, M beyond j
    mass = mdl.mass
    P = [np.zeros(B)] * 3
    M = 0.0
    tau = [[None] * 3 for _ in range(n)]
    for j in reversed(range(n)):
        g0, g1, g2 = gs[j]
        x, y, Lj = kx[:, j], ky[:, j], L[:, j]
        Sj, Cj, Aj, S1j, C1j, A1j, uj = S[:, j], C[:, j], A[:, j], S1[:, j], C1[:, j], A1[:, j], u[:, j]
        v = g0 * x + g1 * y
        w = x * P[0] + y * P[1]
        # d/dk of g.a, g.t (per unit L), g.(rho P)
        ga_x = -2 * x * A1j * v - Aj * g0 + 2 * x * C1j * g2
        ga_y = -2 * y * A1j * v - Aj * g1 + 2 * y * C1j * g2
        ga_l = -Aj * v + Cj * g2
        gt_x = -2 * x * C1j * v - Cj * g0 + 2 * x * S1j * g2
        gt_y = -2 * y * C1j * v - Cj * g1 + 2 * y * S1j * g2
        gt_l = -Cj * v + Sj * g2
        common = -2 * C1j * w * v - 2 * S1j * P[2] * v + 2 * g2 * S1j * w - 2 * g2 * P[2] * (Cj + uj * C1j)
        gr_x = x * common - Cj * (P[0] * v + w * g0) - Sj * P[2] * g0 + g2 * Sj * P[0]
        gr_y = y * common - Cj * (P[1] * v + w * g1) - Sj * P[2] * g1 + g2 * Sj * P[1]
        tau[j][0] = -(mass[j] * Lj * ga_x + M * Lj * gt_x + gr_x) + mdl.k_bend[j] * x
        tau[j][1] = -(mass[j] * Lj * ga_y + M * Lj * gt_y + gr_y) + mdl.k_bend[j] * y
        tau[j][2] = -(mass[j] * ga_l + M * gt_l) + mdl.k_axial[j] * dl[:, j]
        rP = [rho[r][0][:, j] * P[0] + rho[r][1][:, j] * P[1] + rho[r][2][:, j] * P[2] for r in range(3)]
        P = [mass[j] * a[c][:, j] + M * t[c][:, j] + rP[c] for c in range(3)]
        M = M + mass[j]
    tx = np.stack([tau[j][0] for j in range(n)], 1)
    ty = np.stack([tau[j][1] for j in range(n)], 1)
    tz = np.stack([tau[j][2] for j in range(n)], 1)
    # alpha_k^-1 tau = num / S, the band test without dividing by S
    kyA, kxA = ky * A, kx * A
    nx = kx * kyA * tx - (1 - ky * kyA) * ty + L * kyA * tz
    ny = (1 - kx * kxA) * tx - kx * kyA * ty - L * kxA * tz
    sgn = np.where(S < 0, -1.0, 1.0)
    aS = np.abs(S)
    vx, vy, vz = sgn * nx, sgn * ny, sgn * tz
    zsign = 1.0 if not mdl.vacuum else -1.0

    def need(ax, ay, z):
        return np.maximum(np.maximum(ax, ay), 0.25 * (ax + ay + zsign * D * z)) / D

    avx, avy = np.abs(vx), np.abs(vy)
    Fv = need(avx, avy, vz)
    band = Fv >= F * aS
    r = 1.0 / np.where(band, 1.0, S)
    wx, wy, wz = nx * r, ny * r, tz * r
    awx, awy = np.abs(wx), np.abs(wy)
    DF = D * F
    far = D * (4 * F - zsign * wz) if not mdl.vacuum else D * (wz + 4 * F)
    outside = np.minimum(np.minimum(zsign * D * wz - awx - awy, np.minimum(DF - awx, DF - awy)), far - awx - awy)
    pos = Fv > 0
    Fv_safe = np.where(pos, Fv, 1.0)
    c = np.where(pos, F * aS / Fv_safe, 0.0)
    inside = np.where(pos, np.minimum(F * (zsign * D * vz - avx - avy) / Fv_safe, 0.0), 0.0) - DF * (1.0 - c)
    actuation = np.where(band, inside, outside)
    with np.errstate(divide="ignore"):
        force_in = np.where(aS > 0, Fv / np.where(aS > 0, aS, 1.0), np.inf)
    max_force = np.where(band, force_in, need(awx, awy, wz))
    # outside the cone of unbounded chambers no force bound produces the wrench
    producible = np.where(band, zsign * D * vz - avx - avy, zsign * D * wz - awx - awy) >= 0
    max_force = np.where(producible, max_force, np.inf)
    # clearance, targets, limits
    px, py, pz = (np.stack([pt[c] for pt in pts], 1) for c in range(3))  # (B, 2n) each
    rows = [_signed_distance(px, py, pz, box) for box in mdl.obstacles]
    for ctr, rad in zip(mdl.sphere_centers, mdl.sphere_radii):
        ex, ey, ez = px - ctr[0], py - ctr[1], pz - ctr[2]
        rows.append(np.sqrt(ex * ex + ey * ey + ez * ez) - rad)
    clearance = np.stack(rows, 1) if rows else np.zeros((B, 0, 2 * n))
    tip = pts[-1]
    target = (np.stack([-_signed_distance(tip[0], tip[1], tip[2], box) for box in mdl.targets], 1)
              if len(mdl.targets) else np.zeros((B, 0)))
    limits = np.minimum(q - mdl.lower, mdl.upper - q)
    return dict(actuation=actuation, clearance=clearance, target=target, limits=limits, max_force=max_force)


def margins(q, mdl: FeasibleModel, chunk: int = CHUNK) -> dict:
    """The :class:`pccjax.Margins` fields of configurations q (B, 3n) (paper chart) as a
    dict of arrays: actuation (B, n), clearance (B, n_obs + n_sph, 2n), target (B, n_t),
    limits (B, 3n), max_force (B, n) (``inf`` where no force bound produces the wrench:
    outside the cone of unbounded chambers, or sin(theta) exactly 0), tensions (B, 0)
    (this baseline models chambers only)."""
    q = np.atleast_2d(np.asarray(q, dtype=np.float64))
    parts = [_margins_chunk(q[s], mdl) for s in _chunks(q.shape[0], chunk)]
    out = {k: np.concatenate([pt[k] for pt in parts]) for k in parts[0]}
    out["tensions"] = np.zeros((q.shape[0], 0))
    return out


def _verdict(m):
    B = m["actuation"].shape[0]
    worst = np.minimum(np.minimum(m["actuation"].min(1, initial=np.inf),
                                  m["clearance"].reshape(B, -1).min(1, initial=np.inf)),
                       m["limits"].min(1, initial=np.inf))
    return worst >= 0, m["target"] >= 0, worst, m["max_force"].max(1)


def verdicts(q, mdl: FeasibleModel, chunk: int = CHUNK):
    """Per sample what Alg. 2 computes (``pccjax._src.feasibility.inclusion.sample_verdict``):
    (feasible (B,) bool, reached (B, n_t) bool, worst margin (B,), max force (B,))."""
    q = np.atleast_2d(np.asarray(q, dtype=np.float64))
    parts = [_verdict(_margins_chunk(q[s], mdl)) for s in _chunks(q.shape[0], chunk)]
    return tuple(np.concatenate([pt[i] for pt in parts]) for i in range(4))


def inclusion(q, mdl: FeasibleModel, lower, upper, target_configurations=(), chunk: int = CHUNK) -> dict:
    """The fields of :class:`pccjax.Inclusion` (Alg. 2) for the box ``[lower, upper]``
    evaluated on the samples q (B, 3n)."""
    lower, upper = np.asarray(lower, np.float64), np.asarray(upper, np.float64)
    feasible, reached, worst, force = verdicts(q, mdl, chunk)
    qt = np.asarray(target_configurations, np.float64).reshape(-1, lower.shape[0])
    contains = bool(np.all((qt >= lower) & (qt <= upper)))
    within = bool(np.all((lower >= mdl.lower) & (upper <= mdl.upper) & (lower <= upper)))
    reached_any = reached.any(0)
    all_feasible = bool(feasible.all())
    return dict(included=all_feasible and bool(reached_any.all()) and contains and within,
                all_feasible=all_feasible, reached=reached_any, contains=contains, within_limits=within,
                worst_margin=float(worst.min()), max_force=float(force.max()))


# ------------------------------------------------------------------------ dynamics
class DynamicsModel(NamedTuple):
    rest_length: np.ndarray  # (n,)
    mass: np.ndarray
    k_bend: np.ndarray
    k_axial: np.ndarray
    d_bend: np.ndarray
    d_axial: np.ndarray
    gravity: np.ndarray  # (3,)
    nodes: np.ndarray  # (m,) Gauss-Legendre nodes on [0, 1]
    weights: np.ndarray  # (m,) summing to 1


def dynamics_model(robot) -> DynamicsModel:
    f = lambda x: np.asarray(x, dtype=np.float64)
    x, w = np.polynomial.legendre.leggauss(int(robot.quad_order))
    return DynamicsModel(f(robot.rest_length), f(robot.mass), f(robot.bend_stiffness), f(robot.axial_stiffness),
                         f(robot.bend_damping), f(robot.axial_damping), f(robot.gravity), 0.5 * (x + 1.0), 0.5 * w)


def _cross(a, b):
    """a x b over the last axis (broadcasting), by components."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], -1)


def _mm(A, B):
    """Stacked small matrix products (..., a, b) x (..., b, c) (np.matmul; measured
    faster than broadcast multiply-adds for 3x3 blocks)."""
    return np.matmul(A, B)


def _mv(A, x):
    """(..., a, b) x (..., b) -> (..., a), as broadcast multiply-adds (measured faster
    than np.matmul for 3-vectors)."""
    out = A[..., :, 0] * x[..., 0, None]
    for i in range(1, A.shape[-1]):
        out = out + A[..., :, i] * x[..., i, None]
    return out


def _cross_cols(w, x):
    """w x x for the columns of w (..., 3, c) and x (..., 3) -> (..., 3, c)."""
    w0, w1, w2 = w[..., 0, :], w[..., 1, :], w[..., 2, :]
    x0, x1, x2 = x[..., 0, None], x[..., 1, None], x[..., 2, None]
    return np.stack([w1 * x2 - w2 * x1, w2 * x0 - w0 * x2, w0 * x1 - w1 * x0], -2)


def _arc(s, kx, ky, L, kxd, kyd, Ld, kxdd, kydd, second: bool):
    """Points of the arc at fractions s (m,), for (B,) segment coordinates and their
    first and (zero-qdd) second time derivatives: position t (B, m, 3), Jacobian
    dt/d(kx, ky, dL) (B, m, 3, 3) and, with ``second``, the second time derivative
    (B, m, 3) (dL'' = 0)."""
    s = s[None, :]
    X, Y, l = s * kx[:, None], s * ky[:, None], s * L[:, None]
    U = X * X + Y * Y
    sc = sca(U, 2 if second else 1)
    (S, C, _), (S1, C1, _) = sc[0], sc[1]
    t = np.stack([-l * X * C, -l * Y * C, l * S], -1)
    g = s * l
    dx = np.stack([g * (-C - 2 * X * X * C1), g * (-2 * X * Y * C1), g * (2 * X * S1)], -1)
    dy = np.stack([g * (-2 * X * Y * C1), g * (-C - 2 * Y * Y * C1), g * (2 * Y * S1)], -1)
    dlen = np.stack([-s * X * C, -s * Y * C, s * S], -1) * np.ones_like(l)[..., None]
    J = np.stack([dx, dy, dlen], -1)
    if not second:
        return t, J, None
    S2, C2 = sc[2][0], sc[2][1]
    Xd, Yd, ld = s * kxd[:, None], s * kyd[:, None], s * Ld[:, None]
    Xdd, Ydd = s * kxdd[:, None], s * kydd[:, None]
    Ud = 2 * (X * Xd + Y * Yd)
    Udd = 2 * (Xd * Xd + Yd * Yd + X * Xdd + Y * Ydd)
    Cd, Cdd = C1 * Ud, C2 * Ud * Ud + C1 * Udd
    Sd, Sdd = S1 * Ud, S2 * Ud * Ud + S1 * Udd

    def bent(Z, Zd, Zdd):  # d^2/dt^2 of -l Z C (l'' = 0)
        return -(l * Zdd * C + l * Z * Cdd + 2 * ld * Zd * C + 2 * ld * Z * Cd + 2 * l * Zd * Cd)

    tdd = np.stack([bent(X, Xd, Xdd), bent(Y, Yd, Ydd), 2 * ld * Sd + l * Sdd], -1)
    return t, J, tdd


def _dynamics_chunk(q, qd, mdl: DynamicsModel, want: str):
    """want: "tip", "gravity", "mass", "all" (B, G, C qd and the chain) for q, qd (B, 3n)."""
    B, m3 = q.shape
    n = m3 // 3
    phi, th, dl = q[:, 0::3], q[:, 1::3], q[:, 2::3]
    c, s = np.cos(phi), np.sin(phi)
    kx, ky, L = th * c, th * s, mdl.rest_length + dl
    # E = dk/dq per segment (B, n, 3, 3), rows kx, ky, dL; columns phi, theta, dL
    z, o = np.zeros_like(th), np.ones_like(th)
    E = np.stack([np.stack([-th * s, c, z], -1), np.stack([th * c, s, z], -1), np.stack([z, z, o], -1)], -2)
    if qd is None:
        qd = np.zeros_like(q)
    phid, thd, dld = qd[:, 0::3], qd[:, 1::3], qd[:, 2::3]
    kxd, kyd = -th * s * phid + c * thd, th * c * phid + s * thd
    kxdd, kydd = -2 * s * phid * thd - th * c * phid * phid, 2 * c * phid * thd - th * s * phid * phid
    second = want == "all"
    u = kx * kx + ky * ky
    (Se, Ce, Ae), (S1e, C1e, A1e) = sca(u, 1)
    # local end rotation, angular velocity map, centroid and its Jacobian
    rho = np.stack([np.stack([1 - kx * kx * Ce, -kx * ky * Ce, -kx * Se], -1),
                    np.stack([-kx * ky * Ce, 1 - ky * ky * Ce, -ky * Se], -1),
                    np.stack([kx * Se, ky * Se, 1 - u * Ce], -1)], -2)  # (B, n, 3, 3)
    Om = np.stack([np.stack([Ae * kx * ky, 1 - Ae * kx * kx, z], -1),
                   np.stack([Ae * ky * ky - 1, -Ae * kx * ky, z], -1),
                   np.stack([-Ce * ky, Ce * kx, z], -1)], -2)  # omega_local = Om k_dot
    cen = L[..., None] * np.stack([-kx * Ae, -ky * Ae, Ce], -1)
    Ln = L[..., None]
    dcen = np.stack([Ln * np.stack([-Ae - 2 * kx * kx * A1e, -2 * kx * ky * A1e, 2 * kx * C1e], -1),
                     Ln * np.stack([-2 * kx * ky * A1e, -Ae - 2 * ky * ky * A1e, 2 * ky * C1e], -1),
                     np.stack([-kx * Ae, -ky * Ae, Ce], -1)], -1)  # (B, n, 3, 3)
    # local angular velocity and its zero-qdd derivative: omega = (yd - A x b, -xd - A y b, C b)
    b = kx * kyd - ky * kxd
    bd = kx * kydd - ky * kxdd
    Ad, Cd = A1e * 2 * (kx * kxd + ky * kyd), C1e * 2 * (kx * kxd + ky * kyd)
    wl = np.stack([kyd - Ae * kx * b, -kxd - Ae * ky * b, Ce * b], -1)
    wld = np.stack([kydd - Ad * kx * b - Ae * kxd * b - Ae * kx * bd,
                    -kxdd - Ad * ky * b - Ae * kyd * b - Ae * ky * bd,
                    Cd * b + Ce * bd], -1)
    nodes = mdl.nodes if want in ("mass", "all") else np.zeros(0)
    sp = np.concatenate([nodes, [1.0]])
    # chain of frames with velocities (w, od) and zero-qdd accelerations (al, odd)
    I3 = np.broadcast_to(np.eye(3), (B, 3, 3))
    R, org = I3, np.zeros((B, 3))
    w, od, al, odd = (np.zeros((B, 3)) for _ in range(4))
    Rs, origins, Ps, Js, As = [], [], [], [], []
    for j in range(n):
        t, Jl, tdd = _arc(sp, kx[:, j], ky[:, j], L[:, j], kxd[:, j], kyd[:, j], dld[:, j],
                          kxdd[:, j], kydd[:, j], second)
        Rs.append(R)
        origins.append(org)
        Rt = _mv(R[:, None], t)  # world offsets of the points (B, m+1, 3)
        RJ = _mm(R[:, None], Jl)  # (B, m+1, 3, 3) world Jacobian in (kx, ky, dL)
        Jw = _mm(RJ, E[:, j, None])  # own coordinates, paper chart
        Ps.append(org[:, None] + Rt)
        Js.append(Jw)
        if second:
            kdot = np.stack([kxd[:, j], kyd[:, j], dld[:, j]], -1)
            Rtd = _mv(RJ, kdot[:, None])  # R t_dot
            acc = (odd[:, None] + _cross(al[:, None], Rt) + _cross(w[:, None], _cross(w[:, None], Rt))
                   + 2 * _cross(w[:, None], Rtd) + _mv(R[:, None], tdd))
            As.append(acc)
            wlw = _mv(R, wl[:, j])
            od_new = od + _cross(w, Rt[:, -1]) + Rtd[:, -1]
            al = al + _cross(w, wlw) + _mv(R, wld[:, j])
            w = w + wlw
            od, odd = od_new, acc[:, -1]
        org = org + Rt[:, -1]
        R = _mm(R, rho[:, j])
    if want == "tip":
        return org
    Rw = np.stack(Rs, 1)  # (B, n, 3, 3) base rotations
    ends = np.stack([P[:, -1] for P in Ps], 1)  # (B, n, 3) end origins o_{j+1}
    # per coordinate (j, a): frame angular velocity and end-origin velocity (world)
    Wcol = _mm(_mm(Rw, Om), E)  # (B, n, 3, 3)
    Ecol = np.stack([J[:, -1] for J in Js], 1)  # (B, n, 3, 3)
    cw = _mv(Rw, cen) + np.stack(origins, 1)  # world centroids
    dcw = _mm(_mm(Rw, dcen), E)
    # gravity: G_(j,a) = -g . [sum_{i>j} m_i (Ecol + Wcol x (c_i - o_{j+1})) + m_j dcw]
    g = mdl.gravity
    mass = mdl.mass
    G = np.zeros((B, n, 3))
    Mb, h = 0.0, np.zeros((B, 3))  # mass beyond j and its first moment (world, about the origin)
    for j in reversed(range(n)):
        mom = h - Mb * ends[:, j]  # first moment about o_{j+1}
        # g . (Wcol x mom) = Wcol . (mom x g)
        gm = _cross(mom, g[None])  # g . (W x mom) = W . (mom x g)
        T = Mb * Ecol[:, j] + mass[j] * dcw[:, j]
        G[:, j] = -sum(g[x] * T[:, x] + gm[:, x, None] * Wcol[:, j, x] for x in range(3))
        Mb, h = Mb + mass[j], h + mass[j] * cw[:, j]
    G = G.reshape(B, 3 * n)
    if want == "gravity":
        return G
    # node Jacobians (B, n, m, 3, 3n): rigid motion under the coordinates of j < i
    mm = len(mdl.nodes)
    J = np.zeros((B, n, mm, 3, 3 * n))
    for i in range(n):
        p = Ps[i][:, :-1]  # (B, m, 3)
        J[:, i, :, :, 3 * i:3 * i + 3] = Js[i][:, :-1]
        for j in range(i):
            rel = p - ends[:, j][:, None]
            J[:, i, :, :, 3 * j:3 * j + 3] = Ecol[:, j][:, None] + _cross_cols(Wcol[:, j][:, None], rel)
    wm = (mass[:, None] * mdl.weights[None, :])  # (n, m)
    Jf = J.reshape(B, n * mm * 3, 3 * n)
    Jw = (J * np.sqrt(wm)[None, :, :, None, None]).reshape(B, n * mm * 3, 3 * n)
    Bm = np.matmul(Jw.transpose(0, 2, 1), Jw)
    if want == "mass":
        return Bm
    acc = np.stack([a[:, :-1] for a in As], 1)  # (B, n, m, 3)
    Cqd = np.matmul(Jf.transpose(0, 2, 1), (wm[None, :, :, None] * acc).reshape(B, -1, 1))[..., 0]
    return Bm, Cqd, G


def _batched(fn, arrays, chunk):
    arrays = [np.atleast_2d(np.asarray(a, dtype=np.float64)) for a in arrays]
    parts = [fn(*(a[s] for a in arrays)) for s in _chunks(arrays[0].shape[0], chunk)]
    if isinstance(parts[0], tuple):
        return tuple(np.concatenate([pt[i] for pt in parts]) for i in range(len(parts[0])))
    return np.concatenate(parts)


def tip_position(q, mdl: DynamicsModel, chunk: int = 1024):
    """(B, 3) tip positions of q (B, 3n), paper chart."""
    return _batched(lambda x: _dynamics_chunk(x, None, mdl, "tip"), [q], chunk)


def gravity_vector(q, mdl: DynamicsModel, chunk: int = 1024):
    """(B, 3n) G(q) = dU/dq (exact centroids), paper chart."""
    return _batched(lambda x: _dynamics_chunk(x, None, mdl, "gravity"), [q], chunk)


def mass_matrix(q, mdl: DynamicsModel, chunk: int = 512):
    """(B, 3n, 3n) B(q), paper chart."""
    return _batched(lambda x: _dynamics_chunk(x, None, mdl, "mass"), [q], chunk)


def coriolis_force(q, qd, mdl: DynamicsModel, chunk: int = 512):
    """(B, 3n) C(q, qd) qd, paper chart."""
    return _batched(lambda x, v: _dynamics_chunk(x, v, mdl, "all")[1], [q, qd], chunk)


def _forward_chunk(q, qd, tau, mdl: DynamicsModel):
    Bm, Cqd, G = _dynamics_chunk(q, qd, mdl, "all")
    n = q.shape[1] // 3
    th = q[:, 1::3]
    Kq = np.zeros_like(q)
    Kq[:, 1::3] = mdl.k_bend * th
    Kq[:, 2::3] = mdl.k_axial * q[:, 2::3]
    Dqd = np.zeros_like(q)
    Dqd[:, 0::3] = mdl.d_bend * th * th * qd[:, 0::3]
    Dqd[:, 1::3] = mdl.d_bend * qd[:, 1::3]
    Dqd[:, 2::3] = mdl.d_axial * qd[:, 2::3]
    rhs = tau - Cqd - G - Kq - Dqd
    straight = np.zeros_like(q, dtype=bool)
    straight[:, 0::3] = th == 0
    if straight.any():
        idx = np.arange(3 * n)
        Bm[:, idx, idx] += straight
        rhs = np.where(straight, 0.0, rhs)
    return np.linalg.solve(Bm, rhs[..., None])[..., 0]


def forward_dynamics(q, qd, tau, mdl: DynamicsModel, chunk: int = 512):
    """(B, 3n) qdd = B^-1 (tau - C qd - G - K q - D qd), paper chart (eq. 1); at
    theta_i = 0 exactly the phi_i acceleration is 0 (as ``pccjax.forward_dynamics``)."""
    return _batched(lambda x, v, f: _forward_chunk(x, v, f, mdl), [q, qd, tau], chunk)
