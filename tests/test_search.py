"""Box certification and the face-by-face box search.

Feasibility of fresh samples is checked outside the code under test: with
``config_margins`` on NumPy-drawn samples (margins are themselves tested against
the NumPy reference in test_feasible.py) and, on a subset, with the independent
NumPy reference tests/numpy_feasible.py. Two-segment and one-segment robots keep
compilation short; the paper-size checks are in the slow tier.
"""

import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import numpy_feasible as nf
import numpy_reference as ref
import pccjax as p
from pccjax import (
    Certificate,
    GrowResult,
    aligned_points,
    box_points,
    certify_box,
    check_inclusion,
    config_margins,
    FindBoxOptions,
    find_feasible_box,
    grow_box,
    singular_inside, CertifyOptions, GrowOptions,
)
from pccjax._src.feasibility.scenario import make_scenario
from pccjax._src.common.status import Status

STATUS_FOUND = Status.FOUND

# One-segment robots and scenarios of one shape (one obstacle box, one target
# configuration, no target box) throughout, so that every test shares one compilation
# of each kernel; the same certification options everywhere, for the same reason.
ONE = p.make_robot(1)
WALL = ([0.25, -0.3, 0.0], [0.45, 0.3, 1.0])
Q_T = np.array([0.0, 0.0, -0.2])
SCEN = make_scenario(ONE, obstacles=[WALL], target_configurations=Q_T)
CERT = p.CertifyOptions(block_size=2**13, n_starts=4, n_pgd_steps=40)


def _ref_margins(robot, scenario_obstacles, q, targets=()):
    return nf.margins(
        q,
        rest_length=np.asarray(robot.rest_length),
        mass=np.asarray(robot.mass),
        k_bend=np.asarray(robot.bend_stiffness),
        k_axial=np.asarray(robot.axial_stiffness),
        delta=np.asarray(robot.delta),
        lower=np.asarray(robot.lower),
        upper=np.asarray(robot.upper),
        obstacles=scenario_obstacles,
        targets=targets,
    )


_batch_feasible = jax.jit(
    lambda robot, scen, q: jax.vmap(
        lambda x: (lambda m: jnp.minimum(jnp.min(m.actuation), jnp.min(m.clearance, initial=jnp.inf)))(
            config_margins(robot, scen, x)
        )
    )(q)
)


def _fresh(rng, lb, ub, m):
    return lb[None, :] + (ub - lb)[None, :] * rng.uniform(size=(m, lb.size))


@pytest.fixture(scope="module")
def alg1_box():
    res = find_feasible_box(jax.random.key(0), ONE, SCEN, options=FindBoxOptions(n_trials=256, n_check=256, mode="anchored"))
    assert res.status == "found"
    return res


def test_alg1_box_certified_and_fresh_samples_feasible(alg1_box):
    box = alg1_box.box
    cert = certify_box(jax.random.key(11), ONE, SCEN, box, options=CERT._replace(n_samples=2**15))
    assert isinstance(cert, Certificate)
    assert cert.n_samples == 2**15 and cert.n_points == 2**3 + 6 + 1 + 32 and cert.n_gradient > 0
    assert cert.within_limits and cert.contains_targets and not cert.singular_inside
    assert cert.certified, cert
    assert np.all(np.isnan(cert.violating_q))
    assert cert.min_margin >= 0 and np.all(cert.worst_q >= box[0]) and np.all(cert.worst_q <= box[1])
    # independent check: 10^5 fresh NumPy-drawn samples, all feasible
    q = _fresh(np.random.default_rng(5), *box, 10**5)
    worst = np.asarray(_batch_feasible(ONE, SCEN, jnp.asarray(q)))
    assert np.all(worst >= 0), worst.min()
    assert worst.min() >= cert.min_margin - 1e-12  # certify's worst is no better than any sample
    # ... and 2000 of them with the independent NumPy reference
    m = _ref_margins(ONE, [WALL], q[:2000])
    assert np.all(nf.is_feasible(m))


