"""Paper Fig. 9: back and forth between a free-space point and a target inside a box
with obstacle walls (a cubby open towards the robot), full pipeline.

The robot's whole body must keep clear of the walls: the metric is the smallest
signed distance of every check point (middle and end of each segment) to every wall
over the simulated motion, and also of a dense backbone (20 points per segment).
"""

from __future__ import annotations

import sys
from pathlib import Path


sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common  # noqa: E402
from fig8_square import run_task  # noqa: E402

NAME = "fig9_box"
TASK = "track_box"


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


def _clearance_claims(res, metrics):
    metrics["min_backbone_clearance_m"] = dense_clearance(res)
    metrics["claims"]["check points clear of every wall at every step"] = metrics["min_clearance_m"] > 0
    metrics["claims"]["dense backbone clear of every wall"] = metrics["min_backbone_clearance_m"] > 0


def run(out: Path, *, seed: int = 0, size: str = "full") -> dict:
    return run_task(NAME, TASK, out, seed=seed, size=size, figure="fig9_box.png",
                    title="Fig. 9: back and forth into a walled box (quintic)", extra=_clearance_claims)

if __name__ == "__main__":
    sys.exit(_common.script_main(sys.modules[__name__]))
