"""The benchmarks' speed-written NumPy baselines (benchmarks/numpy_fast.py) compute what
the library computes: the constraint margins and verdicts of ``pccjax.config_margins``
(curvature variant, check points, singular band), Alg. 2's verdict on the samples
``check_inclusion`` draws, and the dynamics terms and ``pccjax.forward_dynamics``
(with Coriolis and damping), to round-off on random configurations."""

import math
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pccjax as p
from pccjax._src.feasibility.sampling import check_sample, key_data

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "benchmarks"))
import numpy_fast as nfast  # noqa: E402

OBSTACLES = [([0.5, -0.2, 0.0], [0.9, 0.2, 2.0]), ([-0.3, 0.6, 1.0], [0.3, 1.2, 1.6])]
SPHERES = [([0.0, -0.8, 1.5], 0.3)]
TARGETS = [([-1.0, -0.2, 1.5], [-0.6, 0.2, 2.0]), ([-3.0, -3.0, -3.0], [3.0, 3.0, 3.0])]
TOL = 1e-9
# the paper robot's segment 2 is inside the vacuum cone from theta_2 = 2.8 up to pi here
# (finite force needs, crossing singular_force = 1e4 N below pi; tests/test_body_force.py)
BAND_Q = np.array([5.489, 2.968, -0.044, 4.812, 2.0, -0.436, 0.462, 0.442, -0.066])


def _configurations(robot, n, seed):
    """Uniform in the limits, plus straight and nearly straight segments and a
    segment on both sides of the singular band's edge below theta = pi (the second
    segment of BAND_Q, inside the vacuum cone from theta = 2.8 up to pi)."""
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(robot.lower), np.asarray(robot.upper)
    q = rng.uniform(lo, hi, (n, lo.shape[0]))
    q[:10, 1::3] = 0.0
    q[10:40, 1::3] *= 10.0 ** rng.uniform(-9, -1, (30, 1))
    if lo.shape[0] == 9:
        q[40:80] = BAND_Q
        q[40:80, 4] = math.pi - 10.0 ** np.linspace(-6, -0.7, 40)
    return q


def _library_margins(robot, scenario, q):
    f = jax.jit(jax.vmap(lambda x: p.config_margins(robot, scenario, x)))
    return {k: np.asarray(v) for k, v in f(jnp.asarray(q))._asdict().items()}


def _assert_margins_agree(lib, fast):
    for k, a in lib.items():
        b = fast[k]
        assert a.shape == b.shape, k
        assert np.array_equal(np.isinf(a), np.isinf(b)), k  # max_force: inf where no bound produces the wrench
        fin = np.isfinite(a)
        a, b = a[fin], b[fin]
        scale = np.maximum(1.0, np.abs(a))
        assert np.all(np.abs(a - b) <= TOL * scale), (k, np.max(np.abs(a - b) / scale, initial=0.0))


@pytest.mark.parametrize(
    "robot_kw",
    [dict(), dict(force_bound=30.0), dict(actuation="pressure", force_bound=50.0)],
    ids=["paper-unbounded", "vacuum-bounded", "pressure-bounded"],
)
def test_fast_margins_equal_config_margins(robot_kw):
    robot = p.paper_robot(**robot_kw)
    scenario = p.make_scenario(robot, obstacles=OBSTACLES, spheres=SPHERES, targets=TARGETS)
    q = _configurations(robot, 300, 0)
    lib = _library_margins(robot, scenario, q)
    fast = nfast.margins(q, nfast.feasible_model(robot, scenario), chunk=128)
    _assert_margins_agree(lib, fast)
    feasible = np.asarray(p.is_feasible(p.Margins(**lib)))
    assert np.array_equal(nfast.verdicts(q, nfast.feasible_model(robot, scenario))[0], feasible)
    if not robot_kw:  # the paper's robot: both sides of the band's edge are compared
        force = lib["max_force"][40:80, 1]
        assert np.isfinite(force).all()
        band = force > float(scenario.singular_force)
        assert band.any() and (~band).any()


