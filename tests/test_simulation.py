"""Closed-loop simulator: energy, regulation through the allocation, gradients, inputs."""

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pccjax as p
from pccjax._src.control.controller import (
    ConstantForces,
    PDController,
    Reference,
    State,
    default_gains,
    reference_from_paper,
)
from pccjax._src.control.simulation import Trajectory, simulate, trajectory_reference
from pccjax._src.control.stepping import applied_forces, closed_loop_step, rk4_step

FREE = p.paper_robot(gravity=(0.0, 0.0, 0.0))  # undamped, no gravity: q = 0 is stable
DAMPED = p.paper_robot(gravity=(0.0, 0.0, 0.0), bend_damping=0.05, axial_damping=0.5)
PASSIVE = ConstantForces(jnp.zeros(12))
DT, STEPS_5S = 1e-3, 5000
# tip segment bent in the x-z plane, at rest: the motion stays planar, so theta_3 =
# |kx_3| passes through 0 exactly each time kx_3 changes sign
BENT = State(jnp.array([0.0, 0, 0, 0, 0, 0, 1.0, 0, 0]), jnp.zeros(9))

total_energy = jax.jit(
    jax.vmap(lambda r, k, kd: sum(p.energy(r, k, kd, chart="curvature")), in_axes=(None, 0, 0))
)

# A one-segment robot: cheap to compile, for the plumbing tests.
ONE = p.make_robot(1, bend_damping=0.02, axial_damping=0.2)
ONE_REF = reference_from_paper(jnp.array([0.5, 0.3, -0.2]))


@pytest.fixture(scope="module")
def passive_rollouts():
    """The undamped and the damped robot released from BENT (one compilation: the
    robots differ only in parameter values)."""
    trajs = [simulate(r, PASSIVE, BENT, dt=DT, n_steps=STEPS_5S) for r in (FREE, DAMPED)]
    energies = [np.asarray(total_energy(r, t.k, t.kd)) for r, t in zip((FREE, DAMPED), trajs)]
    return trajs, energies


def test_passive_undamped_energy_is_conserved_through_the_straight_pose(passive_rollouts):
    (traj, _), (E, _) = passive_rollouts
    assert isinstance(traj, Trajectory)
    assert traj.k.shape == (STEPS_5S + 1, 9) and traj.f.shape == (STEPS_5S, 12)
    assert bool(traj.finite)
    assert np.all(np.isfinite(np.asarray(traj.k))) and np.all(np.isfinite(np.asarray(traj.kd)))
    kx3 = np.asarray(traj.k[:, 6])
    crossings = np.count_nonzero(np.diff(np.sign(kx3)) != 0)
    assert crossings >= 4, crossings  # theta_3 passes through 0 (and phi_3 flips by pi)
    assert np.abs(np.asarray(traj.k[:, 7])).max() == 0.0  # planar
    theta = np.hypot(np.asarray(traj.k[:, 0::3]), np.asarray(traj.k[:, 1::3]))
    assert theta[:, 2].min() < 1e-3
    assert np.count_nonzero(np.diff(np.sign(np.asarray(traj.k[:, 3]))) != 0) >= 2  # segment 2 too
    drift = np.abs(E - E[0]).max() / abs(E[0])
    assert drift < 1e-6, drift
    np.testing.assert_allclose(traj.t[-1], STEPS_5S * DT, rtol=1e-12)


def test_passive_damped_energy_never_increases(passive_rollouts):
    _, (_, E) = passive_rollouts
    increase = np.diff(E).max()
    assert increase <= 1e-13 * E[0], increase  # round-off
    assert E[-1] < 0.5 * E[0]


def steady_state_wrench(robot, k):
    tau = p.stiffness_matrix(robot, chart="curvature") @ k + p.gravity_vector(robot, k, chart="curvature")
    n = robot.n_segments
    ks, ts = k.reshape(n, 3), tau.reshape(n, 3)
    return jnp.stack(
        [p.alpha_inv(ks[i], robot.rest_length[i], chart="curvature") @ ts[i] for i in range(n)]
    )


