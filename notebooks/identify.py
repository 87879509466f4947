# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#       format_version: '1.3'
#       jupytext_version: 1.19.8
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # Identifying a soft robot's parameters from its motion
#
# `pccjax.identification.fit_parameters` fits masses, stiffnesses and dampings of
# the PCC model (eq. 1 of Della Santina, Bicchi and Rus 2019) to a record of
# measured configurations and chamber forces. Here a "true" robot whose every
# parameter is 20-40 % off the nominal guess tracks a three-tone sum-of-sines
# reference under the PD controller of eq. 17 (which uses the *nominal* model);
# 1 mm / 1 mrad noise is added to the measured configurations, and no velocities
# are measured. We fit
#
# 1. by **equation error** (eq. 1 in momentum form: integrated against smooth
#    kernels, velocities from a Savitzky-Golay fit, no accelerations; fast), then
# 2. by **rollout** (multiple-shooting simulation error over 100-step windows, the
#    window initial states free and tied by a continuity penalty, errors divided by
#    the noise std), started from 1,
#
# both with the built-in Levenberg-Marquardt solver
# (`optimizer="levenberg_marquardt"`; any optax optimiser works too, in many more
# evaluations), and compare the open-loop predictions of a held-out motion.
# The data, robots and settings are those of `experiments/identify.py`: full size is
# its two-segment run (about 15 min on 2 cores); the test run executes this notebook
# at `PCCJAX_NOTEBOOK_SIZE=small`: one segment, equation error only (the rollout fit
# compiles its Jacobian in about a minute on 2 cores).

# %%
import os
import sys
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import matplotlib.pyplot as plt
import numpy as np

ROOT = Path.cwd() if (Path.cwd() / "experiments").is_dir() else Path.cwd().parent
sys.path.insert(0, str(ROOT / "experiments"))
import identify as experiment  # noqa: E402
from pccjax.identification import DEFAULT_PARAMETERS, MotionData, fit_parameters, FitOptions  # noqa: E402

SMALL = os.environ.get("PCCJAX_NOTEBOOK_SIZE", "full") == "small"
cfg = experiment.settings(SMALL)
n, DT, NOISE = cfg["segments"], cfg["dt"], experiment.NOISE
print(f"{n} segment(s), {cfg['train_steps'] * DT:.0f} s record at 1 kHz, dtype", jax.numpy.zeros(()).dtype)

# %% [markdown]
# ## Data: closed-loop excitation, sensor noise

# %%
rng = np.random.default_rng(0)
nominal, true = experiment.make_robots(n, rng)
train = experiment.closed_loop_record(true, nominal, experiment.sines(rng, n), DT, cfg["train_steps"])
heldout = experiment.closed_loop_record(true, nominal, experiment.sines(rng, n), DT, cfg["heldout_steps"])
measured = train._replace(q=train.q + NOISE * rng.normal(size=train.q.shape), qd=None)
for name in DEFAULT_PARAMETERS:
    print(f"{name:16s} nominal {np.asarray(getattr(nominal, name))}  true {np.asarray(getattr(true, name))}")

# %% [markdown]
# ## Fits

# %%
fits = {"equation error": fit_parameters(
    nominal,
    measured,
    options=FitOptions(method="equation_error", optimizer="levenberg_marquardt", n_steps=cfg["ee_steps"], filter_window=cfg["filter_window"], filter_order=cfg["filter_order"], formulation="momentum", kernel_window=cfg["kernel_window"]),
)}
if not SMALL:
    m = cfg["rollout_samples"]
    head = MotionData(t=measured.t[:m], q=measured.q[:m], f=measured.f[:m])
    fits["rollout"] = fit_parameters(
        fits["equation error"].robot,
        head,
        options=FitOptions(method="rollout", optimizer="levenberg_marquardt", n_steps=cfg["rollout_steps"], window=cfg["window"], free_initial_states=True, filter_window=cfg["filter_window"], filter_order=cfg["filter_order"], q_scale=NOISE),
    )
for label, res in fits.items():
    err = experiment.rel_errors(res.robot, true)
    worst = max(abs(e) for v in err.values() for e in v)
    print(f"{label}: largest |relative error| {100 * worst:.2f} % | {res.status.message}")
    for name, e in err.items():
        print(f"    {name:16s}", "  ".join(f"{100 * x:+.2f}%" for x in e))

# %%
fig, axes = plt.subplots(1, 1 + len(fits), figsize=(5 * (1 + len(fits)), 3.5))
for label, res in fits.items():
    axes[0].semilogy(res.losses, label=label)
axes[0].set(xlabel="iteration", ylabel="loss", title="loss")
axes[0].legend()
for ax, (label, res) in zip(axes[1:], fits.items()):
    for name in DEFAULT_PARAMETERS:
        h = res.history[name] / np.asarray(getattr(true, name))[None, :] - 1
        for i in range(h.shape[1]):
            ax.plot(100 * h[:, i], label=f"{name}[{i}]")
    ax.set(xlabel="iteration", ylabel="relative error [%]", title=label)
axes[-1].legend(fontsize=7)

# %% [markdown]
# ## Held-out prediction (open loop: measured forces played back from the record's initial state)

# %%
predictions = {"nominal": experiment.predict(nominal, heldout, DT)}
predictions.update({label: experiment.predict(res.robot, heldout, DT) for label, res in fits.items()})
fig, axes = plt.subplots(3 * n, 1, figsize=(9, 2 * 3 * n), sharex=True)
for label, k in predictions.items():
    print(f"{label:15s} held-out RMS error {np.sqrt(np.mean((k - heldout.q) ** 2)):.2e} (rad, m)")
    for j, ax in enumerate(axes):
        ax.plot(heldout.t, k[:, j], label=label, lw=1)
for j, ax in enumerate(axes):
    ax.plot(heldout.t, heldout.q[:, j], "k:", label="measured (noise-free)")
    ax.set_ylabel(f"{('kx', 'ky', 'dL')[j % 3]}{j // 3 + 1}")
axes[0].legend(fontsize=7, ncol=4)
axes[-1].set_xlabel("t [s]")
