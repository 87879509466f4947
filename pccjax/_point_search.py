"""Point evaluations and the projected-gradient search for a box's worst margin, shared by
the certification (:mod:`pccjax._certify`) and the box growth (:mod:`pccjax._grow`),
and the growth's slab test (samples of a box, then the gradient search).

Both evaluate configurations with the differentiable margins of
:func:`pccjax.config_margins` and reduce them to two constraint families: 0, the
actuation margin (N m), and 1, the obstacle clearance (m). Their scales differ, so the
gradient search takes scale-free steps: ``q <- clip(q - eta_k (q_ub - q_lb) *
sign(grad m(q)))``, ``eta_k`` decreasing geometrically.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from ._margins import config_margins
from ._sampling import aligned_sample, uniform_in_box
from ._robot import Robot
from ._scenario import Scenario, bucket_size

def point_eval(robot: Robot, scenario: Scenario, q):
    """(actuation min, clearance min, reached (n_t + 1,), required force max [N]) of one
    configuration.

    The extra always-True reached column keeps the output non-empty without targets
    (``lax.map`` with a batch size fails on zero-size outputs).
    """
    m = config_margins(robot, scenario, q)
    act = jnp.min(m.actuation)
    clear = jnp.min(m.clearance, initial=jnp.inf)
    reached = jnp.concatenate([m.target >= 0, jnp.ones((1,), bool)])
    return act, clear, reached, jnp.max(m.max_force)


def _family_min(robot, scenario, q, family: int):
    act, clear, _, _ = point_eval(robot, scenario, q)
    return act if family == 0 else clear


_points_jit = jax.jit(jax.vmap(point_eval, in_axes=(None, None, 0)))


def eval_points(robot, scenario, qs):
    """:func:`point_eval` of a few configurations (k, 3n), the rows padded to a
    power of two >= 16 (one executable for any k up to 16): host (act, clear, reached, force)."""
    k = qs.shape[0]
    pad = max(16, bucket_size(k)) - k
    x = jnp.asarray(qs, dtype=robot.dtype)
    x = jnp.concatenate([x, jnp.repeat(x[-1:], pad, axis=0)]) if pad else x
    return tuple(np.asarray(v)[:k] for v in _points_jit(robot, scenario, x))




PGD_STARTS = 2  # starts per call of the gradient search: one executable for every caller


@jax.jit
def pgd(robot, scenario, q_lb, q_ub, starts, families, eta0, eta1, steps):
    """Projected sign-gradient descent of each start's family margin; returns the best
    (value, configuration) seen along each path and the gradient at the start:
    (S,), (S, 3n), (S, 3n).

    ``steps`` is traced (a while loop), so the slab tests of the growth and the searches
    of the certification share one executable per scenario shape; callers
    pass :data:`PGD_STARTS` starts (see :func:`pgd_search`). Step k of ``steps``
    moves by ``eta0 (eta1 / eta0)^(k / (steps - 1))`` of the box's widths.

    Work per start (what :func:`pccjax.grow_box` counts): ``steps + 1``
    value-and-gradients (two at the start: before the loop and in its first
    iteration; one at each of the next ``steps - 1`` points) and one value (the last
    point). ``families`` is batched, so ``lax.switch`` runs both families'
    branches for every start: a value-and-gradient costs about two to three margin
    evaluations (``pccjax._grow.EVALUATION_COSTS``).
    """
    width = q_ub - q_lb
    span = jnp.maximum(steps - 1, 1).astype(q_lb.dtype)
    value = [functools.partial(_family_min, robot, scenario, family=f) for f in (0, 1)]
    value_grad = [jax.value_and_grad(v) for v in value]

    def one(q0, fam):
        def body(k, carry):
            q, best_v, best_q = carry
            v, g = jax.lax.switch(fam, value_grad, q)
            better = v < best_v
            best_v, best_q = jnp.where(better, v, best_v), jnp.where(better, q, best_q)
            g = jnp.where(jnp.isfinite(g), g, 0.0)
            eta = eta0 * (eta1 / eta0) ** (k.astype(q_lb.dtype) / span)
            q = jnp.clip(q - eta * width * jnp.sign(g), q_lb, q_ub)
            return q, best_v, best_q

        v0, g0 = jax.lax.switch(fam, value_grad, q0)
        q, best_v, best_q = jax.lax.fori_loop(0, steps, body, (q0, v0, q0))
        v_last = jax.lax.switch(fam, value, q)
        better = v_last < best_v
        return jnp.where(better, v_last, best_v), jnp.where(better, q, best_q), g0

    return jax.vmap(one)(starts, families)


def pgd_search(robot, scenario, q_lb, q_ub, starts, families, eta0, eta1, steps: int):
    """:func:`pgd` over any number of starts, :data:`PGD_STARTS` per call (the last
    call padded by repeating its last start): host arrays (S,), (S, 3n) and the
    gradients at the starts (S, 3n)."""
    S = starts.shape[0]
    out = []
    for s0 in range(0, S, PGD_STARTS):
        st, fa = starts[s0:s0 + PGD_STARTS], families[s0:s0 + PGD_STARTS]
        pad = PGD_STARTS - st.shape[0]
        if pad:
            st, fa = jnp.concatenate([st, jnp.repeat(st[-1:], pad, 0)]), jnp.concatenate([fa, jnp.repeat(fa[-1:], pad)])
        res = pgd(robot, scenario, q_lb, q_ub, st, fa, eta0, eta1, steps)
        out.append([np.asarray(r, dtype=np.float64)[:PGD_STARTS - pad] for r in res])
    return tuple(np.concatenate(parts) for parts in zip(*out))


@functools.partial(jax.jit, static_argnames=("n",))
def slab_samples(robot, scenario, key, lo, hi, *, n: int):
    """n samples of a box: (worst margin, where, the worst sample of each family
    (2, 3n), reached (n_t,)). The first ``n - n // 4`` are uniform, the last
    ``n // 4`` uniform samples moved onto the aligned set (:func:`aligned_sample`),
    which uniform samples in 3n dimensions rarely come near."""
    j = jnp.arange(n, dtype=jnp.uint32)
    qs = jax.vmap(lambda jj: uniform_in_box(key, jj, lo, hi))(j)
    n_aligned = n // 4
    if n_aligned:
        tail = jax.vmap(lambda q: aligned_sample(q, lo, hi))(qs[n - n_aligned:])
        qs = jnp.concatenate([qs[: n - n_aligned], tail])
    act, clear, reached, _ = jax.vmap(lambda q: point_eval(robot, scenario, q))(qs)
    worst = jnp.minimum(act, clear)
    i = jnp.argmin(worst)
    starts = jnp.stack([qs[jnp.argmin(act)], qs[jnp.argmin(clear)]])
    return worst[i], qs[i], starts, jnp.any(reached, axis=0)[:-1]


def slab_test(robot, scenario, key, lo, hi, n: int, pgd_steps: int):
    """Test of a box by n samples, then ``pgd_steps`` projected-gradient steps from the
    worst sample of each constraint family: (worst margin, where, reached (n_t,)) as
    host values. Work: ``n`` margin evaluations, and with ``pgd_steps > 0`` two
    searches of :func:`pgd` (``pgd_steps + 1`` value-and-gradients and one value each)."""
    w, q, starts, reached = slab_samples(robot, scenario, key, lo, hi, n=n)
    w, q = float(w), np.asarray(q, dtype=np.float64)
    if pgd_steps:
        v, qp, _ = pgd_search(robot, scenario, lo, hi, starts, jnp.array([0, 1], dtype=jnp.int32), 0.5, 1e-3,
                              pgd_steps)  # one start per family
        k = int(np.argmin(v))
        if v[k] < w:
            w, q = float(v[k]), qp[k]
    return w, q, np.asarray(reached)