def test_regulation_to_a_feasible_reference_with_vacuum_forces():
    robot = p.paper_robot()  # vacuum, gravity, no damping
    q_ref = jnp.array([0.3, 0.2, -0.3, 1.0, 0.3, -0.3, 2.0, 0.4, -0.3])
    ref = reference_from_paper(q_ref)
    margin = p.admissible_margin(robot, steady_state_wrench(robot, ref.k))
    assert np.all(np.asarray(margin) >= 1.0), margin  # feasible with margin [N m]
    # gains from the inertia: closed-loop bandwidth 5 rad/s, critically damped per
    # (decoupled) coordinate; with kp a few times the bending stiffness the slowest
    # mode would decay at only ~0.25 1/s (see default_gains)
    controller = PDController(default_gains(robot, bandwidth=5.0))
    start = State(jnp.zeros(9), jnp.zeros(9))  # straight, at rest
    traj = simulate(robot, controller, start, dt=DT, n_steps=STEPS_5S, reference=ref)
    assert bool(traj.finite)
    assert np.all(np.asarray(traj.f) <= 0.0)  # every chamber force, every step
    err = np.abs(np.asarray(traj.k - ref.k[None])).max(axis=1)
    assert err[-1] < 1e-4, err[-1]
    assert np.abs(np.asarray(traj.kd[-1])).max() < 1e-3
    # the start is far: the allocation saturates at first, and stops saturating
    feasible = np.asarray(traj.info.feasible).all(axis=1)
    assert not feasible[0] and feasible[-1000:].all()
    # the reference samples are reported
    np.testing.assert_array_equal(traj.reference.k, jnp.broadcast_to(ref.k, (STEPS_5S, 9)))
    q_end = p.from_curvature(traj.k[-1])
    np.testing.assert_allclose(q_end, q_ref, atol=1e-3)


def test_applied_forces_are_the_curvature_actuation_matrix():
    rng = np.random.default_rng(0)
    robot = p.paper_robot()
    f = jnp.asarray(-np.abs(rng.normal(size=12)))
    for k in (jnp.zeros(9), jnp.asarray(rng.normal(size=9) * 0.5)):
        want = p.actuation_matrix(robot, k, chart="curvature") @ f
        np.testing.assert_allclose(applied_forces(robot, k, f), want, rtol=1e-13, atol=1e-13)


def _one_step_rk4_reference(robot, state, f, dt):
    """Textbook RK4 from the public API: tau = actuation_matrix(k) @ f held."""

    def vf(x):
        k, kd = x[:3], x[3:]
        tau = p.actuation_matrix(robot, k, chart="curvature") @ f
        return jnp.concatenate([kd, p.forward_dynamics(robot, k, kd, tau, chart="curvature")])

    x = jnp.concatenate(state)
    a = vf(x)
    b = vf(x + 0.5 * dt * a)
    c = vf(x + 0.5 * dt * b)
    d = vf(x + dt * c)
    return x + dt / 6 * (a + 2 * b + 2 * c + d)


class Spring(NamedTuple):
    """A model-free test controller (cheap to compile): chamber forces affine in the
    reference error; its info is the time it was called at."""

    gain: jax.Array

    def __call__(self, robot, t, state, reference):
        e = reference.k - state.k + 0.1 * (reference.kd - state.kd)
        f = -2.0 + self.gain * jnp.stack([e[1], -e[1], e[0], -e[0]]) + e[2]
        return f, t


@pytest.mark.slow  # 46 s of compiling in the default tier (tier time)
def test_fused_pd_step_equals_controller_then_rk4():
    """closed_loop_step shares the chain evaluation at x_i between eq. 17 and the
    first RK4 stage for PDController(model=None): the same f, info and next state as
    the controller followed by rk4_step, to 1e-12 relative (one segment, moving
    reference; at rest on the straight pose with a reference that saturates the
    allocation, and bent and moving)."""
    robot = ONE
    ctrl = PDController(default_gains(robot))
    refs = [
        reference_from_paper(jnp.array([0.5, 0.3, -0.2]), jnp.array([0.2, -0.4, 0.05]), jnp.array([1.0, 0.5, a]))
        for a in (-0.1, 200.0)  # an extension at 200 m/s^2 needs pushing chambers: saturated
    ]

    @jax.jit
    def both(k, kd, ref):
        x = State(k, kd)
        fused = closed_loop_step(robot, ctrl, x, ref, 0.0, 1e-2)
        f, info = ctrl(robot, 0.0, x, ref)
        return fused, (rk4_step(robot, x, f, 1e-2), f, info)

    saturated = []
    cases = [(jnp.zeros(3), jnp.zeros(3), refs[1]), (jnp.array([0.2, -0.1, -0.05]), jnp.array([0.3, 0.1, -0.2]), refs[0])]
    for k, kd, ref in cases:
        fused, plain = both(k, kd, ref)
        saturated.append(not bool(plain[2].feasible.all()))
        for a, b in zip(jax.tree.leaves(fused), jax.tree.leaves(plain)):
            if a.dtype == bool:
                np.testing.assert_array_equal(a, b)
            else:
                np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12 * float(np.abs(b).max()))
    assert saturated == [True, False]

    # derivatives at the straight pose (theta = 0 exactly): finite and the same
    def next_k(fused):
        def f(k):
            x = State(k, jnp.zeros(3))
            if fused:
                return closed_loop_step(robot, ctrl, x, refs[0], 0.0, 1e-2)[0].k
            return rk4_step(robot, x, ctrl(robot, 0.0, x, refs[0])[0], 1e-2).k
        return jax.jit(jax.jacfwd(f))(jnp.zeros(3))

    J_fused, J_plain = next_k(True), next_k(False)
    assert np.all(np.isfinite(J_fused))
    np.testing.assert_allclose(J_fused, J_plain, rtol=1e-12, atol=1e-12 * float(np.abs(J_plain).max()))


