"""pccjax against the independent NumPy reference (tests/numpy_reference.py).

Part 1 checks the reference itself without pccjax (finite differences, geometry,
two independent kinematic formulations, closed forms), so that a bug shared by both
implementations is unlikely. Part 2 compares pccjax with the reference on 1000 random
configurations per robot (float64), plus a batch with tiny and zero bending angles.
The dynamics comparisons skip until pccjax provides ``mass_matrix``,
``gravity_vector`` and ``energy``.
"""

import jax

jax.config.update("jax_enable_x64", True)

import functools  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402

import numpy_reference as ref  # noqa: E402
import pccjax  # noqa: E402

N_SAMPLES = 1000
TWO_PI = 2 * np.pi
# Bending angles that exercise the removable singularities and the branch switches of
# both implementations (pccjax switches at theta^2 = 1, the reference at theta^2 = 2).
SPECIAL_THETAS = np.array(
    [0.0, 0.0, 1e-300, 1e-200, 1e-16, 1e-15, 1e-12, 1e-9, 1e-8, 1e-6, 1e-5, 1e-4,
     1e-3, 1e-2, 0.1, 0.5, 0.999, 1.0, 1.001, 1.4142, 1.41421356237, 1.415, 2.0,
     np.pi, TWO_PI]
)


# ---------------------------------------------------------------------------------------
# Configurations and robots
# ---------------------------------------------------------------------------------------


def sample_q(rng, n, size=N_SAMPLES, tiny=False):
    """(size, 3n): phi, theta in [0, 2 pi], dL in [-0.5, 0]; ``tiny``: special thetas."""
    phi = rng.uniform(0.0, TWO_PI, (size, n))
    if tiny:
        theta = rng.choice(SPECIAL_THETAS, (size, n))
    else:
        theta = rng.uniform(0.0, TWO_PI, (size, n))
    dl = rng.uniform(-0.5, 0.0, (size, n))
    return np.stack([phi, theta, dl], axis=-1).reshape(size, 3 * n)


def _random_robot():
    rng = np.random.default_rng(20240611)
    return pccjax.make_robot(
        4,
        rest_length=rng.uniform(0.6, 1.6, 4),
        mass=rng.uniform(0.1, 1.0, 4),
        bend_stiffness=rng.uniform(0.05, 0.5, 4),
        axial_stiffness=rng.uniform(50.0, 200.0, 4),
        gravity=(0.7, -1.3, -9.81),
        quad_order=7,
    )


ROBOTS = {"paper": pccjax.paper_robot, "random4": _random_robot}


@functools.lru_cache(maxsize=None)
def robot_case(name):
    """(robot, params dict of NumPy arrays) for a robot name."""
    robot = ROBOTS[name]()
    params = dict(
        L0=np.asarray(robot.rest_length, dtype=np.float64),
        mass=np.asarray(robot.mass, dtype=np.float64),
        k_bend=np.asarray(robot.bend_stiffness, dtype=np.float64),
        k_axial=np.asarray(robot.axial_stiffness, dtype=np.float64),
        g=np.asarray(robot.gravity, dtype=np.float64),
        n=robot.n_segments,
        quad_order=int(robot.quad_order),
    )
    return robot, params


@functools.lru_cache(maxsize=None)
def configs(name, kind):
    _, p = robot_case(name)
    seed = {"paper": 1, "random4": 2}[name] * 10 + {"random": 0, "tiny": 1}[kind]
    return sample_q(np.random.default_rng(seed), p["n"], tiny=(kind == "tiny"))


CASES = [(r, k) for r in ROBOTS for k in ("random", "tiny")]


@functools.lru_cache(maxsize=None)
def batched(fn_name, name, chart="paper"):
    """jit(vmap) of ``pccjax.<fn_name>(robot, q, chart=chart)`` over q, for robot ``name``.

    Cached, so that the random and the tiny batches share one compilation.
    """
    fn = getattr(pccjax, fn_name)
    robot, _ = robot_case(name)
    return jax.jit(jax.vmap(lambda q: fn(robot, q, chart=chart)))


