"""Identification benchmark: wall time and gradient evaluations to convergence.

Scenario: a one-segment robot (``--segments`` to change) 20-40 % off the nominal,
closed-loop PD excitation (eq. 17 with the nominal model), RK4 at 1 ms with a
zero-order hold, noise-free record of ``--steps`` steps (default 1000, 1 s), five
parameters (masses, stiffnesses, dampings) fitted from the nominal guess. For each
method (equation error; rollout with windows of 50 steps) and optimiser
(Levenberg-Marquardt, ``optimizer="levenberg_marquardt"``; L-BFGS with its zoom
line search; Adam, step 0.03 halved every 100 steps) it reports, in one run:

- compile time (the first call) and wall time of the fit after compilation (a
  second, identical call: the compiled steps are cached);
- loss-and-gradient evaluations until convergence (gradient inf-norm below 1e-10
  or step below 1e-12) or the step limit, and the largest relative parameter
  error at the end;
- baselines measured in the same run: for the equation error, NumPy linear least
  squares on the same regression (``equation_error_lstsq``: the one-shot
  solution); for the rollout, a central finite-difference gradient (2 P loss
  evaluations) against one gradient of the same loss (forward mode, as
  :func:`fit_parameters` computes it), both compiled and timed after
  compilation; with ``--reverse``, also the compile and run time of
  ``jax.value_and_grad`` (reverse mode) of the plain rollout, the former way.

Each figure is one timed run after compilation; the machine may be shared, so
rerun for stable numbers.

Measured (``--no-adam --reverse``, 2 shared cores, load average 5-9, default XLA
level; wall after compilation, first-call compile in brackets):

- equation error: Levenberg-Marquardt 5 evaluations, 0.057 s (+21 s); L-BFGS 51
  evaluations, 0.21 s (+24 s); NumPy lstsq 0.060 s; all within 1e-7.
- rollout, 20 windows of 50 steps: Levenberg-Marquardt 6 evaluations, 2.9 s
  (+52 s); L-BFGS 80 evaluations, 47 s (+66 s; it was +228 s with the former
  reverse-mode gradient); both within 2e-8. One forward-mode gradient 1.3 s, 10
  central-difference loss evaluations 1.9 s; reverse mode 0.6 s a gradient but
  217 s to trace and compile. Run from the repository root::

    python benchmarks/bench_identify.py            # several minutes on 2 cores
    python benchmarks/bench_identify.py --steps 200 --no-adam   # quick
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))  # this checkout's pccjax, not an installed one

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import optax  # noqa: E402

import pccjax as pj  # noqa: E402
from pccjax._src.control.controller import PDController, Reference, State, default_gains  # noqa: E402
from pccjax._src.control.simulation import simulate, trajectory_reference  # noqa: E402
from pccjax.identification import (  # noqa: E402
    DEFAULT_PARAMETERS,
    equation_error_lstsq,
    fit_parameters,
    make_loss,
    motion_data_from_trajectory, FitOptions,
)

DT = 1e-3


def machine() -> str:
    dev = jax.devices()[0]
    cpu = platform.processor() or platform.machine()
    return (f"{platform.node()} | {cpu} | {os.cpu_count()} cores | {platform.system()} "
            f"{platform.release()} | jax {jax.__version__} on {dev.platform}:{dev.device_kind}")


def scenario(n: int, steps: int):
    nominal = pj.make_robot(n, mass=0.4, bend_stiffness=0.1, axial_stiffness=100.0,
                            bend_damping=0.02, axial_damping=0.2)
    factors = np.array([1.25, 1.3, 0.8, 1.4, 1.35])
    true = nominal.replace(**{name: np.asarray(getattr(nominal, name)) * f
                              for name, f in zip(DEFAULT_PARAMETERS, factors)})
    amp = jnp.tile(jnp.array([[0.5, 0.2], [0.4, 0.1], [0.05, 0.03]]), (n, 1))
    freq = jnp.tile(jnp.array([[2.1, 5.3], [3.2, 7.0], [6.1, 11.0]]), (n, 1))
    phase = jnp.tile(jnp.array([[0.0, 0.0], [1.0, 0.0], [0.0, 0.5]]), (n, 1))
    offset = jnp.tile(jnp.array([0.0, 0.0, -0.25]), n)
    ref_fn = lambda t: offset + jnp.sum(amp * jnp.sin(freq * t + phase), axis=-1)
    ts = jnp.arange(steps) * DT
    ref = Reference(*jax.vmap(trajectory_reference(ref_fn, chart="curvature"))(ts))
    controller = PDController(default_gains(nominal, bandwidth=8.0), model=nominal)
    traj = simulate(true, controller, State(ref.k[0], jnp.zeros(3 * n)), dt=DT, n_steps=steps,
                    reference=ref)
    assert bool(traj.finite)
    return nominal, true, motion_data_from_trajectory(traj)


def max_rel_err(robot, true):
    return max(float(np.max(np.abs(np.asarray(getattr(robot, n)) / np.asarray(getattr(true, n)) - 1)))
               for n in DEFAULT_PARAMETERS)


def timed_fit(nominal, true, data, options):
    t0 = time.perf_counter()
    fit_parameters(nominal, data, options=options)  # compiles
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = fit_parameters(nominal, data, options=options)
    wall = time.perf_counter() - t0
    return dict(compile=first - wall, wall=wall, evals=res.status.grad_evals, steps=res.status.steps,
                converged=res.status.converged, err=max_rel_err(res.robot, true))


def row(label, r):
    print(f"  {label:34s} wall {r['wall']:8.3f} s  (first call +{r['compile']:6.1f} s)  "
          f"{r['evals']:5d} grad evals  {r['steps']:5d} steps  converged={r['converged']!s:5s}  "
          f"max rel err {r['err']:.1e}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--segments", type=int, default=1)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--window", type=int, default=50)
    ap.add_argument("--no-adam", action="store_true", help="skip the Adam fits")
    ap.add_argument("--no-lbfgs-rollout", action="store_true",
                    help="skip the rollout L-BFGS fit (its line search compiles the loss again)")
    ap.add_argument("--reverse", action="store_true",
                    help="also time reverse-mode value_and_grad of the rollout (slow to compile)")
    ap.add_argument("--adam-steps", type=int, default=500,
                    help="step limit of the Adam fits (the rollout one costs a gradient per step)")
    args = ap.parse_args(argv)
    print(f"machine: {machine()}")
    print(f"python {sys.version.split()[0]}, {args.segments} segment(s), {args.steps} steps of {DT} s, "
          f"{len(DEFAULT_PARAMETERS)} parameter kinds")
    t0 = time.perf_counter()
    nominal, true, data = scenario(args.segments, args.steps)
    print(f"data (closed-loop simulation incl. compile): {time.perf_counter() - t0:.1f} s")

    ee = FitOptions(method="equation_error", filter_window=9, filter_order=6)
    print("equation error")
    row("Levenberg-Marquardt", timed_fit(nominal, true, data, ee._replace(optimizer="levenberg_marquardt", n_steps=100)))
    lb = timed_fit(nominal, true, data, ee._replace(optimizer=optax.lbfgs(), n_steps=300))
    row("L-BFGS", lb)
    if not args.no_adam:
        row("Adam (default)", timed_fit(nominal, true, data, ee._replace(n_steps=args.adam_steps)))
    equation_error_lstsq(nominal, data, options=FitOptions(filter_window=9, filter_order=6))  # compile
    t0 = time.perf_counter()
    ls = equation_error_lstsq(nominal, data, options=FitOptions(filter_window=9, filter_order=6))
    t_ls = time.perf_counter() - t0
    print(f"  {'baseline: NumPy linear lstsq':34s} wall {t_ls:8.3f} s  max rel err {max_rel_err(ls, true):.1e}"
          f"  -> L-BFGS / lstsq wall ratio {lb['wall'] / t_ls:.2f}")

    ro = FitOptions(method="rollout", window=args.window)
    print(f"rollout (windows of {args.window} steps)")
    row("Levenberg-Marquardt", timed_fit(nominal, true, data, ro._replace(optimizer="levenberg_marquardt", n_steps=100)))
    if not args.no_lbfgs_rollout:
        row("L-BFGS", timed_fit(nominal, true, data, ro._replace(optimizer=optax.lbfgs(), n_steps=300)))
    if not args.no_adam:
        row("Adam (default)", timed_fit(nominal, true, data, ro._replace(n_steps=args.adam_steps)))
    loss = make_loss(nominal, data, options=ro)
    vg, v0, aux = loss.value_and_grad, loss.variables, loss.aux
    value = jax.jit(loss.fn)
    jax.block_until_ready(vg(v0, aux))
    jax.block_until_ready(value(v0, aux))
    t0 = time.perf_counter()
    jax.block_until_ready(vg(v0, aux))
    t_ad = time.perf_counter() - t0
    u = v0[0]
    h = 1e-6
    t0 = time.perf_counter()
    fd = {}
    for name in u:
        for i in range(u[name].shape[0]):
            e = jnp.zeros_like(u[name]).at[i].set(h)
            hi = value(({**u, name: u[name] + e}, None), aux)
            lo = value(({**u, name: u[name] - e}, None), aux)
            fd[(name, i)] = (float(hi) - float(lo)) / (2 * h)
    t_fd = time.perf_counter() - t0
    print(f"  {'one gradient: forward mode':34s} {t_ad:8.3f} s")
    print(f"  {'baseline: central differences':34s} {t_fd:8.3f} s ({2 * len(fd)} loss evaluations)"
          f"  -> FD / AD ratio {t_fd / t_ad:.2f}")
    if args.reverse:
        plain = getattr(loss.fn, "fun", loss.fn)  # the rollout without its custom_vjp
        rev = jax.jit(jax.value_and_grad(plain))
        t0 = time.perf_counter()
        compiled = rev.lower(v0, aux).compile()
        t_c = time.perf_counter() - t0
        jax.block_until_ready(compiled(v0, aux))
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(v0, aux))
        print(f"  {'one gradient: reverse mode':34s} {time.perf_counter() - t0:8.3f} s  (trace + compile {t_c:.1f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
