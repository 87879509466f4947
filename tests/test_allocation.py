"""Optimal control allocation (paper Sec. IV, eq. 2, 9, 15, 16; docs/actuation.md §2).

The JAX allocation is compared with references that do not share its method:

- producible wrenches: SciPy's SLSQP on ``min ||f||^2 s.t. M f = tau, l <= f <= u``,
  polished by primal-dual active-set iterations with an exact (``numpy.linalg.lstsq``)
  KKT solve and a full KKT check (primal, dual, multipliers);
- wrenches that cannot be produced: ``scipy.optimize.lsq_linear`` (BVLS) on the
  residual ``||M f - tau||``, then the least-norm allocation of the wrench it reaches;
- feasibility: the paper's cone test ``|tau_x| + |tau_y| <= -+Delta tau_z`` and
  ``scipy.optimize.linprog``.
"""

import jax

jax.config.update("jax_enable_x64", True)

import zlib  # noqa: E402

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from scipy.optimize import linprog, lsq_linear, minimize  # noqa: E402

import pccjax  # noqa: E402
from pccjax._src.actuation import allocation as al
from pccjax._src.actuation import layout

INF = np.inf
N_PRODUCIBLE = 1000  # per bound case: half inside, half near the boundary
RTOL = 1e-8

CASES = {
    "vacuum": (np.full(4, -INF), np.zeros(4)),
    "pressure": (np.zeros(4), np.full(4, INF)),
    "vacuum_bounded": (np.full(4, -2.0), np.zeros(4)),
    "pressure_bounded": (np.zeros(4), np.full(4, 2.0)),
    "mixed": (np.array([-3.0, -INF, -1.0, -2.5]), np.array([0.5, 0.0, 1.5, INF])),
}


def M4(D):
    return np.array([[0, 0, D, -D], [-D, D, 0, 0], [1, 1, 1, 1]], dtype=float)


# ---------------------------------------------------------------------------
# References (NumPy / SciPy only)
# ---------------------------------------------------------------------------


def _kkt_polish(M, tau, l, u, x, max_iter=30):
    """Primal-dual active-set iterations from the active set of x, exact KKT check.

    Returns (f, verified): f solves min ||f||^2 s.t. M f = tau, l <= f <= u with
    verified KKT conditions (to ~1e-12) when verified is True.
    """
    k = M.shape[1]
    tol_a = 1e-7 * (1.0 + np.max(np.abs(x)))
    state = np.zeros(k, int)  # 0 free, 1 at lower, 2 at upper
    state[np.isfinite(l) & (x - l <= tol_a)] = 1
    state[np.isfinite(u) & (u - x <= tol_a) & (state == 0)] = 2
    f = x
    for _ in range(max_iter):
        free = state == 0
        f = np.where(state == 1, l, np.where(state == 2, u, 0.0))
        Ms = M[:, free]
        if free.any():
            fs = np.linalg.lstsq(Ms, tau - M @ f, rcond=None)[0]
            f[free] = fs
            nu = np.linalg.lstsq(Ms.T, fs, rcond=None)[0]
        else:
            nu = np.linalg.lstsq(M.T, np.zeros(k), rcond=None)[0]
        sc = 1.0 + np.max(np.abs(f))
        viol = np.where(free, np.maximum(l - f, f - u), -INF)
        mt = M.T @ nu  # stationarity: f = M^T nu + mu_lo - mu_hi
        mu = np.where(state == 1, l - mt, np.where(state == 2, mt - u, INF))
        ok_p = viol.max() <= 1e-13 * sc
        ok_d = mu.min() >= -1e-11 * sc
        ok_r = np.linalg.norm(M @ f - tau) <= 1e-12 * (1.0 + np.linalg.norm(tau))
        if ok_p and ok_d and ok_r:
            return f, True
        if not ok_p:
            i = int(np.argmax(viol))
            state[i] = 1 if l[i] - f[i] > f[i] - u[i] else 2
        elif not ok_d:
            state[int(np.argmin(mu))] = 0
        else:
            return f, False
    return f, False


def qp_reference(M, tau, l, u):
    """min ||f||^2 s.t. M f = tau, l <= f <= u by SLSQP, then KKT polish."""
    x0 = np.clip(np.linalg.lstsq(M, tau, rcond=None)[0], l, u)
    bnds = [(a if np.isfinite(a) else None, b if np.isfinite(b) else None) for a, b in zip(l, u)]
    res = minimize(
        lambda f: f @ f, x0, jac=lambda f: 2 * f, method="SLSQP", bounds=bnds,
        constraints=[{"type": "eq", "fun": lambda f: M @ f - tau, "jac": lambda f: M}],
        options=dict(ftol=1e-15, maxiter=500),
    )
    f, ok = _kkt_polish(M, tau, l, u, res.x)
    return (f, True) if ok else (res.x, False)


def closest_reference(M, tau, l, u):
    """A minimizer of ||M f - tau|| over the box (BVLS), its wrench, and the least-norm
    allocation of that wrench."""
    r = lsq_linear(M, tau, bounds=(l, u), method="bvls", tol=1e-15, max_iter=1000)
    w = M @ r.x
    f_ln, ok = qp_reference(M, w, l, u)
    return r.x, w, f_ln, ok


def lp_producible(M, tau, l, u):
    bnds = [(a if np.isfinite(a) else None, b if np.isfinite(b) else None) for a, b in zip(l, u)]
    r = linprog(np.zeros(M.shape[1]), A_eq=M, b_eq=tau, bounds=bnds, method="highs")
    return r.status == 0