@functools.lru_cache(maxsize=None)
def batched_energy(name):
    robot, _ = robot_case(name)
    return jax.jit(jax.vmap(lambda q, qd: pccjax.energy(robot, q, qd)))


# Per-segment functions, batched over (q_i, rest_length) pairs; compiled once per shape.
_segment_transform = jax.jit(jax.vmap(pccjax.segment_transform, in_axes=(0, None, 0)))
_alpha = {
    chart: jax.jit(jax.vmap(lambda x, l, chart=chart: pccjax.alpha(x, l, chart=chart)))
    for chart in ("paper", "curvature")
}
_alpha_inv = {
    chart: jax.jit(jax.vmap(lambda x, l, chart=chart: pccjax.alpha_inv(x, l, chart=chart)))
    for chart in ("paper", "curvature")
}


@functools.lru_cache(maxsize=None)
def ref_mass_matrix(name, kind):
    _, p = robot_case(name)
    return ref.mass_matrix(configs(name, kind), p["L0"], p["mass"], p["quad_order"])


def rel_err(a, b, axes):
    """max |a - b| / max |b| per sample (over ``axes``)."""
    a, b = np.asarray(a), np.asarray(b)
    return np.abs(a - b).max(axis=axes) / np.abs(b).max(axis=axes)


def segments(q, n):
    return np.asarray(q).reshape(len(q), n, 3)


# ---------------------------------------------------------------------------------------
# Part 1: the reference on its own
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("name,kind", CASES)
def test_ref_frames_are_rigid_transforms(name, kind):
    _, p = robot_case(name)
    T = ref.forward_kinematics(configs(name, kind), p["L0"])
    R = T[..., :3, :3]
    eye = np.broadcast_to(np.eye(3), R.shape)
    np.testing.assert_allclose(np.swapaxes(R, -1, -2) @ R, eye, atol=1e-14)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-14)
    bottom = np.broadcast_to([0.0, 0, 0, 1], T.shape[:-2] + (4,))
    np.testing.assert_array_equal(T[..., 3, :], bottom)
    np.testing.assert_array_equal(T[:, 0], np.broadcast_to(np.eye(4), T[:, 0].shape))


def test_ref_straight_configuration():
    L0 = np.array([1.0, 0.5, 2.0])
    q = np.zeros((1, 9))
    q[0, 2::3] = [-0.1, 0.0, -0.5]
    np.testing.assert_allclose(ref.tip_position(q, L0), [[0.0, 0.0, 0.9 + 0.5 + 1.5]], atol=1e-15)
    np.testing.assert_allclose(
        ref.check_points(q, L0)[0, :, 2], [0.45, 0.9, 1.15, 1.4, 2.15, 2.9], atol=1e-15
    )


def test_ref_planar_arc_geometry():
    """A quarter circle bent towards -x (phi = 0): tip at L/theta (-1, 0, 1) (cos-1 = -1)."""
    L, th = 1.3, np.pi / 2
    q = np.array([[0.0, th, 0.0]])
    np.testing.assert_allclose(ref.tip_position(q, [L]), [[-L / th, 0.0, L / th]], atol=1e-15)
    # phi = pi/2 bends towards -y; tip z-axis = tangent of the arc.
    q = np.array([[np.pi / 2, th, 0.0]])
    T = ref.forward_kinematics(q, [L])[0, 1]
    np.testing.assert_allclose(T[:3, 3], [0.0, -L / th, L / th], atol=1e-15)
    np.testing.assert_allclose(T[:3, 2], [0.0, -1.0, 0.0], atol=1e-15)