def _corner_trap():
    """One segment, box of small bends; a small obstacle touches only the region of the
    box near one corner (largest theta, phi = 0, longest length)."""
    robot = ONE
    lb, ub = np.array([0.0, 0.05, -0.3]), np.array([0.6, 0.5, -0.1])
    corner = np.array([[0.0, 0.5, -0.1]])
    tip = ref.tip_position(corner, np.ones(1))[0]
    # a 2 cm cube whose face is 3 mm inside the corner tip, on the outward side
    d = tip / np.linalg.norm(tip)
    c = tip + d * (0.01 - 0.003)
    obstacle = (c - 0.01, c + 0.01)
    return robot, (lb, ub), obstacle


def test_certify_finds_a_violation_that_a_small_n_check_missed():
    robot, (lb, ub), obstacle = _corner_trap()
    scen = make_scenario(robot, obstacles=[obstacle], target_configurations=0.5 * (lb + ub))
    # the violating region is a tiny fraction of the box (independent reference)
    frac = 1 - nf.is_feasible(_ref_margins(robot, [obstacle], _fresh(np.random.default_rng(0), lb, ub, 20000))).mean()
    assert 0 < frac < 2e-3, frac
    inc = check_inclusion(jax.random.key(3), robot, scen, (lb, ub), n_check=64)
    assert bool(inc.included)  # Alg. 2 with 64 checks wrongly accepts the box
    cert = certify_box(jax.random.key(4), robot, scen, (lb, ub), options=CERT._replace(n_samples=2**13))
    assert not cert.certified and not cert.all_feasible and cert.min_margin < 0
    v = cert.violating_q
    assert np.all(v >= lb) and np.all(v <= ub)
    m = _ref_margins(robot, [obstacle], v[None, :])  # the reported configuration really violates
    assert not nf.is_feasible(m)[0]
    np.testing.assert_allclose(m["clearance"].min(), cert.clearance_margin, atol=1e-9)


def test_certify_gradient_search_finds_an_interior_worst_point():
    # theta's range now extends past the obstacle: the deepest penetration is inside
    # the theta interval, where no corner or face centre lies
    robot, (lb, ub), obstacle = _corner_trap()
    ub = ub.copy()
    ub[1] = 0.6
    scen = make_scenario(robot, obstacles=[obstacle], target_configurations=0.5 * (lb + ub))
    no_grad = certify_box(
        jax.random.key(4),
        robot,
        scen,
        (lb, ub),
        options=CertifyOptions(n_samples=0, n_starts=0),
    )
    with_grad = certify_box(jax.random.key(4), robot, scen, (lb, ub), options=CERT._replace(n_samples=0))
    assert with_grad.n_samples == 0 and with_grad.n_gradient == 2 * 4 * 41  # 4 starts per family
    # the best point of a 41^3 grid over the box (independent kinematics and distance)
    g = [np.linspace(lo, hi, 41) for lo, hi in zip(lb, ub)]
    q = np.stack(np.meshgrid(*g, indexing="ij"), axis=-1).reshape(-1, 3)
    grid_min = nf.box_signed_distance(ref.check_points(q, np.ones(1)), *obstacle).min()
    assert grid_min < 0
    assert no_grad.min_margin > grid_min + 1e-3  # corners and faces miss it by far
    assert with_grad.min_margin <= grid_min + 1e-9
    assert not with_grad.certified


