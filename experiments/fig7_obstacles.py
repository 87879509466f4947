"""Paper Fig. 7: three obstacle/target scenarios of increasing difficulty (ours: the
paper gives no coordinates; ``experiments/scenarios/fig7_{a,b,c}.toml``). For each:
the feasible box (Alg. 1, anchored at the straight pose), its certification, and the
tip workspace (blue) among target boxes (green) and obstacles (red), with the robot.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common  # noqa: E402
import feasible_scenario  # noqa: E402

NAME = "fig7_obstacles"
SCENARIOS = ("fig7_a", "fig7_b", "fig7_c")


def run(out: Path, *, seed: int = 0, size: str = "full") -> dict:
    import jax

    from pccjax._scenario import load_scenario

    out = Path(out)
    metrics = {"experiment": NAME, "size": _common.check_size(size), "seed": seed, "scenarios": {}}
    key = jax.random.PRNGKey(seed)
    for i, name in enumerate(SCENARIOS):
        robot, scenario = load_scenario(Path(__file__).resolve().parent / "scenarios" / f"{name}.toml")
        m = feasible_scenario.solve(robot, scenario, jax.random.fold_in(key, i), size,
                                    title=f"Fig. 7 ({'abc'[i]}) {name}", out=out, figure=f"{name}.png")
        metrics["scenarios"][name] = m
        _common.progress(f"  {name}: {m['status']}, objective {m['objective']}")
    metrics["figures"] = [f"{n}.png" for n in SCENARIOS]
    metrics["status"] = "ok" if all(m["status"] == "found" for m in metrics["scenarios"].values()) \
        else "some scenario found no box"
    _common.write_metrics(out, metrics)
    return metrics


if __name__ == "__main__":
    sys.exit(_common.script_main(sys.modules[__name__]))
