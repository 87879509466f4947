"""Dynamics (eq. 1) against independent references: finite differences,
Christoffel symbols of B, the Euler-Lagrange equations of the energies."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import numpy_reference as npref
import pccjax as p
from pccjax._src.model.segment import arc_centroid
from pccjax._src.model.kinematics import as_curvature, base_frames, points_on_segments

ROBOTS = {
    "paper": p.paper_robot(bend_damping=0.05, axial_damping=0.3),
    "four": p.make_robot(
        4,
        rest_length=[0.5, 0.8, 0.3, 0.6],
        mass=[0.3, 0.2, 0.5, 0.1],
        bend_stiffness=[0.2, 0.1, 0.3, 0.05],
        axial_stiffness=[50.0, 80.0, 120.0, 60.0],
        bend_damping=[0.01, 0.02, 0.0, 0.05],
        axial_damping=[0.1, 0.0, 0.2, 0.3],
        lower=(0.0, 0.0, -0.2),
        quad_order=7,
    ),
    # non-uniform like "four", cheap enough to compile for the default tier
    "two": p.make_robot(
        2,
        rest_length=[0.7, 0.4],
        mass=[0.25, 0.6],
        bend_stiffness=[0.15, 0.08],
        axial_stiffness=[90.0, 40.0],
        bend_damping=[0.03, 0.0],
        axial_damping=[0.0, 0.25],
        lower=(0.0, 0.0, -0.2),
        quad_order=6,
    ),
    # one segment with damping on both coordinates: the implicit derivatives' default case
    "one": p.make_robot(1, rest_length=0.6, mass=0.35, bend_stiffness=0.12, axial_stiffness=70.0, bend_damping=0.02,
                        axial_damping=0.15, lower=(0.0, 0.0, -0.2), quad_order=6),
}


# (robot, chart) pairs for the expensive tests (compiling derivatives of B dominates the
# run time): in the default tier the paper robot in the curvature chart and the
# non-uniform two-segment robot in the paper chart; in the slow tier the paper robot in
# the paper chart and the four-segment robot (15 s and 10 s a test at XLA level 0)
CASES = [
    pytest.param("paper", "paper", marks=pytest.mark.slow),
    ("paper", "curvature"),
    pytest.param("two", "paper", marks=pytest.mark.slow),  # 21 s (tier time)
    pytest.param("four", "paper", marks=pytest.mark.slow),
]


def random_states(robot, count, seed, zero_segment=None):
    rng = np.random.default_rng(seed)
    q = rng.uniform(np.asarray(robot.lower), np.asarray(robot.upper), (count, robot.lower.shape[0]))
    q[:, 1::3] = rng.uniform(0.1, 2.5, (count, robot.n_segments))  # away from theta = pi
    if zero_segment is not None:
        q[:, 3 * zero_segment + 1] = 0.0
    qd = rng.normal(size=q.shape)
    qdd = rng.normal(size=q.shape)
    return jnp.asarray(q), jnp.asarray(qd), jnp.asarray(qdd)


def gravity_potential(robot, q, chart="paper"):
    kinetic, potential = p.energy(robot, q, jnp.zeros_like(q), chart=chart)
    qs = q.reshape(-1, 3)
    th2 = qs[:, 1] ** 2 if chart == "paper" else qs[:, 0] ** 2 + qs[:, 1] ** 2
    elastic = 0.5 * jnp.sum(robot.bend_stiffness * th2 + robot.axial_stiffness * qs[:, 2] ** 2)
    return potential - elastic


@pytest.mark.parametrize("name,chart", CASES)
def test_gravity_is_gradient_of_potential_by_finite_differences(name, chart):
    robot = ROBOTS[name]
    q, _, _ = random_states(robot, 5, 0)
    if chart == "curvature":
        q = jax.vmap(p.to_curvature)(q)
    h = 1e-6
    U = jax.jit(jax.vmap(lambda x: gravity_potential(robot, x, chart)))
    eye = jnp.eye(q.shape[1])
    for x in q:
        G = p.gravity_vector(robot, x, chart=chart)
        fd = (U(x[None, :] + h * eye) - U(x[None, :] - h * eye)) / (2 * h)
        # central differences: truncation ~h^2 |U'''| and round-off ~eps |U| / h, both < 1e-8
        np.testing.assert_allclose(G, fd, rtol=0, atol=1e-8 * (1 + np.abs(fd).max()))


@pytest.mark.parametrize("name", ROBOTS)
def test_mass_matrix_symmetric_psd_and_pd_off_straight(name):
    robot = ROBOTS[name]
    q, _, _ = random_states(robot, 50, 1)
    B = jax.vmap(lambda x: p.mass_matrix(robot, x))(q)
    np.testing.assert_allclose(B, jnp.swapaxes(B, 1, 2), atol=1e-14)
    eig = np.linalg.eigvalsh(B)
    assert (eig > 1e-8).all(), eig.min()  # positive definite for theta_i != 0
    # at theta = 0 in the paper chart: positive semi-definite with a zero phi row/column
    q0 = q.at[:, 1].set(0.0)
    B0 = jax.vmap(lambda x: p.mass_matrix(robot, x))(q0)
    eig0 = np.linalg.eigvalsh(B0)
    assert (eig0 > -1e-14).all()
    np.testing.assert_array_equal(B0[:, 0, :], 0.0)


@pytest.mark.parametrize("name", ROBOTS)
def test_mass_matrix_pd_everywhere_in_curvature_chart(name):
    robot = ROBOTS[name]
    q, _, _ = random_states(robot, 20, 2)
    k = jax.vmap(p.to_curvature)(q)
    k = jnp.concatenate([k, k.at[:, 0:2].set(0.0), jnp.zeros_like(k[:1]).at[:, 2::3].set(-0.1)])
    eig = np.linalg.eigvalsh(jax.vmap(lambda x: p.mass_matrix(robot, x, chart="curvature"))(k))
    assert (eig > 1e-6).all(), eig.min()


@pytest.mark.parametrize("name,chart", CASES)
def test_coriolis_christoffel_and_skew_symmetry(name, chart):
    robot = ROBOTS[name]
    q, qd, _ = random_states(robot, 5, 3)
    if chart == "curvature":
        q = jax.vmap(p.to_curvature)(q)
    Bfn = lambda x: p.mass_matrix(robot, x, chart=chart)

    @jax.jit
    def reference(x, v):
        dB = jax.jacfwd(Bfn)(x)  # dB[i, j, k] = dB_ij / dq_k
        Cref = 0.5 * (
            jnp.einsum("ijk,k->ij", dB, v)
            + jnp.einsum("ikj,k->ij", dB, v)
            - jnp.einsum("jki,k->ij", dB, v)
        )
        return Cref, jax.jvp(Bfn, (x,), (v,))[1]

    coriolis = jax.jit(lambda x, v: p.coriolis_matrix(robot, x, v, chart=chart))
    for x, v in zip(q, qd):
        C = coriolis(x, v)
        Cref, Bdot = reference(x, v)
        np.testing.assert_allclose(C, Cref, rtol=0, atol=1e-10 * np.abs(Cref).max())
        N = Bdot - 2 * C
        np.testing.assert_allclose(N + N.T, 0.0, atol=1e-10)


def lagrangian_residual(robot, q, qd, qdd, tau, chart):
    """d/dt dL/dqd - dL/dq + D qd - tau, with L = T - U from `energy` (independent of B, C, G)."""

    def lag(x, xd):
        kinetic, potential = p.energy(robot, x, xd, chart=chart)
        return kinetic - potential

    dl_dqd = lambda x, xd: jax.grad(lag, 1)(x, xd)
    ddt = jax.jvp(dl_dqd, (q, qd), (qd, qdd))[1]
    return ddt - jax.grad(lag, 0)(q, qd) + p.damping_matrix(robot, q, chart=chart) @ qd - tau


@pytest.mark.parametrize("name,chart", CASES)
def test_forward_dynamics_satisfies_euler_lagrange(name, chart):
    robot = ROBOTS[name]
    q, qd, tau = random_states(robot, 20, 4)
    if chart == "curvature":
        q = jax.vmap(p.to_curvature)(q)
    qdd = jax.jit(jax.vmap(lambda a, b, c: p.forward_dynamics(robot, a, b, c, chart=chart)))(q, qd, tau)
    res = jax.jit(jax.vmap(lambda a, b, c, d: lagrangian_residual(robot, a, b, c, d, chart)))(q, qd, qdd, tau)
    assert np.abs(res).max() < 1e-9, np.abs(res).max()


def test_forward_dynamics_curvature_chart_through_straight_configuration():
    robot = ROBOTS["paper"]
    k = jnp.zeros(9).at[2::3].set(-0.1)
    qd = jnp.linspace(-1.0, 1.0, 9)
    tau = jnp.linspace(0.5, -0.5, 9)
    qdd = p.forward_dynamics(robot, k, qd, tau, chart="curvature")
    res = jax.jit(lagrangian_residual, static_argnums=5)(robot, k, qd, qdd, tau, "curvature")
    assert np.abs(res).max() < 1e-9


FD4_STEP = 1e-3  # fourth-order central differences: truncation ~h^4 f^(5) / 30, round-off ~eps / h


def fd4(f, x, h=FD4_STEP):
    """Fourth-order central-difference Jacobian (*out, d) of a batched NumPy f:
    (N, d) -> (N, *out) at x (d,), all 4d points in one call."""
    x = np.asarray(x, dtype=np.float64)
    d = x.shape[0]
    y = np.asarray(f(np.concatenate([x + c * h * np.eye(d) for c in (2, 1, -1, -2)])))
    y = y.reshape((4, d) + y.shape[1:])
    return np.moveaxis((-y[0] + 8 * y[1] - 8 * y[2] + y[3]) / (12 * h), 0, -1)


class NumpyModel:
    """Eq. 1 from tests/numpy_reference.py (independent of pccjax), batched over (N, 3n)
    configurations in ``chart``: B by complex step of the backbone at the robot's
    Gauss-Legendre nodes, G by complex step of the arc-centroid potential, C from the
    Christoffel symbols of fd4(B), K and D diagonal (paper chart: D_phi = d_bend theta^2;
    the Rayleigh function d_bend |k_dot|^2 / 2 + d_axial dL_dot^2 / 2)."""

    def __init__(self, robot, chart):
        self.chart = chart
        self.L0, self.m, self.g = (np.asarray(x) for x in (robot.rest_length, robot.mass, robot.gravity))
        self.kb, self.ka = np.asarray(robot.bend_stiffness), np.asarray(robot.axial_stiffness)
        self.db, self.da = np.asarray(robot.bend_damping), np.asarray(robot.axial_damping)
        self.nodes = npref.gauss_legendre_01(int(robot.quad_order))

    def mass(self, x):
        pts = npref.backbone_points if self.chart == "paper" else npref.backbone_points_curvature
        s, w = self.nodes
        J = npref.complex_step_jacobian(lambda y: pts(y, self.L0, s), x)  # (N, n, m, 3, 3n)
        return np.einsum("i,j,bijxk,bijxl->bkl", self.m, w, J, J)

    def potential_gravity(self, x):
        f = npref.potential_gravity if self.chart == "paper" else npref.potential_gravity_curvature
        return f(x, self.L0, self.m, self.g)

    def gravity(self, x):
        return npref.complex_step_jacobian(self.potential_gravity, x)

    def stiffness(self):
        first = 0 * self.kb if self.chart == "paper" else self.kb
        return np.diag(np.stack([first, self.kb, self.ka], -1).reshape(-1))

    def damping(self, x):
        xs = np.asarray(x).reshape(x.shape[0], -1, 3)
        ones = np.ones_like(xs[..., 0])
        first = self.db * xs[..., 1] ** 2 if self.chart == "paper" else self.db * ones
        diag = np.stack([first, self.db * ones, self.da * ones], -1).reshape(x.shape[0], -1)
        return diag[:, :, None] * np.eye(x.shape[1])

    def energy(self, x, v):
        """(N, 2): kinetic 1/2 v^T B v and potential (gravity + elastic)."""
        xs = np.asarray(x).reshape(x.shape[0], -1, 3)
        bend = xs[..., 1] ** 2 if self.chart == "paper" else xs[..., 0] ** 2 + xs[..., 1] ** 2
        elastic = 0.5 * (self.kb * bend + self.ka * xs[..., 2] ** 2).sum(-1)
        kinetic = 0.5 * np.einsum("bk,bkl,bl->b", v, self.mass(x), v)
        return np.stack([kinetic, self.potential_gravity(x) + elastic], -1)

    def coriolis(self, x, v):
        dB = np.stack([fd4(self.mass, xi) for xi in x])  # dB[b, i, j, k] = dB_ij / dq_k
        terms = ("bijk,bk->bij", "bikj,bk->bij", "bjki,bk->bij")
        return 0.5 * (np.einsum(terms[0], dB, v) + np.einsum(terms[1], dB, v) - np.einsum(terms[2], dB, v))

    def forward_dynamics(self, x, v, tau):
        """B^-1 (tau - C v - G - K x - D v); where B has zero rows (phi_i at theta_i = 0 in
        the paper chart) the least-norm solution: those accelerations 0, the rest solved."""
        B = self.mass(x)
        rhs = tau - np.einsum("bij,bj->bi", self.coriolis(x, v) + self.damping(x), v) - self.gravity(x) - x @ self.stiffness().T
        out = np.zeros_like(rhs)
        for b in range(x.shape[0]):
            live = np.abs(B[b]).sum(-1) > 0
            out[b, live] = np.linalg.solve(B[b][np.ix_(live, live)], rhs[b, live])
        return out


FD_DYN_TOL = 1e-12  # forward_dynamics against NumpyModel (relative; C from fd4(B): ~1e-13)
FD_DYN_JAC_TOL = 3e-9  # jacobians against fd4 of NumpyModel (fd4 of the fd4 in C; measured 2e-10)


@pytest.mark.slow
def test_forward_dynamics_derivatives_finite_at_straight_configuration():
    """jacfwd of forward_dynamics at the straight configuration: finite, and, against
    NumpyModel, its value (FD_DYN_TOL relative) and fd4 of its values (FD_DYN_JAC_TOL
    relative; the fd4 points k +- h, 2h e_j lie on both sides of k = 0): in the curvature
    chart at k = 0 in (k); in the paper chart with theta_2 = 0 in (q, qd, tau), except the
    column d/d theta_2 (leaving the straight set: the paper chart is singular there; only
    finite). The phi_2 row is 0 (qdd_phi2 = 0 on the whole straight set)."""
    robot = ROBOTS["paper"]
    k = jnp.zeros(9).at[2::3].set(-0.1)
    qd = jnp.linspace(-1.0, 1.0, 9)
    value_k, jac = jax.jit(lambda x: (p.forward_dynamics(robot, x, qd, qd, chart="curvature"),
                                      jax.jacfwd(lambda y: p.forward_dynamics(robot, y, qd, qd, chart="curvature"))(x)))(k)
    assert np.isfinite(jac).all()
    num_k = NumpyModel(robot, "curvature")
    v = np.asarray(qd)[None]
    fd_k = lambda y: num_k.forward_dynamics(y, np.broadcast_to(v, y.shape), np.broadcast_to(v, y.shape))
    want = fd_k(np.asarray(k)[None])[0]
    np.testing.assert_allclose(value_k, want, rtol=0, atol=FD_DYN_TOL * np.abs(want).max())
    J = fd4(fd_k, np.asarray(k))
    np.testing.assert_allclose(jac, J, rtol=0, atol=FD_DYN_JAC_TOL * np.abs(J).max())

    q, v, t = random_states(robot, 1, 5, zero_segment=1)
    jacs = jax.jit(jax.jacfwd(lambda *a: p.forward_dynamics(robot, *a), argnums=(0, 1, 2)))(q[0], v[0], t[0])
    assert all(np.isfinite(g).all() for g in jacs)
    num = NumpyModel(robot, "paper")
    x0 = [np.asarray(a[0]) for a in (q, v, t)]
    for arg, got in enumerate(jacs):
        def f(y, arg=arg):
            args = [np.broadcast_to(a, y.shape) for a in x0]
            args[arg] = y
            return num.forward_dynamics(*args)
        J = fd4(f, x0[arg])
        got = np.asarray(got)
        np.testing.assert_array_equal(got[3], 0.0)  # phi_2
        cols = [j for j in range(9) if not (arg == 0 and j == 4)]  # not theta_2
        np.testing.assert_allclose(got[:, cols], J[:, cols], rtol=0, atol=FD_DYN_JAC_TOL * np.abs(J[:, cols]).max())


def test_forward_dynamics_paper_chart_at_theta_zero_is_finite_least_norm():
    """Paper chart with theta_2 = 0 (three states): qdd is finite, qdd_phi2 = 0, the
    other equations of Euler-Lagrange hold (1e-9), and qdd equals NumpyModel's
    least-norm solution (B's phi_2 row and column are 0) to FD_DYN_TOL relative."""
    robot = ROBOTS["paper"]
    q, qd, tau = random_states(robot, 3, 5, zero_segment=1)
    fd = jax.jit(lambda *a: p.forward_dynamics(robot, *a))
    residual = jax.jit(lambda *a: lagrangian_residual(robot, *a, "paper"))
    want = NumpyModel(robot, "paper").forward_dynamics(*(np.asarray(a) for a in (q, qd, tau)))
    for x, v, t, w in zip(q, qd, tau, want):
        qdd = fd(x, v, t)
        assert np.isfinite(qdd).all()
        assert qdd[3] == 0.0  # phi_2 has no inertia at theta_2 = 0
        res = np.delete(np.asarray(residual(x, v, qdd, t)), 3)  # phi_2's equation reads 0 = tau_phi2: dropped
        assert np.abs(res).max() < 1e-9
        np.testing.assert_allclose(qdd, w, rtol=0, atol=FD_DYN_TOL * np.abs(w).max())


@pytest.mark.parametrize("name", ["paper"])
def test_charts_are_consistent(name):
    """B_q = E^T B_k E, G_q = E^T G_k, C_q qd = E^T (B_k Edot qd + C_k k_dot) with E = dk/dq."""
    robot = ROBOTS[name]
    q, qd, _ = random_states(robot, 5, 6)

    @jax.jit
    def both(x, v):
        E = jax.jacfwd(p.to_curvature)(x)
        k = p.to_curvature(x)
        paper = (p.mass_matrix(robot, x), p.gravity_vector(robot, x), jnp.stack(p.energy(robot, x, v)), p.damping_matrix(robot, x))
        curv = (
            E.T @ p.mass_matrix(robot, k, chart="curvature") @ E,
            E.T @ p.gravity_vector(robot, k, chart="curvature"),
            jnp.stack(p.energy(robot, k, E @ v, chart="curvature")),
            E.T @ p.damping_matrix(robot, k, chart="curvature") @ E,
        )
        return paper, curv

    for x, v in zip(q, qd):
        paper, curv = both(x, v)
        for a, b, tol in zip(paper, curv, (1e-12, 1e-12, 1e-13, 1e-13)):
            np.testing.assert_allclose(a, b, rtol=tol, atol=tol)


def test_kinetic_energy_is_quadratic_form_of_mass_matrix():
    robot = ROBOTS["four"]
    q, qd, _ = random_states(robot, 5, 7)
    for x, v in zip(q, qd):
        T, _ = p.energy(robot, x, v)
        np.testing.assert_allclose(T, 0.5 * v @ p.mass_matrix(robot, x) @ v, rtol=1e-13)


def test_elastic_and_damping_matrices():
    robot = ROBOTS["paper"]
    q = jnp.array([0.3, 1.2, -0.1, 0.0, 0.5, -0.2, 2.0, 0.0, 0.0])
    K = p.stiffness_matrix(robot)
    np.testing.assert_allclose(np.diag(K), np.tile([0.0, 0.1, 100.0], 3))
    np.testing.assert_allclose(np.diag(p.stiffness_matrix(robot, chart="curvature")), np.tile([0.1, 0.1, 100.0], 3))
    D = p.damping_matrix(robot, q)
    np.testing.assert_allclose(np.diag(D), [0.05 * 1.44, 0.05, 0.3, 0.05 * 0.25, 0.05, 0.3, 0.0, 0.05, 0.3])
    # elastic potential: K q is its gradient
    grad_elastic = jax.jit(jax.grad(lambda x: p.energy(robot, x, jnp.zeros(9))[1]))(q) - p.gravity_vector(robot, q)
    np.testing.assert_allclose(grad_elastic, K @ q, atol=1e-12)


def test_quadrature_converges():
    """The default 8-node rule integrates the kinetic energy to better than 1e-5
    relative (median about 1e-9) for the paper's robot across its whole limits,
    theta up to 2 pi per segment (measured: worst 5.7e-7 over 200 samples)."""
    robot = ROBOTS["paper"]
    fine = robot.replace(quad_order=24)
    q, _, _ = random_states(robot, 20, 8)
    q = q.at[:, 1::3].set(jnp.asarray(np.random.default_rng(9).uniform(0, 2 * np.pi, (20, 3))))
    B8 = jax.vmap(lambda x: p.mass_matrix(robot, x))(q)
    B24 = jax.vmap(lambda x: p.mass_matrix(fine, x))(q)
    err = np.abs(B8 - B24).max(axis=(1, 2)) / np.abs(B24).max(axis=(1, 2))
    assert err.max() < 1e-5, err.max()


def test_gravity_exact_centroid_matches_dense_quadrature():
    """The exact arc centroid equals a 32-node quadrature of the backbone."""
    robot = ROBOTS["four"]
    q, _, _ = random_states(robot, 10, 10)
    x, w = np.polynomial.legendre.leggauss(32)
    s, w = 0.5 * (x + 1), 0.5 * w
    for qq in q:
        U = gravity_potential(robot, qq)
        P = points_on_segments(robot, p.to_curvature(qq).reshape(-1, 3), jnp.asarray(s))
        U_ref = -np.sum(np.asarray(robot.mass)[:, None] * w[None, :] * (np.asarray(P) @ np.asarray(robot.gravity)))
        np.testing.assert_allclose(U, U_ref, rtol=1e-13)


def kinematic_gravity_potential(robot, q, chart):
    """U = -sum_i m_i g . c_i from the general kinematics: the base frames of
    pccjax._src.model.kinematics and each arc's centroid in its own base frame."""
    k = as_curvature(robot, q, chart)
    Rs, os = base_frames(robot, k)
    c = jnp.stack([os[i] + Rs[i] @ arc_centroid(k[i], robot.rest_length[i]) for i in range(robot.n_segments)])
    return -jnp.dot(robot.mass, c @ robot.gravity)


@pytest.mark.parametrize("name,chart", [("paper", "paper"), ("paper", "curvature"), ("two", "paper")])
def test_gravity_vector_is_the_exact_gradient_of_the_potential(name, chart):
    """G of pccjax._src.model.chain.gravity (the recursion eq. 1 and eq. 17 use) equals, to
    round-off, the reverse-mode gradient of the energy's gravitational potential and of
    the potential built from the general kinematics; the two potentials agree too."""
    robot = ROBOTS[name]
    q = jnp.concatenate([random_states(robot, 4, 12)[0], random_states(robot, 2, 13, zero_segment=0)[0]])
    if chart == "curvature":
        q = jax.vmap(p.to_curvature)(q)
    G = jax.jit(jax.vmap(lambda x: p.gravity_vector(robot, x, chart=chart)))(q)
    U = lambda x: gravity_potential(robot, x, chart)
    U_kin = lambda x: kinematic_gravity_potential(robot, x, chart)
    both = jax.jit(jax.vmap(lambda x: (U(x), U_kin(x), jax.grad(U)(x), jax.grad(U_kin)(x))))
    u, u_kin, dU, dU_kin = both(q)
    scale = 1.0 + float(np.abs(G).max())
    np.testing.assert_allclose(u, u_kin, rtol=0, atol=1e-12 * (1.0 + float(np.abs(u).max())))
    np.testing.assert_allclose(G, dU, rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(G, dU_kin, rtol=0, atol=1e-12 * scale)


FINITE_AT_ZERO = [
    # the curvature chart is regular at theta = 0: checked there in the slow tier
    pytest.param(name, chart, marks=[pytest.mark.slow]
                 if name in ("coriolis", "fd", "energy") or chart == "curvature" else [])
    for name in ("mass", "coriolis", "gravity", "damping", "energy", "fd")
    for chart in ("paper", "curvature")
]


# (value, jacobian) tolerances relative to max |reference| (floor 1) against NumpyModel
# and fd4 of it; measured: values <= 1.4e-13 (coriolis, fd: C from fd4(B)), 1e-16
# (others); jacobians 3e-10 (coriolis, fd: fd4 of an fd4), <= 1.7e-13 (others)
AT_ZERO_TOL = {
    "mass": (1e-14, 2e-12),
    "coriolis": (1e-12, 3e-9),
    "gravity": (1e-14, 1e-12),
    "damping": (1e-15, 1e-12),
    "energy": (1e-14, 2e-12),
    "fd": (1e-12, 3e-9),
}


@pytest.mark.parametrize("name,chart", FINITE_AT_ZERO)
def test_values_and_gradients_finite_at_theta_zero(name, chart):
    """At the straight pose (theta = 0 / k = 0, every segment): value, jacfwd and jacrev
    are finite, equal NumpyModel's value and fd4 of its values (points on both sides of
    theta = 0, kx = ky = 0; AT_ZERO_TOL), and jacfwd = jacrev (1e-12). Forward dynamics
    in the paper chart: NumpyModel's least-norm solution; its jacobian only in the rows
    of theta, dL and the columns of phi, dL (staying on the straight set)."""
    robot = ROBOTS["paper"]
    q = jnp.zeros(9).at[2::3].set(-0.2)
    qd = jnp.linspace(-1, 1, 9)
    fns = {
        "mass": lambda x: p.mass_matrix(robot, x, chart=chart),
        "coriolis": lambda x: p.coriolis_matrix(robot, x, qd, chart=chart),
        "gravity": lambda x: p.gravity_vector(robot, x, chart=chart),
        "damping": lambda x: p.damping_matrix(robot, x, chart=chart),
        "energy": lambda x: jnp.stack(p.energy(robot, x, qd, chart=chart)),
        "fd": lambda x: p.forward_dynamics(robot, x, qd, qd, chart=chart),
    }
    num = NumpyModel(robot, chart)
    v = lambda y: np.broadcast_to(np.asarray(qd), y.shape)
    refs = {
        "mass": num.mass,
        "coriolis": lambda y: num.coriolis(y, v(y)),
        "gravity": num.gravity,
        "damping": num.damping,
        "energy": lambda y: num.energy(y, v(y)),
        "fd": lambda y: num.forward_dynamics(y, v(y), v(y)),
    }
    for f in [fns[name]]:
        value, jf, jr = jax.jit(lambda x: (f(x), jax.jacfwd(f)(x), jax.jacrev(f)(x)))(q)
        assert np.isfinite(value).all(), name
        assert np.isfinite(jf).all(), name
        assert np.isfinite(jr).all(), name
        want = refs[name](np.asarray(q)[None])[0]
        J = fd4(refs[name], np.asarray(q))
        jf, jr = np.asarray(jf), np.asarray(jr)
        if name == "fd" and chart == "paper":
            rows, cols = np.arange(9) % 3 != 0, np.arange(9) % 3 != 1
            np.testing.assert_array_equal(value[~rows], 0.0)
            J, jf, jr = J[rows][:, cols], jf[rows][:, cols], jr[rows][:, cols]
        val_tol, jac_tol = AT_ZERO_TOL[name]
        np.testing.assert_allclose(value, want, rtol=0, atol=val_tol * max(1.0, np.abs(want).max()), err_msg=name)
        np.testing.assert_allclose(jf, jr, rtol=0, atol=1e-12 * max(1.0, np.abs(jr).max()), err_msg=name)
        np.testing.assert_allclose(jf, J, rtol=0, atol=jac_tol * max(1.0, np.abs(J).max()), err_msg=name)


def test_gravity_jacobians_agree_at_and_near_theta_zero():
    robot = ROBOTS["paper"]
    base = jnp.array([0.4, 0.0, -0.1, 1.0, 0.7, -0.2, 2.0, 0.3, 0.0])
    h = 1e-6
    f = lambda y: p.gravity_vector(robot, y)
    jacs = jax.jit(lambda x: (jax.jacfwd(f)(x), jax.jacrev(f)(x)))
    fb = jax.jit(jax.vmap(f))
    for th in (0.0, 1e-8, 1e-4):
        x = base.at[1].set(th)
        jf, jr = jacs(x)
        fd = ((fb(x[None, :] + h * jnp.eye(9)) - fb(x[None, :] - h * jnp.eye(9))) / (2 * h)).T
        np.testing.assert_allclose(jf, jr, atol=1e-12)
        np.testing.assert_allclose(jf, fd, atol=1e-7)


@pytest.mark.slow
def test_gradients_with_respect_to_parameters():
    robot = ROBOTS["paper"]
    q, qd, tau = random_states(robot, 1, 11)
    q, qd, tau = q[0], qd[0], tau[0]

    def loss(r):
        return jnp.sum(p.forward_dynamics(r, q, qd, tau) ** 2)

    g = jax.jit(jax.grad(loss))(robot)
    loss = jax.jit(loss)
    h = 1e-6
    for field in ("mass", "bend_stiffness", "axial_damping", "rest_length"):
        val = getattr(robot, field)
        fd = (loss(robot.replace(**{field: val.at[0].add(h)})) - loss(robot.replace(**{field: val.at[0].add(-h)}))) / (2 * h)
        np.testing.assert_allclose(getattr(g, field)[0], fd, rtol=1e-6)


@pytest.mark.slow  # 18 s (tier time)
def test_float32_dynamics():
    robot32 = jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), ROBOTS["paper"])
    q, qd, tau = random_states(ROBOTS["paper"], 4, 12)
    f64 = jax.vmap(lambda a, b, c: p.forward_dynamics(ROBOTS["paper"], a, b, c, chart="curvature"))
    f32 = jax.vmap(lambda a, b, c: p.forward_dynamics(robot32, a, b, c, chart="curvature"))
    k = jax.vmap(p.to_curvature)(q)
    out = f32(k.astype(jnp.float32), qd.astype(jnp.float32), tau.astype(jnp.float32))
    assert out.dtype == jnp.float32
    ref = f64(k, qd, tau)
    np.testing.assert_allclose(out, ref, rtol=2e-3, atol=2e-3 * np.abs(ref).max())


