"""Paper Fig. 8: five tip targets forming a square in free space (the four corners of
``scenarios/track_square.toml``, side 0.2 m, and the first again), tracked by the full
pipeline (box grown to reach the corners -> IK (eq. 20) -> quintic trajectory -> eq. 17 ->
allocation -> plant).

Figure: a 3-D sequence of robot poses with the tip path (simulated, solid) and the
reference tip path (dashed), targets marked. Metrics: IK errors, RMS / maximum
tracking error, chamber forces (all must be <= 0), saturated steps.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common  # noqa: E402
import _tracking  # noqa: E402

NAME = "fig8_square"
TASK = "track_square"
TIP_ERROR_BOUND_M = 0.05  # stated bound on the RMS tip error of the quintic tracking


def plot_task(res, path, title):
    import jax.numpy as jnp

    from pccjax import plotting

    robot = res["robot"]
    fig, ax = plotting.figure_3d((6, 6))
    plotting.draw_scenario(ax, res["scenario"])
    n = len(res["t"])
    pts = [res["tip"], res["targets"]]
    for i in np.linspace(0, n - 1, 9).astype(int):
        shade = 0.75 - 0.6 * i / (n - 1)
        pts.append(plotting.draw_robot(ax, robot, jnp.asarray(res["q"][i]), color=str(shade), lw=1.2,
                                       check_points=False))
    ax.plot(*res["tip_ref"].T, "--", color="tab:orange", lw=1.0, label="reference tip")
    ax.plot(*res["tip"].T, color="tab:blue", lw=1.2, label="tip")
    ax.scatter(*res["targets"].T, color="tab:green", s=30, marker="x", label="targets")
    plotting.set_equal_3d(ax, np.concatenate(pts))
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title(title, fontsize=9)
    plotting.save_figure(fig, path)


def summarize(res, bound):
    m = dict(res["metrics"])
    m["box"] = res["box"]
    m["claims"] = {
        "every chamber force <= 0 at every step": m["max_chamber_force_N"] <= 0.0,
        f"RMS tip error <= {bound} m": m["rms_tip_error_m"] <= bound,
        "every IK target reached (1e-6 m)": all(m["ik_reached"]),
    }
    return m


def run_task(name, task, out: Path, *, seed: int, size: str, figure: str, title: str, extra=None) -> dict:
    """The quintic tracking task ``task``: metrics (plus ``extra(res, metrics, out)``, which may add
    figures to ``metrics["figures"]``), figure, metrics.json."""
    out = Path(out)
    res = _tracking.task(task, _common.check_size(size), seed, "quintic")
    if res["status"] != "ok":
        metrics = {"experiment": name, "status": res["status"]}
    else:
        metrics = {"experiment": name, "size": size, "seed": seed, "status": "ok",
                   **summarize(res, TIP_ERROR_BOUND_M)}
        metrics["figures"] = [figure]
        if extra is not None:
            extra(res, metrics, out)
        plot_task(res, out / figure, title)
    _common.write_metrics(out, metrics)
    return metrics


def run(out: Path, *, seed: int = 0, size: str = "full") -> dict:
    return run_task(NAME, TASK, out, seed=seed, size=size, figure="fig8_square.png",
                    title="Fig. 8: square of five targets (quintic time scaling)")

if __name__ == "__main__":
    sys.exit(_common.script_main(sys.modules[__name__]))
