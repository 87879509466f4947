"""Feasible-box benchmark: Algorithm 2 throughput against a NumPy check written for
speed, Algorithm 1 at the paper's size, compile time, peak memory.

Every throughput counts only configurations actually evaluated, and every ratio
compares the same configurations and the same outputs (docs/performance.md §3).
Float64 unless stated. Measured:

- Alg. 2 (:func:`check_inclusion`): configurations per second over ``--checks``
  samples of one box (every sample evaluated: RNG, kinematics, gravity, actuation
  margin with the singular band, obstacles, targets, limits), best of ``--repeats``
  calls after compilation, as three figures: **JAX, plain process default** (no
  ``XLA_FLAGS``, ``PCCJAX_THREADS`` unset: what a user gets by default, one device and
  the library's host threads), **JAX, one device, one thread** (``PCCJAX_THREADS=1``:
  one core, as NumPy), both in subprocesses, and **JAX, all cores** (this process,
  timed before and after those subprocesses; the batch sharded over host devices:
  ``XLA_FLAGS=--xla_force_host_platform_device_count=2``, set below before jax is
  imported unless ``XLA_FLAGS`` is already set; the library itself never sets it);
  float32 in a subprocess (all cores); process CPU time per configuration beside each
  (less sensitive to other load on a shared machine);
- **NumPy fast** (``benchmarks/numpy_fast.py``): the same check written for speed
  (vectorized over the batch in chunks, analytic gravity from the exact arc centroids,
  closed-form singular band), evaluated on the *same* samples (drawn with the library's
  sampler before timing) with the same outputs (per-sample verdict, targets reached,
  worst margin, largest required force), and asserted equal to the JAX result (the
  Inclusion fields; the margins of the first samples against
  ``pccjax.config_margins`` to 1e-9). The JAX figure includes drawing the samples,
  the NumPy one does not (this favours NumPy). Also as a per-sample loop (one call
  per sample, as the paper's algorithm is written), over ``--loop`` samples;
- **NumPy validation model** (``tests/numpy_feasible.py``, the test suite's independent
  model: complex-step gravity over 24 nodes per segment, written for accuracy, not
  speed) on the first ``--numpy-batch`` of the same samples, vectorized and as a
  per-sample loop; a labelled figure, not the baseline of the headline ratios;
- Alg. 2 with the whole-body clearance (``Scenario.clearance = "body"``, docs/feasibility.md §6, ``--body-points`` backbone points per segment) beside the paper's check
  points: the same ``--checks`` samples of the same box, the same scenario (four
  obstacle boxes and a sphere near the robot, a tube of radius 0.1 m), the two modes
  timed alternately (best of ``--repeats``), wall time and process CPU time per check,
  and the ratio body / points (all cores);
- Alg. 1 (:func:`find_feasible_box`) at the paper's size (10^3 trials x 10^3 checks)
  on the scenarios in ``experiments/scenarios``, both modes: wall time after compile
  and compile time (first call minus a second call), with the configurations it
  actually evaluated (``BoxResult.n_evaluated``: trials that cannot beat the optimum
  are skipped and a trial stops at its first infeasible sample) and those per second
  of wall time; the nominal 10^6 checks are not a throughput;
- peak memory: ``VmHWM`` (peak resident set) of a fresh subprocess per size, Alg. 1 at
  10^3 / 10^4 / 10^5 trials x 100 checks and Alg. 2 at 10^7 checks.

The paper (Sec. VII): MATLAB 2018b on a laptop, "from few seconds to ten minutes
depending on the scenario" for Alg. 1 with N_trials = N_check = 10^3 (quoted, not
re-measured). The machine may be shared (load average printed): only ratios measured
in the same run compare. Figures go to ``benchmarks/results/bench_feasible.json``
(``bench_feasible.quick.json`` with ``--quick``; ``--json PATH`` elsewhere). Run from
the repository root:

    python benchmarks/bench_feasible.py           # several minutes on 2 cores
    python benchmarks/bench_feasible.py --quick   # smaller sizes, no memory or float32 subprocesses
    python benchmarks/bench_feasible.py --quick --clearance-only   # body vs points only, ~1 minute
"""

from __future__ import annotations

import os

os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=2")

import argparse  # noqa: E402
import glob  # noqa: E402
import json  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import textwrap  # noqa: E402
import time  # noqa: E402

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path[:0] = [ROOT, os.path.join(ROOT, "tests"), os.path.join(ROOT, "benchmarks")]

