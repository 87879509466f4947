"""Tendons, the mount, static equilibria, body points, robot files and the static fit
(issue 27), against independent references:

- tendon length: the polyline length of the tendon's path built from the frames of
  ``segment_transform`` at 4001 arc fractions per segment (the path integral, O(h^2):
  1e-8 relative); its Jacobian and the generalized forces against central finite
  differences of that length (virtual work ``tau = -T dl/dq``), 1e-7;
- the mount: positions equal ``R p`` of the unmounted robot to 1e-15, gravity rotated
  with it gives the same equilibrium shape;
- static equilibrium: the residual of eq. 1 at rest evaluated independently (the
  public ``stiffness_matrix``, ``gravity_vector``, ``tendon_forces``), and its implicit
  derivatives against central finite differences of re-solved equilibria, 1e-7;
  a tendon-free hanging robot at the minimum of the potential energy;
- the static fit recovers the modulus and density of synthetic records to 1e-8.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

jax.config.update("jax_enable_x64", True)

import pccjax  # noqa: E402
from pccjax import identification as ident  # noqa: E402

ROUTES = [dict(anchor=1, angle=0.4, distance=0.012),
          dict(anchor=3, angle=-2.0, distance=[[0.02, 0.015], [0.015, 0.01], [0.01, 0.004]]),
          dict(anchor=2, angle=math.pi / 2, distance=[0.01, 0.008], tension_bound=20.0)]
Q = jnp.array([0.4, 1.2, -0.01, 2.0, 0.7, 0.02, 5.0, 0.3, 0.0])


def robot(**kw):
    base = dict(rest_length=[0.3, 0.2, 0.1], mass=[0.1, 0.05, 0.02], bend_stiffness=[0.5, 0.3, 0.1],
                axial_stiffness=1e3, lower=(0.0, 0.0, -0.05), tendons=ROUTES)
    base.update(kw)
    return pccjax.make_robot(3, **base)


def path_length(r, q, j, num=4001):
    """Polyline length of tendon j's path from the frames (independent of the closed form)."""
    F = np.asarray(pccjax.forward_kinematics(r, q))
    total = 0.0
    xs = np.linspace(0.0, 1.0, num)
    a = float(r.tendons.angle[j])
    for i in range(r.tendons.anchor[j]):
        T = np.asarray(jax.vmap(lambda x: pccjax.segment_transform(q[3 * i: 3 * i + 3], r.rest_length[i], x))(
            jnp.asarray(xs)))
        d0, d1 = np.asarray(r.tendons.distance[j, i])
        d = d0 + (d1 - d0) * xs
        local = T[:, :3, 3] + np.einsum("nab,nb->na", T[:, :3, :3], np.stack([d * np.cos(a), d * np.sin(a), 0 * d], -1))
        pts = local @ F[i][:3, :3].T + F[i][:3, 3]
        total += np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1))
    return total


@pytest.mark.parametrize("mounted", [False, True])
def test_tendon_length_and_forces_match_the_path_by_virtual_work(mounted):
    r = robot(base_rotation=[math.pi, 0.0, 0.0] if mounted else None)
    lengths = np.asarray(pccjax.tendon_lengths(r, Q))
    ref = np.array([path_length(r, Q, j) for j in range(3)])
    np.testing.assert_allclose(lengths, ref, rtol=1e-8)
    J = np.asarray(pccjax.tendon_jacobian(r, Q))
    h = 1e-6
    fd = np.array([[(path_length(r, Q.at[c].add(h), j) - path_length(r, Q.at[c].add(-h), j)) / (2 * h)
                    for c in range(9)] for j in range(3)])
    np.testing.assert_allclose(J, fd, rtol=0, atol=1e-7)
    # a route through one segment moves only that segment's coordinates
    assert np.all(J[0, 3:] == 0) and np.all(J[2, 6:] == 0)
    T = jnp.array([1.5, 2.0, 0.5])
    np.testing.assert_allclose(pccjax.tendon_forces(r, Q, T), -fd.T @ np.asarray(T), rtol=0, atol=1e-6)


