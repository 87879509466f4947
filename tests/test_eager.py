"""Public model, allocation and simulation functions called eagerly, as a user calls
them at a prompt: each traces at most a few executables on a first call and none on a
second one with the same shapes. Run op by op, the allocation traced and compiled over
a hundred tiny executables on a first call (seconds), and ``rk4_step`` re-traced its
stage scan on every call (about 2 s a step).

Counted by ``jax.monitoring``'s trace events, which fire whether or not the persistent
compilation cache then holds the executable. The allocation's robot has a segment count
no other test uses, so its first calls meet no operation traced earlier in the same
worker (the dynamics are jitted per function, so a second call's count is what tells)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pccjax as p

jax.config.update("jax_enable_x64", True)

N = 6  # segments: shapes no other test uses (the allocation's, cheap to compile)
ROBOT = p.make_robot(N)
ONE = p.make_robot(1, mass=0.37)  # the dynamics: compiled per function, so one segment will do
Q = jnp.asarray(np.tile([0.3, 0.6, -0.2], N))
QD = jnp.asarray(np.tile([0.1, -0.2, 0.05], N))
F = -jnp.abs(jnp.asarray(np.linspace(0.5, 2.0, 4 * N)))
W = np.tile([[0.01, -0.02, -3.0]], (N, 1))
Q1, QD1, F1 = Q[:3], QD[:3], F[:4]
M6 = p.chamber_matrix_from_layout(np.linspace(0.0, 2 * np.pi, 6, endpoint=False), [0.02] * 6)

CASES = {
    "forward_dynamics": lambda: p.forward_dynamics(ONE, Q1, QD1, jnp.zeros(3)),
    "to_curvature": lambda: p.to_curvature(Q),
    "admissible_margin": lambda: p.admissible_margin(ROBOT, W),
    "required_force": lambda: p.required_force(ROBOT, W),
    "allocate": lambda: p.allocate(ROBOT, W),
    "allocate_segment": lambda: p.allocate_segment(W[0] * 1.01, 0.021, [-7.0] * 4, 0.0),
    "segment_margin": lambda: p.segment_margin(W[0] * 1.01, 0.021, [-7.0] * 4, 0.0),
    "allocate_layout": lambda: p.allocate_layout(W[0], M6, -5.0, 0.0),
    "applied_forces": lambda: p.applied_forces(ROBOT, p.to_curvature(Q), F),
    "plant_derivative": lambda: p.plant_derivative(ONE, p.State(p.to_curvature(Q1), QD1), F1),
    "rk4_step": lambda: p.rk4_step(ONE, p.State(p.to_curvature(Q1), QD1), F1, 1e-3),
}


class _Traces:
    def __init__(self):
        self.n = 0

    def __call__(self, event, secs, **kw):
        if event == "/jax/core/compile/jaxpr_trace_duration":
            self.n += 1


@pytest.fixture
def traces():
    t = _Traces()
    jax.monitoring.register_event_duration_secs_listener(t)
    yield t
    jax.monitoring.unregister_event_duration_listener(t)


@pytest.mark.parametrize("name", sorted(CASES))
def test_eager_call_traces_a_few_executables_and_none_again(name, traces):
    fn = CASES[name]
    before = traces.n
    first = jax.block_until_ready(fn())
    n_first = traces.n - before
    assert n_first <= 3, f"{name}: {n_first} traces on a first eager call"
    before = traces.n
    again = jax.block_until_ready(fn())
    assert traces.n == before, f"{name}: {traces.n - before} traces on a second call"
    for a, b in zip(jax.tree.leaves(first), jax.tree.leaves(again)):
        np.testing.assert_array_equal(a, b)
