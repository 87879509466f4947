"""The exact allocation by active sets (eq. 9 for any chamber layout): every chamber free, at its lower or at its upper bound; the least-norm force of each active set, and the choice of the best candidate."""

from __future__ import annotations

import functools
import itertools
import math

import jax.numpy as jnp
import numpy as np



KAPPA = 256.0  # tolerances are KAPPA * eps * (a scale of the problem)


def float_dtype(*xs):
    # sequences (a tuple of angles) as arrays: result_type reads a tuple as a dtype spec
    dt = jnp.result_type(*(np.asarray(x) if isinstance(x, (list, tuple)) else x for x in xs))
    if not jnp.issubdtype(dt, jnp.floating):
        dt = jnp.zeros(()).dtype
    return dt


def clip_to(x, lo, hi):
    # like jnp.clip, but on a tie x == hi (an active bound) the whole derivative goes
    # to x (jnp.minimum would split it half and half between x and hi)
    return jnp.where(x > hi, hi, jnp.where(x < lo, lo, x))


def machine_eps(dtype):
    return float(jnp.finfo(dtype).eps)


# ---------------------------------------------------------------------------
# Bounds and margins (eq. 15/16: the admissible set of wrenches)
# ---------------------------------------------------------------------------


@functools.lru_cache(maxsize=None)
def active_codes(k):
    # every chamber free (0), at its lower (1) or at its upper (2) bound
    return np.array(list(itertools.product((0, 1, 2), repeat=k)), dtype=np.int8)


# Levi-Civita symbol: adj(A)_ij = 1/2 e_imn e_jpq A_pm A_qn (cofactor transpose)
LEVI = np.zeros((3, 3, 3))
def adj3(A):
    e = jnp.asarray(LEVI, A.dtype)
    adj = 0.5 * jnp.einsum("imn,jpq,...pm,...qn->...ij", e, e, A, A)
    det = jnp.einsum("...ij,...ji->...", A, adj) / 3.0
    return adj, det


def least_norm_lsq(M, free, r, dtype):
    """Least-norm least-squares solution ``f_S = M_S^+ r`` for every free set.

    ``M_S`` is ``M`` with the fixed columns zeroed (``free`` (c, k) of 0/1), and
    ``f_S = M_S^T G^+ r`` with ``G = M_S M_S^T`` (3x3, any rank). The rank is decided
    on the row-normalized ``G`` (invariant to the units of the wrench) from its
    characteristic coefficients; then rank 3: the (normalized) adjugate inverse;
    rank 2: ``G^+ = (t (I - adj(G) / c2) - G) / c2`` (Cayley-Hamilton on the range,
    ``t = tr G``, ``c2 = tr adj G``, ``adj(G) / c2`` the null projector); rank 1:
    ``G^+ = G / t^2``; rank 0: 0. Denominators are guarded in every branch, so
    values and gradients stay finite.
    """
    eps = machine_eps(dtype)
    tau_rank = eps ** 0.75
    G = jnp.einsum("ik,ck,jk->cij", M, free, M)  # (c, 3, 3)
    row = jnp.sqrt(jnp.sum(M * M, axis=1))
    srow = jnp.where(row > 0, 1.0 / jnp.where(row > 0, row, 1.0), 1.0)  # (3,)
    S2 = srow[:, None] * srow[None, :]
    Gn = G * S2[None]
    adj_n, det_n = adj3(Gn)
    t1 = jnp.trace(Gn, axis1=-2, axis2=-1)
    t2 = jnp.trace(adj_n, axis1=-2, axis2=-1)
    rank3 = det_n > tau_rank * t1 ** 3
    rank2 = ~rank3 & (t2 > tau_rank * t1 ** 2)
    rank1 = ~rank3 & ~rank2 & (t1 > tau_rank)
    # rank 3: G^-1 = S Gn^-1 S
    inv3 = adj_n * S2[None] / jnp.where(rank3, det_n, 1.0)[:, None, None]
    # adj(G) = S adj(Gn) S / det(S)^2
    adj_g = adj_n * (S2 / jnp.prod(srow) ** 2)[None]
    tg = jnp.trace(G, axis1=-2, axis2=-1)
    c2 = jnp.where(rank2, jnp.trace(adj_g, axis1=-2, axis2=-1), 1.0)[:, None, None]
    eye = jnp.eye(3, dtype=dtype)[None]
    pinv2 = (tg[:, None, None] * (eye - adj_g / c2) - G) / c2
    t_1 = jnp.where(rank1, tg, 1.0)[:, None, None]
    pinv1 = G / (t_1 * t_1)
    Gp = jnp.where(
        rank3[:, None, None], inv3,
        jnp.where(rank2[:, None, None], pinv2, jnp.where(rank1[:, None, None], pinv1, 0.0)),
    )
    nu = jnp.einsum("cij,cj->ci", Gp, r)
    return free * (nu @ M)  # (c, k)


