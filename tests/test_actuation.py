"""Actuation map tau = g(q) f = alpha(q) M f (paper Sec. IV-A/B, eq. 3-8; docs/actuation.md §1).

alpha is checked against its closed forms (eq. 5, 6) and, independently, against the
tip frame's body Jacobian computed by autodiff of segment_transform; the paper's
generalized inverse against eq. 7 and eq. 8; the curvature chart's alpha_k against the
force transformation (dq/dk)^T alpha and its limit at k = 0. The discontinuity of the
paper's inverse at theta = 0 is documented, together with the continuous curvature-chart
alternative. The full actuation matrix is checked block by block and against the
virtual work of the chamber forces.

float64 (tests/conftest.py); tolerances stated in place; fixed seeds.
"""

import jax

jax.config.update("jax_enable_x64", True)

import functools  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import jax.numpy as jnp  # noqa: E402

import numpy_reference as npref  # noqa: E402
import pccjax  # noqa: E402

TWO_PI = 2 * np.pi
CHARTS = ("paper", "curvature")
FD_STEP = 1e-6
FD_TOL = 1e-8
LIMIT_K0 = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # alpha_k at k = 0
SIGN = np.array([[-1.0, -1.0, 1.0]])  # the paper's torques: the two torque columns negated

fast_jit = functools.partial(jax.jit, compiler_options={"xla_backend_optimization_level": 0})


# ---------------------------------------------------------------------------------------
# Helpers
# ---------------------------------------------------------------------------------------


def eq5(q_i, L0):
    """The paper's alpha (eq. 5), NumPy, theta != 0."""
    phi, th, dl = q_i
    c, s, st = np.cos(phi), np.sin(phi), np.sin(th)
    return np.array(
        [[-c * st, -s * st, 0.0], [-s, c, (L0 + dl) * (th - st) / th**2], [0.0, 0.0, st / th]]
    )


def eq7(q_i, L0):
    """The paper's generalized inverse (eq. 7, as cleaned up in docs/actuation.md §1), NumPy."""
    phi, th, dl = q_i
    c, s, st = np.cos(phi), np.sin(phi), np.sin(th)
    if th == 0:
        return np.array([[0.0, -s, 0.0], [0.0, c, 0.0], [0.0, 0.0, 1.0]])
    e = (L0 + dl) * (th - st) / (th * st)
    return np.array([[-c / st, -s, s * e], [-s / st, c, -c * e], [0.0, 0.0, th / st]])


def body_jacobian_rows(x, L0, chart):
    """(3, 3): rows (omega_x, omega_y, v_z) of the tip frame's body twist
    T^-1 dT/dx_a of segment_transform(x, L0), columns a = 0, 1, 2."""
    f = lambda y: pccjax.segment_transform(y, L0, chart=chart)
    T, dT = f(x), jax.jacfwd(f)(x)  # (4, 4), (4, 4, 3)
    R = T[:3, :3]
    omega_hat = jnp.einsum("ji,jka->ika", R, dT[:3, :3])  # R^T dR/dx_a, skew
    v = jnp.einsum("ji,ja->ia", R, dT[:3, 3])  # R^T dt/dx_a
    return jnp.stack([omega_hat[2, 1], omega_hat[0, 2], v[2]])


# ---------------------------------------------------------------------------------------
# One table of per-segment samples, evaluated in a single compiled call
# ---------------------------------------------------------------------------------------

PHYS_PHI, PHYS_DL, PHYS_L0 = 1.1, -0.2, 1.0  # rows for the discontinuity tests
LIMIT_DIRS = np.linspace(0.0, TWO_PI, 7)
LIMIT_RHO = np.array([1e-2, 1e-4, 1e-8, 1e-12, 0.0])
CONT_DIRS = np.array([[1.0, 0.0], [0.0, 1.0], [0.6, -0.8], [-0.28, -0.96]])
CONT_RHO = np.array([0.0, 1e-12, 1e-6])


