"""The README's generated blocks: every result and timing in README.md comes from a file.

A block is delimited by two HTML comments on their own lines::

    <!-- generated:NAME -->
    ...text written by `pccjax readme`...
    <!-- /generated:NAME -->

and its text is a function of files only (no clock, no machine state):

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
what the files give (``pccjax readme --check``). :func:`prose` is the README without
its generated blocks and code, for the test that no result is typed by hand.
"""

from __future__ import annotations

import json
import math
import os
import re
import tempfile
from dataclasses import dataclass
from pathlib import Path

BLOCK = re.compile(r"^<!-- generated:(?P<name>[a-z0-9-]+) -->\n(?P<body>.*?)^<!-- /generated:(?P=name) -->$",
                   re.M | re.S)
OPEN = re.compile(r"^<!-- (/?)generated:([a-z0-9-]+) -->$", re.M)


@dataclass(frozen=True)
class Sources:
    """Where the blocks' files are (paths relative to the current directory)."""

    results: Path = Path("results")
    small: Path | None = None  # default: <results>/small
    bench: Path = Path("benchmarks/results")

    @property
    def small_dir(self) -> Path:
        return self.small if self.small is not None else self.results / "small"


class ReadmeError(ValueError):
    """A README or source file the generator cannot use (a one-line message)."""


# ---------------------------------------------------------------------------- formatting


def _g(x, spec=".3g") -> str:
    if x is None:
        return "-"
    if isinstance(x, float) and math.isinf(x):
        return "inf" if x > 0 else "-inf"
    if spec == ".3g" and isinstance(x, (int, float)) and 1e3 <= abs(x) < 1e9:
        return f"{float(format(x, '.3g')):.0f}"  # 2180, not 2.18e+03
    return format(x, spec)


def _num(x) -> str:
    """A benchmark figure: thousands separators for large values, 3 significant digits else."""
    if x is None:
        return "-"
    if isinstance(x, bool):
        return str(x)
    if isinstance(x, (int, float)) and math.isfinite(x) and (abs(x) >= 1e4 or float(x).is_integer()):
        return f"{x:,.0f}"
    return _g(x)


def _mm(x) -> str:
    return "-" if x is None else f"{_g(x * 1e3)} mm"


def _duration(s: float) -> str:  # whole seconds first: 299.6 s is 5 min 00 s, not 4 min 60 s
    return f"{round(s) // 60} min {round(s) % 60:02d} s" if round(s) >= 60 else f"{s:.0f} s"


def _range(values, fmt=_g, unit="") -> str:
    vals = [v for v in values if v is not None]
    if not vals:
        return "-"
    lo, hi = min(vals), max(vals)
    u = f" {unit}" if unit else ""
    return f"{fmt(lo)}{u}" if fmt(lo) == fmt(hi) else f"{fmt(lo)}-{fmt(hi)}{u}"


def _get(data: dict, path: str, where: str):
    cur = data
    for part in path.split("/"):
        if not isinstance(cur, dict) or part not in cur:
            raise ReadmeError(f"{where}: no {path!r} (the experiment changed: update pccjax/_readme.py)")
        cur = cur[part]
    return cur


def _load(path: Path):
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        return None
    except json.JSONDecodeError as exc:
        raise ReadmeError(f"{path}: not valid JSON ({exc})") from None


# ---------------------------------------------------------------------------- results


def _run_names(summary: dict) -> list[str]:
    from .cli import EXPERIMENTS

    done = summary.get("experiments", {})
    return [n for n in EXPERIMENTS if n in done] + sorted(n for n in done if n not in EXPERIMENTS)


def _results_table(folder: Path, size: str) -> str:
    from .cli import results_table

    summary = _load(folder / "summary.json")
    how = "pccjax reproduce" + ("" if size == "full" else f" --size {size} --out {folder.as_posix()}")
    if summary is None:
        return f"Not generated: no `{folder.as_posix()}/summary.json` (run `{how}`).\n"
    if summary.get("size") != size:
        raise ReadmeError(f"{folder}/summary.json: size {summary.get('size')!r}, the README's block wants {size!r}")
    names = _run_names(summary)
    try:
        return results_table(folder, names, summary, summary["dtype"], size)
    except (KeyError, TypeError, FileNotFoundError) as exc:
        raise ReadmeError(f"{folder}: results_table failed ({type(exc).__name__}: {exc})") from None


