"""Robot parameters (docs/conventions.md §2 and docs/robot.md §1): values, validation, pytree behaviour,
recompilation, and gradients with respect to parameters."""

import jax

jax.config.update("jax_enable_x64", True)

import dataclasses  # noqa: E402
import math  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import jax.numpy as jnp  # noqa: E402

import pccjax  # noqa: E402

TWO_PI = 2 * math.pi
TENDON_LEAVES = ("angle", "distance", "tension_bound")
DATA_FIELDS = (
    "rest_length",
    "mass",
    "bend_stiffness",
    "axial_stiffness",
    "bend_damping",
    "axial_damping",
    "delta",
    "force_bound",
    "radius",
    "gravity",
    "lower",
    "upper",
    "base_rotation",
)
ROBOT = pccjax.paper_robot()
Q = jnp.array([0.3, 0.8, -0.1, 2.0, 0.0, -0.2, 4.5, 1.7, -0.3])


# ---------------------------------------------------------------------------------------
# The paper's robot
# ---------------------------------------------------------------------------------------


def test_paper_robot_values():
    """docs/robot.md §1: three segments, L0 = 1 m, m = 0.4 kg, k_bend = 0.1 N m/rad,
    k_axial = 100 N/m, Delta = 0.2 m, vacuum, no damping, unbounded forces, gravity -z,
    limits phi, theta in [0, 2 pi], dL in [-0.5, 0]."""
    r = pccjax.paper_robot()
    assert r.n_segments == 3 and r.dtype == jnp.float64
    expect = {
        "rest_length": [1.0] * 3,
        "mass": [0.4] * 3,
        "bend_stiffness": [0.1] * 3,
        "axial_stiffness": [100.0] * 3,
        "bend_damping": [0.0] * 3,
        "axial_damping": [0.0] * 3,
        "delta": [0.2] * 3,
        "force_bound": [math.inf] * 3,
        "radius": [0.0] * 3,
        "gravity": [0.0, 0.0, -9.81],
        "lower": [0.0, 0.0, -0.5] * 3,
        "upper": [TWO_PI, TWO_PI, 0.0] * 3,
    }
    for name, value in expect.items():
        leaf = getattr(r, name)
        assert isinstance(leaf, jax.Array) and leaf.dtype == jnp.float64, name
        np.testing.assert_array_equal(leaf, value, err_msg=name)
    assert r.actuation == "vacuum"
    assert isinstance(r.quad_order, int) and r.quad_order >= 1


def test_paper_robot_scaled():
    """Fig. 6(b): masses x10; Fig. 6(c): half the rest length (the dL limit scales too,
    see the paper_robot docstring)."""
    heavy = pccjax.paper_robot(mass_scale=10)
    np.testing.assert_allclose(heavy.mass, 4.0, rtol=1e-15)
    np.testing.assert_array_equal(heavy.rest_length, ROBOT.rest_length)
    short = pccjax.paper_robot(length_scale=0.5)
    np.testing.assert_array_equal(short.rest_length, 0.5 * np.asarray(ROBOT.rest_length))
    np.testing.assert_array_equal(short.lower[2::3], -0.25)
    np.testing.assert_array_equal(short.mass, ROBOT.mass)
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match="mass_scale"):
            pccjax.paper_robot(mass_scale=bad)
        with pytest.raises(ValueError, match="length_scale"):
            pccjax.paper_robot(length_scale=bad)
    damped = pccjax.paper_robot(bend_damping=0.05)
    np.testing.assert_array_equal(damped.bend_damping, 0.05)


def test_make_robot_broadcasts_and_tiles():
    r = pccjax.make_robot(4, rest_length=[0.7, 1.3, 0.9, 1.6], mass=0.2)
    assert r.n_segments == 4
    np.testing.assert_array_equal(r.rest_length, [0.7, 1.3, 0.9, 1.6])
    np.testing.assert_array_equal(r.mass, [0.2] * 4)
    assert r.lower.shape == (12,) and r.upper.shape == (12,)
    np.testing.assert_array_equal(r.upper[1::3], TWO_PI)


# ---------------------------------------------------------------------------------------
# Validation: ValueError naming the field
# ---------------------------------------------------------------------------------------