import numpy_fast as nfast  # noqa: E402
import numpy_feasible as nf  # noqa: E402
from _report import Report, machine, machine_line  # noqa: E402

from pccjax import (Box, FindBoxOptions, check_inclusion, config_margins, find_feasible_box, is_feasible, make_scenario,  # noqa: E402
                    paper_robot)
from pccjax._src.feasibility.sampling import check_sample, key_data  # noqa: E402
from pccjax._src.feasibility.scenario_file import load_scenario  # noqa: E402

PAPER_FIGURE = 'MATLAB 2018b, standard laptop: "from few seconds to ten minutes depending on the scenario"'
# a box where most samples are feasible, so Alg. 2 has to evaluate everything anyway
BOX = (np.array([0.0, 0.0, -0.45] * 3), np.array([6.28, 0.4, -0.2] * 3))
SCENARIO_FILE = "experiments/scenarios/wall_target.toml"
AGREE_TOL = 1e-9


# the body-vs-points comparison: four boxes (no padded inert entries: the kernel's
# obstacle count is padded to a power of two) and a sphere around the reach of BOX's
# configurations (nearly straight, tip at 1.6-2.4 m), and one large target box; about 4%
# of BOX's samples put a check point in an obstacle, about 11% the body tube
CLEARANCE_OBSTACLES = [
    ([0.5, -0.2, 0.0], [0.9, 0.2, 2.0]),
    ([-0.9, 0.6, 0.3], [-0.5, 1.0, 1.2]),
    ([-0.3, -1.2, 1.0], [0.3, -0.8, 1.6]),
    ([-1.5, -1.5, 3.2], [1.5, 1.5, 3.4]),
]
CLEARANCE_SPHERES = [([-0.8, -0.6, 1.5], 0.3)]
CLEARANCE_TARGETS = [([-2.0, -2.0, 0.0], [2.0, 2.0, 3.0])]
TUBE_RADIUS = 0.1


def clearance_modes(n: int, body_points: int, repeats: int) -> dict:
    """Alg. 2 throughput with the check points and with the whole-body clearance: the
    same n samples of BOX on the same scenario, both modes compiled first, then timed
    alternately; best wall and process CPU time of ``repeats`` calls each."""
    robot = paper_robot(radius=TUBE_RADIUS)
    points = make_scenario(robot, obstacles=CLEARANCE_OBSTACLES, spheres=CLEARANCE_SPHERES,
                           targets=CLEARANCE_TARGETS, clearance="points")
    scenarios = {"points": points, "body": points.replace(clearance="body", body_points=body_points)}
    key = jax.random.PRNGKey(0)
    calls = {mode: (lambda s=s: check_inclusion(key, robot, s, BOX, n_check=n)) for mode, s in scenarios.items()}
    out = {}
    for mode, f in calls.items():
        r, first = timed(f)
        out[mode] = dict(first=first, wall=float("inf"), cpu=float("inf"), result=r)
    for _ in range(repeats):
        for mode, f in calls.items():
            c = time.process_time()
            _, wall = timed(f)
            out[mode]["wall"] = min(out[mode]["wall"], wall)
            out[mode]["cpu"] = min(out[mode]["cpu"], time.process_time() - c)
    out["dtype"] = str(robot.dtype)
    return out


def verdict(ok: bool) -> str:
    return "met" if ok else "NOT met"


def timed(fn):
    t = time.perf_counter()
    out = fn()
    jax.block_until_ready(out)
    return out, time.perf_counter() - t


def best_of(fn, repeats: int) -> tuple[float, float]:
    """Smallest wall time and smallest process CPU time (all threads) of ``repeats``
    calls (the first call is made by the caller)."""
    wall = cpu = float("inf")
    for _ in range(max(1, repeats)):
        c = time.process_time()
        wall = min(wall, timed(fn)[1])
        cpu = min(cpu, time.process_time() - c)
    return wall, cpu


def rel_err(a, b) -> float:
    """Largest ``|a - b| / max(1, |a|)`` over the finite entries; inf where a and b are
    not infinite at the same entries (max_force is inf where no bound produces the wrench)."""
    if not np.array_equal(np.isinf(a), np.isinf(b)) or not np.array_equal(np.sign(a[np.isinf(a)]), np.sign(b[np.isinf(b)])):
        return float("inf")
    fin = np.isfinite(a)
    return float(np.max(np.abs(a[fin] - b[fin]) / np.maximum(1.0, np.abs(a[fin])), initial=0.0))


