"""A float32 run (x64 off) prints no dtype warning."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_feasible_float32_prints_no_warning(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "JAX_ENABLE_X64"}
    out = subprocess.run([sys.executable, "-W", "error::UserWarning", "-m", "pccjax.cli", "feasible", "--scenario",
                          str(ROOT / "experiments" / "scenarios" / "wall_target.toml"), "--float32", "--size", "small",
                          "--out", str(tmp_path / "f32")], env=env, capture_output=True, text=True, cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "Warning" not in out.stderr, out.stderr[-3000:]


FLOAT32_TENDONS = """
import numpy as np, jax.numpy as jnp, pccjax
routes = [dict(anchor=1, angle=0.4, distance=0.012), dict(anchor=3, angle=-2.0, distance=0.01)]
r = pccjax.make_robot(3, rest_length=[0.3, 0.2, 0.1], mass=[0.1, 0.05, 0.02], bend_stiffness=[0.05, 0.03, 0.01],
                      axial_stiffness=1e2, lower=(0.0, 0.0, -0.05), tendons=routes, actuation="pressure",
                      force_bound=30.0, delta=0.01)
assert r.dtype == np.float32
eq = pccjax.static_equilibrium(r, jnp.asarray(np.r_[np.full(12, 0.3), 1.0, 2.0], np.float32))
assert pccjax.Status.of(eq.status) == pccjax.Status.CONVERGED, eq.status
m = pccjax.config_margins(r, pccjax.make_scenario(r), eq.q)
assert m.tensions.dtype == np.float32 and np.all(np.asarray(m.actuation) > 0.01), m
assert np.allclose(m.tensions, [1.0, 2.0], atol=1e-3), m.tensions
print("ok")
"""


@pytest.mark.slow
def test_tendon_equilibrium_and_margins_in_float32():
    """float32 (x64 off, its own process): the equilibrium converges (its tolerance is
    raised to the dtype's resolution) and the margin's LP finds the tensions that hold it."""
    env = {k: v for k, v in os.environ.items() if k != "JAX_ENABLE_X64"}
    out = subprocess.run([sys.executable, "-c", FLOAT32_TENDONS], env=env, capture_output=True, text=True)
    assert out.returncode == 0 and "ok" in out.stdout, out.stderr[-3000:]