def test_singular_angles_and_box_points():
    two = p.make_robot(2)
    assert singular_inside(two, (np.zeros(6), np.array([1.0, 3.2, 0.0, 1.0, 1.0, 0.0])))
    assert not singular_inside(two, (np.zeros(6), np.array([1.0, 3.1, 0.0, 1.0, 1.0, 0.0])))
    assert singular_inside(two, (np.array([0, 6.2, 0, 0, 0, 0.0]), np.array([1, 6.3, 0, 1, 1, 0.0])))
    assert not singular_inside(two, (np.array([0, 3.2, 0, 0, 0, 0.0]), np.array([1, 6.2, 0, 1, 1, 0.0])))
    pts = box_points((np.zeros(3), np.array([1.0, 2.0, 3.0])))
    assert pts.shape == (8 + 6 + 1, 3)
    assert {tuple(r) for r in pts[:8]} == {(a, b, c) for a in (0, 1) for b in (0, 2) for c in (0, 3)}
    np.testing.assert_array_equal(pts[8:14], [[0, 1, 1.5], [1, 1, 1.5], [0.5, 0, 1.5], [0.5, 2, 1.5],
                                              [0.5, 1, 0], [0.5, 1, 3]])
    np.testing.assert_array_equal(pts[-1], [0.5, 1.0, 1.5])
    # all segments in one bending plane: phi = 2 pi k / 16 clipped per segment, theta at
    # its upper bound, dL all at the lower, then all at the upper bound
    lb, ub = np.array([0.0, 0.1, -0.4, 1.0, 0.0, -0.3]), np.array([2 * np.pi, 0.5, -0.2, 2.0, 0.3, -0.1])
    al = aligned_points((lb, ub))
    assert al.shape == (32, 6)
    k = np.repeat(np.arange(16), 2)
    np.testing.assert_allclose(al[:, 0], 2 * np.pi * k / 16)
    np.testing.assert_allclose(al[:, 3], np.clip(2 * np.pi * k / 16, 1.0, 2.0))
    np.testing.assert_array_equal(al[:, [1, 4]], np.broadcast_to([0.5, 0.3], (32, 2)))
    np.testing.assert_array_equal(al[0::2][:, [2, 5]], np.broadcast_to([-0.4, -0.3], (16, 2)))
    np.testing.assert_array_equal(al[1::2][:, [2, 5]], np.broadcast_to([-0.2, -0.1], (16, 2)))


def test_certify_reports_singular_and_out_of_limit_boxes_uncertified():
    c = certify_box(
        jax.random.key(0),
        ONE,
        SCEN,
        (np.array([0.0, 3.0, -0.2]), np.array([0.1, 3.3, -0.1])),
        options=CertifyOptions(n_samples=0, n_starts=0),
    )
    assert c.singular_inside and not c.certified
    c = certify_box(
        jax.random.key(0),
        ONE,
        SCEN,
        (np.array([0.0, 0.1, -0.2]), np.array([0.1, 0.2, 0.1])),
        options=CertifyOptions(n_samples=0, n_starts=0),
    )
    assert not c.within_limits and not c.certified


def test_certify_validates_inputs():
    robot, scen = ONE, SCEN
    good = (np.zeros(3), np.array([0.1, 0.1, 0.0]))
    with pytest.raises(ValueError, match="is above"):
        certify_box(jax.random.key(0), robot, scen, (good[1], good[0]))
    with pytest.raises(ValueError, match="shape"):
        certify_box(jax.random.key(0), robot, scen, (np.zeros(2), good[1]))
    with pytest.raises(ValueError, match="NaN"):
        certify_box(jax.random.key(0), robot, scen, (np.full(3, np.nan), good[1]))
    with pytest.raises(ValueError, match="n_samples"):
        certify_box(jax.random.key(0), robot, scen, good, options=CertifyOptions(n_samples=-1))
    with pytest.raises(ValueError, match="limits"):
        certify_box(jax.random.key(0), robot, make_scenario(p.make_robot(2)), good)


def test_grow_box_contains_the_anchor_and_is_certified(alg1_box):
    budget = 14000  # 5 final checks of 2^11 + 47 points + 8 x 41 gradient steps (2423 each), ~1900 for the growth
    g = grow_box(
        jax.random.key(1),
        ONE,
        SCEN,
        options=GrowOptions(n_check_budget=budget, n_slab=32, n_pgd=16, n_bisect=4, costs="checks", final=CertifyOptions(n_samples=2**11, n_starts=4, n_pgd_steps=40)),
    )  # the budget's arithmetic: one check each
    assert isinstance(g, GrowResult) and g.status == STATUS_FOUND
    assert np.all(g.box.lower <= Q_T) and np.all(Q_T <= g.box.upper)
    assert np.all(g.box.lower >= np.asarray(SCEN.lower)) and np.all(g.box.upper <= np.asarray(SCEN.upper))
    np.testing.assert_allclose(g.objective, 0.5 * np.sum((g.box.upper - g.box.lower) ** 2), rtol=1e-12)
    assert g.n_evaluated <= budget  # final checks included
    cert = certify_box(jax.random.key(12), ONE, SCEN, g.box, options=CERT._replace(n_samples=2**15))
    assert cert.certified, cert
    q = _fresh(np.random.default_rng(6), g.box.lower, g.box.upper, 10**5)
    assert np.all(np.asarray(_batch_feasible(ONE, SCEN, jnp.asarray(q))) >= 0)
    # larger than Alg. 1's box (256 trials x 256 checks) with fewer checks
    assert g.objective > alg1_box.objective
    assert g.n_evaluated < alg1_box.n_evaluated


