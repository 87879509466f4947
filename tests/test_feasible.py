"""Constraint margins (eq. 18, 19) against an independent NumPy reference; continuity
at theta = 0, singular alpha at theta = pi; Algorithms 1 and 2 against a plain
sequential version of the corrected algorithm (docs/feasibility.md §1)."""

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
from pccjax._src.feasibility.margins import (
    Margins,
    actuation_margin,
    box_signed_distance,
    config_margins,
    is_feasible,
    margins,
    min_margin,
    targets_reached,
)
from pccjax._src.feasibility.scenario import make_scenario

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
        lower=np.asarray(robot.lower),
        upper=np.asarray(robot.upper),
        obstacles=obstacles,
        spheres=spheres,
        targets=targets,
    )


REF_KW = _ref_kwargs(ROBOT, (OBSTACLES, SPHERES, TARGETS))


@functools.partial(jax.jit, static_argnames=("variant",))
def _batch_margins_jit(scenario, q, variant):
    return jax.vmap(lambda x: config_margins(ROBOT, scenario, x, variant=variant))(q)


_PAD = 64  # one batch shape for every call: one compile per variant


@functools.partial(jax.jit, static_argnames=("variant",))
def _batch_fast(q, variant):
    # the kernel as the batched checks (Alg. 2) call it: unpadded scenario, no checks
    return jax.vmap(lambda x: margins(ROBOT, SCENARIO, x, variant))(q)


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
    """Every field equal to tol; where the reference is NaN (an exact singularity, not
    computable by direct division) the actuation margin must be negative."""
    for name in Margins._fields:
        if name == "tensions":  # the numpy reference's robots have no tendons
            assert np.shape(got.tensions)[-1] == 0
            continue
        g, w = np.asarray(getattr(got, name)), want[name]
        assert g.shape == w.shape, name
        known = ~np.isnan(w)
        np.testing.assert_allclose(g[known], w[known], rtol=tol, atol=tol, err_msg=name)
        if name == "actuation":
            assert (g[~known] < 0).all()


@pytest.mark.parametrize("variant", ["curvature", "paper"])
def test_margins_match_numpy_reference_on_random_configurations(variant):
    rng = np.random.default_rng(1)
    q = rng.uniform(ROBOT.lower, ROBOT.upper, (64, 9))
    q[0, 1] = q[1, 4] = math.pi  # singular segments among them
    q[2, 7] = 2 * math.pi
    q[3, 1] = q[3, 4] = 0.0  # straight segments
    got = _batch_margins(q, variant)
    want = nf.margins(q, variant=variant, **REF_KW)
    _assert_margins_close(got, want)
    _assert_margins_close(_batch_fast(jnp.asarray(q), variant), want)
    np.testing.assert_array_equal(is_feasible(got), nf.is_feasible(want))
    # at pi and 2 pi exactly: the singular band's value -Delta F (1 - c) + min(c cone, 0)
    assert got.actuation[0, 0] < -0.99 * 0.2 * 1e4 and got.actuation[2, 2] < -0.99 * 0.2 * 1e4


@functools.partial(jax.jit, static_argnames=("variant",))
def _energy_actuation(q, variant):
    """Reference actuation margins: the held torque G + K q as reverse-mode autodiff
    of the potential energy (pccjax.energy), not the kernel's recursion."""

    def one(x):
        y = p.to_curvature(x) if variant == "curvature" else x
        chart = "curvature" if variant == "curvature" else "paper"
        # the potential is gravity + elastic: its gradient is G + K y, the held torque
        tau = jax.grad(lambda z: p.energy(ROBOT, z, jnp.zeros_like(z), chart=chart)[1])(y)
        return actuation_margin(ROBOT, x, y, tau, variant, SCENARIO.singular_force)[:2]  # no tendons

    return jax.vmap(one)(q)


