"""The host-threaded evaluators give the same results for any thread count."""

import jax
import numpy as np
import pytest

import pccjax as p
from pccjax._src.common.batching import host_threads

ROBOT = p.paper_robot()
SCEN = p.make_scenario(ROBOT, obstacles=[([0.5, -0.2, 0.0], [0.9, 0.2, 2.0])], spheres=[([-0.8, -0.6, 1.5], 0.3)],
                       targets=[([-3.0, -3.0, 0.0], [3.0, 3.0, 1.5])])
BOX = p.Box(np.array([0.0, 0.0, -0.45] * 3), np.array([6.28, 0.4, -0.2] * 3))


def test_check_inclusion_is_independent_of_the_thread_count(monkeypatch):
    n = 2 * 8192 + 5  # parts of unequal use: the last thread's part is padded
    out = {}
    for t in ("1", "3"):
        monkeypatch.setenv("PCCJAX_THREADS", t)
        out[t] = p.check_inclusion(jax.random.key(4), ROBOT, SCEN, BOX, n_check=n)
    for a, b in zip(out["1"], out["3"]):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert not bool(out["1"].included) and bool(out["1"].reached.all())


def test_thread_count_setting(monkeypatch):
    monkeypatch.setenv("PCCJAX_THREADS", "3")
    assert host_threads() == 3
    for bad in ("0", "two"):
        monkeypatch.setenv("PCCJAX_THREADS", bad)
        with pytest.raises(ValueError, match="PCCJAX_THREADS"):
            host_threads()
    monkeypatch.delenv("PCCJAX_THREADS")
    assert host_threads() >= 1


@pytest.mark.slow  # 16 s (tier time)
def test_certify_box_is_independent_of_the_thread_count(monkeypatch):
    out = {}
    for t in ("1", "2"):
        monkeypatch.setenv("PCCJAX_THREADS", t)
        out[t] = p.certify_box(
            jax.random.key(5),
            ROBOT,
            SCEN,
            BOX,
            options=p.CertifyOptions(n_samples=3 * 2**12, block_size=2**12, n_starts=2, n_pgd_steps=5, corners=False),
        )
    for a, b in zip(out["1"], out["2"]):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