def fixed_values(codes, l, u):
    at_lo, at_hi = codes == 1, codes == 2
    fin_l, fin_u = jnp.isfinite(l), jnp.isfinite(u)
    l_safe = jnp.where(fin_l, l, 0.0)
    u_safe = jnp.where(fin_u, u, 0.0)
    fixed = jnp.where(at_lo, l_safe[None, :], jnp.where(at_hi, u_safe[None, :], 0.0))
    bad_fix = (at_lo & ~fin_l[None, :]) | (at_hi & ~fin_u[None, :])  # (c, k)
    bscale = jnp.maximum(jnp.max(jnp.abs(l_safe)), jnp.max(jnp.abs(u_safe)))
    return fixed, bad_fix, bscale


def select_index(tau, M, l, u, codes, f, bad_fix, bscale):
    """Index of the candidate (among ``f`` (c, k)) that :func:`select_candidate` picks: the
    least-norm one that lies in the box and satisfies the KKT conditions of
    ``min ||M f - tau||^2`` (gradient ``g = M^T (M f - tau)`` zero on free chambers,
    ``>= 0`` at lower and ``<= 0`` at upper bounds), within round-off tolerances; if
    round-off left no valid candidate, the least violating one."""
    dtype = M.dtype
    k = M.shape[1]
    eps = machine_eps(dtype)
    free_b, at_lo = codes == 0, codes == 1
    e = f @ M.T - tau[None, :]  # (c, 3)
    g = e @ M  # (c, k)
    # violations in units of the round-off tolerances; valid when none exceeds 1
    tiny = jnp.finfo(dtype).tiny
    m_norm = jnp.sqrt(jnp.sum(M * M))
    tau_norm = jnp.sqrt(jnp.sum(tau * tau))
    fmax = jnp.max(jnp.abs(f), axis=1, keepdims=True)  # (c, 1)
    tol_f = KAPPA * eps * (fmax + bscale) + tiny
    tol_g = KAPPA * eps * m_norm * (m_norm * fmax * math.sqrt(k) + tau_norm) + tiny
    g_viol = jnp.where(free_b, jnp.abs(g), jnp.where(at_lo, -g, g))
    v = jnp.maximum(jnp.maximum(l[None, :] - f, f - u[None, :]) / tol_f, g_viol / tol_g)
    viol = jnp.max(jnp.where(bad_fix, jnp.inf, v), axis=1)  # (c,)
    valid = viol <= 1.0
    key = jnp.where(valid, jnp.sum(f * f, axis=1), jnp.inf)
    i_best = jnp.argmin(key)
    return jnp.where(valid[i_best], i_best, jnp.argmin(viol))


def select_candidate(tau, M, l, u, codes, f, bad_fix, bscale):
    """The candidate of :func:`select_index`, clipped to the box, and the
    residual-based producibility flag."""
    dtype = M.dtype
    idx = select_index(tau, M, l, u, codes, f, bad_fix, bscale)
    f_best = clip_to(f[idx], l, u)
    e_best = M @ f_best - tau
    res = jnp.sqrt(jnp.sum(e_best * e_best))
    f_norm = jnp.sqrt(jnp.sum(f_best * f_best))
    feasible = res <= KAPPA * machine_eps(dtype) * (jnp.sqrt(jnp.sum(M * M)) * f_norm + jnp.sqrt(jnp.sum(tau * tau)))
    return f_best, feasible


