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

The driver passes one explicit state (:class:`_Search`: the box, the counters, the
index of the next random draw and the :class:`Budget`) through named phases:
anchors (:func:`_ik_anchors`, :func:`_anchor_box`), growth (:func:`_grow_rounds` or
:func:`_grow_greedy`) and the final repair (:func:`_repair`).

Compile budget (issue 22): a search compiles four executables per scenario shape, the
IK (:func:`pccjax.constrained_ik`), the tips of its starts, the rows executable of
every margin evaluation (:func:`pccjax._point_search.rows_fn`: IK candidates, anchors,
slab samples, final checks, cuts; :func:`pccjax.certify_box` after it reuses it) and the
gradient search (:func:`pccjax._point_search.pgd`). Counts, sample indices and keys
are traced arguments or host values (the keys are folded on the host,
:func:`pccjax._sampling.host_fold_in`), so no phase compiles its own.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._box import as_box, positive_int
from ._certify import certify_box, singular_point
from ._kinematics import tip_position
from ._planning import constrained_ik
from ._cuts import cut_violations
from ._point_search import eval_points, sample_points, slab_test
from ._robot import Robot
from ._sampling import ALIGNED_PHI, host_fold_in, host_uniform, key_data
from ._scenario import Scenario, padded_for_evaluation
from ._status import Status

SCHEDULES = ("rounds", "greedy")


class GrowResult(NamedTuple):
    """Result of :func:`grow_box`; the fields of :class:`pccjax.BoxResult`
    (``q_lb, q_ub, objective, n_checked, n_accepted, status, n_evaluated``) plus the
    anchor box.

    Attributes:
      q_lb, q_ub: (3n,) the grown box (NaN-filled if the anchor box is infeasible).
      objective: ``1/2 ||q_ub - q_lb||^2`` (``-inf`` when no box).
      n_checked: slab tests run (candidate extensions checked).
      n_accepted: slab tests passed.
      status: :class:`pccjax.Status`, ``FOUND`` or ``ANCHOR_INFEASIBLE``.
      n_evaluated: the budget spent, in evaluation equivalents (module docstring):
        ``sum(counts.values())``.
      anchor_lb, anchor_ub: (3n,) the starting box (hull of the anchors).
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
        once, :func:`pccjax._point_search.pgd`, and the count is kept so that a budget
        gives the same box), ``"final_samples"`` (margin evaluations of the final
        checks: samples, corners, face centres, aligned points and the gradient
        searches' last points, twice) and ``"final_gradient_steps"`` (their
        value-and-gradient evaluations, counted alike).
    """

    q_lb: np.ndarray
    q_ub: np.ndarray
    objective: float
    n_checked: int
    n_accepted: int
    status: Status
    n_evaluated: int
    anchor_lb: np.ndarray
    anchor_ub: np.ndarray
    n_repairs: int
    max_force: float = float("nan")
    anchor: np.ndarray | None = None
    counts: dict | None = None
    work: dict | None = None


# evaluation equivalents (compute time relative to one margin evaluation of one
# configuration) of the work that is not a margin evaluation, measured by
# benchmarks/bench_search.py (float64, 1024 configurations per vmapped call, same
# process; 2 shared CPU cores, so the spread of repeated runs is given):
# - "gradient_step": a value-and-gradient of one family's margin as the gradient
#   search runs it (vmapped over starts with a batched family index, so both
#   families' branches run): 1.9-3.1 margin evaluations with up to two obstacles,
#   3.0-4.3 in the five-plate cubby (fig7_c);
# - "ik_step": one step of constrained_ik (tip Jacobian, 12 trial tips, the 3x3
#   solves): 3.3-6.3 (the IK does not see the obstacles, the margins do, so the ratio
#   is lowest with many obstacles).
# Charged: the typical values rounded up (the cubby's gradient steps are undercharged
# by up to a third; benchmarks/bench_search.py prints the measured ratios beside).
EVALUATION_COSTS = {"gradient_step": 3, "ik_step": 5}
# the accounting before these costs (kept as an option, ``costs="checks"``, so that a
# budget chosen for it keeps its box): the IK not counted, a slab test n_slab + 2 n_pgd, a
# final check n_samples + n_points + n_gradient (Certificate's counts); the gradient
# searches' last values and the final checks' force evaluations not counted
CHECKS = "checks"
DEFAULT_COSTS = EVALUATION_COSTS
WORK = ("ik_steps", "samples", "gradient_steps", "final_samples", "final_gradient_steps")
KINDS = ("ik", "samples", "gradient", "final")
_UNCOUNTED_IK = {"gradient_step": 1, "ik_step": 0}  # CHECKS' prices where they are per unit


