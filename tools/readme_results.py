"""The README blocks that read a run of the main job (results/): the run line, the tables, the findings."""

from __future__ import annotations

from pathlib import Path

from readme_format import ReadmeError, Sources, fmt_g, fmt_mm, get_path, load_json, value_range


# ---------------------------------------------------------------------------- results


def _run_names(summary: dict) -> list[str]:
    from pccjax.cli import EXPERIMENTS

    done = summary.get("experiments", {})
    return [n for n in EXPERIMENTS if n in done] + sorted(n for n in done if n not in EXPERIMENTS)


def _results_table(folder: Path, size: str) -> str:
    from pccjax.cli import results_table

    summary = load_json(folder / "summary.json")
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
    # nothing that changes from one run to the next: the wall times are in the run's summary.md
    summary = load_json(folder / "summary.json")
    if summary is None:
        return f"Not generated: no `{folder.as_posix()}/summary.json`.\n"
    names = _run_names(summary)
    first = load_json(folder / names[0] / "metrics.json") or {}
    mach = first.get("machine", {})
    seed = first.get("seed", "-")
    return (f"This run: `{folder.as_posix()}/`, size {size}, seed {seed}, {summary['dtype']}, jax "
            f"{mach.get('jax', '-')} on {mach.get('cpu_count', '-')} CPUs (each experiment's wall time is recorded in "
            f"`{folder.as_posix()}/summary.json`).\n")


