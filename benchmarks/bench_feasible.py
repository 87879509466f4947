"""Feasible-box benchmark: Algorithm 2 throughput, Algorithm 1 at the paper's size,
compile time, peak memory, against NumPy references (issue 4 item 8).

Measured (float64 unless stated; the batch is sharded over two host devices,
``XLA_FLAGS=--xla_force_host_platform_device_count=2``, set below unless ``XLA_FLAGS``
is already set; the library itself never sets it):

- Alg. 2 (:func:`check_inclusion`): checks per second over ``--checks`` samples of one
  box (every sample evaluated: RNG, kinematics, gravity, actuation margin, obstacles),
  float64 in this process and float32 in a subprocess (x64 off);
- Alg. 2 with the whole-body clearance (``Scenario.clearance = "body"``, design.md
  section 12, ``--body-points`` backbone points per segment) beside the paper's check
  points, float64: the same ``--checks`` samples of the same box, the same scenario (four
  obstacle boxes and a sphere near the robot, a tube of radius 0.1 m), the two modes
  timed alternately (best of ``--repeats``), wall time and process CPU time per check
  (the CPU time is less sensitive to other load on a shared machine), and the ratio
  body / points;
- Alg. 1 (:func:`find_feasible_box`) at the paper's size (10^3 trials x 10^3 checks) on
  the scenarios in ``experiments/scenarios``, both modes: compile time (first call minus
  a second call) and wall time after compile, with the configurations actually
  evaluated (trials that cannot beat the optimum are skipped, a trial is dropped at its
  first infeasible sample; neither changes the result);
- peak memory: ``VmHWM`` (peak resident set) of a fresh subprocess per size, Alg. 1 at
  10^3 / 10^4 / 10^5 trials x 100 checks (10^7 checks nominal at the largest) and
  Alg. 2 at 10^7 checks;
- the vectorized NumPy reference of the same check (``tests/numpy_feasible.py``:
  complex-step gravity, float64) on a batch in this process, and a per-sample loop of
  it, timed on ``--loop`` samples and extrapolated to the paper's 10^6 checks.

The paper (Sec. VII): MATLAB 2018b on a laptop, "from few seconds to ten minutes
depending on the scenario" for Alg. 1 with N_trials = N_check = 10^3 (quoted, not
re-measured). One timed run per figure after compilation; the machine may be shared
(load average printed), so rerun for stable numbers. Run from the repository root:

    python benchmarks/bench_feasible.py           # about 2-3 minutes on 2 cores
    python benchmarks/bench_feasible.py --quick   # smaller sizes, no subprocesses
    python benchmarks/bench_feasible.py --quick --clearance-only   # body vs points only, ~1 minute
"""

from __future__ import annotations

import os

os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=2")

import argparse  # noqa: E402
import glob  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import textwrap  # noqa: E402
import time  # noqa: E402

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "tests"))

import numpy_feasible as nf  # noqa: E402

from pccjax import check_inclusion, find_feasible_box, make_scenario, paper_robot  # noqa: E402
from pccjax._scenario import load_scenario  # noqa: E402

PAPER_FIGURE = 'MATLAB 2018b, standard laptop: "from few seconds to ten minutes depending on the scenario"'
# a box where most samples are feasible, so Alg. 2 has to evaluate everything anyway
BOX = (np.array([0.0, 0.0, -0.45] * 3), np.array([6.28, 0.4, -0.2] * 3))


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


def ref_kwargs(robot, sc):
    return dict(
        rest_length=np.asarray(robot.rest_length), mass=np.asarray(robot.mass),
        k_bend=np.asarray(robot.bend_stiffness), k_axial=np.asarray(robot.axial_stiffness),
        delta=np.asarray(robot.delta), q_lower=np.asarray(sc.q_lower), q_upper=np.asarray(sc.q_upper),
        obstacles=[(b[0], b[1]) for b in np.asarray(sc.obstacles)],
        spheres=[(c, r) for c, r in zip(np.asarray(sc.sphere_centers), np.asarray(sc.sphere_radii))],
        targets=[(b[0], b[1]) for b in np.asarray(sc.targets)],
    )


