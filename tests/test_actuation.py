"""Actuation map tau = g(q) f = alpha(q) M f (paper Sec. IV-A/B, eq. 3-8; design.md 5).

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
    """The paper's generalized inverse (eq. 7, as cleaned up in design.md 5), NumPy."""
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


def random_segments(rng, size, theta):
    """(size, 3) paper-chart q_i with the given thetas (array of size), L0 (size,)."""
    phi = rng.uniform(0.0, TWO_PI, size)
    dl = rng.uniform(-0.5, 0.0, size)
    return np.stack([phi, theta, dl], -1), rng.uniform(0.5, 1.5, size)


def special_thetas(rng, size):
    th = rng.uniform(0.0, TWO_PI, size)
    th[:6] = [0.0, 0.0, 1e-12, 1e-8, 1e-4, np.pi]
    return th


# ---------------------------------------------------------------------------------------
# M and alpha
# ---------------------------------------------------------------------------------------


def test_chamber_matrix_is_eq4():
    for d in (0.2, 0.37):
        expect = np.array([[0, 0, d, -d], [-d, d, 0, 0], [1, 1, 1, 1]], dtype=float)
        np.testing.assert_array_equal(pccjax.chamber_matrix(d), expect)
        np.testing.assert_array_equal(jax.jit(pccjax.chamber_matrix)(d), expect)
    assert jax.vmap(pccjax.chamber_matrix)(jnp.array([0.1, 0.2, 0.3])).shape == (3, 3, 4)
    # the null space of design.md 6
    np.testing.assert_allclose(pccjax.chamber_matrix(0.2) @ np.array([1, 1, -1, -1]), 0, atol=0)


@functools.lru_cache(maxsize=None)
def _alpha_samples():
    """alpha, alpha_inv and body-Jacobian rows in both charts for 48 segments."""
    rng = np.random.default_rng(101)
    q, L0 = random_segments(rng, 48, special_thetas(rng, 48))
    k = np.asarray(pccjax.to_curvature(q))
    assert not k[0, :2].any()

    @fast_jit
    @jax.vmap
    def run(qi, ki, l):
        dq_dk = jax.jacfwd(pccjax.from_curvature)(ki)
        return {
            "alpha": pccjax.alpha(qi, l),
            "alpha_inv": pccjax.alpha_inv(qi, l),
            "body": body_jacobian_rows(qi, l, "paper"),
            "alpha_k": pccjax.alpha(ki, l, chart="curvature"),
            "alpha_inv_k": pccjax.alpha_inv(ki, l, chart="curvature"),
            "body_k": body_jacobian_rows(ki, l, "curvature"),
            "dq_dk": dq_dk,
        }

    out = {key: np.asarray(v) for key, v in run(q, k, L0).items()}
    return q, k, L0, out


def test_alpha_closed_form_eq5_eq6():
    """alpha = eq. 5 for theta != 0 (1e-12 relative to its scale; theta >= 1e-4 so that
    NumPy's cancelling (theta - sin theta) is accurate), eq. 6 at theta = 0 exactly."""
    q, _, L0, out = _alpha_samples()
    for i in range(len(q)):
        if q[i, 1] == 0:
            phi = q[i, 0]
            eq6 = np.array([[0, 0, 0], [-np.sin(phi), np.cos(phi), 0], [0, 0, 1]])
            np.testing.assert_array_equal(out["alpha"][i], eq6)
        elif q[i, 1] >= 1e-4:
            np.testing.assert_allclose(out["alpha"][i], eq5(q[i], L0[i]), rtol=0, atol=1e-12)


@pytest.mark.parametrize("chart", CHARTS)
def test_alpha_is_transposed_body_jacobian(chart):
    """alpha = (rows omega_x, omega_y, v_z of the tip body Jacobian)^T with the two torque
    columns negated (design.md 5), 1e-12, at theta = 0, 1e-12, 1e-8, 1e-4, pi and random;
    in the curvature chart (Jacobian wrt k) including k = 0 exactly."""
    _, _, _, out = _alpha_samples()
    a, body = (out["alpha"], out["body"]) if chart == "paper" else (out["alpha_k"], out["body_k"])
    np.testing.assert_allclose(a, np.swapaxes(body, -1, -2) * SIGN, rtol=0, atol=1e-12)


