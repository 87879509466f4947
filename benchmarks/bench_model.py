"""Speed of the core model on a batch of configurations of the paper's robot, against
NumPy written for speed.

Run:  python benchmarks/bench_model.py [--batch 100000] [--float32] [--quick]

Per function (tip_position, gravity_vector, mass_matrix, forward_dynamics in the
paper's chart and in the curvature chart): time per configuration after compilation
(best of ``--repeats`` calls over the whole batch) and compile time, as two figures:
**JAX, all cores** (this process, timed before and after the subprocess below; the
batch sharded over two host devices, ``XLA_FLAGS=--xla_force_host_platform_device_count=2``,
set below before jax is imported unless ``XLA_FLAGS`` is already set, and mapped in
chunks with ``pccjax.batched``) and **JAX, one device** (the same script in a plain subprocess, no
``XLA_FLAGS``: what a user gets by default).

Baseline: **NumPy fast** (``benchmarks/numpy_fast.py``: vectorized over the batch in
chunks, closed-form Jacobians, gravity from the exact centroids, the same
Gauss-Legendre nodes as ``robot.quad_order``), on the *same* configurations (one seeded
draw, regenerated identically in the subprocess) with the same outputs; its
forward dynamics is eq. 1 complete, ``B qdd = tau - C(q, qd) qd - G - K q - D qd``
(Coriolis from the node accelerations, damping), and every output is asserted equal
to the library's (largest entry difference per configuration relative to that
configuration's largest entry, 1e-9 in float64). The ratios are NumPy fast time / JAX
time. The test suite's validation model (``tests/numpy_reference.py``: SE(3)
exponentials, complex-step gravity) is timed for tip, gravity and mass matrix on the
first ``--validation-batch`` configurations, as a labelled figure; it has no
Coriolis term, so it is not timed for the forward dynamics.

Targets (float64, 2-core machine, 1e5 configurations, all cores):
tip_position <= 0.3 us, gravity_vector <= 1 us, mass_matrix <= 5 us,
forward_dynamics <= 15 us per configuration; each compiles in <= 5 s.

Figures go to ``benchmarks/results/bench_model.json`` (``bench_model.quick.json``
with ``--quick``, ``bench_model.float32.json`` with ``--float32``; ``--json PATH``
elsewhere). The machine may be shared (load average printed): only ratios measured in
the same run compare.
"""

import os

import sys  # noqa: E402

if "--child" not in sys.argv[1:]:  # the one-device subprocess runs as a plain process
    os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=2")

import argparse  # noqa: E402
import json  # noqa: E402
import subprocess  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import jax  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
# the checkout's own package first (an installed pccjax, e.g. an editable install of
# another checkout, would otherwise be measured), the NumPy baselines and the report
sys.path[:0] = [str(ROOT), str(ROOT / "tests"), str(ROOT / "benchmarks")]

TARGETS_US = {"tip_position": 0.3, "gravity_vector": 1.0, "mass_matrix": 5.0,
              "forward_dynamics": 15.0, "forward_dynamics_curvature": 15.0}
AGREE_TOL = {"float64": 1e-9, "float32": 1e-3}


def _best(fn, *args, repeats=5, cpu=False):
    """Smallest wall time of ``repeats`` calls (after one untimed call), and the
    output; with ``cpu`` also the smallest process CPU time (all threads)."""
    out = jax.block_until_ready(fn(*args))
    best = best_cpu = float("inf")
    for _ in range(max(1, repeats)):
        c0, t0 = time.process_time(), time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t0)
        best_cpu = min(best_cpu, time.process_time() - c0)
    return (best, best_cpu, out) if cpu else (best, out)


def _inputs(robot, batch):
    import numpy as np

    rng = np.random.default_rng(0)
    q = rng.uniform(np.asarray(robot.lower), np.asarray(robot.upper), (batch, 3 * robot.n_segments))
    return q, rng.normal(size=q.shape), rng.normal(size=q.shape)


def _cases(p):
    return {
        "tip_position": lambda r, x, v, t: p.tip_position(r, x),
        "gravity_vector": lambda r, x, v, t: p.gravity_vector(r, x),
        "mass_matrix": lambda r, x, v, t: p.mass_matrix(r, x),
        "forward_dynamics": lambda r, x, v, t: p.forward_dynamics(r, x, v, t),
        "forward_dynamics_curvature": lambda r, x, v, t: p.forward_dynamics(r, x, v, t, chart="curvature"),
    }


