"""The command line: main job, atomic output, one-line errors with exit status 2."""

import json

from pccjax import cli


def test_model_command_writes_metrics(tmp_path, capsys):
    assert cli.main(["model", "--out", str(tmp_path)]) == 0
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["holdable"] is True
    assert metrics["dtype"] == "float64"
    assert len(metrics["tip_position"]) == 3
    assert not list(tmp_path.glob(".*.tmp"))  # no temporary file left behind


def test_bad_input_gives_one_line_and_exit_2(tmp_path, capsys):
    assert cli.main(["model", "--q", "1,2", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--q" in err[0]
    assert cli.main(["model", "--mass-scale", "-1", "--out", str(tmp_path)]) == 2
    assert cli.main(["model", "--q", "nan,0,0,0,0,0,0,0,0", "--out", str(tmp_path)]) == 2
