"""How much force does the workspace need? The feasible set and the certified box of the
nominal and the x10-mass paper robots against the chambers' force bound (docs/actuation.md §5; beyond the paper, whose vacuum chambers are unbounded).

For each robot and each bound in ``BOUNDS`` (3, 10, 30, 100 N and unbounded, where the
scenario's singular band at ``pccjax.SINGULAR_FORCE`` = 1e4 N applies):

- the feasible fraction of the limits ``I_q``: the same uniform samples for every bound
  and both robots (free space), evaluated with the margins at that bound; beside it the
  fraction predicted from the unbounded run's ``max_force`` (a configuration is feasible
  at a bound ``F`` below the band exactly when it is feasible unbounded and needs at most
  ``F``: the number of samples where the two disagree is reported) and the distribution
  of the force the feasible configurations need;
- a box (:func:`pccjax.grow_box`, the experiments' budget ``_common.GROW_BUDGET``) that
  contains the straight configuration as Fig. 6 does (dL = -0.3 m, -0.2 m for the heavy
  robot); where that configuration cannot be held at the bound, grown instead without it
  from one anchor for every bound: the most feasible sample (largest min margin, as Fig.
  6 picks its anchor) at the smallest bound that has a feasible sample; certified
  (:func:`pccjax.certify_box`), its ``max_force`` and its tip workspace volume (voxel
  count of edge 5 cm, as Fig. 6). Uncertified boxes are reported as such (their volume
  is not a certified one).

One figure, two panels: the feasible fraction and the box's workspace volume against the
bound. Keys: one stream per quantity (samples, growth, fallback growth, certification,
workspace), the same for every bound of a robot (common random numbers).
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common  # noqa: E402

NAME = "force_budget"
VOXEL = 0.05
BOUNDS = (3.0, 10.0, 30.0, 100.0, math.inf)
ROBOTS = (
    ("nominal", dict(mass_scale=1.0), -0.3),
    ("mass_x10", dict(mass_scale=10.0), -0.2),
)
BUDGETS = {"small": dict(n_samples=10_000, n_workspace=10_000, n_certify=2**12),
           "full": dict(n_samples=100_000, n_workspace=100_000, n_certify=2**17)}
QUANTILES = (0.5, 0.9, 0.99, 1.0)


def bound_label(f: float) -> str:
    return "unbounded" if math.isinf(f) else f"{f:g} N"


def uniform_limits(key, scenario, n):
    """``n`` uniform samples (n, 3n) of the scenario's limits (as Fig. 6 draws them)."""
    import jax

    lo, hi = scenario.lower, scenario.upper
    return lo[None, :] + jax.random.uniform(key, (n, lo.shape[0]), dtype=lo.dtype) * (hi - lo)[None, :]


def feasible_set(robot, scenario, q):
    """Margins of the samples ``q`` at the robot's force bound: (min margin, max force)
    as NumPy arrays."""
    mm, force = _common.sample_margins()(robot, scenario, q)
    return np.asarray(mm), np.asarray(force)


def bounded_box(keys, robot, q_t, size, anchor=None, *, label=""):
    """A certified box at the robot's force bound: grown around the straight
    configuration ``q_t`` (which it must contain), or, when that one cannot be held,
    from the feasible configuration ``anchor`` (3n,) without it (None: no box).

    keys: (grow, fallback grow, certify, workspace). Returns the metrics dict; ``box``
    holds ``(lower, upper)`` or None."""
    import jax.numpy as jnp

    from pccjax import CertifyOptions, certify_box, grow_box
    from pccjax import make_scenario
    from pccjax import tip_workspace, voxel_volume

    k_grow, k_fall, k_cert, k_ws = keys
    b = BUDGETS[_common.check_size(size)]
    options = _common.grow_options(size)
    scenario = make_scenario(robot, target_configurations=q_t)
    with _common.Stopwatch() as sw:
        res = grow_box(k_grow, robot, scenario, options=options)
    out = {"method": "grow", "grow_status": res.status, "n_evaluated": int(res.n_evaluated)}
    if res.status != "found" and anchor is not None:
        scenario = make_scenario(robot)
        res = grow_box(k_fall, robot, scenario, anchor, options=options)
        out.update(method="grow_without_target_configuration", anchor=anchor.tolist(),
                   n_evaluated=out["n_evaluated"] + int(res.n_evaluated))
    elif res.status != "found":
        out["method"] = "none (no feasible sample)"
    out["status"] = res.status
    if res.status != "found":
        out.update(box=None, objective=None, max_force_N=None, certification=None, certified=False,
                   workspace_volume_m3=0.0, wall_time_s=sw.seconds)
        _common.progress(f"  {label}: {out['method']}, {res.status}")
        return out
    lb, ub = np.asarray(res.box.lower), np.asarray(res.box.upper)
    with _common.Stopwatch() as sw_c:
        c = certify_box(
            k_cert,
            robot,
            scenario,
            (lb, ub),
            options=CertifyOptions(n_samples=b["n_certify"], block_size=min(_common.CERTIFY_BLOCK[size], b["n_certify"])),
        )
    tips = np.asarray(tip_workspace(k_ws, robot, (jnp.asarray(lb), jnp.asarray(ub)), n_samples=b["n_workspace"]))
    theta = np.stack([lb, ub]).reshape(2, -1, 3)[:, :, 1]
    out.update(
        box={"lower": lb.tolist(), "upper": ub.tolist()}, objective=float(res.objective),
        theta_range_rad=theta.T.tolist(),
        max_force_N=float(res.max_force),
        certified=bool(c.certified),
        certification={"status": c.status, "min_margin": float(c.min_margin), "max_force_N": float(c.max_force),
                       "n_samples": int(c.n_samples), "n_points": int(c.n_points), "n_gradient": int(c.n_gradient),
                       "singular_inside": bool(c.singular_inside), "wall_time_s": sw_c.seconds},
        workspace_volume_m3=voxel_volume(tips, VOXEL),
        wall_time_s=sw.seconds,
    )
    _common.progress(f"  {label}: {out['method']}, objective {out['objective']:.3g}, max force "
                     f"{out['max_force_N']:.3g} N, {c.status}, V = {out['workspace_volume_m3']:.3f} m^3")
    return out


