"""The box verifier (pccjax.verify_box) and the jaxpr enclosure under it: the enclosure
of the margins over a sub-box holds every sampled float margin of it (and the
independent NumPy reference's); boxes with a known violating configuration are never
PROVEN; a PROVEN box has no violation among dense reference samples; a counterexample
is violated in both the library and the reference; the derivative series of S, C, A
encloses mpmath's values. One robot and scenario (one compiled executable) in the
default tier; two segments, body clearance and the paper variant in the slow tier."""

import math

import jax
import jax.numpy as jnp
import mpmath
import numpy as np
import pytest

import numpy_feasible as nf
import pccjax as p
from pccjax._src.verification.enclose import enclose, sca_derivative_interval
from pccjax._src.verification.interval import Interval
from pccjax._src.verification.verify import margin_enclosures

ONE = p.make_robot(1, lower=(0.0, 0.0, -0.3), upper=(2 * math.pi, 2 * math.pi, 0.0))
SCEN = p.make_scenario(ONE, obstacles=[([0.3, -0.2, 0.0], [0.6, 0.2, 1.5])], spheres=[([0.0, 0.6, 0.6], 0.2)],
                       targets=[([-2.0, -2.0, -1.0], [2.0, 2.0, 2.0])])
OPTIONS = p.VerifyOptions(n_boxes=20_000)
BATCH = OPTIONS.batch_size


def _reference(robot, scenario, q, variant="curvature"):
    """numpy_feasible's margins of q (B, 3n): (actuation (B, n), clearance (B, ...))."""
    m = nf.margins(np.atleast_2d(q), rest_length=np.asarray(robot.rest_length), mass=np.asarray(robot.mass),
                   k_bend=np.asarray(robot.bend_stiffness), k_axial=np.asarray(robot.axial_stiffness),
                   delta=np.asarray(robot.delta), lower=np.asarray(scenario.lower), upper=np.asarray(scenario.upper),
                   obstacles=np.asarray(scenario.obstacles), targets=np.asarray(scenario.targets),
                   spheres=[(c, r) for c, r in zip(np.asarray(scenario.sphere_centers), np.asarray(scenario.sphere_radii))],
                   g=np.asarray(robot.gravity), variant=variant, force_bound=np.asarray(robot.force_bound),
                   singular_force=float(scenario.singular_force), clearance=scenario.clearance,
                   body_points=scenario.body_points, radius=np.asarray(robot.radius))
    return m


def _enclosures(robot, scenario, lo, hi, variant="curvature"):
    """margin_enclosures over k <= 2 BATCH boxes, padded to the verifier's shape (one
    executable with verify_box's)."""
    k = lo.shape[0]
    pad = 2 * BATCH - k
    lo, hi = (np.concatenate([x, np.repeat(x[:1], pad, 0)]) for x in (lo, hi))
    return [np.asarray(x)[:k] for x in margin_enclosures(robot, scenario, jax.device_put(lo), jax.device_put(hi), variant)]


def _float_margins(robot, scenario, qs, variant="curvature"):
    f = jax.jit(jax.vmap(lambda q: p.config_margins(robot, scenario, q, variant=variant)))
    m = f(jnp.asarray(qs))
    return np.concatenate([np.asarray(m.actuation), np.asarray(m.clearance).reshape(len(qs), -1)], axis=1), \
        np.asarray(m.target)