@pytest.mark.parametrize("variant", ["curvature", "paper"])
def test_kernel_gravity_equals_the_energy_gradient(variant):
    """The kernel's actuation margins and forces (gravity by the composite-body
    recursion over the segment closed forms) against the same wrench with gravity from
    reverse-mode autodiff of the potential energy, to 1e-12, also at theta = 0
    exactly, just off it, and across the series/closed-form switch."""
    rng = np.random.default_rng(7)
    q = rng.uniform(ROBOT.lower, ROBOT.upper, (64, 9))
    q[:8, 1::3] = 0.0  # straight segments
    q[8:16, 1::3] = 1e-7
    q[16:24, 1::3] = rng.uniform(0.99, 1.01, (8, 3))  # u = theta^2 around the switch at 1
    q[24:28, 4] = 2 * rng.uniform(0.99, 1.01, 4)  # mid points: (theta/2)^2 around 1
    got = _batch_fast(jnp.asarray(q), variant)
    act, force = _energy_actuation(jnp.asarray(q), variant)
    np.testing.assert_allclose(got.actuation, act, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(got.max_force, force, rtol=1e-12, atol=1e-12)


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
    # docs/actuation.md §1 quotes 1.8595 at th1 = 0 and 1.2235 at th1 = 1e-12 for the
    # paper's inverse; these are magnitudes: the margin is negative (infeasible), also
    # in the independent NumPy reference (test above)
    q = np.array([[0.3, t, -0.2, 0, 1, -0.2, 0, 0, -0.2] for t in (0.0, 1e-12)])
    paper = _batch_margins(q, "paper").actuation[:, 0]
    curv = _batch_margins(q).actuation[:, 0]
    np.testing.assert_allclose(paper, [-1.8595, -1.2235], atol=5e-5)
    np.testing.assert_allclose(curv, [-1.2235, -1.2235], atol=5e-5)


# A scenario of SCENARIO's shapes (so _grad_all and _batch_margins are not recompiled)
# where the summed margins of _grad_all are differentiable at the configurations below:
# generic obstacles (no tie in min_margin) and limits far away, midpoints at none of the
# coordinates below (at theta = pi, SCENARIO's limit min(theta, 2 pi - theta) has a
# kink). The gradient checks use it.
SMOOTH_LISTS = ([([2.5, -0.4, 0.3], [3.0, 0.1, 0.9]), ([-2.0, 1.5, 2.2], [-1.5, 2.5, 3.0])],
                [([1.5, 1.5, 1.0], 0.3)], TARGETS)
SMOOTH = make_scenario(ROBOT, obstacles=SMOOTH_LISTS[0], spheres=SMOOTH_LISTS[1], targets=SMOOTH_LISTS[2],
                       lower=(-9.0, -10.0, -8.0), upper=(11.5, 12.5, 9.0))
SMOOTH_KW = {**_ref_kwargs(ROBOT, SMOOTH_LISTS), "lower": np.asarray(SMOOTH.lower), "upper": np.asarray(SMOOTH.upper)}
NEAR_SINGULAR = 1e-6  # |sin theta| below which nf's direct division loses > ~1e-10 relative
EXTRAP_STEP = 3e-5  # quadratic extrapolation from theta -+ 1, 2, 3 steps: error ~1e-11 relative
EXTRAP_TOL = 1e-10  # relative, the actuation margin at or next to a singular alpha
GRAD_STEP = 1e-3  # fourth-order differences of the reference margins
GRAD_TOL = 5e-9  # relative to max |gradient|: extrapolated values (3e-8 N m) / GRAD_STEP; measured 5.3e-10
STRAIGHT_GRAD_TOL = 1e-11  # the same without extrapolation (nf direct, ~1e-15): measured 1.6e-13


def reference_margins(q, kw):
    """nf.margins (dict) of q (B, 3n), except where |sin theta_i| < NEAR_SINGULAR with
    theta_i away from 0 (nf: NaN at an exact singularity, cancellation next to it):
    there segment i's actuation
    margin is the quadratic extrapolation of nf's at theta_i + side (1, 2, 3) EXTRAP_STEP,
    from the side the float theta_i lies on (side = sign(sin theta cos theta): pi and
    2 pi in floats lie just below), and its max_force nf's there if that is inf on all
    three (outside the cone), else NaN."""
    q = np.atleast_2d(np.asarray(q, dtype=np.float64))
    want = nf.margins(q, variant="curvature", **kw)
    th = q[:, 1::3]
    for b, i in zip(*np.nonzero((np.abs(np.sin(th)) < NEAR_SINGULAR) & (np.abs(th) > 1.0))):  # pi, 2 pi, ...
        t = q[b, 3 * i + 1]
        side = np.sign(np.sin(t) * np.cos(t))
        qs = np.repeat(q[b : b + 1], 3, axis=0)
        qs[:, 3 * i + 1] += side * EXTRAP_STEP * np.arange(1, 4)
        near = nf.margins(qs, variant="curvature", **kw)
        a = near["actuation"][:, i]
        want["actuation"][b, i] = 3 * a[0] - 3 * a[1] + a[2]
        want["max_force"][b, i] = np.inf if np.isinf(near["max_force"][:, i]).all() else np.nan
    return want


def _summed_margins(m):
    """The function _grad_all differentiates, on a batch of margins (dict of (B, ...)):
    min_margin + the sum of every leaf (inf max_force entries contribute no gradient:
    left out)."""
    B = m["actuation"].shape[0]
    act, clear, lim = m["actuation"], m["clearance"].reshape(B, -1), m["limits"]
    smallest = np.minimum(np.minimum(act.min(1), clear.min(1)), lim.min(1))
    second = np.sort(np.concatenate([act, clear, lim], axis=1), axis=1)[:, 1]
    assert (second - smallest > 1e-3).all()  # a unique minimum: min_margin is smooth there
    finite_force = np.where(np.isinf(m["max_force"]), 0.0, m["max_force"]).sum(1)
    return smallest + act.sum(1) + clear.sum(1) + m["target"].sum(1) + lim.sum(1) + finite_force


STENCILS = {  # fourth-order differences: offsets (in GRAD_STEP) and weights (times 12 h)
    "central": ((2, 1, -1, -2), (-1, 8, -8, 1)),
    "backward": ((0, -1, -2, -3, -4), (25, -48, 36, -16, 3)),
    "forward": ((0, 1, 2, 3, 4), (-25, 48, -36, 16, -3)),
}


def reference_gradient(q, kw, kinds):
    """Derivatives of _summed_margins(reference_margins) at q (3n,) along every e_j by
    the STENCILS[kinds[j]] (GRAD_STEP): (3n,). One batched reference call."""
    h, E = GRAD_STEP, np.eye(q.shape[0])
    rows = [q + c * h * E[j] for j, kind in enumerate(kinds) for c in STENCILS[kind][0]]
    vals = iter(_summed_margins(reference_margins(np.stack(rows), kw)))
    return np.array([sum(w * next(vals) for w in STENCILS[kind][1]) / (12 * h) for kind in kinds])


def _assert_margins_match(got: Margins, want: dict, act_tol=1e-13, tol=1e-13):
    """Every leaf of one configuration equal to the reference dict (batch of one),
    relative; max_force: the same inf entries."""
    for name in Margins._fields:
        if name == "tensions":  # the numpy reference's robots have no tendons
            assert np.shape(got.tensions)[-1] == 0
            continue
        g, w = np.asarray(getattr(got, name)), want[name][0]
        t = act_tol if name == "actuation" else tol
        if name == "max_force":
            np.testing.assert_array_equal(np.isinf(g), np.isinf(w))
            g, w = g[np.isfinite(w)], w[np.isfinite(w)]
        np.testing.assert_allclose(g, w, rtol=0, atol=t * max(1.0, np.abs(w).max(initial=0.0)), err_msg=name)


@pytest.mark.parametrize("theta", [math.pi, 2 * math.pi, math.pi - 1e-9])
def test_singular_alpha_is_infeasible_finite_with_finite_gradients(theta):
    """Segment 2 at theta = pi, 2 pi exactly (sin theta = 1.2e-16, -2.4e-16) and 1e-9
    below pi: values finite (but max_force), in the singular band, infeasible, finite
    gradients. Against the independent NumPy reference (reference_margins): every
    margin, the band's actuation margin as the limit of nf's from the side the float
    theta lies on (EXTRAP_TOL; the others 1e-13); and the gradient of _grad_all's sum of
    margins in SMOOTH (same shapes) against fourth-order differences of the reference's
    (central, backward in theta_2: GRAD_TOL relative)."""
    q = jnp.array([0.3, 0.5, -0.2, 1.0, theta, -0.2, 0.0, 0.4, -0.1])
    m = Margins(*(x[0] for x in _batch_margins(q)))
    for leaf in m[:4]:  # max_force is inf where no force holds a segment
        assert np.isfinite(np.asarray(leaf)).all()
    assert m.actuation[1] < 0 and m.max_force[1] > 1e4  # in the singular band
    assert not bool(is_feasible(m))
    assert np.isfinite(np.asarray(_grad_all(SCENARIO, q))).all()

    _assert_margins_match(m, reference_margins(np.asarray(q), REF_KW), act_tol=EXTRAP_TOL)
    grad = np.asarray(_grad_all(SMOOTH, q))
    assert np.isfinite(grad).all()
    kinds = ["backward" if j == 4 else "central" for j in range(9)]  # theta_2 from below
    want = reference_gradient(np.asarray(q), SMOOTH_KW, kinds)
    np.testing.assert_allclose(grad, want, rtol=0, atol=GRAD_TOL * np.abs(want).max())


def test_gradients_finite_at_straight_pose_and_on_obstacle_faces():
    """The straight robot (theta = 0, k = 0) with its check points on box faces and
    edges, its tip on a target's face, a mid point at a sphere's centre: finite
    gradient, and every margin equal to nf's (1e-13; the kinks' gradients are a choice
    of subgradient: not compared). At the straight pose in SMOOTH (no kink, same shapes):
    the gradient of _grad_all's sum of margins equals fourth-order central differences
    of the reference's in phi and dL (STRAIGHT_GRAD_TOL; the one-sided ones agree there), and lies
    between the reference's one-sided derivatives in theta (theta_i = +-h ... 4h: both
    sides of theta = 0), where the actuation margin has a kink (below)."""
    # same shapes as SCENARIO (no recompile): the straight robot's check points lie on
    # box faces and edges, its tip on a target's face, a mid point at a sphere's centre
    box = ([0.0, 0.0, 0.0], [1.0, 1.0, 1.0])
    lists = ([box, box], [((0, 0, 0.35), 0.0)], [([0, 0, 0], [1, 1, 2.1])] * 2)
    sc = make_scenario(ROBOT, obstacles=lists[0], spheres=lists[1], targets=lists[2])
    q = jnp.array([0.0, 0.0, -0.3] * 3)
    assert np.isfinite(np.asarray(_grad_all(sc, q))).all()
    m = Margins(*(x[0] for x in _batch_margins(q, scenario=sc)))
    _assert_margins_match(m, reference_margins(np.asarray(q), _ref_kwargs(ROBOT, lists)))
    grad = np.asarray(_grad_all(SMOOTH, q))
    central = reference_gradient(np.asarray(q), SMOOTH_KW, ["central"] * 9)
    lo, hi = (reference_gradient(np.asarray(q), SMOOTH_KW, [k] * 9) for k in ("backward", "forward"))
    tol = STRAIGHT_GRAD_TOL * np.abs(central).max()
    smooth = np.arange(9) % 3 != 1  # phi, dL
    np.testing.assert_allclose(grad[smooth], central[smooth], rtol=0, atol=tol)
    np.testing.assert_allclose(lo[smooth], hi[smooth], rtol=0, atol=tol)
    # theta: the wrench is pure compression, |tau_x| + |tau_y| has a kink (both in the
    # actuation margin and, with the opposite sign and 1/(4 Delta), in max_force: a
    # combined coefficient of one sign), so every subgradient lies between the one-sided
    # derivatives, which differ
    k_lo, k_hi = np.minimum(lo, hi)[~smooth], np.maximum(lo, hi)[~smooth]
    assert (k_hi - k_lo > 0.1).all()
    assert ((grad[~smooth] >= k_lo - tol) & (grad[~smooth] <= k_hi + tol)).all(), (grad, lo, hi)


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


# ---------------------------------------------------------------------------------------
# Algorithms 1 and 2
# ---------------------------------------------------------------------------------------

from pccjax._src.feasibility.find_box import FindBoxOptions, _rounds, find_feasible_box, trial_box  # noqa: E402
from pccjax._src.feasibility.inclusion import check_inclusion  # noqa: E402
from pccjax._src.common.status import Status  # noqa: E402

STATUS_FOUND, STATUS_NONE = Status.FOUND, Status.NO_CANDIDATE

ONE = p.make_robot(1, upper=(2 * math.pi, 1.5, 0.0))
ONE_OBSTACLE = ([0.3, -1.0, 0.0], [1.0, 1.0, 0.4])
ONE_TARGET = ([-1.0, -1.0, 0.0], [1.0, 1.0, 0.95])
# anchored scenario: the box must contain the compressed straight pose
ONE_ANCHORED = make_scenario(ONE, obstacles=[ONE_OBSTACLE], targets=[ONE_TARGET], target_configurations=[[0.0, 0.0, -0.2]])
# paper-mode scenario: no target configuration (theta = 0 is the lower limit: a box
# drawn by lines 4-5 never contains it)
ONE_PAPER = make_scenario(ONE, obstacles=[ONE_OBSTACLE], targets=[ONE_TARGET])
N_CHECK = 128
SMALL = dict(n_check=N_CHECK, trials_per_step=48, samples_per_call=N_CHECK, chunk_size=64)


def sequential_alg1(key, robot, scenario, n_trials, n_check, mode, anchor=None):
    """Algorithm 1 as printed, with the errata of docs/feasibility.md §1, one trial at a
    time: optimum starts as "no box", line 6 skips boxes not larger, line 10 sets
    q_ub^opt, Alg. 2 (check_inclusion) decides."""
    best, opt, checked, accepted = -np.inf, None, 0, 0
    for t in range(n_trials):
        lb, ub, ck = trial_box(key, scenario, t, mode=mode, anchor=anchor)
        lb, ub = np.asarray(lb), np.asarray(ub)
        obj = 0.5 * float(np.sum((ub - lb) ** 2))
        if best < obj:  # line 6
            checked += 1
            inc = check_inclusion(ck, robot, scenario, (lb, ub), n_check=n_check, chunk_size=SMALL["chunk_size"])
            if bool(inc.included):  # lines 8-10 (q_ub^opt <- q~_ub)
                best, opt, accepted = obj, (lb, ub, t), accepted + 1
    return best, opt, checked, accepted


def test_rounds_cover_every_sample_once():
    assert _rounds(1000) == [(0, 8), (8, 72), (72, 584), (584, 1000)]
    assert _rounds(5) == [(0, 5)]


@pytest.mark.parametrize("mode, scenario", [("paper", ONE_PAPER), ("anchored", ONE_ANCHORED)])
def test_parallel_alg1_equals_sequential(mode, scenario):
    key = jax.random.PRNGKey(3)
    n_trials = 150
    got = find_feasible_box(key, ONE, scenario, options=FindBoxOptions(n_trials=n_trials, mode=mode, **SMALL), progress=False)
    best, opt, checked, accepted = sequential_alg1(key, ONE, scenario, n_trials, N_CHECK, mode)
    assert got.status == STATUS_FOUND and opt is not None
    assert accepted >= 2  # the optimum moved at least once after the first acceptance
    assert (got.n_checked, got.n_accepted, got.index) == (checked, accepted, opt[2])
    np.testing.assert_array_equal(got.box.lower, opt[0])
    np.testing.assert_array_equal(got.box.upper, opt[1])
    np.testing.assert_allclose(got.objective, best, rtol=1e-15)
    assert got.n_evaluated < n_trials * N_CHECK  # early rejection did skip work
    # the returned box is what check_inclusion accepts, and it contains the target configurations
    _, _, ck = trial_box(key, scenario, got.index, mode=mode)
    assert bool(check_inclusion(ck, ONE, scenario, got.box, n_check=N_CHECK, chunk_size=64).included)
    qt = np.asarray(scenario.target_configurations)
    assert ((qt >= got.box.lower) & (qt <= got.box.upper)).all()


def test_check_inclusion_agrees_with_numpy_reference():
    key = jax.random.PRNGKey(7)
    lb, ub = np.array([0.0, 0.0, -0.45]), np.array([6.0, 1.5, 0.0])
    inc = check_inclusion(key, ONE, ONE_ANCHORED, (lb, ub), n_check=N_CHECK, chunk_size=64)
    # the same samples, drawn as documented, through the independent NumPy margins
    from jax.extend.random import threefry_2x32

    bits = [np.asarray(threefry_2x32(key, jnp.arange(4 * j, 4 * j + 4, dtype=jnp.uint32)))[:3] for j in range(N_CHECK)]
    u = np.stack(bits).astype(np.float64) * 2.0**-32
    q = lb + (ub - lb) * u
    ref = nf.margins(q, **_ref_kwargs(ONE, ([ONE_OBSTACLE], [], [ONE_TARGET])))
    feasible = nf.is_feasible(ref)
    worst = min(ref["actuation"].min(), ref["clearance"].min(), ref["limits"].min())
    assert bool(inc.all_feasible) == bool(feasible.all())
    np.testing.assert_array_equal(inc.reached, (ref["target"] >= 0).any(0))
    np.testing.assert_allclose(inc.worst_margin, worst, rtol=1e-9, atol=1e-12)
    assert bool(inc.contains) and bool(inc.within_limits)
    assert bool(inc.included) == bool(feasible.all() and (ref["target"] >= 0).any(0).all())
    assert not feasible.all() and worst < 0  # this box has infeasible samples: a real test



def test_cpu_compiler_options_leave_every_sample_verdict_unchanged():
    """The library compiles its own sample evaluators with CPU_COMPILER_OPTIONS: every
    per-sample verdict and reached flag equals the default compilation's, the worst
    margins agree to round-off (the emitters order some operations differently), and
    Alg. 2 inside an enclosing jit (no options there) gives the same Inclusion."""
    from pccjax._src.common.batching import compiler_options
    from pccjax._src.feasibility.inclusion import sample_evaluator as _sample_evaluator
    from pccjax._src.feasibility.scenario import padded_for_evaluation as _padded_for_evaluation

    import types

    assert compiler_options() == p.compiler_options() is not None  # CPU here
    assert compiler_options([types.SimpleNamespace(platform="gpu")]) is None  # XLA's defaults elsewhere
    scen = jax.tree.map(lambda x: jnp.asarray(x, dtype=ROBOT.dtype), SCENARIO)
    padded = _padded_for_evaluation(scen)
    key = jax.random.key_data(jax.random.key(3))
    lb, ub = jnp.array([0.0, 0.0, -0.5] * 3), jnp.array([6.28, 1.2, 0.0] * 3)
    j = jnp.arange(2048, dtype=jnp.uint32)
    args = (ROBOT, padded, key, j, lb, ub)
    evaluate = _sample_evaluator("curvature", 256, None, True)
    with_options = evaluate(*args)  # from the host: compiler_options()
    plain = jax.jit(lambda *a: evaluate(*a))(*args)  # nested: XLA's defaults
    np.testing.assert_array_equal(np.asarray(with_options[0]), np.asarray(plain[0]))
    np.testing.assert_array_equal(np.asarray(with_options[1]), np.asarray(plain[1]))
    np.testing.assert_allclose(np.asarray(with_options[2]), np.asarray(plain[2]), rtol=1e-13, atol=1e-15)
    assert 0 < int(np.sum(~np.asarray(with_options[0]))) < 2048  # feasible and infeasible samples
    inc = check_inclusion(jax.random.key(3), ROBOT, SCENARIO, (lb, ub), n_check=2048, chunk_size=256)
    nested = jax.jit(lambda: check_inclusion(jax.random.key(3), ROBOT, SCENARIO, (lb, ub), n_check=2048, chunk_size=256))()
    for name, a, b in zip(inc._fields, inc, nested):
        if name == "worst_margin":
            np.testing.assert_allclose(float(a), float(b), rtol=1e-13, atol=1e-15)
        else:
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=name)

