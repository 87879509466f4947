"""Algorithm 1 (FindFeasibleBox, corrected): the largest of random candidate boxes that
pass Algorithm 2.

Trial ``t`` uses ``jax.random.fold_in(key, t)``, split into a box key (32 random bits
per coordinate, so float32 and float64 draw the same boxes) and the check key of its
Alg. 2 samples (:func:`pccjax._src.feasibility.sampling.check_sample`). :func:`trial_box` gives one
trial's box and check key, so that a sequential loop reproduces the draws.

:func:`find_feasible_box` is a host loop over fixed-size device batches, a short
driver over three phases per step of ``trials_per_step`` trials: draw the candidate
boxes (:func:`_draw_trials`), screen the live ones by rounds of samples
(:func:`_screen`: a trial is dropped at its first infeasible round), and replay the
sequential lines 6-10 in trial order (:func:`_replay`).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pccjax._src.feasibility import threefry as _threefry
from pccjax._src.common.box import Box, positive_int
from pccjax._src.feasibility.inclusion import sample_evaluator
from pccjax._src.feasibility.margins import VARIANTS, check_scenario
from pccjax._src.common.progress import Progress
from pccjax._src.model.robot import Robot
from pccjax._src.feasibility.sampling import bits_to_uniform, check_sample_count, key_data
from pccjax._src.feasibility.scenario import Scenario, padded_for_evaluation
from pccjax._src.common.status import Status
from pccjax._src.common.options import options_or_default

MODES = ("paper", "anchored")


class BoxResult(NamedTuple):
    """Result of :func:`find_feasible_box` (Algorithm 1).

    Attributes:
      box: the largest accepted box, a :class:`pccjax.Box` of (3n,) corners; NaN-filled
        when no candidate passed (the corrected initialization: there is no box to
        return).
      objective: ``1/2 ||upper - lower||^2`` of that box, ``-inf`` when none passed.
      n_checked: candidate boxes that the sequential algorithm passes to Alg. 2
        (those larger than the optimum so far, line 6).
      n_accepted: of those, how many passed (each became the new optimum).
      status: :class:`pccjax.Status`, ``FOUND`` or ``NO_CANDIDATE``.
      n_evaluated: configurations actually evaluated (the work done: candidates that
        cannot beat the optimum are skipped and a candidate is dropped at its first
        infeasible sample, which changes no result).
      index: the trial index of the returned box (-1 when none).
      max_force: the largest chamber force [N] needed by the returned box's
        evaluated samples (NaN when none).
    """

    box: Box
    objective: float
    n_checked: int
    n_accepted: int
    status: Status
    n_evaluated: int
    index: int
    max_force: float = float("nan")


# --------------------------------------------------------------------------- candidate boxes


def _trial_box(key, trial, lower, upper, anchor, mode: str):
    """Candidate box of trial ``trial`` (Alg. 1 lines 4-5 or anchored) and its check key.

    The trial key ``fold_in(key, trial)`` is split into a box key and a check key;
    ``u = bits(box key, (2, 3n), uint32) * 2^-32`` (float32: top 24 bits, so both
    dtypes draw the same boxes up to float32 rounding). Paper: ``lb = qlo + (qhi - qlo) u0``,
    ``ub = lb + (qhi - lb) u1``; anchored: ``lb = qlo + (qT - qlo) u0``,
    ``ub = qT + (qhi - qT) u1``.
    """
    box_key, check_key = _threefry.split2(_threefry.fold_in(key, trial))
    u = bits_to_uniform(_threefry.bits(box_key, (2,) + lower.shape), lower.dtype)
    if mode == "paper":
        lb = lower + (upper - lower) * u[0]
        ub = lb + (upper - lb) * u[1]
    else:
        lb = lower + (anchor - lower) * u[0]
        ub = anchor + (upper - anchor) * u[1]
    return lb, ub, check_key


def objective(lower, upper):
    """The paper's objective ``1/2 ||upper - lower||^2`` over the last axis."""
    d = upper - lower
    return 0.5 * jnp.sum(d * d, axis=-1)


def _trial_boxes(key, trials, scenario: Scenario, anchor, mode: str):
    """Boxes (T, 3n) x 2, check keys (T, 2), objectives (T,), contain flags (T,)."""
    return _trial_boxes_jit(key, trials, scenario.lower, scenario.upper, scenario.target_configurations, anchor, mode)


