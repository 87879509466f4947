# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # A tour of the pccjax model
#
# Kinematics, dynamics and the allocation cone of the paper's robot
# (Della Santina, Bicchi and Rus 2019, Sec. II, IV-V). Everything is a pure JAX
# function: jit, vmap and grad apply directly.

# %%
import os

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np

import pccjax as p
from pccjax import plotting

SMALL = os.environ.get("PCCJAX_NOTEBOOK_SIZE", "full") == "small"
robot = p.paper_robot()
print(robot.n_segments, "segments,", robot.actuation, "actuation, dtype", robot.dtype)

# %% [markdown]
# ## Kinematics
# The paper's chart is `(phi, theta, dL)` per segment; the curvature chart
# `(theta cos phi, theta sin phi, dL)` is regular at the straight pose.

# %%
q = jnp.array([0.0, 0.4, -0.3, 1.5, 0.5, -0.2, 3.0, 0.6, -0.1])
print("tip", p.tip_position(robot, q))
print("check points (mid/end of each segment)\n", p.check_points(robot, q))
fig, ax = plotting.figure_3d((5, 5))
pts = [plotting.draw_robot(ax, robot, s * q) for s in (0.0, 0.5, 1.0)]
plotting.set_equal_3d(ax, np.concatenate(pts))

# %% [markdown]
# The tip Jacobian by autodiff, finite at the straight pose:

# %%
J = jax.jacfwd(lambda x: p.tip_position(robot, x, chart="curvature"))(jnp.zeros(9))
print(np.round(np.asarray(J), 4))

# %% [markdown]
# ## Dynamics (eq. 1)
# `B(q) qdd + C(q, qd) qd + G(q) + K q + D qd = g(q) f`, every term derived from the energies.

# %%
B = p.mass_matrix(robot, q)
G = p.gravity_vector(robot, q)
print("eig B:", np.round(np.linalg.eigvalsh(np.asarray(B)), 5))
print("G:", np.round(np.asarray(G), 4))
T, V = p.energy(robot, q, jnp.ones(9))
print(f"kinetic {float(T):.4f} J, potential {float(V):.4f} J")

# %% [markdown]
# ## The steady-state wrench and the allocation cone (eq. 15, 16, 18)
# Vacuum chambers pull only (`f <= 0`): a local wrench `(tau_x, tau_y, f_z)` is
# producible iff `-Delta f_z >= |tau_x| + |tau_y|` (a cone). Here the bending
# moments that hold the robot still, on a grid of bends of the first segment:

# %%
n_grid = 21 if SMALL else 61
phis, thetas = np.meshgrid(np.linspace(0, 2 * np.pi, n_grid), np.linspace(0, 1.5, n_grid))
grid = np.zeros((phis.size, 9))
grid[:, 0], grid[:, 1], grid[:, 2::3] = phis.ravel(), thetas.ravel(), -0.3
margins = jax.jit(jax.vmap(lambda x: p.admissible_margin(robot, p.steady_state_wrench(robot, x))))(jnp.asarray(grid))
fig, ax = plt.subplots(subplot_kw={"projection": "polar"}, figsize=(4.5, 4.5))
c = ax.contourf(phis, thetas, np.asarray(margins[:, 0]).reshape(phis.shape), levels=20, cmap="RdBu")
ax.contour(phis, thetas, np.asarray(margins[:, 0]).reshape(phis.shape), levels=[0.0], colors="k")
fig.colorbar(c, label="actuation margin of segment 1 [N m]")
ax.set_title("holdable bends of segment 1 (margin >= 0), others straight")

# %%
f, feasible = p.allocate(robot, p.steady_state_wrench(robot, q))
print("chamber forces [N]:", np.round(np.asarray(f), 3), "feasible per segment:", np.asarray(feasible))
