"""Scenario files: a robot and a scenario read from TOML (load_scenario), every key validated with the file and the key named in the error."""

from __future__ import annotations

import math
import os

import numpy as np

from pccjax._src.common.toml_reader import TomlReader, read_toml
from pccjax._src.model.robot import Robot, paper_robot
from pccjax._src.model.robot_file import robot_extras
from pccjax._src.feasibility.scenario import CLEARANCE_MODES, Scenario, make_scenario


_TOP_KEYS = {"name", "description", "robot", "check", "limits", "obstacles", "spheres", "targets",
             "target_configurations"}
_ROBOT_KEYS = {"preset", "mass_scale", "length_scale", "radius", "force_bound", "base_rotation", "tendons"}
_CHECK_KEYS = {"clearance", "body_points", "singular_force"}
_PRESETS = {"paper": paper_robot}


def load_scenario(path: str | os.PathLike) -> tuple[Robot, Scenario]:
    """Reads a robot and a scenario from a TOML file (stdlib ``tomllib``).

    Format (every table optional; lengths in m, angles in rad)::

        name = "..."                 # optional, ignored
        [robot]                      # default: the paper's robot
        preset = "paper"             # with optional mass_scale, length_scale
        radius = 0.2                 # body tube radius [m], scalar or per segment (default 0)
        force_bound = 30.0           # chamber force bound [N], scalar or per segment (default inf)
        base_rotation = [0, 0, 0]    # the mount, axis-angle [rad] or 3 x 3 (pccjax.load_robot)
        [[robot.tendons]]            # optional tendons: anchor, angle, distance, tension_bound
        [check]                      # how feasibility is judged
        clearance = "body"           # "points" (default, the paper's h_c) or "body"
        body_points = 16             # backbone points per segment in "body" mode (>= 2)
        singular_force = 1e4         # singular band's safety force [N] for unbounded chambers
        [limits]                     # default: the robot's limits
        lower = [0.0, 0.0, -0.5]     # per segment [phi, theta, dL], tiled, or 3n values
        upper = [6.283185307179586, 6.283185307179586, 0.0]
        [[obstacles]]                # axis-aligned box, base frame
        min = [0.5, -0.2, 0.0]
        max = [0.9, 0.2, 2.0]
        [[spheres]]                  # obstacle sphere
        center = [0.0, 0.8, 1.5]     # (or "centre")
        radius = 0.2
        [[targets]]                  # tip target box
        min = [-1.0, -0.2, 1.5]
        max = [-0.6, 0.2, 2.0]
        [[target_configurations]]    # configurations the box must contain
        q = [0.0, 0.0, -0.3, 0.0, 0.0, -0.3, 0.0, 0.0, -0.3]

    Args:
      path: the TOML file.

    Returns:
      ``(robot, scenario)``.

    Raises:
      ValueError: ``"<file>: <key>: <reason>"`` for a missing or unreadable file,
        malformed TOML, unknown keys, wrong lengths, NaN, min > max, lower > upper or
        a target configuration outside the limits.
    """
    path = os.fspath(path)
    r = TomlReader(path)
    doc = read_toml(path)
    r.table("(top level)", doc, _TOP_KEYS)
    robot = _toml_robot(r, doc)
    n = robot.n_segments
    limits_t = r.table("limits", doc.get("limits", {}), {"lower", "upper"})
    lower = r.vector("limits.lower", limits_t["lower"], (3, 3 * n)) if "lower" in limits_t else None
    upper = r.vector("limits.upper", limits_t["upper"], (3, 3 * n)) if "upper" in limits_t else None
    obstacles = [r.box(f"obstacles[{i}]", e) for i, e in enumerate(r.array_of_tables("obstacles", doc.get("obstacles", [])))]
    targets = [r.box(f"targets[{i}]", e) for i, e in enumerate(r.array_of_tables("targets", doc.get("targets", [])))]
    spheres = _toml_spheres(r, doc)
    configs = _toml_configurations(r, doc, n)
    check = _toml_check(r, doc)
    try:
        scenario = make_scenario(
            robot,
            obstacles=np.stack(obstacles) if obstacles else None,
            spheres=spheres,
            targets=np.stack(targets) if targets else None,
            target_configurations=np.stack(configs) if configs else None,
            lower=lower,
            upper=upper,
            **check,
        )
    except ValueError as e:  # cross-field checks (lower > upper, q outside limits)
        raise ValueError(f"{path}: {e}") from None
    return robot, scenario