def _explicit_forward_dynamics(robot, q, qd, tau, chart):
    """``B^-1 (tau - C qd - G - K q - D qd)`` from the public matrices and a generic
    solver: the reference for the implicit derivatives of forward_dynamics."""
    B = p.mass_matrix(robot, q, chart=chart)
    rhs = (
        tau
        - p.coriolis_matrix(robot, q, qd, chart=chart) @ qd
        - p.gravity_vector(robot, q, chart=chart)
        - p.stiffness_matrix(robot, chart=chart) @ q
        - p.damping_matrix(robot, q, chart=chart) @ qd
    )
    return jnp.linalg.solve(B, rhs)


IMPLICIT_CASES = [
    ("one", "curvature"),  # at a random state and at the straight pose, k = 0 exactly
    pytest.param("two", "curvature", marks=pytest.mark.slow),  # ~40 s to compile both sides
    # D(q) depends on q here, and dk/dq enters the chain; against finite differences in
    # the default tier (test_forward_dynamics_implicit_paper_chart_finite_differences)
    pytest.param("two", "paper", marks=pytest.mark.slow),
    pytest.param("paper", "paper", marks=pytest.mark.slow),
]
IMPLICIT_FIELDS = ("mass", "bend_stiffness", "axial_stiffness", "bend_damping", "axial_damping", "rest_length", "gravity")


