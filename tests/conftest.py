"""Test set-up: float64 everywhere, loud rank promotion, quick XLA compiles.

The suite is dominated by XLA compilation; the tests check numbers, not speed, so
the CPU backend's optimisation level is lowered (about 3x faster to compile,
results within an ulp of the default). Benchmarks use the default level.
"""

import os

if "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_backend_optimization_level=0").strip()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")
