"""grow_box's accounting: every model evaluation is counted, by kind and
in evaluation equivalents, and the budget is never exceeded.

The work is recounted independently: the functions grow_box calls (the IK, the point
evaluations, the slab tests and the final checks) are wrapped so that each call records
what it evaluated, and the recount must equal ``GrowResult.work``; ``n_evaluated`` must
equal the sum of ``counts``, and ``counts`` the work at the stated costs. A one-segment
robot and small budgets; the searches compile the IK, the slab test's gradient search
and a final check (~15 s on 2 cores), so they are in the slow tier, and the prices
and the validation (no compilation) in the default one.
"""

import jax
import numpy as np
import pytest

import pccjax as p
from pccjax._src.feasibility import budget as _budget
from pccjax._src.feasibility import grow as _grow
from pccjax._src.feasibility import grow_anchors as _grow_anchors
from pccjax._src.feasibility import grow_state as _grow_state
from pccjax._src.feasibility.budget import CHECKS, EVALUATION_COSTS, KINDS, WORK, work_cost
from pccjax._src.feasibility.grow import grow_box, grow_prices
from pccjax._src.feasibility.scenario import make_scenario
from pccjax._src.common.status import Status

ONE = p.make_robot(1)
Q_T = np.array([0.0, 0.0, -0.2])
# a target box around the tip of a bent pose, on the far side from a wall
TIP = np.asarray(p.tip_position(ONE, np.array([np.pi, 0.6, -0.2])))
SCEN = make_scenario(ONE, obstacles=[([0.25, -0.3, 0.0], [0.45, 0.3, 1.0])], targets=[(TIP - 0.05, TIP + 0.05)],
                     target_configurations=Q_T)
OPTS = p.GrowOptions(n_slab=16, n_pgd=4, n_bisect=3, final=p.CertifyOptions(n_samples=64, n_starts=1, n_pgd_steps=5),
                     final_reserve=2, n_ik_starts=4, ik=p.IKOptions(n_steps=10), max_hull_tests=2)
# the modules of the growth whose callees the recount wraps
GROW_MODULES = (_grow, _grow_anchors, _grow_state)


class _Recount:
    """Wraps grow_box's callees (monkeypatch) and adds up what they evaluate, in
    :data:`pccjax._src.feasibility.grow.WORK` units."""

    def __init__(self, monkeypatch):
        self.work = dict.fromkeys(WORK, 0)
        self.ik_calls = 0
        for name in ("constrained_ik", "eval_points", "sample_points", "slab_test", "certify_box"):
            for module in GROW_MODULES:
                if hasattr(module, name):
                    monkeypatch.setattr(module, name, getattr(self, "_" + name)(getattr(module, name)))

    def _constrained_ik(self, f):
        def wrapped(robot, box, x_ref, q0, *, options):
            self.ik_calls += 1
            self.work["ik_steps"] += np.shape(q0)[0] * (options.n_steps + 1)  # + 1: the start's tip evaluations
            return f(robot, box, x_ref, q0, options=options)
        return wrapped

    def _eval_points(self, f):
        def wrapped(robot, scenario, qs):
            self.work["samples"] += np.shape(qs)[0]
            return f(robot, scenario, qs)
        return wrapped

    def _sample_points(self, f):  # the anchor samples of the limits (no anchor, no target)
        def wrapped(robot, scenario, key, lo, hi, n):
            self.work["samples"] += n
            return f(robot, scenario, key, lo, hi, n)
        return wrapped

    def _slab_test(self, f):
        def wrapped(robot, scenario, key, lo, hi, n, pgd_steps):
            self.work["samples"] += n + (2 if pgd_steps else 0)  # samples, then each search's last value
            self.work["gradient_steps"] += 2 * (pgd_steps + 1) if pgd_steps else 0
            return f(robot, scenario, key, lo, hi, n, pgd_steps)
        return wrapped

    def _certify_box(self, f):
        def wrapped(key, robot, scenario, box, *, options):
            c = f(key, robot, scenario, box, options=options)
            starts = c.n_gradient // (options.n_pgd_steps + 1)
            assert c.n_gradient == starts * (options.n_pgd_steps + 1)
            self.work["final_samples"] += c.n_samples + c.n_points + 2 * starts  # + last values and forces
            self.work["final_gradient_steps"] += c.n_gradient
            return c
        return wrapped


def _check_counts(g, costs, budget):
    assert set(g.counts) == set(KINDS) and set(g.work) == set(WORK)
    assert g.n_evaluated == sum(g.counts.values())
    assert g.n_evaluated <= budget
    if costs != CHECKS:
        assert g.counts == work_cost(g.work, costs)


