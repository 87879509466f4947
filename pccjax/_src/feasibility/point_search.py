"""Point evaluations and the projected-gradient search for a box's worst margin, shared by
the certification (:mod:`pccjax._src.feasibility.certify`) and the box growth (:mod:`pccjax._src.feasibility.grow`),
and the growth's slab test (samples of a box, then the gradient search).

Both evaluate configurations with the differentiable margins of
:func:`pccjax.config_margins` and reduce them to two constraint families: 0, the
actuation margin (N m), and 1, the obstacle clearance (m). Their scales differ, so the
gradient search takes scale-free steps: ``q <- clip(q - eta_k (upper - lower) *
sign(grad m(q)))``, ``eta_k`` decreasing geometrically.

Compile budget: every margin evaluation of the box searches — the IK
candidates, the anchors, the slab samples, the final checks' and the certification's
points and samples, the cuts and the gradient search's end points — goes through one
executable per scenario shape, :func:`rows_fn`: up to :data:`BLOCK` uniform samples
of a box drawn in it (``fold_in(key, j0 + row)``, the last rows optionally moved onto
the aligned set) or up to :data:`PTS` given rows per call, evaluated :data:`CHUNK`
rows at a time in a loop that stops after the last of the ``n`` rows asked for (a
64-sample slab test costs 64 evaluations, not :data:`BLOCK`), and reduced on the
device as it goes. The counts, the sample indices and the number of worst rows wanted
are traced arguments, so no phase or count compiles its own.
Compiled with :func:`pccjax.compiler_options` (the loop emitters), whose per-row
arithmetic does not depend on the batch shape: the certification's margins are those of
its earlier per-block executables bit for bit. The gradient search (:func:`pgd`) is the
one other executable, two starts per call.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, PartitionSpec

from pccjax._src.common.batching import host_jit
from pccjax._src.feasibility.margins import config_margins
from pccjax._src.feasibility.sampling import aligned_sample, uniform_in_box
from pccjax._src.model.robot import Robot
from pccjax._src.feasibility.scenario import Scenario


def point_eval(robot: Robot, scenario: Scenario, q):
    """(actuation min, clearance min, reached (n_t + 1,), required force max [N]) of one
    configuration.

    The extra always-True reached column keeps the output non-empty without targets.
    """
    m = config_margins(robot, scenario, q)
    act = jnp.min(m.actuation)
    clear = jnp.min(m.clearance, initial=jnp.inf)
    reached = jnp.concatenate([m.target >= 0, jnp.ones((1,), bool)])
    return act, clear, reached, jnp.max(m.max_force)


def _family_min(robot, scenario, q, family: int):
    act, clear, _, _ = point_eval(robot, scenario, q)
    return act if family == 0 else clear


# --------------------------------------------------------------------------- the rows executable


BLOCK = 2**14  # rows per call of the rows executable (certify_box's default 10^6 samples: 64 calls)
PTS = 1024  # given rows per call, and the rows whose per-row results a call returns (a
# three-segment box's corners, faces and aligned points, or grow_box's anchor samples: one call)
CHUNK = 64  # rows per vmap inside it (a slab test's default n_slab: one iteration)
TOP_K = 16  # worst rows per family kept by its reduction (certify_box's n_starts <= 16)


class Rows(NamedTuple):
    """One call of :func:`rows_fn` (device arrays).

    Per row, for the first P rows (:data:`PTS`; rows ``>= n`` masked: margins ``inf``,
    nothing reached, force 0): ``act``, ``clear`` (P,), ``reached`` (P, n_t + 1) (padded
    targets, then an always-True column), ``force`` (P,) and the configuration ``qs``
    (P, 3n). Over all n rows: ``low_values`` (2, k) and ``low_points`` (2, k, 3n), the
    worst rows of each family (ascending, earlier rows first among equal values, as
    ``lax.top_k`` of the negated values orders them; the first ``n_low`` of the call,
    ``inf`` after them), ``n_bad`` the rows with a negative margin, ``reached_any``
    (n_t + 1,), ``max_force``, ``worst`` the smallest of both families and ``worst_q``
    its first row.
    """

    act: jax.Array
    clear: jax.Array
    reached: jax.Array
    force: jax.Array
    qs: jax.Array
    low_values: jax.Array
    low_points: jax.Array
    n_bad: jax.Array
    reached_any: jax.Array
    max_force: jax.Array
    worst: jax.Array
    worst_q: jax.Array


_LAST = np.iinfo(np.int32).max  # the row of no row: after every row


def _lowest(v, rows, count, size: int, vary=lambda x: x):
    """The ``count`` (<= size) smallest of ``v`` (N,) by (value, row), ``rows`` (N,) int32
    the candidates' rows (``_LAST`` for none): the order of ``lax.top_k(-v, size)`` over
    the rows (the lowest row first among equal values), by ``count`` passes of a masked
    argmin (XLA:CPU sorts the whole array for a float64 top_k). Returns values (size,),
    rows (size,) and positions in ``v`` (size,), ``inf``, ``_LAST`` and 0 past ``count``.
    ``vary`` marks the loop's start as per-device inside ``shard_map``."""
    def pick(j, state):
        taken, values, picked, where = state
        low = jnp.min(jnp.where(taken, jnp.inf, v))
        i = jnp.argmin(jnp.where(~taken & (v == low), rows, _LAST))
        return (taken.at[i].set(True), values.at[j].set(v[i]), picked.at[j].set(rows[i]),
                where.at[j].set(i.astype(jnp.int32)))

    init = (jnp.zeros(v.shape, bool), jnp.full((size,), jnp.inf, v.dtype), jnp.full((size,), _LAST, jnp.int32),
            jnp.zeros((size,), jnp.int32))
    return jax.lax.fori_loop(0, count, pick, tuple(vary(x) for x in init))[1:]


