"""Box search benchmark: Algorithm 1 against the face-by-face growth, on equal budgets.

Issue 4 (item 4) asks for a search that finds larger boxes than Alg. 1 for the same
number of checks; its target: a *certified* box at least as large as Alg. 1's with at
most 1/10 of Alg. 1's checks. For each scenario this script runs

1. Alg. 1 (:func:`pccjax.find_feasible_box`) at the paper's size
   (``--trials`` x ``--checks``, default 10^3 x 10^3) in ``"anchored"`` mode (around
   the scenario's target configuration; the paper's sampling rarely draws a box that
   contains it, so ``"paper"`` mode is run too and reported);
2. :func:`pccjax.grow_box` with a budget of 1/10 of (``grow_tenth``) and equal
   to (``grow_equal``) the configurations that Alg. 1 actually evaluated
   (``n_evaluated``, already reduced by Alg. 1's early rejection of a candidate at its
   first infeasible sample round; the nominal ``n_checked x N_check`` is ~100x larger).
   Everything grow_box evaluates counts against its budget, final checks included.
   ``grow_equal`` uses the default final checks (budget/20 samples each + 2^(3n)
   corners + face centres + aligned points + gradient steps; the anchor box's and up
   to four of the grown box's). A tenth of Alg. 1's checks (~900) cannot pay for
   one such check (the 512 corners alone), so ``grow_tenth`` runs the small-budget
   configuration :data:`LEAN`: 16-sample slab tests with 8 gradient steps, and final
   checks without corners (32 samples + face centres + aligned points + 2 x 2 x 11
   gradient steps = 127 each, three affordable). A budget that cannot pay for its
   final checks is reported as "budget too small", not exceeded;
3. :func:`pccjax.certify_box` on every box found (``--samples`` fresh
   samples, default 10^6, + 2^(3n) corners + face centres + gradient search).

Reported per method: the objective ``1/2 ||q_ub - q_lb||^2``, the checks used
(configurations evaluated by the search; certification is not counted for either
method), whether the box is certified, and its certified minimum margin. Checks are
the unit of the target, not time; the wall times are printed for information only
(the machine may be shared).

Scenarios (experiments/scenarios/): ``free_straight`` (paper Fig. 6(a): free space,
the box must contain the straight configuration), ``wall_straight`` (one wall beside
the robot, same target configuration: ``wall_target`` without its target box) and
``wall_target`` (the wall, a tip target box on the other side and the target
configuration).

    python benchmarks/bench_search.py                  # default sizes
    python benchmarks/bench_search.py --trials 200 --checks 200 --samples 100000
    python benchmarks/bench_search.py --files experiments/scenarios/*.toml   # every scenario file
"""

from __future__ import annotations

import os

os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=2")

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402
import sys  # noqa: E402
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))  # this checkout's pccjax, not an installed one
from pathlib import Path  # noqa: E402

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from pccjax import find_feasible_box  # noqa: E402
from pccjax._scenario import load_scenario  # noqa: E402
from pccjax import certify_box, grow_box  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]

# grow_box for a budget of a tenth of Alg. 1's checks (module docstring)
LEAN = dict(n_slab=16, n_pgd=8, n_final=32, final_corners=False, final_starts=2, final_pgd_steps=10,
            final_reserve=2)


def scenarios(files=None):
    """name -> (robot, scenario): the three benchmark scenarios, or the given files."""
    if files:
        return {Path(f).stem: load_scenario(f) for f in files}
    d = ROOT / "experiments" / "scenarios"
    robot, free = load_scenario(d / "free_straight.toml")
    _, wall = load_scenario(d / "wall_target.toml")
    wall_only = wall.replace(targets=np.zeros((0, 2, 3)))
    return {"free_straight": (robot, free), "wall_straight": (robot, wall_only), "wall_target": (robot, wall)}