def _run_line(folder: Path, size: str) -> str:
    summary = _load(folder / "summary.json")
    if summary is None:
        return f"Not generated: no `{folder.as_posix()}/summary.json`.\n"
    names = _run_names(summary)
    exp = summary["experiments"]
    first = _load(folder / names[0] / "metrics.json") or {}
    mach = first.get("machine", {})
    total = sum(exp[n]["wall_time_s"] for n in names)
    per = ", ".join(f"{n} {exp[n]['wall_time_s']:.0f} s" for n in names)
    seed = first.get("seed", "-")
    return (f"This run: `{folder.as_posix()}/`, size {size}, seed {seed}, {summary['dtype']}, jax "
            f"{mach.get('jax', '-')} on {mach.get('cpu_count', '-')} CPUs; experiment wall time "
            f"{_duration(total)} in all ({per}; compiling included, as recorded in `summary.json`).\n")


def block_results_run(src: Sources) -> str:
    text = _run_line(src.results, "full")
    m8 = _load(src.results / "fig8_square" / "metrics.json")
    m7 = _load(src.results / "fig7_obstacles" / "metrics.json")
    if m8 is not None:
        horizon = _get(m8, "steps", "fig8_square") * _get(m8, "dt_s", "fig8_square")
        text += (f"Tracking errors are RMS over the whole simulated horizon ({_g(horizon)} s, "
                 f"dt = {_g(m8['dt_s'] * 1e3)} ms; the last waypoint is held after the path ends).")
    if m7 is not None:
        dense = _get(m7, "scenarios/fig7_b/dense_clearance", "fig7_obstacles")
        text += (f" \"dense tube clearance\": the smallest clearance of a tube of radius {_g(dense['radius_m'])} m "
                 f"around {dense['points_per_segment']} backbone points per segment over "
                 f"{dense['n_configurations']} configurations of the box (negative: the box lets the body into "
                 "an obstacle).")
    return text.rstrip() + "\n"


def block_results_full(src: Sources) -> str:
    return _results_table(src.results, "full")


def block_results_small(src: Sources) -> str:
    table = _results_table(src.small_dir, "small")
    if table.startswith("Not generated"):
        return table
    return _run_line(src.small_dir, "small") + "\n" + table


# ---------------------------------------------------------------------------- findings


def _metrics(src: Sources, name: str) -> dict | None:
    return _load(src.results / name / "metrics.json")


def _finding_fig6(m: dict) -> list[str]:
    w = "fig6_workspace"
    cases = _get(m, "cases", w)
    paper = {c: _get(cases, f"{c}/paper/status", w) for c in cases}
    out = ["Alg. 1 in the paper's sampling mode: " + ", ".join(f"{c} {s}" for c, s in paper.items())
           + f" (budget {_get(m, 'budget/n_trials', w)} trials x {_get(m, 'budget/n_check', w)} checks)."]
    parts = []
    for c in cases:
        a, g = cases[c]["anchored"], cases[c]["grow"]
        s = f"{c}: anchored Alg. 1 {a['status']}"
        if a.get("objective") is not None:
            s += f" (objective {_g(a['objective'])})"
        s += f", growth {g['status']}"
        if g.get("objective") is not None:
            s += f" (objective {_g(g['objective'])}, {g['n_evaluated']} configurations evaluated)"
        best = cases[c].get("best")
        if best and best not in ("grow", "anchored", "paper"):
            s += f"; best: {best} (objective {_g(cases[c][best].get('objective'))})"
        parts.append(s)
    out.append("Anchored at the target configuration and grown face by face (`grow_box`): " + "; ".join(parts) + ".")
    return out


