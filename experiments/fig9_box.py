"""Paper Fig. 9: back and forth between a free-space point and a target inside a box
with obstacle walls (a cubby open towards the robot), full pipeline.

The robot's whole body must keep clear of the walls: the metric is the smallest
signed distance of every check point (middle and end of each segment) to every wall
over the simulated motion, and also of a dense backbone (20 points per segment).

Both clearance modes (docs/feasibility.md §6): the paper's check points (the main
result) and ``body_mode``: the box searched with the certified tube bound of radius
Delta = 0.2 m (``_common.body_robot``) on the same key, tracked the same way. For each
mode's box, ``box_dense_clearance``: the dense-backbone clearance
(``_common.DENSE_POINTS`` per segment) of the centreline and of the 0.2 m tube over
samples, corners, face centres and aligned points of the box: what the check points miss.
"""

from __future__ import annotations

import functools
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common  # noqa: E402
import _tracking  # noqa: E402
from fig8_square import TIP_ERROR_BOUND_M, plot_task, run_task, summarize  # noqa: E402

NAME = "fig9_box"
TASK = "track_box"
FIGURE_BODY = "fig9_box_body.png"


def dense_clearance(res, num=20, every=10):
    """Smallest signed distance of the backbone (num points per segment) to the walls."""
    import jax
    import jax.numpy as jnp

    import pccjax as p
    from pccjax import box_signed_distance

    robot, sc = res["robot"], res["scenario"]
    q = jnp.asarray(res["q"][::every])

    def one(x):
        pts = p.backbone(robot, x, num)
        return jnp.min(jax.vmap(lambda b: jax.vmap(lambda pt: box_signed_distance(pt, b))(pts))(sc.obstacles))

    return float(jnp.min(jax.jit(jax.vmap(one))(q)))


def _box_dense(res, size, seed):
    """The dense-backbone clearance of a task's box, for a tube of radius Delta."""
    import jax

    robot = _common.body_robot(res["robot"])
    radius = float(np.max(np.asarray(robot.radius)))
    return _common.dense_clearance(jax.random.fold_in(jax.random.PRNGKey(seed), 900), robot, res["scenario"],
                                   (res["box"]["lower"], res["box"]["upper"]), size, radius=radius)


def _clearance_claims(res, metrics, out, body_runs=True):
    metrics["min_backbone_clearance_m"] = dense_clearance(res)
    metrics["claims"]["check points clear of every wall at every step"] = metrics["min_clearance_m"] > 0
    metrics["claims"]["dense backbone clear of every wall"] = metrics["min_backbone_clearance_m"] > 0
    size, seed = metrics["size"], metrics["seed"]
    metrics["box_dense_clearance"] = _box_dense(res, size, seed)
    if not body_runs:
        metrics["body_mode"] = {"skipped": f"size {size!r}: the body runs are made at the sizes "
                                           f"{_common.BODY_SIZES} (run(..., body=True) forces them)"}
        return
    # the body clearance mode: box, tracking and the same dense checks
    robot_b, _, grown = _tracking.task_box(TASK, size, seed, "body")
    body = _tracking.task(TASK, size, seed, "quintic", "body")
    mb = {"status": body["status"], "box": body["box"], "radius_m": float(np.max(np.asarray(robot_b.radius))),
          "grow": {"status": grown.status, "n_evaluated": int(grown.n_evaluated),
                   "budget": int(_common.GROW_BUDGET[size])}}
    if body["status"] == "ok":
        radius = mb["radius_m"]
        mb.update(summarize(body, TIP_ERROR_BOUND_M))
        mb.update(body_points=body["scenario"].body_points,
                  min_backbone_clearance_m=dense_clearance(body))
        mb["min_backbone_tube_clearance_m"] = mb["min_backbone_clearance_m"] - radius
        mb["box_dense_clearance"] = _box_dense(body, size, seed)
        plot_task(body, Path(out) / FIGURE_BODY, f"Fig. 9, body clearance (tube r = {radius:g} m)")
        metrics["figures"].append(FIGURE_BODY)
        mb["claims"] = {"tube bound clear of every wall at every step": mb["min_clearance_m"] > 0,
                        "dense tube clear of every wall": mb["min_backbone_tube_clearance_m"] > 0}
    metrics["body_mode"] = mb


def run(out: Path, *, seed: int = 0, size: str = "full", body: bool | None = None) -> dict:
    """The task; with ``body`` (default: at the sizes of ``_common.BODY_SIZES``) also in
    the body clearance mode."""
    extra = functools.partial(_clearance_claims, body_runs=_common.body_runs(size, body))
    return run_task(NAME, TASK, out, seed=seed, size=size, figure="fig9_box.png",
                    title="Fig. 9: back and forth into a walled box (quintic)", extra=extra)


if __name__ == "__main__":
    sys.exit(_common.script_main(sys.modules[__name__]))