def _at(scales: dict, f: float):
    """The paper robot with every chamber force bounded by ``f`` [N] (inf: unbounded)."""
    import pccjax as p

    return p.paper_robot(**scales) if math.isinf(f) else p.paper_robot(**scales, force_bound=f)


def robot_metrics(key, r: int, scales: dict, dl: float, bounds, size: str, *, label: str = ""):
    """The metrics of one robot (``paper_robot(**scales)``, straight configuration with
    ``dL = dl``) at every bound in ``bounds``: the feasible fractions of the samples
    ``fold_in(key, 0)`` of its limits and the certified boxes (keys ``fold_in(key, 10 j + r)``,
    j = 1..4). Returns ``(metrics, curve)``, the curve the feasible fraction against a grid
    of bounds from the unbounded ``max_force``. Fig. 6 calls it for its finite-bound claim."""
    import jax

    import pccjax as p
    from pccjax import config_margins
    from pccjax import SINGULAR_FORCE, make_scenario

    b = BUDGETS[_common.check_size(size)]
    base = p.paper_robot(**scales)
    q_t = np.tile([0.0, 0.0, dl], base.n_segments)
    free = make_scenario(base)
    q = uniform_limits(jax.random.fold_in(key, 0), free, b["n_samples"])
    keys = [jax.random.fold_in(key, 10 * j + r) for j in (1, 2, 3, 4)]
    rm = {"robot": scales, "target_configuration": q_t.tolist(),
          "target_configuration_max_force_N": np.asarray(config_margins(base, free, q_t).max_force).tolist(),
          "n_samples": b["n_samples"], "bounds": {}}
    mm_inf, need = feasible_set(base, free, q)
    ok_inf = mm_inf >= 0
    rm["max_force_of_feasible_N"] = {f"q{int(100 * a)}": float(np.quantile(need[ok_inf], a)) if ok_inf.any()
                                     else None for a in QUANTILES}
    # the margins at every bound of BOUNDS (whatever ``bounds`` asks for), and one anchor
    # for the boxes of every bound where the straight configuration cannot be held: the
    # most feasible sample at the smallest bound with a feasible sample (feasible at
    # every larger bound too)
    mm_at = {f: mm_inf if math.isinf(f) else feasible_set(_at(scales, f), free, q)[0]
             for f in sorted(set(BOUNDS) | set(bounds))}
    anchor_bound = next((f for f in mm_at if mm_at[f].max() >= 0), None)
    anchor = None if anchor_bound is None else np.asarray(q[int(np.argmax(mm_at[anchor_bound]))])
    rm["fallback_anchor"] = {"force_bound_N": anchor_bound, "q": None if anchor is None else anchor.tolist()}
    for f in bounds:
        robot = _at(scales, f)
        ok = mm_at[f] >= 0
        predicted = ok_inf if math.isinf(f) else ok_inf & (need <= f)
        entry = {"force_bound_N": f, "feasible_fraction": float(ok.mean()), "n_feasible": int(ok.sum()),
                 "feasible_fraction_from_max_force": float(predicted.mean()),
                 "n_disagree_with_max_force": int(np.sum(ok != predicted))}
        entry["box"] = bounded_box(keys, robot, q_t, size, anchor if ok.any() else None,
                                   label=f"{label} {bound_label(f)}")
        rm["bounds"][bound_label(f)] = entry
    grid = np.logspace(-1, math.log10(SINGULAR_FORCE), 200)
    return rm, (grid, np.array([np.mean(ok_inf & (need <= g)) for g in grid]))