def _check_costs(costs):
    """``costs`` validated: :data:`CHECKS` or a dict of positive ints with the keys of
    :data:`EVALUATION_COSTS` (None: :data:`DEFAULT_COSTS`)."""
    if costs is None:
        costs = DEFAULT_COSTS
    if isinstance(costs, str) and costs == CHECKS:
        return CHECKS
    if not isinstance(costs, dict) or set(costs) != set(EVALUATION_COSTS):
        raise ValueError(f"costs: expected {CHECKS!r} or a dict with the keys {sorted(EVALUATION_COSTS)}, "
                         f"got {costs!r}")
    return {k: positive_int(f"costs[{k!r}]", v) for k, v in costs.items()}


def work_cost(work: dict, costs: dict) -> dict:
    """The cost by kind (:data:`KINDS`, evaluation equivalents) of work by unit
    (:data:`WORK`) at ``costs`` (:data:`EVALUATION_COSTS`' keys)."""
    g = costs["gradient_step"]
    return {"ik": work["ik_steps"] * costs["ik_step"], "samples": work["samples"],
            "gradient": work["gradient_steps"] * g,
            "final": work["final_samples"] + work["final_gradient_steps"] * g}


class Budget(NamedTuple):
    """Evaluation equivalents a search may spend (``total``) and has spent
    (``spent``); what it was spent on (``kinds``: :data:`KINDS` order) and the work done
    in its units (``work``: :data:`WORK` order)."""

    total: int
    spent: int = 0
    kinds: tuple = (0,) * len(KINDS)
    work: tuple = (0,) * len(WORK)

    def pay(self, cost: int = 0, *, kinds: dict | None = None, **work: int) -> "Budget":
        """The budget with ``cost`` (or the ``kinds`` dict's costs by :data:`KINDS`
        name; a plain ``cost`` is a ``"samples"`` one) more spent, and ``work``
        (units by :data:`WORK` name) done."""
        kinds = {"samples": int(cost)} if kinds is None else kinds
        for names, given in ((KINDS, kinds), (WORK, work)):
            unknown = set(given) - set(names)
            if unknown:
                raise ValueError(f"Budget.pay: unknown {sorted(unknown)}")
        spent = tuple(c + int(kinds.get(k, 0)) for k, c in zip(KINDS, self.kinds))
        done = tuple(w + int(work.get(k, 0)) for k, w in zip(WORK, self.work))
        return self._replace(spent=self.spent + sum(int(v) for v in kinds.values()), kinds=spent, work=done)

    def kinds_dict(self) -> dict:
        return dict(zip(KINDS, (int(c) for c in self.kinds)))

    def work_dict(self) -> dict:
        return dict(zip(WORK, (int(w) for w in self.work)))

    def affords(self, cost: int, keep: int = 0) -> bool:
        """Whether ``cost`` more leaves at least ``keep`` of the total unspent."""
        return self.spent + cost <= self.total - keep

    def times(self, cost: int) -> int:
        """How many evaluations of ``cost`` the rest of the budget pays for."""
        return (self.total - self.spent) // cost


# --------------------------------------------------------------------------- state


class _Setup(NamedTuple):
    """The validated inputs and costs every phase reads."""

    robot: Robot
    scenario: Scenario  # as given (certify_box pads it itself)
    padded: Scenario  # padded, in the robot's dtype
    key: jax.Array
    lo: np.ndarray  # (3n,) the limits, float64
    hi: np.ndarray
    n_slab: int
    n_pgd: int
    test_work: dict  # the work of one slab test (WORK units)
    test_cost: int  # its cost in evaluation equivalents
    n_final: int
    final_starts: int
    final_pgd_steps: int
    final_corners: bool
    final_cost: int  # the most one final check costs (evaluation equivalents)
    final_reserve: int
    budget: int  # n_check_budget (the default priced by _setup)
    costs: dict | str  # CHECKS, EVALUATION_COSTS or the caller's
    ik_steps: int


class _Search(NamedTuple):
    """The search's state: the box so far, counters, the index of the next random draw
    (``fold_in(key, draws)``: slab tests and final checks in the order they run), and
    the budget."""

    lb: np.ndarray | None
    ub: np.ndarray | None
    budget: Budget
    n_tests: int = 0
    n_pass: int = 0
    draws: int = 0


