"""README.md's numbers come from files: `python tools/readme.py --check` passes on the
committed files, fails when a metric changes, and no result is typed outside a generated
block; a run of the main job (`pccjax reproduce`) leaves the README matching its files.

Fast: no experiment or benchmark runs (the reproduce tests use stand-in experiments that
copy the committed metrics)."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from pccjax import cli

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
sys.path.insert(0, str(ROOT / "tools"))
import readme as _readme  # noqa: E402  (tools/readme.py)
import readme_bench  # noqa: E402
import readme_format  # noqa: E402
import readme_results  # noqa: E402


def _copy_sources(dst: Path) -> None:
    """README.md, results/ (metrics and summaries, no figures) and benchmarks/results/*.json
    into ``dst``, at the same relative paths."""
    shutil.copy(README, dst / "README.md")
    for f in (ROOT / "results").rglob("*.json"):
        out = dst / f.relative_to(ROOT)
        out.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(f, out)
    (dst / "benchmarks" / "results").mkdir(parents=True)
    for f in (ROOT / "benchmarks" / "results").glob("*.json"):
        shutil.copy(f, dst / "benchmarks" / "results" / f.name)


# ---------------------------------------------------------------------------- the committed README


def test_readme_matches_the_files(monkeypatch, capsys):
    monkeypatch.chdir(ROOT)
    rc = _readme.main(["--check"])
    assert rc == 0, capsys.readouterr().err + "\n(run `python tools/readme.py` and commit README.md with the files it reads)"


def test_every_file_the_readme_reads_is_committed(monkeypatch):
    """A fresh clone gives the same README: every file a block reads is tracked by git
    (benchmarks/results/ and results/ are ignored: `git add -f` them)."""
    if not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    monkeypatch.chdir(ROOT)
    read = []
    load = readme_format.load_json

    def recording(path):
        data = load(path)
        if data is not None:
            read.append(Path(path))
            if Path(path).name == "summary.json":  # results_table reads the experiments' metrics
                read.extend(Path(path).parent / n / "metrics.json" for n in data.get("experiments", {}))
        return data

    for module in (readme_results, readme_bench):
        monkeypatch.setattr(module, "load_json", recording)
    _readme.render(README.read_text(), _readme.Sources())
    tracked = set(subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, text=True,
                                 check=True).stdout.split("\0"))
    untracked = sorted({p.as_posix() for p in read} - tracked)
    assert not untracked, f"the README reads files git does not track: {untracked} (git add -f them)"


def test_no_number_with_a_unit_outside_generated_blocks():
    text = _readme.prose(README.read_text())
    hits = [m.group(0) for m in _readme.NUMBER_WITH_UNIT.finditer(text)]
    assert not hits, f"numbers with a unit typed outside the generated blocks and code: {hits}"
    decimals = [m.group(0) for m in _readme.DECIMAL.finditer(text)]
    assert decimals == ["3.10"], f"decimal numbers typed outside the generated blocks and code: {decimals}"
    assert "Python >= 3.10" in text


def test_the_patterns_catch_results_and_spare_references():
    caught = ["0.375 m^3", "5.4x", "x1.46", "3 min", "0.7 %", "1.5 M/s", "290 MB", "12 us", "19.3 N",
              "-15.6 N m", "17 s", "2.8 cm", "0.05 mm", "2.94 rad", "1,116x"]
    for s in caught:
        assert _readme.NUMBER_WITH_UNIT.search(f"a {s}, b"), s
    for s in ("Fig. 6", "eq. 18", "fig7_a", "x10 mass", "mass_x10", "Python >= 3.10", "10^6 samples",
              "Algorithms 1-2", "docs/feasibility.md §6", "Sec. VII"):
        assert not _readme.NUMBER_WITH_UNIT.search(f"a {s}, b"), s
    assert _readme.DECIMAL.findall("a 0.04021 b 3e-4 c 1.5e4 d fig7 e 12") == ["0.04021", "3e-4", "1.5e4"]
    assert "0.3" not in _readme.prose("<!-- generated:findings-mass -->\n0.3 m\n<!-- /generated:findings-mass -->\n"
                                      "```\nx = 0.3\n```\n`dt=1e-3,\nsteps`")


# ---------------------------------------------------------------------------- the check fails when it should


def test_a_changed_metric_makes_the_check_fail_and_readme_fixes_it(tmp_path, monkeypatch, capsys):
    _copy_sources(tmp_path)
    monkeypatch.chdir(tmp_path)
    assert _readme.main(["--check"]) == 0
    path = tmp_path / "results" / "fig8_square" / "metrics.json"
    m = json.loads(path.read_text())
    m["rms_tip_error_m"] = 0.0123
    path.write_text(json.dumps(m))
    capsys.readouterr()
    assert _readme.main(["--check"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "stale" in err[0] and "results-full" in err[0] and "findings-tracking" in err[0]
    before = (tmp_path / "README.md").read_text()
    assert _readme.main(["--check"]) == 1 and (tmp_path / "README.md").read_text() == before  # writes nothing
    assert _readme.main([]) == 0
    text = (tmp_path / "README.md").read_text()
    assert "RMS tip error 0.0123 m" in text and "RMS tip error 12.3 mm" in text
    assert _readme.main(["--check"]) == 0
    assert not list(tmp_path.glob(".README.md.*"))  # atomic: no temporary file left


def test_a_hand_edit_inside_a_block_makes_the_check_fail(tmp_path, monkeypatch, capsys):
    _copy_sources(tmp_path)
    monkeypatch.chdir(tmp_path)
    text = (tmp_path / "README.md").read_text()
    (tmp_path / "README.md").write_text(text.replace("<!-- /generated:results-full -->",
                                                     "| typed | by | hand | 1 |\n<!-- /generated:results-full -->"))
    assert _readme.main(["--check"]) == 1
    assert "results-full" in capsys.readouterr().err


def test_bad_markers_give_one_line_and_exit_2(tmp_path, capsys):
    for body in ("<!-- generated:nonsense -->\n<!-- /generated:nonsense -->\n",
                 "<!-- generated:results-full -->\nno end\n",
                 "<!-- /generated:results-full -->\n"):
        (tmp_path / "R.md").write_text(body)
        assert _readme.main(["--check", "--readme", str(tmp_path / "R.md")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "tools/readme.py:" in err[0]
    assert _readme.main(["--readme", str(tmp_path / "missing.md")]) == 2


# ---------------------------------------------------------------------------- missing and synthetic files


def test_missing_files_say_not_measured(tmp_path):
    src = _readme.Sources(results=tmp_path / "r", bench=tmp_path / "b")
    assert "not measured" in readme_bench.block_main_job(src)
    perf = readme_bench.block_performance(src)
    assert perf.startswith("Not measured") and "bench_sim.py" in perf
    assert readme_results.block_results_full(src).startswith("Not generated")
    assert readme_results.block_results_small(src).startswith("Not generated")
    assert "Not generated" in readme_results.block_findings_mass(src)


def _report(name, figures, ratios=(), checks=None, tables=None, quick=False):
    fig = {k: dict(value=v, unit=u, what=f"what {k}") for k, (v, u) in figures.items()}
    rat = {k: dict(value=fig[a]["value"] / fig[b]["value"], numerator=a, baseline=b, same_work="the same work")
           for k, a, b in ratios}
    return dict(benchmark=name, quick=quick, argv=[], time="2030-01-02T03:04:05+00:00",
                machine=dict(cpu_count=2, cpu_model="Test CPU", load_average_1min=1.5, jax="0.0", xla_flags=""),
                dtype="float64", figures=fig, ratios=rat, checks=checks or {}, tables=tables or {})


def test_performance_and_main_job_blocks_from_benchmark_files(tmp_path):
    b = tmp_path / "bench"
    b.mkdir()
    model = _report("bench_model", {"tip_position_jax_one_device_us": (0.2, "us/configuration"),
                                    "tip_position_jax_all_cores_us": (0.25, "us/configuration"),
                                    "tip_position_numpy_fast_us": (4.0, "us/configuration"),
                                    "tip_position_compile_s": (1.0, "s")},
                    [("tip_position_numpy_fast_over_jax_one_device", "tip_position_numpy_fast_us",
                      "tip_position_jax_one_device_us")], checks={"tip_position_target": True})
    feas = _report("bench_feasible", {"alg2_jax_one_device": (629959.7, "configurations/s"),
                                      "numpy_fast_vectorized": (648208.3, "configurations/s"),
                                      "alg2_compile_s": (3.03, "s")},
                   [("jax_one_device_over_numpy_fast", "alg2_jax_one_device", "numpy_fast_vectorized")],
                   checks={"targets": {"compile_le_3s": False}})
    search = _report("bench_search", {}, tables={"summary": [dict(
        scenario="fig7_a", size="1000x1000", seeds=3, alg1=dict(evaluations=8128.0, wall_s=0.1),
        grow=dict(evaluations=7294.0, wall_s=0.15), line="the growth wins")]})
    quick = _report("bench_sim", {"rollout_s": (6.3, "s")}, quick=True)
    for name, d in (("bench_model", model), ("bench_feasible", feas), ("bench_search", search),
                    ("bench_sim.quick", quick)):
        (b / f"{name}.json").write_text(json.dumps(d))
    perf = readme_bench.block_performance(_readme.Sources(bench=b))
    assert perf.index("bench_model.py") < perf.index("bench_feasible.py") < perf.index("bench_search.py")
    assert "| tip_position | 0.2 | 0.25 | 4 | 20x |" in perf
    assert "| jax_one_device_over_numpy_fast | 0.972x | alg2_jax_one_device (629,960 configurations/s) / " \
           "numpy_fast_vectorized (648,208 configurations/s) | the same work |" in perf
    assert "| alg2_compile_s | 3.03 s |" in perf and "compile_le_3s: no" in perf
    assert "the growth wins" in perf and "8,128" in perf
    assert "Test CPU" in perf and "float64" in perf and "2030-01-02" in perf
    assert "Not measured" in perf and "bench_sim.py" in perf and "6.3" not in perf  # quick files are not read

    job = _report("main_job", {"no_cache_wall_s": (212.0, "s"), "first_wall_s": (230.0, "s"),
                               "warm_wall_s": (95.0, "s"), "warm_cpu_s": (61.0, "s"), "no_cache_load_before": (1.0, ""),
                               "no_cache_load_after": (2.5, "")}, checks={"results_equal_across_runs": True})
    job["commit"] = "0123456789abcdef"
    (b / "main_job.json").write_text(json.dumps(job))
    line = readme_bench.block_main_job(_readme.Sources(bench=b))
    assert "3 min 32 s with the compilation cache off" in line and "1 min 35 s with the cache warm" in line
    assert "3 min 50 s on a first run" in line and "0123456789" in line and "load average 1.0-2.5" in line
    assert "CPU time of the run's processes -, -, 1 min 01 s" in line
    assert "main_job.json" not in readme_bench.block_performance(_readme.Sources(bench=b))


# ---------------------------------------------------------------------------- a run of the main job, then the check


class _CopyExperiment:
    """Stands in for an experiment: copies the committed metrics instead of running."""

    def __init__(self, name):
        self.name = name

    def run(self, out, seed, size):
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        folder = ROOT / "results" / ("small" if size == "small" else "")
        m = json.loads((folder / self.name / "metrics.json").read_text())
        (out / "metrics.json").write_text(json.dumps(m))
        return m


@pytest.mark.parametrize("size", ["full", "small"])
def test_a_run_of_the_main_job_leaves_the_readme_matching(size, tmp_path, monkeypatch, capsys):
    """The README's two commands in either order: `pccjax reproduce` rewrites results/
    (new wall times in summary.json) and the check still passes, README untouched."""
    _copy_sources(tmp_path)
    monkeypatch.chdir(tmp_path)
    ran = []
    monkeypatch.setattr("pccjax._src.app.cli.load_experiment", lambda name: ran.append(name) or _CopyExperiment(name))
    out = "results" if size == "full" else "results/small"
    before_summary = json.loads((tmp_path / out / "summary.json").read_text())
    before = (tmp_path / "README.md").read_text()
    assert cli.main(["reproduce", "--no-cache", "--size", size, "--out", out]) == 0
    assert ran == list(cli.EXPERIMENTS)
    after_summary = json.loads((tmp_path / out / "summary.json").read_text())
    assert after_summary["experiments"] != before_summary["experiments"]  # the wall times are new
    assert "Wall time of each experiment" in (tmp_path / out / "summary.md").read_text()
    capsys.readouterr()
    assert _readme.main(["--check"]) == 0, capsys.readouterr().err
    assert (tmp_path / "README.md").read_text() == before


def test_durations_round_to_whole_seconds_before_minutes():
    from readme_format import duration as _duration

    assert _duration(299.6) == "5 min 00 s"
    assert _duration(59.6) == "1 min 00 s"
    assert _duration(59.4) == "59 s"
    assert _duration(125.2) == "2 min 05 s"


@pytest.mark.slow
def test_the_main_job_then_the_readme_tests_on_a_fresh_clone(tmp_path):
    """The README's commands in order on a fresh clone of HEAD: a real run of the main job
    (at the small size, into results/small, which the README's small table reads; the
    full size takes minutes more and writes results/ the same way), then the README's
    tests: they pass, and the README is left as it was."""
    if not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    clone = tmp_path / "clone"
    subprocess.run(["git", "clone", "-q", str(ROOT), str(clone)], check=True)
    env = dict(os.environ, PYTHONPATH=str(clone), PCCJAX_NO_CACHE="1")
    env.pop("PCCJAX_EXPERIMENTS", None)
    run = subprocess.run([sys.executable, "-c", "import sys; from pccjax.cli import main; sys.exit(main(sys.argv[1:]))",
                          "reproduce", "--size", "small", "--out", "results/small"],
                         cwd=clone, env=env, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr[-3000:]
    before = (clone / "README.md").read_text()
    tests = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-n", "0",
                            "tests/test_readme.py", "-m", "not slow"], cwd=clone, env=env, capture_output=True, text=True)
    assert tests.returncode == 0, tests.stdout[-3000:] + tests.stderr[-2000:]
    assert (clone / "README.md").read_text() == before
