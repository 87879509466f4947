"""End to end: the paper's experiments at the small size (through `pccjax reproduce`) and
their physical claims, the CLI's error paths, and the notebooks.

All in one file so that one xdist worker runs them in this order: the notebooks
(small size here; full size in the slow tier) then load from the run's compilation
cache (tests/conftest.py) what the experiments compiled (e.g. the tracking rollout).
Each notebook is kept as a jupytext .py file paired with its .ipynb; the test executes
the .py source (converted in memory), so a stale .ipynb cannot hide an error."""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from pccjax import cli

ROOT = Path(__file__).resolve().parents[1]


def _run_env(**extra):
    """The environment of the experiment and notebook processes: XLA's CPU backend at
    optimisation level 1, not the suite's 0 (tests/conftest.py). The 8000-step
    tracking rollouts run 6x faster at level 1 (about 0.3 against 1.9 ms per step)
    for the same compile time; measured on `reproduce --size small`: 119 s against
    161 s. Both share the run's compilation cache (the same flags, so the notebooks
    load what the experiments compiled)."""
    flags = re.sub(r"--xla_backend_optimization_level=\d+", "", os.environ.get("XLA_FLAGS", ""))
    return {**os.environ, "XLA_FLAGS": (flags + " --xla_backend_optimization_level=1").strip(), **extra}


@pytest.fixture(scope="module")
def reproduced(tmp_path_factory):
    out = tmp_path_factory.mktemp("results")
    # the command line itself, in its own process (see _run_env)
    r = subprocess.run([sys.executable, "-m", "pccjax.cli", "reproduce", "--size", "small", "--out", str(out)],
                       cwd=ROOT, env=_run_env(), capture_output=True, text=True, timeout=1800)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return out


def metrics(out, name):
    return json.loads((out / name / "metrics.json").read_text())


def test_every_experiment_writes_metrics_and_figures(reproduced):
    summary = json.loads((reproduced / "summary.json").read_text())
    assert set(summary["experiments"]) == set(cli.EXPERIMENTS)
    for name in cli.EXPERIMENTS:
        m = metrics(reproduced, name)
        assert m["machine"]["x64"] is True
        for fig in m["figures"]:
            assert (reproduced / name / fig).stat().st_size > 10_000, (name, fig)
        assert not list((reproduced / name).glob(".*.tmp"))


def test_fig6_boxes_and_workspaces(reproduced):
    m = metrics(reproduced, "fig6_workspace")
    for label, case in m["cases"].items():
        assert case["paper"]["status"] == "no candidate passed"  # a measure-zero target (design.md 8)
        for mode in ("paper", "anchored"):
            assert case[mode]["n_checked"] <= m["budget"]["n_trials"]
        holdable = min(case["target_configuration_actuation_margin_Nm"]) >= 0
        if not holdable:  # e.g. every mass x10: no box can contain the straight pose
            assert case["grow"]["status"] == "anchor infeasible" and case["anchored"]["status"] != "found"
            continue
        best = case[case["best"]]
        assert best["status"] == "found", label
        lb, ub, q_t = best["q_lb"], best["q_ub"], case["target_configuration"]
        assert all(l <= q <= u for l, q, u in zip(lb, q_t, ub))  # contains the straight pose
        assert case["workspace_volume_m3"] > 0


def test_fig7_boxes_are_certified(reproduced):
    m = metrics(reproduced, "fig7_obstacles")
    for name, s in m["scenarios"].items():
        if s["status"] == "found":
            assert s["certification"]["n_samples"] > 0
            if s["certification"]["certified"]:
                assert s["certification"]["min_margin"] >= 0
            else:
                assert s["certification"]["violating_configuration"] is not None, name
            # a box is rejected only for a violation found by its certification, and
            # then the reported one is certified or the largest (every candidate failed)
            for r in s["rejected"]:
                assert r["min_margin"] < 0, name
                assert s["certification"]["certified"] or s["objective"] >= r["objective"], name