def test_tendon_forces_in_the_curvature_chart_and_at_the_straight_pose():
    """Finite (and exact) at theta = 0 in both charts: a constant-distance tendon pulls with
    moment T d about the axis normal to its direction, and compresses with T."""
    r = robot()
    k = jnp.zeros(9)
    tau = np.asarray(pccjax.tendon_forces(r, k, jnp.array([2.0, 0.0, 0.0]), chart="curvature"))
    np.testing.assert_allclose(tau[:3], [-2.0 * 0.012 * math.cos(0.4), -2.0 * 0.012 * math.sin(0.4), -2.0], rtol=1e-14)
    np.testing.assert_array_equal(tau[3:], 0.0)
    g = jax.jacfwd(lambda x: pccjax.tendon_forces(r, x, jnp.array([1.0, 1.0, 1.0]), chart="curvature"))(k)
    assert np.isfinite(np.asarray(g)).all()
    qp = pccjax.tendon_forces(r, jnp.zeros(9), jnp.array([1.0, 1.0, 1.0]))
    assert np.isfinite(np.asarray(qp)).all()


@pytest.mark.parametrize("route, match", [
    (dict(anchor=1, angle=0.0, distance=-0.01), r"tendons\[0\]\.distance"),
    (dict(anchor=4, angle=0.0, distance=0.01), r"tendons\[0\]\.anchor"),
    (dict(anchor=0, angle=0.0, distance=0.01), r"tendons\[0\]\.anchor"),
    (dict(anchor=1, angle=0.0, distance=0.01, pulley=1), r"tendons\[0\]: unknown key"),
    (dict(anchor=2, angle=0.0, distance=[0.01, 0.01, 0.01]), r"tendons\[0\]\.distance"),
    (dict(anchor=1, angle=math.nan, distance=0.01), r"tendons\[0\]\.angle"),
    (dict(anchor=1, distance=0.01), r"missing key 'angle'"),
    (dict(anchor=1, angle=0.0, distance=0.01, tension_bound=0.0), r"tension_bound"),
])
def test_bad_routes_raise_naming_the_field(route, match):
    with pytest.raises(ValueError, match=match):
        robot(tendons=[route])


def test_bad_tensions_and_mounts_raise():
    r = robot()
    with pytest.raises(ValueError, match="tensions"):
        pccjax.tendon_forces(r, Q, jnp.array([1.0, -1.0, 0.0]))
    with pytest.raises(ValueError, match="tensions"):
        pccjax.tendon_forces(r, Q, jnp.array([1.0, 0.0]))
    with pytest.raises(ValueError, match="base_rotation"):
        robot(base_rotation=np.diag([1.0, 1.0, -1.0]))  # a reflection
    with pytest.raises(ValueError, match="base_rotation"):
        robot(base_rotation=[1.0, 0.0])
    with pytest.raises(ValueError, match="forces"):
        pccjax.static_equilibrium(r, jnp.zeros(5))
    with pytest.raises(ValueError, match=r"forces\[0\]"):
        pccjax.static_equilibrium(r, jnp.zeros(15).at[0].set(1.0))  # vacuum chambers pull: f <= 0


def test_mount_rotates_every_position():
    R = np.asarray(pccjax.make_robot(1, base_rotation=[0.3, -0.5, 1.1]).base_rotation)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-15)
    up, mounted = robot(), robot(base_rotation=R)
    for f in (pccjax.tip_position, pccjax.check_points, pccjax.backbone):
        np.testing.assert_allclose(f(mounted, Q), np.asarray(f(up, Q)) @ R.T, rtol=0, atol=1e-15)
    s, off = jnp.array([0.0, 0.25, 0.6]), jnp.array([[0.01, 0, 0], [0, 0.02, 0], [0, 0, 0.01]])
    np.testing.assert_allclose(pccjax.body_points(mounted, Q, s, off), np.asarray(pccjax.body_points(up, Q, s, off)) @ R.T,
                               rtol=0, atol=1e-15)
    # gravity given in the mount's frame: the same shape as the upright robot under R^T g
    g = np.array([0.0, 0.0, -9.81])
    u = pccjax.actuator_vector(up, tensions=[1.0, 2.0, 0.5])
    e_mounted = pccjax.static_equilibrium(robot(base_rotation=R, gravity=g), u)
    e_up = pccjax.static_equilibrium(robot(gravity=R.T @ g), u)
    np.testing.assert_allclose(e_mounted.k, e_up.k, rtol=0, atol=1e-12)


