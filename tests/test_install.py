"""A non-editable install (``pip install .``) carries the experiments: the main job runs
from an installed copy, outside the repository."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """The package built as a wheel and installed (no dependencies) into a folder."""
    tmp = tmp_path_factory.mktemp("install")
    wheel_dir, target = tmp / "wheel", tmp / "site"
    build = subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(wheel_dir), str(ROOT)],
                           capture_output=True, text=True)
    assert build.returncode == 0, build.stderr[-2000:]
    (wheel,) = wheel_dir.glob("pccjax-*.whl")
    inst = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(target), str(wheel)],
                          capture_output=True, text=True)
    assert inst.returncode == 0, inst.stderr[-2000:]
    return tmp, target


def _run(installed, code):
    tmp, target = installed
    env = dict(os.environ, PYTHONPATH=str(target))
    env.pop("PCCJAX_EXPERIMENTS", None)
    return subprocess.run([sys.executable, "-c", code], cwd=tmp, env=env, capture_output=True, text=True)


def test_installed_copy_finds_its_experiments(installed):
    tmp, target = installed
    out = _run(installed, "import json, pccjax, pccjax.cli as c\n"
                          "print(json.dumps([pccjax.__file__, str(c.experiments_dir()),"
                          " [c.load_experiment(n).NAME for n in c.EXPERIMENTS]]))")
    assert out.returncode == 0, out.stderr[-2000:]
    init, exp_dir, names = json.loads(out.stdout.strip().splitlines()[-1])
    assert Path(init).is_relative_to(target) and Path(exp_dir) == target / "pccjax" / "experiments"
    assert (Path(exp_dir) / "scenarios" / "wall_target.toml").is_file()
    import pccjax.cli as c

    assert names == list(c.EXPERIMENTS)


@pytest.mark.slow
def test_installed_copy_runs_the_main_job(installed):
    tmp, _ = installed
    out = _run(installed, "import sys, pccjax.cli as c\n"
                          "sys.exit(c.main(['reproduce', '--size', 'small', '--only', 'fig8_square', '--out', 'res']))")
    assert out.returncode == 0, out.stderr[-2000:]
    assert (tmp / "res" / "fig8_square" / "metrics.json").is_file()


def test_missing_experiments_is_one_line_saying_what_to_do(tmp_path, capsys, monkeypatch):
    import pccjax.cli as c

    monkeypatch.setenv("PCCJAX_EXPERIMENTS", str(tmp_path / "nowhere"))
    assert c.main(["reproduce", "--size", "small", "--only", "fig8_square", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "PCCJAX_EXPERIMENTS" in err