def _ours_forward_dynamics(robot, q, qd, tau, chart):
    return p.forward_dynamics(robot, q, qd, tau, chart=chart)


@functools.partial(jax.jit, static_argnums=(0, 1, 2))
def _dynamics_jacobians(fd, chart, forward, robot, q, qd, tau):
    """jacrev in (robot, q, qd, tau) of fd (parameters: the IMPLICIT_FIELDS), and with
    ``forward`` also jacfwd in (q, qd, tau)."""
    f = lambda r, a, b, c: fd(r, a, b, c, chart)
    jr = jax.jacrev(f, argnums=(0, 1, 2, 3))(robot, q, qd, tau)
    jr = (tuple(getattr(jr[0], k) for k in IMPLICIT_FIELDS),) + jr[1:]
    return jr, jax.jacfwd(f, argnums=(1, 2, 3))(robot, q, qd, tau) if forward else None


@pytest.mark.parametrize("name,chart", IMPLICIT_CASES)
def test_forward_dynamics_implicit_derivatives_equal_explicit(name, chart):
    """forward_dynamics is differentiated through ID(q, qd, qdd) = tau (its custom JVP):
    its forward- and reverse-mode Jacobians in (q, qd, tau) and its parameter gradient
    equal the reverse-mode ones of the explicit B^-1 (...) (public matrices, generic
    solver) differentiated by autodiff, to 1e-9."""
    robot = ROBOTS[name]
    q, qd, tau = (x[0] for x in random_states(robot, 1, 21))
    points = [q]
    if chart == "curvature":
        points = [p.to_curvature(q), jnp.zeros_like(q).at[2::3].set(q[2::3])]
    for x in points:
        ours_rev, ours_fwd = _dynamics_jacobians(_ours_forward_dynamics, chart, True, robot, x, qd, tau)
        ref, _ = _dynamics_jacobians(_explicit_forward_dynamics, chart, False, robot, x, qd, tau)
        pairs = list(zip(jax.tree.leaves(ours_rev), jax.tree.leaves(ref)))
        pairs += list(zip(ours_fwd, ref[1:]))  # forward mode (the custom JVP itself)
        for a, b in pairs:
            assert np.isfinite(a).all()
            np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9 * np.abs(b).max())


