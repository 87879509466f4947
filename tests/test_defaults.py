"""Every public function called with only its required arguments (all defaults), on the
paper's robot (slow tier: it compiles every function a second time) and on a one-segment
robot (default tier), each result compared with a value computed independently of
pccjax or with a property that it must have:

- the NumPy float64 reference model ``tests/numpy_reference.py`` (kinematics, B, G, K,
  alpha, the steady-state wrench, written from the paper without pccjax) and its margins
  ``tests/numpy_feasible.py``; Coriolis terms from the Christoffel symbols of the
  reference B by 4th-order central differences (step 1e-3: truncation ~1e-13, round-off
  ~1e-13);
- identities: B symmetric positive definite, energy = 1/2 qd^T B qd + potential, eq. 1
  by substitution, M f = tau_xyz within the bounds and of least norm, g(q) f = K q + G
  at a held configuration, a closed loop resting at its reference equilibrium;
- documented values: the default scenario and robot, the quintic profile, the sample
  draws of Alg. 1 / Alg. 2 / tip_workspace (reproduced with jax.random and a NumPy
  Threefry-2x32 checked on its published known-answer vectors).

Tolerances are for float64 (conftest.py enables x64): 1e-12 where the library and the
reference evaluate the same closed forms, 1e-11 where finite differences enter; the
searches with their full default budgets are in the slow tier
(test_searches_with_full_defaults)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import numpy_feasible as nf
import numpy_reference as ref
import pccjax as p

ROBOTS = {"paper": p.paper_robot(), "one_segment": p.make_robot(1)}

RTOL = 1e-12  # same closed forms in the library and the reference
ATOL = 1e-12
FD_TOL = 1e-11  # through the finite-difference Coriolis terms of the reference

# per-segment values (segment i takes row i), so that a mixed-up segment index shows
_Q_MODEL = np.array([[0.3, 0.6, -0.2], [2.0, 0.45, -0.1], [4.1, 0.8, -0.35]])  # generic
_QD_MODEL = np.array([[0.1, -0.2, 0.05], [0.3, 0.15, -0.1], [-0.2, 0.25, 0.08]])
_Q_REST = np.array([[0.3, 0.2, -0.3], [1.2, 0.25, -0.25], [2.5, 0.15, -0.35]])  # producible steady state
# a box every configuration of which is feasible (NumPy reference margin >= 2.5 N m, limit
# margin >= 0.05 on 2000 samples, both robots), and one straddling theta = pi, where none is
_BOX = ([0.2, 0.05, -0.4], [0.6, 0.15, -0.3])
_BOX_PI = ([0.2, 2.8, -0.4], [0.6, 3.5, -0.3])


def _s_quintic(tau):
    """The quintic time scaling of waypoint_trajectory's default profile."""
    return 10 * tau**3 - 15 * tau**4 + 6 * tau**5


def _rows(a, n):
    return jnp.asarray(a[:n].reshape(-1))


def _box(b, n):
    return p.Box(np.tile(b[0], n), np.tile(b[1], n))


# the paper's robot compiles every function a second time: slow tier
@pytest.fixture(params=[pytest.param("paper", marks=pytest.mark.slow), "one_segment"])
def robot(request):
    return ROBOTS[request.param]


# --------------------------------------------------------------------------- NumPy helpers


def _par(robot):
    return {k: np.asarray(getattr(robot, k), dtype=np.float64) for k in (
        "rest_length", "mass", "bend_stiffness", "axial_stiffness", "bend_damping", "axial_damping",
        "delta", "force_bound", "gravity", "lower", "upper")}


def _b(x):
    return np.atleast_2d(np.asarray(x, dtype=np.float64))


def _from_curvature(k):
    ks = _b(k).reshape(-1, 3)
    th = np.hypot(ks[:, 0], ks[:, 1])
    phi = np.mod(np.arctan2(ks[:, 1], ks[:, 0]), 2 * np.pi)
    return np.stack([phi, th, ks[:, 2]], -1).reshape(-1)


def _ref_mass(robot, x, chart="paper"):
    """B (N, 3n, 3n) at x (N, 3n), thin rod, robot.quad_order Gauss-Legendre nodes."""
    P = _par(robot)
    if chart == "paper":
        return ref.mass_matrix(_b(x), P["rest_length"], P["mass"], robot.quad_order)
    s, w = ref.gauss_legendre_01(robot.quad_order)
    J = ref.complex_step_jacobian(lambda y: ref.backbone_points_curvature(y, P["rest_length"], s), _b(x))
    return np.einsum("i,j,bijxk,bijxl->bkl", P["mass"], w, J, J)


def _ref_gravity(robot, x, chart="paper"):
    P = _par(robot)
    if chart == "paper":
        return ref.gravity_vector(_b(x), P["rest_length"], P["mass"], P["gravity"])[0]
    U = lambda y: ref.potential_gravity_curvature(y, P["rest_length"], P["mass"], P["gravity"])
    return ref.complex_step_jacobian(U, _b(x))[0]


def _ref_stiffness_damping(robot, x, chart="paper"):
    """Diagonals of K and D (3n,) (docs/model.md: paper chart diag(0, kb, ka) and
    diag(db theta^2, db, da); curvature chart diag(kb, kb, ka) and diag(db, db, da))."""
    P = _par(robot)
    kb, ka, db, da = P["bend_stiffness"], P["axial_stiffness"], P["bend_damping"], P["axial_damping"]
    xs = np.asarray(x, dtype=np.float64).reshape(-1, 3)
    if chart == "paper":
        K = np.stack([0 * kb, kb, ka], -1)
        D = np.stack([db * xs[:, 1] ** 2, db, da], -1)
    else:
        K = np.stack([kb, kb, ka], -1)
        D = np.stack([db, db, da], -1)
    return K.reshape(-1), D.reshape(-1)


def _ref_coriolis(robot, x, xd, chart="paper", h=1e-3):
    """C(x, xd) from the Christoffel symbols of the reference B, dB/dx by the 4th-order
    central difference."""
    x = np.asarray(x, dtype=np.float64)
    d = x.size
    E = np.eye(d)
    Bs = _ref_mass(robot, np.concatenate([x + c * h * E for c in (2, 1, -1, -2)]), chart).reshape(4, d, d, d)
    T = (-Bs[0] + 8 * Bs[1] - 8 * Bs[2] + Bs[3]) / (12 * h)  # T[k] = dB / dx_k
    xd = np.asarray(xd, dtype=np.float64)
    return 0.5 * (np.einsum("kij,k->ij", T, xd) + np.einsum("jik,k->ij", T, xd) - np.einsum("ijk,k->ij", T, xd))


