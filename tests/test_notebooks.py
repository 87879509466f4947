"""The notebooks execute without error (small size here; full size in the slow tier).
Each is kept as a jupytext .py file paired with its .ipynb; the test executes the .py
source (converted in memory), so a stale .ipynb cannot hide an error."""

import os
from pathlib import Path

import pytest

jupytext = pytest.importorskip("jupytext")
nbclient = pytest.importorskip("nbclient")

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.py"))
# feasible_set, tracking and identify run the code paths of the experiments and of
# pccjax.identification (tested directly); executing them in fresh kernels costs ~150 s of
# compilation, which the default tier's 10-minute budget does not have: slow tier
DEFAULT_TIER = ("model_tour",)


def execute(path: Path, size: str):
    nb = jupytext.read(path)
    env = {"PCCJAX_NOTEBOOK_SIZE": size, "XLA_FLAGS": os.environ.get("XLA_FLAGS", "")}
    old = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        nbclient.NotebookClient(nb, timeout=900, kernel_name="python3",
                                resources={"metadata": {"path": str(path.parent)}}).execute()
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


@pytest.mark.parametrize(
    "path",
    [pytest.param(p, marks=[] if p.stem in DEFAULT_TIER else [pytest.mark.slow]) for p in NOTEBOOKS],
    ids=[p.stem for p in NOTEBOOKS],
)
def test_notebook_executes_small(path):
    execute(path, "small")


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_executes_full(path):
    execute(path, "full")


def test_paired_ipynb_exists():
    for path in NOTEBOOKS:
        assert path.with_suffix(".ipynb").is_file(), f"{path.name}: run `jupytext --sync {path}`"