def _finding_fig7_cost(m: dict) -> str:
    w = "fig7_obstacles"
    sc = _get(m, "scenarios", w)
    a = [sc[c]["alg1"]["n_evaluated"] for c in sc]
    g = [sc[c]["grow"]["n_evaluated"] for c in sc]
    ta = [sc[c]["alg1"]["wall_time_s"] for c in sc]
    tg = [sc[c]["grow"]["wall_time_s"] for c in sc]
    ratio = [gi / ai for gi, ai in zip(g, a) if ai]
    budget = _range([sc[c]["grow"]["budget"] for c in sc], str)
    nominal = _range([sc[c]["budget"]["n_trials"] * sc[c]["budget"]["n_check"] for c in sc], str)
    return (f"Work done in Fig. 7 (every configuration each search evaluated, its `n_evaluated`): anchored Alg. 1 "
            f"(nominal budget {nominal} checks) evaluated {_range(a, str)} configurations in "
            f"{_range(ta, unit='s')}; `grow_box` (budget {budget}) evaluated {_range(g, str)} in "
            f"{_range(tg, unit='s')}, {_range(ratio, lambda x: f'{x:.2g}')} times as many as Alg. 1 "
            "(wall times of first calls include compiling).")


def _finding_fig7_cert(m: dict) -> str:
    w = "fig7_obstacles"
    rows = []
    n_rej = 0
    for c, s in _get(m, "scenarios", w).items():
        cert = s.get("certification") or {}
        n_rej += len(s.get("rejected", []))
        if not cert:
            rows.append(f"{c}: {s['status']}, not certified")
            continue
        clear = cert.get("clearance_margin_m")
        rows.append(f"{c}: {s['method']} box, objective {_g(s['objective'])}, certified {cert['certified']} "
                    f"(actuation margin {_g(cert.get('actuation_margin_Nm'))} N m"
                    + (f", clearance margin {_g(clear)} m" if clear is not None else ", no obstacle") + ")")
    first = next(iter(m["scenarios"].values())).get("certification") or {}
    return (f"Certification ({first.get('n_samples', '-')} samples, {first.get('n_points', '-')} points (corners, "
            f"face centres, aligned points), then a gradient search) of the Fig. 7 boxes: " + "; ".join(rows)
            + f". Boxes rejected and replaced: {n_rej}.")


def _finding_x10(m6: dict, mb: dict | None) -> str:
    w = "fig6_workspace"
    x10, nom = _get(m6, "cases/mass_x10", w), _get(m6, "cases/nominal", w)
    claim = _get(m6, "claims/paper: x10 mass reaches a much smaller area", w)
    margin = x10["target_configuration_actuation_margin_Nm"]
    at = claim.get("at_force_bound") or {}
    th = x10.get("theta_range_rad") or [[None, None]]
    s = (f"Mass x10: the target configuration's actuation margins are {', '.join(_g(v) for v in margin)} N m per "
         f"segment ({'negative: not holdable with vacuum chambers at any force' if min(margin) < 0 else 'holdable'}); "
         f"{_g(x10['feasible_fraction_of_limits']['fraction'])} of the samples of `I_q` are feasible (nominal "
         f"{_g(nom['feasible_fraction_of_limits']['fraction'])}). Unbounded, the x10 box grown from its best sample "
         f"(theta_1 in {_g(th[0][0])}-{_g(th[0][1])} rad) has a tip workspace of {_g(claim['mass_x10_volume_m3'])} "
         f"m^3 against the nominal {_g(claim['nominal_volume_m3'])} m^3 and needs up to "
         f"{_g(claim['mass_x10_max_force_N'])} N per chamber against {_g(claim['nominal_max_force_N'])} N: the "
         f"paper's \"much smaller\" ({claim['criterion']}) {'holds' if claim['holds'] else 'does not hold'} "
         "unbounded.")
    if at:
        s += (f" At a chamber bound of {_g(at['force_bound_N'])} N it {'holds' if at['holds'] else 'does not hold'}: "
              f"feasible fraction {_g(at['mass_x10_feasible_fraction'])} (x10) against "
              f"{_g(at['nominal_feasible_fraction'])} (nominal), certified workspace {_g(at['mass_x10_volume_m3'])} "
              f"against {_g(at['nominal_volume_m3'])} m^3.")
    return s


