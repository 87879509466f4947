"""The rollout's reverse pass per RK4 stage (simulate(..., gradient="adjoint")) against
JAX's reverse mode through the checkpointed scan (gradient="autodiff", the reference):
the same forward, the same gradients to 1e-9 relative."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pccjax as p
from pccjax._src.control import controller as _control
from pccjax import (
    ConstantForces,
    PDController,
    State,
    default_gains,
    reference_from_paper,
    simulate,
    trajectory_reference,
)

ONE = p.make_robot(1, bend_damping=0.02, axial_damping=0.2)
DT = 1e-3
RTOL = 1e-9


def _loss(traj):
    """Every output of the rollout enters: states, forces, reference and the
    controller's info where it has one."""
    loss = jnp.sum((traj.k[1:] - traj.reference.k) ** 2) + 0.1 * jnp.sum(traj.kd**2) + 1e-3 * jnp.sum(traj.f**2)
    loss = loss + 0.01 * jnp.sum(traj.reference.kd**2)
    if hasattr(traj.info, "tau"):
        loss = loss + 1e-4 * jnp.sum(traj.info.tau**2) + 1e-3 * jnp.sum(traj.info.tau_xyz[:, :, 2])
        loss = loss + 1e-3 * jnp.sum(jnp.where(traj.info.feasible, traj.info.margin, 0.0))
    return loss


def _value_and_grads(robot, make_controller, ctrl_params, x0, steps, reference, t0=0.1):
    """``{gradient: (trajectory, gradients)}`` of both paths, the gradients with respect
    to the robot, the controller's arrays, x0, dt, t0 and the reference arrays (None
    when the reference is a function of time)."""
    out = {}
    fixed = reference if callable(reference) else None  # a function of time: not an array argument
    for gradient in ("autodiff", "adjoint"):

        def loss(args, gradient=gradient):
            rb, cp, x, dt, t, ref = args
            ref = fixed if fixed is not None else ref
            traj = simulate(rb, make_controller(cp), x, dt=dt, n_steps=steps, reference=ref, t0=t, gradient=gradient)
            return _loss(traj), traj

        args = (robot, ctrl_params, x0, jnp.asarray(DT), jnp.asarray(t0), None if fixed is not None else reference)
        (_, traj), grads = jax.jit(jax.value_and_grad(loss, has_aux=True))(args)
        out[gradient] = (traj, grads)
    return out


def _assert_close(got, want, rtol=RTOL):
    """Every floating leaf to ``rtol`` of the largest magnitude of its array."""
    for (path, g), w in zip(jax.tree_util.tree_flatten_with_path(got)[0], jax.tree.leaves(want)):
        g, w = np.asarray(g), np.asarray(w)
        if not np.issubdtype(w.dtype, np.inexact):
            np.testing.assert_array_equal(g, w, err_msg=jax.tree_util.keystr(path))
            continue
        scale = float(np.max(np.abs(w))) if w.size else 0.0
        np.testing.assert_allclose(g, w, rtol=0, atol=rtol * scale + 1e-300, err_msg=jax.tree_util.keystr(path))


def _assert_identical(a, b):
    for (path, x), y in zip(jax.tree_util.tree_flatten_with_path(a)[0], jax.tree.leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y), err_msg=jax.tree_util.keystr(path))


def _check(out):
    (traj_a, grad_a), (traj_b, grad_b) = out["autodiff"], out["adjoint"]
    _assert_close(traj_b, traj_a, rtol=1e-12)  # the value of value_and_grad
    _assert_close(grad_b, grad_a)
    # the gradient is not trivially zero where it matters
    assert float(np.max(np.abs(np.asarray(grad_a[0].mass)))) > 0
    assert float(np.max(np.abs(np.asarray(grad_a[2].k)))) > 0


