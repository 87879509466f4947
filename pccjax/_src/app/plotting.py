"""Matplotlib drawing helpers for robots, boxes, workspaces and time series.

Optional: needs ``matplotlib`` (``pip install "pccjax[notebooks]"``). Every function
draws on an axes it is given (or returns a new figure) and returns what it drew;
nothing here is jitted or differentiable. Arrays may be JAX or NumPy.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np


def pyplot():
    """matplotlib.pyplot with a non-interactive backend unless one is already chosen."""
    try:
        import matplotlib

        matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ImportError(
            "pccjax.plotting needs matplotlib: pip install 'pccjax[notebooks]'"
        ) from e
    return plt


def figure_3d(figsize=(5.5, 5.5)):
    """A new figure with one 3-D axes; returns ``(fig, ax)``."""
    plt = pyplot()
    fig = plt.figure(figsize=figsize)
    ax = fig.add_subplot(projection="3d")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    return fig, ax


def _box_edges(lo, hi):
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    corners = np.array([[(hi if (c >> d) & 1 else lo)[d] for d in range(3)] for c in range(8)])
    edges = [(a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1]
    return corners, edges


def draw_box(ax, lo, hi, color="tab:red", alpha=0.15, **line_kw):
    """An axis-aligned box ``[lo, hi]`` (3,) each: its 12 edges and translucent faces."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    corners, edges = _box_edges(lo, hi)
    for a, b in edges:
        ax.plot(*corners[[a, b]].T, color=color, lw=line_kw.pop("lw", 1.0), **line_kw)
    faces = []
    for d in range(3):
        for side in (0, 1):
            idx = [c for c in range(8) if ((c >> d) & 1) == side]
            quad = corners[idx][[0, 1, 3, 2]]
            faces.append(quad)
    ax.add_collection3d(Poly3DCollection(faces, facecolor=color, alpha=alpha, edgecolor="none"))


def draw_sphere(ax, centre, radius, color="tab:red", alpha=0.2):
    """A sphere (wireframe surface)."""
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, 24), np.linspace(0, np.pi, 12))
    c = np.asarray(centre, float)
    ax.plot_surface(
        c[0] + radius * np.cos(u) * np.sin(v),
        c[1] + radius * np.sin(u) * np.sin(v),
        c[2] + radius * np.cos(v),
        color=color,
        alpha=alpha,
        linewidth=0,
    )


def draw_robot(ax, robot, q, *, chart="paper", num=20, color="k", lw=2.0, alpha=1.0, check_points=True):
    """The robot's backbone at ``q`` (3n,), segment ends marked; returns the (n*num, 3) points."""
    from pccjax._src.model import kinematics as _kinematics  # (the argument check_points shadows the function's name)

    pts = np.asarray(_kinematics.backbone(robot, q, num, chart=chart))
    ax.plot(*pts.T, color=color, lw=lw, alpha=alpha)
    if check_points:
        cp = np.asarray(_kinematics.check_points(robot, q, chart=chart))
        ax.scatter(*cp.T, color=color, s=8, alpha=alpha, depthshade=False)
    return pts


def draw_points(ax, points, color="tab:blue", s=1.0, alpha=0.15):
    """A point cloud (m, 3), e.g. a tip workspace."""
    pts = np.asarray(points)
    if pts.size:
        ax.scatter(*pts.T, color=color, s=s, alpha=alpha, depthshade=False, linewidths=0)


def set_equal_3d(ax, points, margin=0.1):
    """Equal scale on the three axes, fitted to ``points`` (m, 3)."""
    pts = np.asarray(points).reshape(-1, 3)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    centre, half = (lo + hi) / 2, max(float((hi - lo).max()) / 2, 1e-3) * (1 + margin)
    for setter, c in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), centre):
        setter(c - half, c + half)
    ax.set_box_aspect((1, 1, 1))


def draw_scenario(ax, scenario, *, obstacle_color="tab:red", target_color="tab:green"):
    """Obstacle boxes and spheres (red) and tip target boxes (green) of a Scenario."""
    for lo, hi in np.asarray(scenario.obstacles).reshape(-1, 2, 3):
        draw_box(ax, lo, hi, color=obstacle_color)
    centres = np.asarray(scenario.sphere_centers).reshape(-1, 3)
    for c, r in zip(centres, np.asarray(scenario.sphere_radii).reshape(-1)):
        draw_sphere(ax, c, float(r), color=obstacle_color)
    for lo, hi in np.asarray(scenario.targets).reshape(-1, 2, 3):
        draw_box(ax, lo, hi, color=target_color, alpha=0.25)


def save_figure(fig, path) -> Path:
    """Saves ``fig`` as PNG atomically (temporary file in the same folder, then rename)
    and closes it. Returns the path."""
    plt = pyplot()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=".png")
    os.close(fd)
    try:
        fig.savefig(tmp, dpi=110, bbox_inches="tight")
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
        plt.close(fig)
    return path
