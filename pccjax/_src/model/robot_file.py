"""Robot files: every parameter of a :class:`pccjax.Robot` in TOML (load_robot, save_robot).

::

    [robot]
    n_segments = 4
    rest_length = [0.1, 0.1, 0.1, 0.05]   # a number (every segment) or n numbers
    mass = 0.05                           # likewise: bend_stiffness, axial_stiffness,
                                          # bend_damping, axial_damping, delta,
                                          # force_bound (inf: unbounded), radius
    gravity = [0.0, 0.0, -9.81]
    lower = [0.0, 0.0, -0.01]             # 3 (tiled) or 3n limits [rad, rad, m]
    upper = [6.283, 6.283, 0.0]
    actuation = "vacuum"
    quad_order = 8
    base_rotation = [3.14159, 0.0, 0.0]   # axis-angle [rad] or a 3 x 3 matrix

    [[robot.tendons]]                     # one table per tendon (docs/tendons.md)
    anchor = 3                            # the last segment it crosses
    angle = -1.0472                       # [rad] in the cross-section
    distance = [[0.0114, 0.0085], ...]    # [start, end] per segment crossed [m]
    tension_bound = inf

The same ``base_rotation`` and ``[[robot.tendons]]`` keys are accepted by the
``[robot]`` table of a scenario file (:func:`pccjax.load_scenario`).
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from pccjax._src.common.toml_reader import TomlReader, read_toml
from pccjax._src.model.robot import Robot, make_robot, rotation_from
from pccjax._src.model.tendon_routes import ROUTE_KEYS

PER_SEGMENT_KEYS = ("rest_length", "mass", "bend_stiffness", "axial_stiffness", "bend_damping", "axial_damping",
                    "delta", "force_bound", "radius")
EXTRA_KEYS = ("base_rotation", "tendons")
ROBOT_KEYS = ("n_segments",) + PER_SEGMENT_KEYS + ("gravity", "lower", "upper", "actuation", "quad_order") + EXTRA_KEYS


def robot_extras(r: TomlReader, table: dict) -> dict:
    """The ``base_rotation`` and ``[[robot.tendons]]`` of a ``[robot]`` table, validated, as
    keyword arguments of :func:`pccjax.make_robot`."""
    out = {}
    if "base_rotation" in table:
        v = table["base_rotation"]
        if isinstance(v, list) and v and isinstance(v[0], list):
            rows = [r.vector(f"robot.base_rotation[{i}]", row, (3,)) for i, row in enumerate(v)]
            if len(rows) != 3:
                r.fail("robot.base_rotation", f"expected 3 rows of a rotation matrix, got {len(rows)}")
            value = np.stack(rows)
        else:
            value = r.vector("robot.base_rotation", v, (3,))
        try:
            out["base_rotation"] = rotation_from("base_rotation", value)
        except ValueError as e:
            r.fail("robot.base_rotation", str(e).split(": ", 1)[-1])
    if "tendons" in table:
        routes = r.array_of_tables("robot.tendons", table["tendons"])
        for j, route in enumerate(routes):
            r.table(f"robot.tendons[{j}]", route, set(ROUTE_KEYS))
        out["tendons"] = routes
    return out


def load_robot(path: str | os.PathLike) -> Robot:
    """Reads a robot from a TOML file written by :func:`save_robot` (or by hand).

    Every key of the ``[robot]`` table is optional except ``n_segments``; the defaults
    are :func:`pccjax.make_robot`'s.

    Raises:
      ValueError: one line naming the file and the key (unknown keys, bad shapes, bad
        values, bad tendon routes).
    """
    path = os.fspath(path)
    r = TomlReader(path)
    doc = read_toml(path)
    r.table("(top level)", doc, {"robot"})
    table = r.table("robot", doc.get("robot", {}), set(ROBOT_KEYS))
    if "n_segments" not in table:
        r.fail("robot.n_segments", "missing (the number of segments)")
    n = table["n_segments"]
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        r.fail("robot.n_segments", f"must be a positive int, got {n!r}")
    kwargs = {}
    for key in PER_SEGMENT_KEYS:
        if key in table:
            v = table[key]
            kwargs[key] = r.vector(f"robot.{key}", v, (n,)) if isinstance(v, list) else r.number(f"robot.{key}", v)
    for key, lengths in (("gravity", (3,)), ("lower", (3, 3 * n)), ("upper", (3, 3 * n))):
        if key in table:
            kwargs[key] = r.vector(f"robot.{key}", table[key], lengths)
    if "actuation" in table:
        if not isinstance(table["actuation"], str):
            r.fail("robot.actuation", f"expected a string, got {table['actuation']!r}")
        kwargs["actuation"] = table["actuation"]
    if "quad_order" in table:
        kwargs["quad_order"] = table["quad_order"]
    kwargs.update(robot_extras(r, table))
    try:
        return make_robot(n, **kwargs)
    except ValueError as e:
        r.fail("robot", str(e))


def _toml_value(x) -> str:
    if isinstance(x, str):
        return '"' + x.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(x, (bool, np.bool_)):
        return "true" if x else "false"
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    if isinstance(x, (float, np.floating)):
        v = float(x)
        if math.isnan(v):
            raise ValueError("cannot write NaN to a robot file")
        return ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    return "[" + ", ".join(_toml_value(v) for v in x) + "]"


def robot_toml(robot: Robot, comment: str = "") -> str:
    """The TOML text of :func:`save_robot` (every value written exactly: ``repr`` floats)."""
    lines = [f"# {line}" for line in comment.splitlines()] + ["[robot]", f"n_segments = {robot.n_segments}"]
    for key in PER_SEGMENT_KEYS + ("gravity", "lower", "upper"):
        lines.append(f"{key} = {_toml_value(np.asarray(getattr(robot, key), np.float64).tolist())}")
    lines.append(f"actuation = {_toml_value(robot.actuation)}")
    lines.append(f"quad_order = {int(robot.quad_order)}")
    lines.append(f"base_rotation = {_toml_value(np.asarray(robot.base_rotation, np.float64).tolist())}")
    t = robot.tendons
    for j in range(t.count):
        a = t.anchor[j]
        lines += ["", "[[robot.tendons]]", f"anchor = {a}", f"angle = {_toml_value(float(t.angle[j]))}",
                  f"distance = {_toml_value(np.asarray(t.distance[j, :a], np.float64).tolist())}",
                  f"tension_bound = {_toml_value(float(t.tension_bound[j]))}"]
    return "\n".join(lines) + "\n"


def save_robot(robot: Robot, path: str | os.PathLike, comment: str = "") -> Path:
    """Writes ``robot`` to a TOML file that :func:`load_robot` reads back to the same
    values (float64 round trip), atomically (a temporary file, then a rename).

    Args:
      comment: lines written as ``#`` comments at the top (provenance).

    Returns:
      the path written.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = robot_toml(robot, comment)
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    except BaseException:
        if tmp.exists():
            tmp.unlink()
        raise
    return path