def test_exact_singularity_is_infeasible_in_both():
    """At theta = pi, 2 pi exactly the wrench's sign is decided by the round-off of
    sin(theta) / theta, so only the verdict (infeasible) is compared."""
    robot = p.paper_robot()
    scenario = p.make_scenario(robot, targets=TARGETS)
    q = _configurations(robot, 100, 1)[80:]  # uniform in the limits
    q[:10, 1] = math.pi
    q[10:, 4] = 2 * math.pi
    lib = _library_margins(robot, scenario, q)
    fast = nfast.verdicts(q, nfast.feasible_model(robot, scenario))
    assert not np.asarray(p.is_feasible(p.Margins(**lib))).any()
    assert not fast[0].any()


def test_fast_inclusion_equals_check_inclusion_on_its_samples():
    robot, scenario = p.load_scenario(
        os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "experiments/scenarios/wall_target.toml")
    )
    lb, ub = np.array([0.0, 0.0, -0.45] * 3), np.array([6.28, 0.4, -0.2] * 3)
    key, n = jax.random.PRNGKey(3), 256
    samples = np.asarray(jax.vmap(lambda j: check_sample(key_data(key), j, jnp.asarray(lb), jnp.asarray(ub)))(
        jnp.arange(n, dtype=jnp.uint32)))
    lib = p.check_inclusion(key, robot, scenario, p.Box(lb, ub), n_check=n)
    fast = nfast.inclusion(samples, nfast.feasible_model(robot, scenario), lb, ub, scenario.target_configurations)
    for k in ("included", "all_feasible", "contains", "within_limits"):
        assert bool(getattr(lib, k)) == fast[k], k
    assert np.array_equal(np.asarray(lib.reached), fast["reached"])
    assert abs(float(lib.worst_margin) - fast["worst_margin"]) <= TOL * max(1.0, abs(fast["worst_margin"]))
    if np.isinf(fast["max_force"]):  # some sample's wrench is outside the cone
        assert np.isinf(float(lib.max_force))
    else:
        assert abs(float(lib.max_force) - fast["max_force"]) <= TOL * fast["max_force"]


def test_fast_dynamics_equal_library():
    robot = p.paper_robot(bend_damping=0.05, axial_damping=0.3)
    mdl = nfast.dynamics_model(robot)
    rng = np.random.default_rng(2)
    q = _configurations(robot, 200, 2)
    q[40:80] = rng.uniform(np.asarray(robot.lower), np.asarray(robot.upper), (40, 9))  # no band here
    q[0, 1::3] = 0.0  # straight in the paper's chart: phi rows dropped
    qd, tau = rng.normal(size=q.shape), rng.normal(size=q.shape)
    # one executable for all five (one compilation)
    lib = jax.jit(jax.vmap(lambda x, v, t: dict(
        tip=p.tip_position(robot, x),
        G=p.gravity_vector(robot, x),
        B=p.mass_matrix(robot, x),
        Cqd=p.coriolis_matrix(robot, x, v) @ v,
        qdd=p.forward_dynamics(robot, x, v, t),
    )))(q, qd, tau)
    fast = dict(
        tip=nfast.tip_position(q, mdl),
        G=nfast.gravity_vector(q, mdl),
        B=nfast.mass_matrix(q, mdl),
        Cqd=nfast.coriolis_force(q, qd, mdl),
        qdd=nfast.forward_dynamics(q, qd, tau, mdl, chunk=64),
    )
    for k, a in lib.items():
        a = np.asarray(a)
        assert np.all(np.isfinite(fast[k])), k
        # per configuration, relative to that configuration's largest entry
        scale = np.maximum(1.0, np.abs(a).reshape(a.shape[0], -1).max(1))
        err = np.abs(a - fast[k]).reshape(a.shape[0], -1).max(1) / scale
        assert err.max() <= TOL, (k, err.max())
