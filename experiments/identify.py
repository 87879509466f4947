"""Identification experiment: fit the model of a soft robot to noisy closed-loop motion.

A "true" robot whose masses, stiffnesses and dampings are 20-40 % off the nominal
(a random sign and size per parameter and segment, from ``--seed``) tracks a
sum-of-sines reference under the PD controller of eq. 17 (with the *nominal*
model) and the optimal allocation; the record is simulated by
:func:`pccjax.simulate` (RK4 at 1 kHz, zero-order hold) and 1 mm / 1 mrad Gaussian noise is
added to the measured configurations (no velocities are measured). From the
nominal guess:

1. ``method="equation_error"`` (Levenberg-Marquardt), momentum form on
   Savitzky-Golay velocities;
2. ``method="rollout"`` (Levenberg-Marquardt, multiple shooting over windows of
   100 steps, free window initial states with a continuity penalty, started from
   the Savitzky-Golay fit of the record, the errors divided by the noise std),
   started from the equation-error fit, on the first ``rollout_samples`` samples
   of the record. The free initial
   states matter: with the window starts fixed at the smoothed record the
   errors in those starts bias the fit (measured, one segment, 1 s: axial
   damping -51 %).

Both fits then predict a held-out motion (another reference and start) open loop,
from its initial state with its measured forces, compared with the noise-free
record. Writes into ``--out`` (default ``results/identify/``):

- ``loss.png``: loss against iteration for both fits;
- ``parameters.png``: relative error of every parameter against iteration;
- ``heldout.png``: predicted against measured motion on the held-out record;
- ``metrics.json`` (atomically): true, nominal and fitted values, relative
  errors, held-out RMS errors, fit statuses, timings, settings.

Run from the repository root::

    python experiments/identify.py            # two segments, 15 min on 2 cores at load average 7
    python experiments/identify.py --small    # one segment, 2 s record, 5 min at load average 7
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import pccjax as pj  # noqa: E402
from pccjax import PDController, Reference, State, default_gains  # noqa: E402
from pccjax import simulate, trajectory_reference  # noqa: E402
from pccjax.cli import write_json_atomic  # noqa: E402
from pccjax.identification import (  # noqa: E402
    DEFAULT_PARAMETERS,
    ForcePlayback,
    MotionData,
    fit_parameters,
    motion_data_from_trajectory, FitOptions,
)

NOISE = 1e-3  # [m] on dL, [rad] on kx, ky


def settings(small: bool) -> dict:
    """Record sizes (1 kHz sampling), filter and optimiser settings.

    The equation error is the momentum form (``formulation="momentum"``: eq. 1
    integrated against 200-sample kernels, velocities from a 21-sample
    Savitzky-Golay fit, no accelerations): on the two-segment records with 1 mm
    noise the acceleration form is biased by the noise in the filtered
    accelerations (narrow filters) or by the filter's distortion of the motion
    (wide filters), by tens of percent on the base bending stiffness. The rollout
    fit uses the first ``rollout_samples`` samples of the record (its cost grows
    with the length) and divides the configuration errors by the noise std
    (``q_scale``: maximum likelihood)."""
    common = dict(dt=1e-3, window=100, filter_window=21, filter_order=4, kernel_window=200,
                  rollout_steps=30)
    if small:
        return dict(common, segments=1, train_steps=2000, heldout_steps=1000,
                    rollout_samples=2001, ee_steps=100)
    return dict(common, segments=2, train_steps=4000, heldout_steps=2000,
                rollout_samples=3001, ee_steps=100)


def make_robots(n: int, rng):
    nominal = pj.make_robot(
        n, mass=0.4, bend_stiffness=0.1, axial_stiffness=100.0, bend_damping=0.02,
        axial_damping=0.2,
    )
    changes = {}
    for name in DEFAULT_PARAMETERS:
        size = rng.uniform(0.2, 0.4, size=n)
        sign = rng.choice([-1.0, 1.0], size=n)
        changes[name] = np.asarray(getattr(nominal, name)) * (1.0 + sign * size)
    return nominal, nominal.replace(**changes)


def sines(rng, n: int, tones: int = 3):
    """A random sum-of-sines reference t -> (3n,) (curvature chart), three tones per
    coordinate: bending 0.15-0.5 rad at 1.5-10 rad/s, dL -0.25 m with 3-6 cm tones
    at 10-30 rad/s.

    The excitation is sized by the parameters' linearised standard errors (the
    rollout fit's residual Jacobian at the true parameters, two segments, 2 s,
    1 mm noise). The former reference (two tones, bending 0.1-0.4 rad at 1.5-7
    rad/s, dL 2-4 cm at 4-11 rad/s) left the axial dampings (the damping force is
    about 1 % of the axial force at those speeds) and the base bending stiffness
    (its torque is a few percent of the gravity torque of both segments on the
    base) weakly determined: standard error 5.2 % (axial damping[0]) and 3.5 %
    (bend stiffness[0]) for seed 0, where the fit was measured 4.5 % off; with
    this reference 0.4-0.9 % (seeds 0-2), and 0.5-1.0 % with the errors divided
    by the noise std instead of the coordinates' spreads."""
    amp = np.concatenate([rng.uniform(0.15, 0.5, (n, 2, tones)), rng.uniform(0.03, 0.06, (n, 1, tones))], 1)
    freq = np.concatenate([rng.uniform(1.5, 10.0, (n, 2, tones)), rng.uniform(10.0, 30.0, (n, 1, tones))], 1)
    phase = rng.uniform(0, 2 * math.pi, (n, 3, tones))
    offset = np.tile([0.0, 0.0, -0.25], n).reshape(n, 3)
    amp, freq, phase, offset = (jnp.asarray(a.reshape(3 * n, -1) if a.ndim == 3 else a.reshape(3 * n))
                                for a in (amp, freq, phase, offset))
    return lambda t: offset + jnp.sum(amp * jnp.sin(freq * t + phase), axis=-1)