@functools.lru_cache(maxsize=None)
def _samples():
    """Rows of (q_i, k_i, L0). Group "q" is drawn in the paper chart (k = to_curvature(q)):
    theta = 0 (twice), 1e-12, 1e-8, 1e-4, 1e-2, pi, 2 pi, pi + 1e-9, 2 pi - 1e-9, 40 random
    (20 in [0.05, 3], 20 in [3.3, 6]), and the two "phys" rows (phi = 1.1, theta = 0 and
    1e-12). Group "k" is drawn in the curvature chart (q = from_curvature(k)): "limit"
    (7 directions x |k| in LIMIT_RHO), "cont" (4 directions x |k| in CONT_RHO), and "fd"
    (k0 = (0, 0, -0.2) +- 1e-6 e_j). Returns the rows, the index sets, and every output."""
    rng = np.random.default_rng(101)
    special = [0.0, 0.0, 1e-12, 1e-8, 1e-4, 1e-2, np.pi, TWO_PI, np.pi + 1e-9, TWO_PI - 1e-9]
    th = np.concatenate([special, rng.uniform(0.05, 3.0, 20), rng.uniform(3.3, 6.0, 20)])
    q_a = np.stack([rng.uniform(0, TWO_PI, th.size), th, rng.uniform(-0.5, 0, th.size)], -1)
    L_a = rng.uniform(0.5, 1.5, th.size)
    q_phys = np.array([[PHYS_PHI, 0.0, PHYS_DL], [PHYS_PHI, 1e-12, PHYS_DL]])
    P, R = np.meshgrid(LIMIT_DIRS, LIMIT_RHO, indexing="ij")
    k_lim = np.stack([R * np.cos(P), R * np.sin(P), np.full_like(P, -0.3)], -1).reshape(-1, 3)
    k_cont = np.array([[r * d[0], r * d[1], -0.2] for d in CONT_DIRS for r in CONT_RHO])
    k0 = np.array([0.0, 0.0, -0.2])
    k_fd = np.stack([k0 + sgn * FD_STEP * e for e in np.eye(3) for sgn in (1, -1)])

    q_rows = np.concatenate([q_a, q_phys])
    k_rows = np.concatenate([k_lim, k_cont, k_fd])
    q = np.concatenate([q_rows, np.asarray(pccjax.from_curvature(k_rows))])
    k = np.concatenate([np.asarray(pccjax.to_curvature(q_rows)), k_rows])
    L0 = np.concatenate([L_a, [PHYS_L0] * 2, [1.2] * len(k_lim), [0.9] * (len(k_cont) + 6)])
    idx, start = {}, 0
    sizes = (("q", len(q_a)), ("phys", 2), ("limit", len(k_lim)), ("cont", len(k_cont)), ("fd", 6))
    for name, size in sizes:
        idx[name] = np.arange(start, start + size)
        start += size

    @fast_jit
    @jax.vmap
    def run(qi, ki, l):
        a = lambda x: pccjax.alpha(x, l)
        ak = lambda x: pccjax.alpha(x, l, chart="curvature")
        aik = lambda x: pccjax.alpha_inv(x, l, chart="curvature")
        return {
            "alpha": a(qi),
            "alpha_inv": pccjax.alpha_inv(qi, l),
            "body": body_jacobian_rows(qi, l, "paper"),
            "d_alpha": jax.jacfwd(a)(qi),
            "alpha_k": ak(ki),
            "alpha_inv_k": aik(ki),
            "body_k": body_jacobian_rows(ki, l, "curvature"),
            "d_alpha_k": jax.jacfwd(ak)(ki),
            "d_alpha_inv_k": jax.jacfwd(aik)(ki),
            "dq_dk": jax.jacfwd(pccjax.from_curvature)(ki),
            "dk_dq": jax.jacfwd(pccjax.to_curvature)(qi),
        }

    out = {key: np.asarray(v) for key, v in run(q, k, L0).items()}
    return q, k, L0, idx, out


# ---------------------------------------------------------------------------------------
# M and alpha
# ---------------------------------------------------------------------------------------


