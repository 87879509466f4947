"""A feasible box for a scenario file: Alg. 1 (anchored when the scenario has a target
configuration, the paper's sampling otherwise) and the face-by-face growth
(:func:`pccjax.grow_box`) with a tenth of Alg. 1's budget at the full size,
final checks included (``_common.GROW_BUDGET``); the larger box
found is certified, and if certification finds a violation in it, the other one;
if neither certifies, the violations are cut out of the grown box (at most
``MAX_REPAIRS`` cuts, each certified again). The largest certified box is reported
(or the largest box if none certifies), the rejected ones listed; a figure of its tip workspace among the obstacles and targets,
and ``metrics.json``.

Used by ``pccjax feasible --scenario FILE``, ``pccjax certify`` and Fig. 7.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common  # noqa: E402

NAME = "feasible"
MAX_REPAIRS = 4  # cuts of the grown box when no candidate certifies
BUDGETS = {
    "small": dict(n_trials=100, n_check=100, n_workspace=10_000, n_certify=2**12),
    "full": dict(n_trials=1000, n_check=1000, n_workspace=100_000, n_certify=1_000_000),
}


def solve(robot, scenario, key, size, *, title, out: Path, figure: str):
    """Alg. 1 + certification + workspace figure; returns the metrics dict."""
    import jax
    import jax.numpy as jnp

    import pccjax as p
    from pccjax import plotting
    from pccjax import FindBoxOptions, find_feasible_box
    from pccjax import cut_violations, grow_box
    from pccjax import tip_workspace, voxel_volume

    b = BUDGETS[_common.check_size(size)]
    mode = "anchored" if np.asarray(scenario.target_configurations).shape[0] else "paper"
    k_box, k_cert, k_ws, k_grow = jax.random.split(key, 4)
    with _common.Stopwatch() as sw:
        alg1 = find_feasible_box(k_box, robot, scenario, options=FindBoxOptions(n_trials=b["n_trials"], n_check=b["n_check"], mode=mode))
    grow_options = _common.grow_options(size)
    budget = grow_options.n_check_budget
    with _common.Stopwatch() as sw_grow:
        grown = grow_box(k_grow, robot, scenario, options=grow_options)
    m = {"budget": {k: b[k] for k in ("n_trials", "n_check")},
         "alg1": {"mode": mode, "status": alg1.status, "objective": float(alg1.objective),
                  "n_checked": int(alg1.n_checked), "n_evaluated": int(getattr(alg1, "n_evaluated", -1)),
                  "wall_time_s": sw.seconds},
         "grow": {"status": grown.status, "objective": float(grown.objective), "n_evaluated": int(grown.n_evaluated),
                  "budget": budget, "wall_time_s": sw_grow.seconds}}
    # the larger box first; if its certification finds a violation, the other one
    # (each search's box passed only its own probabilistic checks): the largest
    # certified box, or the largest box if none is certified
    found = sorted([(r, name) for r, name in ((grown, "grow"), (alg1, f"alg1 ({mode})")) if r.status == "found"],
                   key=lambda c: -float(c[0].objective))
    tried = []
    for r, name in found:
        tried.append((r, name, certify(robot, scenario, r.box, k_cert, b["n_certify"],
                                       block_size=_common.CERTIFY_BLOCK[size])))
        if tried[-1][2]["certified"]:
            break
    chosen = tried[-1] if tried and tried[-1][2]["certified"] else (tried[0] if tried else (alg1, f"alg1 ({mode})", None))
    m["repairs"] = 0
    if grown.status == "found" and not chosen[2]["certified"]:
        # no candidate certified: cut the violations out of the grown box (as grow_box's
        # own final checks do, never into its anchor box), certifying again after each cut
        def graded(c):
            bad = c["violating_configuration"]
            return c, None if bad is None else np.asarray(bad)

        def check(lb, ub, cut):  # cut: the number of this cut, which names its key
            c, bad = graded(certify(robot, scenario, (lb, ub), jax.random.fold_in(k_cert, cut), b["n_certify"],
                                    block_size=_common.CERTIFY_BLOCK[size]))
            return c, bad, cut + 1

        lb, ub, c, m["repairs"], _ = cut_violations(
            robot, scenario, grown, grown.anchor_box, check,
            graded(next(c for g, n, c in tried if n == "grow")), max_cuts=MAX_REPAIRS, carry=1)
        if c["certified"]:
            d = ub - lb
            chosen = (grown._replace(box=p.Box(lb, ub), objective=float(0.5 * d @ d)), "grow, repaired", c)
            tried.append(chosen)
    res, m["method"], cert = chosen
    m["rejected"] = [{"method": n, "objective": float(r.objective), "min_margin": c["min_margin"]}
                     for r, n, c in tried if n != m["method"]]
    m["status"] = res.status
    fig, ax = plotting.figure_3d()
    plotting.draw_scenario(ax, scenario)
    pts = [np.asarray(p.backbone(robot, jnp.zeros(3 * robot.n_segments)))]
    if res.status == "found":
        m.update(lower=np.asarray(res.box.lower).tolist(), upper=np.asarray(res.box.upper).tolist(),
                 objective=float(res.objective))
        m["certification"] = cert
        tips = np.asarray(tip_workspace(k_ws, robot, res.box, n_samples=b["n_workspace"]))
        m["workspace_volume_m3"] = voxel_volume(tips)
        plotting.draw_points(ax, tips, s=0.5, alpha=0.1)
        pts.append(tips)
        for q in (res.box.lower, res.box.upper, 0.5 * (res.box.lower + res.box.upper)):
            pts.append(plotting.draw_robot(ax, robot, q, color="0.3", lw=1.2))
    else:
        m.update(lower=None, upper=None, objective=None, certification=None, workspace_volume_m3=0.0)
    for lo, hi in np.asarray(scenario.obstacles).reshape(-1, 2, 3):
        pts.append(np.array([lo, hi]))
    for lo, hi in np.asarray(scenario.targets).reshape(-1, 2, 3):
        pts.append(np.array([lo, hi]))
    plotting.set_equal_3d(ax, np.concatenate(pts))
    ax.set_title(f"{title}: {res.status}", fontsize=9)
    plotting.save_figure(fig, out / figure)
    m["figure"] = figure
    return m


def certify(robot, scenario, box, key, n_samples, block_size=2**16):
    """certify_box on ``box``; a dict for metrics.json."""
    from pccjax import certify_box, CertifyOptions

    with _common.Stopwatch() as sw:
        c = certify_box(
            key,
            robot,
            scenario,
            (np.asarray(box[0]), np.asarray(box[1])),
            options=CertifyOptions(n_samples=n_samples, block_size=min(block_size, n_samples)),
        )
    bad = np.asarray(c.violating_q)
    return {
        "certified": bool(c.certified),
        "all_feasible": bool(c.all_feasible),
        "min_margin": float(c.min_margin),
        "actuation_margin_Nm": float(c.actuation_margin),
        "clearance_margin_m": float(c.clearance_margin),
        "contains_targets": bool(c.contains_targets),
        "targets_reached": np.asarray(c.targets_reached).tolist(),
        "n_samples": int(c.n_samples),
        "n_points": int(c.n_points),
        "n_gradient": int(c.n_gradient),
        "violating_configuration": bad.tolist() if np.all(np.isfinite(bad)) else None,
        "wall_time_s": sw.seconds,
    }


def run_file(path: Path, out: Path, *, seed: int = 0, size: str = "full") -> dict:
    import jax

    from pccjax import load_scenario

    robot, scenario = load_scenario(path)
    m = solve(robot, scenario, jax.random.PRNGKey(seed), size, title=Path(path).stem, out=Path(out),
              figure="feasible.png")
    metrics = {"scenario": str(path), "seed": seed, "size": size, **m}
    _common.write_metrics(out, metrics)
    return metrics


def certify_file(path: Path, box_file: Path, out: Path, *, seed: int = 0, n_samples: int = 10**6) -> dict:
    import jax

    from pccjax import load_scenario

    robot, scenario = load_scenario(path)
    try:
        data = json.loads(Path(box_file).read_text())
        keys = ("lower", "upper") if "lower" in data else ("q_lb", "q_ub")  # q_lb/q_ub: files of pccjax < 0.2
        box = tuple(np.asarray(data[k], float) for k in keys)
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as e:
        raise ValueError(f"--box {box_file}: expected a metrics.json with numeric lower and upper ({e})") from None
    m = certify(robot, scenario, box, jax.random.PRNGKey(seed), n_samples)
    metrics = {"scenario": str(path), "box_file": str(box_file), "lower": box[0].tolist(), "upper": box[1].tolist(), **m}
    _common.write_metrics(out, metrics)
    return metrics
