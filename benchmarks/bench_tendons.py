"""Cost of the feasibility verdict with tendons (docs/tendons.md §7), against HiGHS.

Run:  python benchmarks/bench_tendons.py [--batch 20000] [--lp-batch 300] [--quick]

The robot: the paper's (3 segments, vacuum chambers, force bound from the scenario's
singular_force) with two tendons, one to the tip and one to the end of segment 2. The
configurations: one seeded draw from the robot's limits (a mix of verdicts).

- **JAX, with tendons**: the one margins kernel (``config_margins``' core, vmapped and
  jitted over the batch): the chamber margins at the tensions of the largest margin, an
  LP in ``m + 1`` variables per configuration solved by interior points.
- **HiGHS** (``scipy.optimize.linprog``, the fastest generic LP solver at hand), the same
  verdict per configuration on the full actuator vector (``g(q) f - J_l^T T = K q + G``
  within the bounds, a feasibility LP in ``4n + m`` variables), on the first
  ``--lp-batch`` configurations; its model terms (``g``, ``J_l``, ``K q + G``) come from
  the library (batched, not timed), so only the LP is timed on its side, which favours
  it. The verdicts are compared where the kernel's margin is not within 1e-8 N m of 0.
- **JAX, without tendons** (the same robot without them: the closed-form margins),
  a labelled figure of what the LP costs over the chambers' closed form, not a speed-up
  (different work).

Compile time (first call minus a later one) is reported beside the run time. Figures
go to ``benchmarks/results/bench_tendons.json`` (``.quick.json`` with ``--quick``).
Only ratios from one run compare (the machine's speed varies).
"""

import argparse
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "benchmarks")]

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from scipy.optimize import linprog  # noqa: E402

import pccjax  # noqa: E402
from pccjax._src.feasibility.margins import margins  # noqa: E402
from pccjax._src.feasibility.scenario import padded_for_evaluation  # noqa: E402
from _report import Report, machine, machine_line  # noqa: E402

ROUTES = [dict(anchor=3, angle=0.3, distance=0.015), dict(anchor=2, angle=2.4, distance=[0.02, 0.012])]


def timed(fn, *args, repeats=3):
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    first = time.perf_counter() - t0
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t0)
    return out, best, max(first - best, 0.0)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=20000)
    ap.add_argument("--lp-batch", type=int, default=300)
    ap.add_argument("--quick", action="store_true", help="--batch 2000 --lp-batch 100")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    if args.quick:
        args.batch, args.lp_batch = 2000, 100
    info = machine(jax)
    print(machine_line(info))
    rep = Report("bench_tendons", args.quick, info, "float64")

    plain = pccjax.paper_robot()
    robot = plain.replace(tendons=pccjax.make_tendons(plain.n_segments, ROUTES))
    n = robot.n_segments
    rng = np.random.default_rng(0)
    q = jnp.asarray(rng.uniform(np.asarray(robot.lower), np.asarray(robot.upper), (args.batch, 3 * n)))

    def kernel(r):
        sc = padded_for_evaluation(pccjax.make_scenario(r))
        return jax.jit(jax.vmap(lambda x: jnp.min(margins(r, sc, x, "curvature").actuation)))

    m_t, t_t, c_t = timed(kernel(robot), q)
    m_p, t_p, c_p = timed(kernel(plain), q)
    rep.figure("jax_tendons_us", 1e6 * t_t / args.batch, "us/config", "margins kernel with 2 tendons (LP)")
    rep.figure("jax_tendons_compile_s", c_t, "s", "its compile time (first call minus the best)")
    rep.figure("jax_chambers_us", 1e6 * t_p / args.batch, "us/config", "the same robot without tendons (closed form)")
    rep.figure("jax_chambers_compile_s", c_p, "s", "its compile time")

    # HiGHS on the full actuator vector
    k_lp = args.lp_batch
    sc = pccjax.make_scenario(robot)
    F = float(sc.singular_force)
    qs = q[:k_lp]
    g = jax.vmap(lambda x: pccjax.actuation_matrix(robot, x))(qs)
    J = jax.vmap(lambda x: pccjax.tendon_jacobian(robot, x))(qs)
    tau = jax.vmap(lambda x: pccjax.stiffness_matrix(robot) @ x + pccjax.gravity_vector(robot, x))(qs)
    g, J, tau = np.asarray(g), np.asarray(J), np.asarray(tau)
    bounds = [(-F, 0.0)] * (4 * n) + [(0.0, F)] * len(ROUTES)
    t0 = time.perf_counter()
    ok = []
    for i in range(k_lp):
        res = linprog(np.zeros(4 * n + len(ROUTES)), A_eq=np.c_[g[i], -J[i].T], b_eq=tau[i], bounds=bounds,
                      method="highs")
        ok.append(res.status == 0)
    t_lp = time.perf_counter() - t0
    rep.figure("highs_us", 1e6 * t_lp / k_lp, "us/config", f"scipy linprog (HiGHS) per configuration, first {k_lp}")
    mine = np.asarray(m_t[:k_lp])
    decided = np.abs(mine) >= 1e-8
    agree = int(np.sum((mine >= 0)[decided] == np.asarray(ok)[decided]))
    rep.check("verdicts_agree", f"{agree}/{int(decided.sum())}")
    rep.check("feasible_fraction", float(np.mean(np.asarray(m_t) >= 0)))
    r1 = rep.ratio("highs_over_jax", "highs_us", "jax_tendons_us", "the same verdict per configuration")
    r2 = rep.ratio("tendons_over_chambers", "jax_tendons_us", "jax_chambers_us",
                   "different work: the LP over the tensions against the closed form")
    print(f"JAX with tendons {rep.data['figures']['jax_tendons_us']['value']:.2f} us/config "
          f"(compile {c_t:.1f} s); without {rep.data['figures']['jax_chambers_us']['value']:.2f} us/config "
          f"(compile {c_p:.1f} s); HiGHS {rep.data['figures']['highs_us']['value']:.0f} us/config")
    print(f"ratio HiGHS / JAX (same verdicts): {r1:.0f}x; tendons / chambers-only (different work): {r2:.1f}x; "
          f"verdicts agree {agree}/{int(decided.sum())}; feasible fraction "
          f"{rep.data['checks']['feasible_fraction']:.3f}")
    print(f"wrote {rep.write(args.json)}")
    return 0 if agree == int(decided.sum()) else 1


if __name__ == "__main__":
    sys.exit(main())