@pytest.mark.parametrize("kind", ["random", "tiny"])
def test_ref_arc_is_unit_speed_and_frames_follow_tangent(kind):
    """d t(s)/ds = L R(s) e_z: frames stay tangent, the arc has length L (complex step in s)."""
    rng = np.random.default_rng(3)
    qi = sample_q(rng, 1, size=300, tiny=(kind == "tiny"))
    L = 0.8 + qi[:, 2]
    s = rng.uniform(0.0, 1.0, 300)
    _, dt = ref.segment_rt(qi[:, 0], qi[:, 1], L, s + 1j * ref.H_STEP)
    R, _ = ref.segment_rt(qi[:, 0], qi[:, 1], L, s)
    np.testing.assert_allclose(dt.imag / ref.H_STEP, L[:, None] * R[:, :, 2], atol=1e-14)


@pytest.mark.parametrize("name,kind", CASES)
def test_ref_two_kinematic_formulations_agree(name, kind):
    """Paper chart (entries of Sec. II-A) vs SE(3) exponential in the curvature chart."""
    _, p = robot_case(name)
    q = configs(name, kind)
    k = ref.to_curvature(q)
    np.testing.assert_allclose(
        ref.forward_kinematics_curvature(k, p["L0"]), ref.forward_kinematics(q, p["L0"]), atol=1e-13
    )
    s = np.linspace(0.0, 1.0, 5)
    np.testing.assert_allclose(
        ref.backbone_points_curvature(k, p["L0"], s), ref.backbone_points(q, p["L0"], s), atol=1e-13
    )


def test_ref_complex_step_matches_central_differences():
    _, p = robot_case("random4")
    q = configs("random4", "random")[:100]
    d = q.shape[1]
    eps = 1e-6
    E = np.eye(d) * eps

    def fd(f):
        return np.stack([(f(q + E[k]) - f(q - E[k])) / (2 * eps) for k in range(d)], axis=-1)

    def tip(x):
        return ref.tip_position(x, p["L0"])

    def U(x):
        return ref.potential_gravity(x, p["L0"], p["mass"], p["g"])

    np.testing.assert_allclose(ref.complex_step_jacobian(tip, q), fd(tip), atol=1e-8)
    np.testing.assert_allclose(ref.gravity_vector(q, p["L0"], p["mass"], p["g"]), fd(U), atol=1e-7)


def test_ref_centroid_quadrature_matches_closed_form():
    _, p = robot_case("random4")
    for kind in ("random", "tiny"):
        q = configs("random4", kind)
        np.testing.assert_allclose(
            ref.segment_centroids(q, p["L0"]),
            ref.segment_centroids_closed_form(q, p["L0"]),
            atol=1e-14,
        )


def test_ref_mass_matrix_properties_and_kinetic_energy():
    """B symmetric PSD; 1/2 qd B qd equals the kinetic energy from finite-difference
    velocities of the quadrature points (independent of the complex step)."""
    _, p = robot_case("random4")
    rng = np.random.default_rng(4)
    q = configs("random4", "random")[:200]
    qd = rng.normal(size=q.shape)
    Bq = ref.mass_matrix(q, p["L0"], p["mass"], p["quad_order"])
    np.testing.assert_allclose(Bq, np.swapaxes(Bq, 1, 2), atol=1e-15)
    assert np.linalg.eigvalsh(Bq).min() > -1e-12
    s, w = ref.gauss_legendre_01(p["quad_order"])
    np.testing.assert_allclose(w.sum(), 1.0, rtol=1e-15)
    eps = 1e-6
    v = ref.backbone_points(q + eps * qd, p["L0"], s)
    v = v - ref.backbone_points(q - eps * qd, p["L0"], s)
    v /= 2 * eps
    T_fd = 0.5 * np.einsum("i,j,bijx->b", p["mass"], w, v * v)
    T_cs = ref.kinetic_energy(q, qd, p["L0"], p["mass"], p["quad_order"])
    np.testing.assert_allclose(T_cs, T_fd, rtol=1e-8)
    # Straight segment: phi has no inertia.
    q0 = q[:1].copy()
    q0[0, 1] = 0.0
    B0 = ref.mass_matrix(q0, p["L0"], p["mass"], p["quad_order"])[0]
    np.testing.assert_allclose(B0[0], 0.0, atol=1e-15)