@functools.partial(jax.jit, static_argnames=("mode",))
def _trial_boxes_jit(key, trials, lower, upper, qt, anchor, mode: str):
    # only the arrays it needs: scenarios that differ in obstacles share the executable
    lb, ub, ck = jax.vmap(lambda t: _trial_box(key, t, lower, upper, anchor, mode))(trials)
    contains = jax.vmap(lambda a, b: jnp.all((qt >= a[None, :]) & (qt <= b[None, :])))(lb, ub)
    return lb, ub, ck, objective(lb, ub), contains


def trial_box(key, scenario: Scenario, trial: int, *, mode: str = "paper", anchor=None):
    """The candidate box and check key of one trial of :func:`find_feasible_box`.

    ``check_inclusion(check_key, robot, scenario, Box(lower, upper), n_check=...)`` then
    gives that trial's Alg. 2 verdict; this is how the sequential reference
    reproduces the draws.

    Returns:
      ``(lower (3n,), upper (3n,), check_key)``.
    """
    anchor = _resolve_anchor(scenario, mode, anchor)
    lb, ub, ck, _, _ = _trial_boxes(key_data(key), jnp.array([trial], dtype=jnp.uint32), scenario, anchor, mode)
    return lb[0], ub[0], ck[0]


def _resolve_anchor(scenario: Scenario, mode: str, anchor):
    if mode not in MODES:
        raise ValueError(f"mode: must be one of {MODES}, got {mode!r}")
    m = jnp.shape(scenario.lower)[0]
    dtype = np.asarray(scenario.lower).dtype
    if mode == "paper":
        return np.zeros((m,), dtype=dtype)
    if anchor is None:
        if scenario.n_target_configurations == 0:
            raise ValueError("anchor: mode 'anchored' needs an anchor or a scenario target configuration")
        anchor = scenario.target_configurations[0]
    a = np.asarray(anchor, dtype=np.float64)
    if a.shape != (m,):
        raise ValueError(f"anchor: expected shape ({m},), got {a.shape}")
    lo, hi = np.asarray(scenario.lower), np.asarray(scenario.upper)
    if np.isnan(a).any() or (a < lo).any() or (a > hi).any():
        raise ValueError("anchor: must lie inside the scenario's limits (and not be NaN)")
    return a.astype(dtype)


def _rounds(n_check: int, first: int = 8, growth: int = 8):
    """Sample ranges [a, b) evaluated in turn, so a candidate is dropped early."""
    out, a, size = [], 0, first
    while a < n_check:
        b = min(n_check, a + size)
        out.append((a, b))
        a, size = b, size * growth
    return out


# --------------------------------------------------------------------------- the phases


class _Setup(NamedTuple):
    """What every step of the search reads (nothing in it changes during the search)."""

    robot: Robot
    scenario: Scenario  # cast to the robot's dtype
    padded: Scenario  # padded_for_evaluation(scenario)
    key: jax.Array  # raw (2,) uint32
    anchor: np.ndarray
    mode: str
    evaluate: object  # the per-sample verdict function (sample_evaluator)
    rounds: tuple  # ((a, b), ...) sample ranges
    samples_per_call: int
    trials_per_step: int


class _Trials(NamedTuple):
    """The candidate boxes of one step (host arrays, ``count`` rows)."""

    t0: int
    lb: np.ndarray  # (count, 3n)
    ub: np.ndarray
    check_key: np.ndarray  # (count, 2)
    objective: np.ndarray  # (count,) float64
    contains: np.ndarray  # (count,) bool


class _State(NamedTuple):
    """The sequential algorithm's optimum and counters after the trials so far."""

    best: float = -np.inf
    lb: np.ndarray | None = None
    ub: np.ndarray | None = None
    index: int = -1
    n_checked: int = 0
    n_accepted: int = 0
    n_evaluated: int = 0
    max_force: float = float("nan")


def _draw_trials(setup: _Setup, t0: int, count: int) -> _Trials:
    """Lines 4-5 for trials ``t0 .. t0 + count - 1`` (drawn at a fixed shape)."""
    trials = np.arange(t0, t0 + setup.trials_per_step, dtype=np.uint32)
    lb, ub, ck, obj, contains = (np.asarray(x) for x in _trial_boxes(setup.key, trials, setup.scenario,
                                                                       setup.anchor, setup.mode))
    return _Trials(t0, lb[:count], ub[:count], ck[:count], obj[:count].astype(np.float64), contains[:count])