def test_check_inclusion_box_conditions():
    key = jax.random.PRNGKey(0)
    # a tiny box around a feasible pose that misses the target configuration
    inc = check_inclusion(key, ONE, ONE_ANCHORED, ([1.0, 0.3, -0.3], [1.1, 0.35, -0.25]), n_check=N_CHECK, chunk_size=64)
    assert bool(inc.all_feasible) and bool(inc.within_limits) and not bool(inc.contains)
    assert not bool(inc.included)
    # outside the limits (theta above 1.5)
    inc = check_inclusion(key, ONE, ONE_PAPER, ([1.0, 0.3, -0.3], [1.1, 1.6, -0.25]), n_check=N_CHECK, chunk_size=64)
    assert not bool(inc.within_limits) and not bool(inc.included)
    with pytest.raises(ValueError, match=r"box: lower\[1\] = 0.5 is above upper\[1\]"):
        check_inclusion(key, ONE, ONE_PAPER, ([0.0, 0.5, -0.3], [1.0, 0.4, -0.2]), n_check=N_CHECK)
    with pytest.raises(ValueError, match="n_check"):
        check_inclusion(key, ONE, ONE_PAPER, ([0.0, 0.1, -0.3], [1.0, 0.4, -0.2]), n_check=0)


def test_no_candidate_passed_returns_no_box():
    # an obstacle around the whole workspace: every sample collides. The printed
    # initialization (optimum = the limits) would return the unchecked limits.
    sc = make_scenario(ONE, obstacles=[([-5.0, -5.0, -5.0], [5.0, 5.0, 5.0])], targets=[ONE_TARGET])
    r = find_feasible_box(jax.random.PRNGKey(0), ONE, sc, options=FindBoxOptions(n_trials=40, mode="paper", **SMALL), progress=False)
    assert r.status == STATUS_NONE and r.objective == -np.inf and r.index == -1
    assert np.isnan(r.box.lower).all() and np.isnan(r.box.upper).all() and r.box.lower.shape == (3,)
    assert r.n_accepted == 0 and r.n_checked == 40  # every candidate beats "no box"
    # paper-mode boxes never contain the straight pose at the theta lower limit
    r = find_feasible_box(jax.random.PRNGKey(0), ONE, ONE_ANCHORED, options=FindBoxOptions(n_trials=40, mode="paper", **SMALL), progress=False)
    assert r.status == STATUS_NONE and r.n_evaluated == 0


