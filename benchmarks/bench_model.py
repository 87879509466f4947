"""Speed of the core model on a batch of configurations of the paper's robot.

Run:  python benchmarks/bench_model.py [--batch 100000] [--float32]

Prints, per function: time per configuration after compilation, compile time, and
the ratio against the project's NumPy reference (tests/numpy_reference.py, batched
NumPy float64, measured in the same run on a smaller batch and scaled per
configuration). The batch is sharded over the host devices (both cores) and mapped
in chunks (``pccjax.batched``).

Targets (issue 2; float64, 2-core machine, 1e5 configurations):
tip_position <= 0.3 us, gravity_vector <= 1 us, mass_matrix <= 5 us,
forward_dynamics <= 15 us per configuration; each compiles in <= 5 s.
"""

import os

os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=2")

import argparse
import platform
import sys
import time
from pathlib import Path

import jax

# the checkout's own package first (an installed pccjax, e.g. an editable install of
# another checkout, would otherwise be measured), and the NumPy reference
sys.path[:0] = [str(Path(__file__).resolve().parents[1]), str(Path(__file__).resolve().parents[1] / "tests")]


def _timeit(fn, *args, repeats=5):
    jax.block_until_ready(fn(*args))
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t0)
    return best


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batch", type=int, default=100_000)
    ap.add_argument("--numpy-batch", type=int, default=2_000)
    # chunk: a divisor of the per-device batch (5e4 on two devices), so that lax.map
    # compiles no remainder copy of the function (which doubles the compile time)
    ap.add_argument("--chunk", type=int, default=2000)
    ap.add_argument("--float32", action="store_true")
    args = ap.parse_args()
    jax.config.update("jax_enable_x64", not args.float32)

    import jax.numpy as jnp
    import numpy as np

    import numpy_reference as ref
    import pccjax as p

    robot = p.paper_robot()
    dtype = robot.dtype
    n = robot.n_segments
    rng = np.random.default_rng(0)
    q = rng.uniform(np.asarray(robot.q_lower), np.asarray(robot.q_upper), (args.batch, 3 * n))
    qd = rng.normal(size=q.shape)
    tau = rng.normal(size=q.shape)

    print(f"machine: {platform.machine()} {platform.processor() or ''}, {os.cpu_count()} cores; "
          f"jax {jax.__version__}, devices {jax.devices()}; dtype {np.dtype(dtype).name}; "
          f"batch {args.batch}, chunk {args.chunk}; quad_order {robot.quad_order}; "
          f"pccjax from {Path(p.__file__).parent}; load average {os.getloadavg()[0]:.2f}")

    L0, m = np.asarray(robot.rest_length, np.float64), np.asarray(robot.mass, np.float64)
    g = np.asarray(robot.gravity, np.float64)
    kb, ka = np.asarray(robot.bend_stiffness, np.float64), np.asarray(robot.axial_stiffness, np.float64)

    def numpy_forward_dynamics(q, qd, tau):
        # NOTE: the reference has no Coriolis term, so this baseline does less work
        B = ref.mass_matrix(q, L0, m, robot.quad_order)
        rhs = tau - ref.gravity_vector(q, L0, m, g) - ref.elastic_force(q, kb, ka)
        return np.linalg.solve(B, rhs[..., None])[..., 0]

    cases = [
        ("tip_position", lambda r, x, v, t: p.tip_position(r, x), lambda x, v, t: ref.tip_position(x, L0), 0.3),
        ("gravity_vector", lambda r, x, v, t: p.gravity_vector(r, x), lambda x, v, t: ref.gravity_vector(x, L0, m, g), 1.0),
        ("mass_matrix", lambda r, x, v, t: p.mass_matrix(r, x), lambda x, v, t: ref.mass_matrix(x, L0, m, robot.quad_order), 5.0),
        ("forward_dynamics", lambda r, x, v, t: p.forward_dynamics(r, x, v, t), numpy_forward_dynamics, 15.0),
        ("forward_dynamics (curvature chart)", lambda r, x, v, t: p.forward_dynamics(r, x, v, t, chart="curvature"), None, 15.0),
    ]
    xs = [jnp.asarray(a, dtype) for a in (q, qd, tau)]
    nb = args.numpy_batch
    print(f"{'function':36s} {'us/config':>10s} {'target':>7s} {'compile s':>10s} {'numpy us':>9s} {'speed-up':>9s}")
    for name, fn, np_fn, target in cases:
        f = p.batched(fn, in_axes=(None, 0, 0, 0), chunk_size=args.chunk)
        t0 = time.perf_counter()
        compiled = f.lower(robot, *xs).compile()
        t_compile = time.perf_counter() - t0
        t = _timeit(compiled, robot, *xs) / args.batch * 1e6
        if np_fn is not None:
            t_np = _timeit(np_fn, q[:nb], qd[:nb], tau[:nb], repeats=2) / nb * 1e6
            ratio = f"{t_np / t:9.1f}x"
            t_np = f"{t_np:9.2f}"
        else:
            t_np, ratio = f"{'-':>9s}", f"{'-':>10s}"
        ok = "ok" if t <= target else "MISSED"
        print(f"{name:36s} {t:10.3f} {target:7.1f} {t_compile:10.2f} {t_np} {ratio}  {ok}  (load {os.getloadavg()[0]:.2f})", flush=True)
    print("numpy forward_dynamics baseline omits the Coriolis term (it has none).")


if __name__ == "__main__":
    main()
