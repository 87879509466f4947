"""pccjax against a peer library on the same model and the same work: SoRoMoX's spatial
piecewise-constant-strain (PCS) model (https://github.com/tud-phi/soromox).

Run (from the repository root, the main environment's python):

    python benchmarks/bench_peers.py --quick        # small batches: 2 min on a loaded 2-core machine, mostly compiling
    python benchmarks/bench_peers.py                # full size, a quiet machine (several minutes)
    python benchmarks/bench_peers.py --peer-python /path/to/venv/bin/python

SoRoMoX lives in its own virtual environment (it pins its own jax), by default
``/tmp/peers-venv``::

    python -m venv /tmp/peers-venv && /tmp/peers-venv/bin/pip install soromox==0.5.0

Without it the pccjax side still runs and the SoRoMoX side is skipped with a message
(no ratios are written then).

The model. SoRoMoX's PCS with the strains bending ``kappa_y, kappa_z`` and axial
stretch ``sigma_x`` active, one constant strain per segment, is pccjax's PCC model in
its curvature chart: ``q_s = s * q_p`` element-wise, ``s = (-1, -1, 1/L0)`` per
segment (``q_p = (kx, ky, dL)``; SoRoMoX's rotational coordinates are bending angles
with ``scale_rotational_basis_by_length=True``, its axial one is the stretch
``dL / L0``; signs from its material frame, whose x axis its default base pose turns to
world +z). The mapping, the mass (``rho pi r^2 L0 = m``), the stiffness and the
actuation are written out in ``benchmarks/peer_soromox.py``. Both use the same
``--gauss-points`` Gauss-Legendre nodes per segment for the kinetic energy (pccjax:
``quad_order``). Differences that remain, each measured below:

- SoRoMoX's Gauss-Legendre nodes are converged to float32 epsilon only (its Newton
  iteration stops at 1.2e-7), so its weights are off by about 5e-8 and its inertia,
  Coriolis and gravity terms by about 5e-8 relative; it is shown by recomputing them
  with NumPy's nodes (``quadrature_fixed``, agreement only, never timed);
- SoRoMoX adds the rotational inertia of a solid circular cross-section; pccjax is a
  thin rod. The SoRoMoX radius is ``--soromox-radius`` (default 1e-4 m): its share of
  B is of order ``r^2 / L0^2`` (2.5e-9 at the default, scaling with ``r^2``), measured
  as the remaining difference with NumPy's nodes;
- gravity: pccjax uses each arc's exact centroid, SoRoMoX the same Gauss nodes; the
  difference is the quadrature error (measured, tiny for the curvatures used here).

The work (float64, one CPU device per process, plain ``jax.jit``, XLA defaults on both
sides; the same configurations, seed 0: ``kx, ky ~ U(-1, 1)`` rad, ``dL ~ U(-0.3, 0)
L0``, velocities ``N(0, 1)``):

- **B + C + G**: ``(B, C qd, G)`` for a batch of configurations. pccjax:
  ``mass_matrix``, ``coriolis_matrix(...) @ qd``, ``gravity_vector``
  (``chart="curvature"``) vmapped in one executable (the full C matrix is formed).
  SoRoMoX (the baseline): ``PCS.dynamics_terms`` on the batch, its fused fast path,
  which returns ``C qd`` without forming C; its separate public calls
  (``inertia_matrix``, ``coriolis_matrix @ qd``, ``gravitational_force``) are timed
  too, for information.
- **forward dynamics**: ``qdd`` with zero generalized forces, same batch.
- **open-loop rollout**: ``--robots`` robots (own initial states), zero actuation,
  ``--steps`` constant steps of ``--dt``. pccjax: ``pccjax.simulate`` with
  ``ConstantForces(zeros)`` (classical RK4, zero-order hold; it also evaluates its
  chamber map and stores the whole trajectory), vmapped. SoRoMoX: ``PCS.rollout_to``
  (diffrax) vmapped, saving only the final time, with classical RK4 written as a diffrax
  Butcher tableau (the same integrator, 4 evaluations per step: the same-work ratio) and
  with its default Tsit5 (5th order, 6 new evaluations per step: a different
  integrator, same ``dt`` and the same number of steps, reported beside it, not a
  same-work ratio). Both sides take exactly ``--steps`` steps; final states are compared
  after ``steps - 1`` (what SoRoMoX's ``rollout_to`` saves for that step count).

Times: ahead-of-time compiled executables (compile seconds = trace + lower + compile,
reported separately), one untimed warm-up call, then the best of ``--repeats`` calls
(``--rollout-repeats`` for rollouts; medians in the JSON). pccjax runs first, then
SoRoMoX, back to back, in separate processes with the same environment. Ratios are
SoRoMoX time / pccjax time (> 1: pccjax faster), measured in the same run. Figures go
to ``benchmarks/results/bench_peers[.quick].json``.

Sizes: full: 3-segment paper robot, 4096 configurations, 64 robots x 1000 steps of
dt = 1e-4 s, 5 repeats (3 for rollouts); ``--quick``: 256 configurations, 8 robots x
50 steps, 3 repeats (2 for rollouts).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
# the checkout's own package first (not an installed pccjax), and the report helpers
sys.path[:0] = [str(ROOT), str(ROOT / "benchmarks")]

import pccjax as p  # noqa: E402
from _report import Report, machine, machine_line  # noqa: E402

PEER = ROOT / "benchmarks" / "peer_soromox.py"
DEFAULT_PEER_PYTHON = "/tmp/peers-venv/bin/python"
# largest relative differences accepted (float64): the stock SoRoMoX quadrature (nodes
# to float32 epsilon) and, with NumPy's nodes, the thin-rod and exact-centroid residue
TOL_STOCK = 1e-6
TOL_FIXED = 1e-6
# rollouts: the stock difference of qdd (B^-1 amplifies the quadrature's), accumulated
TOL_ROLLOUT = 1e-5


def _timed(call, *args, repeats):
    out = jax.block_until_ready(call(*args))  # warm-up, not timed
    ts = []
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        jax.block_until_ready(call(*args))
        ts.append(time.perf_counter() - t0)
    return min(ts), float(np.median(ts)), out


def _compile(fn, *args):
    t0 = time.perf_counter()
    exe = jax.jit(fn).lower(*args).compile()
    return exe, time.perf_counter() - t0


def _inputs(robot, batch, robots, seed=0):
    n = robot.n_segments
    L0 = np.asarray(robot.rest_length, np.float64)
    rng = np.random.default_rng(seed)

    def configs(count):
        q = rng.uniform(-1.0, 1.0, (count, n, 3))
        q[:, :, 2] = rng.uniform(-0.3, 0.0, (count, n)) * L0
        return q.reshape(count, 3 * n)

    q = configs(batch)
    qd = rng.normal(size=q.shape)
    k0 = configs(robots)
    kd0 = rng.normal(scale=0.5, size=k0.shape)
    return q, qd, k0, kd0


def pccjax_side(args, robot, q, qd, k0, kd0):
    """Timings and outputs of pccjax (this process)."""
    c = "curvature"
    xs = [jnp.asarray(a, robot.dtype) for a in (q, qd)]
    res = {}

    def bcg(r, x, v):
        one = lambda a, b: (p.mass_matrix(r, a, chart=c), p.coriolis_matrix(r, a, b, chart=c) @ b,
                            p.gravity_vector(r, a, chart=c))
        return jax.vmap(one)(x, v)

    def fd(r, x, v):
        return jax.vmap(lambda a, b: p.forward_dynamics(r, a, b, jnp.zeros_like(b), chart=c))(x, v)

    for name, fn in (("bcg", bcg), ("fd", fd)):
        exe, c_s = _compile(fn, robot, *xs)
        t_min, t_med, out = _timed(exe, robot, *xs, repeats=args.repeats)
        res[name] = dict(compile_s=c_s, run_min_s=t_min, run_median_s=t_med,
                         us_per_config=t_min / args.batch * 1e6, out=out)

    steps, f0 = args.steps, jnp.zeros(4 * robot.n_segments, robot.dtype)

    def roll(r, k, kd):
        def one(a, b):
            tr = p.simulate(r, p.ConstantForces(f0), p.State(a, b), dt=args.dt, n_steps=steps)
            return tr.k[steps - 1], tr.kd[steps - 1], tr.finite
        return jax.vmap(one)(k, kd)

    ks = [jnp.asarray(a, robot.dtype) for a in (k0, kd0)]
    exe, c_s = _compile(roll, robot, *ks)
    t_min, t_med, out = _timed(exe, robot, *ks, repeats=args.rollout_repeats)
    res["rollout"] = dict(compile_s=c_s, run_min_s=t_min, run_median_s=t_med, steps_taken=steps,
                          us_per_robot_step=t_min / (args.robots * steps) * 1e6, out=out)
    return res


def peer_side(args, robot, q, qd, k0, kd0):
    """The SoRoMoX process's JSON, or None (with a message) when it cannot run."""
    py = Path(args.peer_python)
    if not py.exists():
        print(f"\nSoRoMoX side SKIPPED: no peer python at {py} (install: python -m venv /tmp/peers-venv && "
              "/tmp/peers-venv/bin/pip install soromox==0.5.0, or pass --peer-python)")
        return None
    n = robot.n_segments
    per = lambda a: [float(v) for v in np.asarray(a, np.float64)]
    with tempfile.TemporaryDirectory(prefix="bench_peers.") as tmp:
        inputs = Path(tmp) / "inputs.npz"
        np.savez(inputs, q=q, qd=qd, k0=k0, kd0=kd0)
        req = dict(n_segments=n, rest_length=per(robot.rest_length), mass=per(robot.mass),
                   bend_stiffness=per(robot.bend_stiffness), axial_stiffness=per(robot.axial_stiffness),
                   bend_damping=per(robot.bend_damping), axial_damping=per(robot.axial_damping),
                   radius=[args.soromox_radius] * n, gravity=per(robot.gravity), num_gauss_points=args.gauss_points,
                   inputs=str(inputs), n_check=args.n_check, repeats=args.repeats,
                   rollout_repeats=args.rollout_repeats, dt=args.dt, steps=args.steps, solvers=["rk4", "tsit5"])
        proc = subprocess.run([str(py), str(PEER)], input=json.dumps(req), capture_output=True, text=True,
                              timeout=args.peer_timeout, cwd=ROOT, env=dict(os.environ))
    if proc.returncode:
        raise RuntimeError(f"peer_soromox.py failed (rc {proc.returncode}):\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _rel(a, b):
    """Largest entry difference per sample over that sample's largest entry, max over samples."""
    a = np.asarray(a, np.float64).reshape(len(a), -1)
    b = np.asarray(b, np.float64).reshape(len(b), -1)
    return float(np.max(np.abs(a - b).max(1) / np.maximum(np.abs(a).max(1), 1e-300)))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="256 configurations, 8 robots x 50 steps, 3 repeats")
    ap.add_argument("--batch", type=int, default=4096, help="configurations for B + C + G and forward dynamics")
    ap.add_argument("--robots", type=int, default=64)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--dt", type=float, default=1e-4)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--rollout-repeats", type=int, default=3)
    ap.add_argument("--gauss-points", type=int, default=5, help="Gauss-Legendre nodes per segment, both sides")
    ap.add_argument("--soromox-radius", type=float, default=1e-4,
                    help="SoRoMoX's circular cross-section radius [m] (its rotational inertia; pccjax has none)")
    ap.add_argument("--n-check", type=int, default=16, help="configurations whose outputs are compared")
    ap.add_argument("--peer-python", default=DEFAULT_PEER_PYTHON, help="python of the SoRoMoX environment")
    ap.add_argument("--peer-timeout", type=float, default=3600.0)
    ap.add_argument("--json", default=None, help="where to write the figures (default benchmarks/results/)")
    args = ap.parse_args(argv)
    if args.quick:
        args.batch, args.robots, args.steps, args.repeats, args.rollout_repeats = 256, 8, 50, 3, 2
    args.n_check = min(args.n_check, args.batch)

    robot = p.paper_robot(quad_order=args.gauss_points)
    dtype = np.dtype(robot.dtype).name
    info = machine(jax)
    print(f"pccjax bench_peers | {machine_line(info)}")
    print(f"dtype {dtype}; the paper's robot ({robot.n_segments} segments, L0 {float(robot.rest_length[0])} m, "
          f"m {float(robot.mass[0])} kg, kb {float(robot.bend_stiffness[0])}, ka {float(robot.axial_stiffness[0])}), "
          f"{args.gauss_points} Gauss points per segment; batch {args.batch} configurations; rollout {args.robots} "
          f"robots x {args.steps} steps of dt {args.dt:g} s; best of {args.repeats} ({args.rollout_repeats} for "
          f"rollouts); pccjax from {Path(p.__file__).parent}")
    rep = Report("bench_peers", args.quick, info, dtype)
    q, qd, k0, kd0 = _inputs(robot, args.batch, args.robots)

    load_before = round(os.getloadavg()[0], 2)
    mine = pccjax_side(args, robot, q, qd, k0, kd0)
    load_between = round(os.getloadavg()[0], 2)
    peer = peer_side(args, robot, q, qd, k0, kd0)
    load_after = round(os.getloadavg()[0], 2)
    rep.check("load_average_1min", dict(before_pccjax=load_before, before_soromox=load_between, after=load_after))

    what_cfg = (f"the same {args.batch} configurations (seed 0), float64, one CPU device, plain jax.jit + vmap")
    rep.figure("bcg_pccjax_us", mine["bcg"]["us_per_config"], "us/configuration",
               "pccjax mass_matrix + coriolis_matrix @ qd + gravity_vector (curvature chart), one executable, "
               f"batch {args.batch}, best of {args.repeats}")
    rep.figure("bcg_pccjax_compile_s", mine["bcg"]["compile_s"], "s", "pccjax B + C + G: trace + lower + compile")
    rep.figure("fd_pccjax_us", mine["fd"]["us_per_config"], "us/configuration",
               f"pccjax.forward_dynamics (curvature chart, tau = 0), batch {args.batch}")
    rep.figure("fd_pccjax_compile_s", mine["fd"]["compile_s"], "s", "pccjax forward dynamics: trace + lower + compile")
    rep.figure("rollout_pccjax_us", mine["rollout"]["us_per_robot_step"], "us/robot-step",
               f"pccjax.simulate, ConstantForces(0), RK4, {args.robots} robots (vmap) x {args.steps} steps, "
               f"dt {args.dt:g}, best of {args.rollout_repeats}")
    rep.figure("rollout_pccjax_compile_s", mine["rollout"]["compile_s"], "s", "pccjax rollout: trace + lower + compile")

    print(f"\n{'work':34s} {'pccjax':>10s} {'SoRoMoX':>10s} {'ratio':>8s} {'compile s':>19s}   unit")
    print(f"{'':34s} {'':>10s} {'':>10s} {'S/p':>8s} {'pccjax / SoRoMoX':>19s}")
    if peer is None:
        for key, unit in (("bcg", "us/configuration"), ("fd", "us/configuration"), ("rollout", "us/robot-step")):
            v = mine[key].get("us_per_config", mine[key].get("us_per_robot_step"))
            print(f"{key:34s} {v:10.2f} {'-':>10s} {'-':>8s} {mine[key]['compile_s']:9.2f} / {'-':>7s}   {unit}")
        rep.check("soromox", f"skipped: no peer python at {args.peer_python}")
        print(f"figures written to {rep.write(args.json)}")
        return rep.data

    pt, pr = peer["timings"], peer["rollouts"]
    rep.check("soromox_versions", peer["versions"])
    rep.check("soromox_machine", peer["machine"])
    rep.check("soromox_model", peer["model"])
    sv = peer["versions"]
    what_peer = f"SoRoMoX {sv['soromox']} (jax {sv['jax']}, diffrax {sv['diffrax']}, equinox {sv['equinox']})"
    rep.figure("bcg_soromox_us", pt["bcg"]["us_per_config"], "us/configuration",
               f"{what_peer} PCS.dynamics_terms (fused B, C qd, G) on the batch, best of {args.repeats}")
    rep.figure("bcg_soromox_compile_s", pt["bcg"]["compile_s"], "s", "SoRoMoX dynamics_terms: trace + lower + compile")
    rep.figure("bcg_soromox_separate_us", pt["bcg_separate"]["us_per_config"], "us/configuration",
               "SoRoMoX inertia_matrix + coriolis_matrix @ qd + gravitational_force, vmapped (full C matrix)")
    rep.figure("bcg_soromox_separate_compile_s", pt["bcg_separate"]["compile_s"], "s",
               "SoRoMoX separate calls: trace + lower + compile")
    rep.figure("fd_soromox_us", pt["fd"]["us_per_config"], "us/configuration",
               "SoRoMoX PCS.forward_dynamics (u = 0), vmapped")
    rep.figure("fd_soromox_compile_s", pt["fd"]["compile_s"], "s", "SoRoMoX forward dynamics: trace + lower + compile")
    for name, label in (("rk4", "classical RK4 (diffrax Butcher tableau)"), ("tsit5", "Tsit5 (SoRoMoX's default)")):
        r = pr[name]
        rep.figure(f"rollout_soromox_{name}_us", r["us_per_robot_step"], "us/robot-step",
                   f"SoRoMoX PCS.rollout_to, {label}, {r['evaluations_per_step']} evaluations/step, u = 0, "
                   f"{args.robots} robots (vmap) x {r['steps_taken']} steps (diffrax's count), dt {args.dt:g}")
        rep.figure(f"rollout_soromox_{name}_compile_s", r["compile_s"], "s",
                   f"SoRoMoX rollout ({name}): trace + lower + compile")

    r_bcg = rep.ratio("bcg_soromox_over_pccjax", "bcg_soromox_us", "bcg_pccjax_us",
                      what_cfg + "; outputs B, C qd, G; SoRoMoX (baseline, fused dynamics_terms) time / pccjax time")
    r_sep = rep.ratio("bcg_soromox_separate_over_pccjax", "bcg_soromox_separate_us", "bcg_pccjax_us",
                      what_cfg + "; SoRoMoX separate public calls (full C) time / pccjax time")
    r_fd = rep.ratio("fd_soromox_over_pccjax", "fd_soromox_us", "fd_pccjax_us",
                     what_cfg + "; qdd with zero forces; SoRoMoX time / pccjax time")
    r_rk4 = rep.ratio("rollout_rk4_soromox_over_pccjax", "rollout_soromox_rk4_us", "rollout_pccjax_us",
                      f"{args.robots} robots, the same initial states, {args.steps} RK4 steps of dt {args.dt:g}, zero "
                      "actuation; SoRoMoX rollout_to (RK4) time / pccjax.simulate time, per robot-step")
    r_ts5 = rep.ratio("rollout_tsit5_soromox_over_pccjax", "rollout_soromox_tsit5_us", "rollout_pccjax_us",
                      "NOT the same work: SoRoMoX's default Tsit5 (6 evaluations/step, 5th order) against pccjax RK4 "
                      f"(4 evaluations/step), the same dt {args.dt:g} and {args.steps} steps; per robot-step")
    rows = [
        ("B + C qd + G (fused, baseline)", mine["bcg"], pt["bcg"], r_bcg, "us/configuration"),
        ("B + C qd + G (SoRoMoX separate)", mine["bcg"], pt["bcg_separate"], r_sep, "us/configuration"),
        ("forward dynamics", mine["fd"], pt["fd"], r_fd, "us/configuration"),
        ("rollout RK4 (same integrator)", mine["rollout"], pr["rk4"], r_rk4, "us/robot-step"),
        ("rollout: SoRoMoX Tsit5 (NOT same)", mine["rollout"], pr["tsit5"], r_ts5, "us/robot-step"),
    ]
    for label, a, b, ratio, unit in rows:
        va = a.get("us_per_config", a.get("us_per_robot_step"))
        vb = b.get("us_per_config", b.get("us_per_robot_step"))
        print(f"{label:34s} {va:10.2f} {vb:10.2f} {ratio:7.1f}x {a['compile_s']:9.2f} / {b['compile_s']:7.2f}   {unit}")

    # do both sides compute the same thing?
    nc = args.n_check
    B_p, C_p, G_p = (np.asarray(x[:nc]) for x in mine["bcg"]["out"])
    qdd_p = np.asarray(mine["fd"]["out"][:nc])
    out = peer["outputs"]
    fx = out["quadrature_fixed"]
    agree = dict(
        B=_rel(B_p, out["B"]), Cqd=_rel(C_p, out["Cqd"]), G=_rel(G_p, out["G"]), qdd=_rel(qdd_p, out["qdd"]),
        B_quadrature_fixed=_rel(B_p, fx["B"]), Cqd_quadrature_fixed=_rel(C_p, fx["Cqd"]),
        G_quadrature_fixed=_rel(G_p, fx["G"]),
    )
    K_p = np.diag(np.asarray(p.stiffness_matrix(robot, chart="curvature")))
    agree["K_diag"] = float(np.abs(K_p - np.asarray(out["K_active_diag"])).max() / np.abs(K_p).max())
    kT, kdT, fin = (np.asarray(x) for x in mine["rollout"]["out"])
    for name in ("rk4", "tsit5"):
        agree[f"rollout_{name}_k"] = _rel(kT, pr[name]["k"])
        agree[f"rollout_{name}_kd"] = _rel(kdT, pr[name]["kd"])
        # against the motion: (k_T - k_0) of both sides
        agree[f"rollout_{name}_dk"] = _rel(kT - k0, np.asarray(pr[name]["k"]) - k0)
    agree["rollout_moved"] = _rel(kT, k0)  # how far the states moved, relative to their size
    rep.check("max_relative_difference", agree)
    rep.check("soromox_quadrature", peer["quadrature"])
    rep.check("soromox_fused_vs_separate_max_abs", peer["fused_vs_separate_max_abs"])
    rep.check("pccjax_rollout_finite", bool(np.all(fin)))
    ok = (max(agree[k] for k in ("B", "Cqd", "G", "qdd", "K_diag")) <= TOL_STOCK
          and max(agree[k] for k in ("B_quadrature_fixed", "Cqd_quadrature_fixed", "G_quadrature_fixed")) <= TOL_FIXED
          and max(agree[k] for k in ("rollout_rk4_dk", "rollout_rk4_kd")) <= TOL_ROLLOUT and bool(np.all(fin)))
    rep.check("same_model", bool(ok))

    qd_ = peer["quadrature"]
    print(f"\nagreement (largest entry difference per configuration / its largest entry, max over the first {nc} "
          "configurations; SoRoMoX mapped to pccjax's curvature chart):")
    print(f"  stock SoRoMoX:        B {agree['B']:.1e}, C qd {agree['Cqd']:.1e}, G {agree['G']:.1e}, "
          f"qdd {agree['qdd']:.1e}, K {agree['K_diag']:.1e}")
    print(f"  with NumPy's nodes:   B {agree['B_quadrature_fixed']:.1e}, C qd {agree['Cqd_quadrature_fixed']:.1e}, "
          f"G {agree['G_quadrature_fixed']:.1e}   (left: SoRoMoX's cross-section inertia, radius "
          f"{args.soromox_radius:g} m; G: Gauss nodes vs pccjax's exact centroid)")
    print(f"  SoRoMoX's {args.gauss_points} Gauss nodes: node error {qd_['node_max_abs_error']:.1e}, weight error "
          f"{qd_['weight_max_abs_error']:.1e}, weights sum - 1 = {qd_['weight_sum_minus_1']:.1e} (float32-converged)")
    print(f"  rollout states after {args.steps - 1} steps: RK4 k {agree['rollout_rk4_k']:.1e} (k - k0: "
          f"{agree['rollout_rk4_dk']:.1e}), kd {agree['rollout_rk4_kd']:.1e}; Tsit5 k {agree['rollout_tsit5_k']:.1e} "
          f"(k - k0: {agree['rollout_tsit5_dk']:.1e}), kd {agree['rollout_tsit5_kd']:.1e} (the states moved by "
          f"{agree['rollout_moved']:.1e} of their size)")
    print("  " + ("same model: all within tolerance" if ok else "MISMATCH: the models differ beyond tolerance"))
    print(f"\nratios = SoRoMoX (baseline) time / pccjax time, measured in this run, {what_cfg}. SoRoMoX: "
          f"{what_peer}, {peer['machine']['devices']} {peer['machine']['device_platform']} device, x64 "
          f"{peer['machine']['x64']}. Load average: {load_before} before pccjax, {load_between} before SoRoMoX, "
          f"{load_after} after. pccjax's B + C + G forms the full C matrix, SoRoMoX's fused path only C qd; "
          "pccjax's rollout stores the whole trajectory and evaluates its (zero) chamber forces, SoRoMoX saves "
          "one time. Steps: pccjax " + str(args.steps) + ", SoRoMoX " + str(pr["rk4"]["steps_taken"]) +
          " (RK4) / " + str(pr["tsit5"]["steps_taken"]) + " (Tsit5), diffrax's count.")
    if args.quick:
        print("QUICK RUN: small batches; figures are indicative only.")
    print(f"figures written to {rep.write(args.json)}")
    if not ok:
        raise SystemExit("bench_peers: the two models disagree beyond tolerance (see above)")
    return rep.data


if __name__ == "__main__":
    main()