def test_grow_box_budget_pays_for_the_final_checks():
    # checked before any computation: the anchor box and 1 + final_reserve final checks
    with pytest.raises(ValueError, match="n_check_budget.*final checks"):
        grow_box(
            jax.random.key(1),
            ONE,
            SCEN,
            options=GrowOptions(n_check_budget=20000, final_reserve=3, final=CertifyOptions(n_samples=2**13)),
        )
    with pytest.raises(ValueError, match="final_reserve"):
        grow_box(jax.random.key(1), ONE, SCEN, options=GrowOptions(final_reserve=0))


def test_grow_box_reports_an_infeasible_anchor():
    # an obstacle around the backbone of the anchor (the target configuration)
    bad = make_scenario(ONE, obstacles=[([-0.5, -0.5, 0.2], [0.5, 0.5, 0.6])], target_configurations=Q_T)
    g = grow_box(
        jax.random.key(1),
        ONE,
        bad,
        options=GrowOptions(n_check_budget=500, n_slab=32, n_pgd=16, final=CertifyOptions(n_samples=0)),
    )
    assert g.status == "anchor infeasible" and np.all(np.isnan(g.box.lower)) and g.objective == -np.inf


def test_grow_box_anchor_box_must_pass_a_final_check():
    # two feasible target configurations bent to either side (phi = 0 and pi): their
    # hull sweeps phi over [0, pi], and a small obstacle sits at the tip of phi = pi/2.
    # A 4-sample slab test misses it (n_final=0 reports "found"); the anchor box's
    # final check (its face centres have phi = pi/2) does not
    mid = np.array([np.pi / 2, 0.4, -0.2])
    tip = np.asarray(p.tip_position(ONE, mid))
    scen = make_scenario(ONE, obstacles=[(tip - 0.03, tip + 0.03)],
                         target_configurations=np.array([[0.0, 0.4, -0.2], [np.pi, 0.4, -0.2]]))
    opts = p.GrowOptions(n_slab=4, n_pgd=0)
    careless = grow_box(jax.random.key(0), ONE, scen,
                        options=opts._replace(n_check_budget=400, final=p.CertifyOptions(n_samples=0)))
    assert careless.status == STATUS_FOUND
    g = grow_box(jax.random.key(0), ONE, scen, options=opts._replace(
        n_check_budget=20000, final=p.CertifyOptions(n_samples=2**11, n_starts=4, n_pgd_steps=40)))
    assert g.status == "anchor infeasible" and np.all(np.isnan(g.box.lower))
    assert g.n_evaluated < 2 * (2**11 + 15 + 32 + 8 * 41)  # stopped after the anchor box's final check



def test_aligned_slab_samples_lie_on_the_aligned_set_inside_the_box():
    from pccjax._src.feasibility.sampling import aligned_sample as _aligned_sample

    rng = np.random.default_rng(5)
    for _ in range(20):
        a, b = rng.uniform(-1, 1, (2, 9)) * np.array([7.0, 3.0, 0.5] * 3)
        lb, ub = np.minimum(a, b), np.maximum(a, b)
        lb[0] = ub[0] if _ % 5 == 0 else lb[0]  # a zero-width phi range too
        q = lb + (ub - lb) * rng.uniform(size=9)
        out = np.asarray(_aligned_sample(jnp.asarray(q), jnp.asarray(lb), jnp.asarray(ub)))
        assert np.all(out >= lb) and np.all(out <= ub)
        k = 0 if ub[0] == lb[0] else min(int(4 * (q[0] - lb[0]) / (ub[0] - lb[0])), 3)
        np.testing.assert_array_equal(out[0::3], np.clip(np.pi / 4 + k * np.pi / 2, lb[0::3], ub[0::3]))
        np.testing.assert_array_equal(out[1::3], ub[1::3])
        upper = q[1] - lb[1] >= 0.5 * (ub[1] - lb[1])
        np.testing.assert_array_equal(out[2::3], (ub if upper else lb)[2::3])


