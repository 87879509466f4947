"""Typed, validated access to a parsed TOML document (scenario and robot files): every
error names the file and the key."""

from __future__ import annotations

import math
import tomllib
from typing import Any, Sequence

import numpy as np


class TomlReader:
    """Typed access to a parsed TOML document, with errors naming file and key."""

    def __init__(self, path: str):
        self.path = path

    def fail(self, key: str, reason: str):
        raise ValueError(f"{self.path}: {key}: {reason}")

    def table(self, key: str, value: Any, allowed: set[str]) -> dict:
        if not isinstance(value, dict):
            self.fail(key, f"expected a table, got {type(value).__name__}")
        unknown = sorted(set(value) - allowed)
        if unknown:
            self.fail(key, f"unknown key(s) {unknown}; allowed: {sorted(allowed)}")
        return value

    def array_of_tables(self, key: str, value: Any) -> list:
        if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
            self.fail(key, f"expected an array of tables ([[{key}]])")
        return value

    def number(self, key: str, value: Any, *, positive: bool = False) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.fail(key, f"expected a number, got {value!r}")
        x = float(value)
        if math.isnan(x):
            self.fail(key, "is NaN")
        if positive and not (math.isfinite(x) and x > 0):
            self.fail(key, f"must be a finite number > 0, got {x}")
        return x

    def vector(self, key: str, value: Any, lengths: Sequence[int]) -> np.ndarray:
        if not isinstance(value, list):
            self.fail(key, f"expected an array of numbers, got {type(value).__name__}")
        xs = [self.number(f"{key}[{i}]", v) for i, v in enumerate(value)]
        if len(xs) not in lengths:
            self.fail(key, f"expected {' or '.join(map(str, lengths))} numbers, got {len(xs)}")
        return np.asarray(xs, dtype=np.float64)

    def box(self, key: str, entry: dict) -> np.ndarray:
        self.table(key, entry, {"min", "max"})
        for k in ("min", "max"):
            if k not in entry:
                self.fail(key, f"missing key {k!r}")
        lo = self.vector(f"{key}.min", entry["min"], (3,))
        hi = self.vector(f"{key}.max", entry["max"], (3,))
        for j in range(3):
            if not (math.isfinite(lo[j]) and math.isfinite(hi[j])):
                self.fail(key, "corners must be finite")
            if lo[j] > hi[j]:
                self.fail(f"{key}.min", f"min[{j}] = {lo[j]} > max[{j}] = {hi[j]}")
        return np.stack([lo, hi])


def read_toml(path: str) -> dict:
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ValueError(f"{path}: file not found") from None
    except OSError as e:
        raise ValueError(f"{path}: cannot read: {e}") from None
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{path}: malformed TOML: {e}") from None
