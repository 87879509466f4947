"""The allocation, the feasibility margin and the controller with tendons (issue 27,
docs/tendons.md §7), against independent references:

- the two interior-point programs: the LP against scipy's HiGHS (``linprog``) to 1e-12
  of the problem's scale, the QP against SLSQP (1e-9 of the solution's size) and its
  KKT conditions (1e-10);
- the facets of the chamber margin against ``margin_at_bound`` (1e-13);
- ``allocate_actuators``: producibility against ``linprog`` on the full actuator vector
  (an LP in the original variables: ``g(q) f - J_l^T T = tau`` within the bounds, no
  facets, no elimination), the least-norm vector against SLSQP on the same variables
  (1e-8 relative), its derivative against central finite differences (1e-6);
- the feasibility check's verdict against ``linprog`` at configurations whose margin
  is not within 1e-8 N m of 0 (the boundary of the set is decided by round-off);
- the controller: a tendon-and-chamber robot driven to a reference holds it, the held
  actuator vector reproduces the reference as a static equilibrium (1e-6); (slow tier)
  the adjoint and autodiff gradients agree with each other and with central finite
  differences to 1e-6 where every step is producible and to 1e-5 through steps where
  the demand saturates the actuators (the allocation's active set is decided at
  sqrt(eps) of its size).
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import linprog, minimize

jax.config.update("jax_enable_x64", True)

import pccjax  # noqa: E402
from pccjax._src.actuation.allocation import margin_at_bound  # noqa: E402
from pccjax._src.actuation.interior_point import least_norm_box, max_min_affine  # noqa: E402
from pccjax._src.actuation.tendon_allocation import segment_facets  # noqa: E402

ROUTES = [dict(anchor=1, angle=0.4, distance=0.012),
          dict(anchor=3, angle=-2.0, distance=[[0.02, 0.015], [0.015, 0.01], [0.01, 0.004]]),
          dict(anchor=2, angle=math.pi / 2, distance=[0.01, 0.008], tension_bound=20.0)]
CAP = 1.0e4  # the scenario's default singular_force: unbounded actuators in the margin's LP


def robot(actuation="vacuum", force_bound=30.0, **kw):
    base = dict(rest_length=[0.3, 0.2, 0.1], mass=[0.1, 0.05, 0.02], bend_stiffness=[0.05, 0.03, 0.01],
                axial_stiffness=1e2, lower=(0.0, 0.0, -0.05), tendons=ROUTES, actuation=actuation,
                force_bound=force_bound, delta=0.01)
    base.update(kw)
    return pccjax.make_robot(3, **base)


def full_problem(r, q, chart="paper", cap=None):
    """(A, bounds) of the actuator vector: A u = tau with A = [g(q), -J_l^T]."""
    g = np.asarray(pccjax.actuation_matrix(r, q, chart=chart))
    J = np.asarray(pccjax.tendon_jacobian(r, q, chart=chart))
    fb = float(r.force_bound[0])
    if cap is not None and not np.isfinite(fb):
        fb = cap
    lo, hi = (-fb, 0.0) if r.actuation == "vacuum" else (0.0, fb)
    tb = [float(b) if np.isfinite(b) else cap for b in np.asarray(r.tendons.tension_bound)]
    bounds = [(lo if np.isfinite(lo) else None, hi if np.isfinite(hi) else None)] * g.shape[1] + [(0.0, b) for b in tb]
    return np.c_[g, -J.T], bounds


def producible(A, tau, bounds):
    res = linprog(np.zeros(A.shape[1]), A_eq=A, b_eq=tau, bounds=bounds, method="highs")
    assert res.status in (0, 2), res.message
    return res.status == 0, res.x


def least_norm_reference(A, tau, bounds, x0):
    cons = [{"type": "eq", "fun": lambda x: A @ x - tau, "jac": lambda x: A}]
    res = minimize(lambda x: 0.5 * x @ x, x0, jac=lambda x: x, constraints=cons, bounds=bounds, method="SLSQP",
                   options=dict(ftol=1e-16, maxiter=2000))
    return res.x


def random_q(rng):
    return np.c_[rng.uniform(0, 2 * np.pi, 3), rng.uniform(0.05, 2.5, 3), rng.uniform(-0.03, 0.0, 3)].reshape(-1)


def test_lp_matches_highs():
    rng = np.random.default_rng(0)
    solve = jax.jit(max_min_affine)
    for trial in range(24):
        K, m = 40, 1 + trial % 3  # three shapes: three compilations
        a, G, t_max = rng.normal(size=K), rng.normal(size=(K, m)), rng.uniform(0.2, 5.0, m)
        T, value, bound = solve(a, G, t_max)
        ref = linprog(np.r_[np.zeros(m), -1.0], A_ub=np.c_[-G, np.ones(K)], b_ub=a,
                      bounds=[(0.0, t) for t in t_max] + [(None, None)], method="highs")
        scale = np.abs(a).max() + np.abs(G * t_max).sum(axis=1).max()
        assert np.all(np.asarray(T) >= 0) and np.all(np.asarray(T) <= t_max)
        assert abs(float(value) - np.min(a + G @ np.asarray(T))) <= 1e-15 * scale  # evaluated at T
        assert abs(float(value) + ref.fun) <= 1e-12 * scale
        assert float(bound) >= -ref.fun - 1e-10 * scale  # the dual bound: an upper bound to its residual


def test_qp_matches_slsqp_and_kkt():
    rng = np.random.default_rng(1)
    for trial in range(12):
        r, p = 6, 11
        A = rng.normal(size=(r, p))
        x_any = rng.uniform(-1.0, 0.0, p)
        b = A @ x_any
        lower, upper = np.full(p, -1.2), np.zeros(p)
        lower[: trial % 4] = -np.inf
        x, converged = jax.jit(least_norm_box)(A, b, lower, upper)
        x = np.asarray(x)
        assert bool(converged)
        ref = least_norm_reference(A, b, list(zip(np.where(np.isfinite(lower), lower, None), upper)), x_any)
        np.testing.assert_allclose(x, ref, atol=1e-9)
        # KKT: x = A^T nu + z_l - z_h with z >= 0 on the active bounds only
        np.testing.assert_allclose(A @ x, b, atol=1e-12)
        free = (x > lower + 1e-9) & (x < upper - 1e-9)
        nu = np.linalg.lstsq(A[:, free].T, x[free], rcond=None)[0]
        z = x - A.T @ nu
        np.testing.assert_allclose(z[free], 0.0, atol=1e-10)
        at_lo, at_hi = ~free & (x <= lower + 1e-9), ~free & (x >= upper - 1e-9)
        assert np.all(z[at_lo] >= -1e-10) and np.all(z[at_hi] <= 1e-10)


@pytest.mark.parametrize("actuation", ["vacuum", "pressure"])
def test_facets_are_the_admissible_margin(actuation):
    rng = np.random.default_rng(2)
    D, F = rng.uniform(0.005, 0.05, 7), rng.uniform(1.0, 50.0, 7)
    w = rng.normal(size=(7, 3)) * np.array([0.5, 0.5, 40.0])
    C, e = segment_facets(actuation, D, F)
    got = np.min(np.asarray(e) + np.einsum("nkj,nj->nk", np.asarray(C), w), axis=1)
    want = np.asarray(margin_at_bound(actuation, jnp.asarray(D), jnp.asarray(F), jnp.asarray(w)))
    np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-13)


@pytest.mark.parametrize("actuation,force_bound", [("vacuum", 30.0), pytest.param("vacuum", np.inf, marks=pytest.mark.slow),
                                                   ("pressure", 30.0)])
def test_allocation_is_the_least_norm_actuator_vector(actuation, force_bound):
    """Producible demands (tau = A u0, u0 strictly inside the bounds) and perturbed ones:
    the verdict is linprog's, the vector SLSQP's, within the bounds, and reproduces tau."""
    r = robot(actuation, force_bound)
    rng = np.random.default_rng(3)
    sign = -1.0 if actuation == "vacuum" else 1.0
    seen = {True: 0, False: 0}
    for trial in range(16):
        q = random_q(rng)
        A, bounds = full_problem(r, jnp.asarray(q))
        u0 = np.r_[sign * rng.uniform(0.5, 8.0, 12), rng.uniform(0.5, 15.0, 3)]
        tau = A @ u0 + (0.0 if trial % 2 == 0 else rng.normal(size=9) * np.abs(A @ u0).max())
        u, feasible = pccjax.allocate_actuators(r, jnp.asarray(q), jnp.asarray(tau))
        u = np.asarray(u)
        lo = np.array([b[0] if b[0] is not None else -np.inf for b in bounds])
        hi = np.array([b[1] if b[1] is not None else np.inf for b in bounds])
        assert np.all(u >= lo) and np.all(u <= hi)
        ok, x_lp = producible(A, tau, bounds)
        assert bool(np.all(feasible)) == ok
        seen[ok] += 1
        if ok:
            ref = least_norm_reference(A, tau, bounds, x_lp)
            np.testing.assert_allclose(u, ref, atol=1e-8 * (1.0 + np.abs(ref).max()))
            np.testing.assert_allclose(A @ u, tau, atol=1e-10 * (1.0 + np.abs(tau).max()))
    assert seen[True] >= 5 and seen[False] >= 3  # both kinds were tested


def test_allocation_without_tendons_is_the_closed_form():
    r = pccjax.paper_robot()
    n = r.n_segments
    rng = np.random.default_rng(4)
    for _ in range(5):
        q = jnp.asarray(np.c_[rng.uniform(0, 6, n), rng.uniform(0.1, 1.5, n), rng.uniform(-0.01, 0, n)].reshape(-1))
        tau = pccjax.stiffness_matrix(r) @ q + pccjax.gravity_vector(r, q)
        u, feasible = pccjax.allocate_actuators(r, q, tau)
        f, ok = pccjax.allocate(r, pccjax.steady_state_wrench(r, q, variant="paper"))
        np.testing.assert_allclose(u, f, rtol=1e-10, atol=1e-10)
        np.testing.assert_array_equal(feasible, ok)


def test_allocation_derivative_matches_finite_differences():
    r = robot("pressure", 30.0)
    rng = np.random.default_rng(5)
    q = jnp.asarray(random_q(rng))
    A, _ = full_problem(r, q)
    tau = jnp.asarray(A @ np.r_[rng.uniform(0.5, 8.0, 12), rng.uniform(0.5, 15.0, 3)])
    fn = lambda t: pccjax.allocate_actuators(r, q, t)[0]
    J = np.asarray(jax.jacfwd(fn)(tau))
    h = 1e-6
    fd = np.stack([(np.asarray(fn(tau.at[i].add(h))) - np.asarray(fn(tau.at[i].add(-h)))) / (2 * h)
                   for i in range(9)], axis=1)
    np.testing.assert_allclose(J, fd, rtol=1e-6, atol=1e-6 * np.abs(fd).max())
    np.testing.assert_allclose(np.asarray(jax.jacrev(fn)(tau)), J, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("actuation,force_bound", [("vacuum", 30.0),
                                                   pytest.param("pressure", np.inf, marks=pytest.mark.slow)])
def test_feasibility_margin_matches_linprog(actuation, force_bound):
    """Configurations held by strictly interior actuators (feasible) and the same with
    the bends raised 2.5 times (mostly not): the verdict of config_margins is linprog's."""
    r = robot(actuation, force_bound)
    sc = pccjax.make_scenario(r)
    rng = np.random.default_rng(6)
    sign = -1.0 if actuation == "vacuum" else 1.0
    seen = {True: 0, False: 0}
    for _ in range(10):
        u0 = np.r_[sign * rng.uniform(0.05, 0.8, 12), rng.uniform(0.2, 3.0, 3)]
        eq = pccjax.static_equilibrium(r, jnp.asarray(u0))
        for bend in (1.0, 2.5):
            q = np.asarray(eq.q).copy()
            q[1::3] *= bend
            m = pccjax.config_margins(r, sc, jnp.asarray(q))
            margin = float(np.min(m.actuation))
            if abs(margin) < 1e-8:
                continue
            tau = np.asarray(pccjax.stiffness_matrix(r) @ q + pccjax.gravity_vector(r, jnp.asarray(q)))
            A, bounds = full_problem(r, jnp.asarray(q), cap=CAP)
            ok, _ = producible(A, tau, bounds)
            assert (margin >= 0) == ok
            seen[ok] += 1
            # the margin is the chambers' at the tensions reported
            assert np.all(np.asarray(m.tensions) >= 0)
    assert seen[True] >= 5 and seen[False] >= 3


