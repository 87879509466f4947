"""Scenario pytree, make_scenario and load_scenario (TOML): values, defaults, errors."""

import glob
import math
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pccjax as p
from pccjax._src.feasibility.scenario import Scenario, make_scenario
from pccjax._src.feasibility.scenario_file import load_scenario

HERE = os.path.dirname(__file__)
EXAMPLES = sorted(glob.glob(os.path.join(HERE, "..", "experiments", "scenarios", "*.toml")))

ISSUE_EXAMPLE = """
[robot]
preset = "paper"
[limits]
lower = [0.0, 0.0, -0.5]
upper = [6.283185307179586, 6.283185307179586, 0.0]
[[obstacles]]
min = [0.5, -0.2, 0.0]
max = [0.9, 0.2, 2.0]
[[targets]]
min = [-1.0, -0.2, 1.5]
max = [-0.6, 0.2, 2.0]
[[target_configurations]]
q = [0.0, 0.0, -0.3, 0.0, 0.0, -0.3, 0.0, 0.0, -0.3]
"""


def _write(tmp_path, text, name="s.toml"):
    path = tmp_path / name
    path.write_text(text)
    return str(path)


def test_issue_example_loads_with_its_values(tmp_path):
    robot, sc = load_scenario(_write(tmp_path, ISSUE_EXAMPLE))
    ref = p.paper_robot()
    np.testing.assert_array_equal(robot.mass, ref.mass)
    np.testing.assert_array_equal(sc.obstacles, [[[0.5, -0.2, 0.0], [0.9, 0.2, 2.0]]])
    np.testing.assert_array_equal(sc.targets, [[[-1.0, -0.2, 1.5], [-0.6, 0.2, 2.0]]])
    np.testing.assert_array_equal(sc.target_configurations, [[0, 0, -0.3] * 3])
    np.testing.assert_array_equal(sc.lower, [0.0, 0.0, -0.5] * 3)
    np.testing.assert_array_equal(sc.upper, [2 * math.pi, 2 * math.pi, 0.0] * 3)
    assert (sc.n_obstacles, sc.n_spheres, sc.n_targets, sc.n_target_configurations) == (1, 0, 1, 1)
    assert sc.sphere_centers.shape == (0, 3) and sc.sphere_radii.shape == (0,)


def test_defaults_presets_and_full_limits(tmp_path):
    robot, sc = load_scenario(_write(tmp_path, ""))  # everything optional
    np.testing.assert_array_equal(sc.lower, p.paper_robot().lower)
    assert sc.obstacles.shape == (0, 2, 3) and sc.targets.shape == (0, 2, 3)
    assert sc.target_configurations.shape == (0, 9)
    text = """
    [robot]
    preset = "paper"
    mass_scale = 10
    length_scale = 0.5
    [limits]
    lower = [0, 0, -0.1, 0, 0, -0.2, 0, 0, -0.25]
    [[spheres]]
    centre = [1.0, 2.0, 3.0]
    radius = 0.5
    """
    robot, sc = load_scenario(_write(tmp_path, text))
    np.testing.assert_allclose(robot.mass, [4.0] * 3, rtol=1e-15)
    np.testing.assert_allclose(robot.rest_length, [0.5] * 3, rtol=1e-15)
    np.testing.assert_array_equal(sc.lower, [0, 0, -0.1, 0, 0, -0.2, 0, 0, -0.25])
    np.testing.assert_array_equal(sc.upper, robot.upper)  # upper from the robot
    np.testing.assert_array_equal(sc.sphere_centers, [[1.0, 2.0, 3.0]])
    np.testing.assert_array_equal(sc.sphere_radii, [0.5])


@pytest.mark.parametrize("path", EXAMPLES, ids=os.path.basename)
def test_example_files_load(path):
    robot, sc = load_scenario(path)
    assert isinstance(sc, Scenario) and sc.lower.shape == (3 * robot.n_segments,)


def test_examples_exist():
    assert len(EXAMPLES) >= 3


