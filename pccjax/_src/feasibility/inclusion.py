"""Algorithm 2 (CheckInclusion, corrected): is a box feasible on N_check samples?

:func:`check_inclusion` draws ``n_check`` samples of the box (:func:`pccjax._src.feasibility.sampling.check_sample`)
and evaluates every one with the margin kernel (:func:`pccjax._src.feasibility.margins.margins`),
batched with ``vmap`` in chunks and sharded over the devices. The per-sample
evaluator built here is shared with Algorithm 1 (:mod:`pccjax._src.feasibility.find_box`), which
evaluates the samples of many trial boxes at once.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pccjax._src.common.batching import batched, host_jit, host_threads, thread_map
from pccjax._src.common.box import as_box
from pccjax._src.feasibility.margins import VARIANTS, check_scenario, margins, min_margin, targets_reached
from pccjax._src.model.robot import Robot
from pccjax._src.feasibility.sampling import check_sample, check_sample_count, key_data
from pccjax._src.feasibility.scenario import Scenario, padded_for_evaluation


class Inclusion(NamedTuple):
    """Result of Algorithm 2 for one box.

    Attributes:
      included: bool, the box passed: inside the limits, contains every target
        configuration, every sample feasible and every target reached.
      all_feasible: bool, every sample satisfied the actuation (eq. 18), obstacle
        and limit constraints (non-strict, see :func:`is_feasible`).
      reached: (n_t,) bool, some sample's tip lies in target box j.
      contains: bool, every target configuration lies in the box (closed).
      within_limits: bool, the box lies inside the scenario's limits.
      worst_margin: scalar, the smallest :func:`min_margin` over the samples.
      max_force: scalar, the largest chamber force [N] any sample needs
        (:class:`pccjax.Margins` ``max_force``).
    """

    included: jax.Array
    all_feasible: jax.Array
    reached: jax.Array
    contains: jax.Array
    within_limits: jax.Array
    worst_margin: jax.Array
    max_force: jax.Array


def sample_verdict(robot, scenario, variant, check_key, j, lower, upper):
    """(feasible bool, reached (n_t,) bool, min margin, max force) of sample j of a box."""
    q = check_sample(check_key, j, lower, upper)
    m = margins(robot, scenario, q, variant)
    worst = min_margin(m)
    return worst >= 0, targets_reached(m), worst, jnp.max(m.max_force)


def box_checks(scenario, lower, upper):
    """(contains the target configurations, within the limits) of a box."""
    qt = scenario.target_configurations
    contains = jnp.all((qt >= lower[None, :]) & (qt <= upper[None, :]))
    within = jnp.all((lower >= scenario.lower) & (upper <= scenario.upper) & (lower <= upper))
    return contains, within


@functools.lru_cache(maxsize=64)
def sample_evaluator(variant: str, chunk_size: int, devices: tuple | None, one_box: bool = False):
    """Batched (over samples, sharded over devices) verdict function:
    (robot, scenario, keys (S, 2), j (S,), lb (S, 3n), ub (S, 3n)) -> per-sample
    (feasible (S,), reached (S, n_t), worst (S,), max force (S,)). With ``one_box`` the key and the box
    are shared by all samples (not batched): memory is O(S) bytes, not O(S n).
    Called from the host it compiles with :func:`pccjax.compiler_options`
    (:func:`pccjax._src.common.batching.host_jit`)."""
    def one(robot, scenario, check_key, j, lower, upper):
        feasible, reached, worst, force = sample_verdict(robot, scenario, variant, check_key, j, lower, upper)
        # one extra always-True column: lax.map(batch_size=...) fails on zero-size outputs
        return feasible, jnp.concatenate([reached, jnp.ones((1,), bool)]), worst, force

    axes = (None, None, None, 0, None, None) if one_box else (None, None, 0, 0, 0, 0)
    run = batched(one, in_axes=axes, chunk_size=chunk_size, devices=devices)

    @host_jit
    def evaluate(*args):
        feasible, reached, worst, force = run(*args)
        return feasible, reached[:, :-1], worst, force

    return evaluate


def check_inclusion(
    key,
    robot: Robot,
    scenario: Scenario,
    box,
    *,
    n_check: int = 1000,
    variant: str = "curvature",
    chunk_size: int = 1024,
    devices=None,
) -> Inclusion:
    """Algorithm 2 (corrected): is the box ``I(lower, upper)`` feasible?

    Draws ``n_check`` configurations uniformly in the box (sample ``j``:
    :func:`pccjax._src.feasibility.sampling.check_sample`) and accepts the box iff every sample
    satisfies the actuation constraint (eq. 18, non-strict: the cone boundary is
    admissible) and keeps every check point out of every obstacle (line 11: *any*
    point in *any* obstacle rejects), every target box is reached by some sample (one
    flag per target, all starting False), the box contains every target configuration
    and lies inside the limits. All samples are evaluated (batched with ``vmap`` in
    chunks, sharded over ``devices``; with one CPU device, from
    :func:`pccjax._src.common.batching.host_threads` host threads, each on a contiguous part of
    the samples, for ``n_check >= 8192``); the verdict equals the printed loop's early
    exit, and the result does not depend on the thread count.

    Args:
      key: a PRNG key.
      robot, scenario: the robot and the scenario.
      box: a :class:`pccjax.Box`, a ``(lower, upper)`` pair or a result with a
        ``box``; (3n,) corners, paper chart.
      n_check: number of samples N_check (static int >= 1; default 1000, the paper's).
      variant: steady-state wrench variant (see :func:`pccjax.config_margins`).
      chunk_size: samples per ``vmap`` chunk on each device.
      devices: devices to shard the samples over (default ``jax.devices()``).

    Returns:
      :class:`Inclusion`. Memory is about 15 bytes per sample (the per-sample
      verdicts).
    """
    if not isinstance(n_check, (int, np.integer)) or isinstance(n_check, bool) or n_check < 1:
        raise ValueError(f"n_check: must be a positive int, got {n_check!r}")
    check_sample_count(robot, n_check)
    if variant not in VARIANTS:
        raise ValueError(f"variant: must be one of {VARIANTS}, got {variant!r}")
    check_scenario(robot, scenario)
    lower, upper = as_box(box, robot)
    scenario, padded, lower, upper = _inclusion_inputs(scenario, lower, upper, jnp.dtype(robot.dtype))
    devs = None if devices is None else tuple(devices)
    threads = host_threads(devs) if n_check >= THREADED_MIN else 1
    if threads == 1:
        check = _inclusion_checker(variant, int(chunk_size), devs)
        return check(robot, scenario, padded, key_data(key), lower, upper, n_check=int(n_check))
    part = _inclusion_part(variant, int(chunk_size), devs)
    size = -(-int(n_check) // threads)
    k = key_data(key)
    parts = thread_map(lambda j0: part(robot, scenario, padded, k, lower, upper, np.uint32(j0), np.uint32(n_check),
                                       size=size), [t * size for t in range(threads)], threads)
    return _combine(*zip(*parts))


THREADED_MIN = 8192  # fewer samples: one call (the threads would cost more than they save)


@functools.lru_cache(maxsize=64)
def _inclusion_part(variant: str, chunk_size: int, devices: tuple | None):
    """Alg. 2 on samples ``j0 .. j0 + size - 1`` (those ``< n_check``) as one
    executable per ``size``: the part's Inclusion (its contains/within are the box's)."""
    evaluate = sample_evaluator(variant, chunk_size, devices, True)

    @functools.partial(host_jit, static_argnames=("size",))
    def part(robot, scenario, padded, key, lower, upper, j0, n_check, size):
        j = j0 + jnp.arange(size, dtype=jnp.uint32)
        valid = j < n_check
        feasible, reached, worst, force = evaluate(robot, padded, key, jnp.minimum(j, n_check - 1), lower, upper)
        feasible = feasible | ~valid
        reached = reached & valid[:, None]
        worst = jnp.where(valid, worst, jnp.inf)
        force = jnp.where(valid, force, 0.0)
        return _inclusion_verdict(scenario, lower, upper, feasible, reached, worst, force)

    return part


@jax.jit
def _combine(included, all_feasible, reached, contains, within, worst, force):
    """One Inclusion from the parts' (each field a tuple of the parts', stacked here: eager
    stacks would compile an executable each)."""
    all_feasible, reached, worst, force = (jnp.stack(x) for x in (all_feasible, reached, worst, force))
    all_f, reached_any = jnp.all(all_feasible), jnp.any(reached, axis=0)
    return Inclusion(all_f & jnp.all(reached_any) & contains[0] & within[0], all_f, reached_any, contains[0],
                     within[0], jnp.min(worst), jnp.max(force))


@functools.lru_cache(maxsize=64)
def _inclusion_checker(variant: str, chunk_size: int, devices: tuple | None):
    """Alg. 2 after the input checks as one executable per ``n_check``: the sample
    indices, the sharded evaluator and the verdict (one executable, not three small
    ones that each cost a compilation on the first call). Called from the host it
    compiles with :func:`pccjax.compiler_options` (:func:`pccjax._src.common.batching.host_jit`)."""
    evaluate = sample_evaluator(variant, chunk_size, devices, True)

    @functools.partial(host_jit, static_argnames=("n_check",))
    def check(robot, scenario, padded, key, lower, upper, n_check):
        j = jnp.arange(n_check, dtype=jnp.uint32)
        feasible, reached, worst, force = evaluate(robot, padded, key, j, lower, upper)
        return _inclusion_verdict(scenario, lower, upper, feasible, reached, worst, force)

    return check


def _inclusion_inputs(scenario, lower, upper, dtype):
    """The inputs of the executables, in ``dtype``: the verdict's scenario
    (:func:`_verdict_scenario`), the evaluator's (:func:`padded_for_evaluation`), lower,
    upper. In NumPy on the host (eager jnp conversions and pads would each compile a
    tiny executable, and a jit of them one per scenario shape), in jnp under a
    transformation."""
    traced = any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves((scenario, lower, upper)))
    xp = jnp if traced else np
    scenario = jax.tree.map(lambda x: xp.asarray(x, dtype=dtype), scenario)
    return _verdict_scenario(scenario), padded_for_evaluation(scenario), xp.asarray(lower, dtype=dtype), \
        xp.asarray(upper, dtype=dtype)


_UNREAD = ("obstacles", "sphere_centers", "sphere_radii")  # the verdict reads the limits and targets only


def _verdict_scenario(scenario):
    """The scenario without its obstacles and spheres (empty), which the verdict
    (:func:`_inclusion_verdict`) does not read: scenarios whose obstacle counts fall in
    one bucket of :func:`padded_for_evaluation` share the executables."""
    paths, treedef = jax.tree_util.tree_flatten_with_path(scenario)
    leaves = [x[:0] if getattr(path[-1], "name", None) in _UNREAD else x for path, x in paths]
    return jax.tree_util.tree_unflatten(treedef, leaves)


def _inclusion_verdict(scenario, lower, upper, feasible, reached, worst, force):
    reached = reached[:, : scenario.n_targets]
    contains, within = box_checks(scenario, lower, upper)
    all_feasible = jnp.all(feasible)
    reached_any = jnp.any(reached, axis=0)
    included = all_feasible & jnp.all(reached_any) & contains & within
    return Inclusion(included, all_feasible, reached_any, contains, within, jnp.min(worst), jnp.max(force))