def test_slab_samples_at_the_straight_pose_and_at_theta_pi():
    from pccjax._src.feasibility.scenario import padded_for_evaluation
    from pccjax._src.feasibility.point_search import slab_samples as _slab_samples

    scen = padded_for_evaluation(SCEN)
    key = jax.random.key_data(jax.random.key(2))
    # a slab with theta = 0 exactly (zero-width theta and phi ranges): the aligned samples
    # are the straight pose, dL at its upper bound; values finite and the pose feasible
    lo, hi = jnp.array([0.0, 0.0, -0.2]), jnp.array([0.0, 0.0, -0.1])
    w, q, starts, _ = _slab_samples(ONE, scen, key, lo, hi, n=16)
    assert np.isfinite(float(w)) and float(w) >= 0 and np.all(np.isfinite(np.asarray(starts)))
    # theta's upper bound at pi: the aligned samples sit on the singular alpha, reported
    # infeasible in the singular band; the slab's worst margin is finite and negative
    from pccjax._src.feasibility.point_search import point_eval as _point_eval
    from pccjax._src.feasibility.sampling import aligned_sample as _aligned_sample

    lo, hi = jnp.array([0.0, 2.0, -0.2]), jnp.array([1.0, np.pi, -0.1])
    w, q, _, _ = _slab_samples(ONE, scen, key, lo, hi, n=16)
    assert np.isfinite(float(w)) and float(w) < 0
    aligned = _aligned_sample(0.5 * (lo + hi), lo, hi)
    assert float(aligned[1]) == np.pi
    act, clear, _, _ = _point_eval(ONE, scen, aligned)
    assert np.isfinite(float(act)) and float(act) < 0 and np.isfinite(float(clear))


def test_certify_without_corners_and_a_small_budget_growth():
    # corners=False: the face centres, the centre and the aligned points only (no
    # 2^(3n) corners), and the minimum margin is that of exactly those points
    lb, ub = np.array([0.0, 0.1, -0.2]), np.array([1.5, 0.6, -0.05])
    c = certify_box(jax.random.key(0), ONE, SCEN, (lb, ub),
                    options=CERT._replace(n_samples=0, corners=False, n_starts=0))
    pts = np.concatenate([box_points((lb, ub))[8:], aligned_points((lb, ub))])
    assert c.n_points == pts.shape[0] == 2 * 3 + 1 + 32 and c.n_samples == 0 and c.n_gradient == 0
    m = config_margins(ONE, SCEN, jnp.asarray(pts[0]))  # one configuration, then all of them
    mins = [min(float(jnp.min(mm.actuation)), float(jnp.min(mm.clearance)))
            for mm in (config_margins(ONE, SCEN, jnp.asarray(q)) for q in pts)]
    assert m.actuation.shape == (1,)
    np.testing.assert_allclose(c.min_margin, min(mins), rtol=1e-12)
    # the budget's arithmetic: the anchor costs 1 + (16 + 2 x 8) = 33, a final check
    # without corners 64 + 39 + 2 x 2 x 11 = 147 (+ 8 corners for one segment), and three
    # of them must be affordable: 474 without corners, 498 with them
    final = p.CertifyOptions(n_samples=64, n_starts=2, n_pgd_steps=10)
    opts = p.GrowOptions(n_slab=16, n_pgd=8, final=final, final_reserve=2,
                         costs="checks")  # the arithmetic above: a gradient step one check, the IK uncounted
    budget = 490
    g = grow_box(jax.random.key(1), ONE, SCEN,
                 options=opts._replace(n_check_budget=budget, final=final._replace(corners=False)))
    assert g.status == STATUS_FOUND and g.n_evaluated <= budget
    assert np.all(g.box.lower <= Q_T) and np.all(Q_T <= g.box.upper)
    with pytest.raises(ValueError, match="n_check_budget"):
        grow_box(jax.random.key(1), ONE, SCEN, options=opts._replace(n_check_budget=budget))  # with the corners it cannot