def test_chamber_matrix_is_eq4():
    for d in (0.2, 0.37):
        expect = np.array([[0, 0, d, -d], [-d, d, 0, 0], [1, 1, 1, 1]], dtype=float)
        np.testing.assert_array_equal(pccjax.chamber_matrix(d), expect)
    batched = jax.jit(jax.vmap(pccjax.chamber_matrix))(jnp.array([0.1, 0.2, 0.3]))
    assert batched.shape == (3, 3, 4)
    np.testing.assert_array_equal(batched[1], pccjax.chamber_matrix(0.2))
    # the null space of docs/actuation.md §2
    np.testing.assert_array_equal(pccjax.chamber_matrix(0.2) @ np.array([1, 1, -1, -1]), 0.0)


def test_alpha_closed_form_eq5_eq6():
    """alpha = eq. 5 for theta != 0 (1e-12; theta >= 1e-4 so that NumPy's cancelling
    theta - sin(theta) is accurate), eq. 6 at theta = 0 exactly (1e-15: XLA's and
    NumPy's sin may differ by an ulp)."""
    q, _, L0, idx, out = _samples()
    n_zero = 0
    for i in idx["q"]:
        if q[i, 1] == 0:
            phi = q[i, 0]
            eq6 = np.array([[0, 0, 0], [-np.sin(phi), np.cos(phi), 0], [0, 0, 1]])
            np.testing.assert_allclose(out["alpha"][i], eq6, rtol=0, atol=1e-15)
            n_zero += 1
        elif q[i, 1] >= 1e-4:
            np.testing.assert_allclose(out["alpha"][i], eq5(q[i], L0[i]), rtol=0, atol=1e-12)
    assert n_zero == 2


@pytest.mark.parametrize("chart", CHARTS)
def test_alpha_is_transposed_body_jacobian(chart):
    """alpha = (rows omega_x, omega_y, v_z of the tip body Jacobian)^T with the two torque
    columns negated (docs/actuation.md §1), 1e-12, on every sample (theta = 0, 1e-12, 1e-8, 1e-4,
    pi, 2 pi, random); in the curvature chart (Jacobian wrt k) including k = 0 exactly."""
    _, _, _, _, out = _samples()
    a, body = (out["alpha"], out["body"]) if chart == "paper" else (out["alpha_k"], out["body_k"])
    np.testing.assert_allclose(a, np.swapaxes(body, -1, -2) * SIGN, rtol=0, atol=1e-12)


def test_alpha_inv_paper_eq7_eq8():
    """The paper's inverse: eq. 7 (1e-10 relative), alpha alpha_inv = alpha_inv alpha = I
    for theta != 0 (1e-10; theta >= 1e-4 and 0.2 away from pi, 2 pi, so that the product
    is well conditioned), diag(0, 1, 1) at theta = 0 exactly (eq. 8), with eq. 7's
    second branch there."""
    q, _, L0, idx, out = _samples()
    a, a_inv = out["alpha"], out["alpha_inv"]
    for i in np.concatenate([idx["q"], idx["phys"]]):
        th = q[i, 1]
        if th == 0:
            np.testing.assert_allclose(a_inv[i], eq7(q[i], L0[i]), rtol=0, atol=1e-15)
            np.testing.assert_allclose(a[i] @ a_inv[i], np.diag([0, 1.0, 1]), rtol=0, atol=1e-15)
        elif th >= 1e-4 and min(abs(th - np.pi), abs(th - TWO_PI)) > 0.2:
            np.testing.assert_allclose(a_inv[i], eq7(q[i], L0[i]), rtol=1e-10, atol=1e-12)
            np.testing.assert_allclose(a[i] @ a_inv[i], np.eye(3), rtol=0, atol=1e-10)
            np.testing.assert_allclose(a_inv[i] @ a[i], np.eye(3), rtol=0, atol=1e-10)


def test_alpha_at_pi_and_two_pi():
    """alpha and its derivatives are finite at theta = pi, 2 pi and just off (both
    charts); alpha_inv has huge entries (> 1e8; sin theta ~ 1e-16 or 1e-9) but no NaN."""
    q, _, _, idx, out = _samples()
    rows = idx["q"][6:10]
    np.testing.assert_allclose(q[rows, 1], [np.pi, TWO_PI, np.pi + 1e-9, TWO_PI - 1e-9])
    for key in ("alpha", "d_alpha", "alpha_k", "d_alpha_k"):
        assert np.isfinite(out[key][rows]).all(), key
    for key in ("alpha_inv", "alpha_inv_k"):
        v = out[key][rows]
        assert not np.isnan(v).any(), key
        assert (np.abs(v).max(axis=(1, 2)) > 1e8).all(), key
        assert (np.abs(v).max(axis=(1, 2))[:2] > 1e12).all(), key


