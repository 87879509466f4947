"""Compile budget benchmark (docs/performance.md §4): XLA compilations and seconds spent
compiling per public entry point, in a fresh process with the compilation cache off,
beside the run time, current tree against a baseline commit measured in the same run.

Each entry point runs in its own child process per side (``PYTHONPATH=<tree>``: pccjax
is imported from that tree, ``pccjax_file`` in the JSON); ``PCCJAX_NO_CACHE=1``,
``JAX_COMPILATION_CACHE_DIR`` unset, ``jax_enable_compilation_cache`` off; float64;
``XLA_FLAGS`` as the caller has them (default none: one CPU device, the library's own
host threads). Setup (``pccjax.load_scenario`` of the tree's
``experiments/scenarios/fig7_b.toml``, robots, records, inputs) is not counted
(``setup_compilations``); then, through ``jax.monitoring`` duration listeners:

- compilations: one per ``/jax/core/compile/backend_compile_duration`` event; compile s:
  their sum (XLA's backend compile); trace s, lower s: the sums of
  ``/jax/core/compile/jaxpr_trace_duration`` and
  ``/jax/core/compile/jaxpr_to_mlir_module_duration`` (recorded at top level only);
- first call s: wall of the first call; run s: the shortest wall of ``--runs`` (3)
  identical calls after it (results blocked on); the second call's compilations (0?);
- a fixed yardstick (a jitted scan of unrolled 32x32 matmuls and sin, ~1.5 s to
  compile on 2 cores) compiled just before the entry point and a copy (another
  constant) just after it: compile / (their mean) survives a loaded machine better.

Entry points (default = the issue's sizes; ``--quick`` in brackets): ``grow_box`` (fig7_b,
``n_check_budget=100_000`` [60_000], other keywords default); ``certify_box`` (the grown
box of the same side and turn, else ``FALLBACK_BOX``; 10^6 [2^16] samples);
``check_inclusion`` (same box, 10^6 [2^15] samples); ``alg1_anchored``
(``find_feasible_box(mode="anchored")``, 1000 x 1000 [100 x 100]); ``simulate`` (paper
robot, PD + compensation, ``default_gains``, dt 1 ms, 2000 [500] steps, from the host);
``grad_autodiff`` / ``grad_adjoint`` (bench_sim's: ``jax.jit(jax.grad(loss))`` of a
tracking loss of 100 [10] robots, each its own masses and start, ``vmap`` of
``simulate(..., gradient=...)``, 200 steps, w.r.t. every robot's parameters; the jitted
forward loss, ``gradient="autodiff"`` for both, is compiled and timed after it: run ratio
on the same work, one device, so not bench_sim's two-device ratio); ``fit_equation_error``
(one segment, 2000 [1000]-sample noisy closed-loop record, Levenberg-Marquardt, momentum
form, 10 [5] steps, as experiments/identify.py); ``fit_rollout`` (its first 2001 [501]
samples, windows of 100, free initial states, 3 [2] steps); ``constrained_ik`` (16
targets in fig7_b's target box, 16 starts, the limits as the box); ``static_equilibrium``
(the tentacle of experiments/tentacle_fit.py, 6 [3] segments on its first link, its first
record's tensions, from the host) and ``fit_static`` (that experiment's fit of the modulus
and the density to its 8 records, at most 60 steps); trees without them (the baseline)
report the child's error.

Sides run in turns per entry point (baseline, current, ... ``--repeats`` times; the
shortest times kept). Targets (ratios to the baseline of the same run; compile ratios
judged yardstick-normalised, raw printed too): grow_box + certify_box compile <= 1/4 and
grow_box <= 8 compilations; check_inclusion and Alg. 1 compile <= 1/2 each; each rollout
gradient's trace + lower + compile <= 15 s (as bench_sim counts it) and its run <= 4x the
forward; every run <= 1.05x the baseline. A failing child is reported with its error.
Figures: ``benchmarks/results/bench_compile[.quick].json``. From the repository root::

    python benchmarks/bench_compile.py                     # vs fe42149 (--quick: 12-14 min on 2 cores)
    python benchmarks/bench_compile.py --quick --only grow_box,certify_box
    python benchmarks/bench_compile.py --quick --no-baseline --current /tmp/tree
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import traceback

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(HERE)
MARK = "BENCH_COMPILE_JSON "
ENTRIES = ("grow_box", "certify_box", "check_inclusion", "alg1_anchored", "simulate", "grad_autodiff",
           "grad_adjoint", "fit_equation_error", "fit_rollout", "constrained_ik", "static_equilibrium", "fit_static")
SIZES = {
    "full": dict(grow_budget=100_000, certify_samples=10**6, inclusion_samples=10**6, alg1=(1000, 1000),
                 sim_steps=2000, grad_steps=200, robots=100, record=2000, ee_steps=10, ro_samples=2001, ro_steps=3, ik=16,
                 tentacle=6),
    "quick": dict(grow_budget=60_000, certify_samples=2**16, inclusion_samples=2**15, alg1=(100, 100),
                  sim_steps=500, grad_steps=200, robots=10, record=1000, ee_steps=5, ro_samples=501, ro_steps=2, ik=16,
                  tentacle=3),
}
# fig7_b's box of results/fig7_obstacles/metrics.json (555da55): certify_box and
# check_inclusion use it when no grow_box of the same side ran before them
FALLBACK_BOX = ([0.0, 0.0, -0.5, 0.0, 0.0, -0.5, 0.0, 0.0, -0.5],
                [0.0, 0.3424635980884604, -0.2625, 6.283185307179586, 0.22322141244009122, -0.14765625,
                 6.283185307179586, 0.10739891200301067, -0.21474609374999998])
Q_REF = [0.3, 0.2, -0.3, 1.0, 0.3, -0.3, 2.0, 0.4, -0.3]  # bench_sim's feasible reference
EVENTS = {"/jax/core/compile/backend_compile_duration": "compile",
          "/jax/core/compile/jaxpr_trace_duration": "trace",
          "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower"}
BASELINE = "fe42149"
MEASURES = ("compilations", "compile_s", "trace_s", "lower_s", "first_call_s", "run_s")
FIGURES = ("compile_over_yard", "yard_compile_s", "jit_s", "forward_run_s", "run_over_forward")
UNITLESS = ("compilations", "compile_over_yard", "run_over_forward")


class Monitor:
    """Collects the compile events of ``jax.monitoring`` (durations, and every
    persistent-cache event, which must stay 0 with the cache off)."""

    def __init__(self, monitoring):
        self.reset()
        monitoring.register_event_duration_secs_listener(self._duration)
        monitoring.register_event_listener(self._event)

    def reset(self):
        self.events = {k: [] for k in EVENTS.values()}
        self.cache_events = 0

    def _duration(self, event, duration, **kw):
        if event in EVENTS:
            self.events[EVENTS[event]].append((float(duration), str(kw.get("fun_name", ""))))

    def _event(self, event, **kw):
        if event.startswith("/jax/compilation_cache/"):
            self.cache_events += 1

    def totals(self) -> dict:
        return dict(compilations=len(self.events["compile"]), cache_events=self.cache_events,
                    **{f"{k}_s": sum(d for d, _ in v) for k, v in self.events.items()})


def _block(out):
    import jax

    jax.block_until_ready([x for x in jax.tree.leaves(out) if hasattr(x, "block_until_ready")])
    return out


def measure(fn, mon: Monitor, runs: int = 1):
    """(output, figures) of a first call of ``fn`` and ``runs`` identical calls after it
    (the shortest; the compilations of the second)."""
    mon.reset()
    t = time.perf_counter()
    out = _block(fn())
    first = time.perf_counter() - t
    fig = mon.totals()
    fig["compiles"] = [[round(d, 3), n] for d, n in sorted(mon.events["compile"], reverse=True)]  # all, longest first
    mon.reset()
    walls = []
    for _ in range(runs):
        t = time.perf_counter()
        _block(fn())
        walls.append(time.perf_counter() - t)
        fig.setdefault("second_call_compilations", mon.totals()["compilations"])
    fig.update(first_call_s=first, run_s=min(walls), runs_s=walls)
    return out, fig


def _scalar(v):
    import numpy as np

    if isinstance(v, (str, bool, int, float)) or v is None:
        return v
    if not hasattr(v, "shape"):
        return None if isinstance(v, (dict, list, tuple)) else str(v)
    v = np.asarray(v)
    if v.ndim == 0:
        return v.item() if isinstance(v.item(), (bool, int, float)) else str(v.item())
    return int(np.sum(v)) if v.dtype == bool else (v.tolist() if v.size <= 12 else None)  # bool: a count


def summary(out) -> dict:
    """The small fields of a NamedTuple result (one level of nesting): to see that
    both sides did the same work."""
    if not hasattr(out, "_asdict"):  # a gradient: its norm
        import jax
        import numpy as np

        return {"norm": float(np.sqrt(sum(np.sum(np.square(x)) for x in jax.tree.leaves(out))))}
    s = {}
    for k, v in out._asdict().items():
        if hasattr(v, "_asdict"):
            s.update({f"{k}.{kk}": _scalar(vv) for kk, vv in v._asdict().items()})
        elif not hasattr(v, "__dataclass_fields__"):
            s[k] = _scalar(v)
    return {k: v for k, v in s.items() if v is not None}


def yardstick(shift: float = 0.0):
    """The fixed graph: a jitted scan of 64 steps, each 10 unrolled (32, 32) matmuls,
    sin and a normalisation (``shift``: a constant in it, so that a second copy is
    compiled again, not found in the process's caches)."""
    import jax
    import jax.numpy as jnp

    def yard(x, w):
        def body(c, wi):
            for j in range(10):
                c = jnp.sin(wi @ c + (0.1 * j + shift))
                c = c / (1.0 + jnp.sum(c * c, axis=0, keepdims=True))
            return c, jnp.sum(c)
        return jax.lax.scan(body, x, w)

    x = jnp.linspace(-1.0, 1.0, 32 * 32).reshape(32, 32)
    w, f = jnp.cos(jnp.arange(64 * 32 * 32, dtype=x.dtype)).reshape(64, 32, 32) / 32, jax.jit(yard)
    return lambda: f(x, w)


def build(name: str, size: str, tree: str, box):
    """(fn, forward or None): the entry point's call (public pccjax API only), inputs ready."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    import pccjax as p

    S = SIZES[size]
    key = jax.random.PRNGKey(0)
    if name in ("grow_box", "certify_box", "check_inclusion", "alg1_anchored", "constrained_ik"):
        robot, scenario = p.load_scenario(os.path.join(tree, "experiments", "scenarios", "fig7_b.toml"))
        lb, ub = (jnp.asarray(np.asarray(b, dtype=np.float64)) for b in (box or FALLBACK_BOX))
    # the options types and n_steps where the tree has them (the baseline may predate them)
    new_api = hasattr(p, "GrowOptions")
    n_steps = "n_steps" if new_api else "steps"
    if name == "grow_box":
        kw = dict(options=p.GrowOptions(n_check_budget=S["grow_budget"])) if new_api else \
            dict(n_check_budget=S["grow_budget"])
        return lambda: p.grow_box(key, robot, scenario, **kw), None
    if name == "certify_box":
        kw = dict(options=p.CertifyOptions(n_samples=S["certify_samples"])) if new_api else \
            dict(n_samples=S["certify_samples"])
        return lambda: p.certify_box(key, robot, scenario, (lb, ub), **kw), None
    if name == "check_inclusion":
        return lambda: p.check_inclusion(key, robot, scenario, (lb, ub), n_check=S["inclusion_samples"]), None
    if name == "alg1_anchored":
        kw = dict(n_trials=S["alg1"][0], n_check=S["alg1"][1], mode="anchored")
        kw = dict(options=p.FindBoxOptions(**kw)) if hasattr(p, "FindBoxOptions") else kw  # older trees: keywords
        return lambda: p.find_feasible_box(key, robot, scenario, **kw), None
    if name == "constrained_ik":
        rng = np.random.default_rng(0)
        lims = (scenario.lower, scenario.upper) if hasattr(scenario, "lower") else (scenario.q_lower, scenario.q_upper)
        lo, hi = (np.asarray(x) for x in lims)  # the second form: trees before Scenario.lower
        t = np.asarray(scenario.targets)[0]
        x, q0 = (jnp.asarray(rng.uniform(a, b, (S["ik"], a.size))) for a, b in ((t[0], t[1]), (lo, hi)))
        return lambda: p.constrained_ik(robot, (jnp.asarray(lo), jnp.asarray(hi)), x, q0), None
    if name in ("simulate", "grad_autodiff", "grad_adjoint"):
        robot = p.paper_robot()
        ref = p.reference_from_paper(jnp.asarray(Q_REF))
        ctrl = p.PDController(p.default_gains(robot))
        rng = np.random.default_rng(0)
        k0 = jnp.asarray(0.3 * np.asarray(ref.k) + rng.normal(scale=0.02, size=(S["robots"], 9)))
        if name == "simulate":
            x0 = p.State(k0[0], jnp.zeros(9))
            return lambda: p.simulate(robot, ctrl, x0, dt=1e-3, reference=ref, **{n_steps: S["sim_steps"]}), None
        masses = np.asarray(robot.mass) * rng.uniform(0.8, 1.2, size=(S["robots"], 3))  # bench_sim's batch
        robots = jax.tree.map(lambda *a: jnp.stack(a), *[robot.replace(mass=m) for m in masses])
        xs = p.State(k0, jnp.zeros_like(k0))

        def loss(rs, gradient):
            roll = lambda r, x: p.simulate(r, ctrl, x, dt=1e-3, **{n_steps: S["grad_steps"]}, reference=ref,  # noqa: E731
                                           gradient=gradient)
            traj = jax.vmap(roll)(rs, xs)
            e = traj.k - ref.k
            return jnp.mean(jnp.sum(e * e, axis=-1)) + 1e-4 * jnp.mean(traj.f**2)

        grad = jax.jit(jax.grad(functools.partial(loss, gradient=name.split("_", 1)[1])))
        fwd = jax.jit(functools.partial(loss, gradient="autodiff"))  # the same forward for both
        return lambda: grad(robots), lambda: fwd(robots)
    if name in ("fit_equation_error", "fit_rollout"):
        import pccjax.identification as pi
        from pccjax.identification import DEFAULT_PARAMETERS, MotionData, fit_parameters, motion_data_from_trajectory

        def fit_kw(**kw):  # FitOptions where the tree has it (the baseline may predate it)
            if hasattr(pi, "FitOptions"):
                return dict(options=pi.FitOptions(**{("n_steps" if k == "steps" else k): v for k, v in kw.items()}))
            return kw

        nominal = p.make_robot(1, mass=0.4, bend_stiffness=0.1, axial_stiffness=100.0, bend_damping=0.02,
                               axial_damping=0.2)
        true = nominal.replace(**{n: np.asarray(getattr(nominal, n)) * f
                                  for n, f in zip(DEFAULT_PARAMETERS, [1.25, 1.3, 0.8, 1.4, 1.35])})
        amp = jnp.array([[0.5, 0.2], [0.4, 0.1], [0.05, 0.03]])  # bench_identify's excitation
        freq = jnp.array([[2.1, 5.3], [3.2, 7.0], [6.1, 11.0]])
        phase = jnp.array([[0.0, 0.0], [1.0, 0.0], [0.0, 0.5]])
        ref_fn = lambda t: jnp.array([0.0, 0.0, -0.25]) + jnp.sum(amp * jnp.sin(freq * t + phase), axis=-1)  # noqa: E731
        ts = jnp.arange(S["record"]) * 1e-3
        ref = p.Reference(*jax.vmap(p.trajectory_reference(ref_fn, chart="curvature"))(ts))
        ctrl = p.PDController(p.default_gains(nominal, bandwidth=8.0), model=nominal)
        traj = p.simulate(true, ctrl, p.State(ref.k[0], jnp.zeros(3)), dt=1e-3, reference=ref, **{n_steps: S["record"]})
        data = motion_data_from_trajectory(traj)
        q = np.asarray(data.q) + 1e-3 * np.random.default_rng(0).normal(size=np.shape(data.q))
        m = S["record"] + 1 if name == "fit_equation_error" else S["ro_samples"]
        rec = MotionData(t=np.asarray(data.t)[:m], q=q[:m], f=np.asarray(data.f)[:m])
        if name == "fit_equation_error":
            kw = fit_kw(method="equation_error", optimizer="levenberg_marquardt", steps=S["ee_steps"],
                        formulation="momentum", kernel_window=200)
            return lambda: fit_parameters(nominal, rec, **kw), None
        kw = fit_kw(method="rollout", optimizer="levenberg_marquardt", steps=S["ro_steps"], window=100,
                    free_initial_states=True, q_scale=1e-3)
        return lambda: fit_parameters(nominal, rec, **kw), None
    if name in ("static_equilibrium", "fit_static"):
        sys.path.insert(0, os.path.join(tree, "experiments"))
        import tentacle_fit as tf  # the tree's experiment: its robot and records

        from pccjax import identification as pi

        robot = tf.tentacle_robot(S["tentacle"])
        _, tensions, markers = tf.read_records()
        forces = np.stack([np.asarray(p.actuator_vector(robot, tensions=t)) for t in tensions])
        if name == "static_equilibrium":
            return lambda: p.static_equilibrium(robot, jnp.asarray(forces[0])), None
        data = pi.StaticData(forces, np.asarray(tf.MARKER_S), np.asarray(tf.MARKER_OFFSETS), markers)
        return lambda: pi.fit_static(robot, data, ("modulus", "density"), options=pi.StaticFitOptions(steps=60)), None
    raise ValueError(f"unknown entry point {name!r}")


def child(args) -> None:
    t0 = time.perf_counter()
    out = dict(entry=args.child, side=args.side, tree=args.tree, size=args.size, ok=False)
    try:
        import jax.monitoring

        jax.config.update("jax_enable_x64", True)
        jax.config.update("jax_enable_compilation_cache", False)
        mon = Monitor(jax.monitoring)
        import pccjax
        out.update(pccjax_file=pccjax.__file__, jax=jax.__version__, devices=len(jax.devices()))
        if not os.path.realpath(pccjax.__file__).startswith(os.path.realpath(args.tree) + os.sep):
            raise RuntimeError(f"pccjax imported from {pccjax.__file__}, not from {args.tree}")
        out["import_s"] = time.perf_counter() - t0
        box = json.loads(args.box) if args.box else None
        if args.child in ("certify_box", "check_inclusion"):
            out["box_source"] = "grow_box of this side" if box else "FALLBACK_BOX"
        t = time.perf_counter()
        fn, forward = build(args.child, args.size, args.tree, box)
        yard, yard2 = yardstick(), yardstick(0.5)
        out.update(setup_s=time.perf_counter() - t, setup_compilations=mon.totals()["compilations"])
        out["yardstick_before"] = measure(yard, mon)[1]
        res, fig = measure(fn, mon, int(args.runs))
        out.update(fig, result=summary(res))
        if args.child == "grow_box" and res.status == "found":
            lb, ub = res.box if isinstance(getattr(res, "box", None), tuple) else (res.q_lb, res.q_ub)  # older trees
            out["box"] = [list(map(float, lb)), list(map(float, ub))]
        if forward is not None:
            out["forward"] = measure(forward, mon, int(args.runs))[1]
        y1, y2 = out.pop("yardstick_before"), measure(yard2, mon)[1]
        out.update(yardstick=dict(compile_s=0.5 * (y1["compile_s"] + y2["compile_s"]), before=y1, after=y2), ok=True)
    except BaseException as e:  # reported, not raised: the parent goes on
        out.update(error=f"{type(e).__name__}: {e}"[:2000], traceback=traceback.format_exc()[-4000:])
    out["child_wall_s"] = time.perf_counter() - t0
    print(MARK + json.dumps(out, default=lambda x: x.tolist() if hasattr(x, "tolist") else str(x)), flush=True)


def run_child(entry, side, tree, size, box, timeout, runs=3) -> dict:
    env = dict(os.environ)
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    env["PCCJAX_NO_CACHE"] = "1"
    env["PYTHONPATH"] = tree + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    cmd = [sys.executable, os.path.abspath(__file__), "--child", entry, "--side", side, "--tree", tree, "--size", size,
           "--runs", str(runs)] + (["--box", json.dumps(box)] if box else [])
    t = time.perf_counter()
    row = dict(entry=entry, side=side, tree=tree, ok=False)
    try:
        proc = subprocess.run(cmd, env=env, cwd=tree, capture_output=True, text=True, timeout=timeout)
        lines = [ln for ln in proc.stdout.splitlines() if ln.startswith(MARK)]
        if lines:
            row = json.loads(lines[-1][len(MARK):])
        else:
            row["error"] = f"child exited {proc.returncode} without a result: {(proc.stderr or proc.stdout)[-1500:].strip()}"
    except subprocess.TimeoutExpired:
        row["error"] = f"timed out after {timeout} s"
    row["process_wall_s"] = time.perf_counter() - t
    return row


def aggregate(rows) -> dict:
    """{(entry, side): figures}: the shortest times of the good repeats, their
    compilations (all of them if they differ), the yardstick; or the error."""
    agg = {}
    for key in dict.fromkeys((r["entry"], r["side"]) for r in rows):
        rs = [r for r in rows if (r["entry"], r["side"]) == key]
        good = [r for r in rs if r.get("ok")]
        if not good:
            agg[key] = dict(ok=False, error=rs[-1].get("error", "failed"))
            continue
        a = dict(ok=True, repeats=len(good), failed=len(rs) - len(good), **{m: min(r[m] for r in good) for m in MEASURES})
        a["compilations_all"] = sorted({r["compilations"] for r in good})
        a["compilations"] = max(a["compilations_all"])
        a["second_call_compilations"] = max(r["second_call_compilations"] for r in good)
        a["yard_compile_s"] = min(r["yardstick"]["compile_s"] for r in good)
        a["compile_over_yard"] = min(r["compile_s"] / r["yardstick"]["compile_s"] for r in good)
        a["jit_s"] = min(r["compile_s"] + r["trace_s"] + r["lower_s"] for r in good)
        if "forward" in good[0]:
            a["forward_run_s"] = min(r["forward"]["run_s"] for r in good)
            a["run_over_forward"] = a["run_s"] / a["forward_run_s"]
        agg[key] = a
    return agg


def _ratio(agg, field, entries):
    """current / baseline of a field (summed over ``entries``), or None."""
    cur, base = ([agg.get((e, side), {}) for e in entries] for side in ("current", "baseline"))
    if not all(c.get("ok") for c in cur) or not all(b.get("ok") for b in base):
        return None
    den = sum(b[field] for b in base)
    return sum(c[field] for c in cur) / den if den else None


def targets(agg) -> list:
    """[(target, verdict, detail)]: verdict "PASS", "FAIL" or "not measured"."""
    out = []

    def add(name, value, limit, fmt, raw=None):
        detail = "" if value is None else fmt.format(value) + (f" (raw {raw:.3f}x)" if raw else "") + f", limit {limit}"
        out.append((name, "not measured" if value is None else "PASS" if value <= limit else "FAIL", detail))

    def cur(e, field):
        return agg[(e, "current")][field] if agg.get((e, "current"), {}).get("ok") else None

    for es, limit, frac in ((["grow_box", "certify_box"], 0.25, "1/4"), (["check_inclusion"], 0.5, "1/2"),
                            (["alg1_anchored"], 0.5, "1/2")):
        add(f"{' + '.join(es)} compile <= {frac} of baseline", _ratio(agg, "compile_over_yard", es), limit,
            "{:.3f}x (yardstick-normalised)", _ratio(agg, "compile_s", es))
    add("grow_box compilations <= 8", cur("grow_box", "compilations"), 8, "{}")
    for e in ("grad_autodiff", "grad_adjoint"):
        add(f"{e}: trace + lower + compile <= 15 s", cur(e, "jit_s"), 15.0, "{:.1f} s")
        add(f"{e}: run <= 4x the forward", cur(e, "run_over_forward"), 4.0, "{:.2f}x")
    for e in ENTRIES:
        if (e, "current") in agg or (e, "baseline") in agg:
            add(f"{e}: run <= 1.05x baseline", _ratio(agg, "run_s", [e]), 1.05, "{:.3f}x")
    return out


def export(rev: str, dest: str) -> str:
    sha = subprocess.run(["git", "-C", REPO, "rev-parse", "--verify", rev + "^{commit}"], check=True,
                         capture_output=True, text=True).stdout.strip()
    archive = subprocess.Popen(["git", "-C", REPO, "archive", sha], stdout=subprocess.PIPE)
    subprocess.run(["tar", "-x", "-C", dest], stdin=archive.stdout, check=True)
    archive.stdout.close()
    if archive.wait():
        raise RuntimeError(f"git archive {rev} failed")
    return sha


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="the smaller sizes of the module docstring")
    ap.add_argument("--baseline", default=BASELINE, help=f"baseline commit (default {BASELINE})")
    ap.add_argument("--no-baseline", action="store_true", help="only the current tree")
    ap.add_argument("--current", default=REPO, help="the tree measured as 'current' (default: this checkout)")
    ap.add_argument("--repeats", type=int, default=1, help="turns of the sides per entry point; shortest kept")
    ap.add_argument("--only", default="", help="comma-separated entry points: " + ",".join(ENTRIES))
    ap.add_argument("--timeout", type=float, default=1800.0, help="seconds per child process")
    ap.add_argument("--json", default=None, help="where to write (default benchmarks/results/bench_compile[.quick].json)")
    ap.add_argument("--runs", type=int, default=3, help="timed calls after the first, in the child; shortest kept")
    for a in ("--child", "--side", "--tree", "--box", "--size"):  # a child's
        ap.add_argument(a, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        child(args)
        return 0
    entries = [e for e in args.only.split(",") if e] or list(ENTRIES)
    if any(e not in ENTRIES for e in entries):
        ap.error(f"--only: unknown {[e for e in entries if e not in ENTRIES]}, expected some of {ENTRIES}")
    entries = [e for e in ENTRIES if e in entries]  # grow_box first: its box feeds certify_box
    size = "quick" if args.quick else "full"
    current = os.path.abspath(args.current)

    sys.path.insert(0, HERE)
    import jax

    from _report import Report, machine, machine_line

    jax.config.update("jax_enable_x64", True)
    info = machine(jax)
    rep = Report("bench_compile", args.quick, info, "float64")
    print(f"pccjax bench_compile | {machine_line(info)}")
    print(f"float64, cache off, fresh process per entry point and side, size {size}: {SIZES[size]}")
    tmp = None if args.no_baseline else tempfile.mkdtemp(prefix="bench_compile_baseline_")
    rows = []
    try:
        if tmp:
            sha = export(args.baseline, tmp)
            rep.check("baseline_commit", sha)
            print(f"baseline: {args.baseline} = {sha[:12]}, exported to {tmp}")
        sides = ({"baseline": tmp} if tmp else {}) | {"current": current}
        print(f"current: {current}")
        boxes = {}
        for e in entries:
            for _ in range(args.repeats):
                for side, tree in sides.items():
                    box = boxes.get(side) if e in ("certify_box", "check_inclusion") else None
                    r = run_child(e, side, tree, size, box, args.timeout, args.runs)
                    rows.append(r)
                    if e == "grow_box" and r.get("box"):
                        boxes[side] = r["box"]
                    msg = (f"{r['compilations']} compilations, {r['compile_s']:.1f} s compiling, run {r['run_s']:.3f} s"
                           if r.get("ok") else f"FAILED: {r.get('error', '')[:300]}")
                    print(f"  {e:18s} {side:8s} {msg}  [{r['process_wall_s']:.0f} s]", flush=True)
    finally:
        if tmp:
            shutil.rmtree(tmp, ignore_errors=True)

    agg = aggregate(rows)
    print(f"\n{'entry point':18s} {'side':8s} {'compiles':>8s} {'compile s':>9s} {'/yard':>6s} {'trace+lower s':>13s} "
          f"{'first call s':>12s} {'run s':>8s}  yardstick compile s")
    for (e, side), a in agg.items():
        if not a["ok"]:
            print(f"{e:18s} {side:8s} FAILED: {a['error'][:200]}")
            continue
        n = "/".join(map(str, a["compilations_all"]))
        extra = (f"  forward run {a['forward_run_s']:.3f} s, gradient/forward {a['run_over_forward']:.2f}x"
                 if "forward_run_s" in a else "") + (f"  [second call: {a['second_call_compilations']} compilations]"
                                                     if a["second_call_compilations"] else "")
        print(f"{e:18s} {side:8s} {n:>8s} {a['compile_s']:9.2f} {a['compile_over_yard']:6.2f} "
              f"{a['trace_s'] + a['lower_s']:13.2f} {a['first_call_s']:12.2f} {a['run_s']:8.3f}  {a['yard_compile_s']:.2f}{extra}")
        for m in [m for m in MEASURES + FIGURES if m in a]:
            rep.figure(f"{e}.{side}.{m}", a[m], "" if m in UNITLESS else "s", f"{e}, {side} tree: {m} (size {size})")
    if tmp:
        print("\ncurrent / baseline (same run):")
        same = f"size {size}, same run, fresh processes, cache off"
        for e in entries:
            if not (agg.get((e, "current"), {}).get("ok") and agg.get((e, "baseline"), {}).get("ok")):
                print(f"  {e:18s} not measured (a side failed)")
                continue
            ratio = lambda f: f"{rep.ratio(f'{e}.{f}', f'{e}.current.{f}', f'{e}.baseline.{f}', same):.3f}x"  # noqa: E731
            v = {f: ratio(f) if agg[(e, "baseline")][f] else "-"
                 for f in ("compile_s", "compile_over_yard", "compilations", "run_s")}
            print(f"  {e:18s} compile {v['compile_s']} raw, {v['compile_over_yard']} yardstick-normalised; "
                  f"compilations {v['compilations']}; run {v['run_s']}")
    print("\ntargets (current vs baseline of this run):")
    for name, verdict, detail in targets(agg):
        print(f"  {name}: {verdict}{': ' + detail if detail else ''}")
        rep.check(f"target: {name}", dict(verdict=verdict, detail=detail))
    rep.table("runs", [{k: v for k, v in r.items() if k != "traceback"} for r in rows])
    rep.check("failed_children", [dict(entry=r["entry"], side=r["side"], error=r.get("error"),
                                       traceback=r.get("traceback")) for r in rows if not r.get("ok")])
    rep.check("pccjax_files", sorted({f"{r['side']}: {r.get('pccjax_file')}" for r in rows}))
    print(f"\nfigures written to {rep.write(args.json)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