def run(args):
    rows = []
    for name, (robot, scen) in scenarios(args.files).items():
        if args.only and name not in args.only:
            continue
        key = jax.random.key(args.seed)
        out = {"scenario": name}
        for mode in ("anchored", "paper"):
            t = time.perf_counter()
            r = find_feasible_box(key, robot, scen, n_trials=args.trials, n_check=args.checks, mode=mode,
                                  progress=False)
            out[f"alg1_{mode}"] = dict(objective=r.objective, status=r.status, n_evaluated=int(r.n_evaluated),
                                      nominal_checks=int(r.n_checked) * args.checks, seconds=time.perf_counter() - t,
                                      q_lb=np.asarray(r.q_lb).tolist(), q_ub=np.asarray(r.q_ub).tolist())
        a1 = out["alg1_anchored"]
        for label, budget in (("grow_tenth", a1["n_evaluated"] // 10), ("grow_equal", a1["n_evaluated"])):
            t = time.perf_counter()
            # everything inside the budget: for grow_equal each final check has budget/20
            # samples (at least 64) + 2^(3n) corners + face centres + aligned points +
            # 2 x 2 x 31 gradient steps, and the growth leaves room for four of them after
            # the anchor box's; grow_tenth: LEAN
            opts = LEAN if label == "grow_tenth" else dict(n_final=max(64, budget // 20), final_starts=2,
                                                            final_pgd_steps=30)
            try:
                g = grow_box(jax.random.fold_in(key, 1), robot, scen, n_check_budget=max(1, budget), **opts)
            except ValueError as e:  # the budget does not pay for the anchor box and the final checks
                out[label] = dict(objective=float("nan"), status="budget too small", n_evaluated=0, budget=budget,
                                  seconds=0.0, reason=str(e))
                continue
            out[label] = dict(objective=g.objective, status=g.status, n_evaluated=int(g.n_evaluated), budget=budget,
                              n_repairs=g.n_repairs, seconds=time.perf_counter() - t,
                              q_lb=np.asarray(g.q_lb).tolist(), q_ub=np.asarray(g.q_ub).tolist())
        for label in ("alg1_anchored", "alg1_paper", "grow_tenth", "grow_equal"):
            res = out[label]
            if res["status"] != "found":
                res.update(certified=False, min_margin=float("nan"))
                continue
            t = time.perf_counter()
            c = certify_box(jax.random.fold_in(key, 99), robot, scen, (np.array(res["q_lb"]), np.array(res["q_ub"])),
                            n_samples=args.samples)
            res.update(certified=bool(c.certified), min_margin=float(c.min_margin), n_violating=int(c.n_violating),
                       certify_seconds=time.perf_counter() - t)
        rows.append(out)
        print_row(out)
    return rows


def print_row(out):
    print(f"\n== {out['scenario']}")
    print(f"{'method':16s} {'status':22s} {'objective':>10s} {'checks':>9s} {'certified':>9s} {'min margin':>11s} {'s':>6s}")
    for label in ("alg1_anchored", "alg1_paper", "grow_tenth", "grow_equal"):
        r = out[label]
        obj = r["objective"]
        print(f"{label:16s} {r['status']:22s} {obj:10.4g} {r['n_evaluated']:9d} {str(r['certified']):>9s} "
              f"{r['min_margin']:11.3g} {r['seconds']:6.1f}")
    a = out["alg1_anchored"]
    for label in ("grow_tenth", "grow_equal"):
        g = out[label]
        if a["status"] == "found" and g["status"] == "found":
            print(f"{label} / Alg. 1 (anchored): objective x{g['objective'] / a['objective']:.2f}, checks "
                  f"{g['n_evaluated'] / a['n_evaluated']:.3f} of Alg. 1's actual ({a['n_evaluated']}) and "
                  f"{g['n_evaluated'] / max(a['nominal_checks'], 1):.4f} of its nominal n_checked x N_check "
                  f"({a['nominal_checks']})")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--trials", type=int, default=1000)
    ap.add_argument("--checks", type=int, default=1000)
    ap.add_argument("--samples", type=int, default=10**6, help="certification samples per box")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--only", nargs="*", help="scenario names to run")
    ap.add_argument("--files", nargs="*", help="scenario TOML files to run instead of the three benchmark "
                                                "scenarios (e.g. experiments/scenarios/*.toml)")
    ap.add_argument("--json", type=str, default=None, help="write the results here")
    args = ap.parse_args()
    print(f"jax {jax.__version__}, devices {jax.devices()}, Alg. 1 {args.trials} x {args.checks}, "
          f"certification {args.samples} samples")
    rows = run(args)
    print("\ntarget (issue 4 item 8): a certified box at least as large as Alg. 1's certified box "
          "(anchored; none if it fails certification) with <= 1/10 of the configurations Alg. 1 evaluated")
    met_all = True
    for out in rows:
        a, g = out["alg1_anchored"], out["grow_tenth"]
        a_obj = a["objective"] if a.get("certified") else 0.0
        met = bool(g.get("certified")) and g["objective"] >= a_obj and g["n_evaluated"] <= a["n_evaluated"] / 10
        met_all &= met
        print(f"  {out['scenario']:14s} Alg. 1 {a['objective']:.4g} (certified {a.get('certified')}, "
              f"{a['n_evaluated']} checks), grow_tenth {g['objective']:.4g} (certified {g.get('certified')}, "
              f"{g['n_evaluated']} checks) -> {'met' if met else 'NOT met'}")
    print(f"  all scenarios: {'met' if met_all else 'NOT met'}")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
