"""pccjax.batched equals jax.vmap, on one device and on two forced host devices."""

import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pccjax as p


def test_batched_equals_vmap_with_padding_and_chunks():
    robot = p.paper_robot()
    rng = np.random.default_rng(0)
    q = jnp.asarray(rng.uniform(robot.lower, robot.upper, (1001, 9)))
    f = lambda r, x: (p.tip_position(r, x), p.gravity_vector(r, x))
    got = p.batched(f, in_axes=(None, 0), chunk_size=64)(robot, q)
    want = jax.vmap(f, in_axes=(None, 0))(robot, q)
    for a, b in zip(got, want):
        assert a.shape == b.shape
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-13)


def test_batched_rejects_bad_arguments():
    with pytest.raises(ValueError, match="chunk_size"):
        p.batched(lambda x: x, chunk_size=0)
    f = p.batched(lambda x, y: x + y)
    with pytest.raises(ValueError, match="leading dimension"):
        f(jnp.zeros(3), jnp.zeros(4))


def test_two_host_devices_give_the_same_result():
    code = textwrap.dedent(
        """
        import jax, numpy as np
        jax.config.update("jax_enable_x64", True)
        import pccjax as p
        assert len(jax.devices()) == 2, jax.devices()
        robot = p.paper_robot()
        q = np.random.default_rng(0).uniform(robot.lower, robot.upper, (999, 9))
        out = p.batched(lambda r, x: p.mass_matrix(r, x), in_axes=(None, 0), chunk_size=128)(robot, q)
        np.save("OUT", np.asarray(out))
        """
    )
    out = os.path.join(os.environ.get("TMPDIR", "/tmp"), f"pccjax_two_dev_{os.getpid()}.npy")
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
    subprocess.run([sys.executable, "-c", code.replace("OUT", out)], check=True, env=env, timeout=300)
    two = np.load(out)
    os.unlink(out)
    robot = p.paper_robot()
    q = np.random.default_rng(0).uniform(robot.lower, robot.upper, (999, 9))
    one = jax.vmap(lambda x: p.mass_matrix(robot, x))(jnp.asarray(q))
    np.testing.assert_allclose(two, one, rtol=0, atol=1e-13)
