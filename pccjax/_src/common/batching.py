"""Batched evaluation over all devices, in cache-sized chunks.

XLA on CPU runs one computation largely on one core and materialises every
intermediate of a ``vmap`` over the whole batch. :func:`batched` shards the batch
over ``jax.devices()`` (host devices on CPU:
``XLA_FLAGS=--xla_force_host_platform_device_count=N``; GPUs as they are) and,
on each device, maps ``vmap`` over chunks with ``lax.map`` so intermediates stay
in cache. Results are identical to ``jax.vmap(fn)`` (same per-sample arithmetic).
"""

from __future__ import annotations

import concurrent.futures
import functools
import os
from typing import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, PartitionSpec


# XLA:CPU options of the library's own executables called from the host (the Alg. 1 and
# Alg. 2 evaluators, certify_box, simulate): the loop emitters instead of the fusion
# emitters, and no YNNPACK library fusions. These graphs of small elementwise
# operations over a batch compile and run faster with them, with the same verdicts and
# the margins equal to round-off (the emitters order some operations differently;
# tests/test_feasible.py). Only for executables the library compiles itself and calls
# from the host, on CPU (JAX refuses options on a nested jit).
CPU_COMPILER_OPTIONS = {"xla_cpu_use_fusion_emitters": False, "xla_cpu_experimental_ynn_fusion_type": ""}


def compiler_options(devices: Sequence[jax.Device] | None = None) -> dict | None:
    """:data:`CPU_COMPILER_OPTIONS` when every device (default ``jax.devices()``) is a
    CPU, else None (XLA's defaults).

    The library uses them for the executables it compiles itself; pass them to your
    own top-level jit of a simulation or its gradient on CPU as well:
    ``jax.jit(f, compiler_options=pccjax.compiler_options())`` or
    ``jax.jit(f).lower(*args).compile(compiler_options=pccjax.compiler_options())``
    (``benchmarks/bench_sim.py`` times both)."""
    devs = list(devices) if devices is not None else jax.devices()
    return dict(CPU_COMPILER_OPTIONS) if all(d.platform == "cpu" for d in devs) else None


def host_threads(devices: Sequence[jax.Device] | None = None) -> int:
    """Host threads the library's batched evaluators split a batch over.

    XLA on CPU runs one computation largely on one core, and JAX releases the GIL
    while it runs: with one CPU device (a plain process), evaluating parts of a batch
    from several Python threads uses the other cores. ``PCCJAX_THREADS`` sets the
    count (1 turns it off); default ``os.cpu_count()`` (at most 16) with one CPU device,
    1 with several devices (they are sharded over instead) or on an accelerator.
    """
    env = os.environ.get("PCCJAX_THREADS")
    if env is not None:
        try:
            t = int(env)
        except ValueError:
            raise ValueError(f"PCCJAX_THREADS: expected a positive integer, got {env!r}") from None
        if t < 1:
            raise ValueError(f"PCCJAX_THREADS: expected a positive integer, got {env!r}")
        return t
    devs = list(devices) if devices is not None else jax.devices()
    if len(devs) != 1 or devs[0].platform != "cpu":
        return 1
    return max(1, min(os.cpu_count() or 1, 16))


_POOL: dict = {}


def thread_map(fn: Callable, items: Sequence, threads: int) -> list:
    """``[fn(x) for x in items]``, from up to ``threads`` host threads (in order)."""
    if threads <= 1 or len(items) <= 1:
        return [fn(x) for x in items]
    pool = _POOL.get(threads)
    if pool is None:
        pool = _POOL[threads] = concurrent.futures.ThreadPoolExecutor(threads, thread_name_prefix="pccjax")
    return list(pool.map(fn, items))