def _configurations(rng, k, m):
    """Centres near theta = 0, pi, 2 pi and random, in the paper chart (k, m)."""
    q = np.column_stack([rng.uniform(0, 2 * np.pi, k), rng.uniform(0.05, 2 * np.pi - 0.05, k), rng.uniform(-0.3, 0, k)])
    q[: k // 4, 1] = rng.uniform(0.0, 1e-6, k // 4)
    q[k // 4: k // 2, 1] = np.pi + rng.uniform(-1e-3, 1e-3, k // 2 - k // 4)
    return np.tile(q, (1, m // 3))


def test_the_enclosure_holds_every_sampled_margin():
    """Over 64 boxes of widths 1e-7 to 0.2 rad (centres near theta = 0, pi and random),
    the enclosure [lo, hi] of each margin holds the library's float margins at 40
    samples of the box and at its corners, to 1e-9 of the margin's scale (the floats'
    own round-off), and the centre's upper bound is at least the centre's margin."""
    rng = np.random.default_rng(0)
    c = _configurations(rng, 64, 3)
    w = 10.0 ** rng.uniform(-7, np.log10(0.2), (64, 1)) * np.array([[1.0, 1.0, 0.1]])
    lo, hi = np.clip(c - w, ONE.lower, ONE.upper), np.clip(c + w, ONE.lower, ONE.upper)
    box_lo, _, _ = _enclosures(ONE, SCEN, lo, hi)
    mid_lo, mid_t, mid_hi = _enclosures(ONE, SCEN, 0.5 * lo + 0.5 * hi, 0.5 * lo + 0.5 * hi)
    u = rng.random((64, 40, 3))
    samples = lo[:, None] + (hi - lo)[:, None] * u
    m, t = _float_margins(ONE, SCEN, samples.reshape(-1, 3))
    m = m.reshape(64, 40, -1)
    scale = 1e-9 * (1.0 + np.abs(m))
    assert np.all(m >= box_lo[:, None] - scale), np.min(m - box_lo[:, None])
    mc, tc = _float_margins(ONE, SCEN, 0.5 * lo + 0.5 * hi)
    assert np.all(mc <= mid_hi + 1e-9 * (1 + np.abs(mc))) and np.all(mc >= mid_lo - 1e-9 * (1 + np.abs(mc)))
    assert np.all(tc >= mid_t - 1e-9)
    # the point enclosures are tight where the float kernel is accurate (away from pi)
    away = np.abs(0.5 * (lo + hi)[:, 1] - np.pi) > 0.01
    assert np.all((mid_hi - mid_lo)[away] <= 1e-8 * (1 + np.abs(mc[away])))


def test_proven_boxes_have_no_reference_violation_and_counterexamples_are_violated():
    rng = np.random.default_rng(1)
    q = np.array([0.3, 1.0, -0.1])
    v = p.verify_box(ONE, SCEN, p.Box(q - [0.05, 0.05, 0.05], q + [0.05, 0.05, 0.05]), options=OPTIONS)
    assert v.status == p.Status.PROVEN and v.proven_fraction == pytest.approx(1.0) and v.counterexample is None
    assert v.targets_reached.all() and v.undecided.lower.shape == (0, 3) and v.n_proven <= v.n_boxes
    lb, ub = q - 0.05, q + 0.05
    samples = np.concatenate([lb + (ub - lb) * rng.random((4000, 3)), p.box_points((lb, ub))])
    ref = _reference(ONE, SCEN, samples)
    assert nf.is_feasible(ref).all()
    # a wider box reaches the elongation the vacuum chambers cannot hold (dL near 0)
    bad = p.verify_box(ONE, SCEN, (q - 0.08, q + 0.08), options=OPTIONS)
    assert bad.status == p.Status.VIOLATED and bad.counterexample is not None
    assert np.all(bad.counterexample >= q - 0.08) and np.all(bad.counterexample <= q + 0.08)
    m = p.config_margins(ONE, SCEN, jnp.asarray(bad.counterexample))
    assert not bool(p.is_feasible(m)) and not nf.is_feasible(_reference(ONE, SCEN, bad.counterexample)).any()
    assert 0 < bad.proven_fraction < 1


def test_boxes_around_violating_configurations_are_never_proven():
    """Random configurations the reference finds infeasible (clearance, actuation, the
    singular band near pi), each inside a small box: VIOLATED or UNDECIDED, never PROVEN."""
    rng = np.random.default_rng(2)
    q = _configurations(rng, 400, 3)
    infeasible = q[~nf.is_feasible(_reference(ONE, SCEN, q))][:6]
    assert len(infeasible) == 6
    for c in infeasible:
        w = np.array([0.01, 0.01, 0.002])
        v = p.verify_box(ONE, SCEN, (np.clip(c - w, ONE.lower, ONE.upper), np.clip(c + w, ONE.lower, ONE.upper)),
                         options=p.VerifyOptions(n_boxes=2 * BATCH))
        assert v.status != p.Status.PROVEN, (c, v.reason)


def test_static_checks_and_bad_input():
    q = np.array([0.3, 1.0, -0.1])
    out = p.verify_box(ONE, SCEN, (q - [0, 0, 0.5], q))
    assert out.status == p.Status.VIOLATED and "limits" in out.reason and out.n_boxes == 0
    with_qt = p.make_scenario(ONE, target_configurations=[0.3, 2.0, -0.1])
    out = p.verify_box(ONE, with_qt, (q - 0.01, q + 0.01))
    assert out.status == p.Status.VIOLATED and "target configuration" in out.reason
    with pytest.raises(ValueError, match="options.n_boxes"):
        p.verify_box(ONE, SCEN, (q, q), options=p.VerifyOptions(n_boxes=0))
    with pytest.raises(ValueError, match="options.variant"):
        p.verify_box(ONE, SCEN, (q, q), options=p.VerifyOptions(variant="exact"))
    with pytest.raises(ValueError, match="box: lower"):
        p.verify_box(ONE, SCEN, (q + 0.1, q))
    with pytest.raises(ValueError, match="NaN"):
        p.verify_box(ONE, SCEN, (q * np.nan, q))
    with pytest.raises(ValueError, match="scenario: limits have 9"):
        p.verify_box(ONE, p.make_scenario(p.paper_robot()), (q, q))


def test_select_joins_undecided_branches_and_unknown_primitives_raise():
    g = enclose(lambda x: jnp.where(x > 0, 1.0, -2.0), jnp.zeros(()))
    both = g(Interval(jnp.asarray(-1.0), jnp.asarray(1.0)))
    assert float(both.lo) == -2.0 and float(both.hi) == 1.0
    one = g(Interval(jnp.asarray(0.5), jnp.asarray(1.0)))
    assert float(one.lo) == 1.0 and float(one.hi) == 1.0
    with pytest.raises(NotImplementedError, match="'exp'"):
        enclose(jnp.exp, jnp.zeros(()))(Interval(jnp.asarray(0.0), jnp.asarray(1.0)))


def _f(k, d, u):
    t = mpmath.sqrt(u)
    base = {1: lambda t: mpmath.sin(t) / t, 2: lambda t: (1 - mpmath.cos(t)) / t**2,
            3: lambda t: (t - mpmath.sin(t)) / t**3}[k]
    return mpmath.diff(lambda v: base(mpmath.sqrt(v)), u, d)


@pytest.mark.parametrize("d", [1, 2])
def test_sca_derivative_enclosures_hold_mpmath_values(d):
    mpmath.mp.dps = 40
    rng = np.random.default_rng(3)
    u = np.concatenate([[1e-8, 0.5, 0.99, 1.01, np.pi**2, 4 * np.pi**2], rng.uniform(0.01, 44.0, 20)])
    w = u * 10.0 ** rng.uniform(-9, -2, u.size)
    for k in (1, 2, 3):
        enc = jax.jit(lambda lo, hi: sca_derivative_interval(Interval(lo, hi), k, d))(jnp.asarray(u - w), jnp.asarray(u + w))
        for i in range(u.size):
            for x in (u[i] - w[i], u[i], u[i] + w[i]):
                exact = float(_f(k, d, mpmath.mpf(float(x))))
                assert float(enc.lo[i]) <= exact <= float(enc.hi[i]), (k, d, x, exact, enc.lo[i], enc.hi[i])
            assert float(enc.hi[i] - enc.lo[i]) <= 1e-6 + 1e3 * w[i]  # loose only with the width


@pytest.mark.slow
@pytest.mark.parametrize("case", ["two_segments", "body", "paper_variant"])
def test_the_enclosure_holds_every_sampled_margin_other_models(case):
    robot = p.make_robot(2, lower=(0.0, 0.0, -0.3), upper=(2 * math.pi, 2 * math.pi, 0.0), radius=0.05,
                         force_bound=[50.0, math.inf])
    kw = dict(obstacles=[([0.3, -0.2, 0.0], [0.6, 0.2, 3.0])], spheres=[([0.0, 0.8, 1.0], 0.3)],
              targets=[([-3.0, -3.0, -1.0], [3.0, 3.0, 3.0])])
    variant = "paper" if case == "paper_variant" else "curvature"
    scenario = p.make_scenario(robot, clearance="body" if case == "body" else "points", **kw)
    if case == "body":  # the body's backbone points come from a lax.scan: no interval rule yet, a clear error
        with pytest.raises(NotImplementedError, match="'scan'"):
            p.verify_box(robot, scenario, (np.asarray(robot.lower), np.asarray(robot.lower) + 0.01))
        return
    rng = np.random.default_rng(4)
    c = _configurations(rng, 32, 6)
    w = 10.0 ** rng.uniform(-6, -1.5, (32, 1)) * np.tile([1.0, 1.0, 0.1], 2)
    lo, hi = np.clip(c - w, robot.lower, robot.upper), np.clip(c + w, robot.lower, robot.upper)
    box_lo, _, _ = _enclosures(robot, scenario, lo, hi, variant)
    samples = lo[:, None] + (hi - lo)[:, None] * rng.random((32, 30, 6))
    m, _ = _float_margins(robot, scenario, samples.reshape(-1, 6), variant)
    m = m.reshape(32, 30, -1)
    assert np.all(m >= box_lo[:, None] - 1e-9 * (1.0 + np.abs(m))), np.min(m - box_lo[:, None])
