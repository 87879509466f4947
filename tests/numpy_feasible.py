"""Independent NumPy float64 reference for the constraint margins of problem (19).

Built on ``numpy_reference`` (complex-step gravity, SE(3)-exponential kinematics),
without importing ``pccjax``. Batched over a leading axis ``B``. Vacuum robots,
bounded or unbounded chamber forces.

Conventions follow ``pccjax._src.feasibility.margins``: clearance rows are boxes then spheres,
columns the check points ``[mid_1, end_1, ...]`` (or the segments, body mode).
"""

from __future__ import annotations

import numpy as np

import numpy_reference as ref

def box_signed_distance(p, lo, hi):
    """Signed distance of points p (..., 3) to the box [lo, hi], written per case:
    outside, the distance to the clamped point; inside, minus the smallest distance to
    a face."""
    p = np.asarray(p, dtype=np.float64)
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    clamped = np.minimum(np.maximum(p, lo), hi)
    outside = np.sqrt(((p - clamped) ** 2).sum(-1))
    to_face = np.minimum(p - lo, hi - p).min(-1)  # > 0 strictly inside
    inside = np.all((p >= lo) & (p <= hi), axis=-1)
    return np.where(inside, -to_face, outside)


def _margin_at_bound(w, D, F):
    """Vacuum margin of wrenches w (..., n, 3) at force bound F (n,) (may be inf)."""
    ax, ay, tz = np.abs(w[..., 0]), np.abs(w[..., 1]), w[..., 2]
    cone = -D * tz - ax - ay
    with np.errstate(invalid="ignore"):
        facets = np.minimum(np.minimum(D * F - ax, D * F - ay), D * (tz + 4 * F) - ax - ay)
    return np.minimum(cone, np.where(np.isfinite(F), facets, np.inf))


def required_force(w, D):
    """Smallest vacuum bound F at which w (..., n, 3) is producible (if in the cone)."""
    ax, ay, tz = np.abs(w[..., 0]), np.abs(w[..., 1]), w[..., 2]
    return np.maximum(np.maximum(ax, ay), (ax + ay - D * tz) / 4) / D


