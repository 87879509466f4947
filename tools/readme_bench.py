"""The README blocks that read benchmarks/results/: the main job on a fresh clone and the performance block."""

from __future__ import annotations


from readme_format import Sources, duration, fmt_g, fmt_num, load_json, value_range


# ---------------------------------------------------------------------------- main job, benchmarks


def _cpu(f: dict, run: str) -> str:
    v = f.get(f"{run}_cpu_s")
    return "-" if v is None else duration(v)


def block_main_job(src: Sources) -> str:
    path = src.bench / "main_job.json"
    d = load_json(path)
    if d is None:
        return ("Main job on a fresh clone: not measured (`python benchmarks/bench_main_job.py` writes "
                f"`{path.as_posix()}`).\n")
    f = {k: v["value"] for k, v in d["figures"].items()}
    mach = d["machine"]
    load = value_range([f.get(f"{r}_load_before") for r in ("no_cache", "first", "warm")]
                  + [f.get(f"{r}_load_after") for r in ("no_cache", "first", "warm")], lambda x: f"{x:.1f}")
    return (f"The main job on a fresh clone (`benchmarks/bench_main_job.py`, commit {d['commit'][:10]}, "
            f"{d['time'][:10]}): {duration(f['no_cache_wall_s'])} with the compilation cache off (`--no-cache`), "
            f"{duration(f['first_wall_s'])} on a first run (cache on, empty), {duration(f['warm_wall_s'])} with "
            f"the cache warm (wall times; CPU time of the run's processes {_cpu(f, 'no_cache')}, {_cpu(f, 'first')}, "
            f"{_cpu(f, 'warm')}); {mach['cpu_count']} CPUs ({mach.get('cpu_model', mach.get('processor'))}), "
            f"{d['dtype']}, 1-minute load average {load} around the runs (the machine was shared with other jobs "
            f"when the load exceeds {mach['cpu_count']}). Results equal across the runs: "
            f"{d['checks'].get('results_equal_across_runs')}.\n")


def _machine_short(d: dict) -> str:
    m = d.get("machine", {})
    s = (f"{m.get('cpu_count', '-')} CPUs ({m.get('cpu_model', m.get('processor', '-'))}), load average "
         f"{fmt_g(m.get('load_average_1min'))} at the start, jax {m.get('jax', '-')}")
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
        rows.append(f"| {key} | {fmt_g(r['value'])}x | {r['numerator']} ({fmt_num(num.get('value'))} {num.get('unit', '')}) / "
                    f"{r['baseline']} ({fmt_num(base.get('value'))} {base.get('unit', '')}) | {r['same_work']} |")
    return rows


def _check_text(v) -> str:
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return fmt_g(v, ".2g")
    if isinstance(v, dict):
        return ", ".join(f"{k}: {_check_text(x)}" for k, x in v.items())
    return str(v)


def _generic(d: dict, skip_figure=lambda k: False) -> list[str]:
    used = {r[k] for r in d.get("ratios", {}).values() for k in ("numerator", "baseline")}
    rows = ["| figure | value | what |", "|---|---|---|"]
    for key, f in d.get("figures", {}).items():
        if key in used or skip_figure(key):
            continue
        rows.append(f"| {key} | {fmt_num(f['value'])} {f.get('unit', '')} | {f.get('what', '')} |")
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
    rows = ["| function | JAX one device | JAX all cores | NumPy fast | NumPy fast / JAX one device | "
            "NumPy fast / JAX all cores | the same by CPU time, one device | compile (all cores) | target met |",
            "|---|---|---|---|---|---|---|---|---|"]
    for c in cases:
        def r(k):
            v = rat.get(f"{c}_{k}")
            return "-" if v is None else f"{fmt_g(v)}x"
        rows.append(f"| {c} | {fmt_g(fig.get(c + '_jax_one_device_us'))} | {fmt_g(fig.get(c + '_jax_all_cores_us'))} | "
                    f"{fmt_g(fig.get(c + '_numpy_fast_us'))} | {r('numpy_fast_over_jax_one_device')} | "
                    f"{r('numpy_fast_over_jax_all_cores')} | {r('numpy_fast_cpu_over_jax_one_device_cpu')} | "
                    f"{fmt_g(fig.get(c + '_compile_s'))} s | {_check_text(d.get('checks', {}).get(c + '_target', '-'))} |")
    what = d.get("figures", {})
    any_case = cases[0] if cases else ""
    rows += ["", f"Times in {unit}. JAX one device: {what.get(any_case + '_jax_one_device_us', {}).get('what', '-')}; "
             f"all cores: {what.get(any_case + '_jax_all_cores_us', {}).get('what', '-')}; NumPy fast: "
             f"{what.get(any_case + '_numpy_fast_us', {}).get('what', '-')}. Ratios = NumPy fast time / JAX time "
             "on the same configurations and outputs."]
    val = [f"{c} {fmt_g(fig[c + '_numpy_validation_us'])}" for c in cases if c + "_numpy_validation_us" in fig]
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
        rows.append(f"| {s.get('scenario')} | {s.get('size')} | {s.get('seeds')} | {fmt_num(a.get('evaluations'))}, "
                    f"{fmt_g(a.get('wall_s'))} s | {fmt_num(g.get('evaluations'))}, {fmt_g(g.get('wall_s'))} s | "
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
    pair = lambda e, f: f"{fmt_num(val(fig, e + '.baseline.' + f))} -> {fmt_num(val(fig, e + '.current.' + f))}"  # noqa: E731
    rows = ["| entry point | XLA compilations | seconds compiling (ratio, yardstick-normalised) | trace + lower s | "
            "run s (ratio) |", "|---|---|---|---|---|"]
    for e in entries:
        tl = [None if val(fig, f"{e}.{s}.trace_s") is None else val(fig, f"{e}.{s}.trace_s") + val(fig, f"{e}.{s}.lower_s")
              for s in ("baseline", "current")]
        rows.append(f"| {e} | {pair(e, 'compilations')} | {pair(e, 'compile_s')} ({fmt_g(val(rat, e + '.compile_over_yard'))}x)"
                    f" | {fmt_g(tl[0])} -> {fmt_g(tl[1])} | {pair(e, 'run_s')} ({fmt_g(val(rat, e + '.run_s'))}x) |")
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
        d = load_json(files[name])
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