def jax_timings(args, robot, q, qd, tau, keep_outputs: bool):
    """{case: dict(us, compile_s[, out])} in this process."""
    import jax.numpy as jnp
    import numpy as np

    import pccjax as p

    xs = [jnp.asarray(a, robot.dtype) for a in (q, qd, tau)]
    res = {}
    for name, fn in _cases(p).items():
        f = p.batched(fn, in_axes=(None, 0, 0, 0), chunk_size=args.chunk)
        t0 = time.perf_counter()
        compiled = f.lower(robot, *xs).compile()
        t_compile = time.perf_counter() - t0
        t, c, out = _best(compiled, robot, *xs, repeats=args.repeats, cpu=True)
        res[name] = dict(us=t / args.batch * 1e6, cpu_us=c / args.batch * 1e6, compile_s=t_compile)
        if keep_outputs:
            res[name]["out"] = np.asarray(out, dtype=np.float64)
            res[name]["retime"] = lambda c=compiled: _best(c, robot, *xs, repeats=args.repeats, cpu=True)[:2]
    return res


def _child(args):
    """One-device figures: this script in a plain process (no XLA_FLAGS)."""
    jax.config.update("jax_enable_x64", not args.float32)
    import pccjax as p

    robot = p.paper_robot()
    q, qd, tau = _inputs(robot, args.batch)
    res = jax_timings(args, robot, q, qd, tau, keep_outputs=False)
    print(json.dumps(dict(devices=len(jax.devices()), cases=res)))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batch", type=int, default=100_000)
    ap.add_argument("--validation-batch", type=int, default=2_000,
                    help="configurations (the first of the same ones) of the validation model")
    # chunk: a divisor of the per-device batch (5e4 on two devices), so that lax.map
    # compiles no remainder copy of the function (which doubles the compile time)
    ap.add_argument("--chunk", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=3, help="timed calls per figure (best taken)")
    ap.add_argument("--float32", action="store_true")
    ap.add_argument("--quick", action="store_true", help="batch 2e4, validation batch 500")
    ap.add_argument("--json", default=None, help="where to write the figures (default benchmarks/results/)")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.quick:
        args.batch, args.validation_batch = 20_000, 500
    if args.child:
        return _child(args)
    jax.config.update("jax_enable_x64", not args.float32)

    import numpy as np

    import numpy_fast as nfast
    import numpy_reference as ref
    import pccjax as p
    from _report import Report, machine, machine_line

    robot = p.paper_robot()
    dtype = np.dtype(robot.dtype).name
    info = machine(jax)
    print(f"pccjax bench_model | {machine_line(info)}")
    print(f"dtype {dtype}; batch {args.batch} configurations of the paper's robot (uniform in the limits, "
          f"velocities and forces N(0, 1), seed 0), chunk {args.chunk}, quad_order {robot.quad_order}, "
          f"best of {args.repeats}; pccjax from {Path(p.__file__).parent}")
    name = "bench_model" + (".float32" if args.float32 else "")
    rep = Report(name, args.quick, info, dtype)
    q, qd, tau = _inputs(robot, args.batch)

    # JAX, all cores (this process) and one device (a plain subprocess)
    ndev = len(jax.devices())
    res_all = jax_timings(args, robot, q, qd, tau, keep_outputs=True)
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", "--batch", str(args.batch),
           "--chunk", str(args.chunk), "--repeats", str(args.repeats)] + (["--float32"] if args.float32 else [])
    child = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=1800, cwd=ROOT)
    if child.returncode:
        raise RuntimeError(child.stderr[-2000:])
    one = json.loads(child.stdout.strip().splitlines()[-1])
    res_one = one["cases"]
    for r in res_all.values():  # timed again after the subprocess: the best of both (shared machine)
        t, c = r.pop("retime")()
        r["us"], r["cpu_us"] = min(r["us"], t / args.batch * 1e6), min(r["cpu_us"], c / args.batch * 1e6)

    # NumPy fast on the same configurations, the same outputs
    mdl = nfast.dynamics_model(robot)
    numpy_fns = {
        "tip_position": lambda x, v, t: nfast.tip_position(x, mdl),
        "gravity_vector": lambda x, v, t: nfast.gravity_vector(x, mdl),
        "mass_matrix": lambda x, v, t: nfast.mass_matrix(x, mdl),
        "forward_dynamics": lambda x, v, t: nfast.forward_dynamics(x, v, t, mdl),
    }
    L0, m = np.asarray(robot.rest_length, np.float64), np.asarray(robot.mass, np.float64)
    g = np.asarray(robot.gravity, np.float64)
    validation_fns = {
        "tip_position": lambda x: ref.tip_position(x, L0),
        "gravity_vector": lambda x: ref.gravity_vector(x, L0, m, g),
        "mass_matrix": lambda x: ref.mass_matrix(x, L0, m, robot.quad_order),
    }
    nv = min(args.validation_batch, args.batch)
    tol = AGREE_TOL[dtype]
    what_same = f"the same {args.batch} configurations (seed 0), the same outputs"
    print(f"\n{'function':28s} {'JAX 1 dev':>10s} {'JAX all':>10s} {'NumPy fast':>11s} {'fast/1dev':>10s} "
          f"{'fast/all':>9s} {'CPU f/1d':>9s} {'validation':>11s} {'target':>7s} {'compile s':>10s}  (us per configuration)")
    agree = {}
    for case, r_all in res_all.items():
        us_all, us_one = r_all["us"], res_one[case]["us"]
        rep.figure(f"{case}_jax_all_cores_us", us_all, "us/configuration",
                   f"pccjax.{case.replace('_curvature', '')} batched over {ndev} host devices, {dtype}, batch {args.batch}")
        rep.figure(f"{case}_jax_one_device_us", us_one, "us/configuration",
                   f"the same in a plain process ({one['devices']} device)")
        rep.figure(f"{case}_jax_all_cores_cpu_us", r_all["cpu_us"], "us/configuration",
                   "process CPU time (all threads), all cores")
        rep.figure(f"{case}_jax_one_device_cpu_us", res_one[case]["cpu_us"], "us/configuration",
                   "process CPU time (all threads), one device")
        rep.figure(f"{case}_compile_s", r_all["compile_s"], "s", "lower + compile, all cores")
        cols = [f"{us_one:10.3f}", f"{us_all:10.3f}"]
        if case in numpy_fns:
            t, c, out = _best(numpy_fns[case], q, qd, tau, repeats=min(args.repeats, 2), cpu=True)
            us_np = t / args.batch * 1e6
            rep.figure(f"{case}_numpy_fast_cpu_us", c / args.batch * 1e6, "us/configuration",
                       "process CPU time, NumPy fast")
            cpu_ratio = rep.ratio(f"{case}_numpy_fast_cpu_over_jax_one_device_cpu", f"{case}_numpy_fast_cpu_us",
                                  f"{case}_jax_one_device_cpu_us",
                                  what_same + "; process CPU time per configuration, NumPy fast / JAX one device")
            a = r_all["out"].reshape(args.batch, -1)
            b = np.asarray(out).reshape(args.batch, -1)
            err = float(np.max(np.abs(a - b).max(1) / np.maximum(1.0, np.abs(a).max(1))))
            agree[case] = err
            if not err <= tol:
                raise AssertionError(f"{case}: NumPy fast differs from pccjax by {err:.2e} (relative) > {tol}")
            rep.figure(f"{case}_numpy_fast_us", us_np, "us/configuration",
                       f"benchmarks/numpy_fast.py (float64) on the same {args.batch} configurations, "
                       f"best of {min(args.repeats, 2)}")
            r1 = rep.ratio(f"{case}_numpy_fast_over_jax_one_device", f"{case}_numpy_fast_us", f"{case}_jax_one_device_us",
                           what_same + "; NumPy fast time / JAX one-device time")
            r2 = rep.ratio(f"{case}_numpy_fast_over_jax_all_cores", f"{case}_numpy_fast_us", f"{case}_jax_all_cores_us",
                           what_same + "; NumPy fast time / JAX all-cores time")
            cols += [f"{us_np:11.3f}", f"{r1:9.1f}x", f"{r2:8.1f}x", f"{cpu_ratio:8.1f}x"]
        else:
            cols += [f"{'-':>11s}", f"{'-':>10s}", f"{'-':>9s}", f"{'-':>9s}"]
        if case in validation_fns:
            t, _ = _best(validation_fns[case], q[:nv], repeats=1)
            us_v = t / nv * 1e6
            rep.figure(f"{case}_numpy_validation_us", us_v, "us/configuration",
                       f"tests/numpy_reference.py (validation model) on the first {nv} of the configurations")
            cols.append(f"{us_v:11.2f}")
        else:
            cols.append(f"{'-':>11s}")
        ok = us_all <= TARGETS_US[case] and r_all["compile_s"] <= 5.0
        rep.check(f"{case}_target", bool(ok))
        cols += [f"{TARGETS_US[case]:7.1f}", f"{r_all['compile_s']:10.2f}", "ok" if ok else "MISSED"]
        print(f"{case:28s} " + " ".join(cols), flush=True)
    rep.check("numpy_fast_max_relative_difference", agree)
    print(f"\nJAX all cores = {ndev} host devices in this process; JAX one device = a plain process "
          f"({one['devices']} device); ratios = NumPy fast time / JAX time on {what_same}; "
          "'CPU f/1d' = the same by process CPU time, NumPy fast / JAX one device "
          f"(largest relative difference: " + ", ".join(f"{k} {v:.1e}" for k, v in agree.items()) + ").")
    if args.float32:
        print("float32 run: JAX in float32, NumPy fast in float64 (the same configurations and outputs, "
              "agreement to float32 round-off): the ratios compare different precisions.")
    print("NumPy fast forward dynamics is complete: B qdd = tau - C(q, qd) qd - G - K q - D qd. "
          f"Validation model (tests/numpy_reference.py, first {nv} configurations) is written for accuracy, not "
          "speed, and has no Coriolis term (no forward-dynamics figure). Targets and compile times: all cores.")
    print(f"figures written to {rep.write(args.json)}")
    return rep.data


if __name__ == "__main__":
    main()
