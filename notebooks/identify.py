# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#       format_version: '1.3'
#       jupytext_version: 1.19.7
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
# measured configurations and chamber forces. Here a one-segment "true" robot,
# 20-40 % off the nominal guess, tracks a sum-of-sines reference under the PD
# controller of eq. 17 (which uses the *nominal* model); 1 mm / 1 mrad noise is
# added to the measured configurations. We fit
#
# 1. by **equation error** (eq. 1 on Savitzky-Golay derivatives: fast), then
# 2. by **rollout** (multiple-shooting simulation error, the window initial states
#    free and tied by a continuity penalty), started from 1,
#
# both with the built-in Levenberg-Marquardt solver
# (`optimizer="levenberg_marquardt"`; any optax optimiser works too, in many more
# evaluations),
# and compare the open-loop predictions of a held-out motion.
# `experiments/identify.py` is the full-size version of this notebook.

# %%
import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np
import pccjax as pj
from pccjax._control import PDController, Reference, State, default_gains
from pccjax._simulation import simulate, trajectory_reference
from pccjax.identification import (
    ForcePlayback,
    fit_parameters,
    motion_data_from_trajectory,
)

NAMES = ("mass", "bend_stiffness", "axial_stiffness", "bend_damping", "axial_damping")
nominal = pj.make_robot(1, mass=0.4, bend_stiffness=0.1, axial_stiffness=100.0,
                        bend_damping=0.02, axial_damping=0.2)
true = pj.make_robot(1, mass=0.5, bend_stiffness=0.13, axial_stiffness=80.0,
                     bend_damping=0.028, axial_damping=0.27)
DT, STEPS, NOISE = 1e-3, 2000, 1e-3  # 1 kHz, 2 s
# the test run executes the notebook at PCCJAX_NOTEBOOK_SIZE=small: equation error only
# (the rollout fit compiles its Jacobian in about a minute on 2 cores, then runs 20
# windows per evaluation)
import os  # noqa: E402

SMALL = os.environ.get("PCCJAX_NOTEBOOK_SIZE", "full") == "small"

# %% [markdown]
# ## Data: closed-loop excitation, sensor noise

# %%
def sines(amp, freq, phase, offset):
    amp, freq, phase, offset = map(jnp.asarray, (amp, freq, phase, offset))
    return lambda t: offset + jnp.sum(amp * jnp.sin(freq * t + phase), axis=-1)


def record(ref_fn):
    ts = jnp.arange(STEPS) * DT
    ref = Reference(*jax.vmap(trajectory_reference(ref_fn, chart="curvature"))(ts))
    controller = PDController(default_gains(nominal, bandwidth=8.0), model=nominal)
    traj = simulate(true, controller, State(ref.k[0], jnp.zeros(3)), dt=DT, steps=STEPS, reference=ref)
    return motion_data_from_trajectory(traj)


train = record(sines([[0.5, 0.2], [0.4, 0.1], [0.05, 0.03]], [[2.1, 5.3], [3.2, 7.0], [6.1, 11.0]],
                     [[0, 0], [1, 0], [0, 0.5]], [0, 0, -0.25]))
heldout = record(sines([[0.3, 0.25], [0.5, 0.1], [0.04, 0.03]], [[1.7, 4.1], [2.6, 6.3], [5.2, 9.0]],
                       [[0.3, 1], [0, 2], [1, 0]], [0.1, -0.1, -0.2]))
rng = np.random.default_rng(0)
measured = train._replace(q=train.q + NOISE * rng.normal(size=train.q.shape), qd=None)

# %% [markdown]
# ## Fits

# %%
# the equation error on the whole record, with a wide (+-100 ms) filter against the noise
ee = fit_parameters(nominal, measured, method="equation_error", optimizer="levenberg_marquardt",
                    filter_window=201, filter_order=4)
# the rollout on the whole record: 20 windows of 100 steps, free initial states
# (started from the smoothed record; with fixed starts their errors bias the fit)
fits = [("equation error", ee)]
if not SMALL:
    ro = fit_parameters(ee.robot, measured, method="rollout", optimizer="levenberg_marquardt",
                        steps=30, window=100, free_initial_states=True, filter_window=201,
                        filter_order=4)
    fits.append(("rollout", ro))
for label, res in fits:
    err = [100 * (float(getattr(res.robot, n)[0]) / float(getattr(true, n)[0]) - 1) for n in NAMES]
    print(f"{label:15s}", "  ".join(f"{n} {e:+.2f}%" for n, e in zip(NAMES, err)), "|", res.status.message)

# %%
fig, axes = plt.subplots(1, 1 + len(fits), figsize=(5 * (1 + len(fits)), 3.5))
for label, res in fits:
    axes[0].semilogy(res.losses, label=label)
axes[0].set(xlabel="iteration", ylabel="loss", title="loss")
axes[0].legend()
for ax, (label, res) in zip(axes[1:], fits):
    for n in NAMES:
        ax.plot(100 * (res.history[n][:, 0] / float(getattr(true, n)[0]) - 1), label=n)
    ax.set(xlabel="iteration", ylabel="relative error [%]", title=label)
axes[-1].legend(fontsize=7)

# %% [markdown]
# ## Held-out prediction (open loop: measured forces played back)

# %%
def predict(robot, data):
    traj = simulate(robot, ForcePlayback(jnp.asarray(data.f[:-1]), DT),
                    State(jnp.asarray(data.q[0]), jnp.asarray(data.qd[0])), dt=DT, steps=STEPS)
    return np.asarray(traj.k)


fig, axes = plt.subplots(3, 1, figsize=(9, 6), sharex=True)
for label, robot in [("nominal", nominal)] + [(lbl, res.robot) for lbl, res in fits]:
    k = predict(robot, heldout)
    print(f"{label:15s} held-out RMS error {np.sqrt(np.mean((k - heldout.q) ** 2)):.2e}")
    for j, ax in enumerate(axes):
        ax.plot(heldout.t, k[:, j], label=label)
for j, (ax, name) in enumerate(zip(axes, ("kx", "ky", "dL"))):
    ax.plot(heldout.t, heldout.q[:, j], "k:", label="measured")
    ax.set_ylabel(name)
axes[0].legend(fontsize=7, ncol=4)
axes[-1].set_xlabel("t [s]")