def test_margins_at_theta_pi_are_finite_with_finite_gradients():
    r = robot("vacuum", np.inf)
    sc = pccjax.make_scenario(r)
    q = jnp.array([0.3, math.pi, -0.01, 1.0, 0.5, 0.0, 2.0, 0.2, -0.01])
    fn = lambda x: jnp.min(pccjax.config_margins(r, sc, x).actuation)
    m = pccjax.config_margins(r, sc, q)
    assert np.all(np.isfinite(np.asarray(m.actuation))) and float(m.actuation[0]) < 0
    assert np.all(np.isfinite(np.asarray(jax.grad(fn)(q))))
    u, feasible = pccjax.allocate_actuators(r, q, pccjax.stiffness_matrix(r) @ q + pccjax.gravity_vector(r, q))
    assert np.all(np.isfinite(np.asarray(u))) and not bool(feasible[0])
    np.testing.assert_allclose(u[:4], 0.0, atol=1e-12)  # the singular segment's chambers are released


def tendon_and_chamber_robot():
    routes = [dict(anchor=2, angle=a, distance=[[0.012, 0.009], [0.009, 0.006]], tension_bound=30.0)
              for a in (0.0, 2.1, -2.1)]
    return pccjax.make_robot(2, rest_length=[0.2, 0.15], mass=[0.05, 0.03], bend_stiffness=[0.2, 0.1],
                             axial_stiffness=1e3, lower=(0.0, 0.0, -0.05), actuation="pressure",
                             force_bound=40.0, delta=0.008, tendons=routes)