def _body_jacobian_rows(T, dT):
    """T (B,4,4), dT (B,4,4,3) -> (B, 3, 3): rows omega_x, omega_y, v_z (body), cols q."""
    R = T[:, :3, :3]
    Om = np.einsum("byx,byzk->bxzk", R, dT[:, :3, :3])  # R^T dR/dq_k
    v = np.einsum("byx,byk->bxk", R, dT[:, :3, 3])
    return np.stack([Om[:, 2, 1], Om[:, 0, 2], v[:, 2]], axis=1)


@pytest.mark.parametrize("kind", ["random", "tiny"])
def test_ref_alpha_is_body_jacobian_transpose(kind):
    """docs/actuation.md §1: alpha = J_b^T (rows omega_x, omega_y, v_z of the tip frame) with
    the two torque columns negated; the same in the curvature chart (alpha_k)."""
    rng = np.random.default_rng(5)
    qi = sample_q(rng, 1, size=300, tiny=(kind == "tiny"))
    L0 = 0.7
    sign = np.array([-1.0, -1.0, 1.0])

    def T_paper(x):
        return ref.segment_transform(x, L0)

    dT = ref.complex_step_jacobian(lambda x: T_paper(x).reshape(len(x), 16), qi)
    dT = dT.reshape(-1, 4, 4, 3)
    Jb = _body_jacobian_rows(T_paper(qi), dT)
    np.testing.assert_allclose(ref.alpha(qi, L0), np.swapaxes(Jb, 1, 2) * sign, atol=1e-14)

    def T_curv(x):
        R, t = ref.segment_rt_curvature(x[:, 0], x[:, 1], L0 + x[:, 2])
        return ref._homogeneous(R, t)

    k = ref.to_curvature(qi)
    dT = ref.complex_step_jacobian(lambda x: T_curv(x).reshape(len(x), 16), k)
    dT = dT.reshape(-1, 4, 4, 3)
    Jb = _body_jacobian_rows(T_curv(k), dT)
    ak = ref.alpha_curvature(qi, L0)
    np.testing.assert_allclose(ak, np.swapaxes(Jb, 1, 2) * sign, atol=1e-14)


@pytest.mark.parametrize("kind", ["random", "tiny"])
def test_ref_alpha_inv_is_generalized_inverse(kind):
    rng = np.random.default_rng(6)
    qi = sample_q(rng, 1, size=500, tiny=(kind == "tiny"))
    a, ai = ref.alpha(qi, 0.9), ref.alpha_inv(qi, 0.9)
    zero = qi[:, 1] == 0
    expected = np.where(zero[:, None, None], np.diag([0.0, 1.0, 1.0]), np.eye(3))
    scale = np.abs(a).max(axis=(1, 2)) * np.abs(ai).max(axis=(1, 2))
    err = np.abs(a @ ai - expected).max(axis=(1, 2))
    assert (err <= 1e-14 * scale).all(), err.max()


