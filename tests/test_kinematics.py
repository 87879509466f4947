"""PCC kinematics (paper Sec. II-A, docs/conventions.md §2 and docs/model.md §1).

Checks segment_transform against the paper's closed form and against geometry
(orthonormal rotation, z-axis tangent to the arc, constant speed along the arc, half
and full circles), the chaining of frames, check points and backbone, the removable
singularity at theta = 0 (values by Taylor expansion; first and second derivatives by
jacfwd, jacrev, hessian, central finite differences and ``check_grads``), the curvature
chart, theta = pi and 2 pi, float32, jit / vmap and input validation.

Everything is float64 (tests/conftest.py) with the tolerances stated in place. The
batched computations are compiled once each (``fast_jit``, cached helpers) to keep the
file fast on two cores.
"""

import jax

jax.config.update("jax_enable_x64", True)

import functools  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import jax.numpy as jnp  # noqa: E402
from jax.test_util import check_grads  # noqa: E402

import numpy_reference as npref  # noqa: E402
import pccjax  # noqa: E402

TWO_PI = 2 * np.pi
PAPER = pccjax.paper_robot()
ROBOT4 = pccjax.make_robot(4, rest_length=[0.7, 1.3, 0.9, 1.6])
ROBOTS = {"paper": PAPER, "four": ROBOT4}
# The derivative tests use one or two segments (the singular handling is per segment;
# two segments exercise the chain rule through straight / bent neighbours) to keep the
# compile times down.
ROBOT2 = pccjax.make_robot(2, rest_length=[0.8, 1.2])
ROBOT1 = pccjax.make_robot(1, rest_length=0.9)
CHARTS = ("paper", "curvature")
FD_STEP = 1e-6  # central differences: truncation ~1e-12, round-off ~1e-10
FD_TOL = 1e-8

# XLA's backend (LLVM) optimizations triple the compile time of these large graphs and
# change float64 results only at round-off (1 ulp measured); the tests compile without.
fast_jit = functools.partial(jax.jit, compiler_options={"xla_backend_optimization_level": 0})


# ---------------------------------------------------------------------------------------
# Helpers
# ---------------------------------------------------------------------------------------


def random_q(rng, n, size, theta_lo=0.0, theta_hi=TWO_PI):
    """(size, 3n) paper-chart configurations, phi in [0, 2 pi), dL in [-0.5, 0]."""
    phi = rng.uniform(0.0, TWO_PI, (size, n))
    theta = rng.uniform(theta_lo, theta_hi, (size, n))
    dl = rng.uniform(-0.5, 0.0, (size, n))
    return np.stack([phi, theta, dl], axis=-1).reshape(size, 3 * n)


def paper_segment_transform(q_i, rest_length, s=1.0):
    """The paper's T_{i-1}^i (Sec. II-A) in NumPy, with theta -> s theta, L -> s L.

    Only for theta away from 0 (the closed form divides by theta).
    """
    phi, theta, dl = q_i
    th, ell = s * theta, s * (rest_length + dl)
    cp, sp, ct, st = np.cos(phi), np.sin(phi), np.cos(th), np.sin(th)
    R = np.array(
        [
            [cp**2 * (ct - 1) + 1, sp * cp * (ct - 1), -cp * st],
            [sp * cp * (ct - 1), cp**2 * (1 - ct) + ct, -sp * st],
            [cp * st, sp * st, ct],
        ]
    )
    t = ell / th * np.array([cp * (ct - 1), sp * (ct - 1), st])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def np_segment(q_i, rest_length, s=1.0):
    """paper_segment_transform, with the straight segment (s theta = 0) as its limit."""
    if s * q_i[1] == 0:
        T = np.eye(4)
        T[2, 3] = s * (rest_length + q_i[2])
        return T
    return paper_segment_transform(q_i, rest_length, s)


def np_chain(segments, num):
    """Chains per-segment transforms (n, 2 + num, 4, 4) at s = (1, 0.5, linspace(0, 1,
    num)) into frames (n+1, 4, 4), check points (2n, 3) and backbone (n*num, 3)."""
    frames = [np.eye(4)]
    cps, bb = [], []
    for seg in segments:
        T = frames[-1]
        cps += [(T @ seg[1])[:3, 3], (T @ seg[0])[:3, 3]]
        bb.append(np.einsum("ij,mjk->mik", T, seg[2:])[:, :3, 3])
        frames.append(T @ seg[0])
    return np.stack(frames), np.stack(cps), np.concatenate(bb)


