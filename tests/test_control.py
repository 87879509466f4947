"""Controller (eq. 17) and the chain of paper Fig. 3: tau -> tau_xyz -> f."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import numpy_reference as npref
import pccjax as p
from pccjax._src.control.controller import (
    Gains,
    Reference,
    State,
    control_forces,
    default_gains,
    pd_compensation,
    reference_from_paper,
    state_from_paper,
)

ROBOT = p.paper_robot(bend_damping=0.05, axial_damping=0.3)
GAINS = default_gains(ROBOT)
N = ROBOT.n_segments
# a reference whose steady-state wrench is admissible (checked in test_simulation)
Q_REF = jnp.array([0.3, 0.2, -0.3, 1.0, 0.3, -0.3, 2.0, 0.4, -0.3])


def random_curvature_states(count, seed):
    rng = np.random.default_rng(seed)
    k = rng.uniform(-1.0, 1.0, (count, 3 * N))
    k[:, 2::3] = rng.uniform(-0.4, 0.0, (count, N))
    kd, v, a = (rng.normal(size=(count, 3 * N)) for _ in range(3))
    return (jnp.asarray(x) for x in (k, kd, v, a))



def forces(k, kd, k_ref, kd_ref, kdd_ref):
    """control_forces (curvature chart) on a batch, by a loop over the jitted
    single-sample function (compiled once for all tests)."""
    outs = [
        control_forces(ROBOT, GAINS, State(*x[:2]), Reference(*x[2:]), chart="curvature")
        for x in zip(k, kd, k_ref, kd_ref, kdd_ref)
    ]
    return jax.tree.map(lambda *a: jnp.stack(a), *outs)


def test_eq17_against_the_public_model_terms():
    """Every term of eq. 17, assembled from pccjax's public model functions."""
    k, kd, k_ref, qd_ref = [x[:4] for x in random_curvature_states(4, 0)]
    qdd_ref = jnp.flip(qd_ref, axis=1)
    _, info = forces(k, kd, k_ref, qd_ref, qdd_ref)  # eq. 17 in the curvature chart
    tau = info.tau

    def expected(q, qd, qr, vr, ar):
        c = "curvature"
        return (
            GAINS.kp * (qr - q)
            + GAINS.kd * (vr - qd)
            + p.stiffness_matrix(ROBOT, chart=c) @ qr
            + p.damping_matrix(ROBOT, q, chart=c) @ vr
            + p.mass_matrix(ROBOT, q, chart=c) @ ar
            + p.coriolis_matrix(ROBOT, q, qd, chart=c) @ vr
            + p.gravity_vector(ROBOT, q, chart=c)
        )

    want = jnp.stack([jax.jit(expected)(*x) for x in zip(k, kd, k_ref, qd_ref, qdd_ref)])
    np.testing.assert_allclose(tau, want, rtol=1e-12, atol=1e-12 * float(jnp.abs(want).max()))


@pytest.mark.parametrize("chart", ["curvature", "paper"])
def test_eq17_at_the_reference_is_the_static_compensation(chart):
    """q = q_ref, qd = qd_ref = 0, qdd_ref = 0: tau = K q_ref + G(q_ref)."""
    refs = [Q_REF, jnp.array([0.0, 0.0, -0.2, 4.0, 1.3, -0.1, 0.0, 2.5, 0.0]), jnp.zeros(3 * N)]
    z = jnp.zeros(3 * N)
    for q in refs:
        q = p.to_curvature(q) if chart == "curvature" else q
        static = p.stiffness_matrix(ROBOT, chart=chart) @ q + p.gravity_vector(ROBOT, q, chart=chart)
        if chart == "paper":
            tau = pd_compensation(ROBOT, GAINS, q, z, q, z, z, chart=chart)
        else:  # the same eq. 17, as evaluated inside the controller's chain
            tau = control_forces(ROBOT, GAINS, State(q, z), Reference(q, z, z), chart="curvature")[1].tau
        np.testing.assert_allclose(tau, static, rtol=1e-13, atol=1e-13)