# paper-chart forward_dynamics and its derivatives with the robot as an argument: compiled
# once and shared by the two tests below (same file, same xdist worker)
_FD = lambda r, a, b, c: p.forward_dynamics(r, a, b, c)
_FD_JACREV = jax.jit(jax.jacrev(_FD, argnums=(1, 2, 3)))
_FD_JACFWD = jax.jit(jax.jacfwd(_FD, argnums=(1, 2, 3)))
_FD_BATCH = jax.jit(jax.vmap(_FD, in_axes=(None, 0, 0, 0)))


def _central_jacobian(robot, q, qd, tau, arg, h):
    """(3n, 3n) central differences of forward_dynamics in argument ``arg`` (0: q, 1: qd,
    2: tau), step h, every column in one batched call."""
    m = q.shape[0]
    args_p = [jnp.broadcast_to(v, (m, m)) for v in (q, qd, tau)]
    args_m = list(args_p)
    args_p[arg] = args_p[arg] + h * jnp.eye(m)
    args_m[arg] = args_m[arg] - h * jnp.eye(m)
    return np.asarray((_FD_BATCH(robot, *args_p) - _FD_BATCH(robot, *args_m)) / (2 * h)).T


@pytest.mark.slow  # 34 s of compiling in the default tier (tier time)
def test_forward_dynamics_implicit_paper_chart_finite_differences():
    """Paper chart (D(q) = d_bend theta^2 depends on q there): the reverse-mode Jacobian
    of forward_dynamics in (q, qd, tau) and its parameter gradient equal central
    differences of the values (h = 1e-6 relative, to 1e-6)."""
    robot = ROBOTS["two"]
    q, qd, tau = (x[0] for x in random_states(robot, 1, 23))
    w = jnp.linspace(0.5, -1.0, q.shape[0])
    fd = _FD
    J = _FD_JACREV(robot, q, qd, tau)
    g = jax.jit(jax.grad(lambda r: jnp.dot(w, fd(r, q, qd, tau))))(robot)
    for arg in range(3):
        h = 1e-6 * max(1.0, float(jnp.abs((q, qd, tau)[arg]).max()))
        num = _central_jacobian(robot, q, qd, tau, arg, h)
        np.testing.assert_allclose(J[arg], num, rtol=1e-6, atol=1e-6 * np.abs(num).max())
    loss = jax.jit(lambda r: jnp.dot(w, fd(r, q, qd, tau)))
    zero = jax.tree.map(jnp.zeros_like, robot)
    for field in ("mass", "bend_damping", "axial_damping", "bend_stiffness", "rest_length"):
        for i in range(robot.n_segments):
            h = 1e-6 * max(1.0, abs(float(getattr(robot, field)[i])))
            # by pytree arithmetic: a damping of -h is fine here (no validation)
            leaves, tdef = jax.tree_util.tree_flatten_with_path(zero)
            e = jax.tree_util.tree_unflatten(
                tdef, [x.at[i].set(h) if jax.tree_util.keystr(path).endswith(field) else x for path, x in leaves]
            )
            shifted = lambda s: jax.tree.map(lambda a, b: a + s * b, robot, e)
            num = (loss(shifted(1.0)) - loss(shifted(-1.0))) / (2 * h)
            np.testing.assert_allclose(getattr(g, field)[i], num, rtol=1e-6, atol=1e-8)