def _charge(setup: _Setup, st: _Search, checks: dict | None = None, **work) -> _Search:
    """The state with ``work`` (:data:`WORK` units) paid for at ``setup.costs``
    (:data:`CHECKS`: ``checks``, costs by kind, where that accounting does not price
    the work per unit)."""
    full = {k: work.get(k, 0) for k in WORK}
    if setup.costs == CHECKS:
        kinds = work_cost(full, _UNCOUNTED_IK) if checks is None else checks
    else:
        kinds = work_cost(full, setup.costs)
    return st._replace(budget=st.budget.pay(kinds=kinds, **work))


def _test(setup: _Setup, st: _Search, t_lo, t_hi):
    """One slab test of the box ``[t_lo, t_hi]``: (passed, worst margin, where,
    reached (n_t,), state)."""
    dtype = np.dtype(jax.dtypes.canonicalize_dtype(setup.robot.dtype))
    k = host_fold_in(setup.key, st.draws)
    w, q, rch = slab_test(setup.robot, setup.padded, k, np.asarray(t_lo, dtype=dtype), np.asarray(t_hi, dtype=dtype),
                           setup.n_slab, setup.n_pgd)
    ok = w >= 0
    st = _charge(setup, st, checks=dict(samples=setup.n_slab, gradient=2 * setup.n_pgd), **setup.test_work)
    st = st._replace(n_tests=st.n_tests + 1, n_pass=st.n_pass + ok, draws=st.draws + 1)
    return ok, w, q, rch[: setup.scenario.n_targets], st


def _passes(c) -> bool:
    """A final check passes: every evaluated point feasible and no singular angle inside."""
    return bool(c.all_feasible and not c.singular_inside)


def _final_check(setup: _Setup, st: _Search, b_lb, b_ub):
    """A small :func:`certify_box` of ``[b_lb, b_ub]``: (certificate, state)."""
    c = certify_box(host_fold_in(setup.key, st.draws), setup.robot, setup.scenario, (b_lb, b_ub),
                    n_samples=setup.n_final, block_size=setup.n_final, n_starts=setup.final_starts,
                    pgd_steps=setup.final_pgd_steps, corners=setup.final_corners)
    starts = c.n_gradient // (setup.final_pgd_steps + 1)  # certify_box counts steps + 1 per start
    # the gradient search's value-and-gradients; its last points' values and their
    # forces (certify_box evaluates both) beside the samples and the points
    st = _charge(setup, st, checks=dict(final=c.n_samples + c.n_points + c.n_gradient),
                 final_samples=c.n_samples + c.n_points + 2 * starts, final_gradient_steps=c.n_gradient)
    return c, st._replace(draws=st.draws + 1)


# --------------------------------------------------------------------------- anchors


_tips_jit = jax.jit(jax.vmap(tip_position, in_axes=(None, 0)))