BAD_MAKE_ROBOT = [
    ("mass", dict(mass=-0.1)),
    ("mass", dict(mass=[0.4, -0.4, 0.4])),
    ("rest_length", dict(rest_length=0.0)),
    ("rest_length", dict(rest_length=-1.0)),
    ("delta", dict(delta=0.0)),
    ("delta", dict(delta=-0.2)),
    ("force_bound", dict(force_bound=0.0)),
    ("radius", dict(radius=-0.01)),
    ("radius", dict(radius=math.inf)),
    ("radius", dict(radius=math.nan)),
    ("bend_stiffness", dict(bend_stiffness=-1.0)),
    ("axial_stiffness", dict(axial_stiffness=-1.0)),
    ("bend_damping", dict(bend_damping=-1.0)),
    ("axial_damping", dict(axial_damping=-1.0)),
    ("mass", dict(mass=[0.4, 0.4])),  # 2 values for 3 segments
    ("rest_length", dict(rest_length=[1.0, 1.0, 1.0, 1.0])),
    ("gravity", dict(gravity=(0.0, -9.81))),
    ("lower", dict(lower=np.zeros(8), upper=np.ones(9))),
    ("upper", dict(lower=np.zeros(9), upper=np.ones(10))),
    ("lower", dict(lower=(0.0, 0.0))),
    ("lower", dict(lower=(0.0, 1.0, -0.5), upper=(1.0, 0.5, 0.0))),  # lo > hi
    ("lower", dict(lower=(0.0, 0.0, -1.5))),  # the dL limit would allow L0 + dL <= 0
    ("actuation", dict(actuation="hydraulic")),
    ("quad_order", dict(quad_order=0)),
    ("quad_order", dict(quad_order=2.5)),
    ("n_segments", dict(n_segments=0)),
]


@pytest.mark.parametrize(
    "field,kwargs", BAD_MAKE_ROBOT, ids=[f"{f}-{i}" for i, (f, _) in enumerate(BAD_MAKE_ROBOT)]
)
def test_make_robot_rejects_bad_parameters(field, kwargs):
    kwargs = dict(kwargs)
    n = kwargs.pop("n_segments", 3)
    with pytest.raises(ValueError, match=field):
        pccjax.make_robot(n, **kwargs)


@pytest.mark.parametrize("field", DATA_FIELDS)
def test_nan_in_any_field_raises(field):
    value = np.array(getattr(ROBOT, field))
    value[-1] = math.nan
    with pytest.raises(ValueError, match=field):
        ROBOT.replace(**{field: value})
    with pytest.raises(ValueError, match=field):
        dataclasses.replace(ROBOT, **{field: value})


@pytest.mark.parametrize("field", DATA_FIELDS)
def test_wrong_shape_in_any_field_raises(field):
    value = np.asarray(getattr(ROBOT, field))
    if field == "rest_length":
        # a different segment count makes every other field the wrong shape; the
        # constructor reports one of them, by name
        with pytest.raises(ValueError, match="expected shape"):
            ROBOT.replace(rest_length=value[:2])
        with pytest.raises(ValueError, match="rest_length"):
            ROBOT.replace(rest_length=value.reshape(1, 3))
        return
    with pytest.raises(ValueError, match=field):
        ROBOT.replace(**{field: value[:-1]})
    with pytest.raises(ValueError, match=field):
        ROBOT.replace(**{field: np.concatenate([value, value[:1]])})


def test_replace_validates_like_the_constructor():
    with pytest.raises(ValueError, match="mass"):
        ROBOT.replace(mass=-ROBOT.mass)
    with pytest.raises(ValueError, match="mass"):
        dataclasses.replace(ROBOT, mass=-ROBOT.mass)
    with pytest.raises(ValueError, match="lower"):
        ROBOT.replace(lower=ROBOT.upper + 1.0)
    with pytest.raises(ValueError, match="actuation"):
        ROBOT.replace(actuation="foo")
    with pytest.raises(ValueError, match="quad_order"):
        ROBOT.replace(quad_order=0)
    with pytest.raises(ValueError, match="delta"):
        ROBOT.replace(delta=jnp.zeros(3))
    with pytest.raises(ValueError, match="force_bound"):
        ROBOT.replace(force_bound=-jnp.ones(3))
    ok = ROBOT.replace(mass=2 * ROBOT.mass, actuation="pressure")
    np.testing.assert_array_equal(ok.mass, 0.8)
    assert ok.actuation == "pressure" and ROBOT.actuation == "vacuum"  # frozen original
    with pytest.raises(dataclasses.FrozenInstanceError):
        ROBOT.mass = ROBOT.mass  # noqa: B010


# ---------------------------------------------------------------------------------------
# Pytree
# ---------------------------------------------------------------------------------------


