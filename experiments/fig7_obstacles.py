"""Paper Fig. 7: three obstacle/target scenarios of increasing difficulty (ours: the
paper gives no coordinates; ``experiments/scenarios/fig7_{a,b,c}.toml``). For each:
the feasible box (Alg. 1, anchored at the straight pose), its certification, and the
tip workspace (blue) among target boxes (green) and obstacles (red), with the robot.

Both clearance modes (docs/feasibility.md §6), on the same keys: ``"points"`` (the
paper's check points, the scenario files' default: ``scenarios``) and ``"body"`` (the
certified bound on a tube of radius ``BODY_RADIUS`` around each segment, from the
scenario's ``body_points`` per segment: ``body_mode``). For every returned box,
``dense_clearance``: the clearance of a dense backbone (``_common.DENSE_POINTS`` per
segment) over samples, corners, face centres and aligned points of the box (and the
configuration its certification found violating, if any), of the centreline and of the
tube: what the check points miss.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common  # noqa: E402
import feasible_scenario  # noqa: E402

NAME = "fig7_obstacles"
SCENARIOS = ("fig7_a", "fig7_b", "fig7_c")


def _dense(m):
    """The dense tube clearance [m] of a scenario's box (None: no box or no obstacle)."""
    d = m.get("dense_clearance")
    return None if d is None else d["min_body_m"]


def run(out: Path, *, seed: int = 0, size: str = "full", body: bool | None = None) -> dict:
    """The three scenarios; with ``body`` (default: at the sizes of
    ``_common.BODY_SIZES``) also in the body clearance mode."""
    import jax

    from pccjax import load_scenario

    out = Path(out)
    metrics = {"experiment": NAME, "size": _common.check_size(size), "seed": seed, "scenarios": {}}
    key = jax.random.PRNGKey(seed)
    body_m = {"radius_m": None, "radius": "the chamber offset Delta of each segment", "scenarios": {}}
    for i, name in enumerate(SCENARIOS):
        robot, scenario = load_scenario(Path(__file__).resolve().parent / "scenarios" / f"{name}.toml")
        m = feasible_scenario.solve(robot, scenario, jax.random.fold_in(key, i), size,
                                    title=f"Fig. 7 ({'abc'[i]}) {name}", out=out, figure=f"{name}.png")
        metrics["scenarios"][name] = m
        _common.progress(f"  {name}: {m['status']}, objective {m['objective']}")
        # the dense check of the box (every size), then the body mode on the same keys
        robot_b, scenario_b = _common.body_robot(robot), scenario.replace(clearance="body")
        radius = float(np.max(np.asarray(robot_b.radius)))

        def dense(mm):
            bad = (mm["certification"] or {}).get("violating_configuration")
            return None if mm["lower"] is None else _common.dense_clearance(
                jax.random.fold_in(key, 100 + i), robot_b, scenario, (mm["lower"], mm["upper"]), size, radius=radius,
                extra=None if bad is None else [bad])

        m["dense_clearance"] = dense(m)
        if not _common.body_runs(size, body):
            continue
        body_m["radius_m"], body_m["body_points"] = radius, scenario_b.body_points
        mb = feasible_scenario.solve(robot_b, scenario_b, jax.random.fold_in(key, i), size,
                                     title=f"Fig. 7 ({'abc'[i]}) {name}, body r = {radius:g} m", out=out,
                                     figure=f"{name}_body.png")
        mb["dense_clearance"] = dense(mb)
        body_m["scenarios"][name] = mb
        _common.progress(f"  {name} body: {mb['status']}, objective {mb['objective']}; dense tube clearance "
                         f"points-mode box {_dense(m)}, body-mode box {_dense(mb)}")
    metrics["figures"] = [f"{n}.png" for n in SCENARIOS]
    if not body_m["scenarios"]:
        body_m = {"skipped": f"size {size!r}: the body runs are made at the sizes {_common.BODY_SIZES} "
                             "(run(..., body=True) forces them)"}
    metrics["claims"] = {
        "points-mode boxes that let the tube into an obstacle": [
            name for name, m in metrics["scenarios"].items() if (_dense(m) is not None and _dense(m) < 0)],
        "points-mode boxes that let the centreline into an obstacle": [
            name for name, m in metrics["scenarios"].items()
            if m.get("dense_clearance") and m["dense_clearance"]["min_centreline_m"] is not None
            and m["dense_clearance"]["min_centreline_m"] < 0],
    }
    if body_m.get("scenarios"):
        metrics["figures"] += [f"{n}_body.png" for n in SCENARIOS]
        metrics["claims"].update({
            "certified body-mode boxes: dense tube clearance >= 0": all(
                (_dense(mb) is None or _dense(mb) >= 0) for mb in body_m["scenarios"].values()
                if mb["lower"] is not None and mb["certification"]["certified"]),
            "body-mode boxes not certified": [
                name for name, mb in body_m["scenarios"].items()
                if mb["lower"] is not None and not mb["certification"]["certified"]],
        })
    metrics["body_mode"] = body_m
    metrics["status"] = "ok" if all(m["status"] == "found" for m in metrics["scenarios"].values()) \
        else "some scenario found no box"
    _common.write_metrics(out, metrics)
    return metrics


if __name__ == "__main__":
    sys.exit(_common.script_main(sys.modules[__name__]))
