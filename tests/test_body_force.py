"""Whole-body clearance (docs/feasibility.md §6), required chamber forces and the singular
band near theta = pi, 2 pi (section 13): against dense independent backbones, the
allocation of the same configuration, finite differences and exact values at pi."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import numpy_feasible as nf
import numpy_reference as ref
import pccjax as p
from pccjax._src.feasibility.margins import margins as fast_margins
from pccjax._src.model.segment import arc_points
from pccjax._src.feasibility.scenario import padded_for_evaluation

ROBOT = p.paper_robot()
_FUSED = jax.jit(fast_margins, static_argnums=3)
PLATE = [((-1.0, -1.0, 0.7), (1.0, 1.0, 0.8))]  # a 10 cm plate across the straight robot
WALL = [((0.6, -1.0, -1.0), (0.9, 1.0, 3.0))]
OBSTACLES = [([0.5, -0.2, 0.0], [0.9, 0.2, 2.0]), ([-0.3, 0.6, 1.0], [0.3, 1.2, 1.6])]
SPHERES = [([0.0, -0.8, 1.5], 0.3), ([0.4, 0.4, 2.2], 0.2)]


def _dense_clearance(robot, q, obstacles, spheres, count=200):
    """(B, n) true clearance of every segment's tube, sampled densely with the
    independent SE(3)-exponential kinematics (numpy_reference): min over ``count``
    points per segment of the signed distance, minus the radius."""
    q = np.atleast_2d(np.asarray(q, dtype=np.float64))
    n = robot.n_segments
    pts = ref.backbone_points(q, np.asarray(robot.rest_length), np.linspace(0.0, 1.0, count))  # (B, n, count, 3)
    d = [nf.box_signed_distance(pts, lo, hi).min(-1) for lo, hi in obstacles]
    d += [np.sqrt(((pts - np.asarray(c)) ** 2).sum(-1)).min(-1) - r for c, r in spheres]
    return np.min(np.stack(d), axis=0) - np.asarray(robot.radius)[None, :n]


# ----------------------------------------------------------------------------- body clearance


def test_arc_points_equal_the_segment_frames_at_every_fraction():
    """The Chebyshev recurrences of arc_points against segment_rt's sin/cos at every
    fraction, for theta = 0, small, generic, pi and 2 pi, with 2, 16 and 200 points: to
    1e-12 m (the recurrences' round-off grows like count^2 eps: 1.5e-13 at 200)."""
    from pccjax._src.model.kinematics import segment_rt

    th = np.array([0.0, 1e-6, 0.7, 2.0, math.pi, 2 * math.pi])
    phi = np.linspace(0.3, 5.0, th.size)
    k = jnp.asarray(np.stack([th * np.cos(phi), th * np.sin(phi), -0.1 * np.ones_like(th)], axis=-1))
    L0 = jnp.full((th.size,), 1.0)
    for count in (2, 16, 200):
        pts, ds = jax.jit(arc_points, static_argnums=2)(k, L0, count)
        s = jnp.linspace(0.0, 1.0, count)
        want = jax.jit(jax.vmap(lambda ki, li: segment_rt(ki, li, s)[1]))(k, L0)
        np.testing.assert_allclose(pts, want, rtol=0, atol=1e-12 if count > 16 else 1e-14)
        np.testing.assert_allclose(ds, 0.9 / (count - 1), rtol=1e-15)


def test_plate_is_missed_by_the_check_points_and_caught_by_the_body_bound():
    """The straight robot through a 10 cm plate: its check points (z = 0.45, 0.9, ...)
    are outside, so the paper's points mode says feasible; the body mode says not, and
    its bound lies within ds / 2 below the dense-sampled true clearance."""
    q = jnp.array([0.0, 0.0, -0.1] * 3)
    points = p.make_scenario(ROBOT, obstacles=PLATE)
    body = points.replace(clearance="body")
    assert bool(p.is_feasible(p.config_margins(ROBOT, points, q)))
    m = p.config_margins(ROBOT, body, q)
    assert not bool(p.is_feasible(m)) and m.clearance.shape == (1, 3)
    true = _dense_clearance(ROBOT, q, PLATE, [])[0]
    assert true[0] < 0  # the body really is inside the plate
    half = 0.5 * 0.9 / (body.body_points - 1)
    bound = np.asarray(m.clearance[0])
    assert np.all(bound <= true + 1e-12) and np.all(true - bound <= half + 1e-12)


def test_wall_between_consecutive_check_points():
    """q = [pi, 0.8, -0.3] x 3: consecutive check points on either side of a 0.3 m wall
    (docs/feasibility.md §6): points mode feasible, body mode not."""
    q = jnp.array([math.pi, 0.8, -0.3] * 3)
    points = p.make_scenario(ROBOT, obstacles=WALL)
    assert bool(p.is_feasible(p.config_margins(ROBOT, points, q)))
    assert not bool(p.is_feasible(p.config_margins(ROBOT, points.replace(clearance="body"), q)))


@pytest.mark.parametrize("radius", [0.0, 0.05])
def test_body_bound_against_the_reference_and_dense_truth_boxes_and_spheres(radius):
    """Random configurations, boxes and spheres: the body bound equals the independent
    NumPy reference's (1e-12) and is conservative and within ds / 2 of the dense truth;
    the fused kernel of the batched checks gives the same margins (1e-12)."""
    robot = p.paper_robot(radius=radius)
    sc = p.make_scenario(robot, obstacles=OBSTACLES, spheres=SPHERES, clearance="body")
    rng = np.random.default_rng(3)
    q = rng.uniform(robot.lower, robot.upper, (48, 9))
    q[0, 1::3] = 0.0
    q[1, 4] = math.pi
    got = jax.jit(jax.vmap(lambda x: p.config_margins(robot, sc, x)))(jnp.asarray(q))
    want = nf.margins(q, clearance="body", body_points=16, radius=radius, obstacles=OBSTACLES, spheres=SPHERES,
                      rest_length=np.asarray(robot.rest_length), mass=np.asarray(robot.mass),
                      k_bend=np.asarray(robot.bend_stiffness), k_axial=np.asarray(robot.axial_stiffness),
                      delta=np.asarray(robot.delta), lower=np.asarray(robot.lower),
                      upper=np.asarray(robot.upper))
    np.testing.assert_allclose(got.clearance, want["clearance"], rtol=0, atol=1e-12)
    seg = got.clearance.min(axis=1)  # (B, n) over obstacles
    true = _dense_clearance(robot, q, OBSTACLES, SPHERES, count=400)
    half = 0.5 * (np.asarray(robot.rest_length) + q[:, 2::3]) / 15
    assert np.all(seg <= true + 1e-12) and np.all(true - seg <= half + 1e-9)
    fused = jax.jit(jax.vmap(lambda x: fast_margins(robot, padded_for_evaluation(sc), x, "curvature")))(jnp.asarray(q))
    n_obs, n_sph = len(OBSTACLES), len(SPHERES)
    fused_clear = np.concatenate([fused.clearance[:, :n_obs], fused.clearance[:, 2:2 + n_sph]], axis=1)
    np.testing.assert_allclose(fused_clear, got.clearance, rtol=0, atol=1e-12)
    np.testing.assert_allclose(fused.actuation, got.actuation, rtol=1e-12, atol=1e-12)


def test_body_mode_gradients_match_finite_differences():
    robot = p.paper_robot(radius=0.1)
    sc = p.make_scenario(robot, obstacles=OBSTACLES, spheres=SPHERES, clearance="body")
    q = jnp.array([0.3, 1.1, -0.1, 2.0, 0.7, -0.2, 4.0, 0.9, -0.3])
    f = jax.jit(lambda x: jnp.sum(p.config_margins(robot, sc, x).clearance))
    g = jax.grad(f)(q)
    h = 1e-6
    fd = np.array([(f(q.at[i].add(h)) - f(q.at[i].add(-h))) / (2 * h) for i in range(9)])
    np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-7)