def _evaluate_tasks(setup: _Setup, trials: _Trials, tr, js):
    """Verdicts of the sample tasks (trial ``tr[i]``, sample ``js[i]``) in device calls of
    ``samples_per_call`` (the last padded): feasible (k,), reached (k, n_t), required
    force (k,), count."""
    S, n_t = setup.samples_per_call, setup.scenario.n_targets
    feas = np.empty(tr.size, dtype=bool)
    reach = np.empty((tr.size, n_t), dtype=bool)
    force = np.empty(tr.size, dtype=np.float64)
    for c0 in range(0, tr.size, S):
        sl = slice(c0, min(c0 + S, tr.size))
        tt, jj = tr[sl], js[sl]
        pad = S - tt.size
        if pad:
            tt = np.concatenate([tt, np.repeat(tt[-1:], pad)])
            jj = np.concatenate([jj, np.repeat(jj[-1:], pad)])
        # NumPy inputs go to their shards directly (device arrays would compile resharding copies)
        f, rch, _, frc = setup.evaluate(setup.robot, setup.padded, trials.check_key[tt], jj, trials.lb[tt], trials.ub[tt])
        feas[sl] = np.asarray(f)[: S - pad]
        reach[sl] = np.asarray(rch)[: S - pad, :n_t]
        force[sl] = np.asarray(frc)[: S - pad]
    return feas, reach, force, tr.size