@pytest.mark.slow
def test_certify_paper_size_and_two_devices_agree():
    """10^6 samples + 512 corners on the paper robot, and the same certificate on two
    forced host devices (a subprocess)."""
    code = textwrap.dedent(
        """
        import jax, numpy as np
        jax.config.update("jax_enable_x64", True)
        import pccjax as p
        from pccjax._src.feasibility.scenario import make_scenario
        from pccjax import certify_box, CertifyOptions
        r = p.paper_robot()
        s = make_scenario(r, obstacles=[([0.5, -0.2, 0.0], [0.9, 0.2, 2.0])])
        lb = np.array([0.0, 0.0, -0.4] * 3); ub = np.array([6.283185307179586, 0.3, -0.2] * 3)
        c = certify_box(jax.random.key(0), r, s, (lb, ub), options=p.CertifyOptions(n_samples=10**6))
        print(len(jax.devices()), repr(c.min_margin), c.certified, c.n_violating, c.n_samples, c.n_points)
        """
    )
    outs = []
    for count in (1, 2):
        env = dict(os.environ, XLA_FLAGS=f"--xla_force_host_platform_device_count={count}")
        r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=1800)
        assert r.returncode == 0, r.stderr[-2000:]
        outs.append(r.stdout.split())
    assert outs[0][0] == "1" and outs[1][0] == "2"
    assert outs[0][1:] == outs[1][1:]
    assert int(outs[0][4]) >= 10**6 and int(outs[0][5]) == 512 + 18 + 1 + 32


def test_grow_box_shrinks_towards_the_anchor_when_cuts_do_not_clear_it():
    # a careless growth (4 samples per slab, no gradient search) ends in a box that
    # fails the final check; with no cuts allowed, the bisection towards the anchor box
    # must return a box that passes it
    final = 2**13 + 15 + 32 + 8 * 41  # one final check: samples, box and aligned points, gradient steps
    budget = 400 + 6 * final  # the anchor box's check, the grown box's, 4 bisection steps
    g = grow_box(
        jax.random.key(3),
        ONE,
        SCEN,
        options=GrowOptions(n_check_budget=budget, n_slab=4, n_pgd=0, n_bisect=4, max_repairs=0, n_shrink=4, final_reserve=5, costs="checks", final=CertifyOptions(n_samples=2**13, n_starts=4, n_pgd_steps=40)),
    )
    assert g.status == STATUS_FOUND and g.n_evaluated <= budget
    assert g.n_repairs == 4  # the growth was infeasible, so the bisection ran
    assert np.all(g.anchor_box.lower >= g.box.lower) and np.all(g.box.upper >= g.anchor_box.upper)
    cert = certify_box(jax.random.key(13), ONE, SCEN, g.box, options=CERT._replace(n_samples=2**15))
    assert cert.all_feasible, cert