def ref_kwargs(robot, sc):
    return dict(
        rest_length=np.asarray(robot.rest_length), mass=np.asarray(robot.mass),
        k_bend=np.asarray(robot.bend_stiffness), k_axial=np.asarray(robot.axial_stiffness),
        delta=np.asarray(robot.delta), lower=np.asarray(sc.lower), upper=np.asarray(sc.upper),
        obstacles=[(b[0], b[1]) for b in np.asarray(sc.obstacles)],
        spheres=[(c, r) for c, r in zip(np.asarray(sc.sphere_centers), np.asarray(sc.sphere_radii))],
        targets=[(b[0], b[1]) for b in np.asarray(sc.targets)],
        singular_force=float(sc.singular_force),
    )


def run_subprocess(code: str, x64: bool = True, plain: bool = False, threads: int | None = None) -> dict:
    """Runs ``code`` in a fresh Python; ``plain``: without ``XLA_FLAGS`` (one host device,
    as a user's process) and with ``PCCJAX_THREADS`` set to ``threads`` (None: unset, the
    library's default)."""
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    if plain:
        env.pop("XLA_FLAGS", None)
        env.pop("PCCJAX_THREADS", None)
        if threads is not None:
            env["PCCJAX_THREADS"] = str(threads)
    if not x64:
        env["JAX_ENABLE_X64"] = "0"
    out = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], env=env, capture_output=True,
                         text=True, timeout=900, cwd=ROOT)
    if out.returncode:
        raise RuntimeError(out.stderr[-2000:])
    return json.loads(out.stdout.strip().splitlines()[-1])


# VmHWM (peak resident set of this process image); ru_maxrss of a child can report the
# parent's high-water mark inherited at fork
PEAK = """
def peak_mb():
    for line in open("/proc/self/status"):
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
"""

ALG2_CODE = PEAK + """
import os, json, time
import jax, numpy as np
jax.config.update("jax_enable_x64", {x64})
from pccjax._src.feasibility.scenario_file import load_scenario
from pccjax import Box, check_inclusion
robot, sc = load_scenario({path!r})
box = Box(np.array({lb}), np.array({ub}))
n = {n}
key = jax.random.PRNGKey(0)
def call():
    c = time.process_time()
    t = time.perf_counter(); r = check_inclusion(key, robot, sc, box, n_check=n); jax.block_until_ready(r)
    return r, time.perf_counter() - t, time.process_time() - c
r, first, _ = call()
times = [call()[1:] for _ in range({repeats})]
best, cpu = min(t[0] for t in times), min(t[1] for t in times)
try:
    from pccjax._src.common.batching import host_threads
    threads = host_threads() if n >= 8192 else 1
except ImportError:
    threads = 1
print(json.dumps(dict(first=first, best=best, cpu=cpu, threads=threads, worst=float(r.worst_margin), all_feasible=bool(r.all_feasible),
      dtype=str(robot.dtype), devices=len(jax.devices()), xla_flags=os.environ.get("XLA_FLAGS", ""), maxrss_mb=peak_mb())))
"""

ALG1_MEM_CODE = PEAK + """
import json
import jax
jax.config.update("jax_enable_x64", True)
from pccjax._src.feasibility.scenario_file import load_scenario
from pccjax import FindBoxOptions, find_feasible_box
robot, sc = load_scenario("experiments/scenarios/free_straight.toml")
r = find_feasible_box(jax.random.PRNGKey(0), robot, sc, options=FindBoxOptions(n_trials={n_trials}, n_check={n_check}, mode="anchored"), progress=False)
print(json.dumps(dict(status=r.status, n_evaluated=r.n_evaluated, maxrss_mb=peak_mb())))
"""


