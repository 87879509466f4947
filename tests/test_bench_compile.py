"""benchmarks/bench_compile.py's bookkeeping: aggregation of the children's rows, the
target verdicts ("not measured" where nothing ran, never a number), and a failing child
reported as failed (here: a tree without pccjax, so the import check refuses)."""

import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "benchmarks"))
import bench_compile as bc  # noqa: E402


def _row(entry, side, compile_s, run_s, n=3, yard=1.0, forward=None):
    r = dict(entry=entry, side=side, ok=True, compilations=n, compile_s=compile_s, trace_s=0.5, lower_s=0.25,
             first_call_s=compile_s + run_s, run_s=run_s, second_call_compilations=0,
             yardstick=dict(compile_s=yard))
    if forward is not None:
        r["forward"] = dict(run_s=forward)
    return r


def test_aggregate_keeps_the_shortest_repeat_and_every_count():
    rows = [_row("grow_box", "current", 4.0, 0.3, n=5), _row("grow_box", "current", 3.0, 0.2, n=6)]
    a = bc.aggregate(rows)[("grow_box", "current")]
    assert a["compile_s"] == 3.0 and a["run_s"] == 0.2 and a["compilations_all"] == [5, 6] and a["compilations"] == 6
    assert a["jit_s"] == 3.75 and a["compile_over_yard"] == 3.0


def test_targets_not_measured_without_runs():
    verdicts = {name: v for name, v, _ in bc.targets({})}
    assert set(verdicts.values()) == {"not measured"}


def test_targets_pass_and_fail_on_normalised_ratios():
    rows = [_row("grow_box", "baseline", 40.0, 1.0, n=28, yard=2.0), _row("grow_box", "current", 4.0, 1.0, n=8, yard=1.0),
            _row("certify_box", "baseline", 8.0, 1.0, yard=2.0), _row("certify_box", "current", 1.0, 1.2, yard=1.0),
            _row("grad_adjoint", "current", 20.0, 2.0, forward=1.0)]
    verdicts = {name: v for name, v, _ in bc.targets(bc.aggregate(rows))}
    # normalised: (4 + 1) / (20 + 4) = 0.21 <= 1/4 (raw 5 / 48)
    assert verdicts["grow_box + certify_box compile <= 1/4 of baseline"] == "PASS"
    assert verdicts["grow_box compilations <= 8"] == "PASS"
    assert verdicts["certify_box: run <= 1.05x baseline"] == "FAIL"
    assert verdicts["grad_adjoint: trace + lower + compile <= 15 s"] == "FAIL"
    assert verdicts["grad_adjoint: run <= 4x the forward"] == "PASS"
    assert verdicts["grad_adjoint: run <= 1.05x baseline"] == "not measured"
    assert verdicts["check_inclusion compile <= 1/2 of baseline"] == "not measured"


def test_a_failing_child_is_reported(tmp_path):
    r = bc.run_child("constrained_ik", "current", str(tmp_path), "quick", None, timeout=300)
    assert r["ok"] is False and "not from" in r["error"]
    agg = bc.aggregate([r])
    assert agg[("constrained_ik", "current")]["ok"] is False