def test_prices_by_hand():
    """grow_prices' arithmetic for OPTS (one segment: 8 corners, 6 face centres, the
    centre and 32 aligned points per final check)."""
    g, k = EVALUATION_COSTS["gradient_step"], EVALUATION_COSTS["ik_step"]
    pr = grow_prices(ONE, SCEN, options=OPTS._replace(costs=EVALUATION_COSTS))
    test = 16 + 2 + g * 2 * (4 + 1)  # samples + last values, 2 searches of 4 + 1 value-and-gradients
    final = 64 + 47 + 2 * 2 + g * 2 * (5 + 1)  # samples, points, last values and forces; 2 searches
    ik = k * 4 * (10 + 1)
    anchors = ik + 4 + 2 * test + 1 + 1 + test  # IK, its solutions, 2 hull tests; the configuration, reach, box
    assert pr == dict(test=test, final=final, anchors=anchors, ik=ik, need=anchors + 3 * final,
                      default_budget=anchors + 3 * final + _grow.GROWTH_TESTS * test)
    old = grow_prices(ONE, SCEN, options=OPTS._replace(costs="checks"))  # what the earlier accounting charged
    assert old["test"] == 16 + 2 * 4 and old["final"] == 64 + 47 + 2 * 1 * 6 and old["ik"] == 0


@pytest.mark.slow
def test_every_evaluation_counted_at_its_cost(monkeypatch):
    rc = _Recount(monkeypatch)
    price = grow_prices(ONE, SCEN, options=OPTS._replace(costs=EVALUATION_COSTS))
    budget = price["need"] + 12 * price["test"]
    g = grow_box(jax.random.key(0), ONE, SCEN, options=OPTS._replace(n_check_budget=budget, costs=EVALUATION_COSTS))
    assert g.status == Status.FOUND
    assert g.work == rc.work  # the independent recount
    _check_counts(g, EVALUATION_COSTS, budget)
    # the IK is counted: one call of 4 starts x (10 + 1) steps for the one target box
    assert rc.ik_calls == 1 and g.work["ik_steps"] == 4 * 11
    assert g.counts["ik"] == 44 * EVALUATION_COSTS["ik_step"] > 0
    # each slab test: 16 samples + 2 last values, 2 x (4 + 1) gradient steps
    assert g.work["gradient_steps"] == 10 * g.n_checked
    assert g.counts["gradient"] == 10 * g.n_checked * EVALUATION_COSTS["gradient_step"]
    # the price is what the search pays at most: the anchors and three final checks
    # (one of the anchor box, two reserved) fit, and the growth spent the rest but less
    # than one slab test or one final check
    assert g.counts["final"] <= 3 * price["final"] or g.n_repairs > 0
    assert budget - g.n_evaluated < max(price["test"], price["final"]) + price["anchors"]


@pytest.mark.slow
def test_budget_never_exceeded_and_the_least_budget(monkeypatch):
    price = grow_prices(ONE, SCEN, options=OPTS._replace(costs=EVALUATION_COSTS))
    with pytest.raises(ValueError, match="n_check_budget"):
        grow_box(jax.random.key(0), ONE, SCEN, options=OPTS._replace(n_check_budget=price["need"] - 1,
                                                                      costs=EVALUATION_COSTS))
    for budget in (price["need"], price["need"] + 3 * price["test"] + 1):
        rc = _Recount(monkeypatch)
        g = grow_box(jax.random.key(1), ONE, SCEN, options=OPTS._replace(n_check_budget=budget, costs=EVALUATION_COSTS))
        assert g.status == Status.FOUND and g.work == rc.work
        _check_counts(g, EVALUATION_COSTS, budget)


@pytest.mark.slow
def test_checks_accounting_reports_the_uncounted_ik(monkeypatch):
    """``costs="checks"`` (the earlier accounting; the default is EVALUATION_COSTS): the
    IK is done and reported in ``work`` but charged nothing; a gradient step is charged
    as one check."""
    assert _budget.DEFAULT_COSTS == EVALUATION_COSTS
    rc = _Recount(monkeypatch)
    price = grow_prices(ONE, SCEN, options=OPTS._replace(costs=CHECKS))
    budget = price["need"] + 12 * price["test"]
    g = grow_box(jax.random.key(0), ONE, SCEN, options=OPTS._replace(n_check_budget=budget, costs=CHECKS))
    assert g.status == Status.FOUND and g.work == rc.work and g.work["ik_steps"] == 44
    _check_counts(g, CHECKS, budget)
    assert g.counts["ik"] == 0
    assert g.counts["gradient"] == 2 * OPTS.n_pgd * g.n_checked
    # charged less than the work costs at the measured costs
    assert g.n_evaluated < sum(work_cost(g.work, EVALUATION_COSTS).values())


def test_costs_validated():
    for bad in ({"gradient_step": 0, "ik_step": 1}, {"gradient_step": 2}, "evaluations"):
        with pytest.raises(ValueError, match="costs"):
            grow_box(jax.random.key(0), ONE, SCEN, options=OPTS._replace(costs=bad))
    with pytest.raises(TypeError, match="n_slabs"):
        p.GrowOptions(n_slabs=3)
    with pytest.raises(ValueError, match="options: expected a pccjax.GrowOptions"):
        grow_prices(ONE, SCEN, options=dict(n_slab=3))
