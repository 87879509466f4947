"""Paper Fig. 10: time series of both tracking tasks (square, walled box): q against
q_ref, tip against its reference (dashed), all chamber forces (f <= 0 throughout),
for the paper's linear interpolation in q and for the quintic time scaling.

The linear interpolation has velocity jumps at every waypoint, so its reference
acceleration is a train of impulses (infinite in the limit; on the sampled reference
it is zero inside a segment and the controller sees the jump through KD): the
metrics report the largest commanded chamber-force change per step, which shows
the spikes of paper Fig. 10(f), for both profiles.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common  # noqa: E402
import _tracking  # noqa: E402

NAME = "fig10_timeseries"
TASKS = (("square", "track_square"), ("box", "track_box"))
PROFILES = ("linear", "quintic")


def _plot(res, label, path):
    from pccjax import plotting

    plt = plotting.pyplot()
    t = res["t"]
    fig, axes = plt.subplots(3, 1, figsize=(9, 9), sharex=True)
    n3 = res["q"].shape[1]
    colors = plt.cm.tab10(np.arange(n3) % 10)
    for j in range(n3):
        axes[0].plot(t, res["k"][:, j], color=colors[j], lw=1)
        axes[0].plot(t, res["k_ref"][:, j], "--", color=colors[j], lw=0.8)
    axes[0].set_ylabel("k = (kx, ky, dL) per segment\n(solid) vs k_ref (dashed)")
    for j, c in enumerate(("tab:red", "tab:green", "tab:blue")):
        axes[1].plot(t, res["tip"][:, j], color=c, lw=1, label="xyz"[j])
        axes[1].plot(t, res["tip_ref"][:, j], "--", color=c, lw=0.8)
    axes[1].set_ylabel("tip [m] (dashed: reference)")
    axes[1].legend(fontsize=8, ncol=3)
    axes[2].plot(t, res["f"], lw=0.8)
    axes[2].axhline(0.0, color="k", lw=0.8)
    axes[2].set_ylabel("chamber forces f [N]")
    axes[2].set_xlabel("t [s]")
    axes[0].set_title(label, fontsize=10)
    plotting.save_figure(fig, path)


def run(out: Path, *, seed: int = 0, size: str = "full") -> dict:
    out = Path(out)
    _common.check_size(size)
    metrics = {"experiment": NAME, "size": size, "seed": seed, "tasks": {}}
    figures, ok = [], True
    for label, task in TASKS:
        metrics["tasks"][label] = {}
        for profile in PROFILES:
            res = _tracking.task(task, size, seed, profile)
            if res["status"] != "ok":
                metrics["tasks"][label][profile] = {"status": res["status"]}
                ok = False
                continue
            m = dict(res["metrics"])
            df = np.abs(np.diff(res["f"], axis=0)).max(axis=1)
            m["max_force_change_per_step_N"] = float(df.max())
            m["p99_force_change_per_step_N"] = float(np.quantile(df, 0.99))
            m["forces_nonpositive"] = m["max_chamber_force_N"] <= 0.0
            metrics["tasks"][label][profile] = m
            name = f"fig10_{label}_{profile}.png"
            _plot(res, f"Fig. 10: {label} task, {profile} interpolation in q", out / name)
            figures.append(name)
        if all(p in metrics["tasks"][label] and "max_force_change_per_step_N" in metrics["tasks"][label][p]
               for p in PROFILES):
            lin, quin = (metrics["tasks"][label][p] for p in PROFILES)
            metrics["tasks"][label]["quintic_removes_spikes"] = bool(
                quin["max_force_change_per_step_N"] < lin["max_force_change_per_step_N"])
    metrics["figures"] = figures
    metrics["status"] = "ok" if ok else "some task found no box"
    _common.write_metrics(out, metrics)
    return metrics


if __name__ == "__main__":
    sys.exit(_common.script_main(sys.modules[__name__]))
