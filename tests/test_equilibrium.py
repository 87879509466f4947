"""Static equilibria and the static fit (issue 27; docs/tendons.md §4-5), against
independent references: the residual of eq. 1 at rest evaluated by the public functions,
implicit derivatives against central finite differences of re-solved equilibria (1e-7),
a hanging robot at its potential minimum, and synthetic records fitted back to 1e-8.
(Split from tests/test_tendons.py so that xdist runs the two files side by side.)"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

jax.config.update("jax_enable_x64", True)

import pccjax  # noqa: E402
from pccjax import identification as ident  # noqa: E402
from test_tendons import robot  # noqa: E402


def test_static_equilibrium_residual_and_implicit_derivatives():
    r = robot(base_rotation=[math.pi, 0.0, 0.0])
    u = pccjax.actuator_vector(r, tensions=[3.0, 1.0, 2.0])
    e = pccjax.static_equilibrium(r, u)
    assert pccjax.Status.of(int(e.status)) is pccjax.Status.CONVERGED and float(e.min_stiffness) > 0
    res = (pccjax.stiffness_matrix(r, chart="curvature") @ e.k + pccjax.gravity_vector(r, e.k, chart="curvature")
           - pccjax.tendon_forces(r, e.k, jnp.array([3.0, 1.0, 2.0]), chart="curvature"))
    np.testing.assert_allclose(res, 0.0, atol=1e-12)
    np.testing.assert_allclose(pccjax.to_curvature(e.q), e.k, atol=1e-15)

    def shape(mass, tensions):
        rr = r.replace(mass=mass)
        return pccjax.static_equilibrium(rr, pccjax.actuator_vector(rr, tensions=tensions)).k

    T = jnp.array([3.0, 1.0, 2.0])
    Jm, JT = jax.jacfwd(shape, argnums=(0, 1))(r.mass, T)
    h = 1e-6
    for J, x, other in ((Jm, r.mass, lambda v: shape(v, T)), (JT, T, lambda v: shape(r.mass, v))):
        fd = np.stack([(other(x.at[i].add(h)) - other(x.at[i].add(-h))) / (2 * h) for i in range(3)], 1)
        np.testing.assert_allclose(J, fd, rtol=0, atol=1e-7)
    gr = jax.grad(lambda t: shape(r.mass, t)[1])(T)  # reverse mode through the implicit function
    np.testing.assert_allclose(gr, JT[1], rtol=1e-10)


@pytest.mark.slow
def test_hanging_robot_sits_at_its_potential_minimum():
    """No actuation, mounted upside down with a sideways gravity: the equilibrium minimizes
    1/2 k^T K k + U_gravity (pccjax.energy at rest), checked by its gradient and a descent test."""
    r = robot(base_rotation=[math.pi, 0.0, 0.0], gravity=[3.0, -1.0, -9.81], tendons=None)
    e = pccjax.static_equilibrium(r, jnp.zeros(12))
    k = e.k
    U = lambda x: pccjax.energy(r, x, jnp.zeros(9), chart="curvature")[1]  # noqa: E731
    np.testing.assert_allclose(jax.grad(U)(k), 0.0, atol=1e-12)
    rng = np.random.default_rng(0)
    for _ in range(5):
        d = rng.normal(size=9) * 1e-3
        assert float(U(k + d)) > float(U(k))


@pytest.mark.slow
def test_static_fit_recovers_synthetic_parameters():
    """Records made by the model itself with a known modulus and density factor (1.3, 0.8)
    are fitted back from factors of 1 to 1e-8."""
    truth = robot(base_rotation=[math.pi, 0.0, 0.0])
    truth = truth.replace(bend_stiffness=truth.bend_stiffness * 1.3, axial_stiffness=truth.axial_stiffness * 1.3,
                          mass=truth.mass * 0.8)
    tensions = np.array([[2.0, 0.0, 0.0], [0.0, 3.0, 0.0], [0.0, 0.0, 4.0], [1.0, 1.0, 1.0]])
    forces = np.stack([np.asarray(pccjax.actuator_vector(truth, tensions=t)) for t in tensions])
    s, off = np.array([0.15, 0.3, 0.45, 0.6]), np.array([[0.02, 0, 0], [0, 0.02, 0], [-0.02, 0, 0], [0, 0, 0.01]])
    markers = np.stack([np.asarray(pccjax.body_points(truth, pccjax.static_equilibrium(truth, f).q, s, off))
                        for f in forces])
    fit = ident.fit_static(robot(base_rotation=[math.pi, 0.0, 0.0]), ident.StaticData(forces, s, off, markers))
    assert fit.status.ok, fit.message
    np.testing.assert_allclose(fit.factors["modulus"], 1.3, rtol=1e-8)
    np.testing.assert_allclose(fit.factors["density"], 0.8, rtol=1e-8)
    assert np.all(fit.rms_after < 1e-9) and np.all(fit.rms_before > 1e-4)
    with pytest.raises(ValueError, match="scale a field twice"):
        ident.fit_static(truth, ident.StaticData(forces, s, off, markers), ("modulus", "bend_stiffness"))
    with pytest.raises(ValueError, match="data.markers"):
        ident.fit_static(truth, ident.StaticData(forces, s, off, markers[:, :3]))