def alpha_complex_safe(x, L0):
    """The paper's alpha (eq. 5, eq. 6 at theta = 0) for (N, 3) q_i, complex-safe
    (numpy_reference's series for theta A(theta^2) and S(theta^2)): (N, 3, 3)."""
    phi, th, dl = x[:, 0], x[:, 1], x[:, 2]
    c, s, st, u, z = np.cos(phi), np.sin(phi), np.sin(th), th * th, np.zeros_like(th)
    rows = [[-c * st, -s * st, z], [-s, c, (L0 + dl) * th * npref.sinc3_u(u)], [z, z, npref.sinc_u(u)]]
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def d_alpha_at_theta_zero(phi, L):
    """d alpha / d(phi, theta, dL) at theta = 0 (3, 3, 3), differentiating eq. 5 by hand:
    d/dphi = [[0, 0, 0], [-c, -s, 0], 0], d/dtheta = [[-c, -s, 0], [0, 0, L / 6], 0],
    d/d dL = 0 (A(0) = 1/6, S'(0) theta = 0)."""
    c, s = np.cos(phi), np.sin(phi)
    d = np.zeros((3, 3, 3))
    d[1, 0, 0], d[1, 1, 0] = -c, -s
    d[0, 0, 1], d[0, 1, 1], d[1, 2, 1] = -c, -s, L / 6.0
    return d


D_ALPHA_TOL = 1e-14  # complex step is exact to round-off; measured 4.4e-16 on these rows


def test_alpha_derivatives_finite_at_straight_pose():
    """jax.jacfwd of the paper chart's alpha is finite at theta = 0 (and everywhere), equals
    the hand derivative of eq. 5 at theta = 0 exactly (three rows, 1e-15), and equals the
    complex-step Jacobian of an independent complex-safe alpha on every row (theta = 0,
    1e-12 ... 1e-2, pi, 2 pi and just off, random, and the curvature-chart rows:
    D_ALPHA_TOL absolute, entries O(1))."""
    q, _, L0, idx, out = _samples()
    d_alpha = out["d_alpha"]
    assert np.isfinite(d_alpha).all()
    rows = np.concatenate([idx["q"], idx["phys"]])
    zero = rows[q[rows, 1] == 0]
    assert len(zero) == 3
    for i in zero:
        np.testing.assert_allclose(d_alpha[i], d_alpha_at_theta_zero(q[i, 0], L0[i] + q[i, 2]), rtol=0, atol=1e-15)
    every = range(len(q))  # also the rows drawn in the curvature chart (from_curvature)
    cs = np.concatenate([npref.complex_step_jacobian(lambda x: alpha_complex_safe(x, L0[i]), q[i : i + 1]) for i in every])
    np.testing.assert_allclose(d_alpha, cs, rtol=0, atol=D_ALPHA_TOL)


# ---------------------------------------------------------------------------------------
# Curvature chart
# ---------------------------------------------------------------------------------------


def test_curvature_alpha_is_transformed_paper_alpha():
    """alpha_k = (dq/dk)^T alpha(q) for theta != 0 (1e-10), dq/dk = jacfwd(from_curvature):
    generalized forces transform as tau_k = (dq/dk)^T tau_q."""
    q, _, _, idx, out = _samples()
    rows = [i for i in idx["q"] if q[i, 1] >= 1e-8]
    assert len(rows) > 40
    expect = np.einsum("bji,bjk->bik", out["dq_dk"][rows], out["alpha"][rows])
    np.testing.assert_allclose(out["alpha_k"][rows], expect, rtol=1e-10, atol=1e-10)


