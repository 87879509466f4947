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
# # The feasible-set workflow on your own scenario
#
# Define obstacles, tip targets and configurations the box must contain; find the
# configuration box where the robot can hold itself (Alg. 1, paper Sec. VI),
# certify it, and look at its tip workspace.

# %%
import os

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp
import numpy as np

import pccjax as p
from pccjax import plotting
from pccjax import (CertifyOptions, FindBoxOptions, certify_box, config_margins, find_feasible_box, grow_box, is_feasible,
                    make_scenario, tip_workspace, voxel_volume)

SMALL = os.environ.get("PCCJAX_NOTEBOOK_SIZE", "full") == "small"
N_TRIALS = N_CHECK = 100 if SMALL else 1000
N_CERTIFY = 2**12 if SMALL else 1_000_000
BLOCK = 2**9 if SMALL else 2**12  # samples per device call: the final checks and the certification share it
# grow_box's budget counts every evaluation (IK, gradient steps at their measured cost, final checks),
# a tenth of Alg. 1's nominal checks at the full size, at the small one the anchors, five final checks and some growth
GROW = (p.GrowOptions(n_check_budget=40000, final=p.CertifyOptions(n_samples=BLOCK, n_starts=4, n_pgd_steps=40))
        if SMALL else p.GrowOptions(n_check_budget=N_TRIALS * N_CHECK // 10, final=p.CertifyOptions(n_samples=BLOCK)))

# %% [markdown]
# A user-defined robot (three shorter segments, lighter and stiffer than the paper's)
# and a scenario: one wall, one tip target box, and the straight pose to be included.
# The same can be written as a TOML file and read with `load_scenario`. (Any segment
# count works; three, like the paper's robot, lets this notebook reuse executables
# that the experiments compiled when both run in one test session.)

# %%
robot = p.make_robot(3, rest_length=0.6, mass=0.2, bend_stiffness=0.15, axial_stiffness=120.0, delta=0.15)
straight = [0.0, 0.0, -0.1] * 3
scenario = make_scenario(
    robot,
    obstacles=[([0.35, -0.2, 0.0], [0.5, 0.2, 1.6])],
    targets=[([-0.8, -0.2, 0.9], [-0.4, 0.2, 1.4])],
    target_configurations=straight,
)
m = config_margins(robot, scenario, jnp.asarray(straight))
print(m)
print("straight pose feasible:", bool(is_feasible(m)))

# %% [markdown]
# Alg. 1 in the paper's sampling and anchored at the straight pose (docs/feasibility.md §1),
# then the face-by-face growth from the straight pose and an IK solution reaching the
# target, with a tenth of the budget (its own final checks included):

# %%
key = jax.random.PRNGKey(0)
for mode in ("paper", "anchored"):
    alg1 = find_feasible_box(key, robot, scenario, options=FindBoxOptions(n_trials=N_TRIALS, n_check=N_CHECK, mode=mode))
    print(mode, alg1.status, "objective", alg1.objective, "configurations evaluated", alg1.n_evaluated)
res = grow_box(key, robot, scenario, options=GROW)
print("grow", res.status, "objective", res.objective, "configurations evaluated", res.n_evaluated)
if alg1.objective > res.objective:
    res = alg1
box = res.box

# %% [markdown]
# Certification: fresh samples, corners, face centres, and a projected-gradient
# search for the worst margin inside the box.

# %%
if res.status == "found":
    cert = certify_box(
        jax.random.PRNGKey(1),
        robot,
        scenario,
        box,
        options=CertifyOptions(n_samples=N_CERTIFY, block_size=BLOCK),
    )
    print("certified:", bool(cert.certified), "min margin:", float(cert.min_margin))
    tips = tip_workspace(jax.random.PRNGKey(2), robot, box, n_samples=10_000 if SMALL else 100_000)
    print("workspace volume (5 cm voxels):", voxel_volume(tips), "m^3")
    fig, ax = plotting.figure_3d((5, 5))
    plotting.draw_scenario(ax, scenario)
    plotting.draw_points(ax, tips)
    pts = [plotting.draw_robot(ax, robot, q) for q in (box[0], box[1])]
    plotting.set_equal_3d(ax, np.concatenate([np.asarray(tips)] + pts))