def host_jit(fun: Callable, **jit_kwargs) -> Callable:
    """``jax.jit(fun, **jit_kwargs)`` that compiles with :func:`compiler_options` when
    called from the host on CPU.

    Under a transformation (a tracer among the arguments) it is the plain jit, so the
    enclosing ``jit`` decides; so it is inside an enclosing jit with concrete
    arguments too (JAX refuses compiler options on a nested jit). Results agree with
    the plain jit to round-off.
    """
    plain = jax.jit(fun, **jit_kwargs)
    tuned = {}

    @functools.wraps(fun)
    def call(*args, **kwargs):
        options = compiler_options()
        if options is None or any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves((args, kwargs))):
            return plain(*args, **kwargs)
        key = tuple(sorted(options.items()))
        if key not in tuned:
            tuned[key] = jax.jit(fun, compiler_options=options, **jit_kwargs)
        try:
            return tuned[key](*args, **kwargs)
        except ValueError as e:  # inside an enclosing jit with concrete arguments
            if "top-level" not in str(e):
                raise
            return plain(*args, **kwargs)

    return call


def batched(
    fn: Callable,
    in_axes: int | None | Sequence[int | None] = 0,
    *,
    chunk_size: int = 2048,
    devices: Sequence[jax.Device] | None = None,
) -> Callable:
    """Vectorizes a one-sample function over a leading batch axis, on all devices.

    Args:
      fn: function of one sample; positional arguments only; returns a pytree.
      in_axes: ``0`` (batched) or ``None`` (broadcast, e.g. the robot) per
        positional argument, or one value for all. Batched arguments are pytrees
        whose leaves share the leading batch dimension B.
      chunk_size: samples per ``vmap`` chunk on each device (a static int > 0).
      devices: the devices to shard over; default ``jax.devices()``.

    Returns:
      A jitted function of the same arguments returning ``fn``'s outputs stacked
      along a leading axis of size B.
    """
    if not isinstance(chunk_size, int) or chunk_size < 1:
        raise ValueError(f"chunk_size: must be a positive int, got {chunk_size!r}")
    devs = list(devices) if devices is not None else jax.devices()
    mesh = Mesh(np.array(devs), ("batch",))
    n_dev = len(devs)

    def run(*args):
        axes = (in_axes,) * len(args) if not isinstance(in_axes, (tuple, list)) else tuple(in_axes)
        if len(axes) != len(args):
            raise ValueError(f"in_axes: expected {len(args)} entries, got {len(axes)}")
        sizes = {
            leaf.shape[0]
            for a, ax in zip(args, axes)
            if ax == 0
            for leaf in jax.tree.leaves(a)
        }
        if len(sizes) != 1:
            raise ValueError(f"batched arguments must share one leading dimension, got {sorted(sizes)}")
        (size,) = sizes
        pad = (-size) % n_dev
        padded = tuple(
            jax.tree.map(lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], pad, axis=0)]) if pad else x, a)
            if ax == 0
            else a
            for a, ax in zip(args, axes)
        )
        specs = tuple(PartitionSpec("batch") if ax == 0 else PartitionSpec() for ax in axes)

        def local(*local_args):
            mapped = tuple(a for a, ax in zip(local_args, axes) if ax == 0)
            fixed = {i: a for i, (a, ax) in enumerate(zip(local_args, axes)) if ax != 0}

            def one(xs):
                it = iter(xs)
                full = [fixed[i] if i in fixed else next(it) for i in range(len(axes))]
                return fn(*full)

            per_device = (size + pad) // n_dev
            return jax.lax.map(one, mapped, batch_size=min(chunk_size, per_device))

        out = jax.shard_map(local, mesh=mesh, in_specs=specs, out_specs=PartitionSpec("batch"))(*padded)
        return jax.tree.map(lambda x: x[:size], out) if pad else out

    return jax.jit(run)


def zeros_along(t, anchor):
    """Zeros shaped like the pytree ``t`` that formally depend on the array ``anchor``
    (a ``select`` that XLA folds away): under ``vmap`` they are batched when ``anchor``
    is, and under ``jvp`` they carry a tangent, so a ``lax.scan`` whose carry they
    initialise is batched (differentiated) in one pass instead of tracing its body
    again in the fixpoint of the scan's batching (JVP) rule. The values are zeros."""
    a = jnp.ravel(anchor)[0]
    ones = lambda x: jnp.ones(jnp.shape(x), bool)
    return jax.tree.map(lambda x: jax.lax.select(ones(x), jnp.zeros_like(x), jnp.broadcast_to(a.astype(x.dtype), jnp.shape(x))), t)
