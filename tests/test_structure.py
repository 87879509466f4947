"""The package's structure, checked from its source (no import): no private name imported
across modules, no import cycle among the package's modules but the one listed in
KNOWN_CYCLES, and no module over 500 lines but those listed in OVER_500 (each at most its
length when listed). Both lists may only shrink: the layout issue splits those modules
and moves the README generator out of the package."""

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "pccjax"
MAX_LINES = 500
# modules longer than MAX_LINES when this test was written, with their length then;
# splitting them is the layout issue's work: remove an entry once its module is split
OVER_500 = {
    "_grow.py": 783,
    "_readme.py": 688,
    "_allocation.py": 678,
    "_scenario.py": 609,
    "_simulation.py": 564,
}

# the README generator and the command line import each other (inside functions)
KNOWN_CYCLES = {frozenset({"pccjax._readme", "pccjax.cli"})}


def _modules():
    return sorted(p for p in PACKAGE.rglob("*.py") if "__pycache__" not in p.parts)


def _name(path: Path) -> str:
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _resolve(module: str, is_package: bool, level: int, target: str | None) -> str:
    """The absolute name of ``from <level dots><target> import ...`` inside ``module``."""
    base = module.split(".")
    if not is_package:
        base = base[:-1]
    if level > 1:
        base = base[: len(base) - (level - 1)]
    return ".".join(base + ([target] if target else []))


def _imports(path: Path):
    """(imported module, names taken from it) of each import of a package module in
    ``path``, at any depth (function-level imports included)."""
    module, is_package = _name(path), path.name == "__init__.py"
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            target = _resolve(module, is_package, node.level, node.module) if node.level else node.module
            if target and (target == "pccjax" or target.startswith("pccjax.")):
                out.append((target, [a.name for a in node.names]))
        elif isinstance(node, ast.Import):
            out += [(a.name, []) for a in node.names if a.name.startswith("pccjax")]
    return out


def test_no_module_over_500_lines_but_the_listed_ones_and_none_longer():
    long = {}
    for p in _modules():
        n = len(p.read_text().splitlines())
        if n > MAX_LINES:
            long[str(p.relative_to(PACKAGE))] = n
    new = {m: n for m, n in long.items() if m not in OVER_500}
    assert not new, f"modules over {MAX_LINES} lines: {new}"
    grown = {m: (n, OVER_500[m]) for m, n in long.items() if n > OVER_500[m]}
    assert not grown, f"listed modules longer than when listed (now, then): {grown}"


def test_no_private_name_imported_across_modules():
    names = {_name(p) for p in _modules()}
    bad = []
    for p in _modules():
        if p.name == "__init__.py":  # the curated public namespace re-exports
            continue
        for target, taken in _imports(p):
            for n in taken:
                # a private module (``from . import _chain``) is fine; a private name in one is not
                if n.startswith("_") and f"{target}.{n}" not in names:
                    bad.append(f"{_name(p)}: {n} from {target}")
    assert not bad, bad


def test_no_import_cycle_among_the_package_modules():
    names = {_name(p) for p in _modules()}
    graph = {}
    for p in _modules():
        deps = set()
        for target, taken in _imports(p):
            for n in taken or [None]:
                full = f"{target}.{n}" if n else target
                dep = full if full in names else target
                if dep in names and dep != _name(p) and not dep == "pccjax":
                    deps.add(dep)
        graph[_name(p)] = deps
    state, stack, cycles = {}, [], []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for d in sorted(graph.get(m, ())):
            if state.get(d) == 1:
                cycles.append(stack[stack.index(d):] + [d])
            elif d not in state:
                visit(d)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)
    new = [c for c in cycles if frozenset(c) not in KNOWN_CYCLES]
    assert not new, new
