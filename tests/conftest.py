"""Test set-up: float64 everywhere, loud rank promotion, quick XLA compiles, shared cache.

The suite is dominated by XLA compilation; the tests check numbers, not speed, so
the CPU backend's optimisation level is lowered (about 3x faster to compile,
results within an ulp of the default). Benchmarks use the default level.
"""

import os
import shutil
import tempfile

if "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_backend_optimization_level=0").strip()

# One persistent compilation cache per test run, shared by the xdist workers (they
# inherit the environment of the controlling process, which imports this file first)
# and by the notebook kernels: an executable compiled once (e.g. the tracking rollout
# of the experiments) is loaded, not recompiled, by the next process that needs it.
# The directory is new for every run (a clean checkout starts cold) and removed at
# the end; set JAX_COMPILATION_CACHE_DIR to keep one.
_OWN_CACHE = "JAX_COMPILATION_CACHE_DIR" not in os.environ
if _OWN_CACHE:
    os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="pccjax-test-xla-cache-")
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "1.0")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")


def pytest_sessionfinish(session, exitstatus):
    # the controlling process (not an xdist worker) removes the cache it created
    if _OWN_CACHE and not hasattr(session.config, "workerinput"):
        shutil.rmtree(os.environ["JAX_COMPILATION_CACHE_DIR"], ignore_errors=True)