def test_fig6_reports_forces_and_the_finite_bound_claim(reproduced):
    m = metrics(reproduced, "fig6_workspace")
    for label, case in m["cases"].items():
        for mode in ("paper", "anchored", "grow"):
            box = case[mode]
            assert (box["max_force_N"] is not None) == (box["status"] == "found"), (label, mode)
        assert len(case["target_configuration_max_force_N"]) == 3
        at = case["at_force_bound"]
        assert at["force_bound_N"] == 30.0
        if at["box"]["certified"]:
            assert at["box"]["max_force_N"] <= 30.0 and at["box"]["certification"]["max_force_N"] <= 30.0
    claim = m["claims"]["paper: x10 mass reaches a much smaller area"]["at_force_bound"]
    assert claim["force_bound_N"] == 30.0
    assert claim["holds"] == (claim["mass_x10_volume_m3"] < 0.5 * claim["nominal_volume_m3"])


def test_force_budget(reproduced):
    m = metrics(reproduced, "force_budget")
    labels = m["bound_labels"]
    bounds = [float("inf") if b is None else b for b in m["bounds_N"]]
    assert labels[-1] == "unbounded" and bounds == sorted(bounds)
    for label, r in m["robots"].items():
        fractions = [r["bounds"][b]["feasible_fraction"] for b in labels]
        assert all(a <= b for a, b in zip(fractions, fractions[1:])), (label, fractions)  # shrinks with the bound
        for b, f in zip(labels, bounds):
            e = r["bounds"][b]
            # feasible at a bound below the band = feasible unbounded and needing at most the bound
            assert e["n_disagree_with_max_force"] == 0, (label, b)
            assert e["feasible_fraction_from_max_force"] == e["feasible_fraction"]
            box = e["box"]
            if box["status"] == "found" and box["certified"]:
                assert box["max_force_N"] <= f and box["certification"]["max_force_N"] <= f, (label, b)
                assert box["certification"]["min_margin"] >= 0 and box["workspace_volume_m3"] > 0
            if e["n_feasible"] == 0:
                assert box["status"] != "found" and box["workspace_volume_m3"] == 0.0
    nom, heavy = m["robots"]["nominal"], m["robots"]["mass_x10"]
    # the heavy robot needs more force, and cannot hold its straight pose at any bound
    assert heavy["max_force_of_feasible_N"]["q50"] > nom["max_force_of_feasible_N"]["q50"]
    assert all(e["box"]["grow_status"] != "found" for e in heavy["bounds"].values())
    assert nom["bounds"]["unbounded"]["box"]["certified"]  # contains the straight pose
    assert nom["bounds"]["unbounded"]["box"]["method"] == "grow"
    # 3 N cannot hold the nominal straight pose (its segments need 5-7 N)
    assert min(nom["target_configuration_max_force_N"]) > 3.0
    assert nom["bounds"]["3 N"]["box"]["grow_status"] != "found"


def test_fig7_dense_clearance_of_the_boxes(reproduced):
    m = metrics(reproduced, "fig7_obstacles")
    for name, s in m["scenarios"].items():
        d = s["dense_clearance"]
        if s["q_lb"] is None:
            assert d is None
            continue
        assert d["points_per_segment"] == 200 and d["radius_m"] == 0.2
        if d["min_centreline_m"] is not None:  # obstacles: the tube is the line minus its radius
            assert d["min_body_m"] == pytest.approx(d["min_centreline_m"] - 0.2)
    tube = m["claims"]["points-mode boxes that let the tube into an obstacle"]
    assert set(tube) <= {"fig7_b", "fig7_c"}  # fig7_a has no obstacle


@pytest.mark.slow
def test_body_clearance_runs_small(tmp_path):
    """Figs. 7 and 9 with their body clearance runs (made by default at the full size
    only: they compile the body-mode kernels) at the small size."""
    m = cli.load_experiment("fig7_obstacles").run(tmp_path / "fig7", size="small", body=True)
    body = m["body_mode"]
    assert body["radius_m"] == 0.2 and set(body["scenarios"]) == set(m["scenarios"])
    for name, mb in body["scenarios"].items():
        assert (tmp_path / "fig7" / f"{name}_body.png").stat().st_size > 10_000
        if mb["q_lb"] is not None and mb["certification"]["certified"]:
            d = mb["dense_clearance"]["min_body_m"]
            assert d is None or d >= 0, name  # the certified tube bound holds on a dense backbone
    assert m["claims"]["certified body-mode boxes: dense tube clearance >= 0"]
    m9 = cli.load_experiment("fig9_box").run(tmp_path / "fig9", size="small", body=True)
    assert m9["body_mode"]["radius_m"] == 0.2 and "grow" in m9["body_mode"]
    if m9["body_mode"]["status"] == "ok":
        assert m9["body_mode"]["min_clearance_m"] > 0