def _ik_candidates(robot, scenario, key, t, bases, n_starts, steps: int):
    """IK solutions (inside the limits) with the tip at target box t's centre, from
    starts near the base anchors (theta nudged off 0, where the paper chart is
    singular; the straight segments bent towards the target, the best of 8
    directions phi) and random ones: (k, 3n), only those that reached it."""
    lo, hi = np.asarray(scenario.q_lower, dtype=np.float64), np.asarray(scenario.q_upper, dtype=np.float64)
    m = lo.size
    box = np.asarray(scenario.targets, dtype=np.float64)[t]
    x = 0.5 * (box[0] + box[1])
    # jax.random.uniform(fold_in(key, t), ...) in JAX's default float (float64 with x64,
    # float32 without: no truncation warning), drawn on the host
    default = np.dtype(jnp.result_type(float))
    u = np.asarray(host_uniform(host_fold_in(key, t), (n_starts, m), default), dtype=np.float64)
    q0 = lo[None, :] + (hi - lo)[None, :] * (0.1 + 0.8 * u)  # away from theta = 0 and the limits
    nudge = np.tile([0.0, 0.05, 0.0], m // 3)
    for j, b in enumerate(bases[: n_starts // 2]):
        c = np.repeat(np.clip(b + nudge, lo, hi)[None, :], 8, axis=0)
        straight = np.abs(b[1::3]) < 1e-9
        c[:, 0::3] = np.where(straight[None, :], np.clip(np.arange(8)[:, None] * (np.pi / 4), lo[0::3], hi[0::3]),
                              c[:, 0::3])
        tips = np.asarray(_tips_jit(robot, jnp.asarray(c, dtype=robot.dtype)))
        q0[j] = c[np.argmin(np.sum((tips - x) ** 2, axis=1))]
    # device arrays in JAX's default float: constrained_ik takes them as they are (NumPy
    # ones it would stage into an executable each)
    x_ref, q0 = (jax.device_put(np.asarray(a, dtype=default)) for a in (np.repeat(x[None, :], n_starts, axis=0), q0))
    res = constrained_ik(robot, (lo, hi), x_ref, q0, steps=steps, tol=1e-6)
    return np.asarray(res.q, dtype=np.float64)[np.asarray(res.reached)]


def _ik_anchors(setup: _Setup, st: _Search, anchors: list, n_ik_starts: int, max_hull_tests: int):
    """For each target box, a feasible IK solution whose hull with the anchors so far
    passes a slab test (smallest hull first, at most ``max_hull_tests`` tried; every
    evaluation counted, the IK's ``n_ik_starts * (ik_steps + 1)`` steps included):
    (anchors, state)."""
    anchors = list(anchors)
    ik_key = host_fold_in(setup.key, 2**31 - 1)
    for t in range(setup.scenario.n_targets):
        cands = _ik_candidates(setup.robot, setup.scenario, ik_key, t, anchors, n_ik_starts, setup.ik_steps)
        st = _charge(setup, st, ik_steps=n_ik_starts * (setup.ik_steps + 1))
        if not cands.shape[0]:
            continue
        act, clear, _, _ = eval_points(setup.robot, setup.padded, cands)
        st = _charge(setup, st, samples=cands.shape[0])
        cands = cands[np.minimum(act, clear) >= 0]
        base = np.stack(anchors) if anchors else cands[:1]
        size = [np.sum((np.maximum(base.max(0), q) - np.minimum(base.min(0), q)) ** 2) for q in cands]
        for i in np.argsort(size)[:max_hull_tests]:
            H = np.concatenate([base, cands[i][None, :]])
            ok, *_, st = _test(setup, st, H.min(axis=0), H.max(axis=0))
            if ok:
                anchors.append(cands[i])
                break
    return anchors, st


def _anchor_box(setup: _Setup, st: _Search, anchors: list):
    """The anchors' hull, checked: the anchors themselves, a slab test of the hull and
    (with final checks) its final check: (passed, a_lb, a_ub, state)."""
    A = np.stack(anchors)
    a_lb, a_ub = np.clip(A.min(axis=0), setup.lo, setup.hi), np.clip(A.max(axis=0), setup.lo, setup.hi)
    act, clear, rch, _ = eval_points(setup.robot, setup.padded, A)
    st = _charge(setup, st, samples=A.shape[0])
    anchors_ok = bool(np.all(np.minimum(act, clear) >= 0))
    reached = rch[:, : setup.scenario.n_targets].any(axis=0)
    ok_box, _, _, rch_box, st = _test(setup, st, a_lb, a_ub)
    ok = anchors_ok and ok_box and np.all(reached | rch_box)
    c = None
    if ok and setup.n_final:
        c, st = _final_check(setup, st, a_lb, a_ub)
        ok = _passes(c)
    return bool(ok), a_lb, a_ub, c, st


# --------------------------------------------------------------------------- growth


def _room(setup: _Setup, st: _Search, face) -> float:
    i, side = face
    return (st.lb[i] - setup.lo[i]) if side == 0 else (setup.hi[i] - st.ub[i])


def _slab(st: _Search, i: int, side: int, d: float):
    """The slab of depth ``d`` beyond face ``(i, side)`` of the current box."""
    s_lo, s_hi = st.lb.copy(), st.ub.copy()
    if side == 0:
        s_lo[i], s_hi[i] = st.lb[i] - d, st.lb[i]
    else:
        s_lo[i], s_hi[i] = st.ub[i], st.ub[i] + d
    return s_lo, s_hi


def _extend(setup: _Setup, st: _Search, i: int, side: int, d: float) -> _Search:
    """The state with face ``(i, side)`` moved out by ``d`` (within the limits)."""
    lb, ub = st.lb.copy(), st.ub.copy()
    if side == 0:
        lb[i] = max(setup.lo[i], lb[i] - d)
    else:
        ub[i] = min(setup.hi[i], ub[i] + d)
    return st._replace(lb=lb, ub=ub)


def _grow_greedy(setup: _Setup, st: _Search, faces, n_bisect: int, keep: int) -> _Search:
    """Each face in turn pushed to its largest extent: the whole room first, then
    ``n_bisect`` bisection steps, while the budget (less ``keep``) pays for a test."""
    for i, side in faces:
        r = _room(setup, st, (i, side))
        if r <= 0:
            continue
        if not st.budget.affords(setup.test_cost, keep):
            break
        good, bad = 0.0, r
        ok, *_, st = _test(setup, st, *_slab(st, i, side, r))
        if ok:
            good = r
        else:
            for _ in range(n_bisect):
                if not st.budget.affords(setup.test_cost, keep):
                    break
                mid = 0.5 * (good + bad)
                ok, *_, st = _test(setup, st, *_slab(st, i, side, mid))
                if ok:
                    good = mid
                else:
                    bad = mid
        if good > 0:
            st = _extend(setup, st, i, side, good)
    return st


def _grow_rounds(setup: _Setup, st: _Search, faces, n_bisect: int, keep: int) -> _Search:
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
            ok, *_, st = _test(setup, st, *_slab(st, f[0], f[1], d))
            if ok:
                st = _extend(setup, st, f[0], f[1], d)
            else:
                step[f] = 0.5 * d
    return st


# --------------------------------------------------------------------------- final checks and repair


def _graded_check(setup: _Setup, b_lb, b_ub, st: _Search):
    """:func:`_final_check` in :func:`cut_violations`' form."""
    c, st = _final_check(setup, st, b_lb, b_ub)
    if _passes(c):
        return c, None, st
    return c, c.violating_q if not c.all_feasible else singular_point(setup.robot, (b_lb, b_ub)), st


def _repair(setup: _Setup, st: _Search, a_lb, a_ub, a_check, max_repairs: int, n_shrink: int):
    """The grown box's final checks: cut violations out (:func:`cut_violations`) while
    more than ``min(n_shrink, 2)`` final checks stay affordable; if that does not clear
    it, bisect on the segment from the anchor box (passed its final check ``a_check``)
    to the box (at most ``n_shrink`` steps) for the largest one whose final check
    passes: (state, repairs made, the returned box's final check)."""
    keep = min(n_shrink, 2)  # checks kept for the bisection
    check = functools.partial(_graded_check, setup)
    c, q, st = check(st.lb, st.ub, st)  # the reserve pays for the first check
    lb, ub, c, n_repairs, st = cut_violations(setup.robot, setup.padded, (st.lb, st.ub), (a_lb, a_ub), check, (c, q),
                                              max_cuts=max_repairs, carry=st,
                                              can_check=lambda s: s.budget.times(setup.final_cost) > keep)
    st = st._replace(lb=lb, ub=ub)
    if _passes(c):
        return st, n_repairs, c
    good, bad, good_c = 0.0, 1.0, a_check
    for _ in range(n_shrink):
        if st.budget.times(setup.final_cost) < 1:
            break
        t = 0.5 * (good + bad)
        c, st = _final_check(setup, st, a_lb + t * (lb - a_lb), a_ub + t * (ub - a_ub))
        if _passes(c):
            good, good_c = t, c
        else:
            bad = t
        n_repairs += 1
    return st._replace(lb=a_lb + good * (lb - a_lb), ub=a_ub + good * (ub - a_ub)), n_repairs, good_c


# --------------------------------------------------------------------------- driver


def _costs(m: int, n_slab, n_pgd, n_final, final_starts, final_pgd_steps, final_corners, costs):
    """(slab test work, its cost, the most a final check costs), costs in evaluation
    equivalents: a slab test evaluates ``n_slab`` samples, then (``n_pgd > 0``) one
    gradient search per family of ``n_pgd + 1`` value-and-gradients and a last value;
    a final check (certify_box's work) its samples, points and at most
    ``final_starts`` searches per family of ``final_pgd_steps + 1`` value-and-gradients,
    each start's last point evaluated twice (value, force)."""
    n_points = (2**m if final_corners else 0) + 2 * m + 1 + 2 * ALIGNED_PHI  # box_points and aligned_points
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


def _given_anchors(setup: _Setup, anchor, m: int) -> list:
    """The given anchor (validated) and the scenario's target configurations."""
    anchors = []
    if anchor is not None:
        a = np.asarray(anchor, dtype=np.float64)
        if a.shape != (m,) or not np.all(np.isfinite(a)):
            raise ValueError(f"anchor: expected a finite (3n,) = ({m},) configuration, got shape {a.shape}")
        if np.any(a < setup.lo) or np.any(a > setup.hi):
            raise ValueError("anchor: must lie inside the scenario's limits")
        anchors.append(a)
    return anchors + list(np.asarray(setup.scenario.target_configurations, dtype=np.float64))


GROWTH_TESTS = 100  # slab tests the default budget pays for beyond the anchors and the final checks
ANCHOR_SAMPLES = 1024  # uniform samples of the limits searched for an anchor when none is given


def _sampled_anchor(setup: _Setup, st: _Search):
    """The feasible one of :data:`ANCHOR_SAMPLES` uniform samples of the limits with the
    largest scale-free margin, every sample counted: (anchor (3n,) or None, state).

    The margin is the smaller of the actuation margin relative to ``Delta`` times the
    force it needs (at most 4; the raw margin in N m grows without bound towards
    theta = pi and would pick a near-singular pose) and the clearance relative to the
    robot's length."""
    key = host_fold_in(setup.key, 2**31 - 2)
    qs, act, clear, _, force = sample_points(setup.robot, setup.padded, key, setup.lo, setup.hi, ANCHOR_SAMPLES)
    qs = np.asarray(qs, dtype=np.float64)
    st = _charge(setup, st, samples=ANCHOR_SAMPLES)
    feasible = np.minimum(act, clear) >= 0
    if not np.any(feasible):
        return None, st
    D, length = float(np.max(setup.robot.delta)), float(np.sum(setup.robot.rest_length))
    score = np.minimum(act / (D * force + 1e-300), clear / length)
    return qs[int(np.argmax(np.where(feasible, score, -np.inf)))], st


def _tallies(setup: _Setup, st: _Search) -> dict:
    """GrowResult's ``counts`` and ``work``."""
    return dict(counts=st.budget.kinds_dict(), work=st.budget.work_dict())


def _no_box(setup: _Setup, st: _Search, m: int, a_lb=None, a_ub=None, anchor=None) -> GrowResult:
    nan = np.full((m,), np.nan)
    return GrowResult(nan, nan.copy(), -np.inf, st.n_tests, st.n_pass, Status.ANCHOR_INFEASIBLE, st.budget.spent,
                      nan if a_lb is None else a_lb, nan if a_ub is None else a_ub, 0, anchor=anchor,
                      **_tallies(setup, st))


def _prices(robot: Robot, scenario: Scenario, anchor, *, n_slab, n_pgd, n_final, final_reserve, final_starts,
            final_pgd_steps, n_ik_starts, max_hull_tests, final_corners, costs, ik_steps) -> dict:
    """What :func:`grow_box`'s work costs (evaluation equivalents) with these options:
    ``test`` one slab test, ``final`` at most one final check, ``anchors`` at most the
    anchor box (IK, candidates, hull tests, anchors, its slab test), ``need`` what a
    budget must pay for (the anchor box and ``1 + final_reserve`` final checks)."""
    m = 3 * robot.n_segments
    test_work, test_cost, final_cost = _costs(m, n_slab, n_pgd, n_final, final_starts, final_pgd_steps,
                                              final_corners, costs)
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


def _setup(key, robot: Robot, scenario: Scenario, anchor, *, n_check_budget, n_slab, n_pgd, n_final, final_reserve,
           final_starts, final_pgd_steps, n_ik_starts, max_hull_tests, final_corners, costs=None,
           ik_steps=60) -> _Setup:
    """Validates :func:`grow_box`'s inputs and prices its work: the :class:`_Setup`.

    Raises:
      ValueError: a bad option, or a budget that cannot pay for the anchor box and
        ``1 + final_reserve`` final checks.
    """
    costs = _check_costs(costs)
    ik_steps = positive_int("ik_steps", ik_steps)
    n_slab = positive_int("n_slab", n_slab)
    n_pgd = positive_int("n_pgd", n_pgd, 0)
    n_final = positive_int("n_final", n_final, 0)
    final_reserve = positive_int("final_reserve", final_reserve, 1)
    final_starts = positive_int("final_starts", final_starts, 0)
    final_pgd_steps = positive_int("final_pgd_steps", final_pgd_steps, 0)
    n_ik_starts = positive_int("n_ik_starts", n_ik_starts)
    m = 3 * robot.n_segments
    pr = _prices(robot, scenario, anchor, n_slab=n_slab, n_pgd=n_pgd, n_final=n_final, final_reserve=final_reserve,
                 final_starts=final_starts, final_pgd_steps=final_pgd_steps, n_ik_starts=n_ik_starts,
                 max_hull_tests=max_hull_tests, final_corners=final_corners, costs=costs, ik_steps=ik_steps)
    anchor_cost, final_cost, need = pr["anchors"], pr["final"], pr["need"]
    if n_check_budget is None:  # the default: what the checks need and room for GROWTH_TESTS slab tests
        n_check_budget = pr["default_budget"]
    n_check_budget = positive_int("n_check_budget", n_check_budget)
    if n_check_budget < need:
        raise ValueError(f"n_check_budget: {n_check_budget} does not pay for the anchor box ({anchor_cost} "
                         f"evaluation equivalents at most, {pr['ik']} of them IK) and 1 + final_reserve = "
                         f"{1 + final_reserve} final checks of {final_cost} (n_final + 2^(3n) corners + face "
                         f"centres + aligned points + gradient steps, costs {costs!r}): {need} in "
                         f"all; raise it or lower n_final, final_starts or final_pgd_steps (or n_ik_starts, "
                         f"ik_steps)")
    if np.shape(scenario.q_lower) != (m,):
        raise ValueError(f"scenario: limits have {np.shape(scenario.q_lower)[0]} entries for a "
                         f"{robot.n_segments}-segment robot (expected {m})")
    lo, hi = (np.asarray(b, dtype=np.float64) for b in as_box((scenario.q_lower, scenario.q_upper), robot,
                                                               "scenario limits"))
    setup = _Setup(
        robot=robot, scenario=scenario,
        padded=padded_for_evaluation(jax.tree.map(lambda x: jnp.asarray(x, dtype=robot.dtype), scenario)),
        key=key_data(key), lo=lo, hi=hi, n_slab=n_slab, n_pgd=n_pgd, test_work=pr["test_work"], test_cost=pr["test"],
        n_final=n_final, final_starts=final_starts, final_pgd_steps=final_pgd_steps, final_corners=final_corners,
        final_cost=final_cost, final_reserve=final_reserve, budget=n_check_budget, costs=costs, ik_steps=ik_steps,
    )
    return setup


def grow_box(
    key,
    robot: Robot,
    scenario: Scenario,
    anchor=None,
    *,
    n_check_budget: int | None = None,
    n_slab: int = 64,
    n_pgd: int = 24,
    n_bisect: int = 6,
    n_final: int = 2048,
    final_starts: int = 8,
    final_pgd_steps: int = 100,
    schedule: str = "rounds",
    max_repairs: int = 8,
    n_shrink: int = 4,
    final_reserve: int = 4,
    n_ik_starts: int = 16,
    max_hull_tests: int = 4,
    final_corners: bool = True,
    ik_steps: int = 60,
    costs: dict | None = None,
) -> GrowResult:
    """A large feasible box grown from a feasible anchor, face by face (module docstring).

    The anchor box is the bounding box of ``anchor`` (if given), the scenario's
    target configurations and, for each target box, an IK solution reaching its centre
    (:func:`pccjax.constrained_ik` from ``n_ik_starts`` starts of ``ik_steps`` steps;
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

    Final checks (``n_final > 0``): a :func:`pccjax.certify_box` of the box with
    ``n_final`` samples, its corners, face centres and aligned points, and
    ``final_starts`` gradient searches per family of ``final_pgd_steps`` steps; it
    passes when every evaluated point is feasible and no theta interval holds a
    singular angle (pi, 2 pi: :func:`pccjax.singular_inside`). The
    anchor box gets one before the growth (failing it gives ``ANCHOR_INFEASIBLE``); the
    growth stops while the budget still pays for ``final_reserve`` more. Then the grown
    box is checked and repaired (:func:`cut_violations`, at most ``max_repairs`` cuts,
    then at most ``n_shrink`` bisection steps towards the anchor box). Every
    evaluation — the IK, its solutions, the anchors, slab samples, gradient steps and
    final checks — counts against ``n_check_budget`` in evaluation equivalents (with
    ``costs=EVALUATION_COSTS``: a margin evaluation 1, a gradient step
    ``costs["gradient_step"]``, an IK step ``costs["ik_step"]``; the default
    :data:`CHECKS` leaves the IK uncounted and counts a gradient step as one; module
    docstring), and no test or check starts that the budget cannot pay for, so
    ``n_evaluated <= n_check_budget``; when it is spent the last box that passed a
    final check is returned (at worst the anchor box). A ``FOUND`` box has passed its
    final check. :func:`grow_prices` tells what a budget must pay for.

    Args:
      key: a PRNG key.
      robot, scenario: the robot and the scenario.
      anchor: optional (3n,) feasible configuration the box must contain.
      n_check_budget: evaluation equivalents the search may spend, IK and final
        checks included (must pay for the anchors and ``1 + final_reserve`` final
        checks; a ``ValueError`` says how much that is). Default (None): exactly that
        plus :data:`GROWTH_TESTS` slab tests.
      n_slab: samples per slab test (static shape).
      n_pgd: gradient steps per family after each slab test's samples.
      n_bisect: bisection steps per face (``"greedy"``); the smallest step is
        ``2^-n_bisect`` of the face's room (``"rounds"``).
      n_final: samples of each final check of the whole box (0 to skip the final
        checks: the box then only passed its slab tests).
      final_starts, final_pgd_steps: the final checks' gradient search.
      schedule: ``"rounds"`` or ``"greedy"`` (above).
      max_repairs: most cuts made by the final check (before the bisection towards the anchor box).
      n_shrink: bisection steps towards the anchor box when the cuts did not clear it.
      final_reserve: final checks of the grown box the growth leaves budget for.
      n_ik_starts: IK starts per target box.
      max_hull_tests: feasible IK solutions tried per target box (smallest hull with
        the other anchors first; the first whose hull passes a test is kept).
      final_corners: whether the final checks evaluate the ``2^(3n)`` corners
        (:func:`pccjax.certify_box`'s ``corners``; ``False`` for budgets that cannot
        pay for them: 512 configurations per check for three segments).
      ik_steps: steps of each IK start.
      costs: the accounting: the evaluation equivalents of a gradient step and an IK
        step, a dict with the keys of :data:`EVALUATION_COSTS` (positive ints; default
        :data:`DEFAULT_COSTS` = :data:`EVALUATION_COSTS`, the measured ratios), or
        :data:`CHECKS` (the earlier accounting).

    Returns:
      :class:`GrowResult` (``n_evaluated``: the evaluation equivalents spent, by kind
      in ``counts``, the work in its units in ``work``).
    """
    if schedule not in SCHEDULES:
        raise ValueError(f"schedule: must be one of {SCHEDULES}, got {schedule!r}")
    setup = _setup(key, robot, scenario, anchor, n_check_budget=n_check_budget, n_slab=n_slab, n_pgd=n_pgd,
                   n_final=n_final, final_reserve=final_reserve, final_starts=final_starts,
                   final_pgd_steps=final_pgd_steps, n_ik_starts=n_ik_starts, max_hull_tests=max_hull_tests,
                   final_corners=final_corners, costs=costs, ik_steps=ik_steps)
    n_bisect = positive_int("n_bisect", n_bisect, 0)
    max_repairs = positive_int("max_repairs", max_repairs, 0)
    n_shrink = positive_int("n_shrink", n_shrink, 0)
    n_ik_starts = positive_int("n_ik_starts", n_ik_starts)
    m = 3 * robot.n_segments
    anchors = _given_anchors(setup, anchor, m)
    st = _Search(None, None, Budget(setup.budget))
    found = None
    if not anchors and not scenario.n_targets:
        found, st = _sampled_anchor(setup, st)
        if found is None:
            return _no_box(setup, st, m)
        anchors = [found]
    anchors, st = _ik_anchors(setup, st, anchors, n_ik_starts, max_hull_tests)
    if not anchors:
        return _no_box(setup, st, m)
    ok, a_lb, a_ub, a_check, st = _anchor_box(setup, st, anchors)
    if not ok:
        return _no_box(setup, st, m, a_lb, a_ub, found)
    st = st._replace(lb=a_lb.copy(), ub=a_ub.copy())
    faces = sorted(((i, side) for i in range(m) for side in (0, 1)), key=lambda f: -_room(setup, st, f))
    grow = _grow_greedy if schedule == "greedy" else _grow_rounds
    st = grow(setup, st, faces, n_bisect, setup.final_reserve * setup.final_cost)
    n_repairs, force = 0, float("nan")
    if setup.n_final:
        st, n_repairs, c = _repair(setup, st, a_lb, a_ub, a_check, max_repairs, n_shrink)
        force = c.max_force
    d = st.ub - st.lb
    return GrowResult(st.lb, st.ub, float(0.5 * d @ d), st.n_tests, st.n_pass, Status.FOUND, st.budget.spent,
                      a_lb, a_ub, n_repairs, force, found, **_tallies(setup, st))


def grow_prices(robot: Robot, scenario: Scenario, anchor=None, **options) -> dict:
    """What :func:`grow_box` with these keyword ``options`` (its defaults otherwise)
    costs, in evaluation equivalents: ``test`` one slab test, ``final`` at most one
    final check, ``anchors`` at most the anchor box (``ik`` of it the IK), ``need`` the
    least ``n_check_budget`` it accepts and ``default_budget`` its default (``need``
    plus :data:`GROWTH_TESTS` slab tests)."""
    import inspect

    params = inspect.signature(grow_box).parameters
    opts = {k: v.default for k, v in params.items() if v.kind is inspect.Parameter.KEYWORD_ONLY}
    unknown = set(options) - set(opts)
    if unknown:
        raise TypeError(f"grow_prices: unknown options {sorted(unknown)}")
    opts.update(options)
    keys = ("n_slab", "n_pgd", "n_final", "final_reserve", "final_starts", "final_pgd_steps", "n_ik_starts",
            "max_hull_tests", "final_corners", "ik_steps")
    pr = _prices(robot, scenario, anchor, costs=_check_costs(opts["costs"]), **{k: opts[k] for k in keys})
    pr.pop("test_work")
    return pr