def _ref_lhs(robot, x, xd, xdd, chart="paper"):
    """Left-hand side of eq. 1, B xdd + C xd + G + K x + D xd."""
    B = _ref_mass(robot, x, chart)[0]
    K, D = _ref_stiffness_damping(robot, x, chart)
    return B @ xdd + _ref_coriolis(robot, x, xd, chart) @ xd + _ref_gravity(robot, x, chart) + K * x + D * xd


def _ref_accel(robot, x, xd, tau, chart="paper"):
    B = _ref_mass(robot, x, chart)[0]
    return np.linalg.solve(B, tau - _ref_lhs(robot, x, xd, np.zeros_like(x), chart))


def _ref_g_curvature(robot, k):
    """The actuation matrix (3n, 4n) in the curvature chart, blocks alpha_k M."""
    P = _par(robot)
    n = robot.n_segments
    q = _from_curvature(k).reshape(n, 3)
    g = np.zeros((3 * n, 4 * n))
    for i in range(n):
        a = ref.alpha_curvature(q[i][None], P["rest_length"][i])[0]
        g[3 * i:3 * i + 3, 4 * i:4 * i + 4] = a @ ref.chamber_matrix(P["delta"][i])
    return g


def _ref_rk4(robot, k, kd, f, dt):
    """One classical RK4 step of eq. 1 (curvature chart) with the forces f held."""
    def deriv(x, v):
        return v, _ref_accel(robot, x, v, _ref_g_curvature(robot, x) @ f, "curvature")
    k, kd = np.asarray(k, dtype=np.float64), np.asarray(kd, dtype=np.float64)
    a1, b1 = deriv(k, kd)
    a2, b2 = deriv(k + 0.5 * dt * a1, kd + 0.5 * dt * b1)
    a3, b3 = deriv(k + 0.5 * dt * a2, kd + 0.5 * dt * b2)
    a4, b4 = deriv(k + dt * a3, kd + dt * b3)
    return k + dt / 6 * (a1 + 2 * a2 + 2 * a3 + a4), kd + dt / 6 * (b1 + 2 * b2 + 2 * b3 + b4)


def _ref_wrench(robot, q):
    P = _par(robot)
    return ref.steady_state_wrench_curvature(_b(q), P["rest_length"], P["mass"], P["bend_stiffness"],
                                             P["axial_stiffness"], P["gravity"])[0]


def _ref_margins(robot, scenario, q):
    """numpy_feasible margins (batched over q (N, 3n)) of a robot and a scenario."""
    P = _par(robot)
    sc = {k: np.asarray(getattr(scenario, k), dtype=np.float64) for k in (
        "obstacles", "sphere_centers", "sphere_radii", "targets", "lower", "upper")}
    return nf.margins(
        _b(q), rest_length=P["rest_length"], mass=P["mass"], k_bend=P["bend_stiffness"],
        k_axial=P["axial_stiffness"], delta=P["delta"], lower=sc["lower"], upper=sc["upper"],
        obstacles=[(b[0], b[1]) for b in sc["obstacles"]],
        spheres=list(zip(sc["sphere_centers"], sc["sphere_radii"])),
        targets=[(b[0], b[1]) for b in sc["targets"]], g=P["gravity"], force_bound=P["force_bound"],
        singular_force=float(scenario.singular_force), clearance=scenario.clearance,
        body_points=scenario.body_points)


def _ref_min_margin(m):
    B = m["actuation"].shape[0]
    act = np.where(np.isnan(m["actuation"]), -np.inf, m["actuation"])
    return np.minimum(np.minimum(act.min(1), m["clearance"].reshape(B, -1).min(1, initial=np.inf)),
                      m["limits"].min(1))


def _ref_tip(robot, q):
    return ref.tip_position(_b(q), _par(robot)["rest_length"])


_ROTATIONS = ((13, 15, 26, 6), (17, 29, 16, 24))


def _threefry2x32(key, x0, x1):
    """Threefry-2x32 with 20 rounds (Salmon et al. 2011) on NumPy uint32 arrays."""
    k0, k1 = (np.atleast_1d(np.asarray(v, dtype=np.uint32)) for v in key)
    ks = (k0, k1, k0 ^ k1 ^ np.uint32(0x1BD11BDA))
    x0 = np.asarray(x0, dtype=np.uint32) + ks[0]
    x1 = np.asarray(x1, dtype=np.uint32) + ks[1]
    for i in range(5):
        for r in _ROTATIONS[i % 2]:
            x0 = x0 + x1
            x1 = (x1 << np.uint32(r)) | (x1 >> np.uint32(32 - r))
            x1 = x1 ^ x0
        x0 = x0 + ks[(i + 1) % 3]
        x1 = x1 + ks[(i + 2) % 3] + np.uint32(i + 1)
    return x0, x1


def test_numpy_threefry_known_answers():
    """The NumPy Threefry-2x32-20 above on the Random123 known-answer vectors."""
    for key, ctr, want in [((0, 0), (0, 0), (0x6B200159, 0x99BA4EFE)),
                           ((2**32 - 1,) * 2, (2**32 - 1,) * 2, (0x1CB996FC, 0xBB002BE7)),
                           ((0x13198A2E, 0x03707344), (0x243F6A88, 0x85A308D3), (0xC4923A9C, 0x483DF7A0))]:
        a, b = _threefry2x32(key, [ctr[0]], [ctr[1]])
        assert (int(a[0]), int(b[0])) == want


