"""Property tests of the model core (hypothesis), every one against an independent
value or a stated property.

- ``B(q)``: symmetric, positive definite (after removing the phi rows of straight
  segments in the paper's chart, where it is documented to lose rank), equal to the
  reference's thin-rod inertia, and a metric (``B_paper = T^T B_curvature T``).
- ``G(q)``: the gradient of the reference's gravitational potential (central
  differences and complex step); ``K q`` the gradient of the elastic energy.
- kinematics: ``forward_kinematics`` / ``tip_position`` equal the reference, in both
  of its formulations (the paper's entry-by-entry frames and the SE(3) exponential).
- ``C(q, qd)``: the Christoffel form (the docstring's claim): equal to the Christoffel
  symbols of the reference's ``B`` (finite differences) and ``dB/dt - 2 C``
  skew-symmetric (``dB/dt`` by finite differences along ``qd``).
- ``allocate``: within the bounds, the wrench equation where the wrench is
  producible, no worse than SciPy's generic solvers on the same problem
  (``lsq_linear`` on the residual, then SLSQP on the norm), and no worse than the
  force that generated the wrench.
- charts: ``to_curvature`` equals the reference and ``from_curvature`` inverts it,
  near theta = 0 and pi too.

Segment counts 1-4 and both charts are pytest parameters (every pair runs in every
profile; counts 3 and 4 in the slow tier, where each compiles the model anew); hypothesis draws the robots (:func:`helpers.robots`) and the
configurations (generic, or near theta = 0, pi, 2 pi: :func:`helpers.configurations`).
A deterministic sweep over :func:`helpers.special_configurations` (no hypothesis)
also puts every segment exactly on and next to theta = 0, pi, 2 pi.

Profiles: ``ci`` (default: few examples, derandomized, no database, so every run
draws the same examples) and ``dev`` (more examples, random); choose with the
environment variable ``PCCJAX_HYPOTHESIS_PROFILE``. The profile is applied to this
module's tests only (not loaded globally, so it does not change the settings of other
test files in the same worker).

Cost: the file is dominated by XLA compilation: the model functions are compiled
together (:func:`_model`), once per (segment count, chart), and ``allocate`` once per
case; the robot is a pytree argument, so new parameter values reuse the executables. Only array fields of the robots vary (``quad_order`` and, except for the
allocation, ``actuation`` are static metadata and would recompile).
"""

import functools
import os

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from scipy.optimize import lsq_linear, minimize  # noqa: E402

import helpers as H  # noqa: E402
import numpy_reference as nr  # noqa: E402
import pccjax  # noqa: E402