def test_find_feasible_box_validates_arguments():
    key = jax.random.PRNGKey(0)
    with pytest.raises(ValueError, match="options.n_trials"):
        find_feasible_box(key, ONE, ONE_PAPER, options=FindBoxOptions(n_trials=0, n_check=10))
    with pytest.raises(ValueError, match="options.mode"):
        find_feasible_box(key, ONE, ONE_PAPER, options=FindBoxOptions(n_trials=1, n_check=10, mode="grow"))
    with pytest.raises(ValueError, match="options.variant"):
        find_feasible_box(key, ONE, ONE_PAPER, options=FindBoxOptions(variant="exact"))
    with pytest.raises(ValueError, match="options: expected a pccjax.FindBoxOptions"):
        find_feasible_box(key, ONE, ONE_PAPER, options=dict(n_trials=1))
    with pytest.raises(TypeError):  # the keywords that became FindBoxOptions fields
        find_feasible_box(key, ONE, ONE_PAPER, n_trials=1, n_check=10)
    with pytest.raises(ValueError, match="anchor: mode 'anchored' needs"):
        find_feasible_box(key, ONE, ONE_PAPER, options=FindBoxOptions(n_trials=1, n_check=10, mode="anchored"))
    with pytest.raises(ValueError, match="anchor: must lie inside"):
        find_feasible_box(key, ONE, ONE_PAPER, [0.0, 2.0, -0.1],
                          options=FindBoxOptions(n_trials=1, n_check=10, mode="anchored"))
    with pytest.raises(ValueError, match="scenario: limits have 9 entries"):
        find_feasible_box(key, ONE, SCENARIO, options=FindBoxOptions(n_trials=1, n_check=10))


