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

The driver passes one explicit state (:class:`_Search`: the box, the counters, the
index of the next random draw and the :class:`Budget`) through named phases:
anchors (:func:`_ik_anchors`, :func:`_anchor_box`), growth (:func:`_grow_rounds` or
:func:`_grow_greedy`) and the final repair (:func:`_repair`).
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
from ._point_search import eval_points, slab_test
from ._robot import Robot
from ._sampling import draw_block, ALIGNED_PHI, key_data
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
      n_evaluated: configurations evaluated (the checks used, the budget's unit).
      anchor_lb, anchor_ub: (3n,) the starting box (hull of the anchors).
      n_repairs: shrinks made by the final check (cuts and bisection steps).
      max_force: the largest chamber force [N] needed by the points of the returned
        box's final check (NaN without final checks).
      anchor: (3n,) the configuration the search chose as its anchor when it was given
        none (no anchor, target configuration or target box): the feasible sample
        of the limits with the largest margin; None otherwise.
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


class Budget(NamedTuple):
    """Configurations a search may evaluate (``total``) and has evaluated (``spent``)."""

    total: int
    spent: int = 0

    def pay(self, cost: int) -> "Budget":
        return self._replace(spent=self.spent + int(cost))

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
    test_cost: int  # configurations one slab test evaluates
    n_final: int
    final_starts: int
    final_pgd_steps: int
    final_corners: bool
    final_cost: int  # most configurations one final check evaluates
    final_reserve: int
    budget: int  # n_check_budget (the default priced by _setup)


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


def _test(setup: _Setup, st: _Search, t_lo, t_hi):
    """One slab test of the box ``[t_lo, t_hi]``: (passed, worst margin, where,
    reached (n_t,), state)."""
    dtype = setup.robot.dtype
    k = jax.random.fold_in(setup.key, st.draws)
    w, q, rch = slab_test(setup.robot, setup.padded, k, jnp.asarray(t_lo, dtype=dtype), jnp.asarray(t_hi, dtype=dtype),
                           setup.n_slab, setup.n_pgd)
    ok = w >= 0
    st = st._replace(budget=st.budget.pay(setup.test_cost), n_tests=st.n_tests + 1, n_pass=st.n_pass + ok,
                     draws=st.draws + 1)
    return ok, w, q, rch[: setup.scenario.n_targets], st


def _passes(c) -> bool:
    """A final check passes: every evaluated point feasible and no singular angle inside."""
    return bool(c.all_feasible and not c.singular_inside)


def _final_check(setup: _Setup, st: _Search, b_lb, b_ub):
    """A small :func:`certify_box` of ``[b_lb, b_ub]``: (certificate, state)."""
    c = certify_box(jax.random.fold_in(setup.key, st.draws), setup.robot, setup.scenario, (b_lb, b_ub),
                    n_samples=setup.n_final, block_size=setup.n_final, n_starts=setup.final_starts,
                    pgd_steps=setup.final_pgd_steps, corners=setup.final_corners)
    return c, st._replace(budget=st.budget.pay(c.n_samples + c.n_points + c.n_gradient), draws=st.draws + 1)


# --------------------------------------------------------------------------- anchors


_tips_jit = jax.jit(jax.vmap(tip_position, in_axes=(None, 0)))


def _ik_candidates(robot, scenario, key, t, bases, n_starts):
    """IK solutions (inside the limits) with the tip at target box t's centre, from
    starts near the base anchors (theta nudged off 0, where the paper chart is
    singular; the straight segments bent towards the target, the best of 8
    directions phi) and random ones: (k, 3n), only those that reached it."""
    lo, hi = np.asarray(scenario.q_lower, dtype=np.float64), np.asarray(scenario.q_upper, dtype=np.float64)
    m = lo.size
    box = np.asarray(scenario.targets[t], dtype=np.float64)
    x = 0.5 * (box[0] + box[1])
    u = np.asarray(jax.random.uniform(jax.random.fold_in(key, t), (n_starts, m), dtype=jnp.float64))
    q0 = lo[None, :] + (hi - lo)[None, :] * (0.1 + 0.8 * u)  # away from theta = 0 and the limits
    nudge = np.tile([0.0, 0.05, 0.0], m // 3)
    for j, b in enumerate(bases[: n_starts // 2]):
        c = np.repeat(np.clip(b + nudge, lo, hi)[None, :], 8, axis=0)
        straight = np.abs(b[1::3]) < 1e-9
        c[:, 0::3] = np.where(straight[None, :], np.clip(np.arange(8)[:, None] * (np.pi / 4), lo[0::3], hi[0::3]),
                              c[:, 0::3])
        tips = np.asarray(_tips_jit(robot, jnp.asarray(c, dtype=robot.dtype)))
        q0[j] = c[np.argmin(np.sum((tips - x) ** 2, axis=1))]
    res = constrained_ik(robot, (lo, hi), np.repeat(x[None, :], n_starts, axis=0), q0, steps=60, tol=1e-6)
    return np.asarray(res.q, dtype=np.float64)[np.asarray(res.reached)]


def _ik_anchors(setup: _Setup, st: _Search, anchors: list, n_ik_starts: int, max_hull_tests: int):
    """For each target box, a feasible IK solution whose hull with the anchors so far
    passes a slab test (smallest hull first, at most ``max_hull_tests`` tried; every
    evaluation counted): (anchors, state)."""
    anchors = list(anchors)
    ik_key = jax.random.fold_in(setup.key, 2**31 - 1)
    for t in range(setup.scenario.n_targets):
        cands = _ik_candidates(setup.robot, setup.scenario, ik_key, t, anchors, n_ik_starts)
        if not cands.shape[0]:
            continue
        act, clear, _, _ = eval_points(setup.robot, setup.padded, cands)
        st = st._replace(budget=st.budget.pay(cands.shape[0]))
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
    st = st._replace(budget=st.budget.pay(A.shape[0]))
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


def _costs(m: int, n_slab, n_pgd, n_final, final_starts, final_pgd_steps, final_corners):
    """(slab test, final check) costs in configurations: what one slab test and at most
    what one final check evaluates (certify_box's counts)."""
    n_points = (2**m if final_corners else 0) + 2 * m + 1 + 2 * ALIGNED_PHI  # box_points and aligned_points
    final_cost = n_final + n_points + 2 * final_starts * (final_pgd_steps + 1) if n_final else 0
    return n_slab + 2 * n_pgd, final_cost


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
    key = jax.random.fold_in(setup.key, 2**31 - 2)
    dtype = setup.robot.dtype
    qs = np.asarray(draw_block(key, jnp.asarray(setup.lo, dtype=dtype), jnp.asarray(setup.hi, dtype=dtype),
                               jnp.asarray(0, dtype=jnp.uint32), block=ANCHOR_SAMPLES), dtype=np.float64)
    act, clear, _, force = eval_points(setup.robot, setup.padded, qs)
    st = st._replace(budget=st.budget.pay(ANCHOR_SAMPLES))
    feasible = np.minimum(act, clear) >= 0
    if not np.any(feasible):
        return None, st
    D, length = float(np.max(setup.robot.delta)), float(np.sum(setup.robot.rest_length))
    score = np.minimum(act / (D * force + 1e-300), clear / length)
    return qs[int(np.argmax(np.where(feasible, score, -np.inf)))], st


def _no_box(st: _Search, m: int, a_lb=None, a_ub=None, anchor=None) -> GrowResult:
    nan = np.full((m,), np.nan)
    return GrowResult(nan, nan.copy(), -np.inf, st.n_tests, st.n_pass, Status.ANCHOR_INFEASIBLE, st.budget.spent,
                      nan if a_lb is None else a_lb, nan if a_ub is None else a_ub, 0, anchor=anchor)


def _setup(key, robot: Robot, scenario: Scenario, anchor, *, n_check_budget, n_slab, n_pgd, n_final, final_reserve,
           final_starts, final_pgd_steps, n_ik_starts, max_hull_tests, final_corners) -> _Setup:
    """Validates :func:`grow_box`'s inputs and prices its work: the :class:`_Setup`.

    Raises:
      ValueError: a bad option, or a budget that cannot pay for the anchor box and
        ``1 + final_reserve`` final checks.
    """
    n_slab = positive_int("n_slab", n_slab)
    n_pgd = positive_int("n_pgd", n_pgd, 0)
    n_final = positive_int("n_final", n_final, 0)
    final_reserve = positive_int("final_reserve", final_reserve, 1)
    final_starts = positive_int("final_starts", final_starts, 0)
    final_pgd_steps = positive_int("final_pgd_steps", final_pgd_steps, 0)
    n_ik_starts = positive_int("n_ik_starts", n_ik_starts)
    m = 3 * robot.n_segments
    test_cost, final_cost = _costs(m, n_slab, n_pgd, n_final, final_starts, final_pgd_steps, final_corners)
    n_t = scenario.n_targets
    # the anchors' cost: IK candidates and hull tests per target box, the anchor points, the anchor box
    anchor_cost = (n_t * (n_ik_starts + max_hull_tests * test_cost) + (anchor is not None)
                   + scenario.n_target_configurations + n_t + test_cost)
    if anchor is None and not n_t and not scenario.n_target_configurations:
        anchor_cost += ANCHOR_SAMPLES + 1
    need = anchor_cost + (1 + final_reserve) * final_cost
    if n_check_budget is None:  # the default: what the checks need and room for GROWTH_TESTS slab tests
        n_check_budget = need + GROWTH_TESTS * test_cost
    n_check_budget = positive_int("n_check_budget", n_check_budget)
    if n_check_budget < need:
        raise ValueError(f"n_check_budget: {n_check_budget} does not pay for the anchor box ({anchor_cost} "
                         f"configurations at most) and 1 + final_reserve = {1 + final_reserve} final checks of "
                         f"{final_cost} (n_final + 2^(3n) corners + face centres + aligned points + gradient "
                         f"steps): {need} in all; "
                         f"raise it or lower n_final, final_starts or final_pgd_steps")
    if np.shape(scenario.q_lower) != (m,):
        raise ValueError(f"scenario: limits have {np.shape(scenario.q_lower)[0]} entries for a "
                         f"{robot.n_segments}-segment robot (expected {m})")
    lo, hi = (np.asarray(b, dtype=np.float64) for b in as_box((scenario.q_lower, scenario.q_upper), robot,
                                                               "scenario limits"))
    setup = _Setup(
        robot=robot, scenario=scenario,
        padded=padded_for_evaluation(jax.tree.map(lambda x: jnp.asarray(x, dtype=robot.dtype), scenario)),
        key=key_data(key), lo=lo, hi=hi, n_slab=n_slab, n_pgd=n_pgd, test_cost=test_cost, n_final=n_final,
        final_starts=final_starts, final_pgd_steps=final_pgd_steps, final_corners=final_corners,
        final_cost=final_cost, final_reserve=final_reserve, budget=n_check_budget,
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
) -> GrowResult:
    """A large feasible box grown from a feasible anchor, face by face (module docstring).

    The anchor box is the bounding box of ``anchor`` (if given), the scenario's
    target configurations and, for each target box, an IK solution reaching its centre
    (:func:`pccjax.constrained_ik` from ``n_ik_starts`` starts, the IK itself not
    counted as checks), feasible and with the smallest hull with the other anchors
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
    evaluation — IK candidates, slab tests and final checks — counts against
    ``n_check_budget``, and no test or check starts that the budget cannot pay for, so
    ``n_evaluated <= n_check_budget``; when it is spent the last box that passed a
    final check is returned (at worst the anchor box). A ``FOUND`` box has passed its
    final check.

    Args:
      key: a PRNG key.
      robot, scenario: the robot and the scenario.
      anchor: optional (3n,) feasible configuration the box must contain.
      n_check_budget: configurations the search may evaluate, final checks included
        (must pay for the anchors and ``1 + final_reserve`` final checks; a
        ``ValueError`` says how much that is). Default (None): exactly that plus
        :data:`GROWTH_TESTS` slab tests.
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

    Returns:
      :class:`GrowResult` (``n_evaluated`` counts every evaluated configuration).
    """
    if schedule not in SCHEDULES:
        raise ValueError(f"schedule: must be one of {SCHEDULES}, got {schedule!r}")
    setup = _setup(key, robot, scenario, anchor, n_check_budget=n_check_budget, n_slab=n_slab, n_pgd=n_pgd,
                   n_final=n_final, final_reserve=final_reserve, final_starts=final_starts,
                   final_pgd_steps=final_pgd_steps, n_ik_starts=n_ik_starts, max_hull_tests=max_hull_tests,
                   final_corners=final_corners)
    n_bisect = positive_int("n_bisect", n_bisect, 0)
    max_repairs = positive_int("max_repairs", max_repairs, 0)
    n_shrink = positive_int("n_shrink", n_shrink, 0)
    n_ik_starts = positive_int("n_ik_starts", n_ik_starts)
    m, n_t = 3 * robot.n_segments, scenario.n_targets
    anchors = _given_anchors(setup, anchor, m)
    st = _Search(None, None, Budget(setup.budget))
    found = None
    if not anchors and not n_t:
        found, st = _sampled_anchor(setup, st)
        if found is None:
            return _no_box(st, m)
        anchors = [found]
    anchors, st = _ik_anchors(setup, st, anchors, n_ik_starts, max_hull_tests)
    if not anchors:
        return _no_box(st, m)
    ok, a_lb, a_ub, a_check, st = _anchor_box(setup, st, anchors)
    if not ok:
        return _no_box(st, m, a_lb, a_ub, found)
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
                      a_lb, a_ub, n_repairs, force, found)
