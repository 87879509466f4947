"""Where a box growth starts: anchors from the scenario targets, IK solutions, a given configuration or samples of the limits, and the anchor box around them."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from pccjax._src.model.kinematics import tip_position
from pccjax._src.planning.ik import IKOptions, constrained_ik
from pccjax._src.feasibility.point_search import eval_points, sample_points
from pccjax._src.feasibility.sampling import host_fold_in, host_uniform
from pccjax._src.feasibility.grow_state import Search, Setup, charge, final_check, passes, try_slab


_tips_jit = jax.jit(jax.vmap(tip_position, in_axes=(None, 0)))


def ik_candidates(robot, scenario, key, t, bases, n_starts, ik: IKOptions):
    """IK solutions (inside the limits) with the tip at target box t's centre, from
    starts near the base anchors (theta nudged off 0, where the paper chart is
    singular; the straight segments bent towards the target, the best of 8
    directions phi) and random ones: (k, 3n), only those that reached it."""
    lo, hi = np.asarray(scenario.lower, dtype=np.float64), np.asarray(scenario.upper, dtype=np.float64)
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
    res = constrained_ik(robot, (lo, hi), x_ref, q0, options=ik)
    return np.asarray(res.q, dtype=np.float64)[np.asarray(res.reached)]


def ik_anchors(setup: Setup, st: Search, anchors: list, n_ik_starts: int, max_hull_tests: int):
    """For each target box, a feasible IK solution whose hull with the anchors so far
    passes a slab test (smallest hull first, at most ``max_hull_tests`` tried; every
    evaluation counted, the IK's ``n_ik_starts * (ik.n_steps + 1)`` steps included):
    (anchors, state)."""
    anchors = list(anchors)
    ik_key = host_fold_in(setup.key, 2**31 - 1)
    for t in range(setup.scenario.n_targets):
        cands = ik_candidates(setup.robot, setup.scenario, ik_key, t, anchors, n_ik_starts, setup.ik)
        st = charge(setup, st, ik_steps=n_ik_starts * (setup.ik.n_steps + 1))
        if not cands.shape[0]:
            continue
        act, clear, _, _ = eval_points(setup.robot, setup.padded, cands)
        st = charge(setup, st, samples=cands.shape[0])
        cands = cands[np.minimum(act, clear) >= 0]
        base = np.stack(anchors) if anchors else cands[:1]
        size = [np.sum((np.maximum(base.max(0), q) - np.minimum(base.min(0), q)) ** 2) for q in cands]
        for i in np.argsort(size)[:max_hull_tests]:
            H = np.concatenate([base, cands[i][None, :]])
            ok, *_, st = try_slab(setup, st, H.min(axis=0), H.max(axis=0))
            if ok:
                anchors.append(cands[i])
                break
    return anchors, st


def anchor_hull(setup: Setup, st: Search, anchors: list):
    """The anchors' hull, checked: the anchors themselves, a slab test of the hull and
    (with final checks) its final check: (passed, a_lb, a_ub, state)."""
    A = np.stack(anchors)
    a_lb, a_ub = np.clip(A.min(axis=0), setup.lo, setup.hi), np.clip(A.max(axis=0), setup.lo, setup.hi)
    act, clear, rch, _ = eval_points(setup.robot, setup.padded, A)
    st = charge(setup, st, samples=A.shape[0])
    anchors_ok = bool(np.all(np.minimum(act, clear) >= 0))
    reached = rch[:, : setup.scenario.n_targets].any(axis=0)
    ok_box, _, _, rch_box, st = try_slab(setup, st, a_lb, a_ub)
    ok = anchors_ok and ok_box and np.all(reached | rch_box)
    c = None
    if ok and setup.final.n_samples:
        c, st = final_check(setup, st, a_lb, a_ub)
        ok = passes(c)
    return bool(ok), a_lb, a_ub, c, st


# --------------------------------------------------------------------------- growth


def given_anchors(setup: Setup, anchor, m: int) -> list:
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


ANCHOR_SAMPLES = 1024  # uniform samples of the limits searched for an anchor when none is given


def sampled_anchor(setup: Setup, st: Search):
    """The feasible one of :data:`ANCHOR_SAMPLES` uniform samples of the limits with the
    largest scale-free margin, every sample counted: (anchor (3n,) or None, state).

    The margin is the smaller of the actuation margin relative to ``Delta`` times the
    force it needs (at most 4; the raw margin in N m grows without bound towards
    theta = pi and would pick a near-singular pose) and the clearance relative to the
    robot's length."""
    key = host_fold_in(setup.key, 2**31 - 2)
    qs, act, clear, _, force = sample_points(setup.robot, setup.padded, key, setup.lo, setup.hi, ANCHOR_SAMPLES)
    qs = np.asarray(qs, dtype=np.float64)
    st = charge(setup, st, samples=ANCHOR_SAMPLES)
    feasible = np.minimum(act, clear) >= 0
    if not np.any(feasible):
        return None, st
    D, length = float(np.max(setup.robot.delta)), float(np.sum(setup.robot.rest_length))
    score = np.minimum(act / (D * force + 1e-300), clear / length)
    return qs[int(np.argmax(np.where(feasible, score, -np.inf)))], st