def test_a_box_found_in_body_mode_has_no_dense_violation():
    """Alg. 1 (anchored at the straight pose) next to a wall 3 cm beyond the tube's
    surface, body mode, radius 5 cm: 2000 samples and the corners of the returned box,
    200 points per segment of the independent kinematics, no point of the tube inside
    the wall (and the wall is close: the check is not vacuous)."""
    robot = p.paper_robot(radius=0.05)
    wall = [((0.08, -2.0, 0.0), (0.5, 2.0, 3.5))]
    qT = np.array([0.0, 0.0, -0.3] * 3)
    sc = p.make_scenario(robot, obstacles=wall, target_configurations=qT, clearance="body")
    res = p.find_feasible_box(jax.random.key(0), robot, sc, options=p.FindBoxOptions(n_trials=300, n_check=300, mode="anchored"), anchor=qT)
    assert res.status == p.Status.FOUND
    qs = np.random.default_rng(0).uniform(res.box.lower, res.box.upper, (2000, 9))
    corners = p.box_points(res.box)[: 2**9]
    worst = _dense_clearance(robot, np.concatenate([qs, corners]), wall, [], count=200).min()
    assert 0 <= worst < 0.05


# ----------------------------------------------------------------------------- forces


def _wrenches(robot, q):
    return jax.vmap(lambda x: p.steady_state_wrench(robot, x))(jnp.asarray(q))


