"""The paper's experiments end to end at the small size (through `pccjax reproduce`),
their physical claims, and the CLI's error paths.

The end-to-end run (about 6 minutes of compilation and simulation on 2 cores) is in the
slow tier: with it the default tier would exceed its 10-minute budget. The CLI's error
paths run in the default tier."""

import json
from pathlib import Path

import pytest

from pccjax import cli

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def reproduced(tmp_path_factory):
    out = tmp_path_factory.mktemp("results")
    assert cli.main(["reproduce", "--size", "small", "--out", str(out)]) == 0
    return out


def metrics(out, name):
    return json.loads((out / name / "metrics.json").read_text())


@pytest.mark.slow
def test_every_experiment_writes_metrics_and_figures(reproduced):
    summary = json.loads((reproduced / "summary.json").read_text())
    assert set(summary["experiments"]) == set(cli.EXPERIMENTS)
    for name in cli.EXPERIMENTS:
        m = metrics(reproduced, name)
        assert m["machine"]["x64"] is True
        for fig in m["figures"]:
            assert (reproduced / name / fig).stat().st_size > 10_000, (name, fig)
        assert not list((reproduced / name).glob(".*.tmp"))


@pytest.mark.slow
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


@pytest.mark.slow
def test_fig7_boxes_are_certified(reproduced):
    m = metrics(reproduced, "fig7_obstacles")
    for name, s in m["scenarios"].items():
        if s["status"] == "found":
            assert s["certification"]["n_samples"] > 0
            if s["certification"]["certified"]:
                assert s["certification"]["min_margin"] >= 0
            else:
                assert s["certification"]["violating_configuration"] is not None, name


@pytest.mark.slow
@pytest.mark.parametrize("name", ["fig8_square", "fig9_box"])
def test_tracking_claims(reproduced, name):
    m = metrics(reproduced, name)
    assert m["status"] == "ok", m
    assert m["finite"]
    assert m["max_chamber_force_N"] <= 0.0  # vacuum: f <= 0 at every step
    assert m["rms_tip_error_m"] <= 0.05
    if name == "fig9_box":
        assert m["min_clearance_m"] > 0.0 and m["min_backbone_clearance_m"] > 0.0


@pytest.mark.slow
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