def test_two_host_devices_give_the_same_box():
    code = textwrap.dedent(
        """
        import sys, json, math
        import jax, numpy as np
        jax.config.update("jax_enable_x64", True)
        import pccjax as p
        from pccjax._src.feasibility.scenario import make_scenario
        from pccjax import FindBoxOptions, find_feasible_box
        assert len(jax.devices()) == 2, jax.devices()
        one = p.make_robot(1, upper=(2 * math.pi, 1.5, 0.0))
        sc = make_scenario(one, obstacles=[OBST], targets=[TARGET], target_configurations=[[0.0, 0.0, -0.2]])
        r = find_feasible_box(jax.random.PRNGKey(3), one, sc, options=FindBoxOptions(n_trials=150, mode="anchored", **SMALL), progress=False)
        print(json.dumps(dict(lb=r.box.lower.tolist(), ub=r.box.upper.tolist(), obj=r.objective, c=r.n_checked, a=r.n_accepted, i=r.index)))
        """
    ).replace("OBST", repr(ONE_OBSTACLE)).replace("TARGET", repr(ONE_TARGET)).replace("SMALL", repr(SMALL))
    flags = os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2"
    env = dict(os.environ, XLA_FLAGS=flags.strip())
    out = subprocess.run([sys.executable, "-c", code], check=True, env=env, timeout=300, capture_output=True, text=True)
    import json

    two = json.loads(out.stdout.strip().splitlines()[-1])
    one = find_feasible_box(jax.random.PRNGKey(3), ONE, ONE_ANCHORED, options=FindBoxOptions(n_trials=150, mode="anchored", **SMALL), progress=False)
    assert (two["c"], two["a"], two["i"]) == (one.n_checked, one.n_accepted, one.index)
    np.testing.assert_array_equal(two["lb"], one.box.lower)
    np.testing.assert_array_equal(two["ub"], one.box.upper)
    assert two["obj"] == one.objective