def _screen(setup: _Setup, trials: _Trials, alive):
    """Alg. 2 for the trials with ``alive`` set, by rounds of samples, dropping a trial
    at its first infeasible round: (included (count,), the largest required force
    over each trial's evaluated samples (count,), configurations evaluated)."""
    alive = alive.copy()
    n_t = setup.scenario.n_targets
    reached = np.zeros((alive.size, n_t), dtype=bool)
    max_force = np.zeros(alive.size)
    n_evaluated = 0
    for a, b in setup.rounds:
        live = np.nonzero(alive)[0]
        r = b - a
        per_group = max(1, setup.samples_per_call // r)  # trials per group: about S sample tasks at a time
        for g0 in range(0, live.size, per_group):
            idx = live[g0:g0 + per_group]
            tr = np.repeat(idx, r)  # sample tasks, trial-major
            js = np.tile(np.arange(a, b, dtype=np.uint32), idx.size)
            feas, reach, force, n = _evaluate_tasks(setup, trials, tr, js)
            n_evaluated += n
            max_force[idx] = np.maximum(max_force[idx], force.reshape(idx.size, r).max(axis=1))
            alive[idx] = feas.reshape(idx.size, r).all(axis=1)
            reached[idx] |= reach.reshape(idx.size, r, n_t).any(axis=1)
    return alive & reached.all(axis=1), max_force, n_evaluated


def _replay(state: _State, trials: _Trials, included, max_force) -> _State:
    """Lines 6-10 of the sequential algorithm, in trial order."""
    best, lb, ub, index, force = state.best, state.lb, state.ub, state.index, state.max_force
    n_checked, n_accepted = state.n_checked, state.n_accepted
    for i in range(trials.objective.size):
        if trials.objective[i] > best:
            n_checked += 1
            if included[i]:
                n_accepted += 1
                best, lb, ub, index = float(trials.objective[i]), trials.lb[i], trials.ub[i], trials.t0 + i
                force = float(max_force[i])
    return state._replace(best=best, lb=lb, ub=ub, index=index, n_checked=n_checked, n_accepted=n_accepted,
                          max_force=force)


def _result(state: _State, m: int) -> BoxResult:
    if state.index < 0:
        nan = np.full((m,), np.nan)
        return BoxResult(Box(nan, nan.copy()), -np.inf, state.n_checked, state.n_accepted, Status.NO_CANDIDATE,
                         state.n_evaluated, -1)
    return BoxResult(Box(state.lb, state.ub), state.best, state.n_checked, state.n_accepted, Status.FOUND,
                     state.n_evaluated, state.index, state.max_force)


# --------------------------------------------------------------------------- driver


class FindBoxOptions(NamedTuple):
    """Settings of :func:`find_feasible_box` (Algorithm 1).

    Attributes:
      n_trials: N_trials, candidate boxes drawn (>= 1; default 1000, the paper's).
      n_check: N_check, Alg. 2 samples per candidate (>= 1; default 1000, the
        paper's; the same field as :func:`pccjax.check_inclusion`'s ``n_check``).
      mode: ``"paper"`` (lines 4-5 over the limits) or ``"anchored"`` (around an
        anchor configuration).
      variant: steady-state wrench variant (see :func:`pccjax.config_margins`).
      chunk_size: samples per ``vmap`` chunk on each device.
      trials_per_step: trials drawn per host step.
      samples_per_call: samples per device call (one compiled shape).
    """

    n_trials: int = 1000
    n_check: int = 1000
    mode: str = "paper"
    variant: str = "curvature"
    chunk_size: int = 1024
    trials_per_step: int = 4096
    samples_per_call: int = 32768


def check_find_box_options(options, name: str = "options") -> FindBoxOptions:
    """``options`` (a :class:`FindBoxOptions`, or None for the defaults) validated,
    else a ValueError naming the field."""
    options = options_or_default(options, FindBoxOptions, name)
    for field in ("n_trials", "n_check", "chunk_size", "trials_per_step", "samples_per_call"):
        positive_int(f"{name}.{field}", getattr(options, field))
    if options.mode not in MODES:
        raise ValueError(f"{name}.mode: must be one of {MODES}, got {options.mode!r}")
    if options.variant not in VARIANTS:
        raise ValueError(f"{name}.variant: must be one of {VARIANTS}, got {options.variant!r}")
    return options


def find_feasible_box(
    key,
    robot: Robot,
    scenario: Scenario,
    anchor=None,
    *,
    options: FindBoxOptions | None = None,
    progress: bool | None = None,
    devices=None,
) -> BoxResult:
    """Algorithm 1 (corrected): a large feasible box.

    For trial ``t = 0 .. n_trials - 1`` a candidate box is drawn (:func:`trial_box`;
    ``mode="paper"``: lines 4-5, ``lb ~ U(lower, upper)``, ``ub ~ U(lb, upper)`` over the
    scenario's limits;
    ``mode="anchored"``: ``lb ~ U(lower, q_T)``, ``ub ~ U(q_T, upper)`` around the
    anchor ``q_T``); if it is larger than the optimum so far (line 6) it is checked by
    Algorithm 2 (:func:`pccjax.check_inclusion` with the trial's check key) and, if
    included, becomes the optimum (lines 9-10, with the erratum ``q_ub^opt <- q~_ub``).
    The optimum starts as "no box" (objective ``-inf``), not as the limits.

    The result equals that sequential loop for the same key (tested), but the work is
    batched: trials are drawn ``trials_per_step`` at a time; a trial that cannot beat
    the optimum of the previous steps is skipped (it would be skipped by line 6), and
    the samples of the others are evaluated in rounds (8, 64, 512, ... samples) in
    fixed-size device calls (``samples_per_call``, ``vmap`` in chunks of ``chunk_size``,
    sharded over ``devices``), dropping a trial at its first infeasible round; the
    sequential bookkeeping (line 6, counts) is then replayed on the host. Memory does
    not grow with ``n_trials``. Host loop: not jit-able.

    Args:
      key: a PRNG key.
      robot, scenario: the robot and the scenario.
      anchor: (3n,) q_T for ``mode="anchored"``; default the scenario's first target
        configuration.
      options: a :class:`FindBoxOptions` (default ``FindBoxOptions()``: the paper's
        1000 trials of 1000 samples, ``mode="paper"``).
      progress: print a progress line to stderr after each step: ``True``, ``False``,
        or ``None`` (default: only once the run has taken 2 s).
      devices: devices to shard over (default ``jax.devices()``).

    Returns:
      :class:`BoxResult` (NumPy arrays and Python numbers).
    """
    o = check_find_box_options(options)
    n_trials, mode = o.n_trials, o.mode
    check_sample_count(robot, o.n_check)
    check_scenario(robot, scenario)
    scenario = jax.tree.map(lambda x: np.asarray(x, dtype=robot.dtype), scenario)
    setup = _Setup(
        robot=robot, scenario=scenario, padded=padded_for_evaluation(scenario), key=key_data(key),
        anchor=_resolve_anchor(scenario, mode, anchor), mode=mode,
        evaluate=sample_evaluator(o.variant, int(o.chunk_size), None if devices is None else tuple(devices)),
        rounds=tuple(_rounds(int(o.n_check))), samples_per_call=int(o.samples_per_call),
        trials_per_step=int(o.trials_per_step),
    )
    state = _State()
    bar = Progress(progress, n_trials, "find_feasible_box")
    for t0 in range(0, n_trials, setup.trials_per_step):
        trials = _draw_trials(setup, t0, min(setup.trials_per_step, n_trials - t0))
        alive = (trials.objective > state.best) & trials.contains  # others are skipped by line 6 or fail for sure
        included, max_force, n_evaluated = _screen(setup, trials, alive)
        state = _replay(state._replace(n_evaluated=state.n_evaluated + n_evaluated), trials, included, max_force)
        bar.update(t0 + trials.objective.size, f"checked {state.n_checked}, best {state.best:.4g}")
    bar.close()
    return _result(state, jnp.shape(scenario.lower)[0])
