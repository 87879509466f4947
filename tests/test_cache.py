"""The CLI's persistent compilation cache: a per-user folder, off on request, and an
already configured folder (the test suite's) kept."""

import json
import os
import subprocess
import sys

import jax

from pccjax._src.app.cache import default_cache_dir, enable_compilation_cache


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


_CACHE_EVENTS = ("/jax/compilation_cache/compile_requests_use_cache", "/jax/compilation_cache/cache_hits",
                 "/jax/compilation_cache/cache_misses")


def test_cache_is_written_and_reused_in_a_fresh_process(tmp_path):
    """Two fresh processes compile the same function with the cache of
    enable_compilation_cache: the first misses and writes (jax.monitoring's cache
    events; every request a miss), the second finds every executable in the cache (as
    many hits as the first had requests, no miss, nothing compiled, no file added or
    changed), with the same result."""
    code = ("import json, jax, jax.numpy as jnp\n"
            "from jax import monitoring\n"
            "from pccjax._src.app.cache import enable_compilation_cache\n"
            f"counts = dict.fromkeys({_CACHE_EVENTS!r}, 0)\n"
            "def seen(event, **kw):\n"
            "    if event in counts: counts[event] += 1\n"
            "monitoring.register_event_listener(seen)\n"
            "d = enable_compilation_cache(min_compile_time_s=0.0)\n"
            "print(d)\n"
            "y = jax.jit(lambda x: jnp.sin(x) * 3.0 + x ** 2)(jnp.arange(7.0)).block_until_ready()\n"
            "print(json.dumps(dict(counts=counts, y=y.tolist())))\n")
    env = {k: v for k, v in os.environ.items() if k not in ("JAX_COMPILATION_CACHE_DIR", "PCCJAX_NO_CACHE")}
    env["PCCJAX_CACHE_DIR"] = str(tmp_path / "c")
    runs, files = [], []
    for _ in range(2):
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
        assert out.returncode == 0, out.stderr[-2000:]
        lines = out.stdout.strip().splitlines()
        assert lines[-2] == str(tmp_path / "c")
        runs.append(json.loads(lines[-1]))
        files.append({f.name: f.read_bytes() for f in (tmp_path / "c").iterdir() if f.name.endswith("-cache")})
    assert any((tmp_path / "c").iterdir())
    (first, second), (requests, hits, misses) = [r["counts"] for r in runs], _CACHE_EVENTS
    assert first[requests] >= 1 and first[misses] == first[requests] and first[hits] == 0, first
    assert second[hits] == first[requests] and second[misses] == 0 and second[requests] == first[requests], second
    assert len(files[0]) == first[misses] and files[1] == files[0]
    assert runs[1]["y"] == runs[0]["y"]