def _finding_force_budget(m: dict) -> str:
    w = "force_budget"
    robots = _get(m, "robots", w)
    labels = _get(m, "bound_labels", w)
    parts = []
    for name, r in robots.items():
        q = r.get("max_force_of_feasible_N", {})
        parts.append(f"{name}: of the samples feasible unbounded, half need more than {_g(q.get('q50'))} N, a "
                     f"tenth more than {_g(q.get('q90'))} N, the largest {_g(q.get('q100'))} N")
    nom = robots.get("nominal", {})
    straight = nom.get("target_configuration_max_force_N")
    s = (f"Force budget ({_get(m, 'budget/n_samples', w)} samples of `I_q` for every bound of "
         f"{', '.join(labels)}): " + "; ".join(parts) + ".")
    if straight:
        s += f" The nominal target configuration's segments need {', '.join(_g(v) for v in straight)} N."
    boxes = []
    for name, r in robots.items():
        for b in labels:
            box = r["bounds"][b]["box"]
            if box["status"] != "found":
                continue
            cert = box.get("certification") or {}
            boxes.append(f"{name} at {b}: {_g(box['workspace_volume_m3'])} m^3, needing {_g(box['max_force_N'])} N, "
                         + ("certified" if box["certified"] else
                            f"not certified (min margin {_g(cert.get('min_margin'))})"))
    if boxes:
        s += " Boxes found: " + "; ".join(boxes) + "."
    agree = m.get("claims", {}).get("max_force agrees with the verdict at every finite bound")
    if agree is not None:
        s += (" At every finite bound the verdict "
              + ("equals" if agree else "does NOT always equal")
              + " \"feasible unbounded and `max_force` <= bound\" on every sample.")
    return s


def _finding_dense(m7: dict, m9: dict | None) -> str:
    w = "fig7_obstacles"
    rows = []
    for c, s in _get(m7, "scenarios", w).items():
        d = s.get("dense_clearance")
        if not d:
            continue
        if d.get("min_body_m") is None:
            rows.append(f"{c}: no obstacle")
            continue
        rows.append(f"{c}: centreline {_g(d['min_centreline_m'])} m, tube {_g(d['min_body_m'])} m, "
                    f"{_g(100 * d['fraction_colliding'], '.2g')} % of its configurations with the tube in an obstacle")
    s = "Dense check of the points-mode boxes (smallest clearance): " + "; ".join(rows)
    if m9 is not None and "box_dense_clearance" in m9:
        d = m9["box_dense_clearance"]
        s += (f"; Fig. 9's box: centreline {_g(d['min_centreline_m'])} m, tube {_g(d['min_body_m'])} m, "
              f"{_g(100 * d['fraction_colliding'], '.2g')} %")
    s += "."
    body = m7.get("body_mode")
    if body:
        st = []
        for c, b in body.get("scenarios", {}).items():
            cert = b.get("certification") or {}
            st.append(f"{c} {b['status']}" + (f" (objective {_g(b['objective'])}, certified {cert.get('certified')}, "
                                               f"min margin {_g(cert.get('min_margin'))}, {b.get('repairs', 0)} cuts)"
                                               if b.get("objective") is not None else ""))
        if m9 is not None and "body_mode" in m9:
            st.append(f"Fig. 9 {m9['body_mode'].get('status', 'skipped')}")
        s += (f" Body clearance (radius {_g(body.get('radius_m'))} m, {body.get('body_points')} points per segment), "
              "on the same keys: " + "; ".join(st) + ".")
    return s


def _finding_tracking(m8: dict | None, m9: dict | None, m10: dict | None) -> str:
    parts = []
    if m8 is not None:
        claims = m8.get("claims", {})
        reached = claims.get("every IK target reached (1e-6 m)")
        parts.append(f"Fig. 8: every corner reached by the IK: {reached}; RMS tip error {_mm(m8['rms_tip_error_m'])} "
                     f"(max {_mm(m8['max_tip_error_m'])}); chamber forces <= 0 at every step: "
                     f"{claims.get('every chamber force <= 0 at every step')}")
    if m10 is not None:
        steps = []
        for task, t in _get(m10, "tasks", "fig10_timeseries").items():
            lin, qu = t.get("linear", {}), t.get("quintic", {})
            steps.append(f"{task}: {_g(lin.get('max_force_change_per_step_N'))} N (linear) against "
                         f"{_g(qu.get('max_force_change_per_step_N'))} N (quintic; removes the spikes: "
                         f"{t.get('quintic_removes_spikes', '-')})")
        parts.append("largest force change per step, " + "; ".join(steps))
    if m9 is not None:
        parts.append(f"Fig. 9: RMS tip error {_mm(m9['rms_tip_error_m'])}; smallest clearance of the check points "
                     f"{_g(m9.get('min_clearance_m'))} m, of the dense backbone "
                     f"{_g(m9.get('min_backbone_clearance_m'))} m")
    return "Tracking: " + "; ".join(parts) + "." if parts else "Tracking: not generated."