def test_alpha_inv_paper_eq7_eq8():
    """The paper's inverse: eq. 7 (1e-10 relative), alpha alpha_inv = alpha_inv alpha = I
    for theta != 0 (1e-10; theta >= 1e-4 and away from pi so that the product is well
    conditioned), diag(0, 1, 1) at theta = 0 exactly (eq. 8), with eq. 7's second branch."""
    rng = np.random.default_rng(102)
    th = np.concatenate([[0.0, 0.0, 1e-4, 1e-2], rng.uniform(0.05, 3.0, 20), rng.uniform(3.3, 6.0, 20)])
    q, L0 = random_segments(rng, th.size, th)

    @fast_jit
    @jax.vmap
    def run(qi, l):
        return pccjax.alpha(qi, l), pccjax.alpha_inv(qi, l)

    a, a_inv = map(np.asarray, run(q, L0))
    for i in range(th.size):
        np.testing.assert_allclose(a_inv[i], eq7(q[i], L0[i]), rtol=1e-10, atol=1e-12)
        if th[i] == 0:
            np.testing.assert_allclose(a[i] @ a_inv[i], np.diag([0.0, 1.0, 1.0]), rtol=0, atol=1e-15)
        else:
            np.testing.assert_allclose(a[i] @ a_inv[i], np.eye(3), rtol=0, atol=1e-10)
            np.testing.assert_allclose(a_inv[i] @ a[i], np.eye(3), rtol=0, atol=1e-10)


# ---------------------------------------------------------------------------------------
# Curvature chart
# ---------------------------------------------------------------------------------------


def test_curvature_alpha_is_transformed_paper_alpha():
    """alpha_k = (dq/dk)^T alpha(q) for theta != 0 (1e-10), dq/dk = jacfwd(from_curvature):
    generalized forces transform as tau_k = (dq/dk)^T tau_q."""
    q, _, _, out = _alpha_samples()
    for i in np.flatnonzero(q[:, 1] >= 1e-8):
        expect = out["dq_dk"][i].T @ out["alpha"][i]
        np.testing.assert_allclose(out["alpha_k"][i], expect, rtol=1e-10, atol=1e-10)


def test_curvature_alpha_limit_at_zero():
    """alpha_k -> [[0, 1, 0], [-1, 0, 0], [0, 0, 1]] as k -> 0 from every direction
    (error <= |k|), and equals it at k = 0."""
    phis = np.linspace(0.0, TWO_PI, 7)
    rho = np.array([1e-2, 1e-4, 1e-8, 1e-12, 0.0])
    P, Rr = np.meshgrid(phis, rho, indexing="ij")
    k = np.stack([Rr * np.cos(P), Rr * np.sin(P), np.full_like(P, -0.3)], -1).reshape(-1, 3)
    a = np.asarray(jax.vmap(lambda x: pccjax.alpha(x, 1.2, chart="curvature"))(k))
    err = np.abs(a - LIMIT_K0).max(axis=(1, 2))
    norm = np.hypot(k[:, 0], k[:, 1])
    assert (err <= norm).all(), (err, norm)
    np.testing.assert_array_equal(a[norm == 0], np.broadcast_to(LIMIT_K0, (7, 3, 3)))


def test_curvature_alpha_inv():
    """alpha_inv_k is the inverse of alpha_k (1e-10, |k| <= 3 including 0 and tiny);
    continuous at 0 (values at |k| = 0, 1e-12, 1e-6 agree to 1e-6 relative); its
    derivatives (and alpha_k's) are finite at k = 0 and equal central FD (1e-8)."""
    q, k, _, out = _alpha_samples()
    good = np.hypot(k[:, 0], k[:, 1]) <= 3.0
    for a, a_inv in zip(out["alpha_k"][good], out["alpha_inv_k"][good]):
        np.testing.assert_allclose(a @ a_inv, np.eye(3), rtol=0, atol=1e-10)
        np.testing.assert_allclose(a_inv @ a, np.eye(3), rtol=0, atol=1e-10)
    np.testing.assert_allclose(out["alpha_inv_k"][0], np.linalg.inv(LIMIT_K0), atol=1e-15)

    f = lambda x: jnp.concatenate(
        [pccjax.alpha(x, 0.9, chart="curvature").ravel(), pccjax.alpha_inv(x, 0.9, chart="curvature").ravel()]
    )
    dirs = np.array([[1.0, 0.0], [0.0, 1.0], [0.6, -0.8], [-0.28, -0.96]])
    pts = np.array([[rho * d[0], rho * d[1], -0.2] for d in dirs for rho in (0.0, 1e-12, 1e-6)])

    @fast_jit
    @jax.vmap
    def run(x):
        return f(x), jax.jacfwd(f)(x), jax.jacrev(f)(x)

    vals, jf, jr = map(np.asarray, run(pts))
    vals = vals.reshape(4, 3, -1)
    for v in vals:
        scale = np.abs(v[0]).max()
        np.testing.assert_allclose(v[1], v[0], rtol=0, atol=1e-12 * scale)
        np.testing.assert_allclose(v[2], v[0], rtol=0, atol=1e-6 * scale)
    x0 = jnp.asarray(pts[0])
    jd = np.stack([(f(x0 + FD_STEP * e) - f(x0 - FD_STEP * e)) / (2 * FD_STEP) for e in np.eye(3)], -1)
    assert np.isfinite(jf).all() and np.isfinite(jr).all()
    np.testing.assert_allclose(jf, jr, rtol=0, atol=1e-12)
    np.testing.assert_allclose(jf[0], jd, rtol=0, atol=FD_TOL)