@pytest.mark.parametrize(
    "text, match",
    [
        ("[robot\npreset = 1", "malformed TOML"),
        ("color = 1", r"\(top level\): unknown key"),
        ("[robot]\npreset = 'tiny'", "robot.preset: unknown preset"),
        ("[robot]\nmass_scale = -1.0", "robot.mass_scale: must be a finite number > 0"),
        ("[robot]\nwheels = 3", "robot: unknown key"),
        ("[limits]\nlower = [0.0, 0.0]", "limits.lower: expected 3 or 9 numbers, got 2"),
        ("[limits]\nlower = [0.0, nan, -0.5]", r"limits.lower\[1\]: is NaN"),
        ("[limits]\nlower = [0.0, 0.0, 0.5]", r"lower\[2\] = 0.5 is above upper\[2\] = 0.0"),
        ("[[obstacles]]\nmin = [1, 0, 0]\nmax = [0, 1, 1]", r"obstacles\[0\].min: min\[0\] = 1.0 > max\[0\] = 0.0"),
        ("[[obstacles]]\nmin = [0, 0, 0]", r"obstacles\[0\]: missing key 'max'"),
        ("[[obstacles]]\nmin = [0, 0, 0]\nmax = [1, 1, 1]\nside = 2", r"obstacles\[0\]: unknown key"),
        ("[[targets]]\nmin = [0, 0]\nmax = [1, 1, 1]", r"targets\[0\].min: expected 3 numbers, got 2"),
        ("[[targets]]\nmin = [0, 0, 'a']\nmax = [1, 1, 1]", r"targets\[0\].min\[2\]: expected a number"),
        ("[[spheres]]\ncenter = [0, 0, 0]\nradius = -1.0", r"spheres\[0\]: center must be finite and radius"),
        ("[[spheres]]\ncenter = [0, 0, 0]", r"spheres\[0\]: missing key 'radius'"),
        ("[[target_configurations]]\nq = [0.0, 0.0, 0.0]", r"target_configurations\[0\].q: expected 9 numbers"),
        ("[[target_configurations]]\nq = [0, 0, 0.3, 0, 0, 0, 0, 0, 0]", "target_configurations: configuration 0 has q"),
        ("obstacles = 3", "obstacles: expected an array of tables"),
    ],
)
def test_bad_files_name_file_key_and_reason(tmp_path, text, match):
    path = _write(tmp_path, text)
    with pytest.raises(ValueError, match=match) as err:
        load_scenario(path)
    assert str(err.value).startswith(path + ": ")


def test_missing_file(tmp_path):
    path = str(tmp_path / "nope.toml")
    with pytest.raises(ValueError, match="nope.toml: file not found"):
        load_scenario(path)


def test_make_scenario_broadcast_and_validation():
    robot = p.make_robot(2)
    sc = make_scenario(
        robot,
        obstacles=[([0, 0, 0], [1, 1, 1])],
        spheres=[((0, 0, 3), 0.25), ((1, 1, 1), 0.0)],
        target_configurations=[0.1, 0.1, -0.1] * 2,
        lower=[0.0, 0.0, -0.4],
    )
    np.testing.assert_array_equal(sc.lower, [0.0, 0.0, -0.4] * 2)
    np.testing.assert_array_equal(sc.upper, robot.upper)
    assert sc.target_configurations.shape == (1, 6)
    assert sc.sphere_centers.shape == (2, 3)
    with pytest.raises(ValueError, match="obstacles: expected shape"):
        make_scenario(robot, obstacles=[[0, 0, 0], [1, 1, 1]])
    with pytest.raises(ValueError, match="targets: box 0 has min"):
        make_scenario(robot, targets=[([0, 2, 0], [1, 1, 1])])
    with pytest.raises(ValueError, match="lower: expected 3 per-segment values"):
        make_scenario(robot, lower=[0.0] * 4)
    with pytest.raises(ValueError, match="obstacles: contains NaN"):
        make_scenario(robot, obstacles=[([0, np.nan, 0], [1, 1, 1])])
    with pytest.raises(ValueError, match="sphere_radii: must be >= 0"):
        make_scenario(robot, spheres=[((0, 0, 0), -0.1)])
    with pytest.raises(ValueError, match=r"target_configurations: expected shape \(k, 6\)"):
        make_scenario(robot, target_configurations=np.zeros((2, 9)))


def test_is_a_pytree_and_changing_values_does_not_recompile():
    robot = p.make_robot(1)
    sc = make_scenario(robot, obstacles=[([0, 0, 0], [1, 1, 1])], targets=[([0, 0, 0], [1, 1, 2])])
    leaves, treedef = jax.tree.flatten(sc)
    assert len(leaves) == 8  # 7 arrays and the singular band's force
    back = jax.tree.unflatten(treedef, leaves)
    np.testing.assert_array_equal(back.obstacles, sc.obstacles)
    assert (back.clearance, back.body_points) == (sc.clearance, sc.body_points)
    traces = []

    @jax.jit
    def f(s):
        traces.append(1)
        return jnp.sum(s.obstacles) + jnp.sum(s.targets)

    assert float(f(sc)) == 7.0  # 3 + 4
    sc2 = sc.replace(obstacles=np.array([[[0, 0, 0], [2, 2, 2]]]))
    assert float(f(sc2)) == 10.0  # 6 + 4
    assert len(traces) == 1
    assert float(f(sc.replace(singular_force=50.0))) == 7.0 and len(traces) == 1  # a leaf: no retrace
    assert float(f(sc.replace(clearance="body"))) == 7.0 and len(traces) == 2  # static: retraced
    assert sc.astype(jnp.float32).obstacles.dtype == jnp.float32