def test_curvature_alpha_limit_at_zero():
    """alpha_k -> [[0, 1, 0], [-1, 0, 0], [0, 0, 1]] as k -> 0 from 7 directions
    (error <= |k|), and equals it at k = 0."""
    _, k, _, idx, out = _samples()
    rows = idx["limit"]
    a = out["alpha_k"][rows]
    err = np.abs(a - LIMIT_K0).max(axis=(1, 2))
    norm = np.hypot(k[rows, 0], k[rows, 1])
    assert (err <= norm).all(), (err, norm)
    assert (norm == 0).sum() == len(LIMIT_DIRS)
    np.testing.assert_array_equal(a[norm == 0], np.broadcast_to(LIMIT_K0, (len(LIMIT_DIRS), 3, 3)))


def test_curvature_alpha_inv():
    """alpha_inv_k is the inverse of alpha_k (1e-10, every sample with |k| <= 3, including
    k = 0 and tiny k); at k = 0 it is [[0, -1, 0], [1, 0, 0], [0, 0, 1]]."""
    _, k, _, _, out = _samples()
    rows = np.hypot(k[:, 0], k[:, 1]) <= 3.0
    a, a_inv = out["alpha_k"][rows], out["alpha_inv_k"][rows]
    eye = np.broadcast_to(np.eye(3), a.shape)
    np.testing.assert_allclose(a @ a_inv, eye, rtol=0, atol=1e-10)
    np.testing.assert_allclose(a_inv @ a, eye, rtol=0, atol=1e-10)
    at_zero = out["alpha_inv_k"][np.hypot(k[:, 0], k[:, 1]) == 0]
    assert len(at_zero) > 5
    expect = np.broadcast_to(np.linalg.inv(LIMIT_K0), at_zero.shape)
    np.testing.assert_allclose(at_zero, expect, rtol=0, atol=1e-15)


def test_curvature_alpha_continuous_and_differentiable_at_zero():
    """alpha_k and alpha_inv_k at |k| = 0, 1e-12, 1e-6 (4 directions) agree to 1e-12 and
    1e-6 relative; their jacfwd is finite (everywhere) and equals central FD at k = 0
    (h = 1e-6, 1e-8)."""
    _, _, _, idx, out = _samples()
    for key in ("alpha_k", "alpha_inv_k"):
        v = out[key][idx["cont"]].reshape(len(CONT_DIRS), len(CONT_RHO), 3, 3)
        for d in v:
            scale = np.abs(d[0]).max()
            np.testing.assert_allclose(d[1], d[0], rtol=0, atol=1e-12 * scale)
            np.testing.assert_allclose(d[2], d[0], rtol=0, atol=1e-6 * scale)
        jf = out["d_" + key]
        assert np.isfinite(jf).all()
        fd_vals = out[key][idx["fd"]].reshape(3, 2, 3, 3)
        fd = np.stack([(p - m) / (2 * FD_STEP) for p, m in fd_vals], axis=-1)
        at_k0 = jf[idx["cont"][0]]  # first "cont" row is k = (0, 0, -0.2)
        np.testing.assert_allclose(at_k0, fd, rtol=0, atol=FD_TOL)


# ---------------------------------------------------------------------------------------
# The paper's inverse is discontinuous at theta = 0; the curvature chart's is not
# ---------------------------------------------------------------------------------------


def test_paper_inverse_jumps_for_a_fixed_generalized_force():
    """tau_xyz = alpha_inv(q_i) tau for a fixed tau with tau_phi != 0: bounded at theta = 0
    (eq. 7's second branch drops tau_phi), of order tau_phi / theta at theta = 1e-12.
    Such a tau is not a physical force: tau_phi = (dk/dphi)^T tau_k vanishes like theta
    (next test)."""
    q, _, L0, idx, out = _samples()
    tau = np.array([0.5, -1.0, -3.0])
    i0, i1 = idx["phys"]
    w0, w1 = out["alpha_inv"][i0] @ tau, out["alpha_inv"][i1] @ tau
    np.testing.assert_allclose(w0, eq7(q[i0], L0[i0]) @ tau, atol=1e-15)
    assert np.isfinite(w1).all() and np.abs(w1).max() > 1e11


