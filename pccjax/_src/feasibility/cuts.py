"""Repairing a box: cutting violating configurations out of it, face by face.

Used by :func:`pccjax.grow_box`'s final checks and by the feasibility experiment,
which cuts the violations its certification finds out of a grown box.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from pccjax._src.common.box import as_box
from pccjax._src.feasibility.point_search import eval_points, pgd_search
from pccjax._src.model.robot import Robot
from pccjax._src.feasibility.scenario import Scenario, padded_for_evaluation


def _cut(robot, scenario, lb, ub, a_lb, a_ub, q, frac=0.1):
    """Moves one face to exclude the violating q, never into the anchor box [a_lb, a_ub]:
    the face across which the margin improves fastest (largest ``|dm/dq_i| (ub_i - lb_i)``;
    the lower face if the margin grows with q_i, else the upper one), to ``q_i`` plus
    ``frac`` of the width."""
    act, clear, _, _ = eval_points(robot, scenario, q[None, :])
    fam = 0 if act[0] <= clear[0] else 1  # the smaller family margin's gradient at q
    g = pgd_search(robot, scenario, lb, ub, q[None, :], np.array([fam], dtype=np.int32), 0.5, 1e-3, 0)[2][0]
    w = ub - lb
    order = np.argsort(-np.abs(g) * w)
    for i in order:
        if g[i] == 0 or w[i] == 0:
            break
        nl, nu = lb.copy(), ub.copy()
        if g[i] > 0 and q[i] < a_lb[i]:  # larger q_i is better: raise the lower face
            nl[i] = min(a_lb[i], q[i] + frac * w[i])
            return nl, nu
        if g[i] < 0 and q[i] > a_ub[i]:
            nu[i] = max(a_ub[i], q[i] - frac * w[i])
            return nl, nu
    return 0.5 * (lb + a_lb), 0.5 * (ub + a_ub)  # no such face: shrink towards the anchors


def cut_violations(robot: Robot, scenario: Scenario, box, anchor_box, check, first, *, max_cuts: int,
                   carry=None, can_check=None):
    """Cuts the violating configurations a check finds out of a box and checks again.

    Each cut moves the face of ``box`` across which the smaller family margin improves
    fastest (largest ``|dm/dq_i| (q_ub_i - q_lb_i)``) past the violating configuration,
    by 10 % of the box's width, never into ``anchor_box``; at most ``max_cuts`` cuts,
    and only while ``can_check(carry)``.

    Args:
      robot, scenario: the robot and the scenario.
      box, anchor_box: the box to repair and the box it must keep containing (each a
        :class:`pccjax.Box`, a ``(lower, upper)`` pair or a result).
      check: ``check(lower, upper, carry) -> (result, violating configuration (3n,) or
        None, carry)``; ``carry`` is threaded through the checks (e.g. a budget or a
        key counter).
      first: ``(result, violating configuration or None)``, the check's verdict on ``box``.
      max_cuts: the most cuts.
      carry: the initial carry.
      can_check: ``can_check(carry) -> bool``, whether another check may run
        (default: always).

    Returns:
      ``(lower, upper, result, cuts, carry)`` of the last box checked (NumPy float64
      arrays).
    """
    lb, ub = (np.asarray(b, dtype=np.float64) for b in as_box(box, robot))
    a_lb, a_ub = (np.asarray(b, dtype=np.float64) for b in as_box(anchor_box, robot, "anchor_box"))
    scen = padded_for_evaluation(jax.tree.map(lambda x: jnp.asarray(x, dtype=robot.dtype), scenario))
    result, q = first
    cuts = 0
    while q is not None and cuts < max_cuts and (can_check is None or can_check(carry)):
        lb, ub = _cut(robot, scen, lb, ub, a_lb, a_ub, q)
        cuts += 1
        result, q, carry = check(lb, ub, carry)
    return lb, ub, result, cuts, carry