def closed_loop_record(true, nominal, ref_fn, dt, steps):
    ts = jnp.arange(steps) * dt
    ref = Reference(*jax.vmap(trajectory_reference(ref_fn, chart="curvature"))(ts))
    controller = PDController(default_gains(nominal, bandwidth=8.0), model=nominal)
    traj = simulate(true, controller, State(ref.k[0], jnp.zeros_like(ref.k[0])), dt=dt, n_steps=steps,
                    reference=ref)
    if not bool(traj.finite):
        raise RuntimeError("the closed-loop record blew up; try another --seed")
    return motion_data_from_trajectory(traj)


def predict(robot, data, dt):
    """Open-loop prediction of a record: its forces played back from its first state."""
    steps = data.t.shape[0] - 1
    traj = simulate(robot, ForcePlayback(jnp.asarray(data.f[:-1]), dt),
                    State(jnp.asarray(data.q[0]), jnp.asarray(data.qd[0])), dt=dt, n_steps=steps)
    return np.asarray(traj.k)


def values(robot):
    return {n: np.asarray(getattr(robot, n)).tolist() for n in DEFAULT_PARAMETERS}


def rel_errors(robot, true):
    return {n: (np.asarray(getattr(robot, n)) / np.asarray(getattr(true, n)) - 1).tolist()
            for n in DEFAULT_PARAMETERS}


def plots(out: Path, fits: dict, true, heldout, predictions, dt):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for label, res in fits.items():
        ax.semilogy(res.losses, label=label)
    ax.set_xlabel("iteration")
    ax.set_ylabel("loss (normalised mean square)")
    ax.set_title("Loss")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "loss.png", dpi=120)
    plt.close(fig)

    fig, axes = plt.subplots(1, len(fits), figsize=(6 * len(fits), 4), squeeze=False)
    for ax, (label, res) in zip(axes[0], fits.items()):
        for name in DEFAULT_PARAMETERS:
            h = res.history[name] / np.asarray(getattr(true, name))[None, :] - 1
            for i in range(h.shape[1]):
                ax.plot(100 * h[:, i], label=f"{name}[{i}]")
        ax.axhline(0, color="k", lw=0.5)
        ax.set_xlabel("iteration")
        ax.set_ylabel("relative error [%]")
        ax.set_title(f"Parameters: {label}")
    axes[0][-1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "parameters.png", dpi=120)
    plt.close(fig)

    m = heldout.q.shape[1]
    fig, axes = plt.subplots(m, 1, figsize=(8, 1.8 * m), sharex=True, squeeze=False)
    names = ["kx", "ky", "dL"]
    for j in range(m):
        ax = axes[j][0]
        ax.plot(heldout.t, heldout.q[:, j], "k.", ms=1.5, label="measured")
        for label, k in predictions.items():
            ax.plot(heldout.t, k[:, j], label=label, lw=1)
        ax.set_ylabel(f"{names[j % 3]}{j // 3 + 1}")
    axes[0][0].legend(fontsize=7, ncol=4)
    axes[-1][0].set_xlabel("t [s]")
    fig.suptitle("Held-out record: open-loop prediction vs measurement")
    fig.tight_layout()
    fig.savefig(out / "heldout.png", dpi=120)
    plt.close(fig)


