"""The design notes the code cites live in the repository: every ``docs/<file>.md §k`` in
the package, tests, benchmarks, experiments, tools, notebooks and the README names a file
of ``docs/`` with a heading ``## k.``; nothing outside ``docs/`` cites a file outside it."""

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
REF = re.compile(r"docs/(?P<file>[a-z_]+\.md) §(?P<k>\d+)")
FOLDERS = ("pccjax", "tests", "benchmarks", "experiments", "tools", "notebooks")


def _sources():
    files = [ROOT / "README.md"]
    for folder in FOLDERS:
        files += [p for p in (ROOT / folder).rglob("*") if p.suffix in (".py", ".md", ".toml", ".ipynb")
                  and "__pycache__" not in p.parts and "results" not in p.relative_to(ROOT).parts]
    return files


def _headings(path: Path) -> set[int]:
    return {int(m.group(1)) for m in re.finditer(r"^## (\d+)\.", path.read_text(), re.M)}


def test_every_reference_to_the_design_notes_resolves():
    refs, bad = 0, []
    for path in _sources():
        for m in REF.finditer(path.read_text()):
            refs += 1
            target = ROOT / "docs" / m["file"]
            if not target.is_file() or int(m["k"]) not in _headings(target):
                bad.append(f"{path.relative_to(ROOT)}: {m.group(0)}")
    assert refs > 40, refs  # the code does cite them
    assert not bad, bad


def test_no_reference_to_a_design_file_outside_the_repository():
    me = Path(__file__).name
    hits = [f"{p.relative_to(ROOT)}" for p in _sources() if p.name != me and "design.md" in p.read_text()]
    assert not hits, hits


def test_the_index_lists_every_notes_file():
    index = (ROOT / "docs" / "README.md").read_text()
    for path in sorted((ROOT / "docs").glob("*.md")):
        if path.name != "README.md":
            assert path.name in index, path.name


def test_the_reference_pattern_catches_a_broken_reference(tmp_path):
    assert REF.search("see docs/model.md §3 for") and not REF.search("docs/model.md section 3")
    fake = tmp_path / "x.md"
    fake.write_text("# x\n\n## 1. One\n\n## 2. Two\n")
    assert _headings(fake) == {1, 2}


@pytest.mark.skipif(not (ROOT / ".git").exists(), reason="not a git checkout")
def test_the_notes_are_committed():
    tracked = set(subprocess.run(["git", "ls-files", "docs"], cwd=ROOT, capture_output=True, text=True,
                                 check=True).stdout.split())
    assert {f"docs/{p.name}" for p in (ROOT / "docs").glob("*.md")} <= tracked