def _bullets(lines) -> str:
    return "".join(f"- {line}\n" for line in lines)


def _findings(name: str, needs: tuple, make):
    """A findings block: ``make(*metrics)`` from the full-size metrics of ``needs`` (the
    first one required)."""

    def block(src: Sources) -> str:
        ms = [_metrics(src, n) for n in needs]
        if ms[0] is None:
            return f"- Not generated: no `{(src.results / needs[0]).as_posix()}/metrics.json`.\n"
        out = make(*ms)
        return _bullets(out if isinstance(out, list) else [out])

    block.__name__ = f"block_findings_{name}"
    return block


block_findings_search = _findings(
    "search", ("fig6_workspace", "fig7_obstacles"),
    lambda m6, m7: _finding_fig6(m6) + ([_finding_fig7_cost(m7)] if m7 is not None else []))
block_findings_certification = _findings("certification", ("fig7_obstacles",), _finding_fig7_cert)
block_findings_mass = _findings("mass", ("fig6_workspace", "force_budget"), _finding_x10)
block_findings_force = _findings("force", ("force_budget",), _finding_force_budget)
block_findings_dense = _findings("dense", ("fig7_obstacles", "fig9_box"), _finding_dense)
block_findings_tracking = _findings("tracking", ("fig8_square", "fig9_box", "fig10_timeseries"), _finding_tracking)


# ---------------------------------------------------------------------------- main job, benchmarks


def _cpu(f: dict, run: str) -> str:
    v = f.get(f"{run}_cpu_s")
    return "-" if v is None else _duration(v)


def block_main_job(src: Sources) -> str:
    path = src.bench / "main_job.json"
    d = _load(path)
    if d is None:
        return ("Main job on a fresh clone: not measured (`python benchmarks/bench_main_job.py` writes "
                f"`{path.as_posix()}`).\n")
    f = {k: v["value"] for k, v in d["figures"].items()}
    mach = d["machine"]
    load = _range([f.get(f"{r}_load_before") for r in ("no_cache", "first", "warm")]
                  + [f.get(f"{r}_load_after") for r in ("no_cache", "first", "warm")], lambda x: f"{x:.1f}")
    return (f"The main job on a fresh clone (`benchmarks/bench_main_job.py`, commit {d['commit'][:10]}, "
            f"{d['time'][:10]}): {_duration(f['no_cache_wall_s'])} with the compilation cache off (`--no-cache`), "
            f"{_duration(f['first_wall_s'])} on a first run (cache on, empty), {_duration(f['warm_wall_s'])} with "
            f"the cache warm (wall times; CPU time of the run's processes {_cpu(f, 'no_cache')}, {_cpu(f, 'first')}, "
            f"{_cpu(f, 'warm')}); {mach['cpu_count']} CPUs ({mach.get('cpu_model', mach.get('processor'))}), "
            f"{d['dtype']}, 1-minute load average {load} around the runs (the machine was shared with other jobs "
            f"when the load exceeds {mach['cpu_count']}). Results equal across the runs: "
            f"{d['checks'].get('results_equal_across_runs')}.\n")


def _machine_short(d: dict) -> str:
    m = d.get("machine", {})
    s = (f"{m.get('cpu_count', '-')} CPUs ({m.get('cpu_model', m.get('processor', '-'))}), load average "
         f"{_g(m.get('load_average_1min'))} at the start, jax {m.get('jax', '-')}")
    if m.get("xla_flags"):
        s += f", `XLA_FLAGS={m['xla_flags']}`"
    return s


def _ratio_rows(d: dict, only=None) -> list[str]:
    fig = d.get("figures", {})
    rows = []
    for key, r in d.get("ratios", {}).items():
        if only is not None and not only(key):
            continue
        num, base = fig.get(r["numerator"], {}), fig.get(r["baseline"], {})
        rows.append(f"| {key} | {_g(r['value'])}x | {r['numerator']} ({_num(num.get('value'))} {num.get('unit', '')}) / "
                    f"{r['baseline']} ({_num(base.get('value'))} {base.get('unit', '')}) | {r['same_work']} |")
    return rows