def margins(q, *, rest_length, mass, k_bend, k_axial, delta, lower, upper,
            obstacles=(), spheres=(), targets=(), g=(0.0, 0.0, -9.81),
            variant="curvature", force_bound=None, singular_force=1e4,
            clearance="points", body_points=16, radius=None):
    """Margins of configurations q (B, 3n).

    The wrench is evaluated by direct division (``np.linalg.solve`` / eq. 7); a
    segment whose required force exceeds its bound ``F`` (``force_bound``, or
    ``singular_force`` where that is inf) is in the singular band, with margin
    ``min(c cone(w), 0) - Delta F (1 - c)``, ``c = F / required_force(w)``. Segments
    with ``|sin theta| < 1e-12`` (theta = pi, 2 pi in floats) get NaN: the direct
    division is not accurate there (compare their sign only).

    Args:
      obstacles, targets: sequences of (min (3,), max (3,)) boxes.
      spheres: sequence of (center (3,), radius).
      clearance: "points" (check points) or "body" (per segment, the tube bound
        ``min_j sd(p_j) - ds / 2 - radius`` over ``body_points`` points from the
        SE(3)-exponential kinematics).

    Returns:
      dict with ``actuation`` (B, n), ``clearance`` (B, n_obs + n_sph, 2n or n),
      ``target`` (B, n_t), ``limits`` (B, 3n), ``max_force`` (B, n).
    """
    q = np.atleast_2d(np.asarray(q, dtype=np.float64))
    B, m = q.shape
    n = m // 3
    D = np.asarray(delta, dtype=np.float64)
    Fb = np.full(n, np.inf) if force_bound is None else np.broadcast_to(np.asarray(force_bound, float), (n,))
    F = np.where(np.isfinite(Fb), Fb, singular_force)
    th = q[:, 1::3]
    exact = (np.abs(np.sin(th)) < 1e-12) & (np.abs(th) > 1.0)
    q_eval = np.where(np.repeat(exact, 3, axis=1) & (np.arange(m) % 3 == 1), 0.5 * np.pi, q)
    fn = ref.steady_state_wrench_curvature if variant == "curvature" else ref.steady_state_wrench_paper
    wrench = fn(q_eval, rest_length, mass, k_bend, k_axial, g)
    # rows with an exact singularity: tau depends on the whole q, so the other segments'
    # wrenches are recomputed at the real q (segment i's wrench uses alpha_i at q_i only)
    for b in np.nonzero(exact.any(axis=1))[0]:
        qb = q[b:b + 1]
        tau = ref._segments(ref.elastic_force(qb, k_bend, k_axial) + ref.gravity_vector(qb, rest_length, mass, g))
        k = ref.to_curvature(qb)
        Gk = ref.complex_step_jacobian(lambda x: ref.potential_gravity_curvature(x, rest_length, mass, g), k)
        for i in range(n):
            if exact[b, i]:
                continue
            if variant == "paper":
                wrench[b, i] = ref.alpha_inv(qb[:, 3 * i:3 * i + 3], rest_length[i])[0] @ tau[0, i]
            else:
                ks = ref._segments(k)[0, i]
                tk = ref._segments(Gk)[0, i] + np.array([k_bend[i] * ks[0], k_bend[i] * ks[1], k_axial[i] * ks[2]])
                wrench[b, i] = np.linalg.solve(ref.alpha_curvature(qb[:, 3 * i:3 * i + 3], rest_length[i])[0], tk)
    need = required_force(wrench, D)
    band = need > F
    c = F / np.where(band, need, 1.0)
    cone = -D * wrench[..., 2] - np.abs(wrench[..., 0]) - np.abs(wrench[..., 1])
    inside = np.minimum(c * cone, 0.0) - D * F * (1 - c)
    act = np.where(band, inside, _margin_at_bound(wrench, D, F))
    act = np.where(exact, np.nan, act)
    need = np.where(exact, np.nan, np.where(cone >= 0, need, np.inf))  # outside the cone: no bound holds it
    pts = ref.check_points(q, rest_length)  # (B, 2n, 3)
    if clearance == "body":
        s = np.linspace(0.0, 1.0, body_points)
        body = ref.backbone_points(q, rest_length, s).reshape(B, n, body_points, 3)
        r = np.zeros(n) if radius is None else np.broadcast_to(np.asarray(radius, float), (n,))
        L = np.asarray(rest_length) + q[:, 2::3]  # (B, n)
        shrink = 0.5 * L / (body_points - 1) + r
        rows = [box_signed_distance(body, lo, hi).min(-1) - shrink for lo, hi in obstacles]
        rows += [np.sqrt(((body - np.asarray(c)) ** 2).sum(-1)).min(-1) - rad - shrink for c, rad in spheres]
        clear = np.stack(rows, axis=1) if rows else np.zeros((B, 0, n))
    else:
        rows = [box_signed_distance(pts, lo, hi) for lo, hi in obstacles]
        rows += [np.sqrt(((pts - np.asarray(c)) ** 2).sum(-1)) - rad for c, rad in spheres]
        clear = np.stack(rows, axis=1) if rows else np.zeros((B, 0, 2 * n))
    tip = pts[:, -1]
    tgt = [-box_signed_distance(tip, lo, hi) for lo, hi in targets]
    target = np.stack(tgt, axis=1) if tgt else np.zeros((B, 0))
    limits = np.minimum(q - np.asarray(lower), np.asarray(upper) - q)
    return dict(actuation=act, clearance=clear, target=target, limits=limits, max_force=need)


def is_feasible(m):
    """(B,) all actuation, clearance and limit margins >= 0."""
    B = m["actuation"].shape[0]
    act = np.where(np.isnan(m["actuation"]), -1.0, m["actuation"])  # exact singularities: infeasible
    ok = (act >= 0).all(1) & (m["limits"] >= 0).all(1)
    return ok & (m["clearance"].reshape(B, -1) >= 0).all(1)