def np_kinematics(robot, q, num):
    """NumPy reference of (frames, tip, check points, backbone) from the paper's closed
    form; (B, 3n) paper-chart q."""
    L0 = np.asarray(robot.rest_length)
    s_all = np.concatenate([[1.0, 0.5], np.linspace(0.0, 1.0, num)])
    out = []
    for x in np.asarray(q, dtype=np.float64):
        segs = [
            np.stack([np_segment(x[3 * i : 3 * i + 3], L0[i], s) for s in s_all])
            for i in range(len(L0))
        ]
        frames, cps, bb = np_chain(segs, num)
        out.append((frames, frames[-1, :3, 3], cps, bb))
    return tuple(np.stack(o) for o in zip(*out))


def all_outputs(robot, q, chart):
    """tip (3,), check points (2n*3,) and frames ((n+1)*16,) concatenated."""
    return jnp.concatenate(
        [
            pccjax.tip_position(robot, q, chart=chart),
            pccjax.check_points(robot, q, chart=chart).reshape(-1),
            pccjax.forward_kinematics(robot, q, chart=chart).reshape(-1),
        ]
    )


def central_fd(f, x, h=FD_STEP):
    """Central-difference Jacobian of f at x: (*f.shape, x.size)."""
    eye = jnp.eye(x.shape[0], dtype=x.dtype)
    cols = jax.vmap(lambda e: (f(x + h * e) - f(x - h * e)) / (2 * h))(eye)
    return jnp.moveaxis(cols, 0, -1)


PHIS = np.array([0.3, 4.5])
DLS = np.array([-0.1, -0.3])


def _path(theta, other=None):
    """(6,) paper-chart q for ROBOT2: phi = PHIS, dL = DLS, both theta_i = theta, or
    theta_1 = theta and theta_2 = other."""
    theta = jnp.asarray(theta, dtype=jnp.float64)
    th = jnp.stack([theta, theta if other is None else jnp.asarray(other, jnp.float64)])
    return jnp.stack([jnp.asarray(PHIS), th, jnp.asarray(DLS)], axis=-1).reshape(-1)


# ---------------------------------------------------------------------------------------
# segment_transform: paper formula and geometry
# ---------------------------------------------------------------------------------------


def test_segment_transform_matches_paper_closed_form():
    """Paper chart and curvature chart (at to_curvature(q_i)) equal the paper's
    T_{i-1}^i with theta -> s theta, L -> s L, to 1e-12 (theta in [0.01, 2 pi])."""
    rng = np.random.default_rng(11)
    q = random_q(rng, 1, 64, theta_lo=0.01)
    L0 = rng.uniform(0.5, 1.5, 64)
    s = rng.uniform(0.05, 1.0, 64)
    s[:2] = [0.3, 1.0]
    expect = np.stack([paper_segment_transform(*a) for a in zip(q, L0, s)])

    @fast_jit
    @jax.vmap
    def seg(qi, l, si):
        return (
            pccjax.segment_transform(qi, l, si),
            pccjax.segment_transform(pccjax.to_curvature(qi), l, si, chart="curvature"),
            pccjax.segment_transform(qi, l),  # default s = 1
        )

    T_q, T_k, T_end = seg(q, L0, s)
    np.testing.assert_allclose(T_q, expect, rtol=0, atol=1e-12)
    np.testing.assert_allclose(T_k, expect, rtol=0, atol=1e-12)
    expect_end = np.stack([paper_segment_transform(a, b) for a, b in zip(q, L0)])
    np.testing.assert_allclose(T_end, expect_end, rtol=0, atol=1e-12)


@functools.lru_cache(maxsize=None)
def _segment_geometry(chart):
    """40 segment configurations (theta = 0, 1e-8, 1e-4, pi, random), each at
    s in (0, 0.3, 1, random): T (40, 4, 4, 4) and dt/ds (40, 4, 3) by jax.jacfwd."""
    rng = np.random.default_rng(12)
    q = random_q(rng, 1, 40)
    q[:4, 1] = [0.0, 1e-8, 1e-4, np.pi]
    L0 = rng.uniform(0.5, 1.5, 40)
    s = np.stack([np.zeros(40), np.full(40, 0.3), np.ones(40), rng.uniform(0, 1, 40)], axis=1)
    x = q if chart == "paper" else np.asarray(pccjax.to_curvature(q))

    def one(xi, l, si):
        T = pccjax.segment_transform(xi, l, si, chart=chart)
        dt = jax.jacfwd(lambda u: pccjax.segment_transform(xi, l, u, chart=chart)[:3, 3])(si)
        return T, dt

    T, dt = fast_jit(jax.vmap(jax.vmap(one, in_axes=(None, None, 0))))(x, L0, s)
    return q, L0, np.asarray(T), np.asarray(dt)