def _check_text(v) -> str:
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return _g(v, ".2g")
    if isinstance(v, dict):
        return ", ".join(f"{k}: {_check_text(x)}" for k, x in v.items())
    return str(v)


def _generic(d: dict, skip_figure=lambda k: False) -> list[str]:
    used = {r[k] for r in d.get("ratios", {}).values() for k in ("numerator", "baseline")}
    rows = ["| figure | value | what |", "|---|---|---|"]
    for key, f in d.get("figures", {}).items():
        if key in used or skip_figure(key):
            continue
        rows.append(f"| {key} | {_num(f['value'])} {f.get('unit', '')} | {f.get('what', '')} |")
    if len(rows) == 2:
        rows = []
    ratios = _ratio_rows(d)
    if ratios:
        rows += ([""] if rows else []) + ["| ratio | value | numerator / baseline | same work |", "|---|---|---|---|"]
        rows += ratios
    checks = d.get("checks", {})
    if checks:
        rows += ["", "Checks: " + "; ".join(f"{k}: {_check_text(v)}" for k, v in checks.items()) + "."]
    return rows


def _bench_model(d: dict) -> list[str]:
    fig = {k: v["value"] for k, v in d.get("figures", {}).items()}
    rat = {k: v["value"] for k, v in d.get("ratios", {}).items()}
    cases = [k[: -len("_jax_one_device_us")] for k in fig if k.endswith("_jax_one_device_us")]
    unit = "us per configuration"
    rows = [f"| function | JAX one device | JAX all cores | NumPy fast | NumPy fast / JAX one device | "
            f"NumPy fast / JAX all cores | the same by CPU time, one device | compile (all cores) | target met |",
            "|---|---|---|---|---|---|---|---|---|"]
    for c in cases:
        def r(k):
            v = rat.get(f"{c}_{k}")
            return "-" if v is None else f"{_g(v)}x"
        rows.append(f"| {c} | {_g(fig.get(c + '_jax_one_device_us'))} | {_g(fig.get(c + '_jax_all_cores_us'))} | "
                    f"{_g(fig.get(c + '_numpy_fast_us'))} | {r('numpy_fast_over_jax_one_device')} | "
                    f"{r('numpy_fast_over_jax_all_cores')} | {r('numpy_fast_cpu_over_jax_one_device_cpu')} | "
                    f"{_g(fig.get(c + '_compile_s'))} s | {_check_text(d.get('checks', {}).get(c + '_target', '-'))} |")
    what = d.get("figures", {})
    any_case = cases[0] if cases else ""
    rows += ["", f"Times in {unit}. JAX one device: {what.get(any_case + '_jax_one_device_us', {}).get('what', '-')}; "
             f"all cores: {what.get(any_case + '_jax_all_cores_us', {}).get('what', '-')}; NumPy fast: "
             f"{what.get(any_case + '_numpy_fast_us', {}).get('what', '-')}. Ratios = NumPy fast time / JAX time "
             "on the same configurations and outputs."]
    val = [f"{c} {_g(fig[c + '_numpy_validation_us'])}" for c in cases if c + "_numpy_validation_us" in fig]
    if val:
        rows.append(f"The validation model (`tests/numpy_reference.py`, written for accuracy, not a speed baseline), "
                    f"{unit}: " + ", ".join(val) + ".")
    agree = d.get("checks", {}).get("numpy_fast_max_relative_difference")
    if agree:
        rows.append("Largest relative difference NumPy fast / JAX: " + _check_text(agree) + ".")
    return rows


def _bench_search(d: dict) -> list[str]:
    rows = ["| scenario | size | seeds | Alg. 1: evaluations, wall | growth: evaluations, wall | verdict |",
            "|---|---|---|---|---|---|"]
    for s in d.get("tables", {}).get("summary", []):
        a, g = s.get("alg1", {}), s.get("grow", {})
        rows.append(f"| {s.get('scenario')} | {s.get('size')} | {s.get('seeds')} | {_num(a.get('evaluations'))}, "
                    f"{_g(a.get('wall_s'))} s | {_num(g.get('evaluations'))}, {_g(g.get('wall_s'))} s | "
                    f"{s.get('line', '-')} |")
    if len(rows) == 2:
        rows = ["No summary table in the file."]
    checks = d.get("checks", {})
    if checks:
        rows += ["", "Checks: " + "; ".join(f"{k}: {_check_text(v)}" for k, v in checks.items()) + "."]
    return rows