def test_paper_inverse_drops_the_limit_of_physical_forces():
    """A fixed curvature-chart force tau_k, seen in the paper chart as
    tau_q = (dk/dq)^T tau_k (so tau_phi = O(theta)): the paper's inverse at theta = 1e-12
    equals the curvature chart's alpha_k^-1 tau_k (continuous, 1e-10), but at theta = 0
    exactly it misses -l (cos phi, sin phi, 0), l = -sin phi tau_kx + cos phi tau_ky =
    lim tau_phi / sin theta (1e-12)."""
    _, _, _, idx, out = _samples()
    tau_k = np.array([0.7, -1.3, -2.0])
    rows = idx["phys"]  # theta = 0 and 1e-12, same phi, dL, L0
    tau_q0, tau_q1 = (out["dk_dq"][i].T @ tau_k for i in rows)
    paper0, paper1 = (out["alpha_inv"][i] @ t for i, t in zip(rows, (tau_q0, tau_q1)))
    curv0, curv1 = (out["alpha_inv_k"][i] @ tau_k for i in rows)
    assert tau_q0[0] == 0 and abs(tau_q1[0]) < 1e-11  # tau_phi vanishes with theta
    np.testing.assert_allclose(curv0, [-tau_k[1], tau_k[0], tau_k[2]], atol=1e-15)
    np.testing.assert_allclose(curv1, curv0, rtol=0, atol=1e-10)
    np.testing.assert_allclose(paper1, curv1, rtol=0, atol=1e-10)
    l = -np.sin(PHYS_PHI) * tau_k[0] + np.cos(PHYS_PHI) * tau_k[1]
    jump = -l * np.array([np.cos(PHYS_PHI), np.sin(PHYS_PHI), 0.0])
    np.testing.assert_allclose(curv0 - paper0, jump, rtol=0, atol=1e-12)
    assert np.linalg.norm(jump) > 0.5


def test_steady_state_wrench_at_the_straight_pose():
    """docs/actuation.md §1's measurement: the steady-state wrench alpha^-1 (K q + G(q)) for
    q = [0.3, th1, -0.2, 0, 1, -0.2, 0, 0, -0.2] on the paper robot. The curvature chart's
    force tau_k = K_k k + G_k(k) (pccjax.gravity_vector, chart="curvature") is smooth; the
    paper chart's is tau_q = (dk/dq)^T tau_k (the chain rule for the same energies:
    K q + G(q) with K = blockdiag(0, k_bend, k_axial)). The paper's wrench
    alpha_inv(q) tau_q jumps between th1 = 0 and 1e-12 (|tx| + |ty| + D tz of segment 1:
    1.8595 vs 1.2235); the curvature chart's alpha_k^-1 tau_k is continuous (1e-9) and
    equals the paper's on every bent segment (1e-9), but not on the straight ones."""
    if not hasattr(pccjax, "gravity_vector"):
        pytest.skip("pccjax.gravity_vector is not available yet")
    robot = pccjax.paper_robot()
    kb, ka = np.asarray(robot.bend_stiffness), np.asarray(robot.axial_stiffness)
    K_k = np.diag(np.stack([kb, kb, ka], -1).reshape(-1))
    L0 = robot.rest_length

    def wrench(th1):
        q = jnp.array([0.3, 0.0, -0.2, 0.0, 1.0, -0.2, 0.0, 0.0, -0.2]).at[1].set(th1)
        k = pccjax.to_curvature(q)
        tau_k = K_k @ k + pccjax.gravity_vector(robot, k, chart="curvature")
        tau_q = jax.jacfwd(pccjax.to_curvature)(q).T @ tau_k
        seg = lambda v, i: v[3 * i : 3 * i + 3]
        w_q = jnp.stack([pccjax.alpha_inv(seg(q, i), L0[i]) @ seg(tau_q, i) for i in range(3)])
        inv_k = lambda i: pccjax.alpha_inv(seg(k, i), L0[i], chart="curvature")
        w_k = jnp.stack([inv_k(i) @ seg(tau_k, i) for i in range(3)])
        return w_q, w_k, tau_q

    w_q, w_k, tau_q = map(np.asarray, fast_jit(jax.vmap(wrench))(jnp.array([0.0, 1e-12, 0.5])))
    # the paper chart's K q is part of tau_q
    q_half = np.array([0.3, 0.5, -0.2, 0.0, 1.0, -0.2, 0.0, 0.0, -0.2])
    G_q = tau_q[2] - np.diag(np.stack([0 * kb, kb, ka], -1).reshape(-1)) @ q_half
    assert G_q[1] < 0 and G_q[4] < 0  # gravity pulls the bent segments further down
    np.testing.assert_allclose(w_k[1], w_k[0], rtol=0, atol=1e-9)  # continuous
    # paper = curvature on the bent segments (segment 3 is straight throughout, segment 1
    # at th1 = 0), and the paper's inverse differs on the straight ones
    np.testing.assert_allclose(w_q[1:, :2], w_k[1:, :2], rtol=0, atol=1e-9)
    np.testing.assert_allclose(w_q[0, 1], w_k[0, 1], rtol=0, atol=1e-9)
    assert np.abs(w_q[0, 0] - w_k[0, 0]).max() > 0.1
    assert np.abs(w_q[2, 2] - w_k[2, 2]).max() > 0.05  # straight segment 3, th1 = 0.5
    violation = lambda w: np.abs(w[0]) + np.abs(w[1]) + 0.2 * w[2]
    np.testing.assert_allclose(violation(w_q[0, 0]), 1.8595, atol=1e-4)  # paper inverse, th1 = 0
    np.testing.assert_allclose(violation(w_q[1, 0]), 1.2235, atol=1e-4)  # th1 = 1e-12
    np.testing.assert_allclose(violation(w_k[0, 0]), 1.2235, atol=1e-4)  # curvature chart, k = 0


