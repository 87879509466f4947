"""The full pipeline of paper Fig. 3 on a tracking task (Figs. 8-10).

feasible box I_ref (grown face by face, pccjax.grow_box) -> constrained IK of every tip target inside
I_ref (eq. 20) -> waypoint trajectory in q (linear as in the paper, or quintic) ->
PD + compensation (eq. 17) -> alpha^-1 -> optimal allocation -> chamber forces ->
plant (RK4, curvature chart). The reference is sampled at every step and passed as
arrays, so the rollouts of both profiles and both tasks share one compilation when
their step counts agree.
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np

import _common

# Per size: motion timing [s], step [s] and the simulated horizon [s]:
# every task of a size is simulated over the same horizon (the last waypoint held
# after the path ends, at least the longer task's path: the square's 12.8 s at the
# small size), so that all rollouts of a size share one compilation. The small size
# keeps the full size's moves (2 s each) and shortens only the dwells: the motion,
# and so the forces it needs, are the full size's. With 1 s moves (4x the reference
# accelerations) the vacuum chambers' one-sided cone cannot produce the wrench that
# decelerates the tip into the walled box of Fig. 9: 1323 of 8000 steps saturated
# and 2.8 cm RMS tip error, 400x the full size's 0.07 mm, on either size's box
# (the full size's box at 1 s moves: 2.8 cm; the small size's box at 2 s moves:
# 0.07 mm); dt = 2e-3 is no way out (the square task saturates at 90 % of its steps)
SIZES = {
    "small": dict(move_time=2.0, dwell_time=0.4, dt=1e-3, horizon=13.0),
    "full": dict(move_time=2.0, dwell_time=1.0, dt=1e-3, horizon=17.0),
}
SCENARIOS = Path(__file__).resolve().parent / "scenarios"


def find_box(robot, scenario, key, size):
    """I_ref: the face-by-face growth from the scenario's target configurations and
    the IK solutions of its target boxes, with a tenth of Alg. 1's full-size budget,
    final checks included (``_common.GROW_BUDGET``; anchored
    Alg. 1 finds no box for these scenarios at the paper's budget: see fig6)."""
    from pccjax import grow_box

    return grow_box(key, robot, scenario, options=_common.grow_options(size))


def track(robot, scenario, box, targets, q_start, *, profile, size, bandwidth=5.0):
    """Plans through ``targets`` (m, 3) inside ``box`` and runs the closed loop.

    Returns a dict of NumPy arrays (time series) and scalars (metrics).
    """
    import jax
    import jax.numpy as jnp

    import pccjax as p
    from pccjax import PDController, State, default_gains, reference_from_paper
    from pccjax import config_margins
    from pccjax import plan_waypoints
    from pccjax import simulate

    b = SIZES[size]
    lb, ub = (jnp.asarray(x) for x in box)
    path, ik = plan_waypoints(robot, (lb, ub), jnp.asarray(targets), jnp.asarray(q_start),
                              move_time=b["move_time"], dwell_time=b["dwell_time"], profile=profile)
    dt = b["dt"]
    steps = max(int(round(path.duration / dt)), int(round(b["horizon"] / dt)))
    t = dt * np.arange(steps)
    q_ref = jax.vmap(path)(jnp.asarray(t))
    # exact time derivatives of the sampled path (forward mode in t), then the chart change
    qd_ref = jax.vmap(lambda s: jax.jvp(path, (s,), (jnp.ones_like(s),))[1])(jnp.asarray(t))
    qdd_ref = jax.vmap(lambda s: jax.jvp(lambda u: jax.jvp(path, (u,), (jnp.ones_like(u),))[1],
                                         (s,), (jnp.ones_like(s),))[1])(jnp.asarray(t))
    ref = reference_from_paper(q_ref, qd_ref, qdd_ref)
    controller = PDController(default_gains(robot, bandwidth=bandwidth))
    x0 = State(ref.k[0], ref.kd[0])
    traj = simulate(robot, controller, x0, dt=dt, n_steps=steps, reference=ref)
    k = np.asarray(traj.k[:-1])
    q = np.asarray(jax.vmap(p.from_curvature)(traj.k[:-1]))
    tip = np.asarray(jax.vmap(lambda x: p.tip_position(robot, x, chart="curvature"))(traj.k[:-1]))
    tip_ref = np.asarray(jax.vmap(lambda x: p.tip_position(robot, x))(q_ref))
    margins = jax.vmap(lambda x: config_margins(robot, scenario, x))(jnp.asarray(q))
    clearance = np.asarray(margins.clearance)
    f = np.asarray(traj.f)
    e_k = np.linalg.norm(k - np.asarray(ref.k), axis=1)
    e_tip = np.linalg.norm(tip - tip_ref, axis=1)
    qdd_norm = np.linalg.norm(np.asarray(ref.kdd), axis=1)
    arrivals = np.clip(np.round((path.arrival_times[1:] + b["dwell_time"]) / dt).astype(int) - 1, 0, steps - 1)
    target_err = np.linalg.norm(tip[arrivals] - np.asarray(targets), axis=1)
    return {
        "t": t, "q": q, "q_ref": np.asarray(q_ref), "k": k, "k_ref": np.asarray(ref.k), "tip": tip,
        "tip_ref": tip_ref, "f": f, "feasible": np.asarray(traj.info.feasible), "kdd_ref_norm": qdd_norm,
        "clearance": clearance, "waypoints": np.asarray(path.waypoints), "targets": np.asarray(targets),
        "metrics": {
            "profile": profile,
            "steps": steps,
            "dt_s": dt,
            "finite": bool(traj.finite),
            "ik_reached": np.asarray(ik.reached).tolist(),
            "ik_tip_error_m": np.asarray(ik.error).tolist(),
            "rms_config_error": float(np.sqrt(np.mean(e_k**2))),
            "max_config_error": float(e_k.max()),
            "rms_tip_error_m": float(np.sqrt(np.mean(e_tip**2))),
            "max_tip_error_m": float(e_tip.max()),
            "tip_error_at_targets_m": target_err.tolist(),
            "max_chamber_force_N": float(f.max()),
            "min_chamber_force_N": float(f.min()),
            "saturated_steps": int((~np.asarray(traj.info.feasible)).any(axis=1).sum()),
            "min_clearance_m": float(clearance.min()) if clearance.size else None,
            "max_reference_acceleration": float(qdd_norm.max()),
        },
    }


@functools.lru_cache(maxsize=None)
def task_box(name: str, size: str, seed: int, clearance: str = "points"):
    """(robot, scenario, I_ref) of a task, found once per process for both profiles.
    ``clearance="body"``: the scenario in the body clearance mode and the robot with
    :func:`_common.body_robot`'s radius, on the same key."""
    import jax

    from pccjax import load_scenario

    _common.check_size(size)
    robot, scenario = load_scenario(SCENARIOS / f"{name}.toml")
    if clearance == "body":
        robot, scenario = _common.body_robot(robot), scenario.replace(clearance="body")
    return robot, scenario, find_box(robot, scenario, jax.random.PRNGKey(seed), size)


@functools.lru_cache(maxsize=None)
def task(name: str, size: str, seed: int, profile: str, clearance: str = "points"):
    """Runs a task once per process (fig8/fig9 and fig10 share it)."""
    robot, scenario, res = task_box(name, size, seed, clearance)
    if res.status != "found":
        return {"status": res.status, "box": None}
    box = (np.asarray(res.box.lower), np.asarray(res.box.upper))
    targets = TASK_TARGETS[name](robot, scenario, box)
    q_start = np.asarray(scenario.target_configurations)[0]
    out = track(robot, scenario, box, targets, q_start, profile=profile, size=size)
    out["status"] = "ok"
    out["box"] = {"lower": box[0].tolist(), "upper": box[1].tolist(), "objective": float(res.objective),
                  "n_checked": int(res.n_checked), "n_evaluated": int(res.n_evaluated),
                  "budget": int(_common.GROW_BUDGET[size])}
    out["robot"], out["scenario"] = robot, scenario
    return out


def _square_targets(robot, scenario, box):
    """The centres of the scenario's four corner target boxes (a square in a
    horizontal plane; the box reaches each of them), in order and back to the first."""
    c = np.asarray(scenario.targets).mean(axis=1)
    return np.concatenate([c, c[:1]])


def _box_targets(robot, scenario, box):
    """Back and forth: the centre of the target box inside the walls, a free point,
    and the target again."""
    target = np.asarray(scenario.targets)[0].mean(axis=0)
    free = np.asarray(scenario.free_point) if hasattr(scenario, "free_point") else None
    import jax.numpy as jnp

    import pccjax as p

    if free is None:
        free = np.asarray(p.tip_position(robot, jnp.asarray(np.asarray(scenario.target_configurations)[0])))
    return np.array([target, free, target, free])


TASK_TARGETS = {"track_square": _square_targets, "track_box": _box_targets}
