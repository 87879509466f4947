"""The one Box type and the one Status vocabulary: every entry point that takes a box
accepts a Box, a (lower, upper) pair and a result object, with the same answer; every
result reports a Status."""

import json

import jax
import numpy as np
import pytest

import pccjax as p
from pccjax._src.common.box import as_box

jax.config.update("jax_enable_x64", True)

ONE = p.make_robot(1)
SCEN = p.make_scenario(ONE, target_configurations=[[0.0, 0.0, -0.2]])
LB, UB = np.array([0.0, 0.0, -0.3]), np.array([0.5, 0.3, -0.1])


def test_as_box_accepts_every_form_and_rejects_bad_boxes():
    res = p.GrowResult(p.Box(LB, UB), 0.0, 0, 0, p.Status.FOUND, 0, p.Box(LB, UB), 0)
    for form in (p.Box(LB, UB), (LB, UB), [LB, UB], res):
        b = as_box(form, ONE)
        assert isinstance(b, p.Box)
        np.testing.assert_array_equal(b.lower, LB)
        np.testing.assert_array_equal(b.upper, UB)
    with pytest.raises(ValueError, match=r"box: lower\[1\] = 0.3 is above upper\[1\] = 0.0"):
        as_box((UB * 0 + [0, 0.3, 0], UB * 0), ONE)
    with pytest.raises(ValueError, match="box: lower expected shape"):
        as_box((np.zeros(6), UB), ONE)
    with pytest.raises(ValueError, match="box: upper contains NaN"):
        as_box((LB, np.full(3, np.nan)), ONE)
    with pytest.raises(ValueError, match="expected a Box"):
        as_box(LB, ONE)
    # a Box is a pytree: it passes through jit
    out = jax.jit(lambda b: b.upper - b.lower)(p.Box(LB, UB))
    np.testing.assert_allclose(out, UB - LB)


def test_every_box_entry_point_gives_the_same_answer_for_every_form():
    key = jax.random.key(0)
    pair = p.check_inclusion(key, ONE, SCEN, (LB, UB), n_check=256)
    for form in (p.Box(LB, UB), p.BoxResult(p.Box(LB, UB), 0.0, 1, 1, p.Status.FOUND, 1, 0)):
        new = p.check_inclusion(key, ONE, SCEN, form, n_check=256)
        assert bool(new.included) == bool(pair.included)
        assert float(new.worst_margin) == float(pair.worst_margin)
    c1 = p.certify_box(
        key,
        ONE,
        SCEN,
        (LB, UB),
        options=p.CertifyOptions(n_samples=512, block_size=512, n_starts=0),
    )
    c2 = p.certify_box(
        key,
        ONE,
        SCEN,
        p.Box(LB, UB),
        options=p.CertifyOptions(n_samples=512, block_size=512, n_starts=0),
    )
    for a, b in zip(c1, c2):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    ws1 = p.tip_workspace(key, ONE, (LB, UB), n_samples=64)
    ws2 = p.tip_workspace(key, ONE, p.Box(LB, UB), n_samples=64)
    np.testing.assert_array_equal(np.asarray(ws1), np.asarray(ws2))
    assert p.singular_inside(ONE, p.Box(LB, UB)) == p.singular_inside(ONE, (LB, UB)) is False


def test_the_older_positional_box_forms_are_gone():
    """(lower, upper[, count]) as separate positional arguments: a TypeError (the
    README's migration note), never a silent other meaning."""
    key = jax.random.key(0)
    with pytest.raises(TypeError):
        p.check_inclusion(key, ONE, SCEN, LB, UB, 256)
    with pytest.raises(TypeError):
        p.tip_workspace(key, ONE, LB, UB, 64)
    with pytest.raises(TypeError):
        p.box_points(LB, UB)
    with pytest.raises(TypeError):
        p.aligned_points(LB, UB)
    with pytest.raises(TypeError):
        p.singular_inside(ONE, LB, UB)


def test_status_vocabulary():
    codes = [s.code for s in p.Status]
    assert codes == list(range(len(codes)))
    assert (p.Status.REACHED.code, p.Status.NOT_REACHED.code, p.Status.NONFINITE.code) == (0, 1, 2)
    for s in p.Status:
        assert p.Status.of(s.code) is s and s == s.value and str(s) == s.value and f"{s}" == s.value
        assert isinstance(s.message, str) and s.message
    assert json.loads(json.dumps({"s": p.Status.FOUND})) == {"s": "found"}
    assert p.Status.FOUND.ok and not p.Status.NO_CANDIDATE.ok
    assert p.IK_REACHED == p.Status.REACHED.code and "closest point" in p.ik_status_message(p.IK_NOT_REACHED)


def test_results_report_a_status():
    key = jax.random.key(1)
    r = p.find_feasible_box(key, ONE, SCEN, options=p.FindBoxOptions(n_trials=8, n_check=64, mode="anchored"))
    assert isinstance(r.status, p.Status) and r.status in (p.Status.FOUND, p.Status.NO_CANDIDATE)
    c = p.certify_box(
        key,
        ONE,
        SCEN,
        (LB, UB),
        options=p.CertifyOptions(n_samples=256, block_size=256, n_starts=0),
    )
    assert c.status == (p.Status.CERTIFIED if c.certified else p.Status.NOT_CERTIFIED)
    bad = p.certify_box(
        key,
        ONE,
        SCEN,
        (LB, np.array([0.5, 3.3, -0.1])),
        options=p.CertifyOptions(n_samples=0, n_starts=0),
    )
    assert bad.singular_inside and bad.status is p.Status.NOT_CERTIFIED


def test_results_carry_a_box():
    """BoxResult and GrowResult give their box as a pccjax.Box (and GrowResult its anchor box)."""
    lb, ub = np.array([0.0, 0.1, -0.3]), np.array([0.5, 0.2, -0.2])
    r = p.BoxResult(p.Box(lb, ub), 0.0, 1, 1, p.Status.FOUND, 10, 0)
    assert isinstance(r.box, p.Box) and r.box.lower is lb and r.box.upper is ub
    g = p.GrowResult(p.Box(lb, ub), 0.0, 1, 1, p.Status.FOUND, 10, p.Box(lb + 0.01, ub - 0.01), 0)
    np.testing.assert_array_equal(g.box.upper, ub)
    np.testing.assert_array_equal(g.anchor_box.lower, lb + 0.01)
    by_box = p.check_inclusion(jax.random.key(0), ONE, SCEN, r.box, n_check=256)  # accepted where a box is
    by_pair = p.check_inclusion(jax.random.key(0), ONE, SCEN, (lb, ub), n_check=256)
    assert bool(by_box.included) == bool(by_pair.included)
    np.testing.assert_array_equal(np.asarray(by_box.max_force), np.asarray(by_pair.max_force))