# a reference the robot holds only with its tendons: the equilibrium of tensions alone
# (compressed and bent; pressure chambers only extend)
U_REF = np.r_[np.zeros(8), 6.0, 3.0, 1.0]


def test_controller_holds_a_reference_with_tendons():
    r = tendon_and_chamber_robot()
    gains = pccjax.default_gains(r)
    k_ref = pccjax.static_equilibrium(r, U_REF).k
    ref = pccjax.Reference(k_ref, jnp.zeros(6), jnp.zeros(6))
    x0 = pccjax.State(jnp.zeros(6), jnp.zeros(6))
    tr = pccjax.simulate(r, pccjax.PDController(gains), x0, dt=1e-3, n_steps=3000, reference=ref)
    assert tr.f.shape == (3000, 4 * 2 + 3)
    assert bool(np.all(np.asarray(tr.info.feasible[-1])))
    np.testing.assert_allclose(tr.k[-1], k_ref, atol=1e-6)
    u = np.asarray(tr.f[-1])
    assert np.all(u >= 0) and np.all(u[:8] <= 40.0) and np.all(u[8:] <= 30.0)
    assert np.all(u[8:] > 1.0)  # the tendons hold it
    eq = pccjax.static_equilibrium(r, u)
    np.testing.assert_allclose(eq.k, k_ref, atol=1e-6)


