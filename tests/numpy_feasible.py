"""Independent NumPy float64 reference for the constraint margins of problem (19).

Built on ``numpy_reference`` (complex-step gravity, SE(3)-exponential kinematics),
without importing ``pccjax``. Batched over a leading axis ``B``. Vacuum robots with
unbounded chamber forces only (the paper's case): the admissible set is the cone
``|tau_x| + |tau_y| <= -Delta tau_z``.

Conventions follow ``pccjax._margins``: clearance rows are boxes then spheres,
columns the check points ``[mid_1, end_1, ...]``; a segment with
``|sin(theta)/theta| <= singular_tol`` (and ``|theta| > 1``) has actuation margin
``SINGULAR_MARGIN``.
"""

from __future__ import annotations

import numpy as np

import numpy_reference as ref

SINGULAR_MARGIN = -1.0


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


def margins(q, *, rest_length, mass, k_bend, k_axial, delta, q_lower, q_upper,
            obstacles=(), spheres=(), targets=(), g=(0.0, 0.0, -9.81),
            variant="curvature", singular_tol=np.sqrt(np.finfo(np.float64).eps)):
    """Margins of configurations q (B, 3n).

    Args:
      obstacles, targets: sequences of (min (3,), max (3,)) boxes.
      spheres: sequence of (center (3,), radius).

    Returns:
      dict with ``actuation`` (B, n), ``clearance`` (B, n_obs + n_sph, 2n),
      ``target`` (B, n_t), ``limits`` (B, 3n).
    """
    q = np.atleast_2d(np.asarray(q, dtype=np.float64))
    B, m = q.shape
    n = m // 3
    th = q[:, 1::3]
    S = np.sinc(th / np.pi)  # sin(theta)/theta
    singular = (np.abs(S) <= singular_tol) & (np.abs(th) > 1.0)
    # evaluate the wrench where it is defined; singular segments are overwritten below
    q_eval = q.copy()
    fn = ref.steady_state_wrench_curvature if variant == "curvature" else ref.steady_state_wrench_paper
    wrench = np.zeros((B, n, 3))
    ok = ~singular.any(axis=1)
    if ok.any():
        wrench[ok] = fn(q_eval[ok], rest_length, mass, k_bend, k_axial, g)
    if (~ok).any():  # per segment: the wrench of segment i only uses alpha_i at q_i
        for b in np.nonzero(~ok)[0]:
            qb = q[b:b + 1]
            tau = ref._segments(
                ref.elastic_force(qb, k_bend, k_axial) + ref.gravity_vector(qb, rest_length, mass, g)
            )
            for i in range(n):
                if singular[b, i]:
                    continue
                if variant == "paper":
                    ainv = ref.alpha_inv(qb[:, 3 * i:3 * i + 3], rest_length[i])[0]
                    wrench[b, i] = ainv @ tau[0, i]
                else:
                    k = ref.to_curvature(qb)
                    Gk = ref.complex_step_jacobian(
                        lambda x: ref.potential_gravity_curvature(x, rest_length, mass, g), k
                    )
                    ks = ref._segments(k)[0, i]
                    tk = ref._segments(Gk)[0, i] + np.array(
                        [k_bend[i] * ks[0], k_bend[i] * ks[1], k_axial[i] * ks[2]]
                    )
                    ak = ref.alpha_curvature(qb[:, 3 * i:3 * i + 3], rest_length[i])[0]
                    wrench[b, i] = np.linalg.solve(ak, tk)
    act = ref.vacuum_margin(wrench, np.asarray(delta))
    act = np.where(singular, SINGULAR_MARGIN, act)
    pts = ref.check_points(q, rest_length)  # (B, 2n, 3)
    rows = [box_signed_distance(pts, lo, hi) for lo, hi in obstacles]
    rows += [np.sqrt(((pts - np.asarray(c)) ** 2).sum(-1)) - r for c, r in spheres]
    clearance = np.stack(rows, axis=1) if rows else np.zeros((B, 0, 2 * n))
    tip = pts[:, -1]
    tgt = [-box_signed_distance(tip, lo, hi) for lo, hi in targets]
    target = np.stack(tgt, axis=1) if tgt else np.zeros((B, 0))
    limits = np.minimum(q - np.asarray(q_lower), np.asarray(q_upper) - q)
    return dict(actuation=act, clearance=clearance, target=target, limits=limits)


def is_feasible(m):
    """(B,) all actuation, clearance and limit margins >= 0."""
    B = m["actuation"].shape[0]
    ok = (m["actuation"] >= 0).all(1) & (m["limits"] >= 0).all(1)
    return ok & (m["clearance"].reshape(B, -1) >= 0).all(1)