def _pick(rows: "_Found", count, size: int, vary):
    """The ``count`` (<= size) worst per family of a chunk's rows (values, rows, points)."""
    values, picked, where = jax.vmap(functools.partial(_lowest, size=size, vary=vary), in_axes=(0, 0, None))(
        rows.values, rows.rows, count)
    return values, picked, jnp.take_along_axis(rows.points, where[:, :, None], axis=1)


class _Found(NamedTuple):
    """What the rows so far found: per family the worst values (2, k), their rows and
    configurations, the violations, targets reached, the largest force, the worst
    value of both families, its row and configuration."""

    values: jax.Array
    rows: jax.Array
    points: jax.Array
    n_bad: jax.Array
    reached: jax.Array
    force: jax.Array
    worst: jax.Array
    worst_row: jax.Array
    worst_q: jax.Array


def _merge_low(a: _Found, b, count, k: int, vary=lambda x: x):
    """The ``count`` worst per family of the rows of ``a`` and ``b`` (values, rows, points
    of each), by (value, row)."""
    values, rows, points = (jnp.concatenate([x, y], axis=1) for x, y in zip(a[:3], b[:3]))
    low, picked, where = jax.vmap(functools.partial(_lowest, size=k, vary=vary), in_axes=(0, 0, None))(
        values, rows, count)
    return low, picked, jnp.take_along_axis(points, where[:, :, None], axis=1)


def _merge_rest(a: _Found, b: _Found):
    """The reductions of the rows of ``a`` and ``b`` other than the worst per family."""
    better = (b.worst < a.worst) | ((b.worst == a.worst) & (b.worst_row < a.worst_row))
    return (a.n_bad + b.n_bad, a.reached | b.reached, jnp.maximum(a.force, b.force),
            jnp.where(better, b.worst, a.worst), jnp.where(better, b.worst_row, a.worst_row),
            jnp.where(better, b.worst_q, a.worst_q))


def _merge(a: _Found, b: _Found, count, k: int, vary=lambda x: x) -> _Found:
    """The worst of the rows of ``a`` and ``b`` (the ``count`` worst per family, by
    (value, row)), and their other reductions."""
    return _Found(*_merge_low(a, b, count, k, vary), *_merge_rest(a, b))


