"""The SoRoMoX side of ``benchmarks/bench_peers.py``: the spatial PCS model of SoRoMoX
(https://github.com/tud-phi/soromox) built equal to a pccjax robot, timed on the same
work. Run by the Python of a separate virtual environment that has SoRoMoX (it brings
its own jax); ``bench_peers.py`` starts it and passes everything on stdin:

    /tmp/peers-venv/bin/python benchmarks/peer_soromox.py < request.json

``request.json`` (one JSON object): the robot (``n_segments``, per-segment lists
``rest_length``, ``mass``, ``bend_stiffness``, ``axial_stiffness``, ``bend_damping``,
``axial_damping``, ``radius`` (SoRoMoX's solid circular cross-section), ``gravity``
(3,)), ``num_gauss_points``, ``inputs`` (path of an ``.npz`` with ``q``, ``qd`` (B, 3n)
configurations and velocities and ``k0``, ``kd0`` (R, 3n) initial states, all in
pccjax's curvature chart), ``n_check`` (how many of the configurations are printed),
``repeats``, ``rollout_repeats``, ``dt``, ``steps``, ``solvers`` (a subset of
``["rk4", "tsit5"]``). It prints one JSON object on stdout: versions, machine, timings
and outputs (mapped back to pccjax's chart, see below).

The model (SoRoMoX 0.5.0 conventions, read from its source):

- ``soromox.PCS`` with strains ``[kappa_x, kappa_y, kappa_z, sigma_x, sigma_y,
  sigma_z]`` per segment in the material frame whose x axis is the backbone; only
  ``kappa_y, kappa_z, sigma_x`` active (``strain_selector``), so 3 coordinates per
  segment, and ``scale_rotational_basis_by_length=True`` so that a bending coordinate
  is the bending *angle* ``kappa L0`` (not a curvature per metre). The default base
  pose turns the material x axis to world +z (body y -> world y, body z -> world -x),
  so the world frame is pccjax's: the robot stands along +z and gravity is passed as
  is.
- Coordinates: ``q_s = s * q_p`` element-wise with ``s = (-1, -1, 1/L0)`` per segment,
  ``q_p = (kx, ky, dL)`` pccjax's curvature chart: a positive kappa_y angle turns about
  world +y (tip to +x) where pccjax's ``kx > 0`` bends the tip to -x; the axial
  coordinate is the stretch ``sigma_x - 1 = dL / L0``. Hence ``B_p = s s^T * B_s``,
  ``G_p = s * G_s``, ``(C qd)_p = s * (C qd)_s``, ``qdd_p = qdd_s / s``.
- Mass: ``density = m / (pi r^2 L0)`` (so ``rho A L0 = m``), uniform along the arc as in
  pccjax. SoRoMoX adds the cross-section's rotational inertia
  ``rho * diag(pi r^4/2, pi r^4/4, pi r^4/4)`` per unit length; pccjax has none, so the
  caller passes a small radius (thin-rod limit; the share of B is of order
  ``r^2 / L0^2``: 2.5e-9 at r = 1e-4 m, L0 = 1 m, and it scales with ``r^2``).
- Elasticity: explicit per-link 6x6 stiffness ``diag(kb, kb, kb, ka, ka, ka) * L0^2``;
  with the scaled basis the active-coordinate stiffness is ``diag(kb, kb, ka L0^2)``,
  i.e. ``1/2 kb (kx^2 + ky^2) + 1/2 ka dL^2``, pccjax's elastic energy. Damping the same
  way (zero by default). The inactive torsion/shear entries never enter.
- Actuation: SoRoMoX's default (generalized-strain forces, ``num_actuators`` = 3n), held
  at zero: the passive robot, as pccjax's ``ConstantForces(zeros)``.

What is timed (float64, one CPU device, this process), each as an executable compiled
ahead of time (``jax.jit(...).lower(...).compile()`` of the model partitioned by
``equinox.partition``, which is what ``equinox.filter_jit`` does; compile seconds =
trace + lower + compile), then one untimed warm-up call and ``repeats`` timed calls
(``rollout_repeats`` for rollouts; min and median reported):

- ``bcg``: ``PCS.dynamics_terms(q, qd)`` on the whole batch, SoRoMoX's fused fast path
  returning ``(B, C qd, G)`` (it vmaps a batch itself; on CPU the JAX backend);
- ``bcg_separate``: ``inertia_matrix``, ``coriolis_matrix(q, qd) @ qd`` and
  ``gravitational_force``, vmapped: the separate public calls, with the full C matrix;
- ``fd``: ``PCS.forward_dynamics(t, [q, qd], (u,))`` vmapped, u = 0;
- ``rollout_<solver>``: ``PCS.rollout_to`` (diffrax ``diffeqsolve``, constant step
  ``dt``) vmapped over the robots, u = 0, saving only the final time. ``rollout_to``
  integrates to ``t1 + dt``: with ``t1 = (steps - 1) dt`` it takes exactly ``steps``
  steps (checked: ``steps_taken`` is diffrax's own step count for the same times and
  step controller) and saves the state after ``steps - 1`` of them. Solvers: ``rk4``
  (classical RK4 as a diffrax Butcher tableau, 4 evaluations per step, the integrator
  of pccjax.simulate) and ``tsit5`` (SoRoMoX's default, 5th order, FSAL, 6 new
  evaluations per step).

Agreement aids (not timed): SoRoMoX's Gauss-Legendre nodes (its Newton iteration stops
at float32 epsilon) against NumPy's, and ``(B, C qd, G)`` at the printed configurations
recomputed by a copy of the model whose nodes and weights are replaced by NumPy's
(``quadrature_fixed``; the same executable as ``bcg``, only the arrays differ), to
separate that difference from the others.
"""