def rate_line(label: str, n: int, seconds: float, extra: str = "") -> str:
    return f"  {label:58s} {n / seconds:11,.0f} configurations/s ({seconds * 1e6 / n:9.3f} us each){extra}"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checks", type=int, default=1 << 20, help="samples of the Alg. 2 throughput")
    ap.add_argument("--numpy-batch", type=int, default=4000,
                    help="samples (the first of the same ones) of the vectorized NumPy validation model")
    ap.add_argument("--loop", type=int, default=1000, help="samples of the per-sample NumPy loops")
    ap.add_argument("--agree", type=int, default=2000,
                    help="samples whose margins are compared one by one with pccjax.config_margins")
    ap.add_argument("--quick", action="store_true", help="smaller sizes, no memory or float32 subprocesses")
    ap.add_argument("--body-points", type=int, default=16,
                    help="backbone points per segment of the body-clearance comparison")
    ap.add_argument("--repeats", type=int, default=3,
                    help="timed calls (best taken) of every throughput figure")
    ap.add_argument("--clearance-only", action="store_true",
                    help="only the body-vs-points clearance comparison (with --checks or --quick for the size)")
    ap.add_argument("--json", default=None, help="where to write the figures (default benchmarks/results/)")
    args = ap.parse_args(argv)
    if args.quick:
        args.checks, args.numpy_batch, args.loop, args.agree = 1 << 16, 1000, 200, 1000

    info = machine(jax)
    print(f"pccjax bench_feasible | {machine_line(info)}")
    print("dtype float64 (x64 on) unless stated; throughput = configurations actually evaluated per second")
    name = "bench_feasible_clearance" if args.clearance_only else "bench_feasible"
    rep = Report(name, args.quick, info, "float64")
    if args.clearance_only:
        report_clearance(args, rep)
        print(f"\nfigures written to {rep.write(args.json)}")
        return rep.data

    # ---------------------------------------------------------------- Alg. 2, JAX
    path = os.path.join(ROOT, SCENARIO_FILE)
    robot, sc = load_scenario(path)
    key = jax.random.PRNGKey(0)
    lb, ub = BOX
    box = Box(lb, ub)
    n = args.checks
    call = lambda: check_inclusion(key, robot, sc, box, n_check=n)
    r, first = timed(call)
    t_all, c_all = best_of(call, args.repeats)
    ndev = len(jax.devices())
    code = ALG2_CODE.format(x64=True, path=path, lb=lb.tolist(), ub=ub.tolist(), n=n, repeats=max(1, args.repeats))
    plain = run_subprocess(code, plain=True)  # what a user gets: the library's default host threads
    single = run_subprocess(code, plain=True, threads=1)  # one device, one thread
    t_all2, c_all2 = best_of(call, args.repeats)  # again after the subprocesses (shared machine)
    t_all, c_all = min(t_all, t_all2), min(c_all, c_all2)
    print(f"\nAlg. 2 (check_inclusion), {n} samples of one box ({SCENARIO_FILE}: "
          f"{sc.n_obstacles} obstacle box(es), {sc.n_targets} target(s)), every sample evaluated, best of {max(1, args.repeats)}:")
    labels = {
        "alg2_jax_plain_default": (f"JAX, plain process default ({plain['devices']} device, {plain['threads']} host threads)",
                                   plain, "plain process (no XLA_FLAGS, PCCJAX_THREADS unset: the library's default, "
                                   f"{plain['devices']} device, {plain['threads']} host threads)"),
        "alg2_jax_one_thread": ("JAX, one device, one thread (PCCJAX_THREADS=1)", single,
                                f"plain process with PCCJAX_THREADS=1 ({single['devices']} device, 1 thread)"),
    }
    for key_, (label, o, what) in labels.items():
        print(rate_line(label, n, o["best"], f"; CPU {o['cpu'] / n * 1e6:.3f} us each; compile + first run {o['first']:.2f} s"))
        rep.figure(key_, n / o["best"], "configurations/s",
                   f"check_inclusion, {n} samples of one box, float64, {what}, best of {args.repeats}")
        rep.figure(key_ + "_cpu_us", o["cpu"] / n * 1e6, "us/configuration", f"process CPU time (all threads) per sample, {what}")
    print(rate_line(f"JAX, all cores ({ndev} host devices, XLA_FLAGS)", n, t_all,
                    f"; CPU {c_all / n * 1e6:.3f} us each; compile + first run {first:.2f} s"))
    rep.figure("alg2_jax_all_cores", n / t_all, "configurations/s",
               f"check_inclusion, {n} samples of one box, float64, {ndev} host devices "
               f"(XLA_FLAGS={os.environ.get('XLA_FLAGS', '')}), best of {args.repeats}")
    rep.figure("alg2_jax_all_cores_cpu_us", c_all / n * 1e6, "us/configuration",
               "process CPU time (all threads) per sample, JAX all cores")
    rep.figure("alg2_compile_s", first - t_all, "s", "Alg. 2 compile time (first call minus best call), all cores")
    same_result = all(abs(o["worst"] - float(r.worst_margin)) <= AGREE_TOL * max(1.0, abs(o["worst"]))
                      and o["all_feasible"] == bool(r.all_feasible) for o in (plain, single))
    rep.check("alg2_same_result_in_every_configuration", bool(same_result))

    # ---------------------------------------------------------------- the same samples in NumPy
    draw = jax.jit(jax.vmap(lambda j: check_sample(key_data(key), j, jnp.asarray(lb), jnp.asarray(ub))))
    samples = np.asarray(draw(jnp.arange(n, dtype=jnp.uint32)))
    mdl = nfast.feasible_model(robot, sc)
    np_call = lambda: nfast.inclusion(samples, mdl, lb, ub, np.asarray(sc.target_configurations))
    fast = np_call()
    t_fast, c_fast = best_of(np_call, args.repeats)
    # the same outputs: the Inclusion fields, and margin by margin on the first samples
    agree = {k: bool(getattr(r, k)) == fast[k] for k in ("included", "all_feasible", "contains", "within_limits")}
    agree["reached"] = bool(np.array_equal(np.asarray(r.reached), fast["reached"]))
    agree["worst_margin"] = abs(float(r.worst_margin) - fast["worst_margin"]) <= AGREE_TOL * max(1.0, abs(fast["worst_margin"]))
    agree["max_force"] = bool(rel_err(np.asarray(float(r.max_force)), np.asarray(fast["max_force"])) <= AGREE_TOL)
    k = min(args.agree, n)
    lib = jax.jit(jax.vmap(lambda x: config_margins(robot, sc, x)))(jnp.asarray(samples[:k]))
    fm = nfast.margins(samples[:k], mdl)
    err = max(rel_err(np.asarray(getattr(lib, f)), fm[f]) for f in fm)
    same_verdicts = bool(np.array_equal(nfast.verdicts(samples[:k], mdl)[0], np.asarray(is_feasible(lib))))
    agree[f"config_margins_first_{k}"] = bool(err <= AGREE_TOL and same_verdicts)
    rep.check("numpy_fast_equals_jax", agree)
    rep.check("numpy_fast_margin_error_first_samples", err)
    print(f"  NumPy fast on the same {n} samples, the same outputs: Inclusion fields equal "
          f"({', '.join(f'{a} {verdict(b)}' for a, b in agree.items() if not b) or 'all equal'}); "
          f"margins of the first {k} against config_margins: largest relative difference {err:.1e}, "
          f"verdicts {'equal' if same_verdicts else 'DIFFER'}")
    if not all(agree.values()):
        raise AssertionError(f"the NumPy fast baseline disagrees with the JAX check: {agree}")
    print(rate_line("NumPy fast, vectorized (benchmarks/numpy_fast.py)", n, t_fast,
                    f"; CPU {c_fast / n * 1e6:.3f} us each; all feasible {fast['all_feasible']}, "
                    f"worst margin {fast['worst_margin']:.4g}"))
    rep.figure("numpy_fast_vectorized", n / t_fast, "configurations/s",
               f"benchmarks/numpy_fast.py on the same {n} samples (drawn before timing), chunks of "
               f"{nfast.CHUNK}, best of {args.repeats}")
    rep.figure("numpy_fast_cpu_us", c_fast / n * 1e6, "us/configuration",
               "process CPU time per sample, NumPy fast vectorized")
    t = time.perf_counter()
    for i in range(args.loop):
        nfast.verdicts(samples[i:i + 1], mdl)
    t_fast_loop = time.perf_counter() - t
    print(rate_line(f"NumPy fast, per-sample loop (first {args.loop} samples)", args.loop, t_fast_loop))
    rep.figure("numpy_fast_loop", args.loop / t_fast_loop, "configurations/s",
               f"benchmarks/numpy_fast.py called once per sample on the first {args.loop} samples")

    # ---------------------------------------------------------------- the validation model
    kw = ref_kwargs(robot, sc)
    nb = min(args.numpy_batch, n)
    t = time.perf_counter()
    val = nf.is_feasible(nf.margins(samples[:nb], **kw))
    t_val = time.perf_counter() - t
    t = time.perf_counter()
    for i in range(args.loop):
        nf.is_feasible(nf.margins(samples[i:i + 1], **kw))
    t_val_loop = time.perf_counter() - t
    val_agree = int(np.sum(val == nfast.verdicts(samples[:nb], mdl)[0]))
    print("  NumPy validation model (tests/numpy_feasible.py: complex-step gravity over 24 nodes per segment, "
          "written for accuracy, not speed):")
    print(rate_line(f"  vectorized, first {nb} of the same samples", nb, t_val,
                    f"; verdicts equal to NumPy fast on {val_agree}/{nb}"))
    print(rate_line(f"  per-sample loop, first {args.loop} samples", args.loop, t_val_loop))
    rep.figure("numpy_validation_vectorized", nb / t_val, "configurations/s",
               f"tests/numpy_feasible.py (validation model, complex-step gravity) on the first {nb} samples")
    rep.figure("numpy_validation_loop", args.loop / t_val_loop, "configurations/s",
               f"tests/numpy_feasible.py called once per sample on the first {args.loop} samples")
    rep.check("numpy_validation_verdicts_equal", f"{val_agree}/{nb}")

    same = f"the same {n} samples of one box, the same outputs (verdicts, targets reached, worst margin, largest force)"
    print("\nRatios (throughput / throughput, measured in this run):")
    draws = same + "; JAX also draws the samples"
    for key_, num, base, what, label in (
        ("jax_plain_default_over_numpy_fast", "alg2_jax_plain_default", "numpy_fast_vectorized", draws,
         "JAX plain process default / NumPy fast vectorized"),
        ("jax_one_thread_over_numpy_fast", "alg2_jax_one_thread", "numpy_fast_vectorized", draws,
         "JAX one device, one thread / NumPy fast vectorized (one core each)"),
        ("jax_all_cores_over_numpy_fast", "alg2_jax_all_cores", "numpy_fast_vectorized", draws,
         "JAX all cores (2 host devices) / NumPy fast vectorized"),
        ("jax_all_cores_over_plain_default", "alg2_jax_all_cores", "alg2_jax_plain_default", same,
         "JAX all cores (2 host devices) / JAX plain process default"),
        ("jax_plain_default_over_one_thread", "alg2_jax_plain_default", "alg2_jax_one_thread", same,
         "JAX plain process default / JAX one device, one thread"),
        ("jax_one_thread_over_numpy_fast_loop", "alg2_jax_one_thread", "numpy_fast_loop",
         f"per configuration; the loop runs the first {args.loop} of the samples",
         "JAX one device, one thread / NumPy fast per-sample loop"),
        ("numpy_fast_over_validation", "numpy_fast_vectorized", "numpy_validation_vectorized",
         f"per configuration; the validation model runs the first {nb} of the samples",
         "NumPy fast / NumPy validation model (both vectorized)"),
        ("jax_one_thread_over_validation", "alg2_jax_one_thread", "numpy_validation_vectorized",
         f"per configuration; the validation model runs the first {nb} of the samples",
         "JAX one thread / NumPy validation model (vectorized; not a speed baseline)"),
    ):
        print(f"  {label:76s} x{rep.ratio(key_, num, base, what):.2f}")
    print("  by process CPU time per configuration (all threads; less sensitive to other load on a shared machine):")
    for key_, num, base, label in (
        ("numpy_fast_cpu_over_jax_one_thread_cpu", "numpy_fast_cpu_us", "alg2_jax_one_thread_cpu_us",
         "NumPy fast CPU time / JAX one device, one thread CPU time"),
        ("numpy_fast_cpu_over_jax_plain_default_cpu", "numpy_fast_cpu_us", "alg2_jax_plain_default_cpu_us",
         "NumPy fast CPU time / JAX plain process default CPU time (threads summed)"),
        ("numpy_fast_cpu_over_jax_all_cores_cpu", "numpy_fast_cpu_us", "alg2_jax_all_cores_cpu_us",
         "NumPy fast CPU time / JAX all cores CPU time (both cores' time summed)"),
    ):
        print(f"  {label:76s} x{rep.ratio(key_, num, base, same + '; process CPU time per configuration'):.2f}")

    # ---------------------------------------------------------------- Alg. 2, body vs points
    report_clearance(args, rep)

    # ---------------------------------------------------------------- Alg. 2, float32
    if not args.quick:
        out32 = run_subprocess(ALG2_CODE.format(x64=False, path=path, lb=lb.tolist(), ub=ub.tolist(), n=n,
                                                repeats=max(1, args.repeats)), x64=False)
        rep.figure("alg2_jax_all_cores_f32", n / out32["best"], "configurations/s",
                   f"check_inclusion, float32 ({out32['dtype']}), subprocess with {out32['devices']} host devices")
        print(f"\nAlg. 2, float32 ({out32['dtype']}, subprocess, all cores: {out32['devices']} devices):")
        print(rate_line("JAX, all cores, float32", n, out32["best"], f"; compile + first run {out32['first']:.2f} s"))

    # ---------------------------------------------------------------- Alg. 1 at paper size
    print(f"\nAlg. 1 (find_feasible_box), 10^3 trials x 10^3 checks, float64, all cores ({ndev} devices); "
          "throughput = configurations evaluated (BoxResult.n_evaluated) / wall time:")
    print(f"  paper's figure, quoted: {PAPER_FIGURE}")
    rows, compiles = [], []
    for scen_path in sorted(glob.glob(os.path.join(ROOT, "experiments/scenarios/*.toml"))):
        rob, scen = load_scenario(scen_path)
        for mode in ("paper", "anchored"):
            if mode == "anchored" and scen.n_target_configurations == 0:
                continue
            f = lambda: find_feasible_box(jax.random.PRNGKey(1), rob, scen, options=FindBoxOptions(n_trials=1000, n_check=1000, mode=mode), progress=False)
            res, t1 = timed(f)
            res, t2 = timed(f)
            compiles.append(t1 - t2)
            ev = int(res.n_evaluated)
            row = dict(scenario=os.path.basename(scen_path), mode=mode, wall_s=t2, compile_s=t1 - t2,
                       status=str(res.status), objective=float(res.objective), n_checked=int(res.n_checked),
                       n_accepted=int(res.n_accepted), n_evaluated=ev, evaluated_per_s=ev / t2 if ev else None)
            rows.append(row)
            rate = f"{ev / t2:,.0f} configurations evaluated/s" if ev else "no configuration evaluated"
            print(f"  {row['scenario']:20s} {mode:8s}: {t2:.3f} s after compile (compile ~{t1 - t2:.2f} s), "
                  f"{res.status}, objective {res.objective:.4g}, {res.n_checked} boxes checked, "
                  f"{res.n_accepted} accepted, {ev:,} configurations evaluated -> {rate}")
    rep.table("alg1_paper_size", rows)
    worst_wall = max(r_["wall_s"] for r_ in rows)
    print("  (every scenario file reuses the compiled evaluator of the first one with the same shapes)")

    # ---------------------------------------------------------------- memory
    mem = {}
    if not args.quick:
        print("\nPeak memory (VmHWM of a fresh process, includes the Python/JAX runtime and XLA compilation):")
        for n_trials in (1000, 10000, 100000):
            o = run_subprocess(ALG1_MEM_CODE.format(n_trials=n_trials, n_check=100))
            mem[n_trials] = o["maxrss_mb"]
            rep.figure(f"peak_mb_alg1_{n_trials}x100", o["maxrss_mb"], "MB",
                       f"VmHWM, Alg. 1 anchored, {n_trials} trials x 100 checks ({o['n_evaluated']} evaluated)")
            print(f"  Alg. 1 anchored, {n_trials:>6} trials x 100 checks: {o['maxrss_mb']:.0f} MB "
                  f"({o['n_evaluated']:,} evaluated)")
        o = run_subprocess(ALG2_CODE.format(x64=True, path=path, lb=lb.tolist(), ub=ub.tolist(), n=10**7, repeats=1))
        mem["alg2_1e7"] = o["maxrss_mb"]
        rep.figure("peak_mb_alg2_1e7", o["maxrss_mb"], "MB", "VmHWM, Alg. 2, 10^7 samples of one box")
        print(f"  Alg. 2, 10^7 samples of one box: {o['maxrss_mb']:.0f} MB, "
              f"{10**7 / o['best'] / 1e6:.3f} M configurations/s (all cores)")

    # ---------------------------------------------------------------- targets
    fig = {k_: v["value"] for k_, v in rep.data["figures"].items()}
    targets = {}
    print("\nTargets (float64, this machine):")
    targets["alg1_paper_size_wall_le_0.7s"] = worst_wall <= 0.7
    print(f"  Alg. 1 at paper size <= 0.7 s wall after compile: worst {worst_wall:.3f} s -> {verdict(worst_wall <= 0.7)}")
    for lab, key_ in (("plain process default", "alg2_jax_plain_default"), ("one thread", "alg2_jax_one_thread"),
                      ("all cores", "alg2_jax_all_cores")):
        ok = fig[key_] >= 1.4e6
        targets[f"alg2_{key_[9:]}_ge_1.4M"] = ok
        ok2 = fig[key_] >= 2 * fig["numpy_fast_vectorized"]
        targets[f"alg2_{key_[9:]}_ge_2x_numpy_fast"] = ok2
        print(f"  Alg. 2, JAX {lab}: >= 1.4 M configurations/s: {fig[key_] / 1e6:.3f} M/s -> {verdict(ok)}; "
              f">= 2x NumPy fast: x{fig[key_] / fig['numpy_fast_vectorized']:.2f} -> {verdict(ok2)}")
    ratio = rep.data["ratios"]["body_over_points_wall"]["value"]
    targets["body_lt_2x_points"] = ratio < 2.0
    print(f"  body clearance ({args.body_points} points per segment) under 2x the check points: "
          f"wall x{ratio:.2f}, CPU x{rep.data['ratios']['body_over_points_cpu']['value']:.2f} -> < 2x {verdict(ratio < 2.0)}, "
          f"<= 1.5x {verdict(ratio <= 1.5)}")
    worst_compile = max(max(compiles), first - t_all)
    targets["compile_le_3s"] = worst_compile <= 3.0
    print(f"  compile <= 3 s: worst {worst_compile:.2f} s (Alg. 2 {first - t_all:.2f} s) -> {verdict(worst_compile <= 3.0)}")
    if mem:
        flat = max(mem[k_] for k_ in (1000, 10000, 100000)) <= 1.2 * min(mem[k_] for k_ in (1000, 10000, 100000))
        small = max(mem[100000], mem["alg2_1e7"]) < 1024
        targets["memory_flat_in_trials"], targets["memory_lt_1GB_at_1e7"] = flat, small
        print(f"  peak memory flat in n_trials (within 20%): {verdict(flat)}; < 1 GB at 10^7 checks: "
              f"Alg. 1 {mem[100000]:.0f} MB, Alg. 2 {mem['alg2_1e7']:.0f} MB -> {verdict(small)}")
    rep.check("targets", targets)
    print(f"\nfigures written to {rep.write(args.json)}")
    return rep.data