def enumerate_active_sets(tau, M, l, u):
    """Exact lexicographic solution by enumeration of the ``3^k`` active sets.

    Returns the least-norm minimizer of ``||M f - tau||^2`` over ``l <= f <= u``
    (when ``tau`` is producible: the least-norm ``f`` with ``M f = tau``) and the
    residual-based producibility flag.

    Why this is exact: the solution ``f*`` has a free set ``S`` (the chambers strictly
    inside their bounds) and the others at a bound; restricted to that face it is the
    least-norm least-squares solution on the free columns, which is one candidate.
    Every candidate that lies in the box and satisfies the first-order conditions of
    the residual problem minimizes the residual; among them the one of least norm is
    ``f*`` (the least-norm element of the convex set of minimizers is unique).
    """
    codes = active_codes(M.shape[1])
    fixed, bad_fix, bscale = fixed_values(codes, l, u)
    r = tau[None, :] - fixed @ M.T  # (c, 3)
    free = jnp.asarray(codes == 0, M.dtype)
    f = least_norm_lsq(M, free, r, M.dtype) + fixed  # (c, k)
    return select_candidate(tau, M, l, u, codes, f, bad_fix, bscale)


@functools.lru_cache(maxsize=None)
def active_codes_upto2(k):
    codes = active_codes(k)
    codes = codes[(codes == 0).sum(axis=1) <= 2]
    onehot_a = np.zeros(codes.shape)
    onehot_b = np.zeros(codes.shape)
    for c, row in enumerate(codes):
        free = np.flatnonzero(row == 0)
        if len(free) >= 1:
            onehot_a[c, free[0]] = 1.0
        if len(free) == 2:
            onehot_b[c, free[1]] = 1.0
    return codes, onehot_a, onehot_b


def closest_candidates(tau, M, l, u, codes, oa, ob):
    """Least-squares candidates (c, k) of the active sets ``codes`` (c, k) with at
    most two free chambers, marked by the one-hot rows ``oa``, ``ob`` (c, k): on each
    face the residual ``||M f - tau||`` is minimized by a 2x2 (or 1x1) solve in
    closed form.

    This is :func:`enumerate_active_sets` restricted to at most two free chambers: at a wrench
    that cannot be produced the residual ``e != 0`` satisfies ``M_S^T e = 0`` on the
    free set, so ``rank M_S <= 2``; when no three chambers are collinear in the
    cross-section (the paper's layout: any three columns of eq. 4 are independent) the
    free set has at most two chambers. Exact for the infeasible case only.
    """
    fixed, _, _ = fixed_values(codes, l, u)
    r = tau[None, :] - fixed @ M.T  # (c, 3)
    a, b = oa @ M.T, ob @ M.T  # free columns (zero when absent), (c, 3)
    ma, mb = jnp.any(oa > 0, axis=1), jnp.any(ob > 0, axis=1)
    aa, ab, bb = jnp.sum(a * a, 1), jnp.sum(a * b, 1), jnp.sum(b * b, 1)
    ar, br = jnp.sum(a * r, 1), jnp.sum(b * r, 1)
    det = jnp.where(mb, aa * bb - ab * ab, 1.0)
    det = jnp.where(det != 0, det, 1.0)
    aa_s = jnp.where(ma, aa, 1.0)
    aa_s = jnp.where(aa_s != 0, aa_s, 1.0)
    x = jnp.where(mb, (bb * ar - ab * br) / det, jnp.where(ma, ar / aa_s, 0.0))
    y = jnp.where(mb, (aa * br - ab * ar) / det, 0.0)
    return fixed + x[:, None] * oa + y[:, None] * ob