from __future__ import annotations

import json
import os
import platform
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import diffrax  # noqa: E402
import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import soromox as sx  # noqa: E402


class RK4(diffrax.AbstractERK):
    """Classical 4-stage Runge-Kutta (the tableau of pccjax.rk4_step), as a diffrax
    explicit RK solver (diffrax ships none). The error estimate is unused with a
    constant step."""

    tableau = diffrax.ButcherTableau(
        c=np.array([0.5, 0.5, 1.0]),
        b_sol=np.array([1 / 6, 1 / 3, 1 / 3, 1 / 6]),
        b_error=np.zeros(4),
        a_lower=(np.array([0.5]), np.array([0.0, 0.5]), np.array([0.0, 0.0, 1.0])),
    )
    interpolation_cls = diffrax.ThirdOrderHermitePolynomialInterpolation.from_k

    def order(self, terms):
        return 4


SOLVERS = {"rk4": (RK4, 4), "tsit5": (diffrax.Tsit5, 6)}


def build_model(req):
    n = int(req["n_segments"])
    L0 = np.asarray(req["rest_length"], float)
    m = np.asarray(req["mass"], float)
    kb, ka = np.asarray(req["bend_stiffness"], float), np.asarray(req["axial_stiffness"], float)
    db, da = np.asarray(req["bend_damping"], float), np.asarray(req["axial_damping"], float)
    r = np.asarray(req["radius"], float)
    links = []
    for i in range(n):
        K = np.diag([kb[i], kb[i], kb[i], ka[i], ka[i], ka[i]]) * L0[i] ** 2
        D = np.diag([db[i], db[i], db[i], da[i], da[i], da[i]]) * L0[i] ** 2
        links.append(sx.LinkSpec.circular(
            length=float(L0[i]), radius=float(r[i]), density=float(m[i] / (np.pi * r[i] ** 2 * L0[i])),
            reference_strain=[0.0, 0.0, 0.0, 1.0, 0.0, 0.0],
            stiffness=jnp.asarray(K), damping=jnp.asarray(D)))
    structure = sx.PCSStructure(
        num_gauss_points=int(req["num_gauss_points"]),
        strain_selector=jnp.asarray([False, True, True, True, False, False] * n),
        scale_rotational_basis_by_length=True)
    model = sx.PCS.from_links(links, structure=structure, gravity=jnp.asarray(req["gravity"], float))
    scale = np.stack([-np.ones(n), -np.ones(n), 1.0 / L0], axis=1).reshape(3 * n)  # q_s = scale * q_p
    return model, scale


def fixed_quadrature(model):
    """A copy of ``model`` with NumPy's Gauss-Legendre nodes and weights (for the
    agreement check only)."""
    x, w = np.polynomial.legendre.leggauss(model.num_gauss_points)
    x, w = 0.5 * (np.asarray(x) + 1.0), 0.5 * np.asarray(w)
    pts = jnp.asarray(np.concatenate([[0.0], x, [1.0]]))
    wts = jnp.asarray(np.concatenate([[0.0], w, [0.0]]))
    fixed = eqx.tree_at(lambda mdl: (mdl.integration_points, mdl.integration_weights), model, (pts, wts))
    return fixed._with_refreshed_precomputed_matrices()