def _inclusion_samples(key, box, n_check=1000):
    """Alg. 2's samples j = 0 .. n_check - 1 of a box (docs of check_inclusion's sampler:
    ``lower + (upper - lower) u``, ``u = threefry_2x32(key, j m2 + arange(m2))[:3n] 2^-32``,
    the m2 counters split in halves as the two words)."""
    lb, ub = (np.asarray(b, dtype=np.float64) for b in box)
    m = lb.size
    m2 = m + m % 2
    c = (np.arange(n_check, dtype=np.uint64)[:, None] * m2 + np.arange(m2, dtype=np.uint64)).astype(np.uint32)
    a, b = _threefry2x32(np.asarray(jax.random.key_data(key)), c[:, : m2 // 2], c[:, m2 // 2:])
    bits = np.concatenate([a, b], axis=1)[:, :m]
    return lb + (ub - lb) * (bits.astype(np.float64) * 2.0**-32)


# --------------------------------------------------------------------------- model


def test_model_functions_with_defaults(robot):
    n = robot.n_segments
    P = _par(robot)
    L0 = P["rest_length"]
    q, qd = _rows(_Q_MODEL, n), _rows(_QD_MODEL, n)
    qn, qdn = np.asarray(q), np.asarray(qd)

    # charts: the reference chart change, and the round trip (phi in [0, 2 pi), theta > 0)
    k = p.to_curvature(q)
    np.testing.assert_allclose(k, ref.to_curvature(qn[None])[0], rtol=RTOL, atol=ATOL)
    np.testing.assert_allclose(p.from_curvature(k), qn, rtol=RTOL, atol=ATOL)

    # kinematics against the reference (paper chart, Sec. II-A)
    np.testing.assert_allclose(p.forward_kinematics(robot, q), ref.forward_kinematics(qn[None], L0)[0],
                               rtol=RTOL, atol=ATOL)
    np.testing.assert_allclose(p.tip_position(robot, q), _ref_tip(robot, qn)[0], rtol=RTOL, atol=ATOL)
    np.testing.assert_allclose(p.backbone(robot, q), ref.backbone_points(qn[None], L0, np.linspace(0, 1, 20))[0]
                               .reshape(-1, 3), rtol=RTOL, atol=ATOL)  # default num = 20
    np.testing.assert_allclose(p.check_points(robot, q), ref.check_points(qn[None], L0)[0], rtol=RTOL, atol=ATOL)
    np.testing.assert_allclose(p.segment_transform(q[:3], robot.rest_length[0]),  # default s = 1
                               ref.segment_transform(qn[None, :3], L0[0])[0], rtol=RTOL, atol=ATOL)

    # inertia: the reference, symmetric positive definite (theta != 0)
    B = np.asarray(p.mass_matrix(robot, q))
    np.testing.assert_allclose(B, _ref_mass(robot, qn)[0], rtol=RTOL, atol=ATOL)
    np.testing.assert_allclose(B, B.T, rtol=0, atol=1e-15 * np.abs(B).max())
    assert np.linalg.eigvalsh(B).min() > 1e-6
    G = np.asarray(p.gravity_vector(robot, q))
    np.testing.assert_allclose(G, _ref_gravity(robot, qn), rtol=RTOL, atol=ATOL)
    K_ref = ref.stiffness_matrix(P["bend_stiffness"], P["axial_stiffness"])
    np.testing.assert_array_equal(p.stiffness_matrix(robot), K_ref)

    # damping: zero for the default robot; the Rayleigh form for a damped copy (same
    # pytree structure: no recompilation)
    np.testing.assert_array_equal(p.damping_matrix(robot, q), np.zeros((3 * n, 3 * n)))
    damped = robot.replace(bend_damping=np.full(n, 0.05), axial_damping=np.full(n, 0.3))
    np.testing.assert_allclose(p.damping_matrix(damped, q), np.diag(_ref_stiffness_damping(damped, qn)[1]),
                               rtol=RTOL, atol=ATOL)

    # Coriolis: the Christoffel symbols of the reference B
    C = np.asarray(p.coriolis_matrix(robot, q, qd))
    np.testing.assert_allclose(C, _ref_coriolis(robot, qn, qdn), rtol=0, atol=FD_TOL)

    # energy: 1/2 qd^T B qd and gravity + elastic potential of the reference
    kin, pot = p.energy(robot, q, qd)
    np.testing.assert_allclose(kin, ref.kinetic_energy(qn[None], qdn[None], L0, P["mass"], robot.quad_order)[0],
                               rtol=1e-11, atol=0)
    np.testing.assert_allclose(kin, 0.5 * qdn @ B @ qdn, rtol=1e-11, atol=0)
    U = ref.potential_gravity(qn[None], L0, P["mass"], P["gravity"])[0] + \
        ref.elastic_energy(qn[None], P["bend_stiffness"], P["axial_stiffness"])[0]
    np.testing.assert_allclose(pot, U, rtol=RTOL, atol=ATOL)

    # forward dynamics: eq. 1 by substitution with the reference terms (damped robot, so
    # that every term is nonzero)
    tau = np.linspace(-0.5, 0.7, 3 * n)
    qdd = np.asarray(p.forward_dynamics(damped, q, qd, jnp.asarray(tau)))
    np.testing.assert_allclose(_ref_lhs(damped, qn, qdn, qdd), tau, rtol=0, atol=FD_TOL)

    # actuation maps (eq. 4-7) against the reference
    np.testing.assert_array_equal(p.chamber_matrix(0.2), ref.chamber_matrix(0.2))
    a = np.asarray(p.alpha(q[:3], robot.rest_length[0]))
    ainv = np.asarray(p.alpha_inv(q[:3], robot.rest_length[0]))
    np.testing.assert_allclose(a, ref.alpha(qn[None, :3], L0[0])[0], rtol=RTOL, atol=ATOL)
    np.testing.assert_allclose(ainv, ref.alpha_inv(qn[None, :3], L0[0])[0], rtol=RTOL, atol=ATOL)
    np.testing.assert_allclose(a @ ainv, np.eye(3), rtol=0, atol=ATOL)
    g = np.zeros((3 * n, 4 * n))
    for i in range(n):
        a_i = ref.alpha(qn[None, 3 * i:3 * i + 3], L0[i])[0]
        g[3 * i:3 * i + 3, 4 * i:4 * i + 4] = a_i @ ref.chamber_matrix(P["delta"][i])
    np.testing.assert_allclose(p.actuation_matrix(robot, q), g, rtol=RTOL, atol=ATOL)
    # compiler options: a dict on CPU devices (None elsewhere) that XLA accepts, as documented
    assert p.compiler_options() == (None if any(d.platform != "cpu" for d in jax.devices()) else
                                    p.compiler_options([jax.devices("cpu")[0]]))
    assert isinstance(p.compiler_options([jax.devices("cpu")[0]]), dict)
    x = np.linspace(0.0, 1.0, 3 * n)
    fn = jax.jit(lambda v: 2.0 * jnp.sin(v)).lower(x).compile(compiler_options=p.compiler_options())
    np.testing.assert_allclose(fn(x), 2.0 * np.sin(x), rtol=RTOL, atol=ATOL)


def test_allocation_with_defaults(robot):
    n = robot.n_segments
    P = _par(robot)
    D = P["delta"]
    q = _rows(_Q_REST, n)
    qn = np.asarray(q)
    null = np.array([1.0, 1.0, -1.0, -1.0]) / 2

    # steady state (eq. 18) against the reference, producible at q
    w = np.asarray(p.steady_state_wrench(robot, q))
    np.testing.assert_allclose(w, _ref_wrench(robot, qn), rtol=RTOL, atol=ATOL)
    margin = np.asarray(p.admissible_margin(robot, w))
    np.testing.assert_allclose(margin, ref.vacuum_margin(w, D), rtol=RTOL, atol=ATOL)
    assert (margin > 1.0).all()
    lower, upper = (np.asarray(b) for b in p.force_bounds(robot))
    np.testing.assert_array_equal(lower, np.full((n, 4), -np.inf))
    np.testing.assert_array_equal(upper, np.zeros((n, 4)))

    # allocation: M f = tau_xyz, f <= 0, least norm (moving along the null vector either
    # leaves the bounds or increases the norm), and it holds q at rest: g(q) f = K q + G
    f, feasible = (np.asarray(x) for x in p.allocate(robot, w))
    assert feasible.shape == (n,) and feasible.all()
    fs = f.reshape(n, 4)
    for i in range(n):
        M = ref.chamber_matrix(D[i])
        np.testing.assert_allclose(M @ fs[i], w[i], rtol=RTOL, atol=ATOL)
        for step in (1e-3, -1e-3):  # every solution of M f = tau_xyz is f + z null
            other = fs[i] + step * null
            assert other.max() > 0 or other @ other > fs[i] @ fs[i] + 0.5 * step**2
    assert f.max() <= 0
    held = ref.elastic_force(qn[None], P["bend_stiffness"], P["axial_stiffness"])[0] + _ref_gravity(robot, qn)
    np.testing.assert_allclose(np.asarray(p.actuation_matrix(robot, q)) @ f, held, rtol=0, atol=1e-11)

    # a wrench outside the vacuum cone (f_z > 0): not producible, margin < 0, forces
    # still within the bounds
    bad = w * np.array([1.0, 1.0, -1.0])
    f_bad, feasible_bad = (np.asarray(x) for x in p.allocate(robot, bad))
    m_bad = np.asarray(p.admissible_margin(robot, bad))
    np.testing.assert_allclose(m_bad, ref.vacuum_margin(bad, D), rtol=RTOL, atol=ATOL)
    assert (m_bad < 0).all() and not feasible_bad.any() and f_bad.max() <= 0

    # the force each wrench needs, and bounded chambers (same pytree: no recompilation)
    need = np.asarray(p.required_force(robot, w))
    np.testing.assert_allclose(need, nf.required_force(w, D), rtol=RTOL, atol=ATOL)
    for scale, ok in ((1 + 1e-9, True), (0.9, False)):
        F = need * scale
        bounded = robot.replace(force_bound=F)
        mb = np.asarray(p.admissible_margin(bounded, w))
        np.testing.assert_allclose(mb, nf._margin_at_bound(w, D, F), rtol=RTOL, atol=ATOL)
        fb, okb = (np.asarray(x) for x in p.allocate(bounded, w))
        assert (okb == ok).all() and ((mb >= 0) == ok).all()
        fb = fb.reshape(n, 4)
        assert (fb >= -F[:, None]).all() and (fb <= 0).all()
        if ok:  # it uses the force it needs, no more (docs of required_force)
            for i in range(n):
                np.testing.assert_allclose(ref.chamber_matrix(D[i]) @ fb[i], w[i], rtol=RTOL, atol=1e-11)
            np.testing.assert_allclose(-fb.min(axis=1), need, rtol=2e-9)

    # one segment: eq. 15 and the 81 active sets of a general layout agree
    f0, ok0 = p.allocate_segment(w[0], 0.2, -jnp.inf, 0.0)
    np.testing.assert_allclose(f0, fs[0], rtol=RTOL, atol=ATOL)
    assert bool(ok0)
    np.testing.assert_allclose(p.segment_margin(w[0], 0.2, -jnp.inf, 0.0), ref.vacuum_margin(w[0], 0.2),
                               rtol=RTOL, atol=ATOL)
    M = p.chamber_matrix_from_layout(p.PAPER_LAYOUT_ANGLES, [0.2] * 4)
    np.testing.assert_array_equal(M, ref.chamber_matrix(0.2))
    f_layout, ok_layout = p.allocate_layout(w[0], M, -jnp.inf, 0.0)
    np.testing.assert_allclose(f_layout, fs[0], rtol=1e-10, atol=1e-12)
    assert bool(ok_layout)


# --------------------------------------------------------------------------- control


def test_control_and_simulation_with_defaults(robot):
    n = robot.n_segments
    P = _par(robot)
    q_eq = _rows(_Q_REST, n)
    qn = np.asarray(q_eq)
    zero = jnp.zeros(3 * n)

    # default gains (docs of default_gains): from the reference B at the straight pose
    gains = p.default_gains(robot)
    b = np.diag(_ref_mass(robot, np.zeros(3 * n), "curvature")[0])
    K, Dd = _ref_stiffness_damping(robot, np.zeros(3 * n), "curvature")
    np.testing.assert_allclose(gains.kp, np.maximum(25 * b - K, 0), rtol=RTOL, atol=ATOL)
    np.testing.assert_allclose(gains.kd, np.maximum(10 * b - Dd, 0), rtol=RTOL, atol=ATOL)

    # paper chart -> curvature chart: k = to_curvature(q), kd = (dk/dq) qd; a reference
    # without derivatives is at rest
    qd = _rows(_QD_MODEL, n)
    state = p.state_from_paper(q_eq, qd)
    phi, th = qn[0::3], qn[1::3]
    dphi, dth, ddl = (np.asarray(qd)[i::3] for i in range(3))
    kd_ref = np.stack([dth * np.cos(phi) - th * np.sin(phi) * dphi,
                       dth * np.sin(phi) + th * np.cos(phi) * dphi, ddl], -1).reshape(-1)
    np.testing.assert_allclose(state.k, ref.to_curvature(qn[None])[0], rtol=RTOL, atol=ATOL)
    np.testing.assert_allclose(state.kd, kd_ref, rtol=RTOL, atol=ATOL)
    r_eq = p.reference_from_paper(q_eq)
    np.testing.assert_allclose(r_eq.k, state.k, rtol=RTOL, atol=ATOL)
    np.testing.assert_array_equal(r_eq.kd, np.zeros(3 * n))
    np.testing.assert_array_equal(r_eq.kdd, np.zeros(3 * n))
    k_eq = np.asarray(r_eq.k)

    # eq. 17 at its equilibrium: tau = K k + G(k), the reference wrench, allocated, and
    # g(k) f reproduces tau
    rest = p.State(r_eq.k, zero)
    f, info = p.control_forces(robot, gains, rest, r_eq, chart="curvature")
    held = K * k_eq + _ref_gravity(robot, k_eq, "curvature")
    np.testing.assert_allclose(info.tau, held, rtol=RTOL, atol=ATOL)
    np.testing.assert_allclose(info.tau_xyz, _ref_wrench(robot, qn), rtol=1e-11, atol=1e-11)
    np.testing.assert_allclose(info.margin, ref.vacuum_margin(np.asarray(info.tau_xyz), P["delta"]), rtol=RTOL,
                               atol=ATOL)
    assert np.asarray(info.feasible).all() and np.asarray(f).max() <= 0
    g = _ref_g_curvature(robot, k_eq)
    np.testing.assert_allclose(p.applied_forces(robot, r_eq.k, f), g @ np.asarray(f), rtol=RTOL, atol=ATOL)
    np.testing.assert_allclose(g @ np.asarray(f), held, rtol=0, atol=1e-11)

    # eq. 17 off the equilibrium (reference at rest): PD terms plus G at the state
    k_off = k_eq + 0.02 * np.cos(np.arange(3 * n))
    kd_off = np.asarray(kd_ref)
    _, info_off = p.control_forces(robot, gains, p.State(jnp.asarray(k_off), jnp.asarray(kd_off)), r_eq,
                                   chart="curvature")
    want = np.asarray(gains.kp) * (k_eq - k_off) - np.asarray(gains.kd) * kd_off + K * k_eq + \
        _ref_gravity(robot, k_off, "curvature")
    np.testing.assert_allclose(info_off.tau, want, rtol=RTOL, atol=ATOL)

    # eq. 17 with a moving reference on a damped robot: every term of the controller
    damped = robot.replace(bend_damping=np.full(n, 0.05), axial_damping=np.full(n, 0.3))
    kr, kdr, kddr = k_eq, 0.3 * np.sin(np.arange(3 * n) + 1.0), 0.5 * np.cos(np.arange(3 * n))
    tau_pd = p.pd_compensation(damped, gains, jnp.asarray(k_off), jnp.asarray(kd_off), jnp.asarray(kr),
                               jnp.asarray(kdr), jnp.asarray(kddr), chart="curvature")
    Kd, Ddd = _ref_stiffness_damping(damped, k_off, "curvature")
    want = (np.asarray(gains.kp) * (kr - k_off) + np.asarray(gains.kd) * (kdr - kd_off) + Kd * kr + Ddd * kdr
            + _ref_mass(damped, k_off, "curvature")[0] @ kddr + _ref_coriolis(damped, k_off, kd_off, "curvature") @ kdr
            + _ref_gravity(damped, k_off, "curvature"))
    np.testing.assert_allclose(tau_pd, want, rtol=0, atol=FD_TOL)

    # the plant: eq. 1 by substitution, and one RK4 step against a NumPy RK4 of the
    # reference dynamics
    f_any = -0.5 - 0.25 * np.cos(np.arange(4 * n))
    x_off = p.State(jnp.asarray(k_off), jnp.asarray(kd_off))
    der = p.plant_derivative(robot, x_off, jnp.asarray(f_any))
    np.testing.assert_array_equal(der.k, kd_off)
    tau_f = _ref_g_curvature(robot, k_off) @ f_any
    np.testing.assert_allclose(_ref_lhs(robot, k_off, kd_off, np.asarray(der.kd), "curvature"), tau_f, rtol=0,
                               atol=FD_TOL)
    dt = 1e-3
    nxt = p.rk4_step(robot, x_off, jnp.asarray(f_any), dt)
    k1, kd1 = _ref_rk4(robot, k_off, kd_off, f_any, dt)
    np.testing.assert_allclose(nxt.k, k1, rtol=0, atol=1e-13)
    np.testing.assert_allclose(nxt.kd, kd1, rtol=0, atol=FD_TOL * dt * 10)

    # simulate with its defaults (reference: the straight pose at rest, t0 = 0): the same
    # steps as control_forces then rk4_step in a Python loop
    steps = 20
    ctrl = p.PDController(gains)
    traj = p.simulate(robot, ctrl, x_off, dt=dt, n_steps=steps)
    assert bool(traj.finite)
    np.testing.assert_allclose(traj.t, dt * np.arange(steps + 1), rtol=RTOL, atol=ATOL)
    np.testing.assert_array_equal(traj.reference.k, np.zeros((steps, 3 * n)))
    x = x_off
    straight = p.Reference(zero, zero, zero)
    for i in range(steps):
        np.testing.assert_allclose(traj.k[i], x.k, rtol=1e-12, atol=1e-13)
        np.testing.assert_allclose(traj.kd[i], x.kd, rtol=1e-12, atol=1e-11)
        fi, _ = p.control_forces(robot, gains, x, straight, chart="curvature")
        np.testing.assert_allclose(traj.f[i], fi, rtol=1e-11, atol=1e-11)
        x = p.rk4_step(robot, x, traj.f[i], dt)
    np.testing.assert_allclose(traj.k[-1], x.k, rtol=1e-12, atol=1e-13)

    # and the closed loop at its reference equilibrium rests there (same executable)
    traj_eq = p.simulate(robot, ctrl, rest, dt=dt, n_steps=steps, reference=r_eq)
    np.testing.assert_allclose(traj_eq.k, np.broadcast_to(k_eq, (steps + 1, 3 * n)), rtol=0, atol=1e-12)
    np.testing.assert_allclose(traj_eq.kd, np.zeros((steps + 1, 3 * n)), rtol=0, atol=1e-12)
    np.testing.assert_allclose(traj_eq.f, np.broadcast_to(f, (steps, 4 * n)), rtol=0, atol=1e-12)
    assert np.asarray(traj_eq.info.feasible).all()

    # trajectories (paper Sec. VI-B): the linear profile, the quintic 10 t^3 - 15 t^4 +
    # 6 t^5 (default of waypoint_trajectory), held before and after the move
    q0 = q_eq
    dq = 0.05
    lin = p.linear_trajectory(q0, q0 + dq, 1.0)
    for t, s in ((-0.5, 0.0), (0.0, 0.0), (0.25, 0.25), (0.5, 0.5), (1.0, 1.0), (1.5, 1.0)):
        np.testing.assert_allclose(lin(t), qn + dq * s, rtol=RTOL, atol=ATOL)
    quintic = p.quintic_trajectory(q0, q0 + dq, 1.0)
    way = p.waypoint_trajectory(jnp.stack([q0, q0 + dq]), move_time=1.0)
    for t in (0.0, 0.25, 0.7, 1.0):
        np.testing.assert_allclose(quintic(t), qn + dq * _s_quintic(t), rtol=RTOL, atol=ATOL)
        np.testing.assert_allclose(way(t), qn + dq * _s_quintic(t), rtol=RTOL, atol=ATOL)
    np.testing.assert_array_equal(way.arrival_times, [0.0, 1.0])
    assert way.duration == 1.0

    # trajectory_reference (default: paper chart): the chain rule through to_curvature,
    # by hand, on the quintic path at t = 0.25
    t = 0.25
    r = p.trajectory_reference(quintic)(t)
    qt = qn + dq * _s_quintic(t)
    v, acc = dq * (30 * t**2 - 60 * t**3 + 30 * t**4), dq * (60 * t - 180 * t**2 + 120 * t**3)
    ph, th = qt[0::3], qt[1::3]
    c, s = np.cos(ph), np.sin(ph)
    kd_t = np.stack([v * c - th * s * v, v * s + th * c * v, np.full(n, v)], -1).reshape(-1)
    kdd_t = np.stack([acc * c - 2 * v * s * v - th * c * v**2 - th * s * acc,
                      acc * s + 2 * v * c * v - th * s * v**2 + th * c * acc, np.full(n, acc)], -1).reshape(-1)
    np.testing.assert_allclose(r.k, ref.to_curvature(qt[None])[0], rtol=RTOL, atol=ATOL)
    np.testing.assert_allclose(r.kd, kd_t, rtol=RTOL, atol=ATOL)
    np.testing.assert_allclose(r.kdd, kdd_t, rtol=RTOL, atol=ATOL)


# --------------------------------------------------------------------------- feasibility


def test_feasibility_functions_with_defaults(robot, tmp_path):
    n = robot.n_segments
    m = 3 * n
    sc = p.make_scenario(robot)
    # the documented defaults of make_scenario: nothing but the robot's limits
    assert (sc.n_obstacles, sc.n_spheres, sc.n_targets, sc.n_target_configurations) == (0, 0, 0, 0)
    np.testing.assert_array_equal(sc.lower, robot.lower)
    np.testing.assert_array_equal(sc.upper, robot.upper)
    assert (sc.clearance, sc.body_points, float(sc.singular_force)) == ("points", 16, p.SINGULAR_FORCE)

    # margins of one configuration against numpy_feasible: the default scenario, and one
    # with an obstacle around the first mid check point and a target box around the tip
    # (padded to the same kernel)
    q = _rows(_Q_REST, n)
    qn = np.asarray(q)
    mid, tip = ref.check_points(qn[None], _par(robot)["rest_length"])[0][[0, -1]]
    sc_obs = p.make_scenario(robot, obstacles=[(mid - 0.05, mid + 0.05)], targets=[(tip - 0.01, tip + 0.01)])
    for scenario, feasible in ((sc, True), (sc_obs, False)):
        mg = p.config_margins(robot, scenario, q)
        want = _ref_margins(robot, scenario, qn)
        for field in ("actuation", "clearance", "target", "limits", "max_force"):
            np.testing.assert_allclose(getattr(mg, field), want[field][0], rtol=1e-11, atol=ATOL, err_msg=field)
        assert bool(p.is_feasible(mg)) == bool(nf.is_feasible(want)[0]) == feasible
        np.testing.assert_allclose(p.min_margin(mg), _ref_min_margin(want)[0], rtol=1e-11, atol=ATOL)
        np.testing.assert_array_equal(p.targets_reached(mg), want["target"][0] >= 0)
    assert p.targets_reached(p.config_margins(robot, sc, q)).shape == (0,)
    assert bool(p.targets_reached(p.config_margins(robot, sc_obs, q))[0])

    # Alg. 2 with its defaults (1000 samples): the verdict, worst margin and largest
    # force of the same samples evaluated by numpy_feasible, on a box that is feasible,
    # the same box with chambers too weak for it, and a box straddling theta = pi
    box, box_pi = _box(_BOX, n), _box(_BOX_PI, n)
    key = jax.random.key(0)
    weak = robot.replace(force_bound=np.full(n, 5.0))  # every sample needs > 5.8 N
    for rob, b, included in ((robot, box, True), (weak, box, False), (robot, box_pi, False)):
        inc = p.check_inclusion(key, rob, sc, b)
        want = _ref_margins(rob, sc, _inclusion_samples(key, b))
        ok = nf.is_feasible(want)
        assert bool(inc.included) == bool(inc.all_feasible) == bool(ok.all()) == included
        assert bool(inc.contains) and bool(inc.within_limits) and inc.reached.shape == (0,)
        np.testing.assert_allclose(inc.worst_margin, _ref_min_margin(want).min(), rtol=1e-10)
        np.testing.assert_allclose(inc.max_force, np.nanmax(want["max_force"]), rtol=1e-10)
        assert included or ok.mean() == 0.0  # clearly infeasible: every sample

    # deterministic points: corners (every lb/ub combination), face centres (lower face
    # first per coordinate), centre; the aligned points of their docstring
    lb, ub = (np.asarray(x) for x in box)
    mid_b = 0.5 * (lb + ub)
    pts = p.box_points(box)
    assert pts.shape == (2**m + 2 * m + 1, m)
    corners = pts[: 2**m]
    assert np.all((corners == lb) | (corners == ub)) and len(np.unique(corners, axis=0)) == 2**m
    faces = np.repeat(mid_b[None], 2 * m, axis=0)
    faces[0::2][np.arange(m), np.arange(m)] = lb
    faces[1::2][np.arange(m), np.arange(m)] = ub
    np.testing.assert_allclose(pts[2**m:-1], faces, rtol=0, atol=1e-15)
    np.testing.assert_allclose(pts[-1], mid_b, rtol=0, atol=1e-15)
    al = p.aligned_points(box)
    assert al.shape == (32, m)  # 16 bending directions x (all dL low, all dL high)
    for j in range(32):
        phi = np.clip(2 * np.pi * (j // 2) / 16, lb[0::3], ub[0::3])
        want = np.stack([phi, ub[1::3], (lb if j % 2 == 0 else ub)[2::3]], -1).reshape(-1)
        np.testing.assert_allclose(al[j], want, rtol=0, atol=1e-15)

    # singular angles (nonzero multiples of pi) in a theta interval
    assert p.singular_inside(robot, box) is False
    assert p.singular_inside(robot, box_pi) is True
    th = lambda lo, hi: p.Box(np.tile([0.2, lo, -0.4], n), np.tile([0.6, hi, -0.3], n))
    assert p.singular_inside(robot, th(0.0, 0.1)) is False  # 0 is not singular
    assert p.singular_inside(robot, th(3.2, 6.2)) is False
    assert p.singular_inside(robot, th(3.2, 6.3)) is True  # 2 pi

    pts3 = np.array([[0.0, 0.0, 0.0], [1.5, 1.2, 1.9], [2.5, 1.5, 1.5], [3.0, 3.0, 3.0], [1.0, 1.5, 2.0]])
    obstacle = np.array([[1.0, 1.0, 1.0], [2.0, 2.0, 2.0]])
    np.testing.assert_allclose(p.box_signed_distance(jnp.asarray(pts3), jnp.asarray(obstacle)),
                               nf.box_signed_distance(pts3, obstacle[0], obstacle[1]), rtol=RTOL, atol=ATOL)

    # Alg. 1's trial box (default mode "paper"): jax.random.fold_in(key, t), split into
    # box and check keys, u = bits(box key, (2, 3n)) 2^-32, lb = lo + (hi - lo) u0,
    # ub = lb + (hi - lb) u1
    lo, hi = np.asarray(sc.lower), np.asarray(sc.upper)
    for trial in (0, 7):
        t_lb, t_ub, t_key = p.trial_box(key, sc, trial)
        box_key, check_key = jax.random.split(jax.random.fold_in(key, trial))
        u = np.asarray(jax.random.bits(box_key, (2, m), jnp.uint32)).astype(np.float64) * 2.0**-32
        want_lb = lo + (hi - lo) * u[0]
        np.testing.assert_allclose(t_lb, want_lb, rtol=1e-15, atol=0)
        np.testing.assert_allclose(t_ub, want_lb + (hi - want_lb) * u[1], rtol=1e-15, atol=0)
        np.testing.assert_array_equal(t_key, jax.random.key_data(check_key))

    # tip workspace: the tips (reference kinematics) of the uniform samples
    # lb + u (ub - lb), u = jax.random.uniform(key, (n_samples, 3n)); voxel count
    ws = np.asarray(p.tip_workspace(key, robot, box, n_samples=1000))
    u = np.asarray(jax.random.uniform(key, (1000, m), dtype=jnp.float64))
    np.testing.assert_allclose(ws, _ref_tip(robot, lb + u * (ub - lb)), rtol=RTOL, atol=ATOL)
    for voxel in (0.05, 0.005):  # the default edge, and one that splits the workspace into many cells
        cells = {tuple(c) for c in np.floor(ws / voxel).astype(int)}
        got = p.voxel_volume(ws) if voxel == 0.05 else p.voxel_volume(ws, voxel)
        assert got == pytest.approx(len(cells) * voxel**3, rel=1e-12)
    few = np.array([[0.01, 0.01, 0.01], [0.04, 0.02, 0.03], [0.051, 0.0, 0.0], [-0.01, 0.0, 0.0]])
    assert p.voxel_volume(few) == pytest.approx(3 * 0.05**3, rel=1e-12)  # cells (0,0,0), (1,0,0), (-1,0,0)

    # constrained IK with its defaults: a target reachable inside the box (the tip of a
    # configuration of the box) is reached to IKOptions().tol, by a configuration of the box
    tol = p.IKOptions().tol
    q_in = lb + np.tile([0.3, 0.7, 0.4], n) * (ub - lb)
    x_ref = _ref_tip(robot, q_in)[0]
    ik = p.constrained_ik(robot, box, jnp.asarray(x_ref), jnp.asarray(mid_b))
    qik = np.asarray(ik.q)
    assert int(ik.status) == p.IK_REACHED and bool(ik.reached)
    assert np.all(qik >= lb) and np.all(qik <= ub)
    np.testing.assert_allclose(ik.tip, _ref_tip(robot, qik)[0], rtol=RTOL, atol=ATOL)
    assert np.linalg.norm(_ref_tip(robot, qik)[0] - x_ref) <= tol
    np.testing.assert_allclose(ik.error, np.linalg.norm(np.asarray(ik.tip) - x_ref), rtol=1e-9, atol=1e-15)

    # plan_waypoints with its defaults (quintic, no dwell, t_start 0): starts at clip(q0),
    # passes through every IK solution at its arrival time, every target reached
    q_out = lb + np.tile([-0.5, 0.5, 1.5], n) * (ub - lb)  # phi below, dL above the box
    targets = np.stack([x_ref, _ref_tip(robot, lb + np.tile([0.8, 0.2, 0.6], n) * (ub - lb))[0]])
    plan, pik = p.plan_waypoints(robot, box, jnp.asarray(targets), jnp.asarray(q_out), move_time=1.0)
    assert np.asarray(pik.reached).all() and (np.asarray(pik.status) == p.IK_REACHED).all()
    w = np.asarray(plan.waypoints)
    assert w.shape == (3, m)
    np.testing.assert_array_equal(w[0], np.clip(q_out, lb, ub))
    np.testing.assert_array_equal(w[1:], pik.q)
    assert np.all(w >= lb) and np.all(w <= ub)
    np.testing.assert_array_equal(plan.arrival_times, [0.0, 1.0, 2.0])
    for j, t in enumerate(plan.arrival_times):
        np.testing.assert_allclose(plan(t), w[j], rtol=0, atol=1e-15)
    np.testing.assert_allclose(plan(1.25), w[1] + _s_quintic(0.25) * (w[2] - w[1]), rtol=RTOL, atol=ATOL)
    tips = _ref_tip(robot, w[1:])
    assert np.all(np.linalg.norm(tips - targets, axis=1) <= tol)

    # an empty scenario file: the paper's robot and make_scenario's defaults for it
    path = tmp_path / "s.toml"
    path.write_text("")
    r_file, s_file = p.load_scenario(path)
    paper = p.paper_robot()
    for field in ("rest_length", "mass", "bend_stiffness", "axial_stiffness", "bend_damping", "axial_damping",
                  "delta", "force_bound", "radius", "gravity", "lower", "upper"):
        np.testing.assert_array_equal(getattr(r_file, field), getattr(paper, field), err_msg=field)
    assert (r_file.actuation, r_file.quad_order, r_file.n_segments) == ("vacuum", paper.quad_order, 3)
    np.testing.assert_array_equal(r_file.upper, np.tile([2 * np.pi, 2 * np.pi, 0.0], 3))
    s_paper = p.make_scenario(paper)
    for field in ("obstacles", "sphere_centers", "sphere_radii", "targets", "target_configurations", "lower",
                  "upper", "singular_force"):
        a, b = np.asarray(getattr(s_file, field)), np.asarray(getattr(s_paper, field))
        assert a.shape == b.shape, field
        np.testing.assert_array_equal(a, b, err_msg=field)
    assert (s_file.clearance, s_file.body_points) == (s_paper.clearance, s_paper.body_points) == ("points", 16)

    assert p.ik_status_message(p.IK_REACHED) == p.Status.REACHED.message
    assert p.ik_status_message(p.IK_NOT_REACHED) == p.Status.NOT_REACHED.message
    assert p.ik_status_message(p.IK_NOT_REACHED) != p.ik_status_message(p.IK_REACHED)


# --------------------------------------------------------------------------- searches


def _assert_no_violation(robot, scenario, result, seed, n_samples=2000):
    """numpy_feasible finds every corner, face centre, aligned point and ``n_samples``
    fresh uniform samples of the result's box feasible."""
    lb, ub = (np.asarray(x, dtype=np.float64) for x in result.box)
    rng = np.random.default_rng(seed)
    qs = np.concatenate([p.box_points((lb, ub)), p.aligned_points((lb, ub)),
                         lb + (ub - lb) * rng.random((n_samples, lb.size))])
    ok = nf.is_feasible(_ref_margins(robot, scenario, qs))
    assert ok.all(), qs[~ok][:3]


@pytest.mark.slow
def test_searches_with_full_defaults(robot):
    """find_feasible_box, certify_box and grow_box with every default (the paper's
    1000 x 1000 budget, 10^6 certification samples, grow_box's priced budget and its
    own anchor), checked against independent facts: Alg. 1's box is the trial box it
    reports and numpy_feasible finds its 1000 check samples feasible; grow_box's box
    contains its anchor (feasible for numpy_feasible), is certified, and numpy_feasible
    finds no violation on fresh samples of it."""
    sc = p.make_scenario(robot)
    lo, hi = np.asarray(sc.lower), np.asarray(sc.upper)
    key = jax.random.key(0)
    res = p.find_feasible_box(key, robot, sc)
    if res.status == p.Status.FOUND:
        t_lb, t_ub, t_key = p.trial_box(key, sc, res.index)
        np.testing.assert_array_equal(res.box.lower, t_lb)
        np.testing.assert_array_equal(res.box.upper, t_ub)
        assert np.all(lo <= res.box.lower) and np.all(res.box.lower <= res.box.upper) and np.all(res.box.upper <= hi)
        d = np.asarray(res.box.upper) - np.asarray(res.box.lower)
        assert res.objective == pytest.approx(0.5 * d @ d, rel=1e-12)
        assert 1 <= res.n_accepted <= res.n_checked <= 1000
        samples = _inclusion_samples(jax.random.wrap_key_data(np.asarray(t_key)), res.box)
        assert nf.is_feasible(_ref_margins(robot, sc, samples)).all()
    else:  # every trial was checked (none had an optimum to beat) and failed: for the
        # first trials, numpy_feasible finds an infeasible check sample too
        assert res.status == p.Status.NO_CANDIDATE and res.index == -1 and res.objective == -np.inf
        assert np.isnan(res.box.lower).all() and res.n_accepted == 0 and res.n_checked == 1000
        for trial in range(4):
            t_lb, t_ub, t_key = p.trial_box(key, sc, trial)
            samples = _inclusion_samples(jax.random.wrap_key_data(np.asarray(t_key)), (t_lb, t_ub))
            assert not nf.is_feasible(_ref_margins(robot, sc, samples)).all()
    g = p.grow_box(key, robot, sc)
    assert g.status == p.Status.FOUND and g.anchor is not None
    assert np.all(g.box.lower <= g.anchor) and np.all(g.anchor <= g.box.upper)
    assert np.all(lo <= g.box.lower) and np.all(g.box.upper <= hi) and g.objective > 0
    assert nf.is_feasible(_ref_margins(robot, sc, g.anchor)).all()
    c = p.certify_box(jax.random.key(1), robot, sc, g)
    assert c.certified and c.status == p.Status.CERTIFIED and c.n_samples >= 10**6, c
    _assert_no_violation(robot, sc, g, seed=1)


def test_grow_box_finds_its_own_anchor_one_segment():
    """No anchor, no target: grow_box picks a feasible sample as its anchor, reports
    it and returns a box inside the limits that contains it and passes a certification;
    numpy_feasible finds the anchor feasible and no violation on the box's corners,
    faces, aligned points and fresh samples."""
    robot = ROBOTS["one_segment"]
    sc = p.make_scenario(robot, obstacles=[((0.3, -1.0, 0.0), (0.6, 1.0, 2.0))])
    g = p.grow_box(
        jax.random.key(2),
        robot,
        sc,
        options=p.GrowOptions(final=p.CertifyOptions(n_samples=512, n_pgd_steps=20, n_starts=2)),
    )
    assert g.status == p.Status.FOUND and g.anchor is not None
    assert np.all(g.box.lower <= g.anchor) and np.all(g.anchor <= g.box.upper) and g.objective > 0
    assert np.all(np.asarray(sc.lower) <= g.box.lower) and np.all(g.box.upper <= np.asarray(sc.upper))
    assert g.n_evaluated == sum(g.counts.values()) > 0  # the budget spent, by kind (GrowResult docs)
    want = _ref_margins(robot, sc, g.anchor)
    assert nf.is_feasible(want).all() and bool(p.is_feasible(p.config_margins(robot, sc, jnp.asarray(g.anchor))))
    c = p.certify_box(jax.random.key(3), robot, sc, g, options=p.CertifyOptions(n_samples=2**14))
    assert c.certified, c
    _assert_no_violation(robot, sc, g, seed=3)
