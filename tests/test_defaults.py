"""Every public function called with only its required arguments (all defaults), on the
paper's robot and on a one-segment robot: finite results of the documented shapes, no
ValueError from a default. The searches with their full default budgets are in the slow
tier (test_searches_with_full_defaults), and so is the paper robot's round (the
one-segment robot's runs in the default tier)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pccjax as p

ROBOTS = {"paper": p.paper_robot(), "one_segment": p.make_robot(1)}


def _finite(tree):
    for leaf in jax.tree.leaves(tree):
        a = np.asarray(leaf)
        if a.dtype.kind == "f":
            assert np.isfinite(a).all()


# the paper's robot compiles every function a second time: slow tier
@pytest.fixture(params=[pytest.param("paper", marks=pytest.mark.slow), "one_segment"])
def robot(request):
    return ROBOTS[request.param]


def test_model_functions_with_defaults(robot):
    n = robot.n_segments
    q = jnp.asarray(np.tile([0.3, 0.6, -0.2], n))
    qd = jnp.asarray(np.tile([0.1, -0.2, 0.05], n))
    k = p.to_curvature(q)
    np.testing.assert_allclose(p.from_curvature(k), q, atol=1e-12)
    for f in (p.forward_kinematics, p.tip_position, p.backbone, p.check_points, p.mass_matrix, p.gravity_vector,
              p.damping_matrix, p.actuation_matrix, p.steady_state_wrench):
        _finite(f(robot, q))
    _finite(p.segment_transform(q[:3], robot.rest_length[0]))
    _finite(p.alpha(q[:3], robot.rest_length[0]))
    _finite(p.alpha_inv(q[:3], robot.rest_length[0]))
    _finite(p.coriolis_matrix(robot, q, qd))
    _finite(p.energy(robot, q, qd))
    _finite(p.stiffness_matrix(robot))
    _finite(p.forward_dynamics(robot, q, qd, jnp.zeros(3 * n)))
    w = p.steady_state_wrench(robot, q)
    for f in (p.admissible_margin, p.allocate, p.required_force):
        _finite(f(robot, w))
    _finite(p.force_bounds(robot)[1])
    _finite(p.chamber_matrix(0.2))
    _finite(p.allocate_segment(w[0], 0.2, -jnp.inf, 0.0)[0])
    _finite(p.segment_margin(w[0], 0.2, -jnp.inf, 0.0))
    M = p.chamber_matrix_from_layout(p.PAPER_LAYOUT_ANGLES, [0.2] * 4)
    _finite(p.allocate_layout(w[0], M, -jnp.inf, 0.0)[0])
    assert p.compiler_options() is None or isinstance(p.compiler_options(), dict)


def test_control_and_simulation_with_defaults(robot):
    n = robot.n_segments
    q = jnp.asarray(np.tile([0.3, 0.6, -0.2], n))
    gains = p.default_gains(robot)
    ref = p.reference_from_paper(q)
    state = p.state_from_paper(q, jnp.zeros(3 * n))
    f, info = p.control_forces(robot, gains, state, ref)
    _finite(f)
    _finite(p.pd_compensation(robot, gains, q, jnp.zeros(3 * n), q, jnp.zeros(3 * n), jnp.zeros(3 * n)))
    _finite(p.applied_forces(robot, p.to_curvature(q), f))
    _finite(p.plant_derivative(robot, state, f))
    _finite(p.rk4_step(robot, state, f, 1e-3))
    traj = p.simulate(robot, p.PDController(gains), state, dt=1e-3, steps=20, reference=ref)
    assert bool(traj.finite)
    path = p.linear_trajectory(q, q + 0.05, 1.0)
    _finite(p.trajectory_reference(path)(0.5))
    _finite(p.quintic_trajectory(q, q + 0.05, 1.0)(0.5))
    _finite(p.waypoint_trajectory(jnp.stack([q, q + 0.05]), move_time=1.0)(0.5))


def test_feasibility_functions_with_defaults(robot, tmp_path):
    n = robot.n_segments
    sc = p.make_scenario(robot)
    q = jnp.asarray(np.tile([0.3, 0.6, -0.2], n))
    m = p.config_margins(robot, sc, q)
    _finite(m)
    assert p.is_feasible(m).shape == () and p.targets_reached(m).shape == (0,)
    _finite(p.min_margin(m))
    box = p.Box(np.tile([0.0, 0.0, -0.3], n), np.tile([0.5, 0.3, -0.2], n))
    inc = p.check_inclusion(jax.random.key(0), robot, sc, box)
    assert bool(inc.included) in (True, False) and math.isfinite(float(inc.max_force))
    assert p.box_points(box).shape[1] == 3 * n and p.aligned_points(box).shape[1] == 3 * n
    assert p.singular_inside(robot, box) is False
    _finite(p.box_signed_distance(jnp.zeros(3), jnp.array([[1.0, 1, 1], [2, 2, 2]])))
    _finite(p.trial_box(jax.random.key(0), sc, 0)[:2])
    ws = p.tip_workspace(jax.random.key(0), robot, box, n_samples=1000)
    assert p.voxel_volume(ws) > 0
    ik = p.constrained_ik(robot, box, p.tip_position(robot, q), 0.5 * (box.lower + box.upper))
    assert ik.q.shape == (3 * n,)
    plan = p.plan_waypoints(robot, box, p.tip_position(robot, 0.5 * (box.lower + box.upper))[None], box.lower,
                            move_time=1.0)
    assert plan is not None
    path = tmp_path / "s.toml"
    path.write_text("")
    p.load_scenario(path)
    assert p.ik_status_message(p.IK_REACHED)


@pytest.mark.slow
def test_searches_with_full_defaults(robot):
    """find_feasible_box, certify_box and grow_box with every default (the paper's
    1000 x 1000 budget, 10^6 certification samples, grow_box's priced budget and its
    own anchor): no error, and grow_box's box certified."""
    sc = p.make_scenario(robot)
    res = p.find_feasible_box(jax.random.key(0), robot, sc)
    assert res.status in (p.Status.FOUND, p.Status.NO_CANDIDATE)
    g = p.grow_box(jax.random.key(0), robot, sc)
    assert g.status == p.Status.FOUND and g.anchor is not None
    assert np.all(g.q_lb <= g.anchor) and np.all(g.anchor <= g.q_ub)
    c = p.certify_box(jax.random.key(1), robot, sc, g)
    assert c.certified, c


def test_grow_box_finds_its_own_anchor_one_segment():
    """No anchor, no target: grow_box picks a feasible sample as its anchor, reports
    it, stays inside its (default, priced) budget and returns a box that contains it
    and passes a certification."""
    robot = ROBOTS["one_segment"]
    sc = p.make_scenario(robot, obstacles=[((0.3, -1.0, 0.0), (0.6, 1.0, 2.0))])
    g = p.grow_box(jax.random.key(2), robot, sc, n_final=512, final_pgd_steps=20, final_starts=2)
    assert g.status == p.Status.FOUND and g.anchor is not None
    assert np.all(g.q_lb <= g.anchor) and np.all(g.anchor <= g.q_ub) and g.objective > 0
    m = p.config_margins(robot, sc, jnp.asarray(g.anchor))
    assert bool(p.is_feasible(m))
    c = p.certify_box(jax.random.key(3), robot, sc, g, n_samples=2**14)
    assert c.certified, c
