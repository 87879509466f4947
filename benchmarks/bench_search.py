"""Box search benchmark: Algorithm 1 against the face-by-face growth at equal cost, every
model evaluation counted (docs/feasibility.md §1 and docs/performance.md §3).

The unit of cost is one *evaluation equivalent*: the compute time of one margin
evaluation of one configuration (:func:`pccjax.config_margins`). Counted:

- Alg. 1 (:func:`pccjax.find_feasible_box`, ``"anchored"`` around the scenario's target
  configuration, and ``"paper"``): ``BoxResult.n_evaluated``, the configurations it
  actually evaluated (trials that cannot beat the optimum are skipped, a trial stops at
  its first infeasible round; the nominal ``trials x checks`` is not work). Each is one
  margin evaluation of Alg. 1's fused kernel, whose time per configuration is measured
  beside ``config_margins``' (``alg1_kernel``) but charged as 1;
- the growth (:func:`pccjax.grow_box` with ``costs=pccjax._src.feasibility.grow.EVALUATION_COSTS``):
  its IK (per step and start), point evaluations, slab samples, gradient steps and final
  checks, at the costs in ``EVALUATION_COSTS``; ``GrowResult.counts`` gives them by kind
  and ``n_evaluated`` their total, which never exceeds the budget. The costs are
  re-measured here (same process, same batch of 1024 configurations, float64): a
  value-and-gradient as the gradient search runs it (both families' branches, the
  family index being batched) and one IK step, each against the vmapped margins.

For each Alg. 1 size (``--sizes``, trials x checks) the growth gets a budget equal to
what Alg. 1 anchored evaluated (``grow_equal``), with the richest of two option sets
(:data:`TIERS`) that the budget pays for with room for 20 slab tests (else the lean one
if it fits at all, else "budget too small" with what it would need). The wall time of
every search is printed beside its count: the first call (compiling) and a second one
(same key, same result, compiled).

Every box found is certified (:func:`pccjax.certify_box`, ``--samples`` fresh samples +
2^(3n) corners + face centres + aligned points + gradient search; not counted for
either search) and its tip workspace measured (:func:`pccjax.tip_workspace` of
``--workspace`` uniform samples of the box, :func:`pccjax.voxel_volume` with 5 cm
voxels, the same key for every box of a scenario). The paper's objective ``1/2 ||q_ub -
q_lb||^2`` rewards phi width even where theta = 0, where phi moves no point: the phi part
of the objective is printed, and the volume is the figure that counts reachable space.
An uncertified box is reported as uncertified with its figures, never as 0.

Scenarios: every file in ``experiments/scenarios/`` and the three Fig. 6 robots
(``fig6_nominal``, ``fig6_mass_x10``, ``fig6_half_length``: free space, the box must
contain the straight configuration, as in ``experiments/fig6_workspace.py``). A line per
scenario and size says which search wins on certified objective and on certified
volume. Figures go to ``benchmarks/results/bench_search[.quick].json``
(``benchmarks/_report.py``). Runs in a plain process (one CPU device, the library's
host threads) unless ``--host-devices N``.

    python benchmarks/bench_search.py --quick          # 3 seeds, ~10 minutes on 2 cores
    python benchmarks/bench_search.py                  # 10^3 and 10^4 trials x 10^3, 10^6 certification samples
    python benchmarks/bench_search.py --only wall_target fig7_c --sizes 1000x1000
"""

from __future__ import annotations

import argparse
import os
import sys

if __name__ == "__main__":  # before jax is imported
    for i, a in enumerate(sys.argv):
        n = a.split("=", 1)[1] if a.startswith("--host-devices=") else (
            sys.argv[i + 1] if a == "--host-devices" and i + 1 < len(sys.argv) else None)
        if n is not None:
            os.environ["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={int(n)}"

import time  # noqa: E402
from pathlib import Path  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "benchmarks")]  # this checkout's pccjax, not an installed one

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from _report import Report, machine, machine_line  # noqa: E402

import pccjax as p  # noqa: E402
from pccjax import CertifyOptions, FindBoxOptions, IKOptions, certify_box, find_feasible_box, grow_box, tip_workspace, voxel_volume  # noqa: E402
from pccjax._src.feasibility.budget import EVALUATION_COSTS  # noqa: E402
from pccjax._src.feasibility.grow import grow_prices  # noqa: E402
from pccjax._src.feasibility.grow_options import GrowOptions  # noqa: E402
from pccjax._src.feasibility.scenario_file import load_scenario  # noqa: E402
from pccjax._src.feasibility.scenario import make_scenario, padded_for_evaluation