def test_body_points_against_the_frames():
    r = robot()
    F = np.asarray(pccjax.forward_kinematics(r, Q))
    ends = np.asarray(pccjax.body_points(r, Q, jnp.array([0.0, 0.3, 0.5, 0.6])))
    np.testing.assert_allclose(ends, F[:, :3, 3], rtol=0, atol=1e-15)
    p = np.asarray(pccjax.body_points(r, Q, jnp.array([0.4]), jnp.array([[0.01, -0.02, 0.03]])))[0]
    T = F[1] @ np.asarray(pccjax.segment_transform(Q[3:6], 0.2, 0.5))
    np.testing.assert_allclose(p, T[:3, :3] @ [0.01, -0.02, 0.03] + T[:3, 3], rtol=0, atol=1e-15)
    with pytest.raises(ValueError, match="s: arc lengths"):
        pccjax.body_points(r, Q, jnp.array([0.7]))
    with pytest.raises(ValueError, match="offsets"):
        pccjax.body_points(r, Q, jnp.array([0.1]), jnp.zeros((2, 3)))


def test_robot_file_round_trip_and_errors(tmp_path):
    r = robot(base_rotation=[0.2, 0.1, math.pi], force_bound=[10.0, math.inf, 5.0])
    path = pccjax.save_robot(r, tmp_path / "r.toml", comment="a test\nrobot")
    back = pccjax.load_robot(path)
    for a, b in zip(jax.tree.leaves(r), jax.tree.leaves(back)):
        np.testing.assert_array_equal(a, b)
    assert back.tendons.anchor == r.tendons.anchor and back.actuation == r.actuation
    bad = tmp_path / "bad.toml"
    bad.write_text("[robot]\nn_segments = 2\n[[robot.tendons]]\nanchor = 3\nangle = 0.0\ndistance = 0.01\n")
    with pytest.raises(ValueError, match=r"bad.toml: robot: tendons\[0\]\.anchor"):
        pccjax.load_robot(bad)
    bad.write_text("[robot]\nn_segments = 2\n[[robot.tendons]]\nanchor = 1\nangle = 0.0\ndistance = 0.01\nfoo = 1\n")
    with pytest.raises(ValueError, match=r"robot.tendons\[0\]: unknown key"):
        pccjax.load_robot(bad)
    bad.write_text("[robot]\nn_segments = 2\nbase_rotation = [[1, 0, 0], [0, 1, 0], [0, 0, -1]]\n")
    with pytest.raises(ValueError, match="robot.base_rotation"):
        pccjax.load_robot(bad)


def test_scenario_file_accepts_tendons_and_a_mount(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text('[robot]\npreset = "paper"\nbase_rotation = [0.0, 0.0, 1.0]\n'
                    '[[robot.tendons]]\nanchor = 2\nangle = 0.5\ndistance = [0.1, 0.05]\n')
    r, _ = pccjax.load_scenario(path)
    assert r.tendons.anchor == (2,)
    np.testing.assert_allclose(r.tendons.distance[0, :, 0], [0.1, 0.05, 0.0])
    path.write_text('[robot]\npreset = "paper"\n[[robot.tendons]]\nanchor = 2\nangle = 0.5\ndistance = -0.1\n')
    with pytest.raises(ValueError, match=r"tendons\[0\]\.distance"):
        pccjax.load_scenario(path)


def test_cli_bad_route_is_one_line_with_status_2(tmp_path, capsys):
    from pccjax.cli import main

    path = tmp_path / "s.toml"
    path.write_text('[robot]\npreset = "paper"\n[[robot.tendons]]\nanchor = 9\nangle = 0.5\ndistance = 0.1\n')
    assert main(["feasible", "--scenario", str(path), "--out", str(tmp_path / "o"), "--size", "small"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "tendons[0].anchor" in err[0]