@pytest.mark.parametrize("name", ["fig8_square", "fig9_box"])
def test_tracking_claims(reproduced, name):
    m = metrics(reproduced, name)
    assert m["status"] == "ok", m
    assert m["finite"]
    assert m["max_chamber_force_N"] <= 0.0  # vacuum: f <= 0 at every step
    assert m["rms_tip_error_m"] <= 0.05
    if name == "fig9_box":
        assert m["min_clearance_m"] > 0.0 and m["min_backbone_clearance_m"] > 0.0
    if name == "fig8_square":  # the box reaches the four corners (target boxes), so the IK does
        assert all(m["ik_reached"]), m["ik_tip_error_m"]


def test_fig10_quintic_against_linear(reproduced):
    m = metrics(reproduced, "fig10_timeseries")
    for task in m["tasks"].values():
        for profile in ("linear", "quintic"):
            assert task[profile]["max_chamber_force_N"] <= 0.0
        assert task["quintic"]["max_reference_acceleration"] > 0


def _one_error_line(capsys):
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


def test_cli_error_paths(tmp_path, capsys):
    assert cli.main(["feasible", "--scenario", str(tmp_path / "missing.toml"), "--out", str(tmp_path)]) == 2
    assert "missing.toml" in _one_error_line(capsys)
    bad = tmp_path / "bad.toml"
    bad.write_text("[robot\npreset = 'paper'\n")
    assert cli.main(["feasible", "--scenario", str(bad), "--out", str(tmp_path)]) == 2
    assert "bad.toml" in _one_error_line(capsys)
    inconsistent = tmp_path / "inconsistent.toml"
    inconsistent.write_text("[limits]\nlower = [0.0, 1.0, -0.5]\nupper = [6.0, 0.5, 0.0]\n")
    assert cli.main(["feasible", "--scenario", str(inconsistent), "--out", str(tmp_path)]) == 2
    assert "inconsistent.toml" in _one_error_line(capsys)
    box = tmp_path / "box.json"
    box.write_text("{}")
    good = ROOT / "experiments" / "scenarios" / "fig7_a.toml"
    assert cli.main(["certify", "--scenario", str(good), "--box", str(box), "--out", str(tmp_path)]) == 2
    assert "q_lb" in _one_error_line(capsys)
    assert cli.main(["reproduce", "--only", "fig99"]) == 2
    assert "fig99" in _one_error_line(capsys)
    assert cli.main(["track", "--task", "circle"]) == 2  # argparse: usage + one error line


# ---------------------------------------------------------------------------------------
# Notebooks
# ---------------------------------------------------------------------------------------

NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.py"))


def execute(path: Path, size: str):
    jupytext = pytest.importorskip("jupytext")
    nbclient = pytest.importorskip("nbclient")
    nb = jupytext.read(path)
    env = {"PCCJAX_NOTEBOOK_SIZE": size, "XLA_FLAGS": _run_env()["XLA_FLAGS"]}
    old = {k: os.environ.get(k) for k in env}
    os.environ.update(env)  # the kernel inherits them (and the compilation cache)
    try:
        nbclient.NotebookClient(nb, timeout=900, kernel_name="python3",
                                resources={"metadata": {"path": str(path.parent)}}).execute()
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_executes_small(path):
    execute(path, "small")


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_executes_full(path):
    execute(path, "full")


def test_paired_ipynb_exists():
    assert {p.stem for p in NOTEBOOKS} >= {"model_tour", "feasible_set", "tracking", "identify"}
    for path in NOTEBOOKS:
        assert path.with_suffix(".ipynb").is_file(), f"{path.name}: run `jupytext --sync {path}`"