def run_subprocess(code: str, x64: bool = True) -> dict:
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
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
from pccjax._scenario import load_scenario
from pccjax import check_inclusion
robot, sc = load_scenario("experiments/scenarios/wall_target.toml")
lb, ub = np.array({lb}), np.array({ub})
n = {n}
key = jax.random.PRNGKey(0)
t = time.perf_counter(); r = check_inclusion(key, robot, sc, lb, ub, n); jax.block_until_ready(r); first = time.perf_counter() - t
t = time.perf_counter(); r = check_inclusion(key, robot, sc, lb, ub, n); jax.block_until_ready(r); second = time.perf_counter() - t
print(json.dumps(dict(first=first, second=second, worst=float(r.worst_margin), dtype=str(robot.dtype),
      maxrss_mb=peak_mb())))
"""

ALG1_MEM_CODE = PEAK + """
import json
import jax
jax.config.update("jax_enable_x64", True)
from pccjax._scenario import load_scenario
from pccjax import find_feasible_box
robot, sc = load_scenario("experiments/scenarios/free_straight.toml")
r = find_feasible_box(jax.random.PRNGKey(0), robot, sc, n_trials={n_trials}, n_check={n_check}, mode="anchored", progress=False)
print(json.dumps(dict(status=r.status, n_evaluated=r.n_evaluated, maxrss_mb=peak_mb())))
"""


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checks", type=int, default=1 << 20, help="samples for the Alg. 2 throughput")
    ap.add_argument("--numpy-batch", type=int, default=4000, help="batch of the vectorized NumPy reference")
    ap.add_argument("--loop", type=int, default=1000, help="samples of the per-sample NumPy loop")
    ap.add_argument("--quick", action="store_true", help="smaller sizes, no subprocesses")
    ap.add_argument("--body-points", type=int, default=16,
                    help="backbone points per segment of the body-clearance comparison")
    ap.add_argument("--repeats", type=int, default=3,
                    help="timed calls per mode (best taken) in the body-clearance comparison")
    ap.add_argument("--clearance-only", action="store_true",
                    help="only the body-vs-points clearance comparison (with --checks or --quick for the size)")
    args = ap.parse_args(argv)
    if args.quick:
        args.checks, args.numpy_batch, args.loop = 1 << 16, 1000, 200

    print(f"pccjax bench_feasible | {platform.platform()}, {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f} | jax {jax.__version__}, "
          f"devices {len(jax.devices())} ({jax.devices()[0].platform}), x64 {jax.config.jax_enable_x64}")
    results = {}
    if args.clearance_only:
        report_clearance(args, results)
        return results

    # ---------------------------------------------------------------- Alg. 2, float64
    robot, sc = load_scenario(os.path.join(ROOT, "experiments/scenarios/wall_target.toml"))
    key = jax.random.PRNGKey(0)
    lb, ub = BOX
    n = args.checks
    r, first = timed(lambda: check_inclusion(key, robot, sc, lb, ub, n))
    r, second = timed(lambda: check_inclusion(key, robot, sc, lb, ub, n))
    alg2 = n / second
    results["alg2_f64"] = alg2
    print(f"\nAlg. 2 (check_inclusion), {n} checks of one box, float64: {second:.3f} s after compile "
          f"-> {alg2 / 1e6:.3f} M checks/s (compile + first run {first:.2f} s)")

    # ---------------------------------------------------------------- Alg. 2, body vs points
    report_clearance(args, results)

    # ---------------------------------------------------------------- Alg. 2, float32
    if not args.quick:
        out = run_subprocess(ALG2_CODE.format(x64=False, lb=lb.tolist(), ub=ub.tolist(), n=n), x64=False)
        results["alg2_f32"] = n / out["second"]
        print(f"Alg. 2, float32 ({out['dtype']}, subprocess): {out['second']:.3f} s -> "
              f"{n / out['second'] / 1e6:.3f} M checks/s (compile + first run {out['first']:.2f} s)")

    # ---------------------------------------------------------------- NumPy references
    kw = ref_kwargs(robot, sc)
    rng = np.random.default_rng(0)
    qb = lb + (ub - lb) * rng.uniform(size=(args.numpy_batch, 9))
    t = time.perf_counter()
    nf.is_feasible(nf.margins(qb, **kw))
    numpy_vec = args.numpy_batch / (time.perf_counter() - t)
    t = time.perf_counter()
    for i in range(args.loop):
        nf.is_feasible(nf.margins(qb[i:i + 1], **kw))
    numpy_loop = args.loop / (time.perf_counter() - t)
    print("NumPy reference = the project's validation model (complex-step gravity over 24 nodes per segment), "
          "not a tuned NumPy check; design.md section 11 quotes ~2,000 checks/s for a plain per-sample NumPy loop")
    print(f"NumPy reference (tests/numpy_feasible.py), vectorized over {args.numpy_batch}: "
          f"{numpy_vec:,.0f} checks/s; per-sample loop over {args.loop} samples: {numpy_loop:,.0f} checks/s "
          f"(10^6 checks extrapolated: {1e6 / numpy_loop:,.0f} s)")

    # ---------------------------------------------------------------- Alg. 1 at paper size
    print("\nAlg. 1 (find_feasible_box), 10^3 trials x 10^3 checks, float64:")
    print(f"  paper's figure, quoted: {PAPER_FIGURE}")
    alg1_walls, compiles = [], []
    for path in sorted(glob.glob(os.path.join(ROOT, "experiments/scenarios/*.toml"))):
        rob, scen = load_scenario(path)
        for mode in ("paper", "anchored"):
            if mode == "anchored" and scen.n_target_configurations == 0:
                continue
            f = lambda: find_feasible_box(jax.random.PRNGKey(1), rob, scen, n_trials=1000, n_check=1000,
                                          mode=mode, progress=False)
            res, t1 = timed(f)
            res, t2 = timed(f)
            alg1_walls.append(t2)
            compiles.append(t1 - t2)
            print(f"  {os.path.basename(path):20s} {mode:8s}: {t2:.3f} s after compile (compile ~{t1 - t2:.2f} s), "
                  f"{res.status}, objective {res.objective:.4g}, {res.n_checked} boxes checked, "
                  f"{res.n_accepted} accepted, {res.n_evaluated:,} configurations evaluated "
                  f"-> {1e6 / t2 / 1e6:.2f} M nominal checks/s")
    worst_wall = max(alg1_walls)
    print("  (every scenario file reuses the compiled evaluator of the first one with the same shapes)")

    # ---------------------------------------------------------------- memory
    mem = {}
    if not args.quick:
        print("\nPeak memory (VmHWM of a fresh process, includes the Python/JAX runtime and XLA compilation):")
        for n_trials in (1000, 10000, 100000):
            out = run_subprocess(ALG1_MEM_CODE.format(n_trials=n_trials, n_check=100))
            mem[n_trials] = out["maxrss_mb"]
            print(f"  Alg. 1 anchored, {n_trials:>6} trials x 100 checks: {out['maxrss_mb']:.0f} MB "
                  f"({out['n_evaluated']:,} evaluated)")
        out = run_subprocess(ALG2_CODE.format(x64=True, lb=lb.tolist(), ub=ub.tolist(), n=10**7))
        mem["alg2_1e7"] = out["maxrss_mb"]
        print(f"  Alg. 2, 10^7 checks of one box: {out['maxrss_mb']:.0f} MB, "
              f"{10**7 / out['second'] / 1e6:.3f} M checks/s")

    # ---------------------------------------------------------------- targets
    print("\nTargets (issue 4 item 8; float64, this machine):")
    print(f"  Alg. 1 at paper size <= 0.7 s after compile: worst {worst_wall:.3f} s -> {verdict(worst_wall <= 0.7)}")
    print(f"  >= 1.4 M checks/s: Alg. 1 nominal {1e6 / worst_wall / 1e6:.2f} M/s -> {verdict(1e6 / worst_wall >= 1.4e6)}; "
          f"Alg. 2 with every sample evaluated {alg2 / 1e6:.3f} M/s -> {verdict(alg2 >= 1.4e6)}")
    print(f"  >= 2x the vectorized NumPy reference: Alg. 2 {alg2 / numpy_vec:.1f}x -> {verdict(alg2 >= 2 * numpy_vec)}")
    print(f"  >= 500x the per-sample loop: Alg. 2 {alg2 / numpy_loop:.0f}x -> {verdict(alg2 >= 500 * numpy_loop)}; "
          f"Alg. 1 nominal {1e6 / worst_wall / numpy_loop:.0f}x -> {verdict(1e6 / worst_wall >= 500 * numpy_loop)}")
    ratio = results["body_over_points_wall"]
    print(f"  body clearance (issue 16, {args.body_points} points per segment) well under 2x the check points: "
          f"wall x{ratio:.2f}, CPU x{results['body_over_points_cpu']:.2f} -> < 2x {verdict(ratio < 2.0)}, "
          f"<= 1.5x {verdict(ratio <= 1.5)}")
    worst_compile = max(max(compiles), first - second)
    print(f"  compile <= 3 s: worst {worst_compile:.2f} s (Alg. 2 {first - second:.2f} s) -> {verdict(worst_compile <= 3.0)}")
    if mem:
        flat = max(mem[k] for k in (1000, 10000, 100000)) <= 1.2 * min(mem[k] for k in (1000, 10000, 100000))
        print(f"  peak memory flat in n_trials (within 20%): {verdict(flat)}; < 1 GB at 10^7 checks: "
              f"Alg. 1 {mem[100000]:.0f} MB, Alg. 2 {mem['alg2_1e7']:.0f} MB -> "
              f"{verdict(max(mem[100000], mem['alg2_1e7']) < 1024)}")


def report_clearance(args, results: dict) -> None:
    n = args.checks
    out = clearance_modes(n, args.body_points, max(1, args.repeats))
    pts, body = out["points"], out["body"]
    print(f"\nAlg. 2, clearance modes ({out['dtype']}; {n} checks of one box, every sample evaluated; "
          f"{len(CLEARANCE_OBSTACLES)} obstacle boxes + {len(CLEARANCE_SPHERES)} sphere, tube radius {TUBE_RADIUS} m; "
          f"modes alternated, best of {max(1, args.repeats)}):")
    for mode, label in (("points", "points (paper's h_c, 2 per segment)"),
                        ("body", f"body ({args.body_points} backbone points per segment)")):
        m = out[mode]
        r = m["result"]
        print(f"  {label:40s}: {n / m['wall'] / 1e6:.3f} M checks/s ({m['wall'] * 1e9 / n:.0f} ns wall, "
              f"{m['cpu'] * 1e9 / n:.0f} ns CPU per check; compile + first run {m['first']:.2f} s); "
              f"feasible {bool(r.all_feasible)}, worst margin {float(r.worst_margin):.4g}")
    results["alg2_points_f64"] = n / pts["wall"]
    results["alg2_body_f64"] = n / body["wall"]
    results["body_over_points_wall"] = body["wall"] / pts["wall"]
    results["body_over_points_cpu"] = body["cpu"] / pts["cpu"]
    print(f"  body / points: x{results['body_over_points_wall']:.2f} wall time, "
          f"x{results['body_over_points_cpu']:.2f} CPU time per check")


if __name__ == "__main__":
    main()