def test_max_force_is_the_force_the_allocation_needs():
    """max_force of feasible configurations: the allocation with force_bound =
    max_force is feasible and uses exactly max_force (1e-9); 0.1 % less is infeasible;
    the unbounded least-norm allocation uses at least as much."""
    rng = np.random.default_rng(5)
    q = rng.uniform(ROBOT.lower, ROBOT.upper, (400, 9))
    sc = p.make_scenario(ROBOT)
    m = jax.vmap(lambda x: p.config_margins(ROBOT, sc, x))(jnp.asarray(q))
    ok = np.asarray((m.actuation >= 0).all(axis=1))
    assert ok.sum() >= 5
    w = _wrenches(ROBOT, q[ok])
    need = np.asarray(m.max_force)[ok]  # (k, 3)
    np.testing.assert_allclose(need, jax.vmap(lambda x: p.required_force(ROBOT, x))(w), rtol=1e-12)
    alloc = jax.jit(p.allocate)
    for i in range(w.shape[0]):
        at = ROBOT.replace(force_bound=need[i] * (1 + 1e-12))  # the facet is met with equality
        f, feas = alloc(at, w[i])
        assert bool(np.all(feas))
        np.testing.assert_allclose(np.abs(np.asarray(f)).reshape(3, 4).max(axis=1), need[i], rtol=1e-9)
        _, feas_less = alloc(ROBOT.replace(force_bound=need[i] * (1 - 1e-3)), w[i])
        assert not bool(np.any(feas_less))
        f_free, _ = alloc(ROBOT, w[i])
        assert np.all(np.abs(np.asarray(f_free)).reshape(3, 4).max(axis=1) >= need[i] * (1 - 1e-12))


def test_max_force_is_infinite_outside_the_cone():
    """The x10-mass robot's straight pose cannot be held at any force (outside the
    vacuum cone): its max_force is inf on those segments, finite elsewhere."""
    heavy = p.paper_robot(mass_scale=10.0)
    q = jnp.array([0.0, 0.0, -0.2] * 3)
    m = p.config_margins(heavy, p.make_scenario(heavy), q)
    cone = np.asarray(p.admissible_margin(heavy, p.steady_state_wrench(heavy, q))) >= 0
    assert not cone.all()
    np.testing.assert_array_equal(np.isinf(np.asarray(m.max_force)), ~cone)


def test_required_force_is_the_bound_of_the_admissible_set():
    """On random wrenches inside the cone: admissible at the required force, not below,
    for vacuum and pressure robots."""
    rng = np.random.default_rng(2)
    for actuation, sign in (("vacuum", -1.0), ("pressure", 1.0)):
        robot = p.make_robot(1, actuation=actuation)
        for _ in range(50):
            w = jnp.asarray([[rng.normal(), rng.normal(), sign * rng.uniform(5, 30)]])
            if float(p.admissible_margin(robot, w)[0]) < 0:
                continue
            F = float(p.required_force(robot, w)[0])
            assert float(p.admissible_margin(robot.replace(force_bound=[F * (1 + 1e-12)]), w)[0]) >= 0
            assert float(p.admissible_margin(robot.replace(force_bound=[F * (1 - 1e-6)]), w)[0]) < 0


def test_finite_force_bound_decides_and_results_report_max_force():
    """With force_bound = 20 N: no feasible configuration needs more; Alg. 2 reports
    the largest force of its samples, the same as without the bound, and accepts the
    box iff that force is within the bound."""
    robot = p.paper_robot(force_bound=20.0)
    sc = p.make_scenario(robot)
    rng = np.random.default_rng(8)
    q = rng.uniform(robot.lower, robot.upper, (2000, 9))
    m = jax.jit(jax.vmap(lambda x: p.config_margins(robot, sc, x)))(jnp.asarray(q))
    feas = np.asarray(p.is_feasible(m))
    assert feas.any() and not feas.all()
    assert np.asarray(m.max_force)[feas].max() <= 20.0 * (1 + 1e-12)
    box = p.Box(np.array([0.0, 0.0, -0.3] * 3), np.array([0.5, 0.2, -0.25] * 3))
    inc_free = p.check_inclusion(jax.random.key(1), ROBOT, p.make_scenario(ROBOT), box, n_check=256)
    need = float(inc_free.max_force)
    assert bool(inc_free.included) and 1.0 < need < 20.0
    for bound in (20.0, 0.95 * need):
        bounded = ROBOT.replace(force_bound=jnp.full((3,), bound))
        inc = p.check_inclusion(jax.random.key(1), bounded, p.make_scenario(bounded), box, n_check=256)
        np.testing.assert_allclose(float(inc.max_force), need, rtol=1e-12)
        assert bool(inc.included) == (bound >= need)


