"""Closed-loop simulation benchmark: wall time of rollouts and of their gradient.

Scenario: the paper's robot (3 segments, vacuum, gravity), PD + compensation (eq. 17)
with :func:`pccjax.default_gains`, optimal allocation, RK4 with zero-order hold,
dt = 1 ms, a 2 s horizon (2000 steps), regulation from rest near the straight pose to
a feasible constant reference. Float64. Measured in one run:

- compile time of each executable, separately (``jit(...).lower(...).compile()``;
  for the gradients also the Python tracing and lowering alone);
- 1 robot: one rollout;
- B robots (default 100) in one ``vmap``, the batch sharded over the host devices
  (``XLA_FLAGS=--xla_force_host_platform_device_count=2``, set below unless
  ``XLA_FLAGS`` is already set) so that both cores work; every robot has its own
  masses and initial state;
- the gradient of a tracking loss of the B-robot rollout with respect to every
  robot's parameters, by both reverse passes of :func:`pccjax.simulate`:
  ``gradient="autodiff"`` (JAX's reverse mode through the ``jax.checkpoint``-ed scan,
  the default and the reference) and ``gradient="adjoint"`` (the reverse pass per RK4
  stage of ``pccjax/_src/control/adjoint.py``), their agreement (largest difference over the
  largest magnitude, per parameter array), each timed over ``--grad-seconds``
  (default 0.2 s) and compared per step with the forward rollout (both costs are
  linear in the horizon; ``--grad-seconds 2`` measures the full 2 s gradients);
- the same three executables compiled with :func:`pccjax.compiler_options` (XLA's
  loop emitters, no YNNPACK fusions), for information: the targets are judged with
  XLA's defaults, as a user's plain ``jax.jit`` gets them;
- a plain NumPy RK4 loop of the same plant (tests/numpy_reference.py, curvature
  chart, float64) for a few steps from the same state with the same held chamber
  forces, against the JAX plant on the same steps (states compared). The NumPy
  reference has no Coriolis term: it is computed here as
  ``sum_nodes w m J^T (J_dot kd)`` with ``J`` by complex step and ``J_dot kd`` by a
  central finite difference of ``J`` along ``kd`` (h = 1e-6).

The B-robot rollout and the gradients are the shortest of ``--repeats`` (default 3)
runs after compilation, run in turns (forward, autodiff, adjoint, forward, ...) so
that a change of the machine's load hits all of them; the other figures are one run.
The machine may be shared (its load average is printed): only ratios measured in the
same run compare. Figures go to ``benchmarks/results/bench_sim[.quick].json``. Run
from the repository root:

    python benchmarks/bench_sim.py            # default, about 4 minutes on 2 idle cores
    python benchmarks/bench_sim.py --robots 10 --no-grad
"""

from __future__ import annotations

import os

os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=2")

import argparse  # noqa: E402
import functools  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))  # this checkout's pccjax, not an installed one

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from jax.sharding import NamedSharding, PartitionSpec  # noqa: E402

import pccjax as pj  # noqa: E402
from pccjax._src.control.controller import (  # noqa: E402
    ConstantForces,
    PDController,
    State,
    default_gains,
    reference_from_paper,
)
from pccjax._src.control.simulation import simulate  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests"))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import numpy_reference as npr  # noqa: E402
from _report import Report, machine, machine_line  # noqa: E402

# targets: 100 robots x 2 s, gradient / forward, compile of each executable
TARGET_BATCH_S = 8.0
TARGET_GRAD_RATIO = 5.0
TARGET_COMPILE_S = 10.0
# targets of the closed-loop rollout's gradient (the adjoint's)
TARGET_ROLLOUT_GRAD_RATIO = 4.0
TARGET_ROLLOUT_GRAD_COMPILE_S = 15.0
GRADIENTS = ("autodiff", "adjoint")

Q_REF = np.array([0.3, 0.2, -0.3, 1.0, 0.3, -0.3, 2.0, 0.4, -0.3])  # feasible (test_simulation)


