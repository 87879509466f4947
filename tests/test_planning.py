"""Constrained IK (paper eq. 20) and trajectories inside a box (docs/control.md §4).

Tip positions are checked with the independent NumPy model (tests/numpy_reference.py);
the closest point for an unreachable target against a geometric answer and against
SciPy's bounded L-BFGS-B on the NumPy model; trajectories against their closed forms.
float64 throughout (tests/conftest.py), tolerances stated in place.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import minimize

import numpy_reference as ref
import pccjax as p
from pccjax._src.planning.ik import IK_NOT_REACHED, IK_REACHED, IKResult, constrained_ik, ik_status_message, plan_waypoints, IKOptions
from pccjax._src.planning.trajectories import linear_trajectory, quintic_trajectory, waypoint_trajectory
from pccjax._src.control.simulation import trajectory_reference

PAPER = p.paper_robot()
L0 = np.asarray(PAPER.rest_length)
# a box of the kind Alg. 1 returns (paper chart), away from theta = 0
LB = np.array([0.2, 0.1, -0.4] * 3)
UB = np.array([2.0, 1.2, -0.05] * 3)
BOX = (LB, UB)
ONE = p.make_robot(1)


def _uniform(rng, lb, ub, m):
    return lb[None, :] + (ub - lb)[None, :] * rng.uniform(size=(m, lb.size))


def _inside(q, lb, ub):
    q = np.asarray(q)
    return bool(np.all(q >= lb) and np.all(q <= ub))


@pytest.fixture(scope="module")
def reachable():
    """16 targets = tips of configurations in the box (half of them with some
    coordinates exactly on a bound, so the active set matters), solved from
    random starts inside the box, batched."""
    rng = np.random.default_rng(1)
    q_true = _uniform(rng, LB, UB, 16)
    on_bound = rng.uniform(size=q_true.shape) < 0.3
    q_true[8:] = np.where(on_bound[8:], np.where(rng.uniform(size=(8, 9)) < 0.5, LB, UB), q_true[8:])
    x = ref.tip_position(q_true, L0)
    q0 = _uniform(rng, LB, UB, 16)
    return x, q0, constrained_ik(PAPER, BOX, x, q0, options=IKOptions(n_steps=40))


def test_ik_reaches_reachable_targets_inside_the_box(reachable):
    x, _, res = reachable
    assert isinstance(res, IKResult) and res.q.shape == (16, 9) and res.status.shape == (16,)
    tip_ref = ref.tip_position(np.asarray(res.q), L0)  # independent forward kinematics
    err = np.linalg.norm(tip_ref - x, axis=1)
    assert np.all(err <= 1e-6), err
    np.testing.assert_allclose(np.asarray(res.error), err, atol=1e-12)
    assert np.all(np.asarray(res.status) == IK_REACHED) and np.all(np.asarray(res.reached))
    assert _inside(res.q, LB, UB)


def test_ik_single_target_matches_the_batch(reachable):
    x, q0, res = reachable
    one = constrained_ik(PAPER, BOX, x[3], q0[3], options=IKOptions(n_steps=40))
    assert one.q.shape == (9,) and one.error.shape == ()
    np.testing.assert_allclose(np.asarray(one.q), np.asarray(res.q[3]), rtol=0, atol=1e-12)


def test_ik_unreachable_straight_up_returns_the_closest_point():
    # The tip can be no higher than sum(L0) = 3 m (straight, dL = 0), so for a target
    # at z = 4 m the closest point is exactly that pose, at distance 1 m.
    box = (np.array([0.0, 0.0, -0.5] * 3), np.array([2 * np.pi, 1.0, 0.0] * 3))
    res = constrained_ik(
        PAPER,
        box,
        jnp.array([0.0, 0.0, 4.0]),
        jnp.array([0.4, 0.3, -0.2] * 3),
        options=IKOptions(n_steps=40),
    )
    assert int(res.status) == IK_NOT_REACHED and not bool(res.reached)
    assert "closest point" in ik_status_message(res.status)
    np.testing.assert_allclose(float(res.error), 1.0, atol=1e-9)
    q = np.asarray(res.q).reshape(3, 3)
    np.testing.assert_allclose(q[:, 1:], 0.0, atol=1e-9)  # theta = 0, dL = 0 (on bounds)
    assert _inside(res.q, *box)


def test_ik_unreachable_inside_a_small_box_matches_bounded_least_squares():
    # One segment in a small box; the target is the tip of a pose well outside it.
    lb, ub = np.array([0.2, 0.3, -0.3]), np.array([0.6, 0.8, -0.1])
    x = ref.tip_position(np.array([[1.0, 1.3, 0.0]]), np.ones(1))[0]

    def dist2(q):
        return float(np.sum((ref.tip_position(q[None, :], np.ones(1))[0] - x) ** 2))

    rng = np.random.default_rng(2)
    best = min(
        (minimize(dist2, q0, method="L-BFGS-B", bounds=list(zip(lb, ub)), options=dict(ftol=1e-15, gtol=1e-12))
         for q0 in _uniform(rng, lb, ub, 8)),
        key=lambda r: r.fun,
    )
    res = constrained_ik(ONE, (lb, ub), x, (lb + ub) / 2, options=IKOptions(n_steps=60))
    assert int(res.status) == IK_NOT_REACHED
    assert _inside(res.q, lb, ub)
    np.testing.assert_allclose(float(res.error), np.sqrt(best.fun), rtol=1e-7)
    np.testing.assert_allclose(np.asarray(res.q), best.x, atol=1e-4)  # L-BFGS-B's own accuracy


def test_ik_start_outside_the_box_is_projected_first():
    lb, ub = np.array([0.2, 0.3, -0.3]), np.array([0.6, 0.8, -0.1])
    x = ref.tip_position(np.array([[0.4, 0.5, -0.2]]), np.ones(1))[0]
    res = constrained_ik(ONE, (lb, ub), x, jnp.array([3.0, 2.0, 0.0]), options=IKOptions(n_steps=60))
    assert int(res.status) == IK_REACHED and float(res.error) <= 1e-6
    assert _inside(res.q, lb, ub)


def test_ik_validates_inputs():
    good = dict(robot=ONE, box=(np.zeros(3), np.ones(3)), x_ref=np.zeros(3), q0=np.zeros(3))
    bad_cases = [
        (dict(box=(np.ones(3), np.zeros(3))), "is above"),
        (dict(box=(np.zeros(2), np.ones(3))), "shape"),
        (dict(box=np.zeros(3)), "pair"),
        (dict(x_ref=np.zeros(2)), "x_ref"),
        (dict(x_ref=np.array([0.0, np.nan, 0.0])), "NaN"),
        (dict(q0=np.zeros(9)), "q0"),
        (dict(x_ref=np.zeros((2, 3)), q0=np.zeros((3, 3))), "batch sizes"),
    ]
    for change, msg in bad_cases:
        args = {**good, **change}
        with pytest.raises(ValueError, match=msg):
            constrained_ik(args["robot"], args["box"], args["x_ref"], args["q0"])
    with pytest.raises(ValueError, match="steps"):
        constrained_ik(ONE, good["box"], good["x_ref"], good["q0"], options=IKOptions(n_steps=0))
    with pytest.raises(ValueError, match="damping"):
        constrained_ik(ONE, good["box"], good["x_ref"], good["q0"], options=IKOptions(damping=-1.0))


# --------------------------------------------------------------------------- trajectories

QA = np.array([0.3, 0.2, -0.3, 1.0, 0.5, -0.1, 1.9, 1.1, -0.4])
QB = np.array([1.5, 0.9, -0.1, 0.2, 1.2, -0.35, 0.4, 0.1, -0.05])
_jit_vel_acc = jax.jit(
    lambda fn, t: jax.jvp(lambda s: jax.jvp(fn, (s,), (jnp.ones_like(s),))[1], (t,), (jnp.ones_like(t),)),
    static_argnums=0,
)


def _pos_vel_acc(fn, t):
    (v, a) = _jit_vel_acc(fn, jnp.asarray(t, dtype=jnp.float64))
    return np.asarray(fn(jnp.asarray(t))), np.asarray(v), np.asarray(a)


def test_linear_trajectory_is_the_papers_interpolation_with_constant_velocity():
    t_fin, t0 = 2.0, 0.5
    fn = linear_trajectory(QA, QB, t_fin, t_start=t0, box=BOX)
    for t in (0.5, 0.9, 1.5, 2.3, 2.5):
        q, v, a = _pos_vel_acc(fn, t)
        s = (t - t0) / t_fin
        np.testing.assert_allclose(q, (1 - s) * QA + s * QB, rtol=0, atol=1e-15)
        if t < 2.5:
            np.testing.assert_allclose(v, (QB - QA) / t_fin, rtol=1e-14, atol=1e-15)
        np.testing.assert_allclose(a, 0.0, atol=1e-15)
    np.testing.assert_array_equal(np.asarray(fn(0.0)), QA)  # holds before the start
    np.testing.assert_array_equal(np.asarray(fn(10.0)), QB)  # and after the end
    np.testing.assert_allclose(_pos_vel_acc(fn, 10.0)[1], 0.0, atol=0)


def test_quintic_trajectory_has_zero_velocity_and_acceleration_at_the_ends():
    t_fin = 2.0
    fn = quintic_trajectory(QA, QB, t_fin, box=BOX)
    d = QB - QA
    for t in (0.0, t_fin):
        q, v, a = _pos_vel_acc(fn, t)
        np.testing.assert_array_equal(q, QA if t == 0 else QB)
        np.testing.assert_allclose(v, 0.0, atol=1e-15)
        np.testing.assert_allclose(a, 0.0, atol=1e-14)
    q, v, a = _pos_vel_acc(fn, 0.5 * t_fin)  # s(1/2) = 1/2, s'(1/2) = 15/8, s''(1/2) = 0
    np.testing.assert_allclose(q, QA + 0.5 * d, atol=1e-15)
    np.testing.assert_allclose(v, 15 / 8 * d / t_fin, rtol=1e-13)
    np.testing.assert_allclose(a, 0.0, atol=1e-13)
    q, v, a = _pos_vel_acc(fn, 0.25 * t_fin)  # s''(tau) = 60 tau - 180 tau^2 + 120 tau^3
    np.testing.assert_allclose(a, (60 * 0.25 - 180 * 0.0625 + 120 * 0.015625) * d / t_fin**2, rtol=1e-12)


def test_trajectories_stay_inside_the_box_even_between_extreme_corners():
    rng = np.random.default_rng(3)
    corners = np.where(rng.uniform(size=(6, 9)) < 0.5, LB, UB)  # waypoints on the box's corners
    ts = jnp.asarray(rng.uniform(-1.0, 14.0, size=2000))
    for profile in ("linear", "quintic"):
        fn = waypoint_trajectory(corners, move_time=1.7, dwell_time=0.6, profile=profile, box=BOX)
        q = np.asarray(jax.jit(jax.vmap(fn))(ts))
        assert _inside(q, LB, UB)


def test_waypoint_trajectory_dwells_and_is_smooth_across_waypoints():
    w = np.stack([QA, QB, QA, QB])  # back and forth (paper Fig. 9)
    move, dwell = 1.5, 0.5
    fn = waypoint_trajectory(w, move_time=move, dwell_time=dwell)
    np.testing.assert_allclose(fn.arrival_times, [0.0, 2.0, 4.0, 6.0])
    assert fn.duration == 7.0
    for k, t_arr in enumerate(fn.arrival_times):
        for t in (t_arr + dwell * 0.01, t_arr + dwell * 0.99):  # dwelling at waypoint k
            q, v, a = _pos_vel_acc(fn, t)
            np.testing.assert_array_equal(q, w[k])
            np.testing.assert_allclose(v, 0.0, atol=0)
    q, v, _ = _pos_vel_acc(fn, 2.0 + dwell + 0.5 * move)  # middle of move 1 (QB -> QA)
    np.testing.assert_allclose(q, 0.5 * (QA + QB), atol=1e-15)
    np.testing.assert_allclose(v, 15 / 8 * (QA - QB) / move, rtol=1e-13)
    # velocity and acceleration are continuous where a move meets a dwell
    for t_edge in (dwell + move, 2 * (dwell + move) + dwell):
        lo, hi = _pos_vel_acc(fn, t_edge - 1e-7), _pos_vel_acc(fn, t_edge + 1e-7)
        np.testing.assert_allclose(lo[1], hi[1], atol=1e-12)
        np.testing.assert_allclose(lo[2], hi[2], atol=1e-5)


def test_trajectory_works_as_a_simulation_reference():
    fn = quintic_trajectory(QA, QB, 2.0)
    reference = trajectory_reference(fn, chart="paper")
    ref_t = jax.jit(reference)(jnp.asarray(0.7))
    k_of_t = lambda t: ref.to_curvature(np.asarray(fn(jnp.asarray(t)))[None, :])[0]
    h = 1e-4  # central differences of the independent chart map: error O(h^2) ~ 1e-8
    np.testing.assert_allclose(np.asarray(ref_t.k), k_of_t(0.7), atol=1e-14)
    np.testing.assert_allclose(np.asarray(ref_t.kd), (k_of_t(0.7 + h) - k_of_t(0.7 - h)) / (2 * h), atol=1e-7)
    kdd = (k_of_t(0.7 + h) - 2 * k_of_t(0.7) + k_of_t(0.7 - h)) / h**2
    np.testing.assert_allclose(np.asarray(ref_t.kdd), kdd, atol=1e-5)


def test_trajectory_validates_inputs():
    with pytest.raises(ValueError, match="outside the box"):
        linear_trajectory(QA, UB + 0.1, 1.0, box=BOX)
    with pytest.raises(ValueError, match="move_time"):
        quintic_trajectory(QA, QB, 0.0)
    with pytest.raises(ValueError, match="profile"):
        waypoint_trajectory(np.stack([QA, QB]), move_time=1.0, profile="cubic")
    with pytest.raises(ValueError, match="m >= 2"):
        waypoint_trajectory(QA[None, :], move_time=1.0)
    with pytest.raises(ValueError, match="dwell_time"):
        waypoint_trajectory(np.stack([QA, QB]), move_time=1.0, dwell_time=-1.0)


def test_plan_waypoints_square_of_five_targets():
    # paper Fig. 8: five targets along a square (the last closes it), in free space
    centre = ref.tip_position(((LB + UB) / 2)[None, :], L0)[0]
    sq = np.array([[0, 0], [0.3, 0], [0.3, 0.3], [0, 0.3], [0, 0]])
    targets = centre[None, :] + np.stack([sq[:, 0], sq[:, 1], np.zeros(5)], axis=1)
    path, ik = plan_waypoints(
        PAPER,
        BOX,
        targets,
        (LB + UB) / 2,
        move_time=2.0,
        dwell_time=1.0,
        options=IKOptions(n_steps=40),
    )
    assert path.waypoints.shape == (6, 9) and ik.q.shape == (5, 9)
    assert np.all(np.asarray(ik.reached))
    tips = ref.tip_position(np.stack([np.asarray(path(t)) for t in path.arrival_times[1:]]), L0)
    np.testing.assert_allclose(tips, targets, atol=1e-6)
    assert _inside(path.waypoints, LB, UB)


def test_plan_waypoints_turns_the_bending_plane_when_the_descent_straightens():
    # a square of side 0.2 m (Fig. 8's corners) from the straight pose, in a box with
    # little room in theta: from the second corner the descent from the previous
    # solution alone straightens the robot (theta -> 0, where the tip does not depend
    # on phi) and stops at the centre; a start with phi turned reaches the corner
    lb = np.array([0.0, 0.0, -0.5] * 3)
    ub = np.array([2 * np.pi, 0.1096, -0.2183, 2 * np.pi, 0.0523, -0.1965, 2 * np.pi, 1.0903, -0.173])
    c = np.array([[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1], [-0.1, 0.1], [-0.1, -0.1]])
    targets = np.concatenate([c, np.full((5, 1), 1.78)], axis=1)
    _, ik = plan_waypoints(PAPER, (lb, ub), targets, np.array([0.0, 0.0, -0.4] * 3), move_time=1.0)
    assert np.all(np.asarray(ik.reached)), ik.error
    np.testing.assert_allclose(ref.tip_position(np.asarray(ik.q), L0), targets, atol=1e-6)
    assert _inside(np.asarray(ik.q), lb, ub)