def compile_with_model(fn, model, *args):
    """AOT-compile ``fn(model, *args)`` with the model's arrays as arguments (what
    ``equinox.filter_jit`` does); returns ``(call, compile_s, call_with)``:
    ``call(*args)`` runs it on ``model``, ``call_with(other, *args)`` on another model
    of the same structure (only its arrays differ)."""
    dyn, static = eqx.partition(model, eqx.is_array)
    jitted = jax.jit(lambda d, *a: fn(eqx.combine(d, static), *a))
    t0 = time.perf_counter()
    exe = jitted.lower(dyn, *args).compile()
    compile_s = time.perf_counter() - t0

    def call_with(other, *a):
        d, st = eqx.partition(other, eqx.is_array)
        if jax.tree_util.tree_structure(st) != jax.tree_util.tree_structure(static):
            raise ValueError("call_with: the model's structure differs")
        return exe(d, *a)

    return (lambda *a: exe(dyn, *a)), compile_s, call_with


def timed(call, *args, repeats):
    """(min_s, median_s, output) of ``repeats`` calls after one untimed warm-up call."""
    out = jax.block_until_ready(call(*args))
    ts = []
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        jax.block_until_ready(call(*args))
        ts.append(time.perf_counter() - t0)
    return min(ts), float(np.median(ts)), out


def steps_taken(solver, t1, dt):
    """diffrax's own step count for rollout_to's times (t0 = 0 to t1 + dt, constant
    step dt) and solver, on a trivial ODE (the step controller does not look at y)."""
    sol = diffrax.diffeqsolve(diffrax.ODETerm(lambda t, y, a: -y), solver, t0=0.0, t1=t1 + dt, dt0=dt,
                              y0=jnp.ones(2), saveat=diffrax.SaveAt(t1=True),
                              stepsize_controller=diffrax.ConstantStepSize(), max_steps=None)
    return int(sol.stats["num_steps"])