# ---------------------------------------------------------------------------------------
# The paper's inverse is discontinuous at theta = 0; the curvature chart's is not
# ---------------------------------------------------------------------------------------


def test_paper_inverse_jumps_for_a_fixed_generalized_force():
    """tau_xyz = alpha_inv(q_i) tau for a fixed tau with tau_phi != 0: bounded at theta = 0
    (eq. 7's second branch drops tau_phi), of order tau_phi / theta at theta = 1e-12.
    Such a tau is not a physical force: tau_phi = (dk/dphi)^T tau_k vanishes like theta."""
    tau = jnp.array([0.5, -1.0, -3.0])
    q0, q1 = jnp.array([1.1, 0.0, -0.2]), jnp.array([1.1, 1e-12, -0.2])
    w0, w1 = pccjax.alpha_inv(q0, 1.0) @ tau, pccjax.alpha_inv(q1, 1.0) @ tau
    np.testing.assert_allclose(w0, eq7(np.asarray(q0), 1.0) @ np.asarray(tau), atol=1e-15)
    assert np.isfinite(w1).all() and np.abs(w1).max() > 1e11


def test_paper_inverse_drops_the_limit_of_physical_forces():
    """A fixed curvature-chart force tau_k, seen in the paper chart as
    tau_q = (dk/dq)^T tau_k (so tau_phi = O(theta)): the paper's inverse at theta = 1e-12
    equals the curvature chart's alpha_k^-1 tau_k (continuous, 1e-10), but at theta = 0
    exactly it misses -l (cos phi, sin phi, 0), l = -sin phi tau_kx + cos phi tau_ky =
    lim tau_phi / sin theta (1e-12)."""
    tau_k = jnp.array([0.7, -1.3, -2.0])
    phi, dl, L0 = 1.1, -0.2, 1.0

    def wrenches(theta):
        q_i = jnp.array([phi, theta, dl])
        k_i = pccjax.to_curvature(q_i)
        tau_q = jax.jacfwd(pccjax.to_curvature)(q_i).T @ tau_k
        return (
            pccjax.alpha_inv(q_i, L0) @ tau_q,
            pccjax.alpha_inv(k_i, L0, chart="curvature") @ tau_k,
            tau_q,
        )

    paper0, curv0, tau_q0 = wrenches(0.0)
    paper1, curv1, tau_q1 = wrenches(1e-12)
    assert tau_q0[0] == 0 and abs(tau_q1[0]) < 1e-11  # tau_phi vanishes with theta
    np.testing.assert_allclose(curv0, [-tau_k[1], tau_k[0], tau_k[2]], atol=1e-15)
    np.testing.assert_allclose(curv1, curv0, rtol=0, atol=1e-10)
    np.testing.assert_allclose(paper1, curv1, rtol=0, atol=1e-10)
    l = -np.sin(phi) * tau_k[0] + np.cos(phi) * tau_k[1]
    jump = -l * np.array([np.cos(phi), np.sin(phi), 0.0])
    np.testing.assert_allclose(curv0 - paper0, jump, rtol=0, atol=1e-12)
    assert np.linalg.norm(jump) > 0.5