def test_robot_is_a_pytree():
    leaves, treedef = jax.tree.flatten(ROBOT)
    assert len(leaves) == len(DATA_FIELDS) + len(TENDON_LEAVES)  # the (empty) tendons' leaves last
    assert all(isinstance(x, jax.Array) for x in leaves)
    for leaf, name in zip(leaves, DATA_FIELDS):
        np.testing.assert_array_equal(leaf, getattr(ROBOT, name))
    back = jax.tree.unflatten(treedef, leaves)
    assert isinstance(back, pccjax.Robot)
    assert back.actuation == ROBOT.actuation and back.quad_order == ROBOT.quad_order
    # unflatten does not validate: a "negative mass" tree (e.g. a cotangent) is fine
    neg = jax.tree.map(lambda x: -x, ROBOT)
    assert isinstance(neg, pccjax.Robot)
    np.testing.assert_array_equal(neg.mass, -np.asarray(ROBOT.mass))
    # keys name the fields
    paths = [jax.tree_util.keystr(p) for p, _ in jax.tree_util.tree_flatten_with_path(ROBOT)[0]]
    assert paths == [f".{name}" for name in DATA_FIELDS] + [f".tendons.{name}" for name in TENDON_LEAVES]
    # static metadata is part of the tree structure
    assert jax.tree.structure(ROBOT) != jax.tree.structure(ROBOT.replace(quad_order=7))
    assert jax.tree.structure(ROBOT) != jax.tree.structure(ROBOT.replace(actuation="pressure"))
    assert jax.tree.structure(ROBOT) == jax.tree.structure(ROBOT.replace(mass=ROBOT.mass * 3))


def test_vmap_over_a_batch_of_robots():
    """Stacked robots (leaves with a leading axis) vmap like any pytree."""
    robots = [ROBOT, ROBOT.replace(rest_length=ROBOT.rest_length * 0.6)]
    stacked = jax.tree.map(lambda *xs: jnp.stack(xs), *robots)
    tips = jax.vmap(lambda r: pccjax.tip_position(r, jnp.zeros(9)))(stacked)
    np.testing.assert_allclose(tips, [[0, 0, 3.0], [0, 0, 1.8]], atol=1e-15)


# ---------------------------------------------------------------------------------------
# Recompilation
# ---------------------------------------------------------------------------------------


def test_changing_a_parameter_value_does_not_retrace():
    traces = []

    @jax.jit
    def f(robot, q):
        traces.append(1)
        return pccjax.tip_position(robot, q) * robot.mass[0]

    a = f(ROBOT, Q)
    b = f(ROBOT.replace(mass=ROBOT.mass * 2), Q)
    c = f(ROBOT.replace(rest_length=ROBOT.rest_length * 0.6, gravity=-ROBOT.gravity), Q)
    assert len(traces) == 1
    np.testing.assert_allclose(b, 2 * a, rtol=1e-15)
    assert not np.allclose(c, a)
    # static metadata retraces
    f(ROBOT.replace(quad_order=ROBOT.quad_order + 2), Q)
    assert len(traces) == 2
    f(ROBOT.replace(actuation="pressure"), Q)
    assert len(traces) == 3
    f(ROBOT.replace(mass=ROBOT.mass * 5, actuation="pressure"), Q)
    assert len(traces) == 3


def test_constructing_inside_jit_is_allowed():
    """Robot(...) with traced values skips validation (values are not known)."""

    @jax.jit
    def f(scale):
        r = ROBOT.replace(rest_length=ROBOT.rest_length * scale)
        return pccjax.tip_position(r, jnp.zeros(9))

    np.testing.assert_allclose(f(2.0), [0.0, 0.0, 6.0], atol=1e-15)


# ---------------------------------------------------------------------------------------
# Gradients with respect to parameters
# ---------------------------------------------------------------------------------------


def test_grad_wrt_robot_is_a_robot():
    """jax.grad of sum(tip_position) wrt the robot: a Robot whose rest_length entry equals
    central FD (1e-8) and whose other (unused) entries are zero."""
    f = jax.jit(lambda r: jnp.sum(pccjax.tip_position(r, Q)))
    g = jax.jit(jax.grad(f))(ROBOT)
    assert isinstance(g, pccjax.Robot)
    assert g.actuation == ROBOT.actuation and g.quad_order == ROBOT.quad_order
    h = 1e-6
    fd = []
    for i in range(3):
        e = np.zeros(3)
        e[i] = h
        plus = ROBOT.replace(rest_length=ROBOT.rest_length + e)
        minus = ROBOT.replace(rest_length=ROBOT.rest_length - e)
        fd.append((f(plus) - f(minus)) / (2 * h))
    np.testing.assert_allclose(g.rest_length, fd, rtol=0, atol=1e-8)
    assert np.abs(g.rest_length).min() > 1e-3
    for name in DATA_FIELDS:
        if name not in ("rest_length", "base_rotation"):
            np.testing.assert_array_equal(getattr(g, name), 0.0, err_msg=name)
    # sum(R p) over the mount R (the identity here): d/dR_ab = p_b, the tip in the mount's frame
    p = np.asarray(pccjax.tip_position(ROBOT, Q))
    np.testing.assert_allclose(g.base_rotation, np.broadcast_to(p, (3, 3)), rtol=1e-14, atol=1e-15)
    # at q = 0 the tip height is sum(L0): the gradient of tip_z is exactly one per segment
    gz = jax.jit(jax.grad(lambda r: pccjax.tip_position(r, jnp.zeros(9))[2]))(ROBOT)
    np.testing.assert_allclose(gz.rest_length, 1.0, rtol=1e-15)
