"""Scenarios whose obstacle counts fall in the same bucket share every executable of
the feasibility entry points: after one scenario, a second one compiles nothing new,
and one in another bucket does compile its margins anew (so the count is not vacuous).

Run in a fresh process with the persistent compilation cache off, counting XLA
backend compilations through ``jax.monitoring``."""

import json
import os
import subprocess
import sys
import textwrap

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

SCRIPT = textwrap.dedent(
    """
    import json, sys
    import jax
    jax.config.update("jax_enable_x64", True)
    jax.config.update("jax_enable_compilation_cache", False)
    import jax.numpy as jnp
    import pccjax as p

    compiles = []
    jax.monitoring.register_event_duration_secs_listener(
        lambda event, secs, **kw: compiles.append(secs)
        if event == "/jax/core/compile/backend_compile_duration" else None)

    robot = p.paper_robot()


    def scenario(n_obstacles):
        obstacles = [([0.5 + 2 * i, -0.2, 0.0], [0.9 + 2 * i, 0.2, 2.0]) for i in range(n_obstacles)]
        return p.make_scenario(robot, obstacles=obstacles, spheres=[([0.0, -0.8, 1.5], 0.3)],
                               targets=[([-1.0, -0.2, 1.5], [-0.6, 0.2, 2.0])])

    box = p.Box(jnp.array([0.0, 0.1, -0.2] * 3),
                jnp.array([1.0, 0.6, 0.0] * 3))

    def run(sc, everything=True):
        before = len(compiles)
        key = jax.random.key(0)
        jax.block_until_ready(p.config_margins(robot, sc, box.lower))
        if not everything:
            return len(compiles) - before
        jax.block_until_ready(p.check_inclusion(key, robot, sc, box, n_check=4096))
        jax.block_until_ready(p.find_feasible_box(key, robot, sc, options=p.FindBoxOptions(n_trials=64, n_check=64)))
        jax.block_until_ready(p.certify_box(key, robot, sc, box, options=p.CertifyOptions(n_samples=4096, block_size=4096, n_starts=2, n_pgd_steps=5)))
        return len(compiles) - before

    print(json.dumps(dict(first=run(scenario(3)), same_bucket=run(scenario(4)), other_bucket=run(scenario(5), everything=False))))
    """
)


@pytest.mark.slow  # 29 s (tier time)
def test_a_scenario_in_the_same_bucket_compiles_nothing_new():
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""), PCCJAX_NO_CACHE="1")
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    out = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    counts = json.loads(out.stdout.strip().splitlines()[-1])
    assert counts["first"] > 0  # the counter sees compilations
    assert counts["same_bucket"] == 0, counts  # 3 and 4 obstacles: one bucket of 4
    assert counts["other_bucket"] > 0, counts  # 5 obstacles: a bucket of 8
