"""The settings of a box growth (:func:`pccjax.grow_box`): its budget, slab tests,
schedule and repairs, with the certification of its final checks and the IK of its
anchors as the options types of those functions."""

from __future__ import annotations

from typing import NamedTuple

from pccjax._src.feasibility.certify import CertifyOptions, check_certify_options
from pccjax._src.planning.ik import IKOptions, check_ik_options
from pccjax._src.common.options import options_or_default

SCHEDULES = ("rounds", "greedy")


class GrowOptions(NamedTuple):
    """Settings of :func:`pccjax.grow_box` (and :func:`pccjax.grow_prices`).

    Attributes:
      n_check_budget: evaluation equivalents the search may spend, IK and final
        checks included (must pay for the anchors and ``1 + final_reserve`` final
        checks; a ``ValueError`` says how much that is). Default (None): exactly that
        plus ``GROWTH_TESTS`` slab tests.
      n_slab: samples per slab test (static shape).
      n_pgd: gradient steps per family after each slab test's samples.
      n_bisect: bisection steps per face (``"greedy"``); the smallest step is
        ``2^-n_bisect`` of the face's room (``"rounds"``).
      schedule: ``"rounds"`` or ``"greedy"`` (:func:`pccjax.grow_box`).
      max_repairs: most cuts made by the final check (before the bisection towards
        the anchor box).
      n_shrink: bisection steps towards the anchor box when the cuts did not clear it.
      final_reserve: final checks of the grown box the growth leaves budget for.
      n_ik_starts: IK starts per target box.
      max_hull_tests: feasible IK solutions tried per target box (smallest hull with
        the other anchors first; the first whose hull passes a test is kept).
      costs: the accounting: the evaluation equivalents of a gradient step and an IK
        step, a dict with the keys of ``EVALUATION_COSTS`` (positive ints; default
        ``DEFAULT_COSTS`` = ``EVALUATION_COSTS``, the measured ratios), or ``CHECKS``
        (the earlier accounting).
      final: the final checks, a :class:`pccjax.CertifyOptions` (``n_samples`` 0
        skips them: the box then only passed its slab tests; ``corners=False`` for
        budgets that cannot pay for the ``2^(3n)`` corners, 512 configurations per
        check for three segments). Its ``block_size`` is not used: a final check
        evaluates its ``n_samples`` in one block.
      ik: the anchors' IK, a :class:`pccjax.IKOptions`.
    """

    n_check_budget: int | None = None
    n_slab: int = 64
    n_pgd: int = 24
    n_bisect: int = 6
    schedule: str = "rounds"
    max_repairs: int = 8
    n_shrink: int = 4
    final_reserve: int = 4
    n_ik_starts: int = 16
    max_hull_tests: int = 4
    costs: dict | str | None = None
    final: CertifyOptions = CertifyOptions(n_samples=2048)
    ik: IKOptions = IKOptions(n_steps=60)


def check_grow_options(options, name: str = "options") -> GrowOptions:
    """``options`` (a :class:`GrowOptions`, or None for the defaults) with its
    sub-options validated, else a ValueError naming the field (the counts are checked
    where they are priced, :func:`pccjax.grow_box`)."""
    options = options_or_default(options, GrowOptions, name)
    if options.schedule not in SCHEDULES:
        raise ValueError(f"{name}.schedule: must be one of {SCHEDULES}, got {options.schedule!r}")
    check_certify_options(options.final, f"{name}.final")
    check_ik_options(options.ik, f"{name}.ik")
    return options