def run(out: Path, *, seed: int = 0, size: str = "full") -> dict:
    import jax

    from pccjax import SINGULAR_FORCE

    _common.check_size(size)
    b = BUDGETS[size]
    out = Path(out)
    key = jax.random.PRNGKey(seed)
    metrics = {"experiment": NAME, "size": size, "seed": seed, "voxel_m": VOXEL,
               "bounds_N": list(BOUNDS), "bound_labels": [bound_label(f) for f in BOUNDS],
               "singular_force_N": SINGULAR_FORCE,
               "budget": {**b, "grow": _common.GROW_BUDGET[size]},
               "volume_estimator": f"voxel count (edge {VOXEL} m) of the tips of {b['n_workspace']} "
                                   "uniform samples of the box",
               "robots": {}}
    curves = {}
    for r, (label, scales, dl) in enumerate(ROBOTS):
        metrics["robots"][label], curves[label] = robot_metrics(key, r, scales, dl, BOUNDS, size, label=label)

    robots = metrics["robots"]
    fractions = {label: [robots[label]["bounds"][bound_label(f)]["feasible_fraction"] for f in BOUNDS]
                 for label, _, _ in ROBOTS}
    median = {label: robots[label]["max_force_of_feasible_N"]["q50"] for label, _, _ in ROBOTS}
    metrics["claims"] = {
        "feasible fraction is non-increasing as the bound shrinks": {
            label: bool(np.all(np.diff(fr) >= 0)) for label, fr in fractions.items()},
        "x10 mass needs more force than nominal (median over the feasible samples)": {
            **{f"{label}_N": m for label, m in median.items()},
            "holds": bool(None not in median.values() and median["mass_x10"] > median["nominal"])},
        "max_force agrees with the verdict at every finite bound": bool(all(
            e["n_disagree_with_max_force"] == 0 for rm in robots.values() for e in rm["bounds"].values())),
        "certified workspace volume [m^3] per bound (None: no certified box)": {
            label: {k: (e["box"]["workspace_volume_m3"] if e["box"]["certified"] else None)
                    for k, e in robots[label]["bounds"].items()} for label, _, _ in ROBOTS},
    }
    metrics["status"] = "ok" if all(robots[label]["bounds"]["unbounded"]["box"]["certified"]
                                    for label, _, _ in ROBOTS) else "some unbounded box not certified"
    _figure(out, metrics, curves)
    metrics["figures"] = ["force_budget.png"]
    _common.write_metrics(out, metrics)
    return metrics


def _figure(out, metrics, curves):
    from pccjax import plotting
    from pccjax import SINGULAR_FORCE

    plt = plotting.pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    finite = [f for f in BOUNDS if not math.isinf(f)]
    x_inf = 3 * SINGULAR_FORCE  # where "unbounded" (the singular band's bound) is drawn
    xs = finite + [x_inf]
    for (label, _, _), color in zip(ROBOTS, ("tab:blue", "tab:red")):
        rm = metrics["robots"][label]
        entries = [rm["bounds"][bound_label(f)] for f in BOUNDS]
        grid, frac = curves[label]
        axes[0].plot(grid, frac, color=color, lw=1.0, alpha=0.6)
        fr = [e["feasible_fraction"] for e in entries]
        axes[0].plot([x for x, v in zip(xs, fr) if v > 0], [v for v in fr if v > 0], "o", color=color, label=label)
        vol = [e["box"]["workspace_volume_m3"] for e in entries]
        cert = [e["box"]["certified"] for e in entries]
        axes[1].plot(xs, vol, "-", color=color, lw=1.0, alpha=0.6)
        axes[1].plot([x for x, c in zip(xs, cert) if c], [v for v, c in zip(vol, cert) if c], "o", color=color,
                     label=f"{label}: certified box")
        if not all(cert):
            axes[1].plot([x for x, c in zip(xs, cert) if not c], [v for v, c in zip(vol, cert) if not c], "o",
                         mfc="none", color=color, label=f"{label}: no box, or not certified")
        for x, e in zip(xs, entries):
            f = e["box"]["max_force_N"]
            if f is not None:
                axes[1].annotate(f"{f:.3g} N", (x, e["box"]["workspace_volume_m3"]), fontsize=6,
                                 textcoords="offset points", xytext=(3, 4), color=color)
    ticks = finite + [1e3, SINGULAR_FORCE, x_inf]
    for ax in axes:
        ax.set_xscale("log")
        ax.set_xlim(2, 5 * SINGULAR_FORCE)
        ax.set_xticks(ticks)
        ax.set_xticklabels([f"{f:g}" for f in finite] + ["1e3", "1e4", "unb."])
        ax.minorticks_off()
        ax.set_xlabel("chamber force bound [N] (unb.: singular band, 1e4 N)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    axes[0].set_yscale("log")
    axes[0].set_ylabel("feasible fraction of $I_q$ (free space)")
    axes[0].set_title("feasible configurations (dots; 0 not drawn), line: from the unbounded max force",
                      fontsize=8)
    axes[1].set_ylabel("tip workspace of the box [m$^3$]")
    axes[1].set_title("box around the straight pose (x10: from a feasible sample); labels: force it needs",
                      fontsize=8)
    plotting.save_figure(fig, out / "force_budget.png")


if __name__ == "__main__":
    sys.exit(_common.script_main(sys.modules[__name__]))