def test_rows_executable_draws_masks_and_reduces_like_its_parts():
    """The one executable of the searches' margin evaluations: its rows are
    uniform_in_box's samples j0 + r bit for bit (the slab's tail moved onto the aligned
    set), given rows and drawn rows evaluate alike, rows past n are masked, the reduction
    is the stable k worst of the rows, and calls of other counts, offsets, keys and modes
    compile nothing new."""
    from pccjax._src.feasibility.point_search import TOP_K, eval_points, rows_calls
    from pccjax._src.feasibility.sampling import aligned_sample, host_fold_in, key_data, uniform_in_box
    from pccjax._src.feasibility.scenario import padded_for_evaluation

    scen = padded_for_evaluation(SCEN)
    key = key_data(jax.random.key(5))
    lb, ub = np.array([0.0, 0.1, -0.2]), np.array([6.0, 2.5, 0.0])
    n, j0, n_plain = 150, 7, 120
    run, calls = rows_calls(ONE, scen, n, key=key, lo=lb, hi=ub, j0=j0, n_plain=n_plain, n_low=TOP_K)
    assert len(calls) == 1
    o = run(*calls[0])
    want = np.array(jax.jit(jax.vmap(lambda j: uniform_in_box(key, j, lb, ub)))(np.arange(j0, j0 + n, dtype=np.uint32)))
    want[n_plain:] = np.asarray(jax.jit(jax.vmap(lambda q: aligned_sample(q, lb, ub)))(want[n_plain:]))
    qs, act, clear = np.asarray(o.qs)[:n], np.asarray(o.act), np.asarray(o.clear)
    np.testing.assert_array_equal(qs, want)
    np.testing.assert_allclose(np.minimum(act, clear)[:n], np.asarray(_batch_feasible(ONE, SCEN, want)), rtol=0,
                               atol=1e-12)
    assert np.all(np.isinf(act[n:])) and np.all(np.isinf(clear[n:])) and not np.asarray(o.reached)[n:].any()
    for f, v in enumerate((act, clear)):
        order = np.argsort(v, kind="stable")[:TOP_K]
        np.testing.assert_array_equal(np.asarray(o.low_values)[f], v[order])
        np.testing.assert_array_equal(np.asarray(o.low_points)[f], np.asarray(o.qs)[order])
    ties = run(*calls[0][:-1], np.int32(3))  # the same rows, 3 worst: the first 3 of the order, inf after
    np.testing.assert_array_equal(np.asarray(ties.low_values)[:, :3], np.asarray(o.low_values)[:, :3])
    assert np.all(np.isinf(np.asarray(ties.low_values)[:, 3:]))
    worst = np.minimum(act, clear)
    assert int(o.n_bad) == int(np.sum(worst < 0)) and float(o.worst) == worst.min()
    np.testing.assert_array_equal(np.asarray(o.worst_q), qs[np.argmin(worst)])
    compiles = []

    def listen(event, secs, **kw):
        if event == "/jax/core/compile/backend_compile_duration":
            compiles.append(secs)

    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        given = eval_points(ONE, scen, qs[:5])  # given rows: the same executable, the same margins
        np.testing.assert_array_equal(given[0], act[:5])
        np.testing.assert_array_equal(given[1], clear[:5])
        # more rows than a block: two calls, the second's samples continue the first's
        run2, calls2 = rows_calls(ONE, scen, run.block + 9, key=host_fold_in(key, 3), lo=lb, hi=ub, j0=11)
        assert run2 is run and len(calls2) == 2
        tail = np.asarray(run(*calls2[1]).qs)[:9]
        np.testing.assert_array_equal(tail, np.asarray(jax.jit(jax.vmap(lambda j: uniform_in_box(
            host_fold_in(key, 3), j, lb, ub)))(np.arange(11 + run.block, 20 + run.block, dtype=np.uint32))))
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)
    assert len(compiles) <= 1  # the reference draws' jit only


@pytest.mark.slow
def test_grow_box_and_certify_box_compile_budget():
    """grow_box compiles at most 8 executables (the IK, its starts' tips, the rows
    executable, the gradient search), certify_box after it none, and a scenario of
    another obstacle count in the same bucket none at all (fresh process, cache off)."""
    code = textwrap.dedent(
        """
        import json, jax, numpy as np
        jax.config.update("jax_enable_x64", True)
        jax.config.update("jax_enable_compilation_cache", False)
        import pccjax as p
        from pccjax._src.feasibility.scenario import make_scenario
        compiles = []
        jax.monitoring.register_event_duration_secs_listener(
            lambda e, s, **kw: compiles.append(s) if e == "/jax/core/compile/backend_compile_duration" else None)
        r = p.make_robot(1)
        tip = np.asarray(p.tip_position(r, np.array([np.pi, 0.6, -0.2])))
        def scen(k):
            walls = [([0.25 + i, -0.3, 0.0], [0.45 + i, 0.3, 1.0]) for i in range(k)]
            return make_scenario(r, obstacles=walls, targets=[(tip - 0.05, tip + 0.05)],
                                 target_configurations=np.array([0.0, 0.0, -0.2]))
        out = {}
        for k in (3, 4):
            s, keys = scen(k), (jax.random.key(0), jax.random.key(1))
            n0 = len(compiles)
            g = p.grow_box(keys[0], r, s, options=p.GrowOptions(n_check_budget=60000, final=p.CertifyOptions(n_samples=2**11)))
            n1 = len(compiles)
            c = p.certify_box(keys[1], r, s, g, options=p.CertifyOptions(n_samples=2**15))
            out[k] = [n1 - n0, len(compiles) - n1, str(g.status), bool(c.certified)]
        print("COUNTS", json.dumps(out))
        """
    )
    env = dict(os.environ, PCCJAX_NO_CACHE="1")
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=1800)
    assert r.returncode == 0, r.stderr[-3000:]
    import json

    out = json.loads(r.stdout.split("COUNTS", 1)[1])
    assert out["3"][0] <= 8 and out["3"][1] == 0, out
    assert out["4"][:2] == [0, 0], out
    assert out["3"][2] == out["4"][2] == "found", out