def run(out: Path, seed: int, small: bool) -> dict:
    cfg = settings(small)
    rng = np.random.default_rng(seed)
    n, dt = cfg["segments"], cfg["dt"]
    nominal, true = make_robots(n, rng)
    t0 = time.perf_counter()
    train = closed_loop_record(true, nominal, sines(rng, n), dt, cfg["train_steps"])
    heldout = closed_loop_record(true, nominal, sines(rng, n), dt, cfg["heldout_steps"])
    t_data = time.perf_counter() - t0
    train_meas = train._replace(q=train.q + NOISE * rng.normal(size=train.q.shape), qd=None)
    held_meas = heldout._replace(q=heldout.q + NOISE * rng.normal(size=heldout.q.shape))

    timings, fits = {"data": t_data}, {}
    t0 = time.perf_counter()
    fits["equation error"] = fit_parameters(
        nominal,
        train_meas,
        options=FitOptions(method="equation_error", optimizer="levenberg_marquardt", n_steps=cfg["ee_steps"], filter_window=cfg["filter_window"], filter_order=cfg["filter_order"], formulation="momentum", kernel_window=cfg["kernel_window"]),
    )
    timings["equation_error"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    m = cfg["rollout_samples"]
    head = MotionData(t=train_meas.t[:m], q=train_meas.q[:m], f=train_meas.f[:m])
    fits["rollout"] = fit_parameters(
        fits["equation error"].robot,
        head,
        options=FitOptions(method="rollout", optimizer="levenberg_marquardt", n_steps=cfg["rollout_steps"], window=cfg["window"], free_initial_states=True, filter_window=cfg["filter_window"], filter_order=cfg["filter_order"], q_scale=NOISE),
    )
    timings["rollout"] = time.perf_counter() - t0

    # held-out: predict from the record's exact initial state, so that the error
    # measures the model alone. (From the noisy q[0] the open-loop drift of that
    # 1 mm start error dominates: measured, --small seed 0 (the former two-tone
    # excitation), the true model's own
    # RMS is then 7.3e-4, the rollout fit's 7.6e-4 and the equation-error fit's
    # 3.8e-4 -- below the true model's, as its 8 % low axial damping happens to
    # damp the start error.)
    predictions = {label: predict(r.robot, heldout, dt) for label, r in fits.items()}
    predictions["nominal"] = predict(nominal, heldout, dt)
    rms = {label: float(np.sqrt(np.mean((k - heldout.q) ** 2))) for label, k in predictions.items()}

    out.mkdir(parents=True, exist_ok=True)
    plots(out, fits, true, held_meas, predictions, dt)
    metrics = {
        "seed": seed,
        "small": small,
        "settings": cfg,
        "noise_std": NOISE,
        "true": values(true),
        "nominal": values(nominal),
        "nominal_rel_error": rel_errors(nominal, true),
        "fitted": {label: values(r.robot) for label, r in fits.items()},
        "rel_error": {label: rel_errors(r.robot, true) for label, r in fits.items()},
        "max_abs_rel_error": {
            label: float(max(abs(e) for v in rel_errors(r.robot, true).values() for e in v))
            for label, r in fits.items()
        },
        "heldout_rms": rms,
        "heldout_rms_units": "curvature-chart q: rad for kx, ky; m for dL (vs the noise-free record)",
        "heldout_rms_note": "open loop from the record's exact initial state, its measured forces played back",
        "status": {label: r.status._asdict() for label, r in fits.items()},
        "timings_s": timings,
        "machine": {"platform": platform.platform(), "python": sys.version.split()[0],
                    "jax": jax.__version__, "device": str(jax.devices()[0])},
    }
    write_json_atomic(out / "metrics.json", metrics)
    return metrics


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=Path("results/identify"))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--small", action="store_true", help="one segment, short records")
    parser.add_argument("--json", action="store_true",
                        help="end with one JSON line (errors, held-out RMS, timings)")
    args = parser.parse_args(argv)
    m = run(args.out, args.seed, args.small)
    for label in m["max_abs_rel_error"]:
        print(f"{label:15s} max |rel. error| {100 * m['max_abs_rel_error'][label]:.3f} %   "
              f"held-out RMS {m['heldout_rms'][label]:.2e}   {m['status'][label]['message']}")
    print(f"{'nominal':15s} held-out RMS {m['heldout_rms']['nominal']:.2e}")
    print(f"wrote {args.out}/loss.png, parameters.png, heldout.png, metrics.json")
    if args.json:
        print(json.dumps({k: m[k] for k in ("max_abs_rel_error", "heldout_rms", "timings_s")}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