VOXEL = 0.05
FIG6 = (("fig6_nominal", dict(mass_scale=1.0, length_scale=1.0), -0.3),
        ("fig6_mass_x10", dict(mass_scale=10.0, length_scale=1.0), -0.2),
        ("fig6_half_length", dict(mass_scale=1.0, length_scale=0.5), -0.15))


def _full(budget: int) -> GrowOptions:
    """grow_box's defaults with final checks sized to the budget (1/20 of it, 64 to
    2048 samples) and 2 x 2 gradient searches of 30 steps."""
    return GrowOptions(final=CertifyOptions(n_samples=int(np.clip(budget // 20, 64, 2048)), n_starts=2, n_pgd_steps=30),
                       **GROW_FIXED)


# small budgets: 16-sample slab tests with 8 gradient steps, final checks of 32
# samples without the corners, 4 IK starts of 30 steps
GROW_FIXED = dict(schedule="rounds", n_bisect=10, costs=EVALUATION_COSTS)
LEAN = GrowOptions(n_slab=16, n_pgd=8, final=CertifyOptions(n_samples=32, corners=False, n_starts=2, n_pgd_steps=10),
                   final_reserve=2, n_ik_starts=4, ik=IKOptions(n_steps=30), **GROW_FIXED)
TIERS = (("full", _full), ("lean", lambda budget: LEAN))
MIN_GROWTH_TESTS = 20


def scenarios(only=None) -> dict:
    """name -> (robot, scenario): every scenario file, then the Fig. 6 robots."""
    out = {}
    for f in sorted((ROOT / "experiments" / "scenarios").glob("*.toml")):
        out[f.stem] = load_scenario(f)
    for name, scales, dl in FIG6:
        robot = p.paper_robot(**scales)
        out[name] = (robot, make_scenario(robot, target_configurations=np.tile([0.0, 0.0, dl], robot.n_segments)))
    return {k: v for k, v in out.items() if not only or k in only}


# --------------------------------------------------------------------------- cost ratios


def _best(fns: dict, repeats: int) -> dict:
    """Best wall time of each function (called once first), calls alternated."""
    for f in fns.values():
        jax.block_until_ready(f())
    best = dict.fromkeys(fns, np.inf)
    for _ in range(repeats):
        for k, f in fns.items():
            t = time.perf_counter()
            jax.block_until_ready(f())
            best[k] = min(best[k], time.perf_counter() - t)
    return best


def measure_costs(robot, scenario, batch: int = 1024, repeats: int = 5, ik_steps: int = 20) -> dict:
    """Per-configuration compute time of the growth's kinds of work against one margin
    evaluation (the vmapped :func:`pccjax._src.feasibility.point_search.point_eval`), same batch, same
    process: ratios (evaluation equivalents) and the margin evaluation's time."""
    import functools

    from pccjax._src.feasibility.inclusion import sample_evaluator
    from pccjax._src.feasibility.point_search import _family_min, pgd, point_eval, slab_samples
    from pccjax._src.feasibility.sampling import key_data

    ps = padded_for_evaluation(jax.tree.map(lambda x: jnp.asarray(x, dtype=robot.dtype), scenario))
    lo, hi = np.asarray(scenario.lower, np.float64), np.asarray(scenario.upper, np.float64)
    rng = np.random.default_rng(0)
    q = jnp.asarray(lo + (hi - lo) * rng.uniform(size=(batch, lo.size)))
    fam = jnp.asarray(np.arange(batch) % 2, dtype=jnp.int32)
    ev = jax.jit(jax.vmap(point_eval, in_axes=(None, None, 0)))
    value = [functools.partial(_family_min, robot, ps, family=f) for f in (0, 1)]
    vg = [jax.value_and_grad(v) for v in value]
    vg_switch = jax.jit(jax.vmap(lambda x, f: jax.lax.switch(f, vg, x)))  # as pgd runs it
    vg_fam = [jax.jit(jax.vmap(v)) for v in vg]
    tips = np.asarray(jax.vmap(lambda x: p.tip_position(robot, x))(q)) + 0.05
    box = (lo, hi)
    ik = {s: (lambda s=s: p.constrained_ik(robot, box, tips, q, options=p.IKOptions(n_steps=s))) for s in (1, 1 + ik_steps)}
    alg1 = sample_evaluator("curvature", 1024, None)
    keys = jnp.asarray(np.repeat(np.asarray(key_data(jax.random.key(0)))[None], batch, 0))
    js = jnp.arange(batch, dtype=jnp.uint32)
    lbs, ubs = jnp.asarray(np.repeat(lo[None], batch, 0)), jnp.asarray(np.repeat(hi[None], batch, 0))
    fns = {"eval": lambda: ev(robot, ps, q), "vg_switch": lambda: vg_switch(q, fam),
           "vg_actuation": lambda: vg_fam[0](q), "vg_clearance": lambda: vg_fam[1](q),
           "ik_short": ik[1], "ik_long": ik[1 + ik_steps],
           "alg1_kernel": lambda: alg1(robot, ps, keys, js, lbs, ubs)}
    t = _best(fns, repeats)
    e = t["eval"]
    out = dict(eval_us=e / batch * 1e6, gradient_step=t["vg_switch"] / e, gradient_actuation=t["vg_actuation"] / e,
               gradient_clearance=t["vg_clearance"] / e, ik_step=(t["ik_long"] - t["ik_short"]) / ik_steps / e,
               alg1_kernel=t["alg1_kernel"] / e)
    # in situ: grow_box's gradient search runs 2 starts per call, its slab test 64 samples
    # per call; wall per step and start, and per slab sample, against a batched evaluation
    lo_j, hi_j = jnp.asarray(lo), jnp.asarray(hi)
    starts, fams = q[:2], jnp.array([0, 1], dtype=jnp.int32)
    k = key_data(jax.random.key(1))
    situ = {"pgd_long": lambda: pgd(robot, ps, lo_j, hi_j, starts, fams, 0.5, 1e-3, 101),
            "pgd_short": lambda: pgd(robot, ps, lo_j, hi_j, starts, fams, 0.5, 1e-3, 1),
            "slab64": lambda: slab_samples(robot, ps, k, lo_j, hi_j, n=64)}
    ts = _best(situ, repeats)
    out["in_situ_gradient_step"] = (ts["pgd_long"] - ts["pgd_short"]) / 100 / 2 / (e / batch)
    out["in_situ_slab_sample"] = ts["slab64"] / 64 / (e / batch)
    return out


# --------------------------------------------------------------------------- the searches


def _timed(fn, warm: bool):
    t = time.perf_counter()
    r = fn()
    cold = time.perf_counter() - t
    if not warm:
        return r, cold, None
    t = time.perf_counter()
    r2 = fn()
    second = time.perf_counter() - t
    assert np.array_equal(np.asarray(r.box.lower), np.asarray(r2.box.lower), equal_nan=True), "not deterministic"
    return r2, cold, second


def _options_record(o: GrowOptions) -> dict:
    """The options a row records (JSON): GrowOptions' fields but the costs, with the
    final checks' and the IK's as dicts."""
    d = {k: v for k, v in o._asdict().items() if k != "costs"}
    return {**d, "final": o.final._asdict(), "ik": o.ik._asdict()}


def grow_options(robot, scenario, budget: int):
    """(tier, options, need) of the richest tier the budget pays for (module
    docstring), or (None, None, the lean tier's need)."""
    for tier, make in TIERS:
        opts = make(budget)
        pr = grow_prices(robot, scenario, options=opts)
        if pr["need"] + MIN_GROWTH_TESTS * pr["test"] <= budget:
            return tier, opts, pr["need"]
    return ("lean", opts, pr["need"]) if pr["need"] <= budget else (None, None, pr["need"])


def _phi_objective(lb, ub) -> float:
    d = (np.asarray(ub) - np.asarray(lb))[0::3]
    return float(0.5 * d @ d)


def assess(key, robot, scenario, row: dict, lb, ub, args):
    """Certification and tip-workspace volume of a found box, into ``row``."""
    t = time.perf_counter()
    c = certify_box(
        jax.random.fold_in(key, 99),
        robot,
        scenario,
        (lb, ub),
        options=CertifyOptions(n_samples=args.samples),
    )
    tips = np.asarray(tip_workspace(jax.random.fold_in(key, 100), robot, (lb, ub), n_samples=args.workspace))
    row.update(certified=bool(c.certified), min_margin=float(c.min_margin), n_violating=int(c.n_violating),
               singular_inside=bool(c.singular_inside), volume_m3=voxel_volume(tips, VOXEL),
               objective_phi=_phi_objective(lb, ub), assess_s=time.perf_counter() - t,
               lower=np.asarray(lb).tolist(), upper=np.asarray(ub).tolist())


def run_alg1(key, robot, scenario, mode, trials, checks, args):
    fn = lambda: find_feasible_box(key, robot, scenario, options=FindBoxOptions(n_trials=trials, n_check=checks, mode=mode), progress=False)
    r, cold, warm = _timed(fn, args.warm)
    row = dict(method=f"alg1_{mode}", status=str(r.status), found=r.status == "found", objective=float(r.objective),
               n_evaluated=int(r.n_evaluated), counts={"samples": int(r.n_evaluated)},
               nominal_checks=int(r.n_checked) * checks, wall_s=warm if warm is not None else cold, cold_s=cold)
    if row["found"]:
        assess(key, robot, scenario, row, r.box.lower, r.box.upper, args)
    return row


def run_grow(key, robot, scenario, budget, args):
    tier, opts, need = grow_options(robot, scenario, budget)
    row = dict(method="grow_equal", budget=int(budget), tier=tier)
    if tier is None:
        row.update(status="budget too small", found=False, objective=float("nan"), n_evaluated=0, counts={},
                   need=int(need), wall_s=0.0, cold_s=0.0)
        return row
    fn = lambda: grow_box(jax.random.fold_in(key, 1), robot, scenario, options=opts._replace(n_check_budget=int(budget)))
    g, cold, warm = _timed(fn, args.warm)
    assert g.n_evaluated <= budget and g.n_evaluated == sum(g.counts.values())
    row.update(status=str(g.status), found=g.status == "found", objective=float(g.objective),
               n_evaluated=int(g.n_evaluated), counts=dict(g.counts), work=dict(g.work), need=int(need),
               n_tests=int(g.n_checked), n_repairs=int(g.n_repairs), wall_s=warm if warm is not None else cold,
               cold_s=cold, options=_options_record(opts))
    if row["found"]:
        assess(key, robot, scenario, row, g.box.lower, g.box.upper, args)
    return row


# --------------------------------------------------------------------------- verdicts


def verdict(a: dict, g: dict, field: str) -> str:
    """Who wins on a certified figure: "growth", "Alg. 1", "tie", or why neither."""
    def state(r):
        if r.get("status") == "budget too small":
            return f"cannot run at this cost (needs {r['need']})"
        if not r["found"]:
            return "no box"
        return None if r["certified"] else f"uncertified ({field} {r[field]:.4g})"

    sa, sg = state(a), state(g)
    if sa is None and sg is None:
        va, vg = a[field], g[field]
        if np.isclose(va, vg, rtol=1e-9, atol=0.0):
            return "tie"
        return (f"growth ({vg:.4g} vs {va:.4g}, x{vg / va:.2f})" if vg > va else
                f"Alg. 1 ({va:.4g} vs {vg:.4g}, x{va / max(vg, 1e-300):.2f})")
    if sa is None:
        return f"Alg. 1 ({a[field]:.4g}; growth: {sg})"
    if sg is None:
        return f"growth ({g[field]:.4g}; Alg. 1: {sa})"
    return f"neither (Alg. 1: {sa}; growth: {sg})"


def _winner(v: str) -> str:
    return v.split(" ", 1)[0].rstrip(",") if not v.startswith("Alg. 1") else "Alg. 1"


def print_rows(name, size, rows):
    print(f"\n== {name}, Alg. 1 {size}")
    print(f"  {'method':14s} {'status':20s} {'evaluations':>11s} {'wall s':>7s} {'cold s':>7s} {'certified':>9s} "
          f"{'objective':>9s} {'phi part':>8s} {'volume m3':>9s} {'min margin':>10s}")
    for r in rows:
        cert = "-" if not r["found"] else ("yes" if r["certified"] else "NO")
        obj = f"{r['objective']:9.4g}" if r["found"] else f"{'-':>9s}"
        phi = f"{r['objective_phi']:8.4g}" if r["found"] else f"{'-':>8s}"
        vol = f"{r['volume_m3']:9.4f}" if r["found"] else f"{'-':>9s}"
        mm = f"{r['min_margin']:10.3g}" if r["found"] else f"{'-':>10s}"
        print(f"  {r['method']:14s} {r['status'][:20]:20s} {r['n_evaluated']:11d} {r['wall_s']:7.2f} "
              f"{r['cold_s']:7.2f} {cert:>9s} {obj} {phi} {vol} {mm}")
        if r["method"] == "grow_equal":
            if r["status"] == "budget too small":
                print(f"  {'':14s} budget {r['budget']} < {r['need']} (the anchors and the final checks, lean options)")
            else:
                c = r["counts"]
                print(f"  {'':14s} budget {r['budget']} ({r['tier']} options): ik {c['ik']}, samples "
                      f"{c['samples']}, gradient {c['gradient']}, final checks {c['final']}; {r['n_tests']} slab "
                      f"tests, {r['n_repairs']} repairs")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="sizes 1000x1000 and 4000x1000, 2^16 certification "
                                                         "samples, 10^4 workspace samples")
    ap.add_argument("--sizes", nargs="*", default=None,
                    help="Alg. 1 sizes TRIALSxCHECKS (default 1000x1000 10000x1000)")
    ap.add_argument("--samples", type=int, default=None, help="certification samples per box (default 10^6)")
    ap.add_argument("--workspace", type=int, default=None, help="tip-workspace samples per box (default 10^5)")
    ap.add_argument("--seed", type=int, default=0, help="first seed")
    ap.add_argument("--seeds", type=int, default=None, help="seeds per scenario and size (default 5, quick 3)")
    ap.add_argument("--only", nargs="*", help="scenario names (file stems, fig6_nominal, ...)")
    ap.add_argument("--no-warm", dest="warm", action="store_false",
                    help="time the first (compiling) call only, not a second one")
    ap.add_argument("--repeats", type=int, default=5, help="timed calls (best) of each cost ratio")
    ap.add_argument("--host-devices", type=int, default=None,
                    help="XLA host devices (sets XLA_FLAGS before jax is imported; default: a plain process)")
    ap.add_argument("--json", default=None, help="where to write the figures (default benchmarks/results/)")
    args = ap.parse_args(argv)
    sizes = args.sizes or (["1000x1000", "4000x1000"] if args.quick else ["1000x1000", "10000x1000"])
    sizes = [tuple(int(x) for x in s.lower().split("x")) for s in sizes]
    args.samples = args.samples or (2**16 if args.quick else 10**6)
    args.workspace = args.workspace or (10**4 if args.quick else 10**5)
    args.seeds = args.seeds or (3 if args.quick else 5)

    info = machine(jax)
    print(f"pccjax bench_search | {machine_line(info)}")
    print(f"dtype float64 (x64 on) | cost unit: one margin evaluation of one configuration | certification "
          f"{args.samples} samples + corners + faces + gradient search | volume: {VOXEL} m voxels of "
          f"{args.workspace} tips")
    rep = Report("bench_search", args.quick, info, "float64")
    rep.check("costs_charged", dict(EVALUATION_COSTS))
    cases = scenarios(args.only)

    # ------------------------------------------------------------ cost ratios
    print(f"\ncost ratios, measured (compute time per configuration / one margin evaluation's, batch 1024, best of "
          f"{args.repeats}); charged: gradient step {EVALUATION_COSTS['gradient_step']}, IK step "
          f"{EVALUATION_COSTS['ik_step']}")
    print(f"  {'scenario':18s} {'eval us':>8s} {'grad step':>9s} {'(act':>6s} {'clear)':>6s} {'IK step':>8s} "
          f"{'Alg.1 kernel':>12s} | in situ: {'grad step':>9s} {'slab sample':>11s}")
    ratios = {}
    for name in [n for n in ("free_straight", "wall_target", "fig7_b", "fig7_c") if n in cases] or list(cases)[:1]:
        robot, sc = cases[name]
        c = measure_costs(robot, sc, repeats=args.repeats)
        ratios[name] = c
        print(f"  {name:18s} {c['eval_us']:8.3f} {c['gradient_step']:9.2f} {c['gradient_actuation']:6.2f} "
              f"{c['gradient_clearance']:6.2f} {c['ik_step']:8.2f} {c['alg1_kernel']:12.2f} | "
              f"{'':9s}{c['in_situ_gradient_step']:9.1f} {c['in_situ_slab_sample']:11.1f}")
        for k in ("gradient_step", "ik_step", "alg1_kernel", "in_situ_gradient_step", "in_situ_slab_sample"):
            rep.figure(f"cost_{k}_{name}", c[k], "evaluation equivalents",
                       f"{k}: compute time per configuration / vmapped margins' (batch 1024), {name}")
        rep.figure(f"eval_us_{name}", c["eval_us"], "us", f"one margin evaluation, vmapped over 1024, {name}")
    rep.table("cost_ratios", [dict(scenario=k, **v) for k, v in ratios.items()])
    under = {f"{k} {n}": round(v[k], 2) for n, v in ratios.items() for k in ("gradient_step", "ik_step")
             if v[k] > EVALUATION_COSTS[k] * 1.1}
    med = {k: float(np.median([v[k] for v in ratios.values()])) for k in ("gradient_step", "ik_step")}
    print(f"  median measured: gradient step {med['gradient_step']:.2f}, IK step {med['ik_step']:.2f}; "
          + ("the charged costs cover every measurement (within 10 %)" if not under else
             f"measured more than 10 % above the charged cost: {under}"))
    rep.check("undercharged_over_10_percent", under)
    print("  (in situ: the wall time of grow_box's own calls per gradient step and start, 2 starts per call, and per "
          "slab sample, 64 per call, against a batched margin evaluation: dispatch and small batches, which the "
          "counts do not charge and the wall times below include)")

    # ------------------------------------------------------------ searches
    table, per_seed, summary = [], [], []
    for name, (robot, sc) in cases.items():
        for trials, checks in sizes:
            size = f"{trials}x{checks}"
            seeds = []
            for seed in range(args.seed, args.seed + args.seeds):
                key = jax.random.fold_in(jax.random.key(seed), sum(map(ord, name)))
                rows = [run_alg1(key, robot, sc, mode, trials, checks, args) for mode in ("anchored", "paper")]
                a = rows[0]
                rows.append(run_grow(key, robot, sc, max(a["n_evaluated"], 1), args))
                g = rows[-1]
                for r in rows:
                    r.update(scenario=name, size=size, seed=seed)
                print_rows(f"{name}, seed {seed}", size, rows)
                v_obj, v_vol = verdict(a, g, "objective"), verdict(a, g, "volume_m3")
                line = dict(scenario=name, size=size, seed=seed, budget=a["n_evaluated"], objective=v_obj,
                            volume=v_vol, objective_winner=_winner(v_obj), volume_winner=_winner(v_vol))
                print(f"  -> at equal cost ({a['n_evaluated']} evaluations; growth used {g['n_evaluated']}): "
                      f"certified objective: {v_obj}; certified volume: {v_vol}")
                per_seed.append(line)
                seeds.append((a, g, line))
                table += rows
            summary.append(aggregate(name, size, seeds))
    rep.table("searches", table)
    rep.table("per_seed", per_seed)
    rep.table("summary", summary)

    print(f"\nsummary over {args.seeds} seeds (Alg. 1 anchored against the growth at Alg. 1's evaluations; medians; "
          f"objective and volume of the certified boxes only; wall: the compiled call)")
    print(f"  {'scenario':17s} {'size':>10s} | {'Alg. 1 evals':>12s} {'wall s':>6s} {'found':>5s} {'cert':>4s} "
          f"{'objective':>9s} {'volume':>7s} | {'growth evals':>12s} {'wall s':>6s} {'found':>5s} {'cert':>4s} "
          f"{'objective':>9s} {'volume':>7s} | wins on objective / volume (growth-Alg. 1-tie-neither)")
    for s in summary:
        A, G = s["alg1"], s["grow"]
        fmt = lambda v, w, f: f"{v:{w}.{f}}" if v == v else f"{'-':>{w}s}"
        print(f"  {s['scenario']:17s} {s['size']:>10s} | {A['evaluations']:12.0f} {A['wall_s']:6.2f} "
              f"{A['found']:5d} {A['certified']:4d} {fmt(A['objective'], 9, '4g')} {fmt(A['volume_m3'], 7, '3f')} | "
              f"{fmt(G['evaluations'], 12, '0f')} {fmt(G['wall_s'], 6, '2f')} {G['found']:5d} {G['certified']:4d} "
              f"{fmt(G['objective'], 9, '4g')} {fmt(G['volume_m3'], 7, '3f')} | {s['objective_tally']} / "
              f"{s['volume_tally']}")
    for s in summary:
        print(f"  {s['scenario']} {s['size']}: {s['line']}")
    for field in ("objective_winner", "volume_winner"):
        n = {w: sum(s[field] == w for s in per_seed) for w in ("growth", "Alg. 1", "tie", "neither")}
        print(f"  {field.split('_')[0]}, all runs: growth wins {n['growth']}, Alg. 1 wins {n['Alg. 1']}, ties "
              f"{n['tie']}, neither certified {n['neither']} (of {len(per_seed)})")
        rep.check(f"{field}_tally", n)
    print(f"\nfigures written to {rep.write(args.json)}")
    return rep.data


def aggregate(name, size, seeds) -> dict:
    """One scenario and size over the seeds: medians, found/certified counts, win tallies
    and a sentence."""
    def side(rows):
        found = [r for r in rows if r["found"]]
        cert = [r for r in found if r["certified"]]
        med = lambda xs: float(np.median(xs)) if xs else float("nan")
        ran = [r for r in rows if r.get("status") != "budget too small"]
        return dict(evaluations=med([r["n_evaluated"] for r in ran]), wall_s=med([r["wall_s"] for r in ran]),
                    found=len(found), certified=len(cert), objective=med([r["objective"] for r in cert]),
                    volume_m3=med([r["volume_m3"] for r in cert]), too_small=len(rows) - len(ran),
                    uncertified_objective=med([r["objective"] for r in found if not r["certified"]]),
                    uncertified_volume_m3=med([r["volume_m3"] for r in found if not r["certified"]]))

    A, G = side([a for a, _, _ in seeds]), side([g for _, g, _ in seeds])
    tally = {}
    for field in ("objective_winner", "volume_winner"):
        ws = [line[field] for _, _, line in seeds]
        tally[field] = "-".join(str(ws.count(w)) for w in ("growth", "Alg. 1", "tie", "neither"))
    n = len(seeds)

    def say(field, label):
        ws = [line[field] for _, _, line in seeds]
        g, a, t, z = (ws.count(w) for w in ("growth", "Alg. 1", "tie", "neither"))
        rest = f"; {z} with neither certified)" if z else ")"
        if g and not a:
            return f"the growth wins on certified {label} ({g} of {n} seeds" + rest
        if a and not g:
            return f"Alg. 1 wins on certified {label} ({a} of {n} seeds" + rest
        if g or a:
            return f"mixed on certified {label} (growth {g}, Alg. 1 {a}, tie {t}, neither {z} of {n})"
        return f"no comparison on {label}: neither box certified in any of {n} seeds"

    notes = []
    if A["found"] > A["certified"]:
        notes.append(f"Alg. 1 found {A['found'] - A['certified']} uncertified box(es) (median objective "
                     f"{A['uncertified_objective']:.4g}, volume {A['uncertified_volume_m3']:.3f} m3)")
    if G["found"] > G["certified"]:
        notes.append(f"the growth's box failed certification {G['found'] - G['certified']} time(s) (median "
                     f"objective {G['uncertified_objective']:.4g}, volume {G['uncertified_volume_m3']:.3f} m3)")
    if G["too_small"]:
        notes.append(f"the growth could not run at this cost {G['too_small']} time(s)")
    if not A["found"]:
        notes.append("Alg. 1 found no box")
    if G["found"] < n - G["too_small"]:
        notes.append(f"the growth found no box {n - G['too_small'] - G['found']} time(s) (anchor infeasible)")
    line = "; ".join([say("objective_winner", "objective"), say("volume_winner", "volume")] + notes)
    return dict(scenario=name, size=size, seeds=n, alg1=A, grow=G, objective_tally=tally["objective_winner"],
                volume_tally=tally["volume_winner"], line=line)


if __name__ == "__main__":
    main()