def test_forward_dynamics_paper_chart_theta_zero_phi_row_has_zero_derivative():
    """At theta_i = 0 exactly the paper chart sets qdd_phi_i = 0 (B has no phi_i
    inertia); the implicit JVP gives that row a zero derivative and leaves the other
    rows equal to the explicit least-norm solve's."""
    robot = ROBOTS["two"]
    q, qd, tau = (x[0] for x in random_states(robot, 1, 22, zero_segment=1))
    jf = _FD_JACFWD(robot, q, qd, tau)
    jr = _FD_JACREV(robot, q, qd, tau)
    for a, b in zip(jf, jr):
        assert np.isfinite(a).all()
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-12)
        np.testing.assert_array_equal(a[3], 0.0)  # phi_2
    # the other rows: central differences in tau, qd and every q but theta_2 (which
    # would leave the straight set), h = 1e-6 (qdd is linear in tau, quadratic in qd)
    h = 1e-6
    for arg, J in ((2, jf[2]), (1, jf[1]), (0, jf[0])):
        cols = [j for j in range(q.shape[0]) if not (arg == 0 and j == 4)]
        num = np.delete(_central_jacobian(robot, q, qd, tau, arg, h)[:, cols], 3, axis=0)
        got = np.delete(np.asarray(J)[:, cols], 3, axis=0)
        np.testing.assert_allclose(got, num, rtol=1e-6, atol=1e-7 * np.abs(num).max())


