"""Command-line interface: ``pccjax <command>``.

Commands:
  reproduce  run the paper's experiments (Figs. 6-10) on the built-in scenarios
             and write figures and metrics under ``--out`` (default ``results/``).
  feasible   feasible configuration box (Alg. 1, certified) of a scenario file.
  track      a tracking task of the full pipeline (``--task square|box``).
  certify    certify a box written by ``feasible`` (its ``metrics.json``).
  model      evaluate the model of the paper's robot at a configuration.

``reproduce``, ``feasible``, ``track`` and ``certify`` run the scripts of the
repository's ``experiments/`` folder (found next to the package in a clone, in the
installed package as ``pccjax.experiments`` after ``pip install .``, or through
``PCCJAX_EXPERIMENTS``). Executables are kept in JAX's persistent compilation cache
(``~/.cache/pccjax/xla``; ``--no-cache`` or ``PCCJAX_NO_CACHE=1`` turns it off), so a
second run compiles little. Errors in the input give one line on stderr and exit
status 2.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import sys
import tempfile
import time
from pathlib import Path


def write_json_atomic(path: Path, data) -> None:
    """Writes JSON to ``path`` atomically (temporary file in the same folder, then rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as fh:
            json.dump(data, fh, indent=2, sort_keys=True)
            fh.write("\n")
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _parse_q(text: str, n: int):
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise ValueError(f"--q: expected {3 * n} comma-separated numbers, got {text!r}") from None
    if len(values) != 3 * n:
        raise ValueError(f"--q: expected {3 * n} values for a {n}-segment robot, got {len(values)}")
    return values


def _cmd_model(args) -> int:
    import jax

    jax.config.update("jax_enable_x64", not args.float32)
    import jax.numpy as jnp
    import numpy as np

    from pccjax._src.actuation.allocation import admissible_margin
    from pccjax._src.actuation.chambers import steady_state_wrench
    from pccjax._src.model.dynamics import gravity_vector, mass_matrix
    from pccjax._src.model.kinematics import tip_position
    from pccjax._src.model.robot import paper_robot

    robot = paper_robot(mass_scale=args.mass_scale, length_scale=args.length_scale)
    q = jnp.asarray(_parse_q(args.q, robot.n_segments), robot.dtype)
    if not np.all(np.isfinite(np.asarray(q))):
        raise ValueError("--q: values must be finite")
    t0 = time.perf_counter()
    wrench = steady_state_wrench(robot, q)
    margin = admissible_margin(robot, wrench)
    metrics = {
        "dtype": str(np.dtype(robot.dtype)),
        "q": np.asarray(q).tolist(),
        "tip_position": np.asarray(tip_position(robot, q)).tolist(),
        "mass_matrix_eigenvalues": np.linalg.eigvalsh(np.asarray(mass_matrix(robot, q))).tolist(),
        "gravity_vector": np.asarray(gravity_vector(robot, q)).tolist(),
        "steady_state_wrench": np.asarray(wrench).tolist(),
        "admissible_margin": np.asarray(margin).tolist(),
        "holdable": bool(np.all(np.asarray(margin) >= 0)),
        "wall_time_s": time.perf_counter() - t0,
    }
    for key in ("tip_position", "admissible_margin", "holdable"):
        print(f"{key}: {metrics[key]}")
    out = Path(args.out) / "metrics.json"
    write_json_atomic(out, metrics)
    print(f"wrote {out} ({metrics['dtype']})")
    return 0


EXPERIMENTS = ("fig6_workspace", "force_budget", "fig7_obstacles", "fig8_square", "fig9_box", "fig10_timeseries",
               "tentacle_fit")


def experiments_dir() -> Path:
    """The experiments folder: ``$PCCJAX_EXPERIMENTS`` if set, else the repository's
    ``experiments/`` next to the package (a clone), else the copy installed with the
    package (``pccjax.experiments``, from ``pip install .``)."""
    env = os.environ.get("PCCJAX_EXPERIMENTS")
    candidates = [Path(env)] if env else [Path(__file__).resolve().parents[3] / "experiments", _installed_experiments()]
    for d in candidates:
        if d is not None and (d / "_common.py").is_file():
            return d
    raise FileNotFoundError(
        f"experiments folder not found (looked in {', '.join(str(d) for d in candidates if d is not None)}): "
        "reinstall the package (`pip install .` ships them) or set PCCJAX_EXPERIMENTS to a clone's experiments/"
    )


def _installed_experiments() -> Path | None:
    spec = importlib.util.find_spec("pccjax.experiments")
    if spec is None or not spec.submodule_search_locations:
        return None
    return Path(list(spec.submodule_search_locations)[0])


def load_experiment(name: str):
    """Imports ``experiments/<name>.py`` (with ``experiments/`` on ``sys.path``)."""
    d = experiments_dir()
    if str(d) not in sys.path:
        sys.path.insert(0, str(d))
    path = d / f"{name}.py"
    if not path.is_file():
        raise FileNotFoundError(f"no experiment {name!r} ({path})")
    spec = importlib.util.spec_from_file_location(f"pccjax_experiment_{name}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _write_text_atomic(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _fmt(x, spec=".3g"):
    return "-" if x is None else format(x, spec)


def results_table(out: Path, names, summary, dtype, size) -> str:
    """A Markdown table of the main metrics of each experiment (for the README)."""
    rows = [f"Generated by `pccjax reproduce --size {size}` ({dtype}).", "",
            "| experiment | case | result | key metrics |", "|---|---|---|---|"]
    for name in names:
        m = json.loads((out / name / "metrics.json").read_text())
        if name == "fig6_workspace":
            for case, c in m["cases"].items():
                best = c[c["best"]]
                rows.append(f"| {name} | {case} | Alg. 1 paper: {c['paper']['status']}, anchored: "
                            f"{c['anchored']['status']}; grow: {c['grow']['status']} | best ({c['best']}) objective "
                            f"{_fmt(best['objective'])}, workspace {_fmt(c['workspace_volume_m3'])} m^3, needs "
                            f"{_fmt(c.get('max_force_N'))} N; "
                            f"{_fmt(c['feasible_fraction_of_limits']['fraction'])} of I_q feasible |")
            claim = m.get("claims", {}).get("paper: x10 mass reaches a much smaller area", {})
            at = claim.get("at_force_bound")
            if at:
                rows.append(f"| {name} | x10 mass claim | unbounded: {claim['holds']}; at {_fmt(at['force_bound_N'])} "
                            f"N: {at['holds']} | certified workspace at {_fmt(at['force_bound_N'])} N: nominal "
                            f"{_fmt(at['nominal_volume_m3'])} m^3, x10 {_fmt(at['mass_x10_volume_m3'])} m^3 |")
        elif name == "force_budget":
            for robot, r in m["robots"].items():
                bounds = m.get("bound_labels", list(r["bounds"]))  # JSON objects lose their order
                frac = ", ".join(f"{_fmt(r['bounds'][b]['feasible_fraction'])}" for b in bounds)
                boxes = [r["bounds"][b]["box"] for b in bounds]
                vol = ", ".join("none" if x["status"] != "found" else
                                f"{_fmt(x['workspace_volume_m3'])}{'' if x['certified'] else '*'}" for x in boxes)
                force = ", ".join(_fmt(x["max_force_N"]) for x in boxes)
                rows.append(f"| {name} | {robot} | bounds {' / '.join(bounds)} | feasible fraction {frac}; "
                            f"box workspace {vol} m^3 (* not certified); box needs {force} N |")
        elif name == "fig7_obstacles":
            body = m.get("body_mode", {})
            cases = [(case, c, "") for case, c in m["scenarios"].items()]
            cases += [(case, c, f", body r = {_fmt(body.get('radius_m'))} m") for case, c in
                      body.get("scenarios", {}).items()]
            for case, c, mode in cases:
                cert = c.get("certification") or {}
                rejected = "".join(f"; {r['method']} box ({_fmt(r['objective'])}) rejected, min margin "
                                   f"{_fmt(r['min_margin'])}" for r in c.get("rejected", []))
                dense = c.get("dense_clearance") or {}
                tube = f", dense tube clearance {_fmt(dense.get('min_body_m'))} m" if "dense_clearance" in c else ""
                rows.append(f"| {name} | {case}{mode} | {c['status']} ({c.get('method', '-')}), certified: "
                            f"{cert.get('certified', '-')}{rejected} | "
                            f"objective {_fmt(c['objective'])}, min margin {_fmt(cert.get('min_margin'))}, "
                            f"workspace {_fmt(c['workspace_volume_m3'])} m^3{tube} |")
        elif name in ("fig8_square", "fig9_box"):
            extra = f", min clearance {_fmt(m.get('min_clearance_m'))} m" if name == "fig9_box" else ""
            if name == "fig9_box" and "box_dense_clearance" in m:
                body = m.get("body_mode", {})
                extra += (f"; box's dense tube clearance {_fmt(m['box_dense_clearance']['min_body_m'])} m"
                          f" (centreline {_fmt(m['box_dense_clearance']['min_centreline_m'])} m); body mode: "
                          f"{body.get('status', 'skipped' if 'skipped' in body else '-')}")
            rows.append(f"| {name} | quintic | {m['status']} | RMS tip error {_fmt(m.get('rms_tip_error_m'))} m, "
                        f"max {_fmt(m.get('max_tip_error_m'))} m, max f {_fmt(m.get('max_chamber_force_N'))} N"
                        f"{extra} |")
        elif name == "tentacle_fit":
            rows.append(f"| {name} | {m['segments']} segments, {len(m['records'])} records | {m['status']} | "
                        f"marker RMS {', '.join(_fmt(x) for x in m['rms_after_cm'])} cm (nominal "
                        f"{', '.join(_fmt(x) for x in m['rms_before_cm'])}; SoRoMoX "
                        f"{', '.join(_fmt(x) for x in m['soromox_rms_cm']['after'])}), E {_fmt(m['fitted']['E_Pa'])} Pa, "
                        f"density {_fmt(m['fitted']['density_kg_m3'])} kg/m^3 |")
        elif name == "fig10_timeseries":
            for task, t in m["tasks"].items():
                for profile in ("linear", "quintic"):
                    r = t.get(profile, {})
                    rows.append(f"| {name} | {task}, {profile} | max f {_fmt(r.get('max_chamber_force_N'))} N | "
                                f"RMS tip error {_fmt(r.get('rms_tip_error_m'))} m, largest force step "
                                f"{_fmt(r.get('max_force_change_per_step_N'))} N |")
    return "\n".join(rows) + "\n"


def _setup(args) -> str:
    import jax

    from pccjax._src.app.cache import enable_compilation_cache

    jax.config.update("jax_enable_x64", not args.float32)
    if not getattr(args, "no_cache", False):
        enable_compilation_cache()
    return "float32" if args.float32 else "float64"


def _cmd_reproduce(args) -> int:
    names = EXPERIMENTS if not args.only else tuple(args.only.split(","))
    for name in names:
        if name not in EXPERIMENTS:
            raise ValueError(f"--only: unknown experiment {name!r} (choose from {', '.join(EXPERIMENTS)})")
    dtype = _setup(args)
    experiments_dir()  # a missing folder fails here, before any output
    summary = {}
    previous = Path(args.out) / "summary.json"
    if args.only and previous.exists():  # a subset rerun keeps the other experiments' entries
        try:
            old = json.loads(previous.read_text())
        except (OSError, ValueError):
            old = {}
        if old.get("dtype") == dtype and old.get("size") == args.size:
            summary = {k: v for k, v in old.get("experiments", {}).items() if k in EXPERIMENTS}
    for name in names:
        t = time.perf_counter()
        print(f"[{name}] running ({args.size}, {dtype}) ...", file=sys.stderr, flush=True)
        metrics = load_experiment(name).run(Path(args.out) / name, seed=args.seed, size=args.size)
        summary[name] = {"status": metrics.get("status", "ok"), "wall_time_s": time.perf_counter() - t}
        print(f"[{name}] {summary[name]['status']} in {summary[name]['wall_time_s']:.1f} s", file=sys.stderr)
    write_json_atomic(Path(args.out) / "summary.json", {"dtype": dtype, "size": args.size, "experiments": summary})
    done = [n for n in EXPERIMENTS if n in summary]
    walls = ", ".join(f"{n} {summary[n]['wall_time_s']:.0f} s" for n in done)
    _write_text_atomic(Path(args.out) / "summary.md", results_table(Path(args.out), done, summary, dtype, args.size)
                       + f"\nWall time of each experiment (compiling included): {walls}.\n")
    print(f"wrote {Path(args.out)}/<experiment>/metrics.json and figures; summary in {Path(args.out) / 'summary.json'}")
    return 0


def _cmd_feasible(args) -> int:
    _setup(args)
    if not Path(args.scenario).is_file():
        raise FileNotFoundError(f"--scenario: no such file: {args.scenario}")
    metrics = load_experiment("feasible_scenario").run_file(
        Path(args.scenario), Path(args.out), seed=args.seed, size=args.size
    )
    print(f"{metrics['status']}: objective {metrics['objective']}; wrote {Path(args.out) / 'metrics.json'}")
    return 0


def _cmd_track(args) -> int:
    _setup(args)
    name = {"square": "fig8_square", "box": "fig9_box"}[args.task]
    metrics = load_experiment(name).run(Path(args.out), seed=args.seed, size=args.size)
    print(f"{args.task}: status {metrics.get('status', 'ok')}; wrote {Path(args.out) / 'metrics.json'}")
    return 0


def _cmd_certify(args) -> int:
    _setup(args)
    for flag, path in (("--scenario", args.scenario), ("--box", args.box)):
        if not Path(path).is_file():
            raise FileNotFoundError(f"{flag}: no such file: {path}")
    metrics = load_experiment("feasible_scenario").certify_file(
        Path(args.scenario), Path(args.box), Path(args.out), seed=args.seed, n_samples=args.samples
    )
    print(f"certified: {metrics['certified']}, min margin {metrics['min_margin']:.3e}; "
          f"wrote {Path(args.out) / 'metrics.json'}")
    return 0


def _common_flags(p, out):
    p.add_argument("--out", default=out, help=f"output folder (default {out})")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--float32", action="store_true", help="single precision (default float64)")
    p.add_argument("--no-cache", action="store_true",
                   help="do not use the persistent compilation cache (default: on, in ~/.cache/pccjax/xla, "
                        "or $PCCJAX_CACHE_DIR; PCCJAX_NO_CACHE=1 also turns it off)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="pccjax", description="PCC soft-robot model and control (JAX).")
    sub = parser.add_subparsers(dest="command", required=True)
    m = sub.add_parser("model", help="evaluate the paper robot's model at a configuration")
    m.add_argument("--q", default="0.0,0.4,-0.3,0.0,0.4,-0.3,0.0,0.4,-0.3",
                   help="configuration phi,theta,dL per segment (comma-separated)")
    m.add_argument("--mass-scale", type=float, default=1.0)
    m.add_argument("--length-scale", type=float, default=1.0)
    m.add_argument("--out", default="results/model")
    m.add_argument("--float32", action="store_true")
    m.set_defaults(func=_cmd_model)

    r = sub.add_parser("reproduce", help="the paper's experiments (Figs. 6-10), built-in scenarios")
    _common_flags(r, "results")
    r.add_argument("--size", choices=("small", "full"), default="full")
    r.add_argument("--only", default="", help="comma-separated subset of " + ",".join(EXPERIMENTS))
    r.set_defaults(func=_cmd_reproduce)

    f = sub.add_parser("feasible", help="certified feasible box of a scenario file (TOML)")
    f.add_argument("--scenario", required=True)
    _common_flags(f, "results/feasible")
    f.add_argument("--size", choices=("small", "full"), default="full")
    f.set_defaults(func=_cmd_feasible)

    t = sub.add_parser("track", help="tracking task: IK -> trajectory -> controller -> allocation -> plant")
    t.add_argument("--task", choices=("square", "box"), required=True)
    _common_flags(t, "results/track")
    t.add_argument("--size", choices=("small", "full"), default="full")
    t.set_defaults(func=_cmd_track)

    c = sub.add_parser("certify", help="certify the box in a metrics.json written by `feasible`")
    c.add_argument("--scenario", required=True)
    c.add_argument("--box", required=True, help="metrics.json with lower and upper")
    c.add_argument("--samples", type=int, default=10**6)
    _common_flags(c, "results/certify")
    c.set_defaults(func=_cmd_certify)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # argparse already printed its one-line usage error
        return int(e.code or 0)
    try:
        return args.func(args)
    except (ValueError, FileNotFoundError, OSError) as exc:
        print(f"pccjax {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