CPU_USE = {}  # label -> process CPU time / wall time of the last timed run


def timed(fn, *args, label=None, repeats=1):
    """(output, the shortest wall time of ``repeats`` runs)."""
    best = None
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        out = jax.block_until_ready(fn(*args))
        wall = time.perf_counter() - t
        if best is None or wall < best:
            best = wall
            if label:
                CPU_USE[label] = (time.process_time() - c) / wall
    return out, best


def compiled(fn, *args, options=None):
    """(executable, compile time [s], of which Python tracing and lowering [s])."""
    t = time.perf_counter()
    lowered = jax.jit(fn).lower(*args)
    traced = time.perf_counter() - t
    exe = lowered.compile(compiler_options=options)
    return exe, time.perf_counter() - t, traced


def in_turns(exes, args, repeats):
    """{name: (output, shortest wall time, process CPU time / wall of that run)} of
    ``repeats`` runs of every executable, run in turns."""
    best = {}
    for _ in range(repeats):
        for name, exe in exes.items():
            t, c = time.perf_counter(), time.process_time()
            out = jax.block_until_ready(exe(*args))
            wall = time.perf_counter() - t
            if name not in best or wall < best[name][1]:
                best[name] = (out, wall, (time.process_time() - c) / wall)
    return best


def agreement(g, ref):
    """Largest ``max |g - ref| / max |ref|`` over the arrays of two gradients."""
    out = 0.0
    for a, b in zip(jax.tree.leaves(g), jax.tree.leaves(ref)):
        scale = float(jnp.max(jnp.abs(b)))
        if scale > 0:
            out = max(out, float(jnp.max(jnp.abs(a - b))) / scale)
    return out


# pccjax.compiler_options(): on CPU, XLA's loop emitters instead of its fusion emitters
# and no YNNPACK library fusions, which for these graphs of small elementwise operations
# compile and run faster. Shown for information (the targets are judged with XLA's
# defaults, as a user's plain jax.jit gets them).
CPU_OPTIONS = pj.compiler_options()


# ---------------------------------------------------------------------------
# NumPy plant (curvature chart), from tests/numpy_reference.py
# ---------------------------------------------------------------------------


class NumpyPlant:
    def __init__(self, robot):
        self.L0 = np.asarray(robot.rest_length)
        self.mass = np.asarray(robot.mass)
        self.g = np.asarray(robot.gravity)
        self.delta = np.asarray(robot.delta)
        self.s, self.w = npr.gauss_legendre_01(robot.quad_order)
        self.n = self.L0.shape[0]
        kb, ka = np.asarray(robot.bend_stiffness), np.asarray(robot.axial_stiffness)
        db, da = np.asarray(robot.bend_damping), np.asarray(robot.axial_damping)
        self.K = np.stack([kb, kb, ka], -1).reshape(-1)
        self.D = np.stack([db, db, da], -1).reshape(-1)

    def _jac(self, k):  # (P, 3n) -> (P, n, m, 3, 3n)
        return npr.complex_step_jacobian(lambda x: npr.backbone_points_curvature(x, self.L0, self.s), k)

    def accel(self, k, kd, f):
        h = 1e-6
        J3 = self._jac(np.stack([k, k + h * kd, k - h * kd]))
        J = J3[0]
        Jdot_kd = np.einsum("nmxd,d->nmx", (J3[1] - J3[2]) / (2 * h), kd)
        mw = self.mass[:, None] * self.w[None, :]
        B = np.einsum("nm,nmxk,nmxl->kl", mw, J, J)
        c = np.einsum("nm,nmxk,nmx->k", mw, J, Jdot_kd)
        G = npr.complex_step_jacobian(
            lambda x: npr.potential_gravity_curvature(x, self.L0, self.mass, self.g), k[None]
        )[0]
        # tau = alpha_k(k) M f per segment; alpha_k from the paper-chart alpha (theta != 0)
        ks = k.reshape(self.n, 3)
        theta = np.hypot(ks[:, 0], ks[:, 1])
        q = np.stack([np.arctan2(ks[:, 1], ks[:, 0]), theta, ks[:, 2]], -1)
        fs = f.reshape(self.n, 4)
        tau = np.concatenate(
            [npr.alpha_curvature(q[i : i + 1], self.L0[i])[0] @ npr.chamber_matrix(self.delta[i]) @ fs[i] for i in range(self.n)]
        )
        rhs = tau - c - G - self.K * k - self.D * kd
        return np.linalg.solve(B, rhs)

    def rk4(self, k, kd, f, dt, steps):
        for _ in range(steps):
            a1 = (kd, self.accel(k, kd, f))
            a2 = (kd + 0.5 * dt * a1[1], self.accel(k + 0.5 * dt * a1[0], kd + 0.5 * dt * a1[1], f))
            a3 = (kd + 0.5 * dt * a2[1], self.accel(k + 0.5 * dt * a2[0], kd + 0.5 * dt * a2[1], f))
            a4 = (kd + dt * a3[1], self.accel(k + dt * a3[0], kd + dt * a3[1], f))
            k = k + dt / 6 * (a1[0] + 2 * a2[0] + 2 * a3[0] + a4[0])
            kd = kd + dt / 6 * (a1[1] + 2 * a2[1] + 2 * a3[1] + a4[1])
        return k, kd


