"""The package's structure, checked from its source (no import): the layers of
``pccjax/_src`` import only the layers below them (LAYERS), the public modules only
``pccjax._src``; no private name imported across modules; no import cycle; ``__all__`` in
every public module; no module of the package or of ``tools/`` over 500 lines but those
listed in OVER_500 (each at most its length when listed; the list may only shrink)."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "pccjax"
MAX_LINES = 500
# modules (paths from the repository root) longer than MAX_LINES, with their length when
# listed: remove an entry once its module is split
OVER_500 = {}
KNOWN_CYCLES = set()
# pccjax/_src/<layer>/: each layer may import itself and the layers before it in this list
LAYERS = ("common", "model", "actuation", "control", "planning", "feasibility", "identification", "verification",
          "app")
# ...except these pairs of layers side by side, which must not import each other
INDEPENDENT = {frozenset({"control", "planning"}), frozenset({"feasibility", "identification"}),
               frozenset({"identification", "verification"})}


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
    for p in _modules() + sorted((ROOT / "tools").rglob("*.py")):
        n = len(p.read_text().splitlines())
        if n > MAX_LINES:
            long[p.relative_to(ROOT).as_posix()] = n
    new = {m: n for m, n in long.items() if m not in OVER_500}
    assert not new, f"modules over {MAX_LINES} lines: {new}"
    grown = {m: (n, OVER_500[m]) for m, n in long.items() if n > OVER_500[m]}
    assert not grown, f"listed modules longer than when listed (now, then): {grown}"
    stale = sorted(set(OVER_500) - set(long))
    assert not stale, f"listed modules now at most {MAX_LINES} lines (remove them from OVER_500): {stale}"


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


def _layer(module: str) -> str | None:
    parts = module.split(".")
    return parts[2] if len(parts) > 2 and parts[1] == "_src" else None


def test_layers_import_only_the_layers_below_them():
    bad = []
    for p in _modules():
        me = _layer(_name(p))
        for target, _ in _imports(p):
            if me is None:  # a public module: re-exports pccjax._src (and pccjax's own public modules)
                if not (target.startswith("pccjax._src") or target in ("pccjax", "pccjax.identification")):
                    bad.append(f"{_name(p)} imports {target}")
                continue
            other = _layer(target)
            if other is None:
                bad.append(f"{_name(p)} imports the public {target} (import from pccjax._src)")
            elif LAYERS.index(other) > LAYERS.index(me) or (other != me and frozenset({me, other}) in INDEPENDENT):
                bad.append(f"{_name(p)} ({me}) imports {target} ({other})")
    assert not bad, bad


def test_every_public_module_has_all_and_exports_what_it_lists():
    import importlib

    public = [_name(p) for p in _modules() if _layer(_name(p)) is None and "_src" not in p.parts]
    assert "pccjax" in public and "pccjax.identification" in public
    for name in public:
        module = importlib.import_module(name)
        assert hasattr(module, "__all__"), f"{name} has no __all__"
        missing = [n for n in module.__all__ if not hasattr(module, n)]
        assert not missing, f"{name}.__all__ names what it lacks: {missing}"
        tree = ast.parse((PACKAGE.parent / (name.replace(".", "/") + ("/__init__.py" if name == "pccjax" else ".py"))).read_text())
        reexported = {a.asname or a.name for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)
                      and (node.module or "").startswith("pccjax._src") for a in node.names}
        assert reexported <= set(module.__all__), f"{name} re-exports names not in __all__: {reexported - set(module.__all__)}"


def test_one_chart_default_and_counts_named_n():
    """Every public function with a ``chart`` parameter defaults it to ``"paper"`` or has
    no default (the caller must say which chart its arrays are in); no public function
    takes a bare ``steps`` (counts are ``n_<what>``)."""
    import inspect

    import pccjax
    import pccjax.identification

    bad_chart, bad_count = [], []
    for module in (pccjax, pccjax.identification):
        for name in module.__all__:
            f = getattr(module, name)
            if not callable(f) or isinstance(f, type):
                continue
            try:
                params = inspect.signature(f).parameters
            except (TypeError, ValueError):
                continue
            c = params.get("chart")
            if c is not None and c.default not in ("paper", inspect.Parameter.empty):
                bad_chart.append(f"{name}: chart={c.default!r}")
            if "steps" in params:
                bad_count.append(name)
    assert not bad_chart, bad_chart
    assert not bad_count, bad_count


MAX_PARAMETERS = 9
# constructors whose keywords are the fields of the type they build (plus the names
# listed here, which are not fields): (type, non-field keywords)
FIELD_CONSTRUCTORS = {"make_robot": ("Robot", {"n_segments"}),
                      "make_scenario": ("Scenario", {"robot", "spheres"})}
# the things several functions take, in the order every public function takes them
ORDER = ("fn", "key", "robot", "robot0", "controller", "gains", "scenario", "box", "anchor", "anchor_box", "q",
         "x_ref", "x_targets", "q0", "options", "progress", "devices")


def _public_functions():
    import inspect

    import pccjax
    import pccjax.identification
    import pccjax.plotting

    for module in (pccjax, pccjax.identification, pccjax.plotting):
        for name in module.__all__:
            f = getattr(module, name)
            if inspect.isfunction(f):
                yield f"{module.__name__}.{name}", name, inspect.signature(f).parameters


def test_public_functions_take_few_parameters_in_one_order():
    """At most MAX_PARAMETERS parameters (option objects hold the rest), but the field
    constructors, each keyword of which (but the listed ones) is a field of the type
    they build; the parameters of ORDER in that order wherever they appear."""
    import dataclasses

    import pccjax

    long, not_fields, order = [], [], []
    for full, name, params in _public_functions():
        if name in FIELD_CONSTRUCTORS:
            kind, extra = FIELD_CONSTRUCTORS[name]
            fields = {f.name for f in dataclasses.fields(getattr(pccjax, kind))}
            not_fields += [f"{name}({k})" for k in params if k not in fields | extra]
        elif len(params) > MAX_PARAMETERS:
            long.append(f"{full}: {len(params)}")
        seen = [k for k in params if k in ORDER]
        if seen != sorted(seen, key=ORDER.index):
            order.append(f"{full}{tuple(seen)}")
    assert not long, f"public functions with over {MAX_PARAMETERS} parameters: {long}"
    assert not not_fields, f"constructor keywords that are not fields: {not_fields}"
    assert not order, f"parameters out of the order {ORDER}: {order}"
