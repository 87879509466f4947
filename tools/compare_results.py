"""Compares two runs of the main job (``pccjax reproduce``): every number of every
``<experiment>/metrics.json`` and ``summary.json``, wall times and the machine aside.

    python tools/compare_results.py results /tmp/new_results [--rtol 1e-9] [--atol 0]
        [--rename q_lb=lower ...]

``--rename OLD=NEW`` reads a key OLD of the old run as NEW (a renamed field: the numbers
under it are still compared).

Prints one line per difference (path, old, new, relative difference) and a summary;
exit status 0 when every number agrees within the tolerances and nothing is missing
on either side, 1 otherwise, 2 on bad arguments. Strings and booleans must be equal.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

IGNORED = {"wall_time_s", "machine"}  # what changes from one run to the next


def _leaves(d, path="", rename=None):
    rename = rename or {}
    if isinstance(d, dict):
        for k, v in d.items():
            if k not in IGNORED:
                yield from _leaves(v, f"{path}/{rename.get(k, k)}", rename)
    elif isinstance(d, list):
        for i, v in enumerate(d):
            yield from _leaves(v, f"{path}[{i}]", rename)
    else:
        yield path, d


def _close(a, b, rtol, atol) -> bool:
    if isinstance(a, bool) or isinstance(b, bool) or not isinstance(a, (int, float)) or not isinstance(b, (int, float)):
        return a == b
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    if math.isinf(a) or math.isinf(b):
        return a == b
    return abs(a - b) <= atol + rtol * max(abs(a), abs(b))


def compare(old: Path, new: Path, rtol: float, atol: float, label: str = "", rename=None) -> list[str]:
    """The differences between the runs in ``old`` and ``new``, one line each (paths
    prefixed by ``label``; ``rename``: {old key: new key} applied to ``old``'s keys)."""
    out = []
    files = sorted({p.relative_to(old) for p in old.rglob("*.json")} | {p.relative_to(new) for p in new.rglob("*.json")})
    for rel in files:
        a, b = old / rel, new / rel
        rel = f"{label}{rel.as_posix()}"
        if not a.is_file() or not b.is_file():
            out.append(f"{rel}: only in {new if b.is_file() else old}")
            continue
        la, lb = dict(_leaves(json.loads(a.read_text()), rename=rename)), dict(_leaves(json.loads(b.read_text())))
        for key in sorted(set(la) | set(lb)):
            if key not in la or key not in lb:
                out.append(f"{rel}{key}: only in {new if key in lb else old}")
            elif not _close(la[key], lb[key], rtol, atol):
                x, y = la[key], lb[key]
                rel_d = (f" (rel {abs(x - y) / max(abs(x), abs(y)):.2e})"
                         if isinstance(x, (int, float)) and isinstance(y, (int, float)) and max(abs(x), abs(y)) > 0
                         and not isinstance(x, bool) else "")
                out.append(f"{rel}{key}: {x!r} -> {y!r}{rel_d}")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python tools/compare_results.py", description=__doc__.splitlines()[0])
    ap.add_argument("old", type=Path)
    ap.add_argument("new", type=Path)
    ap.add_argument("--rtol", type=float, default=0.0, help="relative tolerance (default 0: equal)")
    ap.add_argument("--atol", type=float, default=0.0)
    ap.add_argument("--only", default="", help="comma-separated experiments (sub-folders) to compare")
    ap.add_argument("--rename", action="append", default=[], metavar="OLD=NEW",
                    help="read the old run's key OLD as NEW (repeatable)")
    args = ap.parse_args(argv)
    if any(r.count("=") != 1 or not all(r.split("=")) for r in args.rename):
        print(f"compare_results: --rename expects OLD=NEW, got {args.rename}", file=sys.stderr)
        return 2
    rename = dict(r.split("=") for r in args.rename)
    for d in (args.old, args.new):
        if not d.is_dir():
            print(f"compare_results: no such folder: {d}", file=sys.stderr)
            return 2
    names = [n for n in args.only.split(",") if n]
    pairs = [(args.old / n, args.new / n, f"{n}/") for n in names] if names else [(args.old, args.new, "")]
    diffs = [line for a, b, label in pairs for line in compare(a, b, args.rtol, args.atol, label, rename)]
    for line in diffs:
        print(line)
    print(f"{len(diffs)} difference(s) between {args.old} and {args.new} (rtol {args.rtol:g}, atol {args.atol:g}; "
          f"ignored: {', '.join(sorted(IGNORED))})")
    return 1 if diffs else 0


if __name__ == "__main__":
    raise SystemExit(main())