PI_SIDE_STEP = 1e-6  # starts at kx = pi + j step, j = 1, 2, 3: outside the release band (5e-8)
PI_EXTRAP_TOL = 2e-13  # relative: quadratic extrapolation of the rollouts; measured 1.4e-14
PI_FIELDS = ("mass", "bend_stiffness", "axial_stiffness", "bend_damping", "axial_damping", "rest_length", "gravity")
PI_GRAD_STEP = 1e-4  # relative to max(|parameter|, 1): central differences of the loss
PI_GRAD_TOL = 3e-7  # relative to max |gradient|: truncation h^2, round-off eps |loss| / h; measured 4.4e-8


def _rollout_from_theta_pi(exact: bool):
    """Rollout and loss gradient from theta = pi exactly, fused (exact model) or
    unfused (the model passed explicitly) controller.

    References: the chambers stay released or saturated at f = 0 throughout (the
    vacuum cannot produce the commanded wrench), so the first step is the textbook RK4
    of the public API with f = 0 (_one_step_rk4_reference, 1e-12); the rollout is the
    limit of the rollouts started at the non-singular kx = pi + j PI_SIDE_STEP (theta
    above pi; quadratic extrapolation, PI_EXTRAP_TOL); and the loss gradient in every
    parameter equals central differences of the loss (PI_GRAD_STEP, PI_GRAD_TOL). (Below
    pi, outside the release band, the controller asks for ~1e6-1e9 N and the rollout
    is not finite: not asserted.)"""
    robot = ONE
    x0 = State(jnp.array([jnp.pi, 0.0, -0.1]), jnp.zeros(3))
    ctrl = PDController(default_gains(robot), model=None if exact else robot)
    traj = simulate(robot, ctrl, x0, dt=DT, n_steps=300, reference=ONE_REF)
    assert bool(traj.finite)
    assert not bool(traj.info.feasible[0, 0])
    assert float(traj.info.margin[0, 0]) == p.SINGULAR_MARGIN
    np.testing.assert_array_equal(traj.f[0], 0.0)
    # off the singular pose the margin is finite again (here far outside the vacuum
    # cone: near theta = pi the wrench needed grows like 1 / sin(theta))
    assert np.all(np.asarray(traj.info.margin[1:, 0]) != p.SINGULAR_MARGIN)
    assert np.all(np.isfinite(np.asarray(traj.info.margin)))

    np.testing.assert_array_equal(traj.f, 0.0)
    step = jax.jit(_one_step_rk4_reference)(robot, x0, jnp.zeros(4), DT)
    np.testing.assert_allclose(jnp.concatenate([traj.k[1], traj.kd[1]]), step, rtol=0, atol=1e-12 * float(jnp.abs(step).max()))
    side = [simulate(robot, ctrl, State(x0.k.at[0].add(j * PI_SIDE_STEP), x0.kd), dt=DT, n_steps=300, reference=ONE_REF)
            for j in (1, 2, 3)]
    for s in side:
        assert np.all(np.asarray(s.info.margin[:, 0]) != p.SINGULAR_MARGIN)  # never released
    for name in ("k", "kd"):
        a, b, c = (np.asarray(getattr(s, name)) for s in side)
        want = np.asarray(getattr(traj, name))
        np.testing.assert_allclose(3 * a - 3 * b + c, want, rtol=0, atol=PI_EXTRAP_TOL * np.abs(want).max(), err_msg=name)

    def loss(r):
        c = PDController(default_gains(robot), model=None if exact else r)
        t = simulate(r, c, x0, dt=DT, n_steps=20, reference=ONE_REF)
        return jnp.sum((t.k - ONE_REF.k[None]) ** 2)

    value_and_grad = jax.jit(jax.value_and_grad(loss))
    _, g = value_and_grad(robot)
    assert all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree.leaves(g))
    ad, fd = [], []
    for field in PI_FIELDS:
        value = np.asarray(getattr(robot, field))
        for i in range(value.shape[0]):
            h = PI_GRAD_STEP * max(abs(value[i]), 1.0)
            moved = lambda d: robot.replace(**{field: getattr(robot, field).at[i].add(d)})
            fd.append((value_and_grad(moved(h))[0] - value_and_grad(moved(-h))[0]) / (2 * h))
            ad.append(getattr(g, field)[i])
    np.testing.assert_allclose(ad, fd, rtol=0, atol=PI_GRAD_TOL * np.abs(np.asarray(fd)).max())


