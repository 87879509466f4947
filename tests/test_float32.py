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