@pytest.mark.slow
def test_float32_run_agrees_with_float64():
    # the same search in float32 (x64 off, subprocess): the same verdicts on the same
    # boxes (draws differ only by the float32 rounding of the samples)
    code = textwrap.dedent(
        """
        import json, math
        import jax, numpy as np
        jax.config.update("jax_enable_x64", False)
        import pccjax as p
        from pccjax._src.feasibility.scenario import make_scenario
        from pccjax import FindBoxOptions, find_feasible_box, check_inclusion, config_margins
        one = p.make_robot(1, upper=(2 * math.pi, 1.5, 0.0))
        assert one.dtype == np.float32
        sc = make_scenario(one, obstacles=[OBST], targets=[TARGET], target_configurations=[[0.0, 0.0, -0.2]])
        r = find_feasible_box(jax.random.PRNGKey(3), one, sc, options=FindBoxOptions(n_trials=150, mode="anchored", **SMALL), progress=False)
        m = config_margins(one, sc, np.array([0.3, 0.7, -0.2], np.float32))
        print(json.dumps(dict(i=r.index, c=r.n_checked, a=r.n_accepted, lb=r.box.lower.tolist(), act=float(m.actuation[0]))))
        """
    ).replace("OBST", repr(ONE_OBSTACLE)).replace("TARGET", repr(ONE_TARGET)).replace("SMALL", repr(SMALL))
    out = subprocess.run([sys.executable, "-c", code], check=True, timeout=600, capture_output=True, text=True)
    import json

    f32 = json.loads(out.stdout.strip().splitlines()[-1])
    f64 = find_feasible_box(jax.random.PRNGKey(3), ONE, ONE_ANCHORED, options=FindBoxOptions(n_trials=150, mode="anchored", **SMALL), progress=False)
    assert (f32["i"], f32["c"], f32["a"]) == (f64.index, f64.n_checked, f64.n_accepted)
    np.testing.assert_allclose(f32["lb"], f64.box.lower, rtol=1e-6, atol=1e-6)
    m64 = config_margins(ONE, ONE_ANCHORED, jnp.array([0.3, 0.7, -0.2]))
    np.testing.assert_allclose(f32["act"], m64.actuation[0], rtol=1e-5, atol=1e-6)