def test_ref_steady_state_wrench():
    """Curvature-chart route = paper route alpha^-1 (Kq + G) where theta != 0; continuous
    at theta = 0 where the paper's generalized inverse is not (docs/actuation.md §1)."""
    _, p = robot_case("paper")
    args = (p["L0"], p["mass"], p["k_bend"], p["k_axial"], p["g"])
    q = configs("paper", "random")[:200]
    thetas = segments(q, 3)[..., 1]
    ok = (np.abs(np.sin(thetas)) > 0.05).all(axis=1)
    tk = ref.steady_state_wrench_curvature(q[ok], *args)
    tp = ref.steady_state_wrench_paper(q[ok], *args)
    np.testing.assert_allclose(tk, tp, rtol=0, atol=1e-9 * np.abs(tp).max())
    # Continuity at theta_1 = 0 (the example of docs/actuation.md §1).
    base = np.array([0.3, 0.0, -0.2, 0.0, 1.0, -0.2, 0.0, 0.0, -0.2])
    qs = np.tile(base, (3, 1))
    qs[:, 1] = [0.0, 1e-12, 1e-8]
    tk = ref.steady_state_wrench_curvature(qs, *args)
    np.testing.assert_allclose(tk[1:], np.broadcast_to(tk[0], tk[1:].shape), atol=1e-7)
    tp = ref.steady_state_wrench_paper(qs, *args)
    np.testing.assert_allclose(tp[1], tk[0], atol=1e-9)
    mk = ref.vacuum_margin(tk, 0.2)[:, 0]
    mp = ref.vacuum_margin(tp, 0.2)[:, 0]
    # docs/actuation.md §1 quotes the magnitudes 1.2235 (continuous) and 1.8595 (paper inverse at 0):
    # the first segment cannot hold this pose under vacuum, so the margins are negative.
    np.testing.assert_allclose(mk, -1.2235, atol=1e-4)
    np.testing.assert_allclose(mp[0], -1.8595, atol=1e-4)


def test_ref_vacuum_margin_matches_chamber_matrix():
    """margin >= 0 iff tau = M f has a solution f <= 0 (checked with a generic LP)."""
    from scipy.optimize import linprog

    rng = np.random.default_rng(7)
    D = 0.2
    M = ref.chamber_matrix(D)
    # Every wrench produced by f <= 0 has a non-negative margin.
    tau = -rng.exponential(size=(500, 4)) @ M.T
    assert (ref.vacuum_margin(tau[:, None, :], D) >= -1e-14).all()
    # Random wrenches: the margin's sign decides LP feasibility of {M f = tau, f <= 0}.
    tau = rng.normal(size=(100, 3)) * [0.3, 0.3, 2.0]
    margin = ref.vacuum_margin(tau[:, None, :], D)[:, 0]
    for t, m in zip(tau, margin):
        if abs(m) < 1e-9:
            continue
        lp = linprog(np.zeros(4), A_eq=M, b_eq=t, bounds=[(None, 0.0)] * 4, method="highs")
        assert (lp.status == 0) == (m > 0), (t, m, lp.status)


# ---------------------------------------------------------------------------------------
# Part 2: pccjax against the reference — kinematics
# ---------------------------------------------------------------------------------------

KIN_ATOL = 1e-12
REL_TOL = 1e-12
DYN_RTOL = 1e-10


@pytest.mark.parametrize("name,kind", CASES)
def test_forward_kinematics(name, kind):
    _, p = robot_case(name)
    q = configs(name, kind)
    got = np.asarray(batched("forward_kinematics", name)(q))
    assert got.dtype == np.float64 and got.shape == (N_SAMPLES, p["n"] + 1, 4, 4)
    np.testing.assert_allclose(got, ref.forward_kinematics(q, p["L0"]), rtol=0, atol=KIN_ATOL)


@pytest.mark.parametrize("name,kind", CASES)
def test_forward_kinematics_curvature_chart(name, kind):
    _, p = robot_case(name)
    k = ref.to_curvature(configs(name, kind))
    got = np.asarray(batched("forward_kinematics", name, chart="curvature")(k))
    want = ref.forward_kinematics_curvature(k, p["L0"])
    np.testing.assert_allclose(got, want, rtol=0, atol=KIN_ATOL)


@pytest.mark.parametrize("name,kind", CASES)
def test_tip_position(name, kind):
    _, p = robot_case(name)
    q = configs(name, kind)
    got = np.asarray(batched("tip_position", name)(q))
    assert got.shape == (N_SAMPLES, 3)
    np.testing.assert_allclose(got, ref.tip_position(q, p["L0"]), rtol=0, atol=KIN_ATOL)