def z_gap(tau, D, l, u):
    """z_hi - z_lo of docs/actuation.md §2 (NumPy, batched): >= 0 iff producible."""
    tau = np.atleast_2d(tau)
    D = np.broadcast_to(D, tau.shape[:1])
    tx, ty, tz = tau.T
    f0 = np.stack([-ty / (2 * D) + tz / 4, ty / (2 * D) + tz / 4,
                   tx / (2 * D) + tz / 4, -tx / (2 * D) + tz / 4], axis=1)
    with np.errstate(invalid="ignore"):
        lo = np.max(np.stack([2 * (l[0] - f0[:, 0]), 2 * (l[1] - f0[:, 1]),
                              2 * (f0[:, 2] - u[2]), 2 * (f0[:, 3] - u[3])]), axis=0)
        hi = np.min(np.stack([2 * (u[0] - f0[:, 0]), 2 * (u[1] - f0[:, 1]),
                              2 * (f0[:, 2] - l[2]), 2 * (f0[:, 3] - l[3])]), axis=0)
    return hi - lo


# ---------------------------------------------------------------------------
# Samplers
# ---------------------------------------------------------------------------


def _random_in_box(rng, n, l, u, scale=1.0, p_bound=0.3):
    k = l.size
    f = np.empty((n, k))
    for j in range(k):
        if np.isfinite(l[j]) and np.isfinite(u[j]):
            f[:, j] = rng.uniform(l[j], u[j], n)
        elif np.isfinite(l[j]):
            f[:, j] = l[j] + rng.exponential(scale, n)
        elif np.isfinite(u[j]):
            f[:, j] = u[j] - rng.exponential(scale, n)
        else:
            f[:, j] = rng.normal(0, scale, n)
        at = rng.random(n) < p_bound
        b = l[j] if np.isfinite(l[j]) else u[j]
        if np.isfinite(b):
            f[at, j] = b
    return f


def _box_center(l, u):
    return np.where(np.isfinite(l) & np.isfinite(u), (l + u) / 2,
                    np.where(np.isfinite(l), l + 1.0, np.where(np.isfinite(u), u - 1.0, 0.0)))


def _boundary_rays(rng, n, D, l, u):
    """Random rays ``c + t d`` from the centre of M [l, u] and the parameter ``t``
    where they leave it (bisection on the gap, which is concave along rays)."""
    c = M4(D) @ _box_center(l, u)
    ds, ts = [], []
    while sum(len(t) for t in ts) < n:
        d = rng.normal(size=(n, 3)) * np.array([D, D, 1.0])
        gap = lambda t: z_gap(c[None, :] + t[:, None] * d, D, l, u)  # noqa: E731
        lo, hi = np.zeros(n), np.ones(n)
        for _ in range(40):
            hi = np.where(gap(hi) >= 0, 2 * hi, hi)
        ok = gap(hi) < 0  # rays inside the recession cone never leave
        for _ in range(80):
            mid = (lo + hi) / 2
            feas = gap(mid) >= 0
            lo, hi = np.where(feas, mid, lo), np.where(feas, hi, mid)
        ds.append(d[ok])
        ts.append(lo[ok])
    return c, np.concatenate(ds)[:n], np.concatenate(ts)[:n]


def near_boundary(rng, n, D, l, u, eps_range=(-12, -2), outside=False):
    """Wrenches at relative distance 10^U(eps_range) inside (or outside) the boundary."""
    c, d, t = _boundary_rays(rng, n, D, l, u)
    eps = 10.0 ** rng.uniform(*eps_range, n)
    factor = 1 + eps if outside else 1 - eps
    return c[None, :] + (t * factor)[:, None] * d


