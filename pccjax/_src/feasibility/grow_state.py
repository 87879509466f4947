"""The state a box growth passes through its phases (Setup, Search), and the tests it pays for: slab tests and final checks."""

from __future__ import annotations

from typing import NamedTuple

import jax
import numpy as np

from pccjax._src.feasibility.certify import CertifyOptions, certify_box, singular_point
from pccjax._src.planning.ik import IKOptions
from pccjax._src.feasibility.point_search import slab_test
from pccjax._src.model.robot import Robot
from pccjax._src.feasibility.sampling import host_fold_in
from pccjax._src.feasibility.scenario import Scenario
from pccjax._src.feasibility.budget import Budget, CHECKS, UNCOUNTED_IK, WORK, work_cost


class Setup(NamedTuple):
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
    final_cost: int  # the most one final check costs (evaluation equivalents)
    final_reserve: int
    budget: int  # n_check_budget (the default priced by _setup)
    costs: dict | str  # CHECKS, EVALUATION_COSTS or the caller's
    final: CertifyOptions  # the final checks (n_samples 0: none)
    ik: IKOptions  # the anchors' IK


class Search(NamedTuple):
    """The search's state: the box so far, counters, the index of the next random draw
    (``fold_in(key, draws)``: slab tests and final checks in the order they run), and
    the budget."""

    lb: np.ndarray | None
    ub: np.ndarray | None
    budget: Budget
    n_tests: int = 0
    n_pass: int = 0
    draws: int = 0


def charge(setup: Setup, st: Search, checks: dict | None = None, **work) -> Search:
    """The state with ``work`` (:data:`WORK` units) paid for at ``setup.costs``
    (:data:`CHECKS`: ``checks``, costs by kind, where that accounting does not price
    the work per unit)."""
    full = {k: work.get(k, 0) for k in WORK}
    if setup.costs == CHECKS:
        kinds = work_cost(full, UNCOUNTED_IK) if checks is None else checks
    else:
        kinds = work_cost(full, setup.costs)
    return st._replace(budget=st.budget.pay(kinds=kinds, **work))


def try_slab(setup: Setup, st: Search, t_lo, t_hi):
    """One slab test of the box ``[t_lo, t_hi]``: (passed, worst margin, where,
    reached (n_t,), state)."""
    dtype = np.dtype(jax.dtypes.canonicalize_dtype(setup.robot.dtype))
    k = host_fold_in(setup.key, st.draws)
    w, q, rch = slab_test(setup.robot, setup.padded, k, np.asarray(t_lo, dtype=dtype), np.asarray(t_hi, dtype=dtype),
                           setup.n_slab, setup.n_pgd)
    ok = w >= 0
    st = charge(setup, st, checks=dict(samples=setup.n_slab, gradient=2 * setup.n_pgd), **setup.test_work)
    st = st._replace(n_tests=st.n_tests + 1, n_pass=st.n_pass + ok, draws=st.draws + 1)
    return ok, w, q, rch[: setup.scenario.n_targets], st


def passes(c) -> bool:
    """A final check passes: every evaluated point feasible and no singular angle inside."""
    return bool(c.all_feasible and not c.singular_inside)


def final_check(setup: Setup, st: Search, b_lb, b_ub):
    """A small :func:`certify_box` of ``[b_lb, b_ub]``: (certificate, state)."""
    c = certify_box(host_fold_in(setup.key, st.draws), setup.robot, setup.scenario, (b_lb, b_ub),
                    options=setup.final._replace(block_size=max(setup.final.n_samples, 1)))
    starts = c.n_gradient // (setup.final.n_pgd_steps + 1)  # certify_box counts steps + 1 per start
    # the gradient search's value-and-gradients; its last points' values and their
    # forces (certify_box evaluates both) beside the samples and the points
    st = charge(setup, st, checks=dict(final=c.n_samples + c.n_points + c.n_gradient),
                 final_samples=c.n_samples + c.n_points + 2 * starts, final_gradient_steps=c.n_gradient)
    return c, st._replace(draws=st.draws + 1)


# --------------------------------------------------------------------------- anchors


def graded_check(setup: Setup, b_lb, b_ub, st: Search):
    """:func:`final_check` in :func:`cut_violations`' form."""
    c, st = final_check(setup, st, b_lb, b_ub)
    if passes(c):
        return c, None, st
    return c, c.violating_q if not c.all_feasible else singular_point(setup.robot, (b_lb, b_ub)), st