def block_results_run(src: Sources) -> str:
    text = _run_line(src.results, "full")
    m8 = load_json(src.results / "fig8_square" / "metrics.json")
    m7 = load_json(src.results / "fig7_obstacles" / "metrics.json")
    if m8 is not None:
        horizon = get_path(m8, "steps", "fig8_square") * get_path(m8, "dt_s", "fig8_square")
        text += (f"Tracking errors are RMS over the whole simulated horizon ({fmt_g(horizon)} s, "
                 f"dt = {fmt_g(m8['dt_s'] * 1e3)} ms; the last waypoint is held after the path ends).")
    if m7 is not None:
        dense = get_path(m7, "scenarios/fig7_b/dense_clearance", "fig7_obstacles")
        text += (f" \"dense tube clearance\": the smallest clearance of a tube of radius {fmt_g(dense['radius_m'])} m "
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
    return load_json(src.results / name / "metrics.json")


def _finding_fig6(m: dict) -> list[str]:
    w = "fig6_workspace"
    cases = get_path(m, "cases", w)
    paper = {c: get_path(cases, f"{c}/paper/status", w) for c in cases}
    out = ["Alg. 1 in the paper's sampling mode: " + ", ".join(f"{c} {s}" for c, s in paper.items())
           + f" (budget {get_path(m, 'budget/n_trials', w)} trials x {get_path(m, 'budget/n_check', w)} checks)."]
    parts = []
    for c in cases:
        a, g = cases[c]["anchored"], cases[c]["grow"]
        s = f"{c}: anchored Alg. 1 {a['status']}"
        if a.get("objective") is not None:
            s += f" (objective {fmt_g(a['objective'])})"
        s += f", growth {g['status']}"
        if g.get("objective") is not None:
            s += f" (objective {fmt_g(g['objective'])}, {g['n_evaluated']} configurations evaluated)"
        best = cases[c].get("best")
        if best and best not in ("grow", "anchored", "paper"):
            s += f"; best: {best} (objective {fmt_g(cases[c][best].get('objective'))})"
        parts.append(s)
    out.append("Anchored at the target configuration and grown face by face (`grow_box`): " + "; ".join(parts) + ".")
    return out


def _finding_fig7_cost(m: dict) -> str:
    w = "fig7_obstacles"
    sc = get_path(m, "scenarios", w)
    a = [sc[c]["alg1"]["n_evaluated"] for c in sc]
    g = [sc[c]["grow"]["n_evaluated"] for c in sc]
    ratio = [gi / ai for gi, ai in zip(g, a) if ai]
    budget = value_range([sc[c]["grow"]["budget"] for c in sc], str)
    nominal = value_range([sc[c]["budget"]["n_trials"] * sc[c]["budget"]["n_check"] for c in sc], str)
    return (f"Work done in Fig. 7 (every configuration each search evaluated, its `n_evaluated`): anchored Alg. 1 "
            f"(nominal budget {nominal} checks) evaluated {value_range(a, str)} configurations; `grow_box` (budget "
            f"{budget}) evaluated {value_range(g, str)}, {value_range(ratio, lambda x: f'{x:.2g}')} times as many "
            "as Alg. 1 (the time they take is in `benchmarks/results/`, measured by the benchmarks, not by the run).")


def _finding_fig7_cert(m: dict) -> str:
    w = "fig7_obstacles"
    rows = []
    n_rej = 0
    for c, s in get_path(m, "scenarios", w).items():
        cert = s.get("certification") or {}
        n_rej += len(s.get("rejected", []))
        if not cert:
            rows.append(f"{c}: {s['status']}, not certified")
            continue
        clear = cert.get("clearance_margin_m")
        rows.append(f"{c}: {s['method']} box, objective {fmt_g(s['objective'])}, certified {cert['certified']} "
                    f"(actuation margin {fmt_g(cert.get('actuation_margin_Nm'))} N m"
                    + (f", clearance margin {fmt_g(clear)} m" if clear is not None else ", no obstacle") + ")")
    first = next(iter(m["scenarios"].values())).get("certification") or {}
    return (f"Certification ({first.get('n_samples', '-')} samples, {first.get('n_points', '-')} points (corners, "
            f"face centres, aligned points), then a gradient search) of the Fig. 7 boxes: " + "; ".join(rows)
            + f". Boxes rejected and replaced: {n_rej}.")


def _finding_x10(m6: dict, mb: dict | None) -> str:
    w = "fig6_workspace"
    x10, nom = get_path(m6, "cases/mass_x10", w), get_path(m6, "cases/nominal", w)
    claim = get_path(m6, "claims/paper: x10 mass reaches a much smaller area", w)
    margin = x10["target_configuration_actuation_margin_Nm"]
    at = claim.get("at_force_bound") or {}
    th = x10.get("theta_range_rad") or [[None, None]]
    s = (f"Mass x10: the target configuration's actuation margins are {', '.join(fmt_g(v) for v in margin)} N m per "
         f"segment ({'negative: not holdable with vacuum chambers at any force' if min(margin) < 0 else 'holdable'}); "
         f"{fmt_g(x10['feasible_fraction_of_limits']['fraction'])} of the samples of `I_q` are feasible (nominal "
         f"{fmt_g(nom['feasible_fraction_of_limits']['fraction'])}). Unbounded, the x10 box grown from its best sample "
         f"(theta_1 in {fmt_g(th[0][0])}-{fmt_g(th[0][1])} rad) has a tip workspace of {fmt_g(claim['mass_x10_volume_m3'])} "
         f"m^3 against the nominal {fmt_g(claim['nominal_volume_m3'])} m^3 and needs up to "
         f"{fmt_g(claim['mass_x10_max_force_N'])} N per chamber against {fmt_g(claim['nominal_max_force_N'])} N: the "
         f"paper's \"much smaller\" ({claim['criterion']}) {'holds' if claim['holds'] else 'does not hold'} "
         "unbounded.")
    if at:
        s += (f" At a chamber bound of {fmt_g(at['force_bound_N'])} N it {'holds' if at['holds'] else 'does not hold'}: "
              f"feasible fraction {fmt_g(at['mass_x10_feasible_fraction'])} (x10) against "
              f"{fmt_g(at['nominal_feasible_fraction'])} (nominal), certified workspace {fmt_g(at['mass_x10_volume_m3'])} "
              f"against {fmt_g(at['nominal_volume_m3'])} m^3.")
    return s


def _finding_force_budget(m: dict) -> str:
    w = "force_budget"
    robots = get_path(m, "robots", w)
    labels = get_path(m, "bound_labels", w)
    parts = []
    for name, r in robots.items():
        q = r.get("max_force_of_feasible_N", {})
        parts.append(f"{name}: of the samples feasible unbounded, half need more than {fmt_g(q.get('q50'))} N, a "
                     f"tenth more than {fmt_g(q.get('q90'))} N, the largest {fmt_g(q.get('q100'))} N")
    nom = robots.get("nominal", {})
    straight = nom.get("target_configuration_max_force_N")
    s = (f"Force budget ({get_path(m, 'budget/n_samples', w)} samples of `I_q` for every bound of "
         f"{', '.join(labels)}): " + "; ".join(parts) + ".")
    if straight:
        s += f" The nominal target configuration's segments need {', '.join(fmt_g(v) for v in straight)} N."
    boxes = []
    for name, r in robots.items():
        for b in labels:
            box = r["bounds"][b]["box"]
            if box["status"] != "found":
                continue
            cert = box.get("certification") or {}
            boxes.append(f"{name} at {b}: {fmt_g(box['workspace_volume_m3'])} m^3, needing {fmt_g(box['max_force_N'])} N, "
                         + ("certified" if box["certified"] else
                            f"not certified (min margin {fmt_g(cert.get('min_margin'))})"))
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
    for c, s in get_path(m7, "scenarios", w).items():
        d = s.get("dense_clearance")
        if not d:
            continue
        if d.get("min_body_m") is None:
            rows.append(f"{c}: no obstacle")
            continue
        rows.append(f"{c}: centreline {fmt_g(d['min_centreline_m'])} m, tube {fmt_g(d['min_body_m'])} m, "
                    f"{fmt_g(100 * d['fraction_colliding'], '.2g')} % of its configurations with the tube in an obstacle")
    s = "Dense check of the points-mode boxes (smallest clearance): " + "; ".join(rows)
    if m9 is not None and "box_dense_clearance" in m9:
        d = m9["box_dense_clearance"]
        s += (f"; Fig. 9's box: centreline {fmt_g(d['min_centreline_m'])} m, tube {fmt_g(d['min_body_m'])} m, "
              f"{fmt_g(100 * d['fraction_colliding'], '.2g')} %")
    s += "."
    body = m7.get("body_mode")
    if body:
        st = []
        for c, b in body.get("scenarios", {}).items():
            cert = b.get("certification") or {}
            st.append(f"{c} {b['status']}" + (f" (objective {fmt_g(b['objective'])}, certified {cert.get('certified')}, "
                                               f"min margin {fmt_g(cert.get('min_margin'))}, {b.get('repairs', 0)} cuts)"
                                               if b.get("objective") is not None else ""))
        if m9 is not None and "body_mode" in m9:
            st.append(f"Fig. 9 {m9['body_mode'].get('status', 'skipped')}")
        s += (f" Body clearance (radius {fmt_g(body.get('radius_m'))} m, {body.get('body_points')} points per segment), "
              "on the same keys: " + "; ".join(st) + ".")
    return s


def _finding_tracking(m8: dict | None, m9: dict | None, m10: dict | None) -> str:
    parts = []
    if m8 is not None:
        claims = m8.get("claims", {})
        reached = claims.get("every IK target reached (1e-6 m)")
        parts.append(f"Fig. 8: every corner reached by the IK: {reached}; RMS tip error {fmt_mm(m8['rms_tip_error_m'])} "
                     f"(max {fmt_mm(m8['max_tip_error_m'])}); chamber forces <= 0 at every step: "
                     f"{claims.get('every chamber force <= 0 at every step')}")
    if m10 is not None:
        steps = []
        for task, t in get_path(m10, "tasks", "fig10_timeseries").items():
            lin, qu = t.get("linear", {}), t.get("quintic", {})
            steps.append(f"{task}: {fmt_g(lin.get('max_force_change_per_step_N'))} N (linear) against "
                         f"{fmt_g(qu.get('max_force_change_per_step_N'))} N (quintic; removes the spikes: "
                         f"{t.get('quintic_removes_spikes', '-')})")
        parts.append("largest force change per step, " + "; ".join(steps))
    if m9 is not None:
        parts.append(f"Fig. 9: RMS tip error {fmt_mm(m9['rms_tip_error_m'])}; smallest clearance of the check points "
                     f"{fmt_g(m9.get('min_clearance_m'))} m, of the dense backbone "
                     f"{fmt_g(m9.get('min_backbone_clearance_m'))} m")
    return "Tracking: " + "; ".join(parts) + "." if parts else "Tracking: not generated."


def _finding_tentacle(m: dict) -> list[str]:
    w = "tentacle_fit"
    after, before = get_path(m, "rms_after_cm", w), get_path(m, "rms_before_cm", w)
    sx = get_path(m, "soromox_rms_cm/after", w)
    f = get_path(m, "fitted", w)
    cm = lambda xs: ", ".join(fmt_g(x) for x in xs)  # noqa: E731
    below = get_path(m, "below_target", w)
    return [
        f"A PCC model of the tendon-driven tentacle ({get_path(m, 'segments', w)} segments, "
        f"{len(get_path(m, 'records', w))} records; the fit's wall time is in its metrics.json) fits Young's modulus {fmt_g(f['E_Pa'])} Pa (+- {fmt_g(100 * f['E_rel_std'])} %) and density "
        f"{fmt_g(f['density_kg_m3'])} kg/m^3 (+- {fmt_g(100 * f['density_rel_std'])} %), nothing else.",
        f"Marker RMS errors p1..p4: {cm(before)} cm with the nominal material, {cm(after)} cm fitted; SoRoMoX's "
        f"Cosserat fit: {cm(sx)} cm. Below SoRoMoX's for {sum(get_path(m, 'below_soromox', w))} of 4 markers; "
        f"at most {fmt_g(get_path(m, 'target_cm', w))} cm (the target) for {sum(below)} of 4.",
    ]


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
block_findings_tentacle = _findings("tentacle", ("tentacle_fit",), _finding_tentacle)
block_findings_tracking = _findings("tracking", ("fig8_square", "fig9_box", "fig10_timeseries"), _finding_tracking)


