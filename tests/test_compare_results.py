"""tools/compare_results.py: equal runs compare equal (wall times and the machine aside),
and a changed, missing or extra number is reported with exit status 1."""

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))
import compare_results  # noqa: E402


def _run(folder: Path, metrics: dict, wall: float):
    (folder / "exp").mkdir(parents=True)
    (folder / "exp" / "metrics.json").write_text(json.dumps({**metrics, "machine": {"cpu_count": wall}}))
    (folder / "summary.json").write_text(json.dumps({"experiments": {"exp": {"status": "ok", "wall_time_s": wall}}}))


def test_equal_runs_and_each_kind_of_difference(tmp_path, capsys):
    m = {"a": 1.0, "b": [1, 2.5, {"c": "found"}], "d": float("nan"), "ok": True}
    _run(tmp_path / "old", m, 3.0)
    _run(tmp_path / "new", m, 7.0)  # other wall times and machine: ignored
    assert compare_results.main([str(tmp_path / "old"), str(tmp_path / "new")]) == 0
    changed = {**m, "a": 1.0 + 1e-12, "b": [1, 2.5, {"c": "not found"}], "ok": False, "extra": 0}
    (tmp_path / "new" / "exp" / "metrics.json").write_text(json.dumps(changed))
    capsys.readouterr()
    assert compare_results.main([str(tmp_path / "old"), str(tmp_path / "new")]) == 1
    out = capsys.readouterr().out
    assert "/a: 1.0 -> 1.000000000001" in out and "/b[2]/c: 'found' -> 'not found'" in out
    assert "/ok: True -> False" in out and "/extra: only in" in out and "4 difference(s)" in out
    # within a tolerance the rounding difference goes, the rest stays
    assert compare_results.main([str(tmp_path / "old"), str(tmp_path / "new"), "--rtol", "1e-9"]) == 1
    assert "3 difference(s)" in capsys.readouterr().out


def test_a_missing_file_and_a_missing_folder(tmp_path, capsys):
    _run(tmp_path / "old", {"a": 1}, 1.0)
    _run(tmp_path / "new", {"a": 1}, 1.0)
    (tmp_path / "new" / "exp" / "metrics.json").unlink()
    assert compare_results.main([str(tmp_path / "old"), str(tmp_path / "new")]) == 1
    assert "exp/metrics.json: only in" in capsys.readouterr().out
    assert compare_results.main([str(tmp_path / "old"), str(tmp_path / "nowhere")]) == 2


def test_a_renamed_key_is_compared_under_its_new_name(tmp_path, capsys):
    _run(tmp_path / "old", {"box": {"q_lb": [0.0, 1.0]}}, 1.0)
    _run(tmp_path / "new", {"box": {"lower": [0.0, 1.5]}}, 1.0)
    assert compare_results.main([str(tmp_path / "old"), str(tmp_path / "new")]) == 1
    assert "4 difference(s)" in capsys.readouterr().out  # each entry only in old, only in new
    assert compare_results.main([str(tmp_path / "old"), str(tmp_path / "new"), "--rename", "q_lb=lower"]) == 1
    out = capsys.readouterr().out
    assert "/box/lower[1]: 1.0 -> 1.5" in out and "1 difference(s)" in out
    assert compare_results.main([str(tmp_path / "old"), str(tmp_path / "new"), "--rename", "q_lb"]) == 2