@pytest.mark.slow
def test_fused_pd_one_segment_saturated_then_feasible():
    """PD + compensation + allocation on the exact model (the fused step), one segment,
    a sampled reference: the first six steps ask for an extension the vacuum chambers
    cannot produce (the allocation's closest-wrench branch), the last six for a wrench
    they can (its closed form). Gradients with respect to the robot, the gains, x0, dt,
    t0 and the reference samples; the forward of gradient="adjoint" is the default one,
    bit for bit."""
    ref = reference_from_paper(jnp.asarray([[0.5, 0.3, 0.05]] * 6 + [[0.5, 0.3, -0.25]] * 6))
    x0 = State(jnp.array([0.3, -0.2, 0.05]), jnp.array([0.5, 0.0, 0.4]))
    gains = default_gains(ONE, bandwidth=8.0)
    out = _value_and_grads(ONE, PDController, gains, x0, 12, ref)
    feasible = np.asarray(out["autodiff"][0].info.feasible[:, 0])
    np.testing.assert_array_equal(feasible, [False] * 6 + [True] * 6)
    _check(out)
    assert float(np.max(np.abs(np.asarray(out["adjoint"][1][5].k)))) > 0  # d loss / d reference
    plain = simulate(ONE, PDController(gains), x0, dt=DT, n_steps=12, reference=ref, t0=0.1)
    _assert_identical(simulate(ONE, PDController(gains), x0, dt=DT, n_steps=12, reference=ref, t0=0.1, gradient="adjoint"), plain)


def test_bad_gradient_and_forward_mode():
    x0 = State(jnp.zeros(3), jnp.zeros(3))
    with pytest.raises(ValueError, match="gradient"):
        simulate(ONE, ConstantForces(jnp.zeros(4)), x0, dt=DT, n_steps=2, gradient="reverse")
    f = lambda m: simulate(ONE.replace(mass=m), ConstantForces(-jnp.ones(4)), x0, dt=DT, n_steps=2, gradient="adjoint").k
    with pytest.raises(TypeError):
        jax.jvp(f, (ONE.mass,), (jnp.ones(1),))


@pytest.mark.slow  # 31 s of compiling in the default tier (tier time)
def test_open_loop_one_segment_sampled_reference():
    """A controller other than the fused PD step (here constant forces, themselves
    differentiated) goes through its own reverse mode, the plant through the per-stage
    pass; a sampled reference. Gradients with respect to the robot, the forces, x0,
    dt, t0 and the reference samples; the forward of gradient="adjoint" is the default
    one, bit for bit."""
    ref = reference_from_paper(jnp.asarray([[0.5, 0.3 + 0.01 * i, -0.2] for i in range(6)]))
    x0 = State(jnp.array([0.1, -0.05, -0.1]), jnp.array([0.2, 0.0, 0.1]))
    f = jnp.array([-0.3, -0.1, -0.2, -0.05])
    out = _value_and_grads(ONE, ConstantForces, f, x0, 6, ref)
    _check(out)
    assert float(np.max(np.abs(np.asarray(out["adjoint"][1][1])))) > 0  # d loss / d f
    assert float(np.max(np.abs(np.asarray(out["adjoint"][1][5].k)))) > 0  # d loss / d reference
    plain = simulate(ONE, ConstantForces(f), x0, dt=DT, n_steps=6, reference=ref, t0=0.1)
    _assert_identical(simulate(ONE, ConstantForces(f), x0, dt=DT, n_steps=6, reference=ref, t0=0.1, gradient="adjoint"), plain)


def test_allocation_differentiated_through_its_branch():
    """Sub-map 1 and the allocation (pccjax.control's to_forces, which the fused PD
    step's reverse pass uses) differentiated through the branch taken: its VJP against
    central finite differences (h = 1e-6) of the forces along random directions, for
    producible wrenches (the closed form), wrenches that are not (the closest active
    set), force bounds that bind and a segment at theta = pi (released: no direction
    moves it off the singular set)."""
    robot = p.make_robot(2, force_bound=[np.inf, 0.4])
    rng = np.random.default_rng(3)
    n = 48
    k = rng.normal(scale=0.6, size=(n, 6))
    k[:8, :2] = [np.pi, 0.0]  # singular alpha on segment 1
    tau = rng.normal(scale=0.05, size=(n, 6)) + np.array([0.0, 0.0, -0.3, 0.0, 0.0, -0.3])
    tau[n // 2 :, 2::3] *= -1  # push: not producible by vacuum chambers
    dk, dtau = rng.normal(size=(n, 6)), rng.normal(size=(n, 6))
    dk[:8, :2] = 0.0  # stay on theta_1 = pi
    ct = rng.normal(size=(n, 8))
    forces = jax.jit(jax.vmap(lambda a, b: _control.to_forces(robot, a, b)[0]))

    def vjp_one(k_, t_, c_):
        return jax.vjp(lambda a, b: _control.to_forces(robot, a, b)[0], k_, t_)[1](c_)

    gk, gt = jax.jit(jax.vmap(vjp_one))(jnp.asarray(k), jnp.asarray(tau), jnp.asarray(ct))
    h = 1e-6
    fd = (np.asarray(forces(jnp.asarray(k + h * dk), jnp.asarray(tau + h * dtau)))
          - np.asarray(forces(jnp.asarray(k - h * dk), jnp.asarray(tau - h * dtau)))) / (2 * h)
    want = np.sum(fd * ct, axis=1)
    got = np.sum(np.asarray(gk) * dk, axis=1) + np.sum(np.asarray(gt) * dtau, axis=1)
    info = jax.jit(jax.vmap(lambda a, b: _control.to_forces(robot, a, b)[1]))(jnp.asarray(k), jnp.asarray(tau))
    feasible = np.asarray(info.feasible)
    assert feasible.any() and (~feasible).any() and (~feasible[:8, 0]).all()
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-6 * (1 + np.max(np.abs(want))))