# ---------------------------------------------------------------------------------------
# The actuation matrix
# ---------------------------------------------------------------------------------------

ROBOT3 = pccjax.make_robot(3, rest_length=[0.7, 1.3, 0.9], delta=[0.1, 0.3, 0.15])
# Chamber j's attachment point in the tip cross-section of its segment, in the tip frame
# (Delta units): with the paper's M and torques the labels are mirrored (docs/actuation.md §1).
CHAMBERS = np.array([[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 1.0, 0.0]])


def chamber_power(robot, x, xd, chart):
    """(4n,) velocity of each chamber's attachment point along the tip axis, relative to
    the segment's base frame: the power per unit chamber force of forces f_j applied at
    the tip cap along the tip's z-axis (reaction at the segment base)."""
    out = []
    for i in range(robot.n_segments):
        xi, xdi = x[3 * i : 3 * i + 3], xd[3 * i : 3 * i + 3]
        f = lambda y: pccjax.segment_transform(y, robot.rest_length[i], chart=chart)
        T, Td = jax.jvp(f, (xi,), (xdi,))
        c = robot.delta[i] * jnp.asarray(CHAMBERS)  # (4, 3)
        point_vel = Td[:3, 3][None, :] + c @ Td[:3, :3].T  # d/dt (t + R c_j)
        out.append(point_vel @ T[:3, 2])
    return jnp.concatenate(out)


@functools.lru_cache(maxsize=None)
def _actuation_samples():
    """For 6 configurations of ROBOT3 (straight, with theta = 0 / 1e-8 / pi segments,
    random) and random velocities: g and the blocks alpha_i M_i in both charts; in the
    paper chart also the chamber power and its reverse-mode Jacobian wrt the velocity."""
    rng = np.random.default_rng(103)
    robot = ROBOT3
    q = rng.uniform(0.0, TWO_PI, (6, 9))
    q[:, 2::3] = rng.uniform(-0.5, 0.0, (6, 3))
    q[0, 1::3] = 0.0
    q[1, 1::3] = [0.0, 1e-8, np.pi]
    xd = rng.normal(size=(6, 9))

    def one(x, xd, chart):
        blocks = jnp.stack(
            [
                pccjax.alpha(x[3 * i : 3 * i + 3], robot.rest_length[i], chart=chart)
                @ pccjax.chamber_matrix(robot.delta[i])
                for i in range(3)
            ]
        )
        return pccjax.actuation_matrix(robot, x, chart=chart), blocks

    @fast_jit
    @jax.vmap
    def run(x, xd):
        power, pullback = jax.vjp(lambda v: chamber_power(robot, x, v, "paper"), xd)
        d_power = jax.vmap(pullback)(jnp.eye(power.shape[0], dtype=power.dtype))[0]  # jacrev
        return {
            "paper": one(x, xd, "paper") + (power, d_power),
            "curvature": one(pccjax.to_curvature(x), xd, "curvature"),
        }

    return xd, {c: tuple(map(np.asarray, v)) for c, v in run(q, xd).items()}