def _bench_compile(d: dict) -> list[str]:
    fig, rat = d.get("figures", {}), d.get("ratios", {})
    val = lambda table, key: (table.get(key) or {}).get("value")  # noqa: E731
    entries = list(dict.fromkeys(k.split(".")[0] for k in fig))
    pair = lambda e, f: f"{_num(val(fig, e + '.baseline.' + f))} -> {_num(val(fig, e + '.current.' + f))}"  # noqa: E731
    rows = ["| entry point | XLA compilations | seconds compiling (ratio, yardstick-normalised) | trace + lower s | "
            "run s (ratio) |", "|---|---|---|---|---|"]
    for e in entries:
        tl = [None if val(fig, f"{e}.{s}.trace_s") is None else val(fig, f"{e}.{s}.trace_s") + val(fig, f"{e}.{s}.lower_s")
              for s in ("baseline", "current")]
        rows.append(f"| {e} | {pair(e, 'compilations')} | {pair(e, 'compile_s')} ({_g(val(rat, e + '.compile_over_yard'))}x)"
                    f" | {_g(tl[0])} -> {_g(tl[1])} | {pair(e, 'run_s')} ({_g(val(rat, e + '.run_s'))}x) |")
    checks = d.get("checks", {})
    rows += ["", f"Baseline: commit {str(checks.get('baseline_commit', '-'))[:10]}, measured in the same run "
             "(fresh process per entry point and side, cache off). Targets: "
             + "; ".join(f"{k[len('target: '):]}: " + (f"{v.get('verdict')} ({v.get('detail')})" if isinstance(v, dict)
                                                          else _check_text(v))
                         for k, v in checks.items() if k.startswith("target: "))
             + "."]
    return rows


PERF_ORDER = ("bench_model", "bench_model.float32", "bench_feasible", "bench_search", "bench_sim", "bench_identify")
PERF_RENDER = {"bench_model": _bench_model, "bench_model.float32": _bench_model, "bench_search": _bench_search,
               "bench_compile": _bench_compile}
PERF_EXPECTED = ("bench_model", "bench_feasible", "bench_search", "bench_sim")


def block_performance(src: Sources) -> str:
    files = {p.name[: -len(".json")]: p for p in sorted(src.bench.glob("*.json"))
             if not p.name.endswith(".quick.json") and p.name != "main_job.json"}
    order = [n for n in PERF_ORDER if n in files] + sorted(n for n in files if n not in PERF_ORDER)
    out = []
    for name in order:
        d = _load(files[name])
        script = d.get("benchmark", name).split(".")[0]
        out.append(f"**`benchmarks/{script}.py`** (`{files[name].as_posix()}`, {d.get('time', '-')[:10]}, "
                   f"{d.get('dtype', '-')}, `{' '.join([script + '.py'] + d.get('argv', []))}`; "
                   f"{_machine_short(d)}):")
        out.append("")
        out += PERF_RENDER.get(name, _generic)(d)
        out.append("")
    missing = [n for n in PERF_EXPECTED if n not in files]
    if missing:
        out.append("Not measured (no full run's file in `" + src.bench.as_posix() + "/`): "
                   + ", ".join(f"`benchmarks/{n}.py`" for n in missing) + ".")
        out.append("")
    return "\n".join(out).rstrip() + "\n"


BLOCKS = {
    "main-job": block_main_job,
    "results-run": block_results_run,
    "results-full": block_results_full,
    "results-small": block_results_small,
    "findings-search": block_findings_search,
    "findings-certification": block_findings_certification,
    "findings-mass": block_findings_mass,
    "findings-force": block_findings_force,
    "findings-dense": block_findings_dense,
    "findings-tracking": block_findings_tracking,
    "performance": block_performance,
}
# the blocks that read the full-size results (what `pccjax reproduce --readme` refreshes)
FULL_SIZE_BLOCKS = ("results-run", "results-full") + tuple(n for n in BLOCKS if n.startswith("findings-"))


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