def _toml_robot(r: "TomlReader", doc: dict) -> Robot:
    """The ``[robot]`` table: a preset with optional scales, body radius, force bound, mount
    rotation and tendons (``[[robot.tendons]]``)."""
    robot_t = r.table("robot", doc.get("robot", {}), _ROBOT_KEYS)
    preset = robot_t.get("preset", "paper")
    if preset not in _PRESETS:
        r.fail("robot.preset", f"unknown preset {preset!r}; known: {sorted(_PRESETS)}")
    kwargs = {k: r.number(f"robot.{k}", robot_t[k], positive=True) for k in ("mass_scale", "length_scale") if k in robot_t}
    for k in ("radius", "force_bound"):
        if k in robot_t:
            v = robot_t[k]
            x = r.vector(f"robot.{k}", v, (3,)) if isinstance(v, list) else np.asarray(r.number(f"robot.{k}", v))
            if k == "radius" and not (np.isfinite(x).all() and (x >= 0).all()):
                r.fail(f"robot.{k}", f"must be finite and >= 0 [m], got {v}")
            if k == "force_bound" and not (x > 0).all():
                r.fail(f"robot.{k}", f"must be > 0 [N] (inf for unbounded), got {v}")
            kwargs[k] = x
    kwargs.update(robot_extras(r, robot_t))
    try:
        return _PRESETS[preset](**kwargs)
    except ValueError as e:
        r.fail("robot", str(e))


def _toml_check(r: "TomlReader", doc: dict) -> dict:
    """The ``[check]`` table: clearance mode, body points and singular force."""
    t = r.table("check", doc.get("check", {}), _CHECK_KEYS)
    out = {}
    if "clearance" in t:
        if t["clearance"] not in CLEARANCE_MODES:
            r.fail("check.clearance", f"must be one of {list(CLEARANCE_MODES)}, got {t['clearance']!r}")
        out["clearance"] = t["clearance"]
    if "body_points" in t:
        v = t["body_points"]
        if isinstance(v, bool) or not isinstance(v, int) or v < 2:
            r.fail("check.body_points", f"must be an integer >= 2, got {v!r}")
        out["body_points"] = v
    if "singular_force" in t:
        out["singular_force"] = r.number("check.singular_force", t["singular_force"], positive=True)
    return out


def _toml_spheres(r: "TomlReader", doc: dict) -> list:
    """The ``[[spheres]]`` tables: [(center (3,), radius)]."""
    spheres = []
    for i, e in enumerate(r.array_of_tables("spheres", doc.get("spheres", []))):
        key = f"spheres[{i}]"
        r.table(key, e, {"center", "centre", "radius"})
        if ("center" in e) == ("centre" in e):
            r.fail(key, "give exactly one of 'center' / 'centre'")
        ck = "center" if "center" in e else "centre"
        if "radius" not in e:
            r.fail(key, "missing key 'radius'")
        c = r.vector(f"{key}.{ck}", e[ck], (3,))
        rad = r.number(f"{key}.radius", e["radius"])
        if not (np.isfinite(c).all() and math.isfinite(rad) and rad >= 0):
            r.fail(key, f"center must be finite and radius a finite number >= 0, got {rad}")
        spheres.append((c, rad))
    return spheres


def _toml_configurations(r: "TomlReader", doc: dict, n: int) -> list:
    """The ``[[target_configurations]]`` tables: [(3n,)]."""
    configs = []
    for i, e in enumerate(r.array_of_tables("target_configurations", doc.get("target_configurations", []))):
        key = f"target_configurations[{i}]"
        r.table(key, e, {"q"})
        if "q" not in e:
            r.fail(key, "missing key 'q'")
        configs.append(r.vector(f"{key}.q", e["q"], (3 * n,)))
    return configs
