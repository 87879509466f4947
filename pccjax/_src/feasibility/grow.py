"""A box search that grows a feasible box face by face (beyond the paper's Algorithm 1).

Starting from a feasible anchor (the scenario's target configurations, an IK solution
for each target box, or a given configuration), :func:`grow_box` extends one face of
the box at a time to the largest extent it can test, testing only the new slab (the
other coordinates spanning the current box). The slabs accepted so far tile the box,
so every part of it was sampled when it was added. Final checks of the whole box (a
small :func:`pccjax.certify_box`, inside the budget: the anchor box's before the
growth, the grown box's after it; a box holding theta = pi or 2 pi fails) cut off
any violation they find
(:func:`cut_violations`), or shrink the box back towards the anchor box.

The budget is spent in *evaluation equivalents*, one margin evaluation of one
configuration (:func:`pccjax.config_margins`) costing 1. With ``costs=``
:data:`EVALUATION_COSTS` every model evaluation counts at its measured cost: the IK of
the anchors (``"ik_step"`` per IK step and start), the margin evaluations of the
samples, anchors, slab tests and final checks (1 each) and the value-and-gradient
evaluations of the projected-gradient searches (``"gradient_step"`` each); the costs
are measured ratios of compute time (``benchmarks/bench_search.py`` re-measures them).
This is the default. ``costs=`` :data:`CHECKS` is the earlier accounting (the IK
uncounted, a gradient step one check), kept so that budgets chosen for it give the
same boxes.
Either way :class:`GrowResult` reports the work in its own units (``work``) and what
was charged for each kind of it (``counts``); ``n_evaluated`` is their total.

The driver passes one explicit state (:class:`Search`: the box, the counters, the
index of the next random draw and the :class:`Budget`) through named phases:
anchors (:func:`ik_anchors`, :func:`anchor_hull`), growth (:func:`_grow_rounds` or
:func:`_grow_greedy`) and the final repair (:func:`_repair`).

Compile budget: a search compiles four executables per scenario shape, the
IK (:func:`pccjax.constrained_ik`), the tips of its starts, the rows executable of
every margin evaluation (:func:`pccjax._src.feasibility.point_search.rows_fn`: IK candidates, anchors,
slab samples, final checks, cuts; :func:`pccjax.certify_box` after it reuses it) and the
gradient search (:func:`pccjax._src.feasibility.point_search.pgd`). Counts, sample indices and keys
are traced arguments or host values (the keys are folded on the host,
:func:`pccjax._src.feasibility.sampling.host_fold_in`), so no phase compiles its own.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pccjax._src.common.box import Box, as_box, positive_int
from pccjax._src.feasibility.certify import CertifyOptions
from pccjax._src.feasibility.cuts import cut_violations
from pccjax._src.model.robot import Robot
from pccjax._src.feasibility.sampling import ALIGNED_PHI, key_data
from pccjax._src.feasibility.scenario import Scenario, padded_for_evaluation
from pccjax._src.common.status import Status
from pccjax._src.feasibility.grow_options import GrowOptions, check_grow_options
from pccjax._src.feasibility.budget import Budget, CHECKS, WORK, check_costs, work_cost
from pccjax._src.feasibility.grow_state import Search, Setup, final_check, graded_check, passes, try_slab
from pccjax._src.feasibility.grow_anchors import ANCHOR_SAMPLES, anchor_hull, given_anchors, ik_anchors, sampled_anchor




class GrowResult(NamedTuple):
    """Result of :func:`grow_box`; the fields of :class:`pccjax.BoxResult`
    (``box, objective, n_checked, n_accepted, status, n_evaluated``) plus the anchor
    box.

    Attributes:
      box: the grown box, a :class:`pccjax.Box` of (3n,) corners (NaN-filled if the
        anchor box is infeasible).
      objective: ``1/2 ||upper - lower||^2`` (``-inf`` when no box).
      n_checked: slab tests run (candidate extensions checked).
      n_accepted: slab tests passed.
      status: :class:`pccjax.Status`, ``FOUND`` or ``ANCHOR_INFEASIBLE``.
      n_evaluated: the budget spent, in evaluation equivalents (module docstring):
        ``sum(counts.values())``.
      anchor_box: the starting box (hull of the anchors), a :class:`pccjax.Box`.
      n_repairs: shrinks made by the final check (cuts and bisection steps).
      max_force: the largest chamber force [N] needed by the points of the returned
        box's final check (NaN without final checks).
      anchor: (3n,) the configuration the search chose as its anchor when it was given
        none (no anchor, target configuration or target box): the feasible sample
        of the limits with the largest margin; None otherwise.
      counts: what each kind of work was charged, in evaluation equivalents
        (:data:`KINDS`). With a ``costs`` dict (e.g. :data:`EVALUATION_COSTS`):
        ``"ik"`` ``= work["ik_steps"] * costs["ik_step"]``, ``"samples"`` ``=
        work["samples"]``, ``"gradient"`` ``= work["gradient_steps"] *
        costs["gradient_step"]`` and ``"final"`` ``= work["final_samples"] +
        work["final_gradient_steps"] * costs["gradient_step"]`` (:func:`work_cost`).
        With :data:`CHECKS`: ``"ik"`` 0, a slab test ``n_slab`` samples and
        ``2 n_pgd`` gradient, a final check ``n_samples + n_points + n_gradient``.
      work: the work in its own units (:data:`WORK`): ``"ik_steps"`` (IK steps times
        starts; each start's tip evaluations, the 8 of its choice of start, the first and
        the last, count as one more step), ``"samples"`` (margin evaluations outside the
        final checks: anchor samples, IK solutions, anchors, slab samples and the last
        point of each gradient search), ``"gradient_steps"`` (value-and-gradient
        evaluations of the slab tests' gradient searches: ``steps + 1`` per start, as
        the search's earlier form evaluated them; it now makes ``steps``, the start
        once, :func:`pccjax._src.feasibility.point_search.pgd`, and the count is kept so that a budget
        gives the same box), ``"final_samples"`` (margin evaluations of the final
        checks: samples, corners, face centres, aligned points and the gradient
        searches' last points, twice) and ``"final_gradient_steps"`` (their
        value-and-gradient evaluations, counted alike).
    """

    box: Box
    objective: float
    n_checked: int
    n_accepted: int
    status: Status
    n_evaluated: int
    anchor_box: Box
    n_repairs: int
    max_force: float = float("nan")
    anchor: np.ndarray | None = None
    counts: dict | None = None
    work: dict | None = None


def _room(setup: Setup, st: Search, face) -> float:
    i, side = face
    return (st.lb[i] - setup.lo[i]) if side == 0 else (setup.hi[i] - st.ub[i])


def _slab(st: Search, i: int, side: int, d: float):
    """The slab of depth ``d`` beyond face ``(i, side)`` of the current box."""
    s_lo, s_hi = st.lb.copy(), st.ub.copy()
    if side == 0:
        s_lo[i], s_hi[i] = st.lb[i] - d, st.lb[i]
    else:
        s_lo[i], s_hi[i] = st.ub[i], st.ub[i] + d
    return s_lo, s_hi


def _extend(setup: Setup, st: Search, i: int, side: int, d: float) -> Search:
    """The state with face ``(i, side)`` moved out by ``d`` (within the limits)."""
    lb, ub = st.lb.copy(), st.ub.copy()
    if side == 0:
        lb[i] = max(setup.lo[i], lb[i] - d)
    else:
        ub[i] = min(setup.hi[i], ub[i] + d)
    return st._replace(lb=lb, ub=ub)


def _grow_greedy(setup: Setup, st: Search, faces, n_bisect: int, keep: int) -> Search:
    """Each face in turn pushed to its largest extent: the whole room first, then
    ``n_bisect`` bisection steps, while the budget (less ``keep``) pays for a test."""
    for i, side in faces:
        r = _room(setup, st, (i, side))
        if r <= 0:
            continue
        if not st.budget.affords(setup.test_cost, keep):
            break
        good, bad = 0.0, r
        ok, *_, st = try_slab(setup, st, *_slab(st, i, side, r))
        if ok:
            good = r
        else:
            for _ in range(n_bisect):
                if not st.budget.affords(setup.test_cost, keep):
                    break
                mid = 0.5 * (good + bad)
                ok, *_, st = try_slab(setup, st, *_slab(st, i, side, mid))
                if ok:
                    good = mid
                else:
                    bad = mid
        if good > 0:
            st = _extend(setup, st, i, side, good)
    return st


def _grow_rounds(setup: Setup, st: Search, faces, n_bisect: int, keep: int) -> Search:
    """Rounds over the faces: each tries a step of its own size, first half its room; a
    passed step is kept, a failed one halves that face's step, until every step is
    below ``2^-n_bisect`` of the face's initial room or the budget (less ``keep``) is
    spent."""
    step = {f: 0.5 * _room(setup, st, f) for f in faces}
    floor = {f: _room(setup, st, f) * 2.0**-n_bisect for f in faces}
    while st.budget.affords(setup.test_cost, keep):
        live = [f for f in faces if _room(setup, st, f) > 0 and step[f] >= floor[f] and step[f] > 0]
        if not live:
            break
        for f in live:
            if not st.budget.affords(setup.test_cost, keep):
                break
            d = min(step[f], _room(setup, st, f))
            ok, *_, st = try_slab(setup, st, *_slab(st, f[0], f[1], d))
            if ok:
                st = _extend(setup, st, f[0], f[1], d)
            else:
                step[f] = 0.5 * d
    return st


# --------------------------------------------------------------------------- final checks and repair


def _repair(setup: Setup, st: Search, a_lb, a_ub, a_check, max_repairs: int, n_shrink: int):
    """The grown box's final checks: cut violations out (:func:`cut_violations`) while
    more than ``min(n_shrink, 2)`` final checks stay affordable; if that does not clear
    it, bisect on the segment from the anchor box (passed its final check ``a_check``)
    to the box (at most ``n_shrink`` steps) for the largest one whose final check
    passes: (state, repairs made, the returned box's final check)."""
    keep = min(n_shrink, 2)  # checks kept for the bisection
    check = functools.partial(graded_check, setup)
    c, q, st = check(st.lb, st.ub, st)  # the reserve pays for the first check
    lb, ub, c, n_repairs, st = cut_violations(setup.robot, setup.padded, (st.lb, st.ub), (a_lb, a_ub), check, (c, q),
                                              max_cuts=max_repairs, carry=st,
                                              can_check=lambda s: s.budget.times(setup.final_cost) > keep)
    st = st._replace(lb=lb, ub=ub)
    if passes(c):
        return st, n_repairs, c
    good, bad, good_c = 0.0, 1.0, a_check
    for _ in range(n_shrink):
        if st.budget.times(setup.final_cost) < 1:
            break
        t = 0.5 * (good + bad)
        c, st = final_check(setup, st, a_lb + t * (lb - a_lb), a_ub + t * (ub - a_ub))
        if passes(c):
            good, good_c = t, c
        else:
            bad = t
        n_repairs += 1
    return st._replace(lb=a_lb + good * (lb - a_lb), ub=a_ub + good * (ub - a_ub)), n_repairs, good_c


# --------------------------------------------------------------------------- driver


def _costs(m: int, n_slab, n_pgd, final: CertifyOptions, costs):
    """(slab test work, its cost, the most a final check costs), costs in evaluation
    equivalents: a slab test evaluates ``n_slab`` samples, then (``n_pgd > 0``) one
    gradient search per family of ``n_pgd + 1`` value-and-gradients and a last value;
    a final check (certify_box's work) its samples, points and at most
    ``final.n_starts`` searches per family of ``final.n_pgd_steps + 1`` value-and-gradients,
    each start's last point evaluated twice (value, force)."""
    n_final, final_starts, final_pgd_steps = final.n_samples, final.n_starts, final.n_pgd_steps
    n_points = (2**m if final.corners else 0) + 2 * m + 1 + 2 * ALIGNED_PHI  # box_points and aligned_points
    searches = 2 * final_starts if final_pgd_steps else 0
    final_work = dict(final_samples=n_final + n_points + 2 * searches,
                      final_gradient_steps=searches * (final_pgd_steps + 1))
    test_work = dict(samples=n_slab + (2 if n_pgd else 0), gradient_steps=2 * (n_pgd + 1) if n_pgd else 0)
    if costs == CHECKS:
        final_cost = n_final + n_points + 2 * final_starts * (final_pgd_steps + 1) if n_final else 0
        return test_work, n_slab + 2 * n_pgd, final_cost
    zero = dict.fromkeys(WORK, 0)
    final_cost = sum(work_cost({**zero, **final_work}, costs).values()) if n_final else 0
    return test_work, sum(work_cost({**zero, **test_work}, costs).values()), final_cost


GROWTH_TESTS = 100  # slab tests the default budget pays for beyond the anchors and the final checks
def _tallies(setup: Setup, st: Search) -> dict:
    """GrowResult's ``counts`` and ``work``."""
    return dict(counts=st.budget.kinds_dict(), work=st.budget.work_dict())


def _no_box(setup: Setup, st: Search, m: int, a_lb=None, a_ub=None, anchor=None) -> GrowResult:
    nan = np.full((m,), np.nan)
    return GrowResult(Box(nan, nan.copy()), -np.inf, st.n_tests, st.n_pass, Status.ANCHOR_INFEASIBLE,
                      st.budget.spent, Box(nan if a_lb is None else a_lb, nan if a_ub is None else a_ub), 0,
                      anchor=anchor,
                      **_tallies(setup, st))


def _prices(robot: Robot, scenario: Scenario, anchor, o: GrowOptions, costs) -> dict:
    """What :func:`grow_box`'s work costs (evaluation equivalents) with these options:
    ``test`` one slab test, ``final`` at most one final check, ``anchors`` at most the
    anchor box (IK, candidates, hull tests, anchors, its slab test), ``need`` what a
    budget must pay for (the anchor box and ``1 + final_reserve`` final checks)."""
    m = 3 * robot.n_segments
    test_work, test_cost, final_cost = _costs(m, o.n_slab, o.n_pgd, o.final, costs)
    n_ik_starts, max_hull_tests, ik_steps, final_reserve = o.n_ik_starts, o.max_hull_tests, o.ik.n_steps, o.final_reserve
    n_t = scenario.n_targets
    # the anchors' cost: IK, its solutions and hull tests per target box, the anchor points, the anchor box
    ik = 0 if costs == CHECKS else n_ik_starts * (ik_steps + 1) * costs["ik_step"]
    anchor_cost = (n_t * (ik + n_ik_starts + max_hull_tests * test_cost) + (anchor is not None)
                   + scenario.n_target_configurations + n_t + test_cost)
    if anchor is None and not n_t and not scenario.n_target_configurations:
        anchor_cost += ANCHOR_SAMPLES + 1
    need = anchor_cost + (1 + final_reserve) * final_cost
    return dict(test=test_cost, test_work=test_work, final=final_cost, anchors=anchor_cost, ik=n_t * ik, need=need,
                default_budget=need + GROWTH_TESTS * test_cost)


def _setup(key, robot: Robot, scenario: Scenario, anchor, o: GrowOptions) -> Setup:
    """Validates :func:`grow_box`'s inputs and prices its work: the :class:`Setup`.

    Raises:
      ValueError: a bad option, or a budget that cannot pay for the anchor box and
        ``1 + final_reserve`` final checks.
    """
    costs = check_costs(o.costs)
    n_slab = positive_int("options.n_slab", o.n_slab)
    n_pgd = positive_int("options.n_pgd", o.n_pgd, 0)
    final_reserve = positive_int("options.final_reserve", o.final_reserve, 1)
    positive_int("options.n_ik_starts", o.n_ik_starts)
    positive_int("options.max_hull_tests", o.max_hull_tests, 0)
    n_check_budget = o.n_check_budget
    m = 3 * robot.n_segments
    pr = _prices(robot, scenario, anchor, o._replace(n_slab=n_slab, n_pgd=n_pgd), costs)
    anchor_cost, final_cost, need = pr["anchors"], pr["final"], pr["need"]
    if n_check_budget is None:  # the default: what the checks need and room for GROWTH_TESTS slab tests
        n_check_budget = pr["default_budget"]
    n_check_budget = positive_int("options.n_check_budget", n_check_budget)
    if n_check_budget < need:
        raise ValueError(f"options.n_check_budget: {n_check_budget} does not pay for the anchor box ({anchor_cost} "
                         f"evaluation equivalents at most, {pr['ik']} of them IK) and 1 + final_reserve = "
                         f"{1 + final_reserve} final checks of {final_cost} (n_samples + 2^(3n) corners + face "
                         f"centres + aligned points + gradient steps, costs {costs!r}): {need} in "
                         f"all; raise it or lower options.final's n_samples, n_starts or n_pgd_steps (or "
                         f"options.n_ik_starts, options.ik.n_steps)")
    if np.shape(scenario.lower) != (m,):
        raise ValueError(f"scenario: limits have {np.shape(scenario.lower)[0]} entries for a "
                         f"{robot.n_segments}-segment robot (expected {m})")
    lo, hi = (np.asarray(b, dtype=np.float64) for b in as_box((scenario.lower, scenario.upper), robot,
                                                               "scenario limits"))
    setup = Setup(
        robot=robot, scenario=scenario,
        padded=padded_for_evaluation(jax.tree.map(lambda x: jnp.asarray(x, dtype=robot.dtype), scenario)),
        key=key_data(key), lo=lo, hi=hi, n_slab=n_slab, n_pgd=n_pgd, test_work=pr["test_work"], test_cost=pr["test"],
        final=o.final, ik=o.ik, final_cost=final_cost, final_reserve=final_reserve, budget=n_check_budget,
        costs=costs,
    )
    return setup


def grow_box(
    key,
    robot: Robot,
    scenario: Scenario,
    anchor=None,
    *,
    options: GrowOptions | None = None,
) -> GrowResult:
    """A large feasible box grown from a feasible anchor, face by face (module docstring).

    The option names below are :class:`GrowOptions`' fields.

    The anchor box is the bounding box of ``anchor`` (if given), the scenario's
    target configurations and, for each target box, an IK solution reaching its centre
    (:func:`pccjax.constrained_ik` from ``n_ik_starts`` starts with ``options.ik``;
    counted with a ``costs`` dict), feasible and with the smallest hull with the other anchors
    that passes a test. With none of these, the anchor is the feasible one of
    :data:`ANCHOR_SAMPLES` uniform samples of the limits with the largest scale-free
    margin (counted; reported as ``GrowResult.anchor``). The anchor box must pass a
    test of ``n_slab`` samples.
    Then the faces grow (``schedule``). ``"rounds"`` (default): in rounds over the
    faces (in order of decreasing room to the limits), each face tries a step of its
    own size, first half its room; a passed step is kept, a failed one halves that
    face's step, until every step is below ``2^-n_bisect`` of the face's initial room
    or the budget is spent — every face grows a little before any grows a lot, which
    keeps the box from being spent on the first faces (e.g. a full phi range at a
    single dL). ``"greedy"``: each face in turn is pushed to its largest extent, the
    whole room first, then ``n_bisect`` bisection steps. Each test draws ``n_slab``
    samples in the new slab only, then runs ``n_pgd`` projected-gradient steps from
    the worst sample of each constraint family, and passes when every margin seen is
    >= 0 (actuation and clearance).

    Final checks (``options.final.n_samples > 0``): a :func:`pccjax.certify_box` of the
    box with ``options.final`` (samples, corners, face centres, aligned points and
    gradient searches); it
    passes when every evaluated point is feasible and no theta interval holds a
    singular angle (pi, 2 pi: :func:`pccjax.singular_inside`). The
    anchor box gets one before the growth (failing it gives ``ANCHOR_INFEASIBLE``); the
    growth stops while the budget still pays for ``final_reserve`` more. Then the grown
    box is checked and repaired (:func:`cut_violations`, at most ``max_repairs`` cuts,
    then at most ``n_shrink`` bisection steps towards the anchor box). Every
    evaluation — the IK, its solutions, the anchors, slab samples, gradient steps and
    final checks — counts against ``n_check_budget`` in evaluation equivalents (with
    ``costs=EVALUATION_COSTS``: a margin evaluation 1, a gradient step
    ``costs["gradient_step"]``, an IK step ``costs["ik_step"]``, the default;
    ``costs=CHECKS`` leaves the IK uncounted and counts a gradient step as one; module
    docstring), and no test or check starts that the budget cannot pay for, so
    ``n_evaluated <= n_check_budget``; when it is spent the last box that passed a
    final check is returned (at worst the anchor box). A ``FOUND`` box has passed its
    final check. :func:`grow_prices` tells what a budget must pay for.

    Args:
      key: a PRNG key.
      robot, scenario: the robot and the scenario.
      anchor: optional (3n,) feasible configuration the box must contain.
      options: :class:`GrowOptions` (default ``GrowOptions()``).

    Returns:
      :class:`GrowResult` (``n_evaluated``: the evaluation equivalents spent, by kind
      in ``counts``, the work in its units in ``work``).
    """
    o = check_grow_options(options)
    setup = _setup(key, robot, scenario, anchor, o)
    n_bisect = positive_int("options.n_bisect", o.n_bisect, 0)
    max_repairs = positive_int("options.max_repairs", o.max_repairs, 0)
    n_shrink = positive_int("options.n_shrink", o.n_shrink, 0)
    n_ik_starts, max_hull_tests, schedule = o.n_ik_starts, o.max_hull_tests, o.schedule
    m = 3 * robot.n_segments
    anchors = given_anchors(setup, anchor, m)
    st = Search(None, None, Budget(setup.budget))
    found = None
    if not anchors and not scenario.n_targets:
        found, st = sampled_anchor(setup, st)
        if found is None:
            return _no_box(setup, st, m)
        anchors = [found]
    anchors, st = ik_anchors(setup, st, anchors, n_ik_starts, max_hull_tests)
    if not anchors:
        return _no_box(setup, st, m)
    ok, a_lb, a_ub, a_check, st = anchor_hull(setup, st, anchors)
    if not ok:
        return _no_box(setup, st, m, a_lb, a_ub, found)
    st = st._replace(lb=a_lb.copy(), ub=a_ub.copy())
    faces = sorted(((i, side) for i in range(m) for side in (0, 1)), key=lambda f: -_room(setup, st, f))
    grow = _grow_greedy if schedule == "greedy" else _grow_rounds
    st = grow(setup, st, faces, n_bisect, setup.final_reserve * setup.final_cost)
    n_repairs, force = 0, float("nan")
    if setup.final.n_samples:
        st, n_repairs, c = _repair(setup, st, a_lb, a_ub, a_check, max_repairs, n_shrink)
        force = c.max_force
    d = st.ub - st.lb
    return GrowResult(Box(st.lb, st.ub), float(0.5 * d @ d), st.n_tests, st.n_pass, Status.FOUND, st.budget.spent,
                      Box(a_lb, a_ub), n_repairs, force, found, **_tallies(setup, st))


def grow_prices(robot: Robot, scenario: Scenario, anchor=None, options: GrowOptions | None = None) -> dict:
    """What :func:`grow_box` with these ``options`` (default ``GrowOptions()``) costs, in
    evaluation equivalents: ``test`` one slab test, ``final`` at most one final check,
    ``anchors`` at most the anchor box (``ik`` of it the IK), ``need`` the least
    ``n_check_budget`` it accepts and ``default_budget`` its default (``need`` plus
    :data:`GROWTH_TESTS` slab tests)."""
    o = check_grow_options(options)
    pr = _prices(robot, scenario, anchor, o, check_costs(o.costs))
    pr.pop("test_work")
    return pr
