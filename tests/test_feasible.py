"""Constraint margins (eq. 18, 19) against an independent NumPy reference; continuity
at theta = 0, singular alpha at theta = pi; Algorithms 1 and 2 against a plain
sequential version of the corrected algorithm (design.md section 8)."""

import functools
import math
import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import numpy_feasible as nf
import pccjax as p
from pccjax._feasible import (
    SINGULAR_MARGIN,
    Margins,
    box_signed_distance,
    config_margins,
    is_feasible,
    min_margin,
    targets_reached,
)
from pccjax._scenario import make_scenario

ROBOT = p.paper_robot()
OBSTACLES = [([0.5, -0.2, 0.0], [0.9, 0.2, 2.0]), ([-0.3, 0.6, 1.0], [0.3, 1.2, 1.6])]
SPHERES = [([0.0, -0.8, 1.5], 0.3)]
TARGETS = [([-1.0, -0.2, 1.5], [-0.6, 0.2, 2.0]), ([-3.0, -3.0, -3.0], [3.0, 3.0, 3.0])]
SCENARIO = make_scenario(ROBOT, obstacles=OBSTACLES, spheres=SPHERES, targets=TARGETS)


def _ref_kwargs(robot, scenario_lists):
    obstacles, spheres, targets = scenario_lists
    return dict(
        rest_length=np.asarray(robot.rest_length),
        mass=np.asarray(robot.mass),
        k_bend=np.asarray(robot.bend_stiffness),
        k_axial=np.asarray(robot.axial_stiffness),
        delta=np.asarray(robot.delta),
        q_lower=np.asarray(robot.q_lower),
        q_upper=np.asarray(robot.q_upper),
        obstacles=obstacles,
        spheres=spheres,
        targets=targets,
    )


REF_KW = _ref_kwargs(ROBOT, (OBSTACLES, SPHERES, TARGETS))


@functools.partial(jax.jit, static_argnames=("variant",))
def _batch_margins_jit(scenario, q, variant):
    return jax.vmap(lambda x: config_margins(ROBOT, scenario, x, variant=variant))(q)


_PAD = 64  # one batch shape for every call: one compile per variant


def _batch_margins(q, variant="curvature", scenario=SCENARIO):
    q = np.atleast_2d(np.asarray(q, dtype=np.float64))
    padded = np.concatenate([q, np.repeat(q[-1:], _PAD - q.shape[0], axis=0)])
    out = _batch_margins_jit(scenario, jnp.asarray(padded), variant)
    return Margins(*(np.asarray(x)[: q.shape[0]] for x in out))


@jax.jit
def _grad_all(scenario, q):
    def total(x):
        m = config_margins(ROBOT, scenario, x)
        return min_margin(m) + sum(jnp.sum(leaf) for leaf in m)

    return jax.grad(total)(q)


def _assert_margins_close(got: Margins, want: dict, tol=1e-9):
    for name in Margins._fields:
        g, w = np.asarray(getattr(got, name)), want[name]
        assert g.shape == w.shape, name
        np.testing.assert_allclose(g, w, rtol=tol, atol=tol, err_msg=name)


@pytest.mark.parametrize("variant", ["curvature", "paper"])
def test_margins_match_numpy_reference_on_random_configurations(variant):
    rng = np.random.default_rng(1)
    q = rng.uniform(ROBOT.q_lower, ROBOT.q_upper, (64, 9))
    q[0, 1] = q[1, 4] = math.pi  # singular segments among them
    q[2, 7] = 2 * math.pi
    q[3, 1] = q[3, 4] = 0.0  # straight segments
    got = _batch_margins(q, variant)
    want = nf.margins(q, variant=variant, **REF_KW)
    _assert_margins_close(got, want)
    np.testing.assert_array_equal(is_feasible(got), nf.is_feasible(want))
    assert got.actuation[0, 0] == SINGULAR_MARGIN and got.actuation[2, 2] == SINGULAR_MARGIN


def test_margins_signs_on_hand_checked_cases():
    # box [0,1]^3: a point 0.25 inside from the nearest face, one at distance 5 (3-4-5)
    box = jnp.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]])
    pts = jnp.array([[0.25, 0.5, 0.5], [4.0, 5.0, 0.5], [0.5, 0.5, -2.0]])
    np.testing.assert_allclose(box_signed_distance(pts, box), [-0.25, 5.0, 2.0], rtol=0, atol=1e-15)
    # straight robot, compressed: every check point is on the z axis
    q = np.array([0.0, 0.0, -0.3] * 3)
    m = Margins(*(x[0] for x in _batch_margins(q)))
    tip_z = 3 * 0.7
    # target 0 is beside the axis: depth = -(distance from (0, 0, 2.1) to the box)
    np.testing.assert_allclose(m.target[0], -math.hypot(0.6, tip_z - 2.0), rtol=1e-14)
    np.testing.assert_allclose(m.target[1], 3.0 - tip_z, rtol=1e-14)  # inside the big box
    np.testing.assert_array_equal(targets_reached(m), [False, True])
    # wall at x = 0.5 up to z = 2: the tip (z = 2.1) is above its top edge
    np.testing.assert_allclose(m.clearance[0], [0.5] * 5 + [math.hypot(0.5, 0.1)], rtol=1e-14)
    np.testing.assert_allclose(m.limits, [0.0, 0.0, 0.2] * 3, atol=1e-15)
    assert bool(is_feasible(m))
    np.testing.assert_allclose(min_margin(m), 0.0, atol=1e-15)  # phi, theta at their lower limits