def report_clearance(args, rep: Report) -> None:
    n = args.checks
    out = clearance_modes(n, args.body_points, max(1, args.repeats))
    ndev = len(jax.devices())
    print(f"\nAlg. 2, clearance modes ({out['dtype']}, all cores: {ndev} devices; {n} samples of one box, every "
          f"sample evaluated; {len(CLEARANCE_OBSTACLES)} obstacle boxes + {len(CLEARANCE_SPHERES)} sphere, tube radius "
          f"{TUBE_RADIUS} m; modes alternated, best of {max(1, args.repeats)}):")
    for mode, label in (("points", "points (paper's h_c, 2 per segment)"),
                        ("body", f"body ({args.body_points} backbone points per segment)")):
        m = out[mode]
        r = m["result"]
        print(f"  {label:40s}: {n / m['wall'] / 1e6:.3f} M configurations/s ({m['wall'] * 1e9 / n:.0f} ns wall, "
              f"{m['cpu'] * 1e9 / n:.0f} ns CPU per check; compile + first run {m['first']:.2f} s); "
              f"feasible {bool(r.all_feasible)}, worst margin {float(r.worst_margin):.4g}")
        rep.figure(f"alg2_{mode}_mode_all_cores", n / m["wall"], "configurations/s",
                   f"check_inclusion, clearance={mode!r}, {n} samples, {ndev} devices, best of {args.repeats}")
        rep.figure(f"alg2_{mode}_mode_cpu_s_per_config", m["cpu"] / n, "s", f"process CPU time per sample, {mode} mode")
    same = f"the same {n} samples of one box and the same scenario, modes alternated"
    wall = rep.ratio("body_over_points_wall", "alg2_points_mode_all_cores", "alg2_body_mode_all_cores",
                     same + "; wall time per check, body / points")
    cpu = rep.ratio("body_over_points_cpu", "alg2_body_mode_cpu_s_per_config", "alg2_points_mode_cpu_s_per_config",
                    same + "; process CPU time per check, body / points")
    print(f"  body / points: x{wall:.2f} wall time, x{cpu:.2f} CPU time per check")


if __name__ == "__main__":
    main()