def test_progress_line_on_stderr(capsys):
    find_feasible_box(jax.random.PRNGKey(0), ONE, ONE_PAPER, options=FindBoxOptions(n_trials=100, mode="paper", **SMALL), progress=True)
    err = capsys.readouterr().err
    assert "find_feasible_box: trial 48/100" in err and "trial 100/100 (100.0%)" in err and err.endswith("\n")
    find_feasible_box(jax.random.PRNGKey(0), ONE, ONE_PAPER, options=FindBoxOptions(n_trials=10, mode="paper", **SMALL), progress=False)
    assert capsys.readouterr().err == ""


def test_inert_padding_leaves_verdicts_unchanged():
    from pccjax._src.feasibility.scenario import padded_for_evaluation as _padded_for_evaluation

    boxes = [ONE_OBSTACLE, ([-1.0, -1.0, 0.2], [-0.5, 1.0, 0.6]), ([0.0, 0.4, 0.0], [0.2, 0.6, 2.0])]
    targets = [ONE_TARGET, ([-1.0, -1.0, 0.5], [0.0, 1.0, 1.0]), ([0.0, -1.0, 0.0], [1.0, 0.0, 1.0])]
    sc = make_scenario(ONE, obstacles=boxes, targets=targets, spheres=[((0.0, 0.0, 1.2), 0.1)] * 3)
    padded = _padded_for_evaluation(sc)
    assert (padded.n_obstacles, padded.n_spheres, padded.n_targets) == (4, 4, 4)
    q = np.random.default_rng(5).uniform(ONE.lower, ONE.upper, (32, 3))
    f = jax.jit(jax.vmap(lambda s, x: config_margins(ONE, s, x), in_axes=(None, 0)))
    a, b = f(sc, q), f(padded, q)
    np.testing.assert_array_equal(min_margin(a), min_margin(b))
    np.testing.assert_array_equal(targets_reached(b)[:, 3], True)
    np.testing.assert_array_equal(targets_reached(a), targets_reached(b)[:, :3])
    assert 0 < np.mean(is_feasible(a)) < 1  # both verdicts occur


