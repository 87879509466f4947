"""The shared first step of validating an options object (a NamedTuple of settings)."""

from __future__ import annotations


def options_or_default(options, cls, name: str = "options", module: str = "pccjax"):
    """``cls()`` for None, ``options`` when it is a ``cls``, else a ValueError naming
    ``name`` and the expected type (``module.cls``)."""
    if options is None:
        return cls()
    if not isinstance(options, cls):
        raise ValueError(f"{name}: expected a {module}.{cls.__name__}, got {type(options).__name__}")
    return options