@pytest.mark.slow  # 34 s of compiling in the default tier (tier time)
def test_closed_loop_through_theta_pi_is_finite():
    """A segment started at theta = pi exactly (alpha singular; the controller used to
    ask for ~5e17 N there and the next state was NaN): the controller releases its
    chambers there and flags it (ControlInfo), the rollout stays finite and so does
    the gradient of a loss over it (fused step; the unfused one in the slow tier)."""
    _rollout_from_theta_pi(exact=True)


@pytest.mark.slow
def test_closed_loop_through_theta_pi_is_finite_unfused():
    _rollout_from_theta_pi(exact=False)


def test_rk4_step_and_reference_forms_one_segment():
    """rk4_step is classical RK4 on eq. 1 driven by g(k) f; a reference given as a
    function of time and as per-step samples give the same rollout (the constant form
    is used by the regulation test)."""
    state = State(jnp.array([0.2, -0.1, -0.05]), jnp.array([0.3, 0.1, -0.2]))
    f = jnp.array([-0.5, -0.1, -0.3, -0.2])
    got = jnp.concatenate(jax.jit(rk4_step)(ONE, state, f, 1e-2))
    want = jax.jit(_one_step_rk4_reference)(ONE, state, f, 1e-2)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-14)

    ctrl = Spring(jnp.asarray(0.5))
    x0 = State(jnp.zeros(3), jnp.zeros(3))
    steps, t0 = 50, 0.25
    # a moving reference as a function of time, and the same sampled at t_i
    ref_fn = trajectory_reference(lambda t: jnp.stack([0.5 + t, 0.3 * jnp.cos(3 * t), -0.2 + 0.0 * t]))
    a = simulate(ONE, ctrl, x0, dt=DT, n_steps=steps, reference=ref_fn, t0=t0)
    samples = jax.vmap(ref_fn)(t0 + DT * jnp.arange(steps))
    b = simulate(ONE, ctrl, x0, dt=DT, n_steps=steps, reference=samples, t0=t0)
    np.testing.assert_allclose(a.k, b.k, rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(a.f, b.f, rtol=1e-14, atol=1e-15)
    for got, want in zip(a.reference, samples):
        np.testing.assert_allclose(got, want, rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(a.info, t0 + DT * np.arange(steps), rtol=1e-14)  # t_i seen by the controller
    np.testing.assert_allclose(a.t, t0 + DT * np.arange(steps + 1), rtol=1e-14)
    # the first step is controller -> f -> one RK4 step with f held
    r0 = Reference(*(x[0] for x in samples))
    f0, _ = ctrl(ONE, t0, x0, r0)
    np.testing.assert_allclose(a.f[0], f0, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(
        jnp.concatenate([a.k[1], a.kd[1]]),
        jax.jit(_one_step_rk4_reference)(ONE, x0, f0, DT),
        rtol=1e-12,
        atol=1e-15,
    )


def test_trajectory_reference_derivatives():
    q0 = jnp.array([0.5, 0.3, -0.2])
    v = jnp.array([0.4, 0.2, 0.05])
    fn = lambda t: q0 + t * v + jnp.stack([0.0 * t, 0.1 * t * t, 0.0 * t])
    ref_fn = trajectory_reference(fn, chart="paper")
    t = 0.7
    got = ref_fn(jnp.asarray(t))
    qd = v + jnp.array([0.0, 0.2 * t, 0.0])
    qdd = jnp.array([0.0, 0.2, 0.0])
    want = reference_from_paper(fn(t), qd, qdd)
    for g, w in zip(got, want):
        np.testing.assert_allclose(g, w, rtol=1e-13, atol=1e-15)
    with pytest.raises(ValueError):
        trajectory_reference(fn, chart="polar")


def test_float32_rollout_agrees_with_float64():
    """The closed loop (the fused PD step, allocation and RK4) runs in float32 when the
    robot and state are float32, and stays within float32 accuracy of float64 (one
    segment bent under gravity, 300 steps)."""
    f32 = functools.partial(jax.tree.map, lambda x: jnp.asarray(x, jnp.float32))
    ref = reference_from_paper(jnp.array([0.8, 0.3, -0.2]))
    ctrl = PDController(default_gains(ONE))
    x0 = State(jnp.array([0.1, 0.0, -0.1]), jnp.zeros(3))
    t64 = simulate(ONE, ctrl, x0, dt=1e-3, n_steps=300, reference=ref)
    t32 = simulate(f32(ONE), f32(ctrl), f32(x0), dt=1e-3, n_steps=300, reference=f32(ref))
    for a in (t32.k, t32.kd, t32.f, t32.t):
        assert a.dtype == jnp.float32, a.dtype
    assert bool(t32.finite)
    np.testing.assert_allclose(t32.k, t64.k, atol=2e-5)
    np.testing.assert_allclose(t32.f, t64.f, rtol=1e-4, atol=1e-4 * float(np.abs(t64.f).max()))


def test_vmap_over_initial_states_and_references():
    ctrl = Spring(jnp.asarray(0.5))
    rng = np.random.default_rng(1)
    k0 = jnp.asarray(rng.normal(size=(3, 3)) * 0.2)
    q_refs = jnp.asarray(np.column_stack([rng.uniform(0, 6, 3), rng.uniform(0, 0.4, 3), -rng.uniform(0.1, 0.3, 3)]))
    refs = reference_from_paper(q_refs)
    steps = 50

    def final(k, ref):
        return simulate(ONE, ctrl, State(k, jnp.zeros(3)), dt=DT, n_steps=steps, reference=ref).k[-1]

    batched = jax.jit(jax.vmap(final))(k0, refs)  # a user's jit: XLA's default options
    for b in range(3):
        # called from the host: compiled with pccjax.compiler_options() on CPU
        single = final(k0[b], Reference(*(x[b] for x in refs)))
        np.testing.assert_allclose(batched[b], single, rtol=1e-12, atol=1e-14)
    # concrete inputs under an enclosing jit (no options allowed there) take the plain path
    nested = jax.jit(lambda: final(k0[2], Reference(*(x[2] for x in refs))))()
    np.testing.assert_allclose(nested, single, rtol=1e-12, atol=1e-14)


def rollout_loss(robot, controller, x0, ref, steps):
    traj = simulate(robot, controller, x0, dt=DT, n_steps=steps, reference=ref)
    e = traj.k - ref.k[None]
    loss = jnp.sum(e[-1] ** 2) + jnp.mean(jnp.sum(traj.kd**2, axis=1)) + 1e-4 * jnp.mean(traj.f**2)
    return loss, jnp.max(traj.f)


def check_gradient(robot, controller, x0, ref, steps, fields, rtol):
    """jax.grad against central differences, per parameter (one compilation: the
    differences reuse the value of the jitted value_and_grad)."""
    value_and_grad = jax.jit(
        jax.value_and_grad(lambda r: rollout_loss(r, controller, x0, ref, steps), has_aux=True)
    )
    (_, f_max), grad = value_and_grad(robot)
    # the rollout stays in one region of the piecewise-linear allocation (all
    # chambers strictly in vacuum), where the loss is smooth
    assert f_max < -1e-3, f_max
    loss = lambda r: value_and_grad(r)[0][0]
    for field in fields:
        value = np.asarray(getattr(robot, field))
        for i in range(value.shape[0]):
            # step 1e-4 of the value: at 1e-5 the round-off of the loss dominates for
            # parameters it barely depends on (measured, paper robot, bend_stiffness[1],
            # dL/dk 1.4e-5 against L = 0.02: central differences off the gradient by
            # -1.3e-7, -1.5e-6, +1.6e-5, +8.0e-5 relative at steps 1e-3, 1e-4, 1e-5, 1e-6;
            # the other parameters within 2e-7 at 1e-4)
            h = 1e-4 * value[i]

            def moved(d):
                return robot.replace(**{field: getattr(robot, field).at[i].add(d)})

            fd = (loss(moved(h)) - loss(moved(-h))) / (2 * h)
            ad = getattr(grad, field)[i]
            assert abs(ad - fd) <= rtol * abs(fd), (field, i, float(ad), float(fd))


GRAD_FIELDS = ("mass", "bend_stiffness", "axial_stiffness")


def test_gradient_wrt_parameters_matches_finite_differences():
    """Reverse mode through a 0.2 s rollout of the plant (one segment, gravity, a
    model-free controller), starting exactly straight."""
    robot = ONE.replace(gravity=jnp.array([0.0, 0.0, -9.81]))
    ref = reference_from_paper(jnp.array([0.5, 0.3, -0.25]))
    x0 = State(jnp.zeros(3), jnp.zeros(3))
    check_gradient(robot, Spring(jnp.asarray(2.0)), x0, ref, 200, GRAD_FIELDS, 1e-5)


@pytest.mark.slow
def test_gradient_through_the_model_based_controller_one_segment():
    """As above with eq. 17 + allocation (exact model: the gradient flows through the
    plant and the controller's compensation), starting exactly straight."""
    robot = ONE.replace(gravity=jnp.array([0.0, 0.0, -9.81]))
    ref = reference_from_paper(jnp.array([0.5, 0.3, -0.25]))
    controller = PDController(default_gains(robot, bandwidth=3.0))
    x0 = State(jnp.zeros(3), jnp.zeros(3))
    check_gradient(robot, controller, x0, ref, 200, GRAD_FIELDS, 1e-5)


@pytest.mark.slow
def test_gradient_wrt_parameters_matches_finite_differences_paper_robot():
    """Paper robot, exact-model controller (gradient through plant and controller)."""
    robot = p.paper_robot(bend_damping=0.02, axial_damping=0.1)
    q_ref = jnp.array([0.3, 0.2, -0.3, 1.0, 0.3, -0.3, 2.0, 0.4, -0.3])
    ref = reference_from_paper(q_ref)
    x0 = reference_from_paper(q_ref + 0.01)  # close enough that no chamber reaches 0
    controller = PDController(default_gains(robot))
    check_gradient(robot, controller, State(x0.k, jnp.zeros(9)), ref, 200, GRAD_FIELDS, 1e-5)


def test_bad_input_raises():
    x0 = State(jnp.zeros(3), jnp.zeros(3))
    ok = dict(dt=DT, n_steps=10)
    bad_calls = [
        dict(dt=0.0),
        dict(dt=-1e-3),
        dict(dt=float("nan")),
        dict(dt=jnp.ones(2)),
        dict(n_steps=0),
        dict(n_steps=-3),
        dict(n_steps=2.5),
        dict(n_steps=True),
        dict(n_steps=np.float64(10)),
        dict(x0=State(jnp.array([0.0, jnp.nan, 0.0]), jnp.zeros(3))),
        dict(x0=State(jnp.zeros(3), jnp.array([jnp.inf, 0.0, 0.0]))),
        dict(x0=State(jnp.zeros(4), jnp.zeros(4))),
        dict(x0=(jnp.zeros(3),)),
        dict(x0=jnp.zeros(6)),
        dict(reference=Reference(jnp.zeros(4), jnp.zeros(4), jnp.zeros(4))),
        dict(reference=Reference(jnp.zeros((9, 3)), jnp.zeros((9, 3)), jnp.zeros((9, 3)))),
        dict(reference=Reference(jnp.zeros(3), jnp.zeros(3), jnp.zeros(2))),
        dict(reference=Reference(jnp.array([jnp.nan, 0, 0]), jnp.zeros(3), jnp.zeros(3))),
        dict(reference=3.0),
        dict(controller="pd"),
        dict(robot="robot"),
        dict(t0=float("inf")),
    ]
    for case in bad_calls:
        kw = {"robot": ONE, "controller": PASSIVE, "x0": x0, **ok, **case}
        robot, controller, start = kw.pop("robot"), kw.pop("controller"), kw.pop("x0")
        with pytest.raises(ValueError):
            simulate(robot, controller, start, **kw)
