"""The README's generated blocks: every result and timing in README.md comes from a file.

A block is delimited by two HTML comments on their own lines::

    <!-- generated:NAME -->
    ...text written by `python tools/readme.py`...
    <!-- /generated:NAME -->

and its text is a function of committed files only (no clock, no machine state), and of
nothing that changes from one run of the main job to the next (wall times are in the
run's own ``summary.json``/``summary.md``), so a run of ``pccjax reproduce`` never makes
the README stale:

==============  ==========================================================================
block           source
==============  ==========================================================================
main-job        ``<bench>/main_job.json`` (``benchmarks/bench_main_job.py``: a fresh clone)
results-run     ``<results>/summary.json`` and ``<results>/*/metrics.json`` (full size)
results-full    the same: the table of ``pccjax reproduce`` (:func:`pccjax.cli.results_table`)
results-small   ``<small>/`` (default ``results/small``: ``pccjax reproduce --size small
                --out results/small``)
findings-*      ``<results>/*/metrics.json``: templated sentences, one per claim
performance     ``<bench>/*.json`` of full benchmark runs (``*.quick.json`` are not read)
==============  ==========================================================================

A missing file gives a "not measured" / "not generated" line, never an error.
:func:`update` rewrites the blocks; :func:`stale` names the blocks that differ from
what the files give (``python tools/readme.py --check``). :func:`prose` is the README without
its generated blocks and code, for the test that no result is typed by hand.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # run as a script or imported by the tests

import readme_bench  # noqa: E402
import readme_results  # noqa: E402
from readme_format import ReadmeError, Sources  # noqa: E402

BLOCK = re.compile(r"^<!-- generated:(?P<name>[a-z0-9-]+) -->\n(?P<body>.*?)^<!-- /generated:(?P=name) -->$",
                   re.M | re.S)
OPEN = re.compile(r"^<!-- (/?)generated:([a-z0-9-]+) -->$", re.M)

BLOCKS = {
    "main-job": readme_bench.block_main_job,
    "results-run": readme_results.block_results_run,
    "results-full": readme_results.block_results_full,
    "results-small": readme_results.block_results_small,
    "findings-search": readme_results.block_findings_search,
    "findings-certification": readme_results.block_findings_certification,
    "findings-mass": readme_results.block_findings_mass,
    "findings-force": readme_results.block_findings_force,
    "findings-dense": readme_results.block_findings_dense,
    "findings-tracking": readme_results.block_findings_tracking,
    "findings-tentacle": readme_results.block_findings_tentacle,
    "performance": readme_bench.block_performance,
}




# ---------------------------------------------------------------------------- the README


def blocks_in(text: str) -> list[str]:
    """The names of the generated blocks of ``text``, in order; raises on unbalanced
    or unknown markers."""
    stack, names = [], []
    for mt in OPEN.finditer(text):
        closing, name = mt.group(1) == "/", mt.group(2)
        if name not in BLOCKS:
            raise ReadmeError(f"unknown generated block {name!r} (known: {', '.join(BLOCKS)})")
        if closing:
            if stack != [name]:
                raise ReadmeError(f"'<!-- /generated:{name} -->' without its opening marker")
            stack.pop()
            names.append(name)
        else:
            if stack:
                raise ReadmeError(f"block {name!r} opens inside block {stack[0]!r}")
            stack.append(name)
    if stack:
        raise ReadmeError(f"block {stack[0]!r} is not closed ('<!-- /generated:{stack[0]} -->')")
    return names


def render(text: str, src: Sources, only=None) -> str:
    """``text`` with every generated block (or those in ``only``) rewritten from the files."""
    blocks_in(text)
    cache = {}

    def sub(mt):
        name = mt.group("name")
        if only is not None and name not in only:
            return mt.group(0)
        if name not in cache:
            cache[name] = BLOCKS[name](src)
        return f"<!-- generated:{name} -->\n{cache[name]}<!-- /generated:{name} -->"

    return BLOCK.sub(sub, text)


def stale(text: str, src: Sources) -> list[str]:
    """The names of the blocks whose text differs from what the files give."""
    new = render(text, src)
    old_b = {m.group("name"): m.group("body") for m in BLOCK.finditer(text)}
    new_b = {m.group("name"): m.group("body") for m in BLOCK.finditer(new)}
    return [n for n in old_b if old_b[n] != new_b.get(n)]


def write_text_atomic(path: Path, text: str) -> None:
    """Writes ``text`` to ``path`` atomically (a temporary file in the same folder, then a
    rename), keeping the file's permissions."""
    path = Path(path)
    mode = path.stat().st_mode & 0o777 if path.exists() else 0o644
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        os.chmod(tmp, mode)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def update(readme: Path, src: Sources, only=None) -> list[str]:
    """Rewrites ``readme``'s generated blocks (all, or those in ``only``); returns the
    names of the blocks that changed."""
    readme = Path(readme)
    try:
        text = readme.read_text()
    except FileNotFoundError:
        raise ReadmeError(f"no README at {readme}") from None
    new = render(text, src, only)
    old_b = {m.group("name"): m.group("body") for m in BLOCK.finditer(text)}
    changed = [m.group("name") for m in BLOCK.finditer(new) if old_b.get(m.group("name")) != m.group("body")]
    if new != text:
        write_text_atomic(readme, new)
    return changed