@pytest.mark.slow  # 33 s of compiling Jacobians for one edge case (a guard tested at three points)
def test_forward_dynamics_paper_chart_below_the_underflow_of_theta_squared():
    """0 < theta < 1.5e-154 (float64): theta^2 underflows, B's phi row is 0 in floating
    point, and the segment is treated as straight (qdd_phi = 0 up to couplings of order
    theta, the theta = 0 value):
    finite values and gradients, equal to those at theta = 0 to round-off, where the
    unguarded solve returned NaN."""
    robot = p.make_robot(2, bend_damping=0.01, axial_damping=0.1)
    qd = jnp.array([0.3, -0.2, 0.05, 0.1, 0.4, -0.02])
    tau = jnp.array([0.01, 0.02, -0.5, 0.0, 0.03, -0.4])
    at = lambda th: jnp.array([0.7, th, -0.1, 1.2, 0.5, -0.05])  # noqa: E731
    fd = jax.jit(lambda q: p.forward_dynamics(robot, q, qd, tau))
    jac = jax.jit(jax.jacfwd(lambda x: p.forward_dynamics(robot, x, qd, tau)))
    ref, ref_j = np.asarray(fd(at(0.0))), np.asarray(jac(at(0.0)))
    for th in (1e-160, 1e-200, 5e-324):
        got, got_j = np.asarray(fd(at(th))), np.asarray(jac(at(th)))
        assert np.all(np.isfinite(got)) and np.all(np.isfinite(got_j)), th
        assert ref[0] == 0.0 and abs(got[0]) < 1e-150  # phi: the least-norm 0 (to the tiny couplings)
        np.testing.assert_allclose(got, ref, rtol=1e-13, atol=1e-13 * np.abs(ref).max())
        np.testing.assert_allclose(got_j, ref_j, rtol=1e-12, atol=1e-12 * np.abs(ref_j).max())
    # above the threshold the solve is the ordinary one (a finite, large phi acceleration)
    big = np.asarray(fd(at(1e-100)))
    assert np.isfinite(big).all() and abs(big[0]) > 1e50