def test_steady_state_wrench_at_the_straight_pose():
    """design.md 5's measurement: the steady-state wrench alpha^-1 (K q + G(q)) for
    q = [0.3, th1, -0.2, 0, 1, -0.2, 0, 0, -0.2] on the paper robot. The paper chart's
    wrench jumps between th1 = 0 and 1e-12 (|tx| + |ty| + D tz of segment 1: 1.8595 vs
    1.2235); the curvature chart's (K_k k + G_k(k), alpha_k^-1) is continuous and equals
    the paper chart's at 1e-12 (1e-9). Forces transform as tau_k = (dq/dk)^T tau_q (1e-10)."""
    if not hasattr(pccjax, "gravity_vector"):
        pytest.skip("pccjax.gravity_vector is not available yet")
    robot = pccjax.paper_robot()
    kb, ka = np.asarray(robot.bend_stiffness), np.asarray(robot.axial_stiffness)
    K_q = np.diag(np.stack([0 * kb, kb, ka], -1).reshape(-1))
    K_k = np.diag(np.stack([kb, kb, ka], -1).reshape(-1))
    L0 = robot.rest_length

    def wrench(th1):
        q = jnp.array([0.3, 0.0, -0.2, 0.0, 1.0, -0.2, 0.0, 0.0, -0.2]).at[1].set(th1)
        k = pccjax.to_curvature(q)
        tau_q = K_q @ q + pccjax.gravity_vector(robot, q)
        tau_k = K_k @ k + pccjax.gravity_vector(robot, k, chart="curvature")
        dq_dk = jax.jacfwd(pccjax.from_curvature)(k)
        w_q = jnp.stack([pccjax.alpha_inv(q[3 * i : 3 * i + 3], L0[i]) @ tau_q[3 * i : 3 * i + 3] for i in range(3)])
        w_k = jnp.stack(
            [pccjax.alpha_inv(k[3 * i : 3 * i + 3], L0[i], chart="curvature") @ tau_k[3 * i : 3 * i + 3] for i in range(3)]
        )
        return w_q, w_k, tau_k, dq_dk.T @ tau_q

    w_q, w_k, tau_k, tau_k_from_q = map(np.asarray, fast_jit(jax.vmap(wrench))(jnp.array([0.0, 1e-12, 0.5])))
    np.testing.assert_allclose(tau_k_from_q[2], tau_k[2], rtol=0, atol=1e-10)
    np.testing.assert_allclose(w_k[1], w_k[0], rtol=0, atol=1e-9)  # continuous
    np.testing.assert_allclose(w_q[1], w_k[1], rtol=0, atol=1e-9)  # paper = curvature, theta != 0
    np.testing.assert_allclose(w_q[2], w_k[2], rtol=0, atol=1e-9)
    np.testing.assert_allclose(w_q[0, 1:], w_k[0, 1:], rtol=0, atol=1e-9)  # straight segment only
    violation = lambda w: np.abs(w[0]) + np.abs(w[1]) + 0.2 * w[2]
    np.testing.assert_allclose(violation(w_q[0, 0]), 1.8595, atol=1e-4)  # paper inverse, th1 = 0
    np.testing.assert_allclose(violation(w_q[1, 0]), 1.2235, atol=1e-4)  # th1 = 1e-12
    np.testing.assert_allclose(violation(w_k[0, 0]), 1.2235, atol=1e-4)  # curvature chart, k = 0


# ---------------------------------------------------------------------------------------
# The actuation matrix
# ---------------------------------------------------------------------------------------

ROBOT4 = pccjax.make_robot(4, rest_length=[0.7, 1.3, 0.9, 1.6], delta=[0.1, 0.2, 0.3, 0.15])
# Chamber j's attachment point in the tip cross-section of its segment, in the tip frame
# (Delta units): with the paper's M and torques the labels are mirrored (design.md 5).
CHAMBERS = np.array([[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 1.0, 0.0]])


def chamber_power(robot, x, xd, chart):
    """(4n,) velocity of each chamber's attachment point along the tip axis, relative to
    the segment's base frame: the power per unit chamber force of forces f_j applied at
    the tip cap along the tip's z-axis (reaction at the segment base)."""
    n = robot.n_segments
    out = []
    for i in range(n):
        xi, xdi = x[3 * i : 3 * i + 3], xd[3 * i : 3 * i + 3]
        f = lambda y: pccjax.segment_transform(y, robot.rest_length[i], chart=chart)
        T, Td = jax.jvp(f, (xi,), (xdi,))
        c = robot.delta[i] * jnp.asarray(CHAMBERS)  # (4, 3)
        point_vel = Td[:3, 3][None, :] + c @ Td[:3, :3].T  # d/dt (t + R c_j)
        out.append(point_vel @ T[:3, 2])
    return jnp.concatenate(out)


@functools.lru_cache(maxsize=None)
def _actuation_samples(chart):
    rng = np.random.default_rng(103)
    q = rng.uniform(0.0, TWO_PI, (6, 12))
    q[:, 2::3] = rng.uniform(-0.5, 0.0, (6, 4))
    q[0, 1::3] = 0.0
    q[1, 1::3] = [0.0, 1e-8, 2.0, np.pi]
    x = q if chart == "paper" else np.asarray(pccjax.to_curvature(q))
    xd = rng.normal(size=(6, 12))
    robot = ROBOT4

    @fast_jit
    @jax.vmap
    def run(x, xd):
        blocks = jnp.stack(
            [
                pccjax.alpha(x[3 * i : 3 * i + 3], robot.rest_length[i], chart=chart)
                @ pccjax.chamber_matrix(robot.delta[i])
                for i in range(4)
            ]
        )
        power = lambda v: chamber_power(robot, x, v, chart)
        return pccjax.actuation_matrix(robot, x, chart=chart), blocks, power(xd), jax.jacrev(power)(xd)

    return x, xd, tuple(map(np.asarray, run(x, xd)))