# ---------------------------------------------------------------------------


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--robots", type=int, default=100)
    ap.add_argument("--seconds", type=float, default=2.0)
    ap.add_argument("--dt", type=float, default=1e-3)
    ap.add_argument("--numpy-steps", type=int, default=50)
    ap.add_argument("--grad-seconds", type=float, default=0.2,
                    help="horizon [s] of the timed gradient (its compilation does not depend on it); "
                         "2.0 gives the full 2 s gradient, about 2 minutes more")
    ap.add_argument("--repeats", type=int, default=3,
                    help="runs of each 100-robot rollout and gradient after compilation, in turns; the shortest is "
                         "reported (a single run on this shared VM varied by up to 15 %%)")
    ap.add_argument("--gradients", default=",".join(GRADIENTS),
                    help="the reverse passes to time, comma separated (autodiff, adjoint)")
    ap.add_argument("--no-grad", action="store_true", help="skip the gradient (its compilation is the longest part)")
    ap.add_argument("--no-ynn-compare", action="store_true", help="skip the rerun with pccjax.compiler_options() (CPU)")
    ap.add_argument("--json", default=None, help="where to write the figures (default benchmarks/results/bench_sim.json)")
    args = ap.parse_args()
    gradients = [g for g in args.gradients.split(",") if g]
    for g in gradients:
        if g not in GRADIENTS:
            ap.error(f"--gradients: unknown {g!r}, expected some of {GRADIENTS}")
    steps = int(round(args.seconds / args.dt))
    nb = args.robots

    devices = jax.devices()
    info = machine(jax)
    print(f"pccjax bench_sim | {machine_line(info)}")
    print(f"scenario: paper robot, PD + compensation + allocation, RK4 dt = {args.dt} s, {steps} steps ({args.seconds} s), float64")
    quick = args.robots != 100 or args.seconds != 2.0 or args.dt != 1e-3
    rep = Report("bench_sim", quick, info, "float64")

    robot = pj.paper_robot()
    ref = reference_from_paper(jnp.asarray(Q_REF))
    controller = PDController(default_gains(robot))
    rng = np.random.default_rng(0)
    k0 = jnp.asarray(0.3 * np.asarray(ref.k) + rng.normal(scale=0.02, size=(nb, 9)))
    x0_batch = State(k0, jnp.zeros_like(k0))
    masses = np.asarray(robot.mass) * rng.uniform(0.8, 1.2, size=(nb, 3))  # each robot its own
    robots = jax.tree.map(lambda *a: jnp.stack(a), *[robot.replace(mass=m) for m in masses])
    x0 = State(k0[0], jnp.zeros(9))

    def rollout(r, x):
        return simulate(r, controller, x, dt=args.dt, n_steps=steps, reference=ref)

    grad_steps = int(round(args.grad_seconds / args.dt))

    def loss(rs, xs, gradient):
        roll = lambda r, x: simulate(r, controller, x, dt=args.dt, n_steps=grad_steps, reference=ref, gradient=gradient)
        traj = jax.vmap(roll)(rs, xs)
        e = traj.k - ref.k
        return jnp.mean(jnp.sum(e * e, axis=-1)) + 1e-4 * jnp.mean(traj.f**2)

    grad_of = {g: jax.grad(functools.partial(loss, gradient=g)) for g in gradients}

    results = {}

    # 1 robot
    exe1, c1, _ = compiled(rollout, robot, x0)
    traj1, t1 = timed(exe1, robot, x0)
    err = float(jnp.abs(traj1.k[-1] - ref.k).max())
    sat = int((~traj1.info.feasible).any(axis=1).sum())
    print(f"\n1 robot x {args.seconds} s: {t1:.2f} s wall ({1e6 * t1 / steps:.0f} us/step), compile {c1:.1f} s"
          f"  [final |k - k_ref| = {err:.1e}, saturated steps {sat}, max f = {float(traj1.f.max()):.1e} N]")
    rep.figure("one_robot_us_per_step", 1e6 * t1 / steps, "us/step", "1 robot, wall time per step, one run")
    rep.figure("one_robot_compile_s", c1, "s", "1-robot rollout compile time (XLA defaults)")

    # B robots, sharded over the host devices
    mesh = jax.make_mesh((len(devices),), ("batch",), axis_types=(jax.sharding.AxisType.Auto,))
    shard = NamedSharding(mesh, PartitionSpec("batch"))
    if nb % len(devices):
        print(f"warning: {nb} robots do not split evenly over {len(devices)} devices")
    robots_s = jax.device_put(robots, shard)
    x0_s = jax.device_put(x0_batch, shard)
    batched = jax.vmap(rollout)
    exes, compile_s, traced_s = {}, {}, {}
    exes["forward"], compile_s["forward"], traced_s["forward"] = compiled(batched, robots_s, x0_s)
    if not args.no_grad:
        for g in gradients:
            exes[g], compile_s[g], traced_s[g] = compiled(grad_of[g], robots_s, x0_s)
    runs = in_turns(exes, (robots_s, x0_s), args.repeats)
    trajb, tb, cores = runs["forward"]
    cb = compile_s["forward"]
    shards = [s.data.shape for s in trajb.k.addressable_shards]
    errb = float(jnp.abs(trajb.k[:, -1] - ref.k).max())
    print(f"{nb} robots x {args.seconds} s (vmap, sharded over {len(devices)} devices, shards {shards}): "
          f"{tb:.2f} s wall ({1e6 * tb / (steps * nb):.1f} us per robot-step; CPU time / wall = "
          f"{cores:.2f} cores), compile {cb:.1f} s  [worst final |k - k_ref| = {errb:.1e}]")
    rep.figure("batch_s", tb, "s", f"{nb} robots x {args.seconds} s, wall, shortest of {args.repeats}")
    rep.figure("batch_us_per_robot_step", 1e6 * tb / (steps * nb), "us/robot-step", f"{nb} robots, wall per robot-step")
    rep.figure("batch_compile_s", cb, "s", f"{nb}-robot rollout compile time (XLA defaults)")
    results.update(batch=tb, compile=max(c1, cb))

    grads = {}
    for g in gradients if not args.no_grad else ():
        grads[g], tg, cores = runs[g]
        finite = all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree.leaves(grads[g]))
        ratio = (tg / grad_steps) / (tb / steps)  # per step: both are linear in the horizon
        same = "" if g == "autodiff" or "autodiff" not in grads else \
            f"; agrees with autodiff to {agreement(grads[g], grads['autodiff']):.1e}"
        print(f"gradient, {g}, of the {nb}-robot loss ({args.grad_seconds} s horizon) wrt every robot's parameters: "
              f"{tg:.2f} s wall ({1e6 * tg / (grad_steps * nb):.1f} us per robot-step, {cores:.2f} cores), "
              f"compile {compile_s[g]:.1f} s (tracing and lowering {traced_s[g]:.1f} s)"
              f"  [finite: {finite}; per step {ratio:.2f}x the {nb}-robot forward rollout{same}]")
        rep.figure(f"grad_{g}_s", tg, "s", f"gradient ({g}), {nb} robots x {args.grad_seconds} s, wall, shortest of {args.repeats}")
        rep.figure(f"grad_{g}_per_step_s", tg / grad_steps, "s/step", f"gradient ({g}) wall time per step")
        rep.figure("forward_per_step_s", tb / steps, "s/step", f"{nb}-robot forward rollout wall time per step")
        rep.ratio(f"grad_{g}_over_forward", f"grad_{g}_per_step_s", "forward_per_step_s",
                  f"per step, {nb} robots, same run (gradient over {grad_steps} steps, forward over {steps})")
        rep.figure(f"grad_{g}_compile_s", compile_s[g], "s", f"gradient ({g}) compile time (XLA defaults), tracing included")
        rep.figure(f"grad_{g}_trace_s", traced_s[g], "s", f"gradient ({g}) Python tracing and lowering")
        rep.check(f"grad_{g}_finite", finite)
        results[f"grad_ratio_{g}"] = ratio
        results[f"grad_compile_{g}"] = compile_s[g]
        results["compile"] = max(results["compile"], compile_s[g])
    if "autodiff" in grads and "adjoint" in grads:
        agree = agreement(grads["adjoint"], grads["autodiff"])
        rep.check("grad_adjoint_vs_autodiff_rel", agree)
        if not agree <= 1e-9:
            raise SystemExit(f"the adjoint gradient differs from autodiff's by {agree:.1e} relative (> 1e-9)")
        rep.ratio("grad_adjoint_over_autodiff", "grad_adjoint_s", "grad_autodiff_s", "same gradient, same run")
        print(f"  adjoint / autodiff: run {runs['adjoint'][1] / runs['autodiff'][1]:.2f}x, "
              f"compile {compile_s['adjoint'] / compile_s['autodiff']:.2f}x")

    if CPU_OPTIONS is not None and not args.no_ynn_compare:
        exes2, c2 = {}, {}
        exes2["forward"], c2["forward"], _ = compiled(batched, robots_s, x0_s, options=CPU_OPTIONS)
        for g in grads:
            exes2[g], c2[g], _ = compiled(grad_of[g], robots_s, x0_s, options=CPU_OPTIONS)
        runs2 = in_turns(exes2, (robots_s, x0_s), args.repeats)
        tb2 = runs2["forward"][1]
        line = f"  same, compiled with pccjax.compiler_options() = {CPU_OPTIONS}: forward {tb2:.2f} s (compile {c2['forward']:.1f} s)"
        rep.figure("opts_batch_s", tb2, "s", f"{nb} robots x {args.seconds} s with compiler_options(), wall")
        rep.figure("opts_batch_compile_s", c2["forward"], "s", "forward compile time with compiler_options()")
        for g in grads:
            tg2 = runs2[g][1]
            r2 = (tg2 / grad_steps) / (tb2 / steps)
            line += (f"; gradient {g} {tg2:.2f} s (compile {c2[g]:.1f} s), per step {r2:.2f}x, "
                     f"agrees with the default compilation to {agreement(runs2[g][0], grads[g]):.1e}")
            rep.figure(f"opts_grad_{g}_s", tg2, "s", f"gradient ({g}) with compiler_options(), wall")
            rep.figure(f"opts_grad_{g}_compile_s", c2[g], "s", f"gradient ({g}) compile time with compiler_options()")
            rep.figure(f"opts_grad_{g}_ratio", r2, "x", f"gradient ({g}) / forward per step, both with compiler_options()")
        print(line)

    # NumPy RK4 loop of the same plant vs the JAX plant, same held forces
    ns = args.numpy_steps
    f_hold = traj1.f[0]
    plant = NumpyPlant(robot)
    k_np0, kd_np0 = np.asarray(x0.k), np.asarray(x0.kd)
    plant.rk4(k_np0, kd_np0, np.asarray(f_hold), args.dt, 1)  # warm-up
    t = time.perf_counter()
    k_np, kd_np = plant.rk4(k_np0, kd_np0, np.asarray(f_hold), args.dt, ns)
    t_np = time.perf_counter() - t
    open_loop = lambda r, x, f: simulate(r, ConstantForces(f), x, dt=args.dt, n_steps=ns)
    exen, cn, _ = compiled(open_loop, robot, x0, f_hold)
    trajn, t_jx = timed(exen, robot, x0, f_hold)
    diff = max(float(np.abs(np.asarray(trajn.k[-1]) - k_np).max()), float(np.abs(np.asarray(trajn.kd[-1]) - kd_np).max()))
    print(f"\nNumPy RK4 loop, 1 robot, plant only, {ns} steps: {t_np:.2f} s ({1e3 * t_np / ns:.1f} ms/step); "
          f"JAX plant, same steps: {t_jx * 1e3:.1f} ms ({1e6 * t_jx / ns:.0f} us/step, compile {cn:.1f} s); "
          f"ratio NumPy/JAX {t_np / t_jx:.0f}x; states agree to {diff:.1e}")
    print(f"JAX closed loop vs NumPy plant alone, per robot-step: 1 robot {t_np / ns / (t1 / steps):.0f}x, "
          f"{nb} robots {t_np / ns / (tb / (steps * nb)):.0f}x")

    rep.figure("numpy_ms_per_step", 1e3 * t_np / ns, "ms/step", "NumPy RK4 plant, 1 robot")
    rep.check("numpy_jax_states_agree", diff)

    print("\ntargets (float64, this machine, XLA defaults):")
    ok = lambda c: "met" if c else "NOT met"
    print(f"  batch: {nb} robots x {args.seconds} s <= {TARGET_BATCH_S} s wall: {results['batch']:.2f} s -> "
          f"{ok(results['batch'] <= TARGET_BATCH_S)}")
    for g in gradients if not args.no_grad else ():
        r = results[f"grad_ratio_{g}"]
        print(f"  gradient ({g}) <= {TARGET_GRAD_RATIO}x forward: {r:.2f}x -> {ok(r <= TARGET_GRAD_RATIO)}")
    print(f"  compile <= {TARGET_COMPILE_S} s (each executable): worst {results['compile']:.1f} s -> "
          f"{ok(results['compile'] <= TARGET_COMPILE_S)}")
    for g in gradients if not args.no_grad else ():
        r, c = results[f"grad_ratio_{g}"], results[f"grad_compile_{g}"]
        print(f"  rollout gradient ({g}) <= {TARGET_ROLLOUT_GRAD_RATIO}x forward: {r:.2f}x -> {ok(r <= TARGET_ROLLOUT_GRAD_RATIO)}; "
              f"its compile <= {TARGET_ROLLOUT_GRAD_COMPILE_S} s: {c:.1f} s -> {ok(c <= TARGET_ROLLOUT_GRAD_COMPILE_S)}")
        rep.check(f"rollout_grad_{g}_ratio_met", r <= TARGET_ROLLOUT_GRAD_RATIO)
        rep.check(f"rollout_grad_{g}_compile_met", c <= TARGET_ROLLOUT_GRAD_COMPILE_S)
    print(f"\nfigures written to {rep.write(args.json)}")


if __name__ == "__main__":
    main()