@pytest.mark.slow
def test_fused_pd_paper_robot_batched():
    """The paper robot (3 segments) in a vmap over robots and initial states, as in
    benchmarks/bench_sim.py."""
    robot = p.paper_robot()
    q_ref = jnp.array([0.3, 0.2, -0.3, 1.0, 0.3, -0.3, 2.0, 0.4, -0.3])
    ref = reference_from_paper(q_ref)
    controller = PDController(default_gains(robot))
    rng = np.random.default_rng(0)
    k0 = jnp.asarray(0.3 * np.asarray(ref.k) + rng.normal(scale=0.02, size=(3, 9)))
    x0 = State(k0, jnp.asarray(rng.normal(scale=0.1, size=(3, 9))))
    robots = jax.tree.map(lambda *a: jnp.stack(a), *[robot.replace(mass=robot.mass * s) for s in (0.9, 1.0, 1.1)])
    grads = {}
    for gradient in ("autodiff", "adjoint"):

        def loss(rs, xs, gradient=gradient):
            roll = lambda r, x: _loss(simulate(r, controller, x, dt=DT, n_steps=20, reference=ref, gradient=gradient))
            return jnp.sum(jax.vmap(roll)(rs, xs))

        grads[gradient] = jax.jit(jax.grad(loss, argnums=(0, 1)))(robots, x0)
    _assert_close(grads["adjoint"], grads["autodiff"])


@pytest.mark.slow
def test_model_based_controller_paper_robot():
    """PD on a wrong model (not fused: the controller's own reverse mode, the plant's
    stages per stage), the paper robot."""
    robot = p.paper_robot(bend_damping=0.02, axial_damping=0.1)
    ref = reference_from_paper(jnp.array([0.3, 0.2, -0.3, 1.0, 0.3, -0.3, 2.0, 0.4, -0.3]))
    model = robot.replace(mass=robot.mass * 1.2)
    x0 = State(ref.k + 0.01, jnp.zeros(9))
    out = _value_and_grads(robot, lambda g: PDController(g, model=model), default_gains(robot), x0, 10, ref)
    _check(out)


@pytest.mark.slow
def test_fused_pd_from_theta_pi():
    """A segment started at theta = pi exactly (alpha singular: the controller releases
    the chambers there): finite and equal gradients."""
    x0 = State(jnp.array([jnp.pi, 0.0, -0.1]), jnp.zeros(3))
    ref = reference_from_paper(jnp.array([0.5, 0.3, -0.2]))
    out = _value_and_grads(ONE, PDController, default_gains(ONE), x0, 8, ref)
    assert not bool(out["autodiff"][0].info.feasible[0, 0])
    assert all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree.leaves(out["adjoint"][1]) if x.dtype != jax.dtypes.float0)
    _check(out)


@pytest.mark.slow
def test_fused_pd_function_reference():
    """A reference given as a function of time (t = t0 + i dt: dt and t0 get their
    gradients through it too)."""
    fn = trajectory_reference(lambda t: jnp.stack([0.8 + t, 0.3 * jnp.cos(3 * t), -0.2 + 0.1 * t]))
    x0 = State(jnp.array([0.1, -0.05, -0.1]), jnp.array([0.2, 0.0, 0.1]))
    out = _value_and_grads(ONE, PDController, default_gains(ONE), x0, 6, fn)
    _check(out)
    assert float(np.abs(np.asarray(out["adjoint"][1][4]))) > 0  # d loss / d t0