@pytest.mark.parametrize("name,kind", CASES)
def test_check_points(name, kind):
    _, p = robot_case(name)
    q = configs(name, kind)
    got = np.asarray(batched("check_points", name)(q))
    assert got.shape == (N_SAMPLES, 2 * p["n"], 3)
    np.testing.assert_allclose(got, ref.check_points(q, p["L0"]), rtol=0, atol=KIN_ATOL)


@pytest.mark.parametrize("name,kind", CASES)
def test_segment_transform(name, kind):
    _, p = robot_case(name)
    qs = segments(configs(name, kind), p["n"])
    rng = np.random.default_rng(8)
    s = rng.uniform(0.0, 1.0, N_SAMPLES)
    s[:50] = 1.0
    s[50:60] = 0.0
    for i in range(p["n"]):
        got = np.asarray(_segment_transform(qs[:, i], p["L0"][i], s))
        want = ref.segment_transform(qs[:, i], p["L0"][i], s)
        np.testing.assert_allclose(got, want, rtol=0, atol=KIN_ATOL)


_ONE_SEGMENT = pccjax.make_robot(1, rest_length=1.0)
_check_point_jacobians_one_segment = jax.jit(
    jax.vmap(jax.jacfwd(lambda x: pccjax.check_points(_ONE_SEGMENT, x)))
)


@pytest.mark.parametrize("theta", [1.0, 2.0])
def test_check_point_jacobians_at_series_switch(theta):
    """Jacobians where s * theta = 1 (pccjax's series/closed-form switch theta^2 = 1) at
    the tip (theta = 1) or the middle (theta = 2, also the centre Gauss-Legendre node of
    every odd quad_order). Random phi: theta^2 (cos^2 + sin^2) lands within an ulp of 1,
    on either side depending on the rounding, under jit(vmap(jacfwd))."""
    rng = np.random.default_rng(10)
    q = np.stack([rng.uniform(0, TWO_PI, 500), np.full(500, theta), rng.uniform(-0.5, 0, 500)], -1)
    got = np.asarray(_check_point_jacobians_one_segment(q))
    want = ref.complex_step_jacobian(lambda x: ref.check_points(x, [1.0]), q)
    err = np.abs(got - want).reshape(len(q), -1).max(axis=1)
    worst = q[np.argmax(err)]
    msg = f"{(err > KIN_ATOL).sum()} of {len(q)} wrong, max {err.max():.3g} at q = {worst}"
    assert (err <= KIN_ATOL).all(), msg


def _alpha_case(name, kind):
    """Per-segment configurations (N*n, 3) and rest lengths (N*n,)."""
    _, p = robot_case(name)
    qs = segments(configs(name, kind), p["n"]).reshape(-1, 3)
    L0 = np.tile(p["L0"], N_SAMPLES)
    return qs, L0


@pytest.mark.parametrize("name,kind", CASES)
def test_alpha(name, kind):
    qs, L0 = _alpha_case(name, kind)
    got = np.asarray(_alpha["paper"](qs, L0))
    want = ref.alpha(qs, L0)
    assert (rel_err(got, want, (1, 2)) <= REL_TOL).all()


@pytest.mark.parametrize("name,kind", CASES)
def test_alpha_inv(name, kind):
    """Relative to the matrix's largest entry, away from sin(theta) = 0 with theta != 0."""
    qs, L0 = _alpha_case(name, kind)
    keep = (qs[:, 1] == 0) | (np.abs(np.sin(qs[:, 1])) > 0.05)
    qs, L0 = qs[keep], L0[keep]
    got = np.asarray(_alpha_inv["paper"](qs, L0))
    want = ref.alpha_inv(qs, L0)
    err = rel_err(got, want, (1, 2))
    assert (err <= REL_TOL).all(), (err.max(), qs[np.argmax(err)])
    # Exactly at theta = 0: the paper's generalized inverse (eq. 7, bottom case).
    zero = qs[:, 1] == 0
    assert zero.any() or kind == "random"
    np.testing.assert_array_equal(got[zero][:, :, 0], 0.0)