def prose(text: str) -> str:
    """``text`` without its generated blocks, fenced code, inline code and HTML comments
    (what a person typed)."""
    text = BLOCK.sub("", text)
    text = re.sub(r"^```.*?^```", "", text, flags=re.M | re.S)
    text = re.sub(r"<!--.*?-->", "", text, flags=re.S)
    return re.sub(r"`[^`]*`", "", text)


UNITS = r"(?:m\^3|m\^2|mm|cm|mrad|rad|ms|min|s|N m|Nm|N|%|x|M/s|k/s|us|µs|MB|GB|KB|Hz|h)"
NUMBER_WITH_UNIT = re.compile(r"(?<![\w.^])[-+]?\d+(?:[.,]\d+)*(?:e[-+]?\d+)?\s?" + UNITS + r"(?![\w^])"
                              r"|(?<![\w.])x\d+\.\d+")
DECIMAL = re.compile(r"(?<![\w.])\d+(?:\.\d+)?e[-+]?\d+|(?<![\w.])\d+\.\d+")


def main(argv=None) -> int:
    """``python tools/readme.py [--check]``: rewrites (or only compares) README.md's generated blocks."""
    ap = argparse.ArgumentParser(prog="python tools/readme.py", description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="only compare; exit status 1 if a block is stale")
    ap.add_argument("--readme", default="README.md")
    ap.add_argument("--results", default="results", help="the full-size run of the main job")
    ap.add_argument("--small", default=None, help="the small-size run (default: <results>/small)")
    ap.add_argument("--bench", default="benchmarks/results", help="the benchmarks' JSON files")
    args = ap.parse_args(argv)
    src = Sources(results=Path(args.results), small=Path(args.small) if args.small else None, bench=Path(args.bench))
    readme = Path(args.readme)
    try:
        if not readme.is_file():
            raise ReadmeError(f"--readme: no such file: {readme}")
        if args.check:
            names = stale(readme.read_text(), src)
            if names:
                print(f"{readme} is stale: block(s) {', '.join(names)} differ from {src.results}/, "
                      f"{src.small_dir}/ and {src.bench}/ (run `python tools/readme.py`)", file=sys.stderr)
                return 1
            print(f"{readme}: every generated block matches the files")
            return 0
        changed = update(readme, src)
    except ReadmeError as exc:
        print(f"tools/readme.py: {exc}", file=sys.stderr)
        return 2
    print(f"{readme}: block(s) {', '.join(changed)} rewritten" if changed else f"{readme}: up to date")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