@pytest.mark.parametrize("chart", CHARTS)
def test_actuation_matrix_is_block_diagonal(chart):
    """g (3n, 4n) = blockdiag(alpha_i M_i) on a 3-segment robot with different L0 and
    Delta, including theta = 0 (k = 0) and pi."""
    _, out = _actuation_samples()
    g, blocks = out[chart][:2]
    assert g.shape == (6, 9, 12)
    for b in range(6):
        for i in range(3):
            for j in range(3):
                blk = g[b, 3 * i : 3 * i + 3, 4 * j : 4 * j + 4]
                if i == j:
                    np.testing.assert_allclose(blk, blocks[b, i], rtol=0, atol=1e-15)
                else:
                    np.testing.assert_array_equal(blk, 0.0)


def test_actuation_matrix_is_virtual_work():
    """g(q)^T qd = the chamber-wise power (chamber forces applied at the tip cap along the
    tip axis, mirrored labels), 1e-12; and g^T = the reverse-mode Jacobian (jax.vjp
    rows, as jax.jacrev) of that power wrt qd. (Paper chart; the curvature chart's alpha_k
    is checked against the same body Jacobian above.)"""
    xd, out = _actuation_samples()
    g, _, power, d_power = out["paper"]
    np.testing.assert_allclose(np.einsum("bij,bi->bj", g, xd), power, rtol=0, atol=1e-12)
    np.testing.assert_allclose(d_power, np.swapaxes(g, -1, -2), rtol=0, atol=1e-12)


# ---------------------------------------------------------------------------------------
# jit / vmap; validation
# ---------------------------------------------------------------------------------------


def test_jit_and_vmap():
    """alpha, alpha_inv (both charts) and actuation_matrix run under jit(vmap) (the
    sample tables above); shapes; and jit of a single sample equals its batched row."""
    q, k, L0, idx, out = _samples()
    n = len(q)
    for key in ("alpha", "alpha_inv", "alpha_k", "alpha_inv_k"):
        assert out[key].shape == (n, 3, 3)
    _, acts = _actuation_samples()
    assert acts["curvature"][0].shape == (6, 9, 12)

    @jax.jit
    def single(x, y, l):
        return (
            pccjax.alpha(x, l),
            pccjax.alpha_inv(x, l),
            pccjax.alpha(y, l, chart="curvature"),
            pccjax.alpha_inv(y, l, chart="curvature"),
        )

    i = idx["q"][-1]
    for a, key in zip(single(q[i], k[i], L0[i]), ("alpha", "alpha_inv", "alpha_k", "alpha_inv_k")):
        np.testing.assert_allclose(a, out[key][i], rtol=1e-14, atol=1e-14, err_msg=key)


def test_bad_inputs_raise():
    for f in (pccjax.alpha, pccjax.alpha_inv):
        for bad in (jnp.zeros(4), jnp.zeros(2), jnp.zeros((1, 3))):
            with pytest.raises(ValueError, match="q_i"):
                f(bad, 1.0)
        with pytest.raises(ValueError, match="chart"):
            f(jnp.zeros(3), 1.0, chart="foo")
    robot = pccjax.paper_robot()
    for bad in (jnp.zeros(8), jnp.zeros((2, 9))):
        with pytest.raises(ValueError, match="q"):
            pccjax.actuation_matrix(robot, bad)
    with pytest.raises(ValueError, match="chart"):
        pccjax.actuation_matrix(robot, jnp.zeros(9), chart="foo")