@pytest.mark.parametrize("chart", CHARTS)
def test_segment_rotation_orthonormal(chart):
    """R^T R = I and det R = 1 (1e-12) at s in {0, 0.3, 1, random}; s = 0 is the identity."""
    _, _, T, _ = _segment_geometry(chart)
    assert T.shape == (40, 4, 4, 4)
    R = T[..., :3, :3]
    np.testing.assert_allclose(
        np.einsum("...ji,...jk->...ik", R, R), np.broadcast_to(np.eye(3), R.shape), atol=1e-12
    )
    np.testing.assert_allclose(np.linalg.det(R), 1.0, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(T[..., 3, :], np.broadcast_to([0.0, 0.0, 0.0, 1.0], (40, 4, 4)))
    np.testing.assert_allclose(T[:, 0], np.broadcast_to(np.eye(4), (40, 4, 4)), rtol=0, atol=1e-15)


@pytest.mark.parametrize("chart", CHARTS)
def test_segment_z_axis_is_arc_tangent(chart):
    """Third column of R(s) = dt/ds / |dt/ds| (jax.jacfwd wrt s), and |dt/ds| = L0 + dL
    (the arc is parametrized proportionally to its length), to 1e-12."""
    q, L0, T, dt = _segment_geometry(chart)
    speed = np.linalg.norm(dt, axis=-1)
    np.testing.assert_allclose(dt / speed[..., None], T[..., :3, 2], rtol=0, atol=1e-12)
    np.testing.assert_allclose(speed, np.broadcast_to((L0 + q[:, 2])[:, None], (40, 4)), rtol=1e-12)


def test_segment_half_and_full_circle():
    """theta = pi: the tip is 2 L / pi away against the bending direction (cos phi,
    sin phi), with the z-axis reversed. theta = 2 pi: a full circle, T = I (1e-12)."""
    phis = np.array([0.0, 0.7, 4.0])
    q_half = np.stack([phis, np.full(3, np.pi), np.full(3, -0.2)], -1)
    q_full = np.stack([phis, np.full(3, TWO_PI), np.full(3, -0.2)], -1)
    seg = fast_jit(jax.vmap(lambda x: pccjax.segment_transform(x, 1.2)))
    T = seg(q_half)
    L = 1.2 - 0.2
    expect = 2 * L / np.pi * np.stack([-np.cos(phis), -np.sin(phis), 0 * phis], -1)
    np.testing.assert_allclose(T[:, :3, 3], expect, atol=1e-12)
    np.testing.assert_allclose(T[:, :3, 2], np.broadcast_to([0.0, 0.0, -1.0], (3, 3)), atol=1e-12)
    np.testing.assert_allclose(seg(q_full), np.broadcast_to(np.eye(4), (3, 4, 4)), atol=1e-12)


# ---------------------------------------------------------------------------------------
# Chaining: forward_kinematics, tip_position, check_points, backbone
# ---------------------------------------------------------------------------------------


@functools.lru_cache(maxsize=None)
def _chain_outputs(name):
    """For 8 configurations (straight, tiny / pi bends, q = 0, random): the library's
    frames, tip, check points and backbone (num = 7) in the paper chart and, for the
    paper robot, in the curvature chart at to_curvature(q); each followed by the same
    obtained by chaining (in NumPy) pccjax.segment_transform at s = 1, 0.5 and
    linspace(0, 1, 7)."""
    robot = ROBOTS[name]
    n = robot.n_segments
    rng = np.random.default_rng(21)
    q = random_q(rng, n, 8)
    q[0, 1::3] = 0.0  # straight, with phi != 0
    q[1, 1::3] = [1e-8, 0.0, 2.0, np.pi][:n]
    q[2] = 0.0  # q = 0

    def run(x, chart):
        return (
            pccjax.forward_kinematics(robot, x, chart=chart),
            pccjax.tip_position(robot, x, chart=chart),
            pccjax.check_points(robot, x, chart=chart),
            pccjax.backbone(robot, x, 7, chart=chart),
        )

    s_all = jnp.concatenate([jnp.array([1.0, 0.5]), jnp.linspace(0.0, 1.0, 7)])
    seg = jax.vmap(  # over s
        jax.vmap(pccjax.segment_transform, in_axes=(None, None, 0)), in_axes=(0, 0, None)
    )  # over segments

    charts = CHARTS if name == "paper" else ("paper",)

    @fast_jit
    @jax.vmap
    def both(x):
        segments = seg(x.reshape(n, 3), robot.rest_length, s_all)  # (n, 9, 4, 4)
        k = pccjax.to_curvature(x)
        return [run(x if c == "paper" else k, c) for c in charts], segments

    outs, segments = both(q)
    ref = [np_chain(sg, 7) for sg in np.asarray(segments)]
    ref = tuple(np.stack(r) for r in zip(*ref))
    return robot, q, {c: tuple(map(np.asarray, o)) + ref for c, o in zip(charts, outs)}


CHAIN_CASES = [("paper", "paper"), ("paper", "curvature"), ("four", "paper")]


@pytest.mark.parametrize("name,chart", CHAIN_CASES)
def test_chain_of_segment_transforms(name, chart):
    """forward_kinematics = product of segment_transform (1e-12); tip_position = last
    frame's origin; check_points = [mid_1, end_1, ...] from segment_transform at s = 0.5
    and 1; backbone (n*num, 3) runs from 0 to the tip along segment_transform(s)."""
    robot, _, out = _chain_outputs(name)
    n = robot.n_segments
    fk, tip, cp, bb, fk_ref, cp_ref, bb_ref = out[chart]
    assert fk.shape == (8, n + 1, 4, 4) and tip.shape == (8, 3)
    assert cp.shape == (8, 2 * n, 3) and bb.shape == (8, 7 * n, 3)
    np.testing.assert_allclose(fk, fk_ref, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(fk[:, 0], np.broadcast_to(np.eye(4), (8, 4, 4)))
    np.testing.assert_allclose(tip, fk[:, -1, :3, 3], rtol=0, atol=1e-12)
    np.testing.assert_allclose(cp, cp_ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(cp[:, 1::2], fk[:, 1:, :3, 3], rtol=0, atol=1e-12)
    np.testing.assert_allclose(bb, bb_ref, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(bb[:, 0], 0.0)
    np.testing.assert_allclose(bb[:, -1], tip, rtol=0, atol=1e-12)


def test_curvature_chart_kinematics_equal_paper_chart():
    """Every kinematic output in the curvature chart at to_curvature(q) equals the
    paper chart's at q (1e-12), including the straight pose (paper robot)."""
    _, _, out = _chain_outputs("paper")
    for a, b in zip(out["paper"], out["curvature"]):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)


@pytest.mark.parametrize("name,chart", CHAIN_CASES)
def test_zero_configuration_is_straight_up(name, chart):
    """q = 0: the tip is at (0, 0, sum L0); every frame has the identity rotation and its
    origin at (0, 0, cumsum L0)."""
    robot, q, out = _chain_outputs(name)
    assert not q[2].any()
    fk, tip = out[chart][0][2], out[chart][1][2]
    L0 = np.asarray(robot.rest_length)
    np.testing.assert_allclose(tip, [0.0, 0.0, L0.sum()], rtol=0, atol=1e-15)
    n = robot.n_segments
    np.testing.assert_array_equal(fk[:, :3, :3], np.broadcast_to(np.eye(3), (n + 1, 3, 3)))
    z = np.concatenate([[0.0], np.cumsum(L0)])
    np.testing.assert_allclose(fk[:, :3, 3], np.stack([0 * z, 0 * z, z], -1), atol=1e-15)


# ---------------------------------------------------------------------------------------
# The removable singularity at theta = 0
# ---------------------------------------------------------------------------------------


PHI1, DL1 = 2.0, -0.15  # the single segment of ROBOT1


def _path1(theta):
    return jnp.array([PHI1, theta, DL1])


def _derivative_points(chart):
    """ROBOT1: straight (exactly 0, at two phi), 1e-8, 1e-4, pi, 2 pi, 3 random."""
    rng = np.random.default_rng(31)
    pts = [_path1(t) for t in (0.0, 1e-8, 1e-4, np.pi, TWO_PI)]
    pts += [jnp.array([5.0, 0.0, -0.4])]
    pts += [jnp.asarray(x) for x in random_q(rng, 1, 3)]
    q = jnp.stack(pts)
    if chart == "curvature":
        q = pccjax.to_curvature(q)
        assert not q[0, :2].any() and not q[5, :2].any()  # exactly k = 0
    return q


@functools.lru_cache(maxsize=None)
def _jacobian_data(chart):
    """all_outputs (tip, check points, frames) of ROBOT1 at _derivative_points, with its
    jacfwd, jacrev and central-FD Jacobians."""
    q = _derivative_points(chart)
    f = lambda x: all_outputs(ROBOT1, x, chart)

    @fast_jit
    @jax.vmap
    def jacs(x):
        return f(x), jax.jacfwd(f)(x), jax.jacrev(f)(x), central_fd(f, x)

    return np.asarray(q), *map(np.asarray, jacs(q))


@pytest.mark.parametrize("chart", CHARTS)
def test_jacobians_agree_with_finite_differences(chart):
    """jacfwd == jacrev (1e-12) == central FD (h = 1e-6, 1e-8) for tip_position,
    check_points and forward_kinematics, at theta = 0 / k = 0 exactly, 1e-8, 1e-4, pi,
    2 pi and generic configurations; all finite. (One segment: the singular handling is
    per segment; chains through straight and bent neighbours are in the Hessian test.)"""
    q, _, jf, jr, jd = _jacobian_data(chart)
    assert jf.shape == (q.shape[0], 3 + 6 + 32, 3)
    assert np.isfinite(jf).all() and np.isfinite(jr).all()
    np.testing.assert_allclose(jf, jr, rtol=0, atol=1e-12)
    np.testing.assert_allclose(jf, jd, rtol=0, atol=FD_TOL)
    if chart == "curvature":
        # smooth through k = 0 and not degenerate there: d(tip_x, tip_y)/d(kx, ky) = -L/2
        np.testing.assert_allclose(jf[0, :2, :2], -0.5 * (0.9 + DL1) * np.eye(2), atol=1e-12)


@pytest.mark.parametrize("chart", CHARTS)
def test_first_order_continuity_at_straight_pose(chart):
    """Tip, check points and frames: f(theta = 1e-8) = f(0) + 1e-8 df/dtheta(0) (jacfwd at
    0) to 1e-12 relative (the neglected term is ~5e-17 f''); f(1e-4) differs from the
    first-order prediction by ~5e-9 f'' (the second order is checked on the tip in
    test_second_order_continuity_at_straight_pose)."""
    _, f, jf, _, _ = _jacobian_data(chart)
    e = np.array([0.0, 1.0, 0.0])  # d q / d theta
    if chart == "curvature":
        e = np.array([np.cos(PHI1), np.sin(PHI1), 0.0])
    scale = np.abs(f[0]).max()
    np.testing.assert_allclose(f[1], f[0] + 1e-8 * jf[0] @ e, rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(f[2], f[0] + 1e-4 * jf[0] @ e, rtol=0, atol=1e-7 * scale)
    assert np.abs(f[2] - (f[0] + 1e-4 * jf[0] @ e)).max() > 1e-10 * scale


@functools.lru_cache(maxsize=None)
def _hessian_data():
    """tip_position of ROBOT2 (paper chart) at both theta_i = 0 exactly, 1e-8, 1e-4,
    one straight and one bent segment (both ways), and a generic bend: values, jacfwd,
    jax.hessian and central FD of jax.jacfwd. (Second derivatives in the curvature chart
    at k = 0: test_check_grads_second_order.)"""
    q = jnp.stack(
        [_path(0.0), _path(1e-8), _path(1e-4), _path(0.0, 1.2), _path(1.2, 0.0), _path(0.8)]
    )
    tip = lambda x: pccjax.tip_position(ROBOT2, x)

    @fast_jit
    @jax.vmap
    def hess(x):
        return tip(x), jax.jacfwd(tip)(x), jax.hessian(tip)(x), central_fd(jax.jacfwd(tip), x)

    return tuple(map(np.asarray, hess(q)))


FD4_STEP = 1e-3  # fourth-order central differences of an exact (complex-step) Jacobian
HESS_TOL = 3e-12  # absolute, entries <= 1.2: truncation ~h^4, round-off ~eps / h; measured 2.8e-13


def fd4(f, x, h=FD4_STEP):
    """Fourth-order central-difference Jacobian (*out, d) of a batched NumPy f:
    (N, d) -> (N, *out) at x (d,), all 4d points in one call."""
    d = x.shape[0]
    y = np.asarray(f(np.concatenate([x + c * h * np.eye(d) for c in (2, 1, -1, -2)])))
    y = y.reshape((4, d) + y.shape[1:])
    return np.moveaxis((-y[0] + 8 * y[1] - 8 * y[2] + y[3]) / (12 * h), 0, -1)


def test_hessian_of_tip_finite_at_straight_pose():
    """jax.hessian of tip_position at theta = 0 exactly (and 1e-8, 1e-4, mixed, generic)
    is finite, symmetric (1e-12) and equals central FD of jax.jacfwd (1e-8); and against
    the independent tests/numpy_reference.py: the tip (1e-15) and its complex-step
    Jacobian (1e-14) at every point, and fd4 of that Jacobian (points theta_i +- h, 2h:
    both sides of theta = 0, where the paper-chart closed form is even in theta) as the
    Hessian (HESS_TOL)."""
    tip, J, H, H_fd = _hessian_data()
    assert H.shape == (6, 3, 6, 6) and np.isfinite(H).all()
    np.testing.assert_allclose(H, np.swapaxes(H, -1, -2), rtol=0, atol=1e-12)
    np.testing.assert_allclose(H, H_fd, rtol=0, atol=FD_TOL)
    L0 = np.asarray(ROBOT2.rest_length)
    q = np.stack([_path(0.0), _path(1e-8), _path(1e-4), _path(0.0, 1.2), _path(1.2, 0.0), _path(0.8)])
    jac = lambda y: npref.complex_step_jacobian(lambda z: npref.tip_position(z, L0), y)
    np.testing.assert_allclose(tip, npref.tip_position(q, L0), rtol=0, atol=1e-15)
    np.testing.assert_allclose(J, jac(q), rtol=0, atol=1e-14)
    H_ref = np.stack([fd4(jac, x) for x in q])
    np.testing.assert_allclose(H, H_ref, rtol=0, atol=HESS_TOL)


def test_second_order_continuity_at_straight_pose():
    """Along _path (both theta_i from 0, ROBOT2): tip(1e-8) = tip(0) + 1e-8 J(0) e and
    tip(1e-4) = tip(0) + 1e-4 J(0) e + 0.5e-8 e^T H(0) e (jax.hessian at 0), both to 1e-12
    relative (the neglected terms are ~5e-17 and ~2e-13)."""
    tip, J, H, _ = _hessian_data()
    e = np.array([0.0, 1.0, 0.0, 0.0, 1.0, 0.0])
    scale = np.abs(tip[0]).max()
    np.testing.assert_allclose(tip[1], tip[0] + 1e-8 * J[0] @ e, rtol=0, atol=1e-12 * scale)
    taylor = tip[0] + 1e-4 * J[0] @ e + 0.5e-8 * np.einsum("iab,a,b->i", H[0], e, e)
    np.testing.assert_allclose(tip[2], taylor, rtol=0, atol=1e-12 * scale)
    assert np.abs(tip[2] - (tip[0] + 1e-4 * J[0] @ e)).max() > 1e-10 * scale


# One jitted function for every point, so that check_grads reuses its compiled
# derivatives (compiling them is most of this file's run time). It is the curvature
# chart, where all of the kinematics lives (the paper chart composes it with the smooth
# to_curvature): theta = 0 is k = 0 there. The paper chart's first and second
# derivatives at theta = 0 are checked against FD above.
_SEGMENT = jax.jit(lambda x: pccjax.segment_transform(x, 1.1, chart="curvature"))


@pytest.mark.parametrize(
    "theta", [0.0, 1e-8, 0.9, np.pi], ids=["straight", "tiny", "generic", "pi"]
)
def test_check_grads_second_order(theta):
    """jax.test_util.check_grads(order=2, fwd and rev) of segment_transform at
    theta = 0 (k = 0 exactly), 1e-8, a generic bend and pi (phi = 2)."""
    k = pccjax.to_curvature(jnp.array([2.0, theta, -0.2]))
    if theta == 0:
        assert not k[:2].any()
    check_grads(_SEGMENT, (k,), order=2, modes=["fwd", "rev"])


# ---------------------------------------------------------------------------------------
# Curvature chart
# ---------------------------------------------------------------------------------------


def test_curvature_chart_round_trip():
    """from_curvature(to_curvature(q)) = q for theta > 0 (down to 1e-150) and phi in
    [0, 2 pi) (1e-12); to_curvature(from_curvature(k)) = k; batched leading axes."""
    rng = np.random.default_rng(41)
    q = random_q(rng, 3, 200, theta_lo=1e-6)
    q[:4, 1] = [1e-150, 1e-12, 1e-8, TWO_PI]
    k = rng.normal(size=(200, 9))

    @fast_jit
    def run(q, k):
        return (
            pccjax.from_curvature(pccjax.to_curvature(q)),
            pccjax.to_curvature(pccjax.from_curvature(k)),
            pccjax.from_curvature(k),
        )

    q_back, k_back, back = map(np.asarray, run(q, k))
    np.testing.assert_allclose(q_back, q, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(q_back[:4, 1], q[:4, 1], rtol=1e-12, atol=0)
    np.testing.assert_allclose(k_back, k, rtol=0, atol=1e-12)
    back = back.reshape(200, 3, 3)
    assert (back[..., 0] >= 0).all() and (back[..., 0] < TWO_PI).all() and (back[..., 1] >= 0).all()
    # any leading axes
    for f in (pccjax.to_curvature, pccjax.from_curvature):
        assert jax.eval_shape(f, jnp.zeros((4, 50, 9))).shape == (4, 50, 9)
        assert jax.eval_shape(f, jnp.zeros(6)).shape == (6,)


@pytest.mark.xfail(
    strict=True,
    reason="library: from_curvature squares kx, ky; kx^2 + ky^2 underflows to 0 for "
    "|k| < ~1e-154, so such a theta comes back as theta = 0, phi = 0 "
    "(jnp.hypot-style scaling would not underflow)",
)
def test_curvature_chart_round_trip_below_underflow():
    q = np.array([1.0, 1e-200, -0.1])
    np.testing.assert_allclose(pccjax.from_curvature(pccjax.to_curvature(q)), q, rtol=1e-12)


def test_from_curvature_at_zero():
    """from_curvature(0) = 0 (phi = theta = 0, dL unchanged) with finite derivatives."""
    k = jnp.zeros(9).at[2::3].set(jnp.array([-0.1, -0.2, -0.3]))
    f = pccjax.from_curvature
    value, J_fwd, J_rev = fast_jit(lambda x: (f(x), jax.jacfwd(f)(x), jax.jacrev(f)(x)))(k)
    np.testing.assert_array_equal(value, k)
    for J in (J_fwd, J_rev):
        assert np.isfinite(J).all()
        np.testing.assert_array_equal(J[2::3, 2::3], np.eye(3))  # dL passes through


# ---------------------------------------------------------------------------------------
# float32
# ---------------------------------------------------------------------------------------


def test_float32():
    """A float32 robot (leaves cast with jax.tree.map) with float32 q gives float32,
    finite outputs equal to the float64 NumPy reference on the same rounded inputs to
    1e-5 (m), in both charts, including theta = 0, 1e-20, 1e-4; derivatives of the tip at
    theta = 0 (jacfwd, jacrev) and k = 0 (jacfwd) are finite float32 and equal float64
    to 1e-5."""
    robot32 = jax.tree.map(lambda x: x.astype(jnp.float32), PAPER)
    robot2_32 = jax.tree.map(lambda x: x.astype(jnp.float32), ROBOT2)
    assert robot32.dtype == jnp.float32
    rng = np.random.default_rng(51)
    q = random_q(rng, 3, 64)
    q[0, 1::3] = 0.0
    q[1, 1::3] = 1e-4
    q[2, 1::3] = 1e-20
    q32 = jnp.asarray(q, dtype=jnp.float32)
    q2 = jnp.asarray(_path(0.0), dtype=jnp.float32)  # ROBOT2 straight
    k1 = jnp.zeros(3, dtype=jnp.float32).at[2].set(DL1)  # ROBOT1 at k = 0
    robot1_32 = jax.tree.map(lambda x: x.astype(jnp.float32), ROBOT1)

    @fast_jit
    def outputs(x, y, z):
        tip = lambda r, c: (lambda w: pccjax.tip_position(r, w, chart=c))
        return (
            jax.vmap(tip(robot32, "paper"))(x),
            jax.vmap(tip(robot32, "curvature"))(pccjax.to_curvature(x)),
            jax.jacfwd(tip(robot2_32, "paper"))(y),
            jax.jacrev(tip(robot2_32, "paper"))(y),
            jax.jacfwd(tip(robot1_32, "curvature"))(z),
        )

    out = outputs(q32, q2, k1)
    for a in out:
        assert a.dtype == jnp.float32 and np.isfinite(a).all()
    _, tip64, _, _ = np_kinematics(PAPER, np.asarray(q32), 2)
    np.testing.assert_allclose(out[0], tip64, rtol=0, atol=1e-5)
    np.testing.assert_allclose(out[1], tip64, rtol=0, atol=1e-5)
    J64 = _hessian_data()[1][0]  # ROBOT2, paper chart, straight
    np.testing.assert_allclose(out[2], J64, rtol=0, atol=1e-5)
    np.testing.assert_allclose(out[3], J64, rtol=0, atol=1e-5)
    q1, _, jf1, _, _ = _jacobian_data("curvature")  # ROBOT1, k = 0
    assert not q1[0, :2].any() and q1[0, 2] == DL1
    np.testing.assert_allclose(out[4], jf1[0, :3], rtol=0, atol=1e-5)


# ---------------------------------------------------------------------------------------
# jit, vmap, validation
# ---------------------------------------------------------------------------------------


def test_jit_and_vmap_every_kinematics_function():
    """jit(vmap(f)) of every public kinematics function (both charts) has the batched
    shape and equals the NumPy reference of the paper's formulas (1e-12)."""
    robot = pccjax.make_robot(1, rest_length=1.3)  # shapes and batching only: one segment
    q = random_q(np.random.default_rng(61), 1, 3, theta_lo=0.1, theta_hi=3.0)

    def every(x):
        k = pccjax.to_curvature(x)
        return {
            "tip_position": pccjax.tip_position(robot, x),
            "tip_position_k": pccjax.tip_position(robot, k, chart="curvature"),
            "forward_kinematics": pccjax.forward_kinematics(robot, x),
            "forward_kinematics_k": pccjax.forward_kinematics(robot, k, chart="curvature"),
            "check_points": pccjax.check_points(robot, x),
            "check_points_k": pccjax.check_points(robot, k, chart="curvature"),
            "backbone": pccjax.backbone(robot, x, 6),
            "backbone_k": pccjax.backbone(robot, k, 6, chart="curvature"),
            "to_curvature": k,
            "from_curvature": pccjax.from_curvature(k),
            "segment_transform": pccjax.segment_transform(x[:3], 0.8, 0.6),
            "segment_transform_k": pccjax.segment_transform(k[:3], 0.8, 0.6, chart="curvature"),
        }

    batched = {key: np.asarray(v) for key, v in fast_jit(jax.vmap(every))(q).items()}
    frames, tip, cps, bb = np_kinematics(robot, q, 6)
    phi, th = q[:, 0::3], q[:, 1::3]
    k = np.stack([th * np.cos(phi), th * np.sin(phi), q[:, 2::3]], -1).reshape(3, 3)
    expect = {
        "tip_position": tip,
        "forward_kinematics": frames,
        "check_points": cps,
        "backbone": bb,
        "to_curvature": k,
        "from_curvature": q,
        "segment_transform": np.stack([paper_segment_transform(x[:3], 0.8, 0.6) for x in q]),
    }
    for name, value in batched.items():
        ref = expect[name.removesuffix("_k")]
        assert value.shape == ref.shape, name
        np.testing.assert_allclose(value, ref, rtol=0, atol=1e-12, err_msg=name)
    # vmap over the arc fraction and over the rest length of segment_transform
    s = jnp.linspace(0.0, 1.0, 5)
    assert jax.vmap(lambda u: pccjax.segment_transform(q[1, :3], 0.8, u))(s).shape == (5, 4, 4)
    assert jax.vmap(lambda l: pccjax.segment_transform(q[1, :3], l))(s + 0.5).shape == (5, 4, 4)
    # jit with the keyword arguments as static arguments
    bb_jit = jax.jit(pccjax.backbone, static_argnames=("num", "chart"))
    np.testing.assert_allclose(bb_jit(robot, q[1], num=6, chart="paper"), bb[1], atol=1e-12)


def test_bad_inputs_raise():
    """Wrong q shapes (also under vmap) and unknown charts raise ValueError naming the
    argument; so do a q_i that is not (3,) and a backbone num that is not an int >= 2."""
    robot = PAPER
    for f in (pccjax.tip_position, pccjax.forward_kinematics, pccjax.check_points, pccjax.backbone):
        for bad in (jnp.zeros(8), jnp.zeros(12), jnp.zeros((2, 9)), jnp.zeros(())):
            with pytest.raises(ValueError, match="q"):
                f(robot, bad)
        with pytest.raises(ValueError, match="q"):
            jax.vmap(lambda x: f(robot, x))(jnp.zeros((2, 8)))
        for chart in ("foo", "Paper"):
            with pytest.raises(ValueError, match="chart"):
                f(robot, jnp.zeros(9), chart=chart)
    for bad in (jnp.zeros(4), jnp.zeros(9), jnp.zeros((1, 3))):
        with pytest.raises(ValueError, match="q_i"):
            pccjax.segment_transform(bad, 1.0)
    with pytest.raises(ValueError, match="chart"):
        pccjax.segment_transform(jnp.zeros(3), 1.0, chart="foo")
    for num in (1, 0, 2.5):
        with pytest.raises(ValueError, match="num"):
            pccjax.backbone(robot, jnp.zeros(9), num)