def test_straight_wrench_is_pure_compression():
    # at q = (0, 0, dL)^3 the wrench is axial, f_z = dU/dL_i = k_a dL_i + g (m_i / 2 +
    # sum_{j > i} m_j) (centroid of segment j rises by 1/2 per unit of its own length and
    # by 1 per unit length below it), and the vacuum margin is -Delta f_z
    m = _batch_margins(np.array([0.0, 0.0, -0.3] * 3))
    weight = 9.81 * 0.4 * np.array([2.5, 1.5, 0.5])
    tau_z = 100.0 * -0.3 + weight
    np.testing.assert_allclose(m.actuation[0], -0.2 * tau_z, rtol=1e-12)


@pytest.mark.parametrize("segment", [0, 1, 2])
def test_margins_continuous_as_theta_goes_to_zero(segment):
    q0 = np.array([0.3, 0.8, -0.2, 1.0, 1.0, -0.25, 2.0, 0.6, -0.3])
    qs = np.repeat(q0[None], 3, axis=0)
    qs[:, 3 * segment + 1] = [0.0, 1e-12, 1e-6]
    m = _batch_margins(qs)
    for name in ("actuation", "clearance", "target"):
        v = np.asarray(getattr(m, name))
        np.testing.assert_allclose(v[1], v[0], rtol=0, atol=1e-10, err_msg=name)
        np.testing.assert_allclose(v[2], v[0], rtol=0, atol=1e-5, err_msg=name)


def test_paper_variant_is_discontinuous_at_theta_zero():
    # design.md section 5 quotes 1.8595 at th1 = 0 and 1.2235 at th1 = 1e-12 for the
    # paper's inverse; these are magnitudes: the margin is negative (infeasible), also
    # in the independent NumPy reference (test above)
    q = np.array([[0.3, t, -0.2, 0, 1, -0.2, 0, 0, -0.2] for t in (0.0, 1e-12)])
    paper = _batch_margins(q, "paper").actuation[:, 0]
    curv = _batch_margins(q).actuation[:, 0]
    np.testing.assert_allclose(paper, [-1.8595, -1.2235], atol=5e-5)
    np.testing.assert_allclose(curv, [-1.2235, -1.2235], atol=5e-5)


@pytest.mark.parametrize("theta", [math.pi, 2 * math.pi, math.pi - 1e-9])
def test_singular_alpha_is_infeasible_finite_with_finite_gradients(theta):
    q = jnp.array([0.3, 0.5, -0.2, 1.0, theta, -0.2, 0.0, 0.4, -0.1])
    m = Margins(*(x[0] for x in _batch_margins(q)))
    for leaf in m:
        assert np.isfinite(np.asarray(leaf)).all()
    assert m.actuation[1] == SINGULAR_MARGIN
    assert not bool(is_feasible(m))
    assert np.isfinite(np.asarray(_grad_all(SCENARIO, q))).all()


def test_gradients_finite_at_straight_pose_and_on_obstacle_faces():
    # same shapes as SCENARIO (no recompile): the straight robot's check points lie on
    # box faces and edges, its tip on a target's face, a mid point at a sphere's centre
    box = ([0.0, 0.0, 0.0], [1.0, 1.0, 1.0])
    sc = make_scenario(ROBOT, obstacles=[box, box], spheres=[((0, 0, 0.35), 0.0)], targets=[([0, 0, 0], [1, 1, 2.1])] * 2)
    q = jnp.array([0.0, 0.0, -0.3] * 3)
    assert np.isfinite(np.asarray(_grad_all(sc, q))).all()


def test_empty_scenario_shapes_and_bad_input():
    robot = p.make_robot(1)
    sc = make_scenario(robot)
    m = config_margins(robot, sc, jnp.array([0.1, 0.2, -0.1]))
    assert m.actuation.shape == (1,) and m.clearance.shape == (0, 2)
    assert m.target.shape == (0,) and m.limits.shape == (3,)
    assert bool(is_feasible(m)) == bool(m.actuation[0] >= 0)
    with pytest.raises(ValueError, match="q: expected shape"):
        config_margins(robot, sc, jnp.zeros(6))
    with pytest.raises(ValueError, match="scenario: limits have 9 entries"):
        config_margins(robot, SCENARIO, jnp.zeros(3))
    with pytest.raises(ValueError, match="variant"):
        config_margins(robot, sc, jnp.zeros(3), variant="exact")