def _controller_loss(r, x0, n_steps):
    gains = pccjax.default_gains(r)
    ref = pccjax.Reference(pccjax.static_equilibrium(r, U_REF).k, jnp.zeros(6), jnp.zeros(6))

    def run(mass, mode="autodiff"):
        return pccjax.simulate(r.replace(mass=mass), pccjax.PDController(gains), x0, dt=1e-3, n_steps=n_steps,
                               reference=ref, gradient=mode)

    def loss(mass, mode):
        t = run(mass, mode)
        return jnp.sum(t.k[-1] ** 2) + 1e-3 * jnp.sum(t.f[-1] ** 2)

    return loss, lambda: bool(np.all(np.asarray(run(r.mass).info.feasible)))


def _check_gradients(value, r, adjoint_rtol, fd_rtol):
    g_ad = np.asarray(jax.grad(value)(r.mass, "autodiff"))
    g_adj = np.asarray(jax.grad(value)(r.mass, "adjoint"))
    np.testing.assert_allclose(g_adj, g_ad, rtol=adjoint_rtol)
    h = 1e-6
    fd = np.array([(value(r.mass.at[i].add(h), "autodiff") - value(r.mass.at[i].add(-h), "autodiff")) / (2 * h)
                   for i in range(2)])
    np.testing.assert_allclose(g_ad, fd, rtol=fd_rtol)


@pytest.mark.slow
def test_controller_gradients_with_tendons():
    """Near the reference every step is producible: the adjoint and autodiff gradients
    agree with each other to 1e-6 (measured 2e-7: not to round-off, as they do without
    tendons; the two paths evaluate the allocation separately and its active set is
    decided at a tolerance) and with finite differences to 1e-6."""
    r = tendon_and_chamber_robot()
    k_ref = pccjax.static_equilibrium(r, U_REF).k
    loss, producible = _controller_loss(r, pccjax.State(0.9 * k_ref, jnp.zeros(6)), 60)
    assert producible()  # no step saturated
    _check_gradients(loss, r, adjoint_rtol=1e-6, fd_rtol=1e-6)


@pytest.mark.slow
def test_controller_gradients_through_saturation_with_tendons():
    """From rest the demand saturates the actuators for some steps (the closest wrench is
    produced): the gradients go through the least-squares branch. The two paths evaluate
    the controller separately and its active set is decided at sqrt(eps) of the
    solution's size, so they agree to 1e-5, not to round-off."""
    r = tendon_and_chamber_robot()
    loss, producible = _controller_loss(r, pccjax.State(jnp.zeros(6), jnp.zeros(6)), 150)
    assert not producible()  # some step saturated
    _check_gradients(loss, r, adjoint_rtol=1e-5, fd_rtol=1e-5)


def test_verify_box_refuses_tendons_clearly():
    r = robot()
    sc = pccjax.make_scenario(r)
    box = pccjax.Box(np.tile([0.0, 0.1, -0.01], 3), np.tile([0.1, 0.2, 0.0], 3))
    with pytest.raises(ValueError, match="tendons"):
        pccjax.verify_box(r, sc, box)