@pytest.mark.parametrize("name,kind", CASES)
def test_alpha_curvature_chart(name, kind):
    """pccjax's alpha_k (closed form) vs (dq/dk)^T alpha built numerically, and its inverse."""
    qs, L0 = _alpha_case(name, kind)
    k = ref.to_curvature(qs)
    want = ref.alpha_curvature(qs, L0)
    got = np.asarray(_alpha["curvature"](k, L0))
    assert (rel_err(got, want, (1, 2)) <= REL_TOL).all()
    keep = (qs[:, 1] == 0) | (np.abs(np.sin(qs[:, 1])) > 0.05)
    got_inv = np.asarray(_alpha_inv["curvature"](k[keep], L0[keep]))
    want_inv = np.linalg.inv(want[keep])
    err = rel_err(got_inv, want_inv, (1, 2))
    assert (err <= REL_TOL).all(), (err.max(), qs[keep][np.argmax(err)])


# ---------------------------------------------------------------------------------------
# Part 2: pccjax against the reference — dynamics (skipped until the functions exist)
# ---------------------------------------------------------------------------------------


def _require(*names):
    missing = [nm for nm in names if not hasattr(pccjax, nm)]
    if missing:
        pytest.skip(f"pccjax has no {', '.join(missing)} yet")


@pytest.mark.parametrize("name,kind", CASES)
def test_mass_matrix(name, kind):
    _require("mass_matrix")
    _, p = robot_case(name)
    q = configs(name, kind)
    got = np.asarray(batched("mass_matrix", name)(q))
    want = ref_mass_matrix(name, kind)
    assert got.shape == want.shape
    err = rel_err(got, want, (1, 2))
    assert (err <= DYN_RTOL).all(), (err.max(), q[np.argmax(err)])


@pytest.mark.parametrize("name,kind", CASES)
def test_gravity_vector(name, kind):
    """G = dU/dq with U from each segment's exact centroid (24-node rule, see reference)."""
    _require("gravity_vector")
    _, p = robot_case(name)
    q = configs(name, kind)
    got = np.asarray(batched("gravity_vector", name)(q))
    want = ref.gravity_vector(q, p["L0"], p["mass"], p["g"])
    assert got.shape == want.shape
    err = rel_err(got, want, 1)
    assert (err <= DYN_RTOL).all(), (err.max(), q[np.argmax(err)])


@pytest.mark.parametrize("name,kind", CASES)
def test_energy(name, kind):
    _require("energy")
    _, p = robot_case(name)
    q = configs(name, kind)
    qd = np.random.default_rng(9).normal(size=q.shape)
    kin, pot = (np.asarray(a) for a in batched_energy(name)(q, qd))
    Bq = ref_mass_matrix(name, kind)
    kin_ref = 0.5 * np.einsum("bk,bkl,bl->b", qd, Bq, qd)
    kin_scale = 0.5 * np.abs(Bq).max(axis=(1, 2)) * (np.abs(qd).sum(axis=1) ** 2)
    assert (np.abs(kin - kin_ref) <= DYN_RTOL * kin_scale).all()
    U_g = ref.potential_gravity(q, p["L0"], p["mass"], p["g"])
    U_e = ref.elastic_energy(q, p["k_bend"], p["k_axial"])
    # Natural scale of the potential: total weight times total length, plus elastic.
    pot_scale = p["mass"].sum() * np.linalg.norm(p["g"]) * p["L0"].sum() + U_e
    assert (np.abs(pot - (U_g + U_e)) <= DYN_RTOL * pot_scale).all()
