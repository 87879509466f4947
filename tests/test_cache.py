"""The CLI's persistent compilation cache: a per-user folder, off on request, and an
already configured folder (the test suite's) kept."""

import os
import subprocess
import sys

import jax

from pccjax._cache import default_cache_dir, enable_compilation_cache


def test_a_configured_cache_is_kept(monkeypatch):
    monkeypatch.delenv("PCCJAX_NO_CACHE", raising=False)
    current = jax.config.jax_compilation_cache_dir
    if current:  # the suite's own folder (tests/conftest.py)
        assert str(enable_compilation_cache()) == current
    monkeypatch.setenv("PCCJAX_NO_CACHE", "1")
    assert enable_compilation_cache() is None


def test_default_folder(monkeypatch, tmp_path):
    monkeypatch.delenv("PCCJAX_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert default_cache_dir() == tmp_path / "pccjax" / "xla"
    monkeypatch.setenv("PCCJAX_CACHE_DIR", str(tmp_path / "mine"))
    assert default_cache_dir() == tmp_path / "mine"


def test_cache_is_written_and_reused_in_a_fresh_process(tmp_path):
    code = ("import jax, jax.numpy as jnp\n"
            "from pccjax._cache import enable_compilation_cache\n"
            "d = enable_compilation_cache(min_compile_time_s=0.0)\n"
            "print(d)\n"
            "jax.jit(lambda x: jnp.sin(x) * 3.0 + x ** 2)(jnp.arange(7.0)).block_until_ready()\n")
    env = {k: v for k, v in os.environ.items() if k not in ("JAX_COMPILATION_CACHE_DIR", "PCCJAX_NO_CACHE")}
    env["PCCJAX_CACHE_DIR"] = str(tmp_path / "c")
    for _ in range(2):
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
        assert out.returncode == 0, out.stderr[-2000:]
        assert out.stdout.strip().splitlines()[-1] == str(tmp_path / "c")
    assert any((tmp_path / "c").iterdir())