@pytest.mark.slow  # 37 s of compiling in the default tier (tier time)
def test_padding_is_exact_in_values_and_gradients_and_shares_the_executable():
    from pccjax._src.feasibility.margins import _margins_jit, box_signed_distance, margins as _margins
    from pccjax._src.feasibility.scenario import padded_for_evaluation

    # an empty box is at +inf with a zero gradient (how padded obstacles are inert)
    empty = jnp.array([[jnp.inf] * 3, [-jnp.inf] * 3])
    p = jnp.array([0.3, -0.2, 0.5])
    assert float(box_signed_distance(p, empty)) == np.inf
    np.testing.assert_array_equal(jax.grad(lambda x: box_signed_distance(x, empty))(p), 0.0)
    boxes = [ONE_OBSTACLE, ([-1.0, -1.0, 0.2], [-0.5, 1.0, 0.6]), ([0.0, 0.4, 0.0], [0.2, 0.6, 2.0])]
    sc3 = make_scenario(ONE, obstacles=boxes, spheres=[((0.0, 0.0, 1.2), 0.1)] * 3, targets=[ONE_TARGET])
    sc4 = make_scenario(ONE, obstacles=boxes + boxes[:1], spheres=[((0.0, 0.0, 1.2), 0.1)] * 4, targets=[ONE_TARGET])
    padded = padded_for_evaluation(sc3)
    assert padded_for_evaluation(padded).n_obstacles == padded.n_obstacles == 4  # idempotent
    qs = jnp.asarray(np.random.default_rng(7).uniform(ONE.lower, ONE.upper, (8, 3)))
    padded_m = jax.vmap(lambda x: config_margins(ONE, sc3, x))(qs)
    raw = jax.jit(jax.vmap(lambda x: _margins(ONE, sc3, x, "curvature")))(qs)  # unpadded
    assert padded_m.clearance.shape == (8, 6, 2) and padded_m.target.shape == (8, 1)
    for a, b in zip(padded_m, raw):
        np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-15)
    g_pad = jax.vmap(jax.grad(lambda x: min_margin(config_margins(ONE, sc3, x))))(qs)
    g_raw = jax.jit(jax.vmap(jax.grad(lambda x: min_margin(_margins(ONE, sc3, x, "curvature")))))(qs)
    assert np.isfinite(np.asarray(g_pad)).all()
    np.testing.assert_allclose(g_pad, g_raw, rtol=1e-12, atol=1e-14)
    config_margins(ONE, sc3, qs[0])
    before = _margins_jit._cache_size()
    config_margins(ONE, sc4, qs[0])  # 4 obstacles and spheres: the padded shapes of 3
    config_margins(ONE, sc3, qs[1])
    assert _margins_jit._cache_size() == before


def test_unrolled_threefry_is_jax_threefry_bit_for_bit():
    """pccjax._src.feasibility.threefry (unrolled rounds, faster to compile) draws exactly what
    jax.extend.random.threefry_2x32, jax.random.fold_in, split and bits draw (raw
    threefry keys, JAX's default partitionable mode), so the sampler's draws are
    unchanged; also under jit and vmap."""
    from jax.extend.random import threefry_2x32

    from pccjax._src.feasibility import threefry as _threefry

    rng = np.random.default_rng(5)
    words = lambda *shape: jnp.asarray(rng.integers(0, 2**32, size=shape, dtype=np.uint64).astype(np.uint32))
    for n in (1, 2, 9, 10, 37):
        key, count = words(2), words(n)
        np.testing.assert_array_equal(_threefry.threefry_2x32(key, count), threefry_2x32(key, count))
    keys, data = words(16, 2), words(16)
    np.testing.assert_array_equal(jax.jit(jax.vmap(_threefry.fold_in))(keys, data), jax.vmap(jax.random.fold_in)(keys, data))
    np.testing.assert_array_equal(jax.vmap(_threefry.split2)(keys), jax.vmap(jax.random.split)(keys))
    for shape in ((2, 9), (2, 6), (5,)):
        np.testing.assert_array_equal(
            jax.vmap(lambda k: _threefry.bits(k, shape))(keys),
            jax.vmap(lambda k: jax.random.bits(k, shape, jnp.uint32))(keys),
        )


def test_unrolled_threefry_uniform_is_jax_uniform_bit_for_bit():
    """_threefry.uniform (the certification sampler's) equals jax.random.uniform in
    float64 and float32, so certify_box draws the same samples as before."""
    from pccjax._src.feasibility import threefry as _threefry

    keys = jnp.asarray(np.random.default_rng(6).integers(0, 2**32, size=(8, 2), dtype=np.uint64).astype(np.uint32))
    for dtype in (jnp.float64, jnp.float32):
        for shape in ((9,), (4, 6)):
            got = jax.vmap(lambda k: _threefry.uniform(k, shape, dtype))(keys)
            np.testing.assert_array_equal(got, jax.vmap(lambda k: jax.random.uniform(k, shape, dtype=dtype))(keys))


def test_host_draws_are_jax_draws_bit_for_bit():
    """The searches' host-side draws (pccjax._src.feasibility.sampling.host_fold_in, host_uniform: NumPy,
    no executable) equal jax.random.fold_in and jax.random.uniform on raw threefry keys,
    float64 and float32, for data past 2^31 too (the growth's IK and anchor keys)."""
    from pccjax._src.feasibility.sampling import host_fold_in, host_uniform

    keys = np.random.default_rng(7).integers(0, 2**32, size=(6, 2), dtype=np.uint64).astype(np.uint32)
    for key in keys:
        for data in (0, 1, 12345, 2**31 - 2, 2**31 - 1, 2**32 - 1):
            np.testing.assert_array_equal(host_fold_in(key, data), np.asarray(jax.random.fold_in(key, data)))
        for dtype in (np.float64, np.float32):
            for shape in ((9,), (16, 9), (1, 3)):
                got = host_uniform(key, shape, dtype)
                assert got.dtype == dtype and got.shape == shape
                np.testing.assert_array_equal(got, np.asarray(jax.random.uniform(key, shape, dtype=dtype)))