def test_chain_is_alpha_inverse_then_allocation():
    k, kd, k_ref, qd_ref = [x[:4] for x in random_curvature_states(4, 1)]
    k_ref = k + 0.1 * k_ref
    f, info = forces(k, kd, k_ref, qd_ref, 0 * qd_ref)
    for b in range(k.shape[0]):
        ks = k[b].reshape(N, 3)
        ainv = [p.alpha_inv(ks[i], ROBOT.rest_length[i], chart="curvature") for i in range(N)]
        tau_xyz = jnp.stack([ainv[i] @ info.tau[b].reshape(N, 3)[i] for i in range(N)])
        np.testing.assert_allclose(info.tau_xyz[b], tau_xyz, rtol=1e-12, atol=1e-12)
        f_want, feasible = p.allocate(ROBOT, tau_xyz)
        np.testing.assert_allclose(f[b], f_want, rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(info.feasible[b], feasible)
        np.testing.assert_array_equal(info.saturated[b], ~feasible)
        np.testing.assert_allclose(info.margin[b], p.admissible_margin(ROBOT, tau_xyz), rtol=1e-12, atol=1e-12)
        # where feasible, the chamber forces reproduce the commanded generalized force
        g = p.actuation_matrix(ROBOT, k[b], chart="curvature")
        tau_made = (g @ f[b]).reshape(N, 3)
        for i in range(N):
            if feasible[i]:
                np.testing.assert_allclose(tau_made[i], info.tau[b].reshape(N, 3)[i], rtol=1e-9, atol=1e-9)
    assert np.all(np.asarray(f) <= 0.0)  # vacuum


NULL4 = np.array([1.0, 1.0, -1.0, -1.0]) / 2  # the null vector of the paper's M (eq. 4)
STRAIGHT_TOL = 1e-13  # relative: eq. 17 at k = 0 in closed form, sums of a few O(10) terms; measured 2.5e-16
SCALING_TOL = 1e-12  # relative: second-order terms (1e-6)^2 |f''| and 1e3 eps |f|, measured 2e-13


def straight_gravity(robot):
    """G_k(0) (3n,) of a straight robot under g = (0, 0, -g_z): no bending torque (by the
    symmetry k -> -k of U, bending moves the centroids sideways to first order) and
    dU/d dL_i = g_z (m_i / 2 + sum_{j > i} m_j) (segment i's centroid rises by 1/2 per
    unit of its own length, every centroid above it by 1)."""
    m, gz = np.asarray(robot.mass), -float(robot.gravity[2])
    assert np.all(np.asarray(robot.gravity[:2]) == 0)
    G = np.zeros(3 * robot.n_segments)
    G[2::3] = gz * (0.5 * m + np.cumsum(m[::-1])[::-1] - m)
    return G


def reference_vacuum_allocation(w, delta):
    """Least-norm chamber forces f <= 0 whose wrench M f is closest to w (3,): the
    projection by scipy.optimize.nnls (on -f >= 0), then the least-norm point of the
    minimizers f + t NULL4 that stay <= 0 (|f + t n|^2 = |f|^2 + 2 t f.n + t^2). (4,)"""
    from scipy.optimize import nnls

    f = -nnls(npref.chamber_matrix(delta), -np.asarray(w, dtype=np.float64))[0]
    t_hi = (-f[NULL4 > 0] / NULL4[NULL4 > 0]).min()  # f_j + t n_j <= 0
    t_lo = (-f[NULL4 < 0] / NULL4[NULL4 < 0]).max()
    return f + np.clip(-f @ NULL4, t_lo, t_hi) * NULL4


def test_straight_pose_is_finite_and_continuous():
    """At k = 0 (every segment straight) and at |k| = 1e-12 ... 1e-6 from every
    direction the chain gives the same forces (no jump as with eq. 7's inverse).

    At k = 0 exactly against independent references (STRAIGHT_TOL relative): tau =
    eq. 17 with G_k(0) in closed form (straight_gravity) and the complex-step gravity of
    numpy_reference; tau_xyz = alpha_k(0)^-1 tau (numpy_reference.ALPHA_K_AT_ZERO);
    the margin = numpy_reference.vacuum_margin; f = reference_vacuum_allocation (one
    segment is saturated here, two are not). Continuity as a limit: along every
    direction, f(s d) - f(0) and tau_xyz(s d) - tau_xyz(0) scale linearly in s (s = 1e-12,
    1e-9, 1e-6: ratios 1e3, SCALING_TOL relative), so the value at k = 0 is the limit of
    the neighbouring values with a one-sided derivative (a jump eps at 0 shows as 999 eps)."""
    k_ref = p.to_curvature(jnp.array([0.0, 0.0, -0.25, 0.0, 0.0, -0.25, 0.0, 0.0, -0.25]))
    z = jnp.zeros(3 * N)
    rng = np.random.default_rng(2)
    dirs = rng.normal(size=(6, 3 * N))
    dirs[:, 2::3] = 0.0  # bend only: dL stays at 0
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    scales = np.array([0.0, 1e-12, 1e-9, 1e-6])
    k = jnp.asarray((scales[:, None, None] * dirs[None]).reshape(-1, 3 * N))
    m = k.shape[0]
    kd = jnp.asarray(np.tile(rng.normal(size=3 * N), (m, 1)))
    f, info = forces(k, kd, jnp.tile(k_ref, (m, 1)), jnp.zeros_like(k), jnp.zeros_like(k))
    for x in (f, info.tau, info.tau_xyz, info.margin):
        assert np.all(np.isfinite(np.asarray(x)))
    f0, w0 = f[0], info.tau_xyz[0]  # exactly straight
    for j in range(m):
        scale = scales[j // dirs.shape[0]]
        tol = 1e-12 + 1e3 * scale
        np.testing.assert_allclose(f[j], f0, rtol=0, atol=tol * (1 + float(jnp.abs(f0).max())))
        np.testing.assert_allclose(info.tau_xyz[j], w0, rtol=0, atol=tol * (1 + float(jnp.abs(w0).max())))

    # k = 0 exactly: the chain against independent references
    kr, kdot = np.asarray(k_ref), np.asarray(kd[0])
    kb, ka = np.asarray(ROBOT.bend_stiffness), np.asarray(ROBOT.axial_stiffness)
    K_k = np.stack([kb, kb, ka], axis=-1).reshape(-1)
    G = straight_gravity(ROBOT)
    L0, mass = np.asarray(ROBOT.rest_length), np.asarray(ROBOT.mass)
    G_cs = npref.generalized_force_curvature(np.zeros((1, 3 * N)), L0, mass, 0 * L0, 0 * L0, np.asarray(ROBOT.gravity))
    np.testing.assert_allclose(G_cs.reshape(-1), G, rtol=0, atol=STRAIGHT_TOL * np.abs(G).max())
    tau = np.asarray(GAINS.kp) * kr - np.asarray(GAINS.kd) * kdot + K_k * kr + G  # k = kd_ref = kdd_ref = 0
    w = tau.reshape(N, 3) @ np.linalg.inv(npref.ALPHA_K_AT_ZERO).T
    f_ref = np.stack([reference_vacuum_allocation(wi, d) for wi, d in zip(w, np.asarray(ROBOT.delta))])
    margin = npref.vacuum_margin(w, np.asarray(ROBOT.delta))
    assert (margin < 0).sum() == 1
    for got, want in ((info.tau[0], tau), (w0, w), (f0, f_ref.reshape(-1)), (info.margin[0], margin)):
        np.testing.assert_allclose(got, want, rtol=0, atol=STRAIGHT_TOL * np.abs(want).max())
    np.testing.assert_array_equal(info.feasible[0], margin >= 0)

    # continuity as a limit: the differences from k = 0 are linear in the distance
    for x in (f, info.tau_xyz):
        d = np.asarray(x).reshape(len(scales), dirs.shape[0], -1) - np.asarray(x[0]).reshape(-1)
        bound = SCALING_TOL * (1 + np.abs(np.asarray(x[0])).max())
        np.testing.assert_allclose(d[3], 1e3 * d[2], rtol=0, atol=bound)
        np.testing.assert_allclose(d[2], 1e3 * d[1], rtol=0, atol=bound)
        assert np.abs(d[3]).max() > 1e3 * bound  # the bend does change the forces


def reference_wrench_one_segment(robot, gains, k, kd, k_ref):
    """tau_xyz (3,) of the chain for one segment, by numpy_reference: alpha_k(k)^-1 (eq.
    17 with kd_ref = kdd_ref = 0: KP (k_ref - k) - KD kd + K k_ref + G_k(k)), G_k by
    complex step of the SE(3)-exponential potential, alpha_k = (dq/dk)^T alpha (its
    limit at k = 0)."""
    k = np.asarray(k, dtype=np.float64)
    L0, mass, g = (np.asarray(x) for x in (robot.rest_length, robot.mass, robot.gravity))
    G = npref.complex_step_jacobian(lambda x: npref.potential_gravity_curvature(x, L0, mass, g), k[None])[0]
    K = np.array([robot.bend_stiffness[0], robot.bend_stiffness[0], robot.axial_stiffness[0]])
    kr = np.asarray(k_ref)
    tau = np.asarray(gains.kp) * (kr - k) - np.asarray(gains.kd) * np.asarray(kd) + K * kr + G
    q = np.array([[np.arctan2(k[1], k[0]), np.hypot(k[0], k[1]), k[2]]])
    return np.linalg.solve(npref.alpha_curvature(q, L0[0])[0], tau)


FD4_STEP = 1e-3  # fourth-order central differences: truncation ~h^4, round-off ~eps / h
FD4_TOL = 1e-11  # relative to max |J|; measured 2.6e-13


@pytest.mark.slow
def test_derivatives_at_the_straight_pose_are_finite():
    """Derivatives of the chain at exactly k = 0 (one segment: the chain is per
    segment), against central differences; and, independently, the value against
    reference_wrench_one_segment at k = 0 (1e-13 relative) and jacfwd against its
    fourth-order central differences at k = +-h, +-2h e_j (FD4_STEP; theta = h, 2h > 0 on
    both sides of 0 along kx, ky), to FD4_TOL relative."""
    robot = p.make_robot(1)
    gains = default_gains(robot)
    ref_k = reference_from_paper(jnp.array([0.4, 0.3, -0.2]))
    kd = jnp.array([0.2, -0.1, 0.05])
    fn = lambda k: control_forces(robot, gains, State(k, kd), ref_k, chart="curvature")[1].tau_xyz.reshape(-1)
    z = jnp.zeros(3)
    jf = jax.jit(jax.jacfwd(fn))(z)
    jr = jax.jit(jax.jacrev(fn))(z)
    h = 1e-6
    fd = jnp.stack([(fn(h * e) - fn(-h * e)) / (2 * h) for e in jnp.eye(3)], axis=1)
    assert np.all(np.isfinite(np.asarray(jf)))
    np.testing.assert_allclose(jf, jr, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(jf, fd, rtol=1e-6, atol=1e-6)

    assert not np.asarray(ref_k.kd).any() and not np.asarray(ref_k.kdd).any()
    w = lambda x: reference_wrench_one_segment(robot, gains, x, kd, ref_k.k)
    w0 = w(np.zeros(3))
    np.testing.assert_allclose(fn(z), w0, rtol=0, atol=1e-13 * np.abs(w0).max())
    H = FD4_STEP
    J = np.stack([(-w(2 * H * e) + 8 * w(H * e) - 8 * w(-H * e) + w(-2 * H * e)) / (12 * H) for e in np.eye(3)], axis=1)
    np.testing.assert_allclose(jf, J, rtol=0, atol=FD4_TOL * np.abs(J).max())


def test_paper_chart_inputs_are_converted():
    """chart="paper" converts state and reference by the chain rule of to_curvature."""
    rng = np.random.default_rng(3)
    q = jnp.asarray([0.4, 0.7, -0.1, 2.0, 0.3, -0.2, 5.0, 1.1, -0.05])
    qd, qr_d, qr_dd = (jnp.asarray(rng.normal(size=3 * N)) for _ in range(3))
    q_ref = q + 0.05
    st = state_from_paper(q, qd)
    ref = reference_from_paper(q_ref, qr_d, qr_dd)
    # finite differences of k(t) = to_curvature(q_ref + t v + t^2 a / 2)
    h = 1e-4
    path = lambda t: p.to_curvature(q_ref + t * qr_d + 0.5 * t * t * qr_dd)
    np.testing.assert_allclose(ref.k, path(0.0), rtol=0, atol=1e-15)
    np.testing.assert_allclose(ref.kd, (path(h) - path(-h)) / (2 * h), rtol=0, atol=1e-7)
    np.testing.assert_allclose(ref.kdd, (path(h) - 2 * path(0.0) + path(-h)) / h**2, rtol=0, atol=1e-5)
    np.testing.assert_allclose(st.kd, (p.to_curvature(q + h * qd) - p.to_curvature(q - h * qd)) / (2 * h), atol=1e-7)
    f_paper, info_paper = control_forces(ROBOT, GAINS, (q, qd), (q_ref, qr_d, qr_dd), chart="paper")
    f_curv, info_curv = control_forces(ROBOT, GAINS, st, ref, chart="curvature")
    np.testing.assert_allclose(f_paper, f_curv, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(info_paper.tau, info_curv.tau, rtol=1e-12, atol=1e-12)


def test_theta_pi_is_infeasible_not_nan():
    """alpha_k is singular at theta = pi: no finite wrench produces tau there, so that
    segment's chambers are released (f = 0, tau_xyz = 0) and it is flagged saturated
    with margin SINGULAR_MARGIN; the other segments get exactly what they would get
    anyway (alpha_k^-1 tau, then the allocation); values and gradients are finite."""
    from pccjax._src.actuation.chambers import alpha_inv
    from pccjax._src.actuation.allocation import allocate

    k = p.to_curvature(jnp.array([0.3, jnp.pi, -0.2, 0.0, 0.5, -0.2, 0.0, 0.0, -0.2]))
    z = jnp.zeros(3 * N)
    ref = Reference(k + 0.05, z, z)
    f, info = control_forces(ROBOT, GAINS, State(k, z), ref, chart="curvature")
    assert np.all(np.isfinite(np.asarray(f)))
    assert info.feasible.tolist() == [False, True, True]
    assert float(info.margin[0]) == p.SINGULAR_MARGIN
    np.testing.assert_array_equal(f[:4], 0.0)
    np.testing.assert_array_equal(info.tau_xyz[0], 0.0)
    ks, taus = k.reshape(N, 3), info.tau.reshape(N, 3)
    others = jnp.stack([alpha_inv(ks[i], ROBOT.rest_length[i], chart="curvature") @ taus[i] for i in (1, 2)])
    np.testing.assert_allclose(info.tau_xyz[1:], others, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(f[4:], allocate(ROBOT, info.tau_xyz)[0][4:], rtol=1e-12, atol=1e-12)
    grads = jax.jit(jax.jacrev(lambda x: control_forces(ROBOT, GAINS, State(x, z), ref, chart="curvature")[0]))(k)
    assert np.all(np.isfinite(np.asarray(grads)))
    np.testing.assert_array_equal(grads[:4], 0.0)
    # float32: the release band is sqrt(eps) wide there too (theta = pi and 2 pi)
    r32 = jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), ROBOT)
    g32 = jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), GAINS)
    for theta in (jnp.pi, 2 * jnp.pi):
        k32 = p.to_curvature(jnp.array([0.3, theta, -0.2, 0.0, 0.5, -0.2, 0.0, 0.0, -0.2])).astype(jnp.float32)
        z32 = jnp.zeros(3 * N, jnp.float32)
        f32, info32 = control_forces(r32, g32, State(k32, z32), Reference(k32 + 0.05, z32, z32), chart="curvature")
        assert f32.dtype == jnp.float32 and np.all(np.isfinite(np.asarray(f32)))
        assert info32.feasible.tolist()[0] is False and float(info32.margin[0]) == p.SINGULAR_MARGIN
        np.testing.assert_array_equal(f32[:4], 0.0)


def test_default_gains():
    g = default_gains(ROBOT, bandwidth=3.0, damping_ratio=0.7)
    assert g.kp.shape == g.kd.shape == (3 * N,)
    assert np.all(np.asarray(g.kp) >= 0) and np.all(np.asarray(g.kd) >= 0)
    b = np.diag(np.asarray(p.mass_matrix(ROBOT, jnp.zeros(3 * N), chart="curvature")))
    K = np.diag(np.asarray(p.stiffness_matrix(ROBOT, chart="curvature")))
    np.testing.assert_allclose(g.kp, np.maximum(9.0 * b - K, 0.0), rtol=1e-14)
    np.testing.assert_allclose(g.kp[0], g.kp[1])  # isotropic in (kx, ky)
    for bad in (dict(bandwidth=0.0), dict(bandwidth=-1.0), dict(damping_ratio=0.0)):
        with pytest.raises(ValueError):
            default_gains(ROBOT, **bad)


def test_bad_input_raises():
    z = jnp.zeros(3 * N)
    good = dict(gains=GAINS, state=State(z, z), reference=Reference(z, z, z))
    cases = [
        dict(gains=Gains(z[:-1], z)),
        dict(gains="high"),
        dict(state=State(z[:-1], z)),
        dict(state=(z,)),
        dict(reference=Reference(z, z, z[:3])),
        dict(reference=(z, z)),
    ]
    for case in cases:
        kw = {**good, **case}
        with pytest.raises(ValueError):
            control_forces(ROBOT, kw["gains"], kw["state"], kw["reference"], chart="curvature")
    with pytest.raises(ValueError):
        control_forces(ROBOT, GAINS, good["state"], good["reference"], chart="polar")
    with pytest.raises(ValueError):
        pd_compensation(ROBOT, GAINS, z, z, z, z, z[:4], chart="curvature")
    with pytest.raises(ValueError):
        reference_from_paper(z, z[:3])
    with pytest.raises(ValueError):
        state_from_paper(z, z[:3])