@pytest.mark.parametrize("chart", CHARTS)
def test_actuation_matrix_is_block_diagonal(chart):
    """g (3n, 4n) = blockdiag(alpha_i M_i) on a 4-segment robot with different L0 and
    Delta, including theta = 0 (k = 0) and pi."""
    _, _, (g, blocks, _, _) = _actuation_samples(chart)
    assert g.shape == (6, 12, 16)
    for b in range(6):
        for i in range(4):
            for j in range(4):
                blk = g[b, 3 * i : 3 * i + 3, 4 * j : 4 * j + 4]
                if i == j:
                    np.testing.assert_allclose(blk, blocks[b, i], rtol=0, atol=1e-15)
                else:
                    np.testing.assert_array_equal(blk, 0.0)


@pytest.mark.parametrize("chart", CHARTS)
def test_actuation_matrix_is_virtual_work(chart):
    """g(q)^T qd = the chamber-wise power (chamber forces applied at the tip cap along the
    tip axis, mirrored labels), 1e-12; and g^T = jax.jacrev of that power wrt qd."""
    _, xd, (g, _, power, dpower) = _actuation_samples(chart)
    np.testing.assert_allclose(np.einsum("bij,bi->bj", g, xd), power, rtol=0, atol=1e-12)
    np.testing.assert_allclose(dpower, np.swapaxes(g, -1, -2), rtol=0, atol=1e-12)


# ---------------------------------------------------------------------------------------
# theta = pi, 2 pi; jit / vmap; validation
# ---------------------------------------------------------------------------------------


def test_alpha_at_pi_and_two_pi():
    """alpha and its derivatives are finite at theta = pi, 2 pi (both charts); alpha_inv
    has huge entries (> 1e12, sin theta ~ 1e-16) but no NaN; same for theta just off."""
    thetas = np.array([np.pi, TWO_PI, np.pi + 1e-9, TWO_PI - 1e-9])
    q = np.stack([np.full(4, 0.8), thetas, np.full(4, -0.1)], -1)
    q = np.concatenate([q, q * np.array([0.0, 1.0, 1.0])])  # phi = 0 too
    k = np.asarray(pccjax.to_curvature(q))

    @fast_jit
    @jax.vmap
    def run(qi, ki):
        a = lambda x: pccjax.alpha(x, 1.0)
        ak = lambda x: pccjax.alpha(x, 1.0, chart="curvature")
        return (
            a(qi), jax.jacfwd(a)(qi), pccjax.alpha_inv(qi, 1.0),
            ak(ki), jax.jacfwd(ak)(ki), pccjax.alpha_inv(ki, 1.0, chart="curvature"),
        )  # fmt: skip

    a, da, a_inv, ak, dak, ak_inv = map(np.asarray, run(q, k))
    for v in (a, da, ak, dak):
        assert np.isfinite(v).all()
    for v in (a_inv, ak_inv):
        assert not np.isnan(v).any()
        assert (np.abs(v).max(axis=(1, 2))[[0, 1, 4, 5]] > 1e12).all()


def test_jit_and_vmap():
    q = jnp.asarray(np.random.default_rng(104).uniform(0.1, 3.0, (5, 3)))
    L0 = jnp.linspace(0.5, 1.5, 5)
    for f in (pccjax.alpha, pccjax.alpha_inv):
        for chart in CHARTS:
            g = lambda x, l: f(x, l, chart=chart)
            batched = jax.jit(jax.vmap(g))(q, L0)
            assert batched.shape == (5, 3, 3)
            np.testing.assert_allclose(batched, np.stack([g(*a) for a in zip(q, L0)]), atol=1e-14)
    robot = pccjax.paper_robot()
    qs = jnp.asarray(np.random.default_rng(105).uniform(0.0, 3.0, (4, 9)))
    for chart in CHARTS:
        g = jax.jit(jax.vmap(lambda x: pccjax.actuation_matrix(robot, x, chart=chart)))(qs)
        assert g.shape == (4, 9, 12)
        np.testing.assert_allclose(g[2], pccjax.actuation_matrix(robot, qs[2], chart=chart), atol=1e-14)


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
