"""JAX's persistent compilation cache for the command line and the experiments.

``pccjax reproduce`` and the other commands spend much of their time compiling the
same executables on every run. :func:`enable_compilation_cache` points JAX's
persistent cache at a per-user folder, so that a second run loads them instead.
The CLI calls it unless ``--no-cache`` is given or ``PCCJAX_NO_CACHE`` is set; a
``JAX_COMPILATION_CACHE_DIR`` already set (e.g. by the test suite) is left alone.
"""

from __future__ import annotations

import os
from pathlib import Path


def default_cache_dir() -> Path:
    """``$PCCJAX_CACHE_DIR``, else ``$XDG_CACHE_HOME/pccjax/xla`` (``~/.cache/pccjax/xla``)."""
    env = os.environ.get("PCCJAX_CACHE_DIR")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "pccjax" / "xla"


def enable_compilation_cache(path: str | os.PathLike | None = None, *, min_compile_time_s: float = 0.5) -> Path | None:
    """Turns on JAX's persistent compilation cache in ``path`` (default
    :func:`default_cache_dir`) for executables that took at least
    ``min_compile_time_s`` to compile; returns the folder in use, or None when
    ``PCCJAX_NO_CACHE`` is set. A cache folder configured before (the
    ``JAX_COMPILATION_CACHE_DIR`` environment variable or ``jax_compilation_cache_dir``)
    is kept. Entries are keyed by the computation, the compile options and the jax
    and XLA versions, so a stale entry is never used."""
    import jax

    if os.environ.get("PCCJAX_NO_CACHE"):
        return None
    current = jax.config.jax_compilation_cache_dir
    if current:
        return Path(current)
    d = Path(path) if path is not None else default_cache_dir()
    d.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(d))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", float(min_compile_time_s))
    return d
