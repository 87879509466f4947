"""The budget of a box search in evaluation equivalents: what each kind of work costs, and the Budget that counts it."""

from __future__ import annotations

from typing import NamedTuple

from pccjax._src.common.box import positive_int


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
UNCOUNTED_IK = {"gradient_step": 1, "ik_step": 0}  # CHECKS' prices where they are per unit


def check_costs(costs):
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


