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

import numpy as np
import pytest

from pccjax import cli

ROOT = Path(__file__).resolve().parents[1]


def _run_env(**extra):
    """The environment of the experiment and notebook processes: XLA's CPU backend at
    optimisation level 1, not the suite's 0 (tests/conftest.py). The tracking
    rollouts (13000 steps at the small size) run 6x faster at level 1 (about 0.3
    against 1.9 ms per step) for the same compile time; measured on `reproduce --size
    small` when its rollouts had 8000 steps: 119 s against 161 s. Both share the run's compilation cache (the same flags, so the notebooks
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
        assert case["paper"]["status"] == "no candidate passed"  # a measure-zero target (docs/feasibility.md §1)
        for mode in ("paper", "anchored"):
            assert case[mode]["n_checked"] <= m["budget"]["n_trials"]
        holdable = min(case["target_configuration_actuation_margin_Nm"]) >= 0
        if not holdable:  # e.g. every mass x10: no box can contain the straight pose
            assert case["grow"]["status"] == "anchor infeasible" and case["anchored"]["status"] != "found"
            continue
        best = case[case["best"]]
        assert best["status"] == "found", label
        lb, ub, q_t = best["lower"], best["upper"], case["target_configuration"]
        assert all(l <= q <= u for l, q, u in zip(lb, q_t, ub))  # contains the straight pose
        assert case["workspace_volume_m3"] > 0


# What each Fig. 7 scenario is expected to give at the small size the tests run:
# "certified" (a box found and certified) or "rejected" (a box reported although its
# certification found a violation: every candidate failed, feasible_scenario.solve).
# results/fig7_obstacles/metrics.json (full size): all three found (grow) and
# certified, min margins 2.0e-4, 2.3e-4 and 1.8e-2; the small size: the same (grow,
# certified, min margins 2.0e-4, 2.3e-4 and 1.8e-2, no candidate rejected).
FIG7_EXPECTED = {"fig7_a": "certified", "fig7_b": "certified", "fig7_c": "certified"}


def test_fig7_boxes_are_certified(reproduced):
    m = metrics(reproduced, "fig7_obstacles")
    assert set(m["scenarios"]) == set(FIG7_EXPECTED)
    for name, expected in FIG7_EXPECTED.items():
        s = m["scenarios"][name]
        assert s["status"] == "found" and s["lower"] is not None, (name, s["status"])  # a box where one is expected
        c = s["certification"]
        assert c["n_samples"] > 0 and c["n_points"] > 0, name
        lb, ub = np.asarray(s["lower"]), np.asarray(s["upper"])
        if expected == "certified":
            assert c["certified"], (name, c["min_margin"], c["violating_configuration"])
            assert c["all_feasible"] and c["contains_targets"] and all(c["targets_reached"]), name
            assert c["min_margin"] >= 0 and c["violating_configuration"] is None, name
        else:  # the documented rejection path: a violation found, at a configuration of the box
            assert not c["certified"] and c["min_margin"] < 0, name
            bad = np.asarray(c["violating_configuration"])
            assert bad.shape == lb.shape and np.all((lb <= bad) & (bad <= ub)), name
        # a candidate is rejected only for a violation its certification found; the
        # larger ones are certified first, so a rejected one is larger than the
        # reported box unless the reported one is the grown box repaired by cuts
        for r in s["rejected"]:
            assert r["min_margin"] < 0, (name, r)
            if s["method"] != "grow, repaired":
                assert r["objective"] >= s["objective"], (name, r)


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
        if s["lower"] is None:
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
        if mb["lower"] is not None and mb["certification"]["certified"]:
            d = mb["dense_clearance"]["min_body_m"]
            assert d is None or d >= 0, name  # the certified tube bound holds on a dense backbone
    assert m["claims"]["certified body-mode boxes: dense tube clearance >= 0"]
    m9 = cli.load_experiment("fig9_box").run(tmp_path / "fig9", size="small", body=True)
    assert m9["body_mode"]["radius_m"] == 0.2 and "grow" in m9["body_mode"]
    if m9["body_mode"]["status"] == "ok":
        assert m9["body_mode"]["min_clearance_m"] > 0


# Bounds on the quintic tracking of Figs. 8 and 9 at the small size, about 3x what
# each case measures (deterministic seed; the full size's in results/ in brackets):
# RMS tip error 5.9e-05 m (5.1e-05) and 8.2e-05 m (7.3e-05); largest tip error
# 2.1e-04 m (2.1e-04) and 1.8e-04 m (1.8e-04); no saturated step. The small size had
# 1 s moves before: Fig. 9 then saturated the chambers in 1323 of 8000 steps and
# tracked at 2.8 cm RMS (experiments/_tracking.py, SIZES).
TRACKING_BOUNDS_M = {"fig8_square": dict(rms=2e-4, max=6e-4), "fig9_box": dict(rms=2.5e-4, max=6e-4)}


@pytest.mark.parametrize("name", ["fig8_square", "fig9_box"])
def test_tracking_claims(reproduced, name):
    m = metrics(reproduced, name)
    assert m["status"] == "ok", m
    assert m["finite"]
    assert m["max_chamber_force_N"] <= 0.0  # vacuum: f <= 0 at every step
    assert m["saturated_steps"] == 0, m["saturated_steps"]
    bound = TRACKING_BOUNDS_M[name]
    assert m["rms_tip_error_m"] <= bound["rms"], m["rms_tip_error_m"]
    assert m["max_tip_error_m"] <= bound["max"], m["max_tip_error_m"]
    assert all(m["ik_reached"]), m["ik_tip_error_m"]  # the box reaches every target, so the IK does
    if name == "fig9_box":
        assert m["min_clearance_m"] > 0.0 and m["min_backbone_clearance_m"] > 0.0


# Fig. 10's largest chamber-force change per 1 ms step at the small size (full size in
# brackets): square linear 4.64 N (4.64), quintic 0.0061 N (0.0061); box linear 15.3 N
# (15.3), quintic 0.020 N (0.020): the linear interpolation's velocity jumps give
# spikes 750x the quintic profile's largest step. RMS tip error: square linear 3.9e-3 m,
# quintic 5.9e-5 m; box linear 3.6e-2 m, quintic 8.2e-5 m.
QUINTIC_MAX_FORCE_STEP_N = 0.06  # ~3x the largest measured (box, 0.020 N)
LINEAR_MIN_FORCE_SPIKE_N = 1.5  # ~1/3 of the smallest measured (square, 4.64 N)


def test_fig10_quintic_against_linear(reproduced):
    m = metrics(reproduced, "fig10_timeseries")
    assert m["status"] == "ok" and set(m["tasks"]) == {"square", "box"}
    for label, task in m["tasks"].items():
        lin, quin = task["linear"], task["quintic"]
        for profile in (lin, quin):
            assert profile["finite"] and profile["max_chamber_force_N"] <= 0.0, label
        assert quin["max_reference_acceleration"] > 0
        assert lin["max_force_change_per_step_N"] >= LINEAR_MIN_FORCE_SPIKE_N, (label, lin["max_force_change_per_step_N"])
        assert quin["max_force_change_per_step_N"] <= QUINTIC_MAX_FORCE_STEP_N, (label, quin["max_force_change_per_step_N"])
        assert quin["max_force_change_per_step_N"] < 0.01 * lin["max_force_change_per_step_N"], label
        assert task["quintic_removes_spikes"] is True, label
        # and the smooth reference is tracked better than the linear one
        assert quin["rms_tip_error_m"] < 0.1 * lin["rms_tip_error_m"], label
    # fig10 reuses the rollouts of figs. 8 and 9 (one run per task and profile)
    for label, name in (("square", "fig8_square"), ("box", "fig9_box")):
        assert m["tasks"][label]["quintic"]["rms_tip_error_m"] == metrics(reproduced, name)["rms_tip_error_m"]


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
    assert "lower" in _one_error_line(capsys)
    assert cli.main(["reproduce", "--only", "fig99"]) == 2
    assert "fig99" in _one_error_line(capsys)
    assert cli.main(["track", "--task", "circle"]) == 2  # argparse: usage + one error line


# ---------------------------------------------------------------------------------------
# Notebooks
# ---------------------------------------------------------------------------------------

NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.py"))

# The key outputs of each notebook: an expression evaluated in its kernel after its
# last cell, whose value (plain numbers, lists, strings) the tests check
NOTEBOOK_OUTPUTS = {
    "model_tour": "dict(q=q, J=J, B=B, G=G, T=T, V=V, grid=grid, margins=margins, f=f, feasible=feasible)",
    "feasible_set": "dict(straight=straight, straight_feasible=is_feasible(m), status=res.status, lower=box[0], "
                    "upper=box[1], certified=cert.certified, min_margin=cert.min_margin, n_samples=cert.n_samples, "
                    "contains_targets=cert.contains_targets, volume=voxel_volume(tips), n_tips=len(tips))",
    "tracking": "dict(status=res['status'], box=res['box'], metrics=res['metrics'], f_max=res['f'].max())",
    "identify": "dict(err={k: experiment.rel_errors(r.robot, true) for k, r in fits.items()}, "
                "converged={k: r.status.converged for k, r in fits.items()}, "
                "losses={k: [r.losses[0], r.losses[-1]] for k, r in fits.items()}, "
                "rms={k: np.sqrt(np.mean((x - heldout.q) ** 2)) for k, x in predictions.items()})",
}
_MARK = "PCCJAX_NOTEBOOK_OUTPUTS "
_DUMP = """import json as _json
import numpy as _np
def _plain(x):
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    return x if x is None or isinstance(x, str) else _np.asarray(x).tolist()
print(%r + _json.dumps(_plain(%s)))
"""


def execute(path: Path, size: str):
    """Runs a notebook; returns its key outputs (NOTEBOOK_OUTPUTS) as a dict."""
    jupytext = pytest.importorskip("jupytext")
    nbclient = pytest.importorskip("nbclient")
    nbformat = pytest.importorskip("nbformat")
    nb = jupytext.read(path)
    nb.cells.append(nbformat.v4.new_code_cell(_DUMP % (_MARK, NOTEBOOK_OUTPUTS[path.stem])))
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
    text = "".join(o.get("text", "") for o in nb.cells[-1].outputs if o.get("output_type") == "stream")
    line = next(x for x in text.splitlines() if x.startswith(_MARK))
    return json.loads(line[len(_MARK):])


def _check_model_tour(out, size, request):
    """Against the independent NumPy model (tests/numpy_reference.py)."""
    import numpy_reference as ref

    from pccjax import paper_robot

    r = paper_robot()
    L0, mass, g, delta = (np.asarray(x, float) for x in (r.rest_length, r.mass, r.gravity, r.delta))
    kb, ka = np.asarray(r.bend_stiffness, float), np.asarray(r.axial_stiffness, float)
    q = np.asarray(out["q"])[None]
    tip_k = lambda k: ref.forward_kinematics_curvature(k, L0)[:, -1, :3, 3]
    np.testing.assert_allclose(out["J"], ref.complex_step_jacobian(tip_k, np.zeros((1, 9)))[0], atol=1e-12)
    B = ref.mass_matrix(q, L0, mass, int(r.quad_order))[0]
    np.testing.assert_allclose(out["B"], B, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(out["G"], ref.gravity_vector(q, L0, mass, g)[0], rtol=1e-9, atol=1e-10)
    assert out["T"] == pytest.approx(0.5 * np.ones(9) @ B @ np.ones(9), rel=1e-10)
    assert out["V"] == pytest.approx(float(ref.potential_gravity(q, L0, mass, g)[0] + ref.elastic_energy(q, kb, ka)[0]),
                                     rel=1e-10)
    # the holdable-bend map: the cone margin of the reference's steady-state wrench
    grid = np.asarray(out["grid"])
    assert grid.shape == ((21 if size == "small" else 61) ** 2, 9)
    wrench = ref.steady_state_wrench_curvature(grid, L0, mass, kb, ka, g)
    np.testing.assert_allclose(out["margins"], ref.vacuum_margin(wrench, delta), rtol=1e-8, atol=1e-9)
    # the allocation holds q: f <= 0 produces the wrench of every segment
    f = np.asarray(out["f"]).reshape(3, 4)
    assert all(out["feasible"]) and np.all(f <= 0)
    w = ref.steady_state_wrench_curvature(q, L0, mass, kb, ka, g)[0]
    np.testing.assert_allclose(f @ ref.chamber_matrix(delta[0]).T, w, rtol=1e-9, atol=1e-9)


def _check_feasible_set(out, size, request):
    assert out["straight_feasible"] and out["status"] == "found", out["status"]
    lb, ub, straight = (np.asarray(out[k]) for k in ("lower", "upper", "straight"))
    assert np.all((lb <= straight) & (straight <= ub))  # the box contains the target configuration
    assert out["certified"] and out["min_margin"] >= 0 and out["contains_targets"], out
    assert out["n_samples"] >= (2**12 if size == "small" else 10**6)
    assert out["n_tips"] == (10_000 if size == "small" else 100_000) and out["volume"] > 0


def _check_tracking(out, size, request):
    """The notebook runs the experiments' code: at the small size its square task is
    the one of `reproduce --size small` (the fixture), to the last digits."""
    assert out["status"] == "ok" and out["f_max"] <= 0.0
    m = out["metrics"]
    assert all(m["ik_reached"]) and m["saturated_steps"] == 0 and m["max_chamber_force_N"] == out["f_max"]
    if size == "small":
        ref = metrics(request.getfixturevalue("reproduced"), "fig8_square")
        assert out["box"]["lower"] == pytest.approx(ref["box"]["lower"], rel=1e-9, abs=1e-12)
        assert out["box"]["upper"] == pytest.approx(ref["box"]["upper"], rel=1e-9, abs=1e-12)
        assert m["steps"] == ref["steps"]
        for k in ("rms_tip_error_m", "max_tip_error_m", "max_chamber_force_N", "min_chamber_force_N"):
            assert m[k] == pytest.approx(ref[k], rel=1e-6), k
    assert m["rms_tip_error_m"] <= TRACKING_BOUNDS_M["fig8_square"]["rms"]


# The identify notebook's fits (experiments/identify.py's data and settings): bounds on
# the largest |relative error| of the fitted parameters and on the held-out open-loop
# prediction RMS [rad, m]. Small (one segment, 2 s, 1 mm noise, equation error only):
# measured 2.1 % (axial damping) and 1.7e-3 (nominal model: 0.25), bounds ~2.5-3x.
# Full (two segments): not measured here (15 min); the rollout bound is the one the
# slow two-segment rollout tests of tests/test_identification.py assert (2 %), the
# equation error's is loose (the momentum form on two segments).
IDENTIFY_BOUNDS = {"small": {"equation error": dict(err=0.05, rms=5e-3)},
                   "full": {"equation error": dict(err=0.2, rms=None), "rollout": dict(err=0.02, rms=None)}}


def _check_identify(out, size, request):
    assert set(out["err"]) == set(IDENTIFY_BOUNDS[size])
    for label, bound in IDENTIFY_BOUNDS[size].items():
        worst = max(abs(e) for v in out["err"][label].values() for e in v)
        assert worst <= bound["err"], (label, worst, out["err"][label])
        assert out["converged"][label] and out["losses"][label][1] < 1e-2 * out["losses"][label][0], label
        assert out["rms"][label] < 0.02 * out["rms"]["nominal"], (label, out["rms"])
        if bound["rms"] is not None:
            assert out["rms"][label] <= bound["rms"], (label, out["rms"])


NOTEBOOK_CHECKS = {"model_tour": _check_model_tour, "feasible_set": _check_feasible_set,
                   "tracking": _check_tracking, "identify": _check_identify}


# the default tier runs one notebook at the small size (the feasibility walk-through,
# the cheapest, ~20 s); the other three, ~30 s each, run at the small size and every
# notebook at the full size in the slow tier
SMALL_DEFAULT = {"feasible_set"}


@pytest.mark.parametrize("path", [p if p.stem in SMALL_DEFAULT else pytest.param(p, marks=pytest.mark.slow)
                                  for p in NOTEBOOKS], ids=[p.stem for p in NOTEBOOKS])
def test_notebook_executes_small(path, request):
    NOTEBOOK_CHECKS[path.stem](execute(path, "small"), "small", request)


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_executes_full(path, request):
    NOTEBOOK_CHECKS[path.stem](execute(path, "full"), "full", request)


def test_paired_ipynb_exists():
    assert {p.stem for p in NOTEBOOKS} >= {"model_tour", "feasible_set", "tracking", "identify"}
    for path in NOTEBOOKS:
        assert path.with_suffix(".ipynb").is_file(), f"{path.name}: run `jupytext --sync {path}`"