# ----------------------------------------------------------------------------- singular band


def _band_edge(robot, sc, q, i, lo, hi):
    """theta_i in [lo, hi] where segment i's max_force crosses the band's force
    (bisection: below it at lo, above it at hi)."""
    F = sc.singular_force
    f = jax.jit(lambda t: p.config_margins(robot, sc, q.at[3 * i + 1].set(t)).max_force[i])
    assert float(f(lo)) < F < float(f(hi))
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if float(f(mid)) < F else (lo, mid)
    return 0.5 * (lo + hi)


@pytest.mark.parametrize("singular_force", [pytest.param(1e4, marks=pytest.mark.slow), 500.0])  # 1e4: 20 s, slow tier
def test_band_edge_is_continuous_with_finite_differences_on_both_sides(singular_force):
    """Across the band's edge (max_force = singular_force) below pi: the margin is
    continuous (the jump over 2e-9 rad is below 1e-5 N m), 0 or negative there, and its
    gradient equals central finite differences on both sides; no configuration needing
    more than the band is feasible."""
    sc = p.make_scenario(ROBOT, singular_force=singular_force)
    # segment 2 inside the vacuum cone from theta = 2 up to pi (finite force needs)
    q = jnp.array([5.489, 2.968, -0.044, 4.812, 2.0, -0.436, 0.462, 0.442, -0.066])
    edge = _band_edge(ROBOT, sc, q, 1, 2.0, math.pi - 1e-9)
    act = jax.jit(lambda x: p.config_margins(ROBOT, sc, x).actuation[1])
    at = lambda t: q.at[4].set(t)
    # continuous: the jump over [edge - h, edge + h] shrinks with h like the slope
    slope = max(abs(float(jax.grad(act)(at(edge + s))[4])) for s in (-1e-6, 1e-6))
    for h in (1e-6, 1e-8, 1e-10):
        assert abs(float(act(at(edge - h))) - float(act(at(edge + h)))) <= 4 * h * slope + 1e-9
    assert float(act(at(edge))) <= 1e-9 * max(1.0, slope)
    for t in (edge - 1e-3, edge + 1e-3):
        g = jax.grad(act)(at(t))
        h = 1e-7
        fd = np.array([(act(at(t).at[j].add(h)) - act(at(t).at[j].add(-h))) / (2 * h) for j in range(9)])
        np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-5 * max(1.0, float(np.abs(fd).max())))
    ts = np.linspace(edge - 0.05, math.pi + 0.05, 257)
    m = jax.vmap(lambda t: p.config_margins(ROBOT, sc, at(t)))(jnp.asarray(ts))
    feas = np.asarray(p.is_feasible(m))
    assert not np.any(feas & (np.asarray(m.max_force).max(axis=1) > singular_force))
    assert not np.any(feas[(ts > edge) & (ts < 2 * math.pi - edge)])


@pytest.mark.parametrize("variant", ["curvature", pytest.param("paper", marks=pytest.mark.slow)])
@pytest.mark.parametrize("theta", [math.pi, 2 * math.pi, math.pi - 1e-6, math.pi - 1e-9, math.pi + 1e-9])
def test_at_and_near_pi_infeasible_finite_values_and_gradients(theta, variant):
    """At pi and 2 pi exactly (and just off pi): infeasible, margins finite and below
    -Delta F / 2, max_force above the band, gradients finite, in each variant and in
    the fused kernel."""
    sc = p.make_scenario(ROBOT, obstacles=OBSTACLES)
    q = jnp.array([0.3, 0.5, -0.2, 1.0, theta, -0.2, 0.0, 0.4, -0.1])
    # one variant per case: the paper's is in the slow tier (it compiles everything again)
    m = p.config_margins(ROBOT, sc, q, variant=variant)
    assert not bool(p.is_feasible(m))
    a = float(m.actuation[1])
    assert np.isfinite(a) and a < -0.5 * 0.2 * sc.singular_force
    assert float(m.max_force[1]) > sc.singular_force
    for leaf in m[:4]:
        assert np.isfinite(np.asarray(leaf)).all()
    g = jax.grad(lambda x: p.min_margin(p.config_margins(ROBOT, sc, x, variant=variant)))(q)
    assert np.isfinite(np.asarray(g)).all()
    fused = _FUSED(ROBOT, padded_for_evaluation(sc), q, variant)
    np.testing.assert_allclose(fused.actuation, m.actuation, rtol=1e-10, atol=1e-9)


