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
# # Tracking tasks: the full pipeline of paper Fig. 3
#
# feasible box -> constrained IK (eq. 20) -> trajectory -> PD + compensation (eq. 17)
# -> alpha^-1 -> optimal allocation -> chamber forces -> plant. The experiment
# scripts `experiments/fig8_square.py` and `fig9_box.py` run the same code at full size.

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
import _tracking  # noqa: E402

SIZE = os.environ.get("PCCJAX_NOTEBOOK_SIZE", "full")  # "small": the short version the tests run

# %% [markdown]
# The square task: five targets in free space.

# %%
res = _tracking.task("track_square", SIZE, 0, "quintic")
print(res["status"], res.get("box"))
if res["status"] == "ok":
    for k, v in res["metrics"].items():
        print(f"{k}: {v}")

# %%
if res["status"] == "ok":
    fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    axes[0].plot(res["t"], res["tip"], lw=1)
    axes[0].plot(res["t"], res["tip_ref"], "--", lw=0.8)
    axes[0].set_ylabel("tip [m]")
    axes[1].plot(res["t"], res["f"], lw=0.8)
    axes[1].axhline(0, color="k", lw=0.8)
    axes[1].set_ylabel("chamber forces [N]")
    axes[1].set_xlabel("t [s]")
    print("largest chamber force (must be <= 0):", res["f"].max())
