"""The README's main job (`pccjax reproduce`) timed on a fresh clone.

What it does:

1. ``git clone`` of this repository into a new temporary folder, checked out at the
   commit of ``--rev`` (default ``HEAD``: uncommitted changes are not in the clone).
2. Runs the main job there as a user would after the README's first command, with
   one difference: it does not reinstall. The clone's ``pccjax`` is put first on
   ``PYTHONPATH`` (checked: the run imports the clone's package and experiments), and
   the dependencies (jax, numpy, ...) come from the environment running this script.
   The command is ``python -m pccjax.cli reproduce --out <fresh folder>``, which is what
   the ``pccjax`` entry point calls. ``XLA_FLAGS``, ``PCCJAX_THREADS``,
   ``JAX_COMPILATION_CACHE_DIR`` and ``PCCJAX_NO_CACHE`` are removed from its environment
   (a new user has none of them).
3. Three runs, each into a fresh output folder:
   ``no_cache``: ``--no-cache`` (every executable compiled, nothing stored);
   ``first``: the cache on (the default) in an empty cache folder, what a first run on
   a new machine gets (it compiles everything and stores it);
   ``warm``: the same cache folder again (executables loaded, not compiled).
4. Writes the wall times (and the children's CPU times and load averages around each
   run) with the machine to ``benchmarks/results/main_job.json`` (``main_job.quick.json``
   for ``--size small``), and checks that the three runs' results tables
   (``summary.md``: every number but the wall times) are equal.

The README's quick-start line takes its time from that file (``pccjax readme``). The
machine may be shared with other jobs: the load average is recorded beside every time.

Usage: ``python benchmarks/bench_main_job.py [--size full|small] [--rev REV] [--keep]``
"""

from __future__ import annotations

import argparse
import importlib.metadata
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _report import Report, machine, machine_line  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
REMOVED_ENV = ("XLA_FLAGS", "PCCJAX_THREADS", "JAX_COMPILATION_CACHE_DIR", "PCCJAX_NO_CACHE",
               "PCCJAX_EXPERIMENTS", "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS")


def git(*args, cwd=ROOT) -> str:
    return subprocess.run(["git", *args], cwd=cwd, check=True, capture_output=True, text=True).stdout.strip()


def clean_env(clone: Path, cache: Path | None) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in REMOVED_ENV}
    env["PYTHONPATH"] = str(clone)
    if cache is not None:
        env["PCCJAX_CACHE_DIR"] = str(cache)
    else:
        env.pop("PCCJAX_CACHE_DIR", None)
    return env


def check_imports(clone: Path, env: dict) -> str:
    """The clone's package and experiments are the ones the run uses."""
    code = "import pccjax, pccjax.cli as c; print(pccjax.__file__); print(c.experiments_dir())"
    out = subprocess.run([sys.executable, "-c", code], cwd=clone, env=env, check=True,
                         capture_output=True, text=True).stdout.split("\n")
    for line in out[:2]:
        if not Path(line).resolve().is_relative_to(clone.resolve()):
            raise RuntimeError(f"the run would not use the clone: {line} is outside {clone}")
    return out[0]


def timed_run(label: str, cmd: list, clone: Path, env: dict, log: Path) -> dict:
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    load0 = os.getloadavg()[0]
    print(f"[{label}] {' '.join(cmd)}", flush=True)
    t = time.perf_counter()
    with open(log, "w") as fh:
        proc = subprocess.run(cmd, cwd=clone, env=env, stdout=fh, stderr=subprocess.STDOUT)
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    load1 = os.getloadavg()[0]
    if proc.returncode != 0:
        print(log.read_text()[-4000:], file=sys.stderr)
        raise RuntimeError(f"[{label}] exited with {proc.returncode} (log {log})")
    print(f"[{label}] {wall:.1f} s wall, {cpu:.1f} s CPU (children), load average {load0:.2f} -> {load1:.2f}",
          flush=True)
    return dict(wall_s=wall, cpu_s=cpu, load_before=load0, load_after=load1)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--size", choices=("full", "small"), default="full",
                    help="reproduce --size (small: a quick check of this script, written as main_job.quick.json)")
    ap.add_argument("--rev", default="HEAD", help="the commit to clone (default HEAD)")
    ap.add_argument("--keep", action="store_true", help="keep the temporary folder")
    ap.add_argument("--json", default=None, help="output file (default benchmarks/results/main_job[.quick].json)")
    args = ap.parse_args(argv)

    sha = git("rev-parse", args.rev)
    dirty = bool(git("status", "--porcelain", "--untracked-files=no"))
    info = machine(None)
    print(machine_line(info))
    info.update(jax_version=importlib.metadata.version("jax"), jaxlib_version=importlib.metadata.version("jaxlib"))
    print(f"jax {info['jax_version']}, jaxlib {info['jaxlib_version']} (from the running environment)")
    print("note: the machine may be shared with other jobs; the load average is printed beside every time")
    tmp = Path(tempfile.mkdtemp(prefix="pccjax-main-job-"))
    clone, cache = tmp / "clone", tmp / "cache"
    try:
        git("clone", "--quiet", "--no-checkout", str(ROOT), str(clone))
        git("checkout", "--quiet", sha, cwd=clone)
        print(f"cloned {ROOT} at {sha[:12]} into {clone}"
              + (" (the working tree has uncommitted changes: they are not in the clone)" if dirty else ""))
        base = [sys.executable, "-m", "pccjax.cli", "reproduce", "--size", args.size]
        runs = {}
        for label, extra, cache_dir in (("no_cache", ["--no-cache"], None),
                                        ("first", [], cache),
                                        ("warm", [], cache)):
            env = clean_env(clone, cache_dir)
            if label == "no_cache":
                print(f"imports the clone's package: {check_imports(clone, env)}")
            out = tmp / f"out_{label}"
            runs[label] = timed_run(label, base + ["--out", str(out)] + extra, clone, env, tmp / f"{label}.log")
            runs[label]["summary_md"] = (out / "summary.md").read_text()
        same = len({r["summary_md"] for r in runs.values()}) == 1

        rep = Report("main_job", args.size != "full", info, "float64")
        rep.data.update(commit=sha, size=args.size,
                        command="pccjax reproduce" + ("" if args.size == "full" else f" --size {args.size}"),
                        how=("git clone of the commit into a new folder; the clone's pccjax first on PYTHONPATH, "
                             "dependencies from the running environment (no reinstall); python -m pccjax.cli "
                             "reproduce into a fresh output folder per run; XLA_FLAGS, PCCJAX_THREADS and the "
                             "cache variables unset"))
        what = {"no_cache": "wall time of the main job with --no-cache (every executable compiled)",
                "first": "wall time of the main job with the cache on in an empty cache folder (a first run)",
                "warm": "wall time of the main job with that cache folder warm (executables loaded)"}
        for label, r in runs.items():
            rep.figure(f"{label}_wall_s", r["wall_s"], "s", what[label])
            rep.figure(f"{label}_cpu_s", r["cpu_s"], "s", f"CPU time (user + system) of the {label} run's processes")
            rep.figure(f"{label}_load_before", r["load_before"], "", "1-minute load average before the run")
            rep.figure(f"{label}_load_after", r["load_after"], "", "1-minute load average after the run")
        rep.check("results_equal_across_runs", same)
        print(f"results tables (summary.md) equal across the three runs: {same}")
        print(f"figures written to {rep.write(args.json)}")
        return 0 if same else 1
    finally:
        if args.keep:
            print(f"kept {tmp}")
        else:
            shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