def test_fig6b_like_configuration_needs_more_than_a_bound_and_is_rejected_by_it():
    """The x10-mass robot at theta_1 = 2.95 (where Fig. 6(b)'s box sits) needs more than
    30 N; with force_bound = 30 N the configuration is infeasible."""
    heavy = p.paper_robot(mass_scale=10.0)
    q = jnp.array([0.0, 2.95, -0.2, 0.0, 0.0, -0.2, 0.0, 0.0, -0.2])
    need = float(jnp.max(p.config_margins(heavy, p.make_scenario(heavy), q).max_force))
    assert need > 30.0
    bounded = heavy.replace(force_bound=jnp.full((3,), 30.0))
    assert not bool(p.is_feasible(p.config_margins(bounded, p.make_scenario(bounded), q)))


def test_grow_box_rejects_a_box_around_pi():
    """A final check of a box whose theta interval holds pi fails (singular_inside),
    whatever its samples say."""
    from pccjax._src.feasibility.certify import singular_point

    box = p.Box(np.array([0.0, 3.0, -0.3, 0, 0, -0.3, 0, 0, -0.3]), np.array([0.5, 3.2, -0.2, 0.5, 0.3, -0.2, 0.5, 0.3, -0.2]))
    q = singular_point(ROBOT, box)
    assert q is not None and q[1] == math.pi and np.all(q >= box.lower) and np.all(q <= box.upper)
    assert singular_point(ROBOT, p.Box(box.lower, box.upper.copy() * 0 + np.array([0.5, 3.1, -0.2] * 3))) is None


# ----------------------------------------------------------------------------- bad input


@pytest.mark.parametrize("kwargs, field", [
    (dict(clearance="tube"), "clearance"),
    (dict(body_points=1), "body_points"),
    (dict(body_points=2.5), "body_points"),
    (dict(singular_force=0.0), "singular_force"),
    (dict(singular_force=-1.0), "singular_force"),
    (dict(singular_force=math.nan), "singular_force"),
])
def test_bad_scenario_options_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        p.make_scenario(ROBOT, **kwargs)


@pytest.mark.parametrize("kwargs, field", [
    (dict(radius=-0.1), "radius"),
    (dict(force_bound=0.0), "force_bound"),
    (dict(force_bound=-3.0), "force_bound"),
])
def test_bad_robot_options_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        p.paper_robot(**kwargs)


@pytest.mark.parametrize("text, field", [
    ("[robot]\nradius = -0.2\n", "robot.radius"),
    ("[robot]\nforce_bound = 0.0\n", "robot.force_bound"),
    ("[check]\nclearance = \"tube\"\n", "check.clearance"),
    ("[check]\nbody_points = 1\n", "check.body_points"),
    ("[check]\nsingular_force = -5.0\n", "check.singular_force"),
    ("[check]\nspeed = 1\n", "check"),
])
def test_bad_toml_options_name_the_key_and_give_one_cli_line(tmp_path, capsys, text, field):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ValueError, match=field):
        p.load_scenario(path)
    from pccjax import cli

    assert cli.main(["feasible", "--scenario", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert field in err and len(err.splitlines()) == 1


def test_toml_options_reach_the_robot_and_the_scenario(tmp_path):
    path = tmp_path / "ok.toml"
    path.write_text("[robot]\nradius = 0.2\nforce_bound = 30.0\n[check]\nclearance = \"body\"\nbody_points = 8\n"
                    "singular_force = 2e3\n")
    robot, sc = p.load_scenario(path)
    np.testing.assert_array_equal(robot.radius, 0.2)
    np.testing.assert_array_equal(robot.force_bound, 30.0)
    assert (sc.clearance, sc.body_points, sc.singular_force) == ("body", 8, 2e3)
