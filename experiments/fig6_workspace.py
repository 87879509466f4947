"""Paper Fig. 6: the feasible box I_ref (Alg. 1) and its tip workspace h([I_ref]).

Three robots (docs/robot.md §1): (a) nominal, (b) every mass x10, (c) half the
rest length. Free space; the box must contain the straight configuration
(the paper's target T_1 = {theta_i = 0}; docs/feasibility.md §1 explains why it is a
*target configuration* here, with dL = -0.3 m, -0.2 m for the heavy robot, half
for the short one). Alg. 1 runs in both modes on the same budget: ``"paper"``
(boxes drawn as on Alg. 1 lines 4-5; they essentially never contain a set of
measure zero, so we expect no box) and ``"anchored"`` (boxes around the target
configuration); the face-by-face growth (:func:`pccjax.grow_box`) gets a
tenth of that budget at the full size, final checks included (``_common.GROW_BUDGET``).
The largest box found is drawn. Workspace volume: voxel count (edge 5 cm) of the tips of 10^5
uniform samples of the box (10^4 at the small size).

Forces (docs/actuation.md §5): every box reports ``max_force_N``, the largest chamber
force its evaluated points need (the paper's vacuum is unbounded), and each case
``at_force_bound``: the same robot with every chamber force bounded by ``CLAIM_BOUND``
(30 N), its feasible fraction and certified box from ``experiments/force_budget.py``'s
procedure (same samples, keys and budgets as that experiment). The paper's claim that
the x10-mass robot reaches a much smaller workspace is judged both unbounded and at
that bound.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common  # noqa: E402
import force_budget  # noqa: E402

NAME = "fig6_workspace"
VOXEL = 0.05
# the finite chamber force bound [N] at which the x10-mass claim is judged too (the
# paper's vacuum is unbounded; docs/actuation.md §5): the boxes and fractions of
# experiments/force_budget.py at this bound (same samples, keys and budgets)
CLAIM_BOUND = 30.0
BUDGETS = {"small": dict(n_trials=100, n_check=100, n_workspace=10_000),
           "full": dict(n_trials=1000, n_check=1000, n_workspace=100_000)}
CASES = (
    ("nominal", dict(mass_scale=1.0, length_scale=1.0), -0.3),
    ("mass_x10", dict(mass_scale=10.0, length_scale=1.0), -0.2),
    ("half_length", dict(mass_scale=1.0, length_scale=0.5), -0.15),
)


def _box_dict(res):
    found = res.status == "found"
    return {
        "status": res.status,
        "lower": np.asarray(res.box.lower).tolist() if found else None,
        "upper": np.asarray(res.box.upper).tolist() if found else None,
        "objective": float(res.objective) if found else None,
        "n_checked": int(res.n_checked),
        "n_accepted": int(res.n_accepted),
        # the largest chamber force [N] the box's evaluated points need (None: no box)
        "max_force_N": float(res.max_force) if found else None,
    }


def _feasible_fraction(key, robot, scenario, n):
    import jax
    import jax.numpy as jnp

    lo, hi = scenario.lower, scenario.upper
    q = lo[None, :] + jax.random.uniform(key, (n, lo.shape[0]), dtype=lo.dtype) * (hi - lo)[None, :]
    mm, _ = _common.sample_margins()(robot, scenario, q)  # one executable for the three robots
    return float(jnp.mean(mm >= 0)), np.asarray(q[jnp.argmax(mm)]), float(jnp.max(mm))


def _claim_at_bound(nom, heavy):
    """The x10-mass claim at ``CLAIM_BOUND``: certified volumes (0 without a certified
    box) and feasible fractions."""
    def volume(e):
        return e["box"]["workspace_volume_m3"] if e["box"]["certified"] else 0.0

    return {"force_bound_N": CLAIM_BOUND,
            "nominal_volume_m3": volume(nom), "mass_x10_volume_m3": volume(heavy),
            "nominal_feasible_fraction": nom["feasible_fraction"],
            "mass_x10_feasible_fraction": heavy["feasible_fraction"],
            "nominal_box_certified": nom["box"]["certified"], "mass_x10_box_certified": heavy["box"]["certified"],
            "holds": bool(volume(heavy) < 0.5 * volume(nom))}


def run(out: Path, *, seed: int = 0, size: str = "full") -> dict:
    import jax
    import jax.numpy as jnp

    import pccjax as p
    from pccjax import plotting
    from pccjax import FindBoxOptions, config_margins, find_feasible_box
    from pccjax import make_scenario
    from pccjax import grow_box
    from pccjax import tip_workspace, voxel_volume

    _common.check_size(size)
    budget = BUDGETS[size]
    out = Path(out)
    key = jax.random.PRNGKey(seed)
    metrics = {"experiment": NAME, "size": size, "seed": seed, "voxel_m": VOXEL,
               "volume_estimator": f"voxel count (edge {VOXEL} m) of the tips of "
                                   f"{budget['n_workspace']} uniform samples of the box",
               "budget": {k: budget[k] for k in ("n_trials", "n_check")}, "cases": {}}
    fig = None
    panels = []
    for i, (label, scales, dl) in enumerate(CASES):
        robot = p.paper_robot(**scales)
        q_t = np.tile([0.0, 0.0, dl], robot.n_segments)
        scenario = make_scenario(robot, target_configurations=q_t)
        case = {"robot": scales, "target_configuration": q_t.tolist()}
        m_t = config_margins(robot, scenario, jnp.asarray(q_t))
        case["target_configuration_actuation_margin_Nm"] = np.asarray(m_t.actuation).tolist()
        case["target_configuration_max_force_N"] = np.asarray(m_t.max_force).tolist()
        # how much of I_q is feasible at all (uniform samples of the limits)
        n_f = budget["n_workspace"]
        ok, q_best, m_best = _feasible_fraction(jax.random.fold_in(key, 200 + i), robot, scenario, n_f)
        case["feasible_fraction_of_limits"] = {"fraction": ok, "n_samples": n_f}
        for mode in ("paper", "anchored"):
            with _common.Stopwatch() as sw:
                opts = FindBoxOptions(n_trials=budget["n_trials"], n_check=budget["n_check"], mode=mode)
                res = find_feasible_box(jax.random.fold_in(key, 2 * i + (mode == "anchored")), robot, scenario,
                                        options=opts)
            case[mode] = {**_box_dict(res), "wall_time_s": sw.seconds}
            _common.progress(f"  {label} {mode}: {res.status}, objective {case[mode]['objective']}, {sw.seconds:.1f} s")
        grow_options = _common.grow_options(size)
        budget_grow = grow_options.n_check_budget
        with _common.Stopwatch() as sw:
            res = grow_box(jax.random.fold_in(key, 50 + i), robot, scenario, options=grow_options)
        case["grow"] = {**_box_dict(res), "n_evaluated": int(res.n_evaluated), "budget": budget_grow,
                        "wall_time_s": sw.seconds}
        _common.progress(f"  {label} grow: {res.status}, objective {case['grow']['objective']}, {sw.seconds:.1f} s")
        if res.status != "found" and m_best >= 0:
            # the target configuration cannot be held: grow instead from the most feasible
            # sample of the limits, without the target configuration (reported separately)
            free = make_scenario(robot)
            res = grow_box(jax.random.fold_in(key, 300 + i), robot, free, q_best, options=grow_options)
            case["grow_without_target_configuration"] = {**_box_dict(res), "anchor": q_best.tolist(),
                                                         "n_evaluated": int(res.n_evaluated)}
            _common.progress(f"  {label} grow from a feasible sample: {res.status}, objective "
                             f"{case['grow_without_target_configuration']['objective']}")
        found = [case[k] for k in ("grow", "anchored", "paper", "grow_without_target_configuration")
                 if k in case and case[k]["status"] == "found"]
        best = max(found, key=lambda c: c["objective"]) if found else case["paper"]
        case["best"] = next(k for k in ("grow", "anchored", "paper", "grow_without_target_configuration")
                            if case.get(k) is best)
        if best["status"] == "found":
            tips = np.asarray(tip_workspace(jax.random.fold_in(key, 100 + i), robot, (jnp.asarray(best["lower"]), jnp.asarray(best["upper"])), n_samples=budget["n_workspace"]))
            case["workspace_volume_m3"] = voxel_volume(tips, VOXEL)
            case["workspace_extent_m"] = {"min": tips.min(0).tolist(), "max": tips.max(0).tolist()}
            case["theta_range_rad"] = np.stack([best["lower"], best["upper"]]).reshape(2, -1, 3)[:, :, 1].T.tolist()
        else:
            tips = np.zeros((0, 3))
            case["workspace_volume_m3"] = 0.0
        case["max_force_N"] = best["max_force_N"]  # of the best box (None: no box)
        # the same robot at a finite force bound (force_budget's procedure and numbers)
        at, _ = force_budget.robot_metrics(key, i, scales, dl, (CLAIM_BOUND,), size, label=f"{label} at")
        case["at_force_bound"] = at["bounds"][force_budget.bound_label(CLAIM_BOUND)]
        metrics["cases"][label] = case
        panels.append((label, robot, q_t, best, tips))

    nom, heavy = metrics["cases"]["nominal"], metrics["cases"]["mass_x10"]
    metrics["claims"] = {
        "paper: x10 mass reaches a much smaller area": {
            "nominal_volume_m3": nom["workspace_volume_m3"], "mass_x10_volume_m3": heavy["workspace_volume_m3"],
            "holds": bool(heavy["workspace_volume_m3"] < 0.5 * nom["workspace_volume_m3"]),
            "criterion": "x10 volume < half the nominal volume",
            "nominal_max_force_N": nom["max_force_N"], "mass_x10_max_force_N": heavy["max_force_N"],
            "at_force_bound": _claim_at_bound(nom["at_force_bound"], heavy["at_force_bound"]),
        },
        "paper-mode boxes contain the straight configuration": {
            "found": [metrics["cases"][c]["paper"]["status"] == "found" for c, _, _ in CASES],
        },
    }
    metrics["status"] = "ok" if all(metrics["cases"][c]["grow"]["status"] == "found" for c, _, _ in CASES) \
        else "some case found no box"

    plt = plotting.pyplot()
    fig = plt.figure(figsize=(15, 5))
    for j, (label, robot, q_t, best, tips) in enumerate(panels):
        ax = fig.add_subplot(1, 3, j + 1, projection="3d")
        plotting.draw_points(ax, tips, s=0.5, alpha=0.1)
        plotting.draw_robot(ax, robot, jnp.asarray(q_t))
        pts = [np.asarray(p.backbone(robot, jnp.asarray(q_t)))]
        if best["status"] == "found":
            for q in (best["upper"], 0.5 * (np.asarray(best["lower"]) + np.asarray(best["upper"]))):
                pts.append(plotting.draw_robot(ax, robot, jnp.asarray(q), color="0.4", lw=1.0))
        plotting.set_equal_3d(ax, np.concatenate([tips.reshape(-1, 3)] + pts))
        vol = metrics["cases"][label]["workspace_volume_m3"]
        method = metrics["cases"][label]["best"]
        ax.set_title(f"({'abc'[j]}) {label}: {best['status']} ({method}), V = {vol:.3f} m$^3$", fontsize=8)
    plotting.save_figure(fig, out / "fig6_workspace.png")
    metrics["figures"] = ["fig6_workspace.png"]
    _common.write_metrics(out, metrics)
    return metrics


if __name__ == "__main__":
    sys.exit(_common.script_main(sys.modules[__name__]))