settings.register_profile(
    "ci",
    max_examples=6,
    derandomize=True,
    database=None,
    deadline=None,
    print_blob=True,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.register_profile(
    "dev",
    max_examples=60,
    deadline=None,
    print_blob=True,
    suppress_health_check=[HealthCheck.too_slow],
)
PROFILE = settings.get_profile(os.environ.get("PCCJAX_HYPOTHESIS_PROFILE", "ci"))

CHARTS = ("paper", "curvature")
SEGMENTS = (1, 2, 3, 4)
# the parametrized segment counts: 3 and 4 compile the model again (~5 s each per chart
# on 2 cores), so the default tier runs 1 and 2 and the slow tier all four
SEGMENT_PARAMS = (1, 2, pytest.param(3, marks=pytest.mark.slow), pytest.param(4, marks=pytest.mark.slow))

# Tolerances (max-norm relative errors, :func:`helpers.rel_err`)
SYM_TOL = 1e-12  # B - B^T (the library forms B = sum J^T J: symmetric to round-off)
REF_TOL = 1e-12  # against the reference's values (same formulas, round-off only; 1.4e-15 seen)
CHART_TOL = 1e-11  # the two reference formulations, or the two charts (conversions round)
PD_TOL = 1e-10  # least eigenvalue of the Jacobi-scaled B (4e-6 the least seen)
# central differences: 100 times the error bound of helpers.central_difference for a
# function varying on the scale of its coordinates (1.1e-10; 2e-10 the largest seen)
FD_TOL = 100 * H.fd_error_bound(1.0, 1.0)
# derivatives of B by central differences: 1000 times the bound (B's higher derivatives
# are larger relative to B, and dB/dt is taken with one step for all coordinates,
# dL ones on scales down to 0.05 m; 1e-9 the largest seen)
DB_TOL = 1000 * H.fd_error_bound(1.0, 1.0)
CS_TOL = 1e-12  # complex step (exact to round-off)


def _np(x):
    return np.asarray(x, dtype=np.float64)


@functools.partial(jax.jit, static_argnames=("chart",))
def _model(robot, q, qd, *, chart):
    """The public model functions at ``(q, qd)`` in ``chart``, in one executable per
    (segment count, chart): compiling them together costs about 15 % less than one by
    one, and the file is dominated by compilation. Each is the public function itself
    (its own jit inlined), so the values are those a user gets."""
    return dict(
        B=pccjax.mass_matrix(robot, q, chart=chart),
        C=pccjax.coriolis_matrix(robot, q, qd, chart=chart),
        G=pccjax.gravity_vector(robot, q, chart=chart),
        K=pccjax.stiffness_matrix(robot, chart=chart),
        T=pccjax.forward_kinematics(robot, q, chart=chart),
        tip=pccjax.tip_position(robot, q, chart=chart),
    )


def model(robot, q, chart, qd=None):
    """:func:`_model` as NumPy float64 arrays (``qd`` defaults to zero)."""
    q = np.asarray(q, dtype=np.float64)
    qd = np.zeros_like(q) if qd is None else np.asarray(qd, dtype=np.float64)
    return {k: _np(v) for k, v in _model(robot, q, qd, chart=chart).items()}


def _straight_phi(chart, q):
    """(3n,) bool: the phi coordinates of straight segments (theta == 0 exactly) in the
    paper's chart, where B has no inertia (documented in ``pccjax.mass_matrix``)."""
    mask = np.zeros((q.shape[0] // 3, 3), dtype=bool)
    if chart == "paper":
        mask[:, 0] = q.reshape(-1, 3)[:, 1] == 0.0
    return mask.reshape(-1)


def _total_length(robot, q):
    """Arc length of the robot [m] (dL is the third coordinate in both charts)."""
    dl = q.reshape(-1, 3)[:, 2]
    return float(np.sum(_np(robot.rest_length) + dl))


def _gravity_scale(robot):
    """Size of a gravity force [N m]: sum of m |g| L."""
    return float(np.sum(_np(robot.mass) * _np(robot.rest_length)) * np.linalg.norm(_np(robot.gravity)))


def _chart_jacobian(q):
    """``dk/dq`` (3n, 3n) of the paper -> curvature map, by complex step of the
    reference's ``to_curvature``."""
    return nr.complex_step_jacobian(nr.to_curvature, q[None])[0]


# ---------------------------------------------------------------------------------------
# Checks (shared by the hypothesis tests and the deterministic sweeps)
# ---------------------------------------------------------------------------------------


def check_mass_matrix(robot, chart, q):
    B = model(robot, q, chart)["B"]
    assert H.rel_err(B, B.T, floor=1e-300) <= SYM_TOL
    # an independent value: the reference's thin-rod inertia, same quadrature order
    B_ref = H.reference_mass_matrix(robot, q, chart)[0]
    assert H.rel_err(B, B_ref, floor=1e-300) <= REF_TOL
    # positive definite: all eigenvalues of the Jacobi-scaled matrix (a congruence, so
    # the same signs; invariant to the units of the coordinates and to the theta factor
    # of the phi columns near theta = 0) clearly above round-off
    straight = _straight_phi(chart, q)
    assert np.all(B[straight] == 0.0) and np.all(B[:, straight] == 0.0)
    keep = ~straight
    Bk = B[np.ix_(keep, keep)]
    d = np.sqrt(np.diag(Bk))
    assert np.all(d > 0)
    lam = np.linalg.eigvalsh(Bk / d[:, None] / d[None, :])
    assert lam.min() > PD_TOL, lam
    np.linalg.cholesky(Bk)  # raises LinAlgError unless positive definite
    if chart == "paper":
        # a metric: B_paper = T^T B_curvature T with T = dk/dq
        T = _chart_jacobian(q)
        Bc = model(robot, H.np_to_curvature(q), "curvature")["B"]
        assert H.rel_err(B, T.T @ Bc @ T, floor=1e-300) <= CHART_TOL


def check_gravity(robot, chart, q, finite_differences=True):
    terms = model(robot, q, chart)
    G = terms["G"]
    floor = _gravity_scale(robot)
    U = lambda x: H.reference_potential(robot, x, chart)  # noqa: E731
    G_cs = nr.complex_step_jacobian(U, q[None])[0]
    assert H.rel_err(G, G_cs, floor) <= CS_TOL
    scales = H.coordinate_scales(robot)
    if finite_differences:
        G_fd = H.central_difference(U, q, scales, batched=True)
        assert H.rel_err(G, G_fd, floor) <= FD_TOL
    # the elastic force: K q = d/dq (1/2 k_b theta^2 + 1/2 k_a dL^2)
    K = terms["K"]
    E_fd = H.central_difference(lambda x: H.reference_elastic_energy(robot, x, chart), q, scales, batched=True)
    e_floor = float(np.max(_np(robot.bend_stiffness)) + np.max(_np(robot.axial_stiffness) * _np(robot.rest_length)))
    assert H.rel_err(K @ q, E_fd, e_floor) <= FD_TOL


def check_kinematics(robot, chart, q):
    L0 = _np(robot.rest_length)
    terms = model(robot, q, chart)
    T, tip = terms["T"], terms["tip"]
    length = _total_length(robot, q)
    if chart == "paper":
        refs = [nr.forward_kinematics(q[None], L0)[0], nr.forward_kinematics_curvature(H.np_to_curvature(q)[None], L0)[0]]
    else:
        refs = [nr.forward_kinematics_curvature(q[None], L0)[0], nr.forward_kinematics(H.np_from_curvature(q)[None], L0)[0]]
    for ref, tol in zip(refs, (REF_TOL, CHART_TOL)):
        assert T.shape == ref.shape
        assert np.max(np.abs(T[:, :3, :3] - ref[:, :3, :3])) <= tol  # rotations (entries <= 1)
        assert H.rel_err(T[:, :3, 3], ref[:, :3, 3], length) <= tol  # origins [m]
        assert np.array_equal(T[:, 3], np.broadcast_to([0.0, 0.0, 0.0, 1.0], T[:, 3].shape))
    # the tip: the reference's tip_position (paper-chart formulas) and the last origin
    if chart == "paper":
        tip_ref, tol = nr.tip_position(q[None], L0)[0], REF_TOL
    else:
        tip_ref, tol = nr.tip_position(H.np_from_curvature(q)[None], L0)[0], CHART_TOL
    assert H.rel_err(tip, tip_ref, length) <= tol
    assert H.rel_err(tip, T[-1, :3, 3], length) <= REF_TOL


def check_round_trip(q):
    """Chart conversions of a paper-chart q (theta >= 0)."""
    n = q.shape[0] // 3
    qs = q.reshape(n, 3)
    th = qs[:, 1]
    # to_curvature equals the reference's formula (its sine and cosine are within an
    # ulp of 1 of NumPy's, so kx, ky within a few ulps of theta)
    k = _np(pccjax.to_curvature(q))
    k_ref = H.np_to_curvature(q)
    assert np.all(np.abs(k - k_ref).reshape(n, 3)[:, :2] <= 4 * H.EPS * th[:, None])
    assert np.all(k.reshape(n, 3)[:, 2] == qs[:, 2])
    q2 = _np(pccjax.from_curvature(k)).reshape(n, 3)
    # theta >= 0 and phi in [0, 2 pi] (from_curvature documents [0, 2 pi); 2 pi itself
    # is returned for tiny negative angles, where phi + 2 pi rounds up)
    assert np.all(q2[:, 1] >= 0.0)
    assert np.all((q2[:, 0] >= 0.0) & (q2[:, 0] <= H.TWO_PI))
    assert np.all(q2[:, 2] == qs[:, 2])
    assert np.all(np.abs(q2[:, 1] - th) <= 4 * H.EPS * th)
    bent = th > 0
    # phi is recovered to round-off (atan2 has no cancellation, even at theta = 1e-12)
    assert np.all(np.abs(H.angle_diff(q2[bent, 0], qs[bent, 0])) <= 1e-14)
    assert np.all(q2[~bent, :2] == 0.0)  # the documented value at the straight pose
    # and back: to_curvature(from_curvature(k)) == k
    k2 = _np(pccjax.to_curvature(q2.reshape(-1)))
    assert np.all(np.abs(k2 - k) <= 16 * H.EPS * th.repeat(3))


# ---------------------------------------------------------------------------------------
# Hypothesis property tests
# ---------------------------------------------------------------------------------------


def _draw_state(data, n, chart, with_velocity=False):
    robot = data.draw(H.robots(n_segments=st.just(n)), label="robot")
    q = data.draw(H.configurations(robot, chart), label="q")
    if not with_velocity:
        return robot, q
    return robot, q, data.draw(H.velocities(n), label="qd")


@pytest.mark.parametrize("chart", CHARTS)
@pytest.mark.parametrize("n", SEGMENT_PARAMS)
@PROFILE
@given(data=st.data())
def test_mass_matrix_is_symmetric_positive_definite(n, chart, data):
    robot, q = _draw_state(data, n, chart)
    check_mass_matrix(robot, chart, q)


@pytest.mark.parametrize("chart", CHARTS)
@pytest.mark.parametrize("n", SEGMENT_PARAMS)
@PROFILE
@given(data=st.data())
def test_gravity_is_gradient_of_potential(n, chart, data):
    robot, q = _draw_state(data, n, chart)
    check_gravity(robot, chart, q)


@pytest.mark.parametrize("chart", CHARTS)
@pytest.mark.parametrize("n", SEGMENT_PARAMS)
@PROFILE
@given(data=st.data())
def test_kinematics_match_reference(n, chart, data):
    robot, q = _draw_state(data, n, chart)
    check_kinematics(robot, chart, q)


@pytest.mark.parametrize("chart", CHARTS)
@pytest.mark.parametrize("n", SEGMENT_PARAMS)
@PROFILE
@given(data=st.data())
def test_coriolis_is_christoffel_form(n, chart, data):
    robot, q, qd = _draw_state(data, n, chart, with_velocity=True)
    terms = model(robot, q, chart, qd)
    B, C = terms["B"], terms["C"]
    B_of = lambda x: model(robot, x, chart)["B"]  # noqa: E731
    floor = float(np.max(np.abs(B)) * np.max(np.abs(qd)))  # the scale of dB/dt and C
    # dB/dt - 2 C is skew-symmetric (dB/dt = dB/dq . qd by central differences)
    Bdot = H.directional_difference(B_of, q, qd)
    S = Bdot - 2.0 * C
    assert H.rel_err(S + S.T, np.zeros_like(S), floor) <= DB_TOL
    # hence no power: qd^T (dB/dt - 2 C) qd = 1/2 qd^T (S + S^T) qd = 0, within the
    # bound the previous check implies (||A||_2 <= 3n max|A_ij|)
    assert abs(qd @ S @ qd) <= 0.5 * 3 * n * DB_TOL * floor * float(qd @ qd)
    # C is the Christoffel form of the reference's B:
    # C_ij = sum_k 1/2 (dB_ij/dq_k + dB_ik/dq_j - dB_jk/dq_i) qd_k
    dB = H.central_difference(
        lambda x: H.reference_mass_matrix(robot, x, chart), q, H.coordinate_scales(robot), batched=True
    )
    gamma = 0.5 * (dB + np.einsum("ikj->ijk", dB) - np.einsum("jki->ijk", dB))
    C_ref = np.einsum("ijk,k->ij", gamma, qd)
    assert H.rel_err(C, C_ref, floor) <= DB_TOL


@PROFILE
@given(data=st.data())
def test_chart_round_trip(data):
    n = data.draw(st.sampled_from(SEGMENTS), label="n")
    robot = pccjax.make_robot(n)
    check_round_trip(data.draw(H.configurations(robot, "paper"), label="q"))


# ---------------------------------------------------------------------------------------
# Allocation
# ---------------------------------------------------------------------------------------


def _qp_least_norm(M, w, lo, hi, x0):
    """SLSQP on ``min ||f||^2 s.t. M f = w, lo <= f <= hi``."""
    bounds = [(None if not np.isfinite(a) else a, None if not np.isfinite(b) else b) for a, b in zip(lo, hi)]
    res = minimize(
        lambda f: f @ f,
        x0,
        jac=lambda f: 2.0 * f,
        method="SLSQP",
        bounds=bounds,
        constraints=[{"type": "eq", "fun": lambda f: M @ f - w, "jac": lambda f: M}],
        options=dict(ftol=1e-15, maxiter=500),
    )
    return res.x


def _wrenches(data, robot):
    """(n, 3) local wrenches and (n,) bool 'made producible': half of the segments get
    ``M f`` of a force ``f`` inside the bounds (some chambers exactly at 0), the others
    a wrench drawn at the scale of the bounds (producible or not)."""
    lo, hi = H.chamber_bounds(robot)
    taus, made = [], []
    fb = _np(robot.force_bound)
    sign = -1.0 if robot.actuation == "vacuum" else 1.0
    unit = st.floats(0.0, 1.0, allow_nan=False, allow_subnormal=False)
    for i in range(robot.n_segments):
        D = float(robot.delta[i])
        F = fb[i] if np.isfinite(fb[i]) else data.draw(H.log_uniform(0.1, 100.0), label="scale")
        if data.draw(st.booleans(), label="producible"):
            f = np.array([data.draw(st.one_of(st.just(0.0), unit), label="f") for _ in range(4)])
            f = sign * F * f
            taus.append(nr.chamber_matrix(D) @ f)
            made.append(f)
        else:
            u = [data.draw(st.floats(-1.0, 1.0, allow_subnormal=False), label="tau") for _ in range(3)]
            taus.append(np.array([D * F * u[0], D * F * u[1], 4 * F * u[2]]))
            made.append(None)
    return np.asarray(taus), made


# (one compile per case: four segments give four independent problems per example;
# one segment checks the degenerate batch)
@pytest.mark.parametrize("n,actuation", [(4, "vacuum"), (4, "pressure"), (1, "vacuum")])
@settings(PROFILE, max_examples=3 * PROFILE.max_examples)
@given(data=st.data())
def test_allocation_is_optimal(n, actuation, data):
    robot = data.draw(H.robots(n_segments=st.just(n), actuation=st.just(actuation)), label="robot")
    tau, made = _wrenches(data, robot)
    f, feasible = pccjax.allocate(robot, tau)
    f, feasible = _np(f).reshape(n, 4), np.asarray(feasible)
    lo, hi = H.chamber_bounds(robot)
    for i in range(n):
        M = nr.chamber_matrix(float(robot.delta[i]))
        t = tau[i]
        fi = f[i]
        assert np.all(np.isfinite(fi)) and np.all(fi >= lo[i]) and np.all(fi <= hi[i])
        w_scale = float(np.max(np.abs(t))) + 1e-300
        f_scale = float(np.max(np.abs(fi))) + w_scale / float(robot.delta[i])
        # the closest producible wrench: BVLS (exact for a bounded linear least squares)
        x = lsq_linear(M, t, bounds=(lo[i], hi[i]), method="bvls", tol=1e-15).x
        r_lib, r_ref = np.linalg.norm(M @ fi - t), np.linalg.norm(M @ x - t)
        assert r_lib <= r_ref + 1e-10 * w_scale
        if made[i] is not None:  # producible by construction: the wrench equation
            # (to round-off where flagged producible; a wrench on the boundary of the
            # producible set may be flagged not producible by round-off, and the
            # closest-force branch solves 2x2 normal equations of condition ~1/Delta^2)
            D = float(robot.delta[i])
            tol = 1e-12 if feasible[i] else 1e-12 + 100 * H.EPS / D**2
            assert H.rel_err(M @ fi, t, floor=1e-300) <= tol
            assert fi @ fi <= made[i] @ made[i] * (1 + tol) + 1e-300  # no worse than f
            # the flag, unless the generating force is at a bound (then the wrench may
            # be on the boundary of the producible set, where round-off decides)
            gap = min(np.min(made[i] - lo[i]), np.min(hi[i] - made[i]))
            if gap > 1e-9 * np.max(np.abs(made[i])):
                assert feasible[i]
        elif r_ref > 1e-8 * w_scale:
            assert not feasible[i]
        elif feasible[i]:
            assert r_lib <= 1e-12 * w_scale
        # least norm among the forces of the wrench it produces (the projection of t,
        # unique): no worse than the generic QP solution (SLSQP from the BVLS point)
        w = M @ fi
        y = _qp_least_norm(M, w, lo[i], hi[i], x)
        # (the generic solver's point must itself be admissible for the comparison)
        assert np.linalg.norm(M @ y - w) <= 1e-9 * w_scale
        assert np.all(y >= lo[i] - 1e-9 * f_scale) and np.all(y <= hi[i] + 1e-9 * f_scale)
        assert fi @ fi <= y @ y + 1e-9 * f_scale**2


# ---------------------------------------------------------------------------------------
# Deterministic sweeps exactly on and next to theta = 0, pi, 2 pi
# ---------------------------------------------------------------------------------------


def _sweep_robot(n):
    """A non-uniform n-segment robot (fixed), gravity not along an axis."""
    rng = np.random.default_rng(100 + n)
    return pccjax.make_robot(
        n,
        rest_length=rng.uniform(0.2, 1.2, n),
        mass=rng.uniform(0.05, 0.8, n),
        bend_stiffness=rng.uniform(0.05, 0.5, n),
        axial_stiffness=rng.uniform(20.0, 200.0, n),
        gravity=(1.0, -2.0, -9.5),
        lower=(0.0, 0.0, -0.1),
    )


@pytest.mark.parametrize("chart", CHARTS)
@pytest.mark.parametrize("n", SEGMENT_PARAMS)
def test_special_configurations(n, chart):
    robot = _sweep_robot(n)
    qs = H.special_configurations(n, chart, rest_length=_np(robot.rest_length), seed=n)
    centers = np.asarray(H.SPECIAL_THETAS)
    thetas = H.np_from_curvature(qs)[:, 1::3] if chart == "curvature" else qs[:, 1::3]
    assert np.all(np.min(np.abs(thetas[..., None] - centers), axis=-1) <= max(H.SPECIAL_OFFSETS) + 1e-12)
    for q in qs:
        check_mass_matrix(robot, chart, q)
        check_gravity(robot, chart, q, finite_differences=False)
        check_kinematics(robot, chart, q)
        if chart == "paper":
            check_round_trip(q)