def main():
    req = json.load(sys.stdin)
    model, scale = build_model(req)
    n3 = 3 * int(req["n_segments"])
    data = np.load(req["inputs"])
    q_p, qd_p, k0_p, kd0_p = (np.asarray(data[k], np.float64) for k in ("q", "qd", "k0", "kd0"))
    batch, robots = q_p.shape[0], k0_p.shape[0]
    q, qd = jnp.asarray(q_p * scale), jnp.asarray(qd_p * scale)
    repeats, nc = int(req["repeats"]), int(req["n_check"])
    S2 = np.outer(scale, scale)
    res = dict(timings={}, outputs={})

    # (a) B, C qd, G: the fused fast path, and the separate public calls
    call, c_s, call_bcg_with = compile_with_model(lambda mdl, a, b: mdl.dynamics_terms(a, b), model, q, qd)
    t_min, t_med, (B, Cqd, G) = timed(call, q, qd, repeats=repeats)
    assert B.dtype == Cqd.dtype == G.dtype == jnp.float64, "SoRoMoX did not compute in float64"
    res["timings"]["bcg"] = dict(compile_s=c_s, run_min_s=t_min, run_median_s=t_med, batch=batch,
                                 us_per_config=t_min / batch * 1e6)

    def separate(mdl, a, b):
        one = lambda x, v: (mdl.inertia_matrix(x), mdl.coriolis_matrix(x, v) @ v, mdl.gravitational_force(x))
        return jax.vmap(one)(a, b)

    call, c_s, _ = compile_with_model(separate, model, q, qd)
    t_min, t_med, (B2, Cqd2, G2) = timed(call, q, qd, repeats=repeats)
    res["timings"]["bcg_separate"] = dict(compile_s=c_s, run_min_s=t_min, run_median_s=t_med, batch=batch,
                                          us_per_config=t_min / batch * 1e6)
    res["fused_vs_separate_max_abs"] = float(max(np.abs(np.asarray(B) - np.asarray(B2)).max(),
                                                 np.abs(np.asarray(Cqd) - np.asarray(Cqd2)).max(),
                                                 np.abs(np.asarray(G) - np.asarray(G2)).max()))

    # (b) forward dynamics, u = 0
    u0 = jnp.zeros((model.num_actuators,))

    def fd(mdl, a, b):
        return jax.vmap(lambda x, v: mdl.forward_dynamics(0.0, jnp.concatenate([x, v]), (u0,))[n3:])(a, b)

    call, c_s, _ = compile_with_model(fd, model, q, qd)
    t_min, t_med, qdd = timed(call, q, qd, repeats=repeats)
    res["timings"]["fd"] = dict(compile_s=c_s, run_min_s=t_min, run_median_s=t_med, batch=batch,
                                us_per_config=t_min / batch * 1e6)

    res["outputs"]["B"] = (np.asarray(B[:nc]) * S2).tolist()
    res["outputs"]["Cqd"] = (np.asarray(Cqd[:nc]) * scale).tolist()
    res["outputs"]["G"] = (np.asarray(G[:nc]) * scale).tolist()
    res["outputs"]["qdd"] = (np.asarray(qdd[:nc]) / scale).tolist()
    res["outputs"]["K_active_diag"] = (np.diag(np.asarray(model.stiffness_matrix())) * scale**2).tolist()

    # agreement aids: the quadrature, and the model with NumPy's nodes
    x, w = np.polynomial.legendre.leggauss(model.num_gauss_points)
    xs, ws = np.asarray(model.integration_points)[1:-1], np.asarray(model.integration_weights)[1:-1]
    order = np.argsort(xs)
    res["quadrature"] = dict(node_max_abs_error=float(np.abs(xs[order] - 0.5 * (x + 1)).max()),
                             weight_max_abs_error=float(np.abs(ws[order] - 0.5 * w).max()),
                             weight_sum_minus_1=float(ws.sum() - 1.0))
    fixed = fixed_quadrature(model)
    Bf, Cf, Gf = (x[:nc] for x in call_bcg_with(fixed, q, qd))  # the same executable, NumPy's nodes
    res["outputs"]["quadrature_fixed"] = dict(B=(np.asarray(Bf) * S2).tolist(), Cqd=(np.asarray(Cf) * scale).tolist(),
                                              G=(np.asarray(Gf) * scale).tolist())

    # (c) open-loop rollouts, u = 0
    dt, steps = float(req["dt"]), int(req["steps"])
    t1 = (steps - 1) * dt
    y0 = jnp.asarray(np.concatenate([k0_p * scale, kd0_p * scale], axis=1))
    res["rollouts"] = {}
    for name in req["solvers"]:
        cls, evals = SOLVERS[name]

        def roll(mdl, ys, cls=cls):
            one = lambda y: mdl.rollout_to(sx.SystemState(t=jnp.asarray(0.0), y=y), u=u0, t1=t1, solver_dt=dt,
                                           save_ts=jnp.asarray([t1]), solver=cls()).y[-1]
            return jax.vmap(one)(ys)

        call, c_s, _ = compile_with_model(roll, model, y0)
        t_min, t_med, yT = timed(call, y0, repeats=int(req["rollout_repeats"]))
        taken = steps_taken(cls(), t1, dt)
        yT = np.asarray(yT)
        res["rollouts"][name] = dict(
            compile_s=c_s, run_min_s=t_min, run_median_s=t_med, robots=robots, steps_taken=taken,
            saved_after_steps=steps - 1, evaluations_per_step=evals,
            us_per_robot_step=t_min / (robots * taken) * 1e6,
            k=(yT[:, :n3] / scale).tolist(), kd=(yT[:, n3:] / scale).tolist())

    devs = jax.devices()
    import jaxlib

    res["versions"] = dict(soromox=sx.__version__, jax=jax.__version__, jaxlib=jaxlib.__version__,
                           diffrax=diffrax.__version__, equinox=eqx.__version__, numpy=np.__version__,
                           python=platform.python_version())
    res["machine"] = dict(devices=len(devs), device_platform=devs[0].platform, x64=bool(jax.config.jax_enable_x64),
                          load_average_1min=round(os.getloadavg()[0], 2), xla_flags=os.environ.get("XLA_FLAGS", ""))
    res["model"] = dict(num_gauss_points=model.num_gauss_points, num_dofs=int(model.num_internal_dofs),
                        num_actuators=int(model.num_actuators), backend=str(model.backend),
                        radius=[float(v) for v in req["radius"]])
    print(json.dumps(res))


if __name__ == "__main__":
    main()