@functools.lru_cache(maxsize=16)
def rows_fn(chunk: int = CHUNK, k: int = TOP_K, devices: tuple | None = None):
    """The rows executable: ``f(robot, scenario, key (2,) uint32, lo (3n,), hi (3n,),
    j0 uint32, n int32, n_plain int32, pts (P, 3n), use_pts bool, n_low int32) ->``
    :class:`Rows`, of which the first ``n_low`` (<= k) worst rows per family are found
    (the rest of ``low_values`` ``inf``).

    Row ``r < n`` is ``pts[r]`` (``use_pts``; ``n <= P = f.pts``, :data:`PTS`; a call
    that draws passes zeros kept on the device, :func:`_zeros`) or sample ``j0 + r`` of
    the box ``[lo, hi]`` (:func:`pccjax._src.feasibility.sampling.uniform_in_box` with ``key``), moved
    onto the aligned set (:func:`aligned_sample`) where ``r >= n_plain``. ``f.block`` is B
    (:data:`BLOCK` rounded up to whole chunks on every device), ``n <= B``. The rows are
    sharded over ``devices`` (default ``jax.devices()``); on each, a loop evaluates
    chunks of ``chunk`` rows up to its last row below ``n`` (no trips over the others)
    and folds each into what the rows before it found (:func:`_merge`): the work grows
    with ``n``, not with B, and no buffer but the first P rows' results grows with B.
    Called from the host on CPU it compiles with :func:`pccjax.compiler_options`.
    """
    devs = list(devices) if devices is not None else jax.devices()
    n_dev = len(devs)
    per_dev = -(-BLOCK // (n_dev * chunk)) * chunk
    B = per_dev * n_dev
    kc = min(k, chunk)  # candidates per chunk
    P = max(chunk, min(PTS, per_dev) // chunk * chunk)  # on the first device
    mesh = Mesh(np.array(devs), ("batch",))

    def local(robot, scenario, key, lo, hi, j0, n, n_plain, pts, use_pts, n_low):
        L = per_dev
        base = jax.lax.axis_index("batch") * L
        todo = jnp.clip(n - base, 0, L)
        vary = lambda x: jax.lax.pcast(x, ("batch",), to="varying")

        def compute(i, given):
            g = base + i * chunk + jnp.arange(chunk, dtype=jnp.int32)  # global rows
            drawn = lambda: jax.vmap(lambda j: uniform_in_box(key, j, lo, hi))(j0 + g.astype(jnp.uint32))
            # the draws in a branch of their own (inline, XLA fuses them into the margins'
            # consumers and recomputes them); the aligned set only for chunks that hold some
            q = jax.lax.cond(use_pts, lambda: vary(given), drawn)
            valid = g < n
            aligned = (g >= n_plain) & valid
            q = jax.lax.cond(jnp.any(aligned), lambda x: jnp.where(
                aligned[:, None], jax.vmap(lambda y: aligned_sample(y, lo, hi))(x), x), lambda x: x, q)
            # evaluated in a branch of its own, so materialised once: every consumer (the
            # rows, the reductions, the selection) reads the same values; inline, XLA
            # fuses the margins into several consumers and recomputes them in each, not
            # always rounded alike (an optimization barrier does not stop it on CPU)
            evaluate = jax.vmap(lambda x: point_eval(robot, scenario, x))
            act, clear, reached, force = jax.lax.cond(n > 0, evaluate, lambda x: jax.tree.map(
                lambda o: vary(jnp.zeros(o.shape, o.dtype)), jax.eval_shape(evaluate, x)), q)
            act, clear = jnp.where(valid, act, jnp.inf), jnp.where(valid, clear, jnp.inf)
            reached, force = reached & valid[:, None], jnp.where(valid, force, 0.0)
            worst = jnp.minimum(act, clear)
            w = jnp.argmin(worst)
            # the rows themselves in the places of the worst per family: body picks those
            found = _Found(jnp.stack([act, clear]), jnp.stack([g, g]), jnp.stack([q, q]), jnp.sum(worst < 0),
                           jnp.any(reached, axis=0), jnp.max(force), worst[w], g[w], q[w])
            return (act, clear, reached, force, q), found

        row_shapes, found_shapes = jax.eval_shape(compute, 0, pts[:chunk])
        Cp = P // chunk
        count = jnp.clip(n_low, 0, k)
        # the first P rows' results start masked, with one slot more that later chunks'
        # rows go to; nothing found yet
        rows0 = tuple(vary(jnp.full((Cp + 1,) + o.shape, f, o.dtype))
                      for o, f in zip(row_shapes, (jnp.inf, jnp.inf, False, 0.0, 0.0)))
        fs, m = found_shapes, pts.shape[1]
        shapes = ((2, k), (2, k), (2, k, m)) + tuple(o.shape for o in fs[3:])  # k worst, not a chunk's rows
        none = _Found(*(vary(jnp.full(sh, f, o.dtype)) for sh, o, f in
                        zip(shapes, fs, (jnp.inf, _LAST, 0.0, 0, False, 0.0, jnp.inf, _LAST, 0.0))))

        def body(i, state):
            rows, found = state
            # given rows exist for the first P rows (a call that gives rows asks for no more)
            new_rows, new = compute(i, jax.lax.dynamic_slice_in_dim(pts, jnp.minimum(i * chunk, P - chunk), chunk))
            rows = tuple(jax.lax.dynamic_update_index_in_dim(o, v, jnp.minimum(i, Cp), 0) for o, v in zip(rows, new_rows))
            # a row of the chunk enters a family's worst only if it comes before the
            # last one kept, by (value, row); the chunk's rows come after every row kept,
            # so after the first chunks most skip the selection (the same result)
            last = jnp.maximum(count - 1, 0)
            v_last, r_last = found.values[:, last][:, None], found.rows[:, last][:, None]
            enters = (new.values < v_last) | ((new.values == v_last) & (new.rows < r_last))
            low = jax.lax.cond((count > 0) & jnp.any(enters), lambda: _merge_low(
                found, _pick(new, jnp.clip(n_low, 0, kc), kc, vary), count, k, vary), lambda: tuple(found[:3]))
            return rows, _Found(*low, *_merge_rest(found, new))

        rows, found = jax.lax.fori_loop(0, (todo + chunk - 1) // chunk, body, (rows0, none))
        return tuple(o[:Cp].reshape((P,) + o.shape[2:]) for o in rows), jax.tree.map(lambda x: x[None], found)

    specs = (PartitionSpec(),) * 11
    sharded = jax.shard_map(local, mesh=mesh, in_specs=specs, out_specs=PartitionSpec("batch"))

    @host_jit
    def run(robot, scenario, key, lo, hi, j0, n, n_plain, pts, use_pts, n_low):
        (act, clear, reached, force, qs), per_device = sharded(robot, scenario, key, lo, hi, j0, n, n_plain, pts,
                                                               use_pts, n_low)
        found = jax.tree.map(lambda x: x[0], per_device)
        for d in range(1, n_dev):  # the devices' rows in device order
            found = _merge(found, jax.tree.map(lambda x: x[d], per_device), jnp.clip(n_low, 0, k), k)
        return Rows(act[:P], clear[:P], reached[:P], force[:P], qs[:P], found.values, found.points, found.n_bad,
                    found.reached, found.force, found.worst, found.worst_q)

    run.block, run.pts, run.zeros = B, P, {}
    return run


def _zeros(run, m: int, dtype):
    """``run``'s stand-in for the given rows of a call that draws, (P, m) zeros kept on
    the devices (not sent with every call)."""
    key = (m, np.dtype(dtype).str)
    if key not in run.zeros:
        run.zeros[key] = jnp.asarray(np.zeros((run.pts, m), dtype), dtype=dtype)  # uncommitted: the numpy rows' executable
    return run.zeros[key]


def _dtype(robot):
    return np.dtype(jax.dtypes.canonicalize_dtype(robot.dtype))


def rows_calls(robot, scenario, n: int, *, pts=None, key=None, lo=None, hi=None, j0: int = 0,
               n_plain: int | None = None, n_low: int = 1, chunk: int = CHUNK, k: int = TOP_K,
               devices: tuple | None = None):
    """The arguments of the :func:`rows_fn` calls that evaluate ``n`` rows: the given
    ``pts`` (n, 3n), or samples ``j0 .. j0 + n - 1`` of ``[lo, hi]`` with ``key``, those
    from ``n_plain`` on moved onto the aligned set, each call reducing to its ``n_low``
    worst rows per family. Returns ``(run, [args, ...])`` (NumPy inputs: they go to
    their shards directly)."""
    run = rows_fn(chunk, k, devices)
    dtype = _dtype(robot)
    m = 3 * robot.n_segments
    use_pts = pts is not None
    if use_pts:
        pts = np.asarray(pts, dtype=dtype)
        key, lo, hi = np.zeros((2,), np.uint32), np.zeros((m,), dtype), np.zeros((m,), dtype)
        size, zeros = run.pts, np.zeros((run.pts, m), dtype)
    else:
        key = np.asarray(key, dtype=np.uint32)
        lo, hi = np.asarray(lo, dtype=dtype), np.asarray(hi, dtype=dtype)
        size = run.block
    n_plain = n if n_plain is None else n_plain
    calls = []
    for c0 in range(0, n, size):
        c = min(size, n - c0)
        if use_pts:
            block = zeros.copy()
            block[:c] = pts[c0:c0 + c]
        else:
            block = _zeros(run, m, dtype)
        calls.append((robot, scenario, key, lo, hi, np.uint32(j0 + c0), np.int32(c), np.int32(n_plain - c0),
                      block, np.bool_(use_pts), np.int32(n_low)))
    return run, calls


def eval_points(robot, scenario, qs):
    """:func:`point_eval` of configurations (k, 3n) by the rows executable: host (act,
    clear, reached, force), (k,) each and reached (k, n_t + 1)."""
    qs = np.asarray(qs)
    k = qs.shape[0]
    return _gathered(*rows_calls(robot, scenario, k, pts=qs), ("act", "clear", "reached", "force"))


def sample_points(robot, scenario, key, lo, hi, n: int):
    """Samples ``0 .. n - 1`` of ``[lo, hi]`` (:func:`pccjax._src.feasibility.sampling.uniform_in_box`)
    and their :func:`point_eval`: host (qs (n, 3n), act, clear, reached, force)."""
    return _gathered(*rows_calls(robot, scenario, n, key=key, lo=lo, hi=hi), ("qs", "act", "clear", "reached", "force"))


def _gathered(run, calls, fields):
    """Runs the rows executable's ``calls`` and joins each field's rows on the host
    (each call's first ``n`` rows, its argument 6)."""
    outs = [run(*a) for a in calls]
    return tuple(np.concatenate([np.asarray(getattr(o, f))[: int(a[6])] for o, a in zip(outs, calls)]) for f in fields)


PGD_STARTS = 2  # starts per call of the gradient search: one executable for every caller


@jax.jit
def pgd(robot, scenario, lower, upper, starts, families, eta0, eta1, steps):
    """Projected sign-gradient descent of each start's family margin; returns the best
    (value, configuration) seen along each path and the gradient at the start:
    (S,), (S, 3n), (S, 3n).

    ``steps`` is traced (a while loop), so the slab tests of the growth and the searches
    of the certification share one executable per scenario shape; callers
    pass :data:`PGD_STARTS` starts (see :func:`pgd_search`). Step k of ``steps``
    moves by ``eta0 (eta1 / eta0)^(k / (steps - 1))`` of the box's widths.

    Work per start: ``max(steps, 1)`` value-and-gradients (the first at the start,
    whose value begins the best seen and whose gradient is returned) and one value
    (the last point). :func:`pccjax.grow_box` charges ``steps + 1`` value-and-gradients,
    as for the earlier form of this loop, which evaluated the start once more before
    it (the loop's body is the graph's one value-and-gradient: about a fifth less to
    compile; the same results bit for bit). ``families`` is batched, so
    ``lax.switch`` runs both families' branches for every start: a value-and-gradient
    costs about two to three margin evaluations (``pccjax._src.feasibility.grow.EVALUATION_COSTS``).
    """
    width = upper - lower
    span = jnp.maximum(steps - 1, 1).astype(lower.dtype)
    value = [functools.partial(_family_min, robot, scenario, family=f) for f in (0, 1)]
    value_grad = [jax.value_and_grad(v) for v in value]

    def one(q0, fam):
        def body(k, carry):
            q, best_v, best_q, g0 = carry
            v, g = jax.lax.switch(fam, value_grad, q)
            first = k == 0  # at the start: its value and gradient
            better = first | (v < best_v)
            best_v, best_q = jnp.where(better, v, best_v), jnp.where(better, q, best_q)
            g0 = jnp.where(first, g, g0)
            g = jnp.where(jnp.isfinite(g), g, 0.0)
            eta = eta0 * (eta1 / eta0) ** (k.astype(lower.dtype) / span)
            q = jnp.where(steps > 0, jnp.clip(q - eta * width * jnp.sign(g), lower, upper), q)  # steps = 0: stay
            return q, best_v, best_q, g0

        init = (q0, jnp.asarray(jnp.inf, q0.dtype), q0, jnp.zeros_like(q0))
        q, best_v, best_q, g0 = jax.lax.fori_loop(0, jnp.maximum(steps, 1), body, init)
        v_last = jax.lax.switch(fam, value, q)
        better = v_last < best_v
        return jnp.where(better, v_last, best_v), jnp.where(better, q, best_q), g0

    return jax.vmap(one)(starts, families)


def pgd_search(robot, scenario, lower, upper, starts, families, eta0, eta1, steps: int):
    """:func:`pgd` over any number of starts, :data:`PGD_STARTS` per call (the last
    call padded by repeating its last start; the padding on the host, so that no call
    site compiles executables of its own): host arrays (S,), (S, 3n) and the gradients
    at the starts (S, 3n)."""
    dtype = _dtype(robot)
    lower, upper = np.asarray(lower, dtype=dtype), np.asarray(upper, dtype=dtype)
    starts, families = np.asarray(starts, dtype=dtype), np.asarray(families, dtype=np.int32)
    S = starts.shape[0]
    out = []
    for s0 in range(0, S, PGD_STARTS):
        st, fa = starts[s0:s0 + PGD_STARTS], families[s0:s0 + PGD_STARTS]
        pad = PGD_STARTS - st.shape[0]
        if pad:
            st, fa = np.concatenate([st, np.repeat(st[-1:], pad, 0)]), np.concatenate([fa, np.repeat(fa[-1:], pad)])
        res = pgd(robot, scenario, lower, upper, st, fa, eta0, eta1, steps)
        out.append([np.asarray(r, dtype=np.float64)[:PGD_STARTS - pad] for r in res])
    return tuple(np.concatenate(parts) for parts in zip(*out))


def slab_samples(robot, scenario, key, lo, hi, *, n: int):
    """n samples of a box: (worst margin, where, the worst sample of each family
    (2, 3n), reached (n_t,)) as host values. The first ``n - n // 4`` are uniform, the
    last ``n // 4`` uniform samples moved onto the aligned set (:func:`aligned_sample`),
    which uniform samples in 3n dimensions rarely come near. Evaluated by the rows
    executable (:func:`rows_fn`), in calls of its block size."""
    run, calls = rows_calls(robot, scenario, n, key=key, lo=lo, hi=hi, n_plain=n - n // 4)
    w, q, starts, reached = np.inf, None, [None, None], None
    first = [np.inf, np.inf]
    for a in calls:
        o = run(*a)
        ow = float(o.worst)
        if q is None or ow < w:  # the first row of the smallest value, over the calls in order
            w, q = ow, np.asarray(o.worst_q)
        lv, lp = np.asarray(o.low_values)[:, 0], np.asarray(o.low_points)[:, 0]
        for f in (0, 1):
            if starts[f] is None or lv[f] < first[f]:
                first[f], starts[f] = lv[f], lp[f]
        r = np.asarray(o.reached_any)
        reached = r if reached is None else reached | r
    return w, q, np.stack(starts), reached[:-1]


def slab_test(robot, scenario, key, lo, hi, n: int, pgd_steps: int):
    """Test of a box by n samples, then ``pgd_steps`` projected-gradient steps from the
    worst sample of each constraint family: (worst margin, where, reached (n_t,)) as
    host values. Work: ``n`` margin evaluations, and with ``pgd_steps > 0`` two
    searches of :func:`pgd` (``pgd_steps`` value-and-gradients and one value each;
    :func:`pccjax.grow_box` charges ``pgd_steps + 1``, see :func:`pgd`)."""
    w, q, starts, reached = slab_samples(robot, scenario, key, lo, hi, n=n)
    w, q = float(w), np.asarray(q, dtype=np.float64)
    if pgd_steps:
        v, qp, _ = pgd_search(robot, scenario, lo, hi, starts, np.array([0, 1], dtype=np.int32), 0.5, 1e-3,
                              pgd_steps)  # one start per family
        k = int(np.argmin(v))
        if v[k] < w:
            w, q = float(v[k]), qp[k]
    return w, q, np.asarray(reached)