def producible_wrenches(rng, D, l, u, n=N_PRODUCIBLE):
    inside = _random_in_box(rng, n // 2, l, u) @ M4(D).T
    return np.concatenate([inside, near_boundary(rng, n - n // 2, D, l, u)])


# ---------------------------------------------------------------------------
# Jitted batch helpers: fixed chunk sizes, so each function compiles once per dtype
# ---------------------------------------------------------------------------

CHUNK = 256
CHUNK_LAYOUT = 32


def _chunked(fn, chunk, taus, *args, dtype=np.float64):
    taus = np.asarray(np.atleast_2d(taus), dtype=dtype)
    n = len(taus)
    padded = np.concatenate([taus, np.zeros(((-n) % chunk, 3), dtype=dtype)])
    args = [jnp.asarray(np.asarray(a, dtype=dtype)) for a in args]
    outs = [fn(jnp.asarray(padded[i:i + chunk]), *args) for i in range(0, len(padded), chunk)]
    return tuple(np.concatenate([np.asarray(o[j]) for o in outs])[:n] for j in range(len(outs[0])))


def _seg_with_grads(t, D, l, u):
    """allocate_segment and the gradient of w . f, w = (1, 2, 3, 4), in one function
    (one compilation per dtype serves every test)."""
    def wsum(t, D, l, u):
        f, feas = al.allocate_segment(t, D, l, u)
        return jnp.sum(f * jnp.arange(1.0, 5.0, dtype=f.dtype)), (f, feas)

    grads, (f, feas) = jax.grad(wsum, argnums=(0, 1, 2, 3), has_aux=True)(t, D, l, u)
    return (f, feas) + grads


def _layout_with_grads(t, angles, dist, l, u):
    def sq(t, angles):
        f, feas = layout.allocate_layout(t, layout.chamber_matrix_from_layout(angles, dist), l, u)
        return jnp.sum(f * f), (f, feas)

    (g_t, g_a), (f, feas) = jax.grad(sq, argnums=(0, 1), has_aux=True)(t, angles)
    return f, feas, g_t, g_a


_seg_jit = jax.jit(jax.vmap(_seg_with_grads, in_axes=(0, None, None, None)))
_layout_jit = jax.jit(jax.vmap(
    lambda t, a, d, l, u: layout.allocate_layout(t, layout.chamber_matrix_from_layout(a, d), l, u),
    in_axes=(0, None, None, None, None)))
_layout_grad_jit = jax.jit(jax.vmap(_layout_with_grads, in_axes=(0, None, None, None, None)))


def alloc(taus, D, l, u, dtype=np.float64, grads=False):
    """allocate_segment on a batch: (f (N, 4), feasible (N,)) [+ gradients of w . f
    with respect to tau, delta, lower, upper]."""
    out = _chunked(_seg_jit, CHUNK, taus, D, l, u, dtype=dtype)
    return out if grads else out[:2]


def alloc_layout(taus, angles, dist, l, u, dtype=np.float64, grads=False):
    """allocate_layout with M = chamber_matrix_from_layout(angles, dist) on a batch
    [+ gradients of ||f||^2 with respect to tau and the angles]. Six-chamber layouts
    always go through the gradient version (one compilation)."""
    k = len(angles)
    l, u, dist = (np.broadcast_to(x, (k,)) for x in (l, u, dist))
    if grads or (k == 6 and dtype == np.float64):
        out = _chunked(_layout_grad_jit, CHUNK_LAYOUT, taus, angles, dist, l, u, dtype=dtype)
        return out if grads else out[:2]
    return _chunked(_layout_jit, CHUNK_LAYOUT, taus, angles, dist, l, u, dtype=dtype)


# ---------------------------------------------------------------------------
# Layout matrices and argument checks
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("D", [0.2, 0.05, 1.3])
def test_paper_layout_reproduces_chamber_matrix(D):
    angles = np.array(al.PAPER_LAYOUT_ANGLES)
    M = np.asarray(layout.chamber_matrix_from_layout(angles, np.full(4, D)))
    np.testing.assert_array_equal(M, np.asarray(pccjax.chamber_matrix(D)))
    np.testing.assert_array_equal(M, M4(D))
    assert not np.any(np.signbit(M) & (M == 0))  # no -0.0 either
    np.testing.assert_array_equal(np.asarray(layout.chamber_matrix_from_layout(angles, D)), M4(D))


def test_layout_is_the_moment_of_an_axial_force():
    rng = np.random.default_rng(1)
    a, d = rng.uniform(-7, 7, 6), rng.uniform(0.01, 0.5, 6)
    M = np.asarray(layout.chamber_matrix_from_layout(a, d))
    for j in range(6):
        p = np.array([d[j] * np.cos(a[j]), d[j] * np.sin(a[j]), 0.0])
        moment = np.cross(p, [0.0, 0.0, 1.0])  # r x (0, 0, f) per unit force
        np.testing.assert_allclose(M[:, j], [moment[0], moment[1], 1.0], rtol=1e-14, atol=1e-16)
    # smooth in the angles (the exact quadrant reduction keeps the derivative)
    g = jax.jit(jax.jacfwd(lambda x: layout.chamber_matrix_from_layout(x, d)))(jnp.asarray(a))
    for j in range(6):
        np.testing.assert_allclose(np.asarray(g[:2, j, j]), [d[j] * np.cos(a[j]), d[j] * np.sin(a[j])],
                                   rtol=1e-13, atol=1e-15)


def test_argument_checks():
    M = M4(0.2)
    with pytest.raises(ValueError, match="tau_xyz"):
        layout.allocate_layout(np.zeros(4), M, -INF, 0.0)
    with pytest.raises(ValueError, match="k <= 8"):
        layout.allocate_layout(np.zeros(3), np.ones((3, 9)), -INF, 0.0)
    with pytest.raises(ValueError, match="3 <= k"):
        layout.allocate_layout(np.zeros(3), np.ones((3, 2)), -INF, 0.0)
    with pytest.raises(ValueError, match="lower"):
        al.allocate_segment(np.zeros(3), 0.2, np.zeros(3), 0.0)
    with pytest.raises(ValueError, match="delta"):
        al.allocate_segment(np.zeros(3), np.ones(2), -INF, 0.0)
    with pytest.raises(ValueError, match="distances"):
        layout.chamber_matrix_from_layout(np.zeros(4), np.ones(3))
    robot = pccjax.paper_robot()
    with pytest.raises(ValueError, match="tau_xyz"):
        al.allocate(robot, np.zeros((2, 3)))
    with pytest.raises(ValueError, match="tau_xyz"):
        al.admissible_margin(robot, np.zeros(9))


# ---------------------------------------------------------------------------
# Four chambers: the closed form against the QP solver
# ---------------------------------------------------------------------------


def _assert_flagged_producible(taus, feas, D, l, u):
    gap = z_gap(taus, D, l, u)
    # M f with f on the box boundary can land just outside by round-off (then the
    # closest wrench is the same point up to round-off, so f is still compared)
    tiny = 1e-12 * (1 + np.abs(taus).max(axis=1) / D)
    assert np.all(gap >= -tiny)
    assert feas[gap > tiny].all()
    assert feas.mean() > 0.9


@pytest.mark.parametrize("case", list(CASES))
def test_allocate_segment_matches_qp_solver(case):
    l, u = CASES[case]
    rng = np.random.default_rng(zlib.crc32(case.encode()))
    D = 0.2
    taus = producible_wrenches(rng, D, l, u)
    f, feas = alloc(taus, D, l, u)
    _assert_flagged_producible(taus, feas, D, l, u)
    M = M4(D)
    n_verified = 0
    for tau, fi in zip(taus, f):
        fr, ok = qp_reference(M, tau, l, u)
        n_verified += ok
        assert np.linalg.norm(fi - fr) <= RTOL * np.linalg.norm(fr) + 1e-14, (tau, fi, fr)
    assert n_verified >= 0.99 * len(taus)
    scale = 1 + np.abs(taus).max(axis=1, keepdims=True)
    assert np.all(np.abs(f @ M.T - taus)[feas] <= 1e-12 * scale[feas])
    assert np.all(f >= l) and np.all(f <= u)


@pytest.mark.parametrize("D", [0.01, 0.5, 3.0])
def test_allocate_segment_other_deltas(D):
    rng = np.random.default_rng(7)
    for case in ("vacuum", "pressure_bounded", "mixed"):
        l, u = CASES[case]
        taus = producible_wrenches(rng, D, l, u, n=100)
        f, feas = alloc(taus, D, l, u)
        _assert_flagged_producible(taus, feas, D, l, u)
        for tau, fi in zip(taus, f):
            fr, _ = qp_reference(M4(D), tau, l, u)
            assert np.linalg.norm(fi - fr) <= RTOL * np.linalg.norm(fr) + 1e-14


def test_paper_regions_eq15():
    """Unbounded vacuum, the five regions of eq. 15: z* = 0 (f = M^+ tau, all
    chambers used) or exactly one chamber at 0."""
    rng = np.random.default_rng(3)
    D = 0.2
    l, u = CASES["vacuum"]
    taus = _random_in_box(rng, 2000, l, u, p_bound=0.0) @ M4(D).T
    f, _ = alloc(taus, D, l, u)
    f0 = taus @ np.linalg.pinv(M4(D)).T
    interior = np.all(f0 < 0, axis=1)
    np.testing.assert_allclose(f[interior], f0[interior], rtol=1e-12, atol=1e-13)
    assert np.all(np.sum(f[~interior] == 0, axis=1) == 1)
    assert interior.any() and (~interior).any()
    # the pseudo-inverse of docs/actuation.md §2
    tx, ty, tz = taus.T
    np.testing.assert_allclose(
        f0, np.stack([-ty / (2 * D) + tz / 4, ty / (2 * D) + tz / 4,
                      tx / (2 * D) + tz / 4, -tx / (2 * D) + tz / 4], axis=1), rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("case", list(CASES))
def test_infeasible_gives_closest_wrench(case):
    l, u = CASES[case]
    rng = np.random.default_rng(11 + len(case))
    D = 0.2
    taus = rng.normal(size=(1500, 3)) * np.array([1.0, 1.0, 3.0])
    taus = taus[z_gap(taus, D, l, u) < 0][:300]
    outside = near_boundary(rng, 100, D, l, u, eps_range=(-8, -2), outside=True)
    taus = np.concatenate([taus, outside[z_gap(outside, D, l, u) < 0]])
    assert len(taus) >= 350
    f, feas = alloc(taus, D, l, u)
    assert not feas.any()
    assert np.all(f >= l) and np.all(f <= u)
    M = M4(D)
    n_ok = 0
    for tau, fi in zip(taus, f):
        x, w, f_ln, ok = closest_reference(M, tau, l, u)
        sc = np.linalg.norm(tau)
        assert abs(np.linalg.norm(M @ fi - tau) - np.linalg.norm(M @ x - tau)) <= RTOL * sc
        assert np.linalg.norm(M @ fi - w) <= RTOL * sc  # the closest wrench is unique
        assert np.linalg.norm(fi) <= np.linalg.norm(x) * (1 + RTOL) + 1e-14
        n_ok += ok
        if ok:  # least norm among the minimizers
            assert np.linalg.norm(fi - f_ln) <= RTOL * max(np.linalg.norm(f_ln), sc)
    assert n_ok >= 0.95 * len(taus)


# ---------------------------------------------------------------------------
# Property tests: bounds, flag, residual
# ---------------------------------------------------------------------------


def _bounds(kind, F):
    lo, hi = {
        "vacuum": (-INF, 0.0),
        "pressure": (0.0, INF),
        "vacuum_bounded": (-F, 0.0),
        "pressure_bounded": (0.0, F),
    }[kind]
    return np.full(4, lo), np.full(4, hi)


# (no subnormals: XLA on CPU flushes them to zero, NumPy does not)
_finite = st.floats(-10, 10, allow_nan=False, allow_infinity=False, allow_subnormal=False)


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    tau=st.tuples(_finite, _finite, _finite),
    D=st.floats(0.01, 1.0),
    kind=st.sampled_from(["vacuum", "pressure", "vacuum_bounded", "pressure_bounded"]),
    F=st.floats(0.1, 10.0),
)
def test_property_bounds_flag_residual(tau, D, kind, F):
    tau = np.array(tau)
    l, u = _bounds(kind, F)
    f, feas = alloc(tau, D, l, u)
    f, feas = f[0], bool(feas[0])
    assert np.all(np.isfinite(f))
    assert np.all(f >= l) and np.all(f <= u)  # never violated, not even by round-off
    tx, ty, tz = tau
    if kind == "vacuum":
        assert feas == (-D * tz - abs(tx) - abs(ty) >= 0)  # the paper's cone
    elif kind == "pressure":
        assert feas == (D * tz - abs(tx) - abs(ty) >= 0)
    else:
        gap = z_gap(tau, D, l, u)[0]
        if abs(gap) > 1e-9 * (1 + np.abs(tau).max() / D):
            assert feas == (gap >= 0)
    M = M4(D)
    if feas:
        assert np.linalg.norm(M @ f - tau) <= 1e-12 * max(1.0, np.linalg.norm(tau))
    else:
        x = lsq_linear(M, tau, bounds=(l, u), method="bvls", tol=1e-15).x
        # (plus an absolute round-off allowance at the scale of the bounds: hypothesis
        # likes wrenches of 1e-156)
        slack = 1e-10 * np.linalg.norm(tau) + 1e-13 * (1 + F)
        assert np.linalg.norm(M @ f - tau) <= np.linalg.norm(M @ x - tau) + slack


_half_width = st.one_of(st.just(INF), st.floats(0.01, 5.0))


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    tau=st.tuples(_finite, _finite, _finite),
    D=st.floats(0.01, 1.0),
    centre=st.lists(st.floats(-3, 3), min_size=4, max_size=4),
    below=st.lists(_half_width, min_size=4, max_size=4),
    above=st.lists(_half_width, min_size=4, max_size=4),
)
def test_property_per_chamber_bounds(tau, D, centre, below, above):
    """Arbitrary per-chamber boxes, some chambers unbounded on both sides."""
    tau = np.array(tau)
    l = np.array(centre) - np.array(below)
    u = np.array(centre) + np.array(above)
    f, feas = (x[0] for x in alloc(tau, D, l, u))
    assert np.all(np.isfinite(f))
    assert np.all(f >= l) and np.all(f <= u)
    M = M4(D)
    gap = z_gap(tau, D, l, u)[0]
    finite_b = np.concatenate([l[np.isfinite(l)], u[np.isfinite(u)], [0.0]])
    scale = 1 + np.abs(tau).max() / D + np.abs(finite_b).max()
    if abs(gap) > 1e-9 * scale:
        assert bool(feas) == (gap >= 0)
    if feas:
        assert np.linalg.norm(M @ f - tau) <= 1e-12 * scale
    else:
        x = lsq_linear(M, tau, bounds=(l, u), method="bvls", tol=1e-15).x
        slack = 1e-10 * np.linalg.norm(tau) + 1e-12 * scale
        assert np.linalg.norm(M @ f - tau) <= np.linalg.norm(M @ x - tau) + slack


# ---------------------------------------------------------------------------
# Robots: allocate, force_bounds, admissible_margin
# ---------------------------------------------------------------------------


def _robots():
    return {
        "vacuum": pccjax.make_robot(3, delta=[0.2, 0.1, 0.3]),
        "pressure": pccjax.make_robot(3, delta=[0.2, 0.1, 0.3], actuation="pressure"),
        "vacuum_bounded": pccjax.make_robot(3, delta=[0.2, 0.1, 0.3], force_bound=[2.0, 1.0, INF]),
        "pressure_bounded": pccjax.make_robot(
            3, delta=[0.2, 0.1, 0.3], force_bound=[2.0, INF, 0.5], actuation="pressure"),
    }


_robot_alloc = jax.jit(jax.vmap(al.allocate, in_axes=(None, 0)))
_robot_margin = jax.jit(jax.vmap(al.admissible_margin, in_axes=(None, 0)))
_seg_margin = jax.jit(jax.vmap(al.segment_margin, in_axes=(0, None, None, None)))


@pytest.mark.parametrize("name", list(_robots()))
def test_robot_allocate_and_margin(name):
    robot = _robots()[name]
    rng = np.random.default_rng(5)
    taus = rng.normal(size=(400, 3, 3)) * np.array([0.2, 0.2, 2.0])
    lower, upper = map(np.asarray, al.force_bounds(robot))
    margin = np.asarray(_robot_margin(robot, jnp.asarray(taus)))
    f, feas = map(np.asarray, _robot_alloc(robot, jnp.asarray(taus)))
    assert f.shape == (400, 12) and feas.shape == (400, 3)
    np.testing.assert_array_equal(feas, margin >= 0)
    assert feas.any() and (~feas).any()
    D = np.asarray(robot.delta)
    for i in range(3):
        gap = z_gap(taus[:, i], D[i], lower[i], upper[i])
        np.testing.assert_array_equal(feas[:, i], gap >= 0)
        for t, m in zip(taus[:60, i], margin[:60, i]):  # an LP decides, on the clear cases
            if abs(m) > 1e-9:
                assert lp_producible(M4(D[i]), t, lower[i], upper[i]) == (m >= 0)
        # the per-chamber margin agrees in sign, the allocation per segment agrees
        sm = np.asarray(_seg_margin(taus[:, i], D[i], lower[i], upper[i]))
        np.testing.assert_array_equal(sm >= 0, margin[:, i] >= 0)
        fs, fe = alloc(taus[:, i], D[i], lower[i], upper[i])
        np.testing.assert_array_equal(fe, feas[:, i])
        np.testing.assert_allclose(f[:, 4 * i:4 * i + 4], fs, rtol=1e-12, atol=1e-14)
        assert np.all(f[:, 4 * i:4 * i + 4] >= lower[i]) and np.all(f[:, 4 * i:4 * i + 4] <= upper[i])
    if name == "vacuum":  # the exact form other code relies on
        # (up to the last bit: XLA may contract a * b - c into a fused multiply-add)
        expected = -D[None, :] * taus[:, :, 2] - np.abs(taus[:, :, 0]) - np.abs(taus[:, :, 1])
        np.testing.assert_allclose(margin, expected, rtol=4e-16, atol=4e-16)
        eager = np.asarray(al.admissible_margin(robot, jnp.asarray(taus[0])))
        np.testing.assert_allclose(eager, expected[0], rtol=4e-16, atol=4e-16)


def test_force_bounds():
    r = _robots()["vacuum_bounded"]
    lo, hi = map(np.asarray, al.force_bounds(r))
    np.testing.assert_array_equal(lo, -np.array([[2.0] * 4, [1.0] * 4, [INF] * 4]))
    np.testing.assert_array_equal(hi, np.zeros((3, 4)))
    lo, hi = map(np.asarray, al.force_bounds(_robots()["pressure"]))
    np.testing.assert_array_equal(lo, np.zeros((3, 4)))
    np.testing.assert_array_equal(hi, np.full((3, 4), INF))


def test_paper_robot_allocate_jit():
    robot = pccjax.paper_robot()
    rng = np.random.default_rng(17)
    tau = np.stack([M4(0.2) @ -rng.exponential(size=4) for _ in range(3)])
    tau[1] = [1.0, 0.0, 1.0]  # not producible
    batch = np.zeros((400, 3, 3))  # the batch size of test_robot_allocate_and_margin
    batch[0] = tau
    f, feas = (np.asarray(x)[0] for x in _robot_alloc(robot, jnp.asarray(batch)))
    assert f.shape == (12,)
    np.testing.assert_array_equal(feas, [True, False, True])
    fs, _ = alloc(tau, 0.2, np.full(4, -INF), np.zeros(4))
    np.testing.assert_allclose(f, fs.reshape(12), rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(f[4:8], [0.0, 0.0, 0.0, 0.0], atol=0)  # closest wrench: 0


@pytest.mark.parametrize("name", list(_robots()))
def test_margin_gradient_finite(name):
    robot = _robots()[name]
    rng = np.random.default_rng(9)
    taus = rng.normal(size=(50, 3, 3))
    taus[:10, :, :2] = 0.0  # kinks of |tau_x|, |tau_y|
    taus[10, :, :] = 0.0
    grad = jax.jit(jax.vmap(jax.grad(lambda r, t: jnp.sum(al.admissible_margin(r, t)), argnums=(0, 1)),
                            in_axes=(None, 0)))
    g_r, g_t = grad(robot, jnp.asarray(taus))
    assert np.all(np.isfinite(np.asarray(g_t)))
    assert np.all(np.isfinite(np.asarray(g_r.delta))) and np.all(np.isfinite(np.asarray(g_r.force_bound)))
    # a.e. the derivative matches central differences
    h = 1e-6
    for j in range(3):
        e = np.zeros(3)
        e[j] = h
        fd = (np.asarray(_robot_margin(robot, jnp.asarray(taus[20:] + e)))
              - np.asarray(_robot_margin(robot, jnp.asarray(taus[20:] - e)))) / (2 * h)
        np.testing.assert_allclose(np.asarray(g_t)[20:, :, j], fd, atol=1e-6)


# ---------------------------------------------------------------------------
# grad and float32
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("case", list(CASES))
def test_gradients_finite_and_correct(case):
    l, u = CASES[case]
    rng = np.random.default_rng(13)
    taus = np.concatenate([
        producible_wrenches(rng, 0.2, l, u, n=128),
        rng.normal(size=(CHUNK - 129, 3)) * np.array([1, 1, 3]),
        np.zeros((1, 3)),  # a kink: only finiteness is checked there
    ])
    f, _, g_t, g_D, g_l, g_u = alloc(taus, 0.2, l, u, grads=True)
    for g in (g_t, g_D, g_l, g_u):
        assert np.all(np.isfinite(g))
    # piecewise linear in tau: the gradient equals the differences where the forward
    # and backward ones agree (not on a kink)
    w = np.arange(1.0, 5.0)
    val = lambda t, D=0.2: alloc(t, D, l, u)[0] @ w  # noqa: E731
    h = 1e-7
    v0 = f @ w
    fwd = np.stack([(val(taus + h * e) - v0) / h for e in np.eye(3)], axis=1)
    bwd = np.stack([(v0 - val(taus - h * e)) / h for e in np.eye(3)], axis=1)
    same_piece = np.all(np.abs(fwd - bwd) <= 1e-5 * (1 + np.abs(fwd)), axis=1)
    assert same_piece.sum() >= 150
    np.testing.assert_allclose(g_t[same_piece], ((fwd + bwd) / 2)[same_piece], rtol=1e-5, atol=1e-5)
    # and in delta
    fwd, bwd = (val(taus, 0.2 + h) - v0) / h, (v0 - val(taus, 0.2 - h)) / h
    ok = same_piece & (np.abs(fwd - bwd) <= 1e-5 * (1 + np.abs(fwd)))
    assert ok.sum() >= 100
    np.testing.assert_allclose(g_D[ok], ((fwd + bwd) / 2)[ok], rtol=1e-5, atol=1e-5)


def _to32(tree):
    return jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float32), tree)


@pytest.mark.parametrize("case", list(CASES))
def test_float32(case):
    l, u = CASES[case]
    rng = np.random.default_rng(19)
    taus = np.concatenate([producible_wrenches(rng, 0.2, l, u, n=156),
                           rng.normal(size=(100, 3)) * np.array([1, 1, 3])])
    f32, feas32 = alloc(taus, 0.2, l, u, dtype=np.float32)
    assert f32.dtype == np.float32
    assert np.all(np.isfinite(f32))
    assert np.all(f32 >= l.astype(np.float32)) and np.all(f32 <= u.astype(np.float32))
    f64, feas64 = alloc(taus, 0.2, l, u)
    gap = z_gap(taus, 0.2, l, u)
    clear = np.abs(gap) > 1e-4 * (1 + np.abs(taus).max(axis=1))
    np.testing.assert_array_equal(feas32[clear], feas64[clear])
    err = np.linalg.norm(f32 - f64, axis=1) / np.maximum(np.linalg.norm(f64, axis=1), 1e-3)
    assert np.all(err <= 2e-4), err.max()
    g = alloc(taus, 0.2, l, u, dtype=np.float32, grads=True)[2:]
    assert all(x.dtype == np.float32 and np.all(np.isfinite(x)) for x in g)


def test_float32_robot():
    for name in ("vacuum_bounded",):
        robot = _to32(_robots()[name])
        rng = np.random.default_rng(23)
        taus = rng.normal(size=(400, 3, 3)) * np.array([0.2, 0.2, 2.0])
        t32 = jnp.asarray(taus, jnp.float32)
        f, fe = _robot_alloc(robot, t32)
        m = _robot_margin(robot, t32)
        assert f.dtype == jnp.float32 and m.dtype == jnp.float32
        np.testing.assert_array_equal(np.asarray(fe), np.asarray(m) >= 0)
        f64, _ = _robot_alloc(_robots()[name], jnp.asarray(np.asarray(t32, np.float64)))
        np.testing.assert_allclose(np.asarray(f), np.asarray(f64), rtol=1e-4, atol=1e-4)


# ---------------------------------------------------------------------------
# Other layouts: active-set enumeration against the QP solver
# ---------------------------------------------------------------------------

LAYOUTS = {
    "hexagon": (np.arange(6) * np.pi / 3, np.full(6, 0.15), np.full(6, -INF), np.zeros(6)),
    "hexagon_bounded": (np.arange(6) * np.pi / 3, np.full(6, 0.15), np.zeros(6), np.full(6, 1.5)),
    "irregular6": (np.array([0.1, 1.2, 2.0, 3.3, 4.0, 5.5]), np.array([0.1, 0.2, 0.15, 0.12, 0.25, 0.18]),
                   np.array([-2.0, -INF, -1.0, -3.0, -INF, -0.5]), np.array([0.0, 0.0, 0.5, 0.0, 1.0, 0.0])),
    # three chambers on the x axis (collinear): faces with rank-deficient free sets
    "collinear6": (np.array([0.0, 0.0, np.pi, 0.5 * np.pi, 1.3 * np.pi, 1.7 * np.pi]),
                   np.array([0.2, 0.0, 0.2, 0.2, 0.2, 0.2]), np.full(6, -2.0), np.zeros(6)),
}


def _layout_wrenches(rng, M, l, u, n_in, n_out):
    inside = _random_in_box(rng, n_in, l, u) @ M.T
    # M f with most chambers at a bound: often on (or next to) the boundary of M [l, u]
    fb = _random_in_box(rng, n_in, l, u, p_bound=0.8) @ M.T
    out = rng.normal(size=(n_out, 3)) * np.array([0.5, 0.5, 3.0])
    return np.concatenate([inside, fb]), out


@pytest.mark.parametrize("name", list(LAYOUTS))
def test_layout6_matches_qp_solver(name):
    angles, dist, l, u = LAYOUTS[name]
    M = np.asarray(layout.chamber_matrix_from_layout(angles, dist))
    rng = np.random.default_rng(23)
    feas_taus, out_taus = _layout_wrenches(rng, M, l, u, 150, 150)
    if name == "collinear6":  # wrenches whose closest wrench lies on the face spanned
        # by the three collinear chambers (tau_x = 0 on their columns)
        extra = np.stack([rng.choice([-1.0, 1.0], 60), rng.normal(0, 0.05, 60),
                          rng.uniform(-5, -1, 60)], axis=1)
        out_taus = np.concatenate([out_taus, extra])
    f, feas = alloc_layout(feas_taus, angles, dist, l, u)
    assert feas.all()
    assert np.all(f >= l) and np.all(f <= u)
    n_ok = 0
    for tau, fi in zip(feas_taus, f):
        fr, ok = qp_reference(M, tau, l, u)
        n_ok += ok
        assert np.linalg.norm(M @ fi - tau) <= 1e-12 * max(1, np.linalg.norm(tau))
        assert np.linalg.norm(fi - fr) <= RTOL * np.linalg.norm(fr) + 1e-14, (tau, fi, fr)
    assert n_ok >= 0.98 * len(feas_taus)
    fo, feo = alloc_layout(out_taus, angles, dist, l, u)
    assert np.all(fo >= l) and np.all(fo <= u)
    assert (~feo).sum() >= 50
    n_checked = 0
    for tau, fi, fl in zip(out_taus, fo, feo):
        x, w, f_ln, ok = closest_reference(M, tau, l, u)
        sc = np.linalg.norm(tau)
        r_ref = np.linalg.norm(M @ x - tau)
        if r_ref > 1e-8 * sc:
            assert not fl
        assert abs(np.linalg.norm(M @ fi - tau) - r_ref) <= RTOL * sc
        assert np.linalg.norm(M @ fi - w) <= RTOL * sc  # the closest wrench is unique
        if ok:  # least norm among the minimizers (not unique for collinear6)
            assert np.linalg.norm(fi - f_ln) <= RTOL * max(np.linalg.norm(f_ln), sc), (tau, fi, f_ln)
            n_checked += 1
    assert n_checked >= 0.9 * len(out_taus)
    if name == "collinear6":  # the rank-2 branch was exercised
        inside = (fo[:, :3] > l[:3]) & (fo[:, :3] < u[:3])
        assert np.sum(inside.all(axis=1) & ~feo) >= 20


def test_layout4_equals_allocate_segment():
    rng = np.random.default_rng(29)
    angles = np.array(al.PAPER_LAYOUT_ANGLES)
    for case, (l, u) in CASES.items():
        taus = np.concatenate([producible_wrenches(rng, 0.2, l, u, n=100),
                               rng.normal(size=(100, 3)) * np.array([1, 1, 3])])
        fa, fea = alloc(taus, 0.2, l, u)
        fb, feb = alloc_layout(taus, angles, 0.2, l, u)
        np.testing.assert_allclose(fb, fa, rtol=1e-10, atol=1e-12)
        clear = np.abs(z_gap(taus, 0.2, l, u)) > 1e-9
        np.testing.assert_array_equal(fea[clear], feb[clear])


def test_layout3_and_8():
    # k = 3: M square, unique solution
    angles = np.array([0.0, 2 * np.pi / 3, 4 * np.pi / 3])
    M = np.asarray(layout.chamber_matrix_from_layout(angles, 0.2))
    rng = np.random.default_rng(31)
    f_true = -rng.exponential(size=(50, 3))
    f, feas = alloc_layout(f_true @ M.T, angles, 0.2, -INF, 0.0)
    assert feas.all()
    np.testing.assert_allclose(f, f_true, rtol=1e-12, atol=1e-13)
    # k = 8, bounded vacuum, two radii
    angles = np.arange(8) * np.pi / 4
    dist = np.where(np.arange(8) % 2 == 0, 0.2, 0.1)
    M = np.asarray(layout.chamber_matrix_from_layout(angles, dist))
    l, u = np.full(8, -1.0), np.zeros(8)
    taus = np.concatenate([_random_in_box(rng, 40, l, u) @ M.T, rng.normal(size=(24, 3))])
    f, feas = alloc_layout(taus, angles, dist, l, u)
    assert np.all(f >= l) and np.all(f <= u)
    assert feas[:40].all() and not feas[40:].all()
    for tau, fi, fe in zip(taus, f, feas):
        fr = qp_reference(M, tau, l, u)[0] if fe else closest_reference(M, tau, l, u)[2]
        assert np.linalg.norm(fi - fr) <= RTOL * max(np.linalg.norm(fr), 1.0)


def test_layout_grad_and_float32():
    angles, dist, l, u = LAYOUTS["irregular6"]
    M = np.asarray(layout.chamber_matrix_from_layout(angles, dist))
    rng = np.random.default_rng(37)
    taus = np.concatenate([_random_in_box(rng, 32, l, u) @ M.T, rng.normal(size=(32, 3))])
    f64, _, g_t, g_a = alloc_layout(taus, angles, dist, l, u, grads=True)
    assert np.all(np.isfinite(g_t)) and np.all(np.isfinite(g_a))
    # against differences in tau where forward and backward ones agree
    val = lambda t: np.sum(alloc_layout(t, angles, dist, l, u)[0] ** 2, axis=1)  # noqa: E731
    h = 1e-7
    v0 = np.sum(f64 ** 2, axis=1)
    fwd = np.stack([(val(taus + h * e) - v0) / h for e in np.eye(3)], axis=1)
    bwd = np.stack([(v0 - val(taus - h * e)) / h for e in np.eye(3)], axis=1)
    ok = np.all(np.abs(fwd - bwd) <= 1e-4 * (1 + np.abs(fwd)), axis=1)
    assert ok.sum() >= 40
    np.testing.assert_allclose(g_t[ok], ((fwd + bwd) / 2)[ok], rtol=1e-4, atol=1e-5)
    # and in the angles
    for j in range(6):
        e = np.zeros(6)
        e[j] = h
        fa = (np.sum(alloc_layout(taus, angles + e, dist, l, u)[0] ** 2, axis=1) - v0) / h
        ba = (v0 - np.sum(alloc_layout(taus, angles - e, dist, l, u)[0] ** 2, axis=1)) / h
        okj = np.abs(fa - ba) <= 1e-4 * (1 + np.abs(fa))
        np.testing.assert_allclose(g_a[okj, j], ((fa + ba) / 2)[okj], rtol=1e-4, atol=1e-5)
    f32, _ = alloc_layout(taus, angles, dist, l, u, dtype=np.float32)
    assert f32.dtype == np.float32
    assert np.all(f32 >= l.astype(np.float32)) and np.all(f32 <= u.astype(np.float32))
    err = np.linalg.norm(f32 - f64, axis=1) / np.maximum(np.linalg.norm(f64, axis=1), 1e-2)
    assert np.all(err <= 1e-3), err.max()


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(tau=st.tuples(_finite, _finite, _finite), scale=st.floats(0.1, 5.0))
def test_property_layout_bounds(tau, scale):
    angles, dist, l, u = LAYOUTS["irregular6"]
    M = np.asarray(layout.chamber_matrix_from_layout(angles, dist))
    f, feas = alloc_layout(np.array(tau), angles, dist, l * scale, u * scale)
    f = f[0]
    assert np.all(np.isfinite(f))
    assert np.all(f >= l * scale) and np.all(f <= u * scale)
    if feas[0]:
        assert np.linalg.norm(M @ f - np.array(tau)) <= 1e-12 * max(1.0, np.linalg.norm(tau))
