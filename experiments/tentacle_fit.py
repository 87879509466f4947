"""A real robot: a tendon-driven soft tentacle's static equilibria from motion capture,
fitted with a PCC model (docs/tendons.md §6).

Data: ``experiments/data/tentacle/equilibria.csv`` (SoRoMoX's system-identification
records, MIT licence beside it; its README gives the frame, geometry, tendon routing and
markers). Eight records, one tendon at a time at four tension levels; each gives the
mean position of four markers of a hanging tentacle held still.

Model (nothing tuned to the records): link 1 (0.305 m, radius 15.41 -> 6.42 mm) in
``LINK1_SEGMENTS`` equal PCC segments and link 2 (0.055 m, 6.42 -> 4.80 mm) in one; each
segment's mass, bending stiffness and axial stiffness from the taper
(``rho int A ds``, ``E int I ds / L0^2``, ``E / int ds / A``) with the nominal material
of SoRoMoX's model (E = 5.05e5 Pa, 1500 kg/m^3); the mount turns the straight pose to
hang along -z (``base_rotation``: pi about x); the two tendons at +-60 deg from +x, at
11.4 mm from the axis falling by 29.5 mm per metre, anchored at the end of link 1;
markers on rigid arms (:func:`pccjax.body_points`). Fitted: Young's modulus (one factor
on both stiffnesses) and density (one factor on the masses), by
:func:`pccjax.identification.fit_static`; nothing else.

Written: ``metrics.json`` (per-marker RMS errors before and after, against SoRoMoX's,
the fitted values with their standard deviations, time), ``tentacle_fit.png`` (measured
and fitted markers and backbones), and ``fitted_robot.toml`` (loadable with
:func:`pccjax.load_robot`: predict other records with :func:`pccjax.static_equilibrium`
and :func:`pccjax.body_points`).
"""

from __future__ import annotations

import csv
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common  # noqa: E402

NAME = "tentacle_fit"
DATA = Path(__file__).resolve().parent / "data" / "tentacle" / "equilibria.csv"
LINK1, LINK2 = 0.305, 0.055  # [m]
RADII = ((0.01541, 0.00642), (0.00642, 0.00480))  # root and end radius of each link [m]
E_NOMINAL, RHO_NOMINAL = 5.05e5, 1500.0  # SoRoMoX's nominal material [Pa], [kg/m^3]
TENDON_ANGLES = (-math.pi / 3, math.pi / 3)  # body frame: base (0.5, +-0.866) after the mount's turn
TENDON_ROOT, TENDON_SLOPE = 0.0114, 0.0295  # distance at the root [m] and its fall [m per m]
MARKER_S = (0.1291, 0.2195, 0.2800, 0.360)
MARKER_OFFSETS = ((0.025, 0.0, 0.0), (-0.021, 0.0, 0.0), (0.020, 0.0, 0.0), (0.0, 0.0, 0.008))
SOROMOX_RMS_CM = {"before": (1.06, 1.37, 2.94, 10.86), "after": (1.13, 1.84, 1.92, 3.56)}
TARGET_CM = 1.0
SETTINGS = {"small": dict(link1_segments=3, steps=60), "full": dict(link1_segments=6, steps=60)}


def read_records(path: Path = DATA):
    """``(names, tensions (R, 2) [N], markers (R, 4, 3) [m])`` of the records."""
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    names = [r["run"] for r in rows]
    tensions = np.array([[float(r["tension1_N"]), float(r["tension2_N"])] for r in rows])
    markers = np.array([[[float(r[f"p{i}{c}_m"]) for c in "xyz"] for i in range(1, 5)] for r in rows])
    return names, tensions, markers


def _radius(s):
    s = np.asarray(s, np.float64)
    (a0, a1), (b0, b1) = RADII
    return np.where(s <= LINK1, a0 + (a1 - a0) * s / LINK1, b0 + (b1 - b0) * (s - LINK1) / LINK2)


def tentacle_robot(link1_segments: int, E: float = E_NOMINAL, rho: float = RHO_NOMINAL):
    """The PCC model of the tentacle (module docstring), material ``E`` [Pa], ``rho`` [kg/m^3]."""
    import pccjax

    ends = np.concatenate([np.linspace(0.0, LINK1, link1_segments + 1), [LINK1 + LINK2]])
    x, w = np.polynomial.legendre.leggauss(24)
    L, A, I, inv_A = [], [], [], []
    for a, b in zip(ends[:-1], ends[1:]):
        s, ws = a + (b - a) * (x + 1) / 2, w * (b - a) / 2
        r = _radius(s)
        L.append(b - a)
        A.append(np.sum(ws * math.pi * r**2))
        I.append(np.sum(ws * math.pi * r**4 / 4))
        inv_A.append(np.sum(ws / (math.pi * r**2)))
    L, A, I, inv_A = map(np.asarray, (L, A, I, inv_A))
    dist = [[TENDON_ROOT - TENDON_SLOPE * a, TENDON_ROOT - TENDON_SLOPE * b]
            for a, b in zip(ends[:link1_segments], ends[1:link1_segments + 1])]
    routes = [dict(anchor=link1_segments, angle=a, distance=dist) for a in TENDON_ANGLES]
    return pccjax.make_robot(len(L), rest_length=L, mass=rho * A, bend_stiffness=E * I / L**2,
                             axial_stiffness=E / inv_A, delta=0.005, lower=(0.0, 0.0, -0.01), upper=(2 * math.pi, 2 * math.pi, 0.01),
                             base_rotation=[math.pi, 0.0, 0.0], tendons=routes)


def run(out: Path, *, seed: int = 0, size: str = "full") -> dict:
    """Fits the tentacle (``seed`` is unused: the fit is deterministic)."""
    import jax.numpy as jnp

    import pccjax
    from pccjax import identification as ident
    from pccjax import plotting

    settings = SETTINGS[_common.check_size(size)]
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    names, tensions, markers = read_records()
    robot0 = tentacle_robot(settings["link1_segments"])
    forces = np.stack([np.asarray(pccjax.actuator_vector(robot0, tensions=t)) for t in tensions])
    data = ident.StaticData(forces, np.asarray(MARKER_S), np.asarray(MARKER_OFFSETS), markers)
    _common.progress(f"[{NAME}] fitting modulus and density to {len(names)} records "
                     f"({robot0.n_segments} segments) ...")
    with _common.Stopwatch() as sw:
        fit = ident.fit_static(robot0, data, ("modulus", "density"),
                               options=ident.StaticFitOptions(steps=settings["steps"]))
    E, rho = E_NOMINAL * float(fit.factors["modulus"][0]), RHO_NOMINAL * float(fit.factors["density"][0])
    toml = pccjax.save_robot(fit.robot, out / "fitted_robot.toml", comment=(
        f"PCC model of the SoRoMoX tentacle fitted by experiments/tentacle_fit.py ({size}):\n"
        f"E = {E:.6g} Pa, density = {rho:.6g} kg/m^3 (fitted); geometry, tendons and mount from the data's README."))
    back = pccjax.load_robot(toml)
    qs = [pccjax.static_equilibrium(back, jnp.asarray(f)).q for f in forces]  # (the figure draws them too)
    check = [np.asarray(pccjax.body_points(back, q, jnp.asarray(MARKER_S), jnp.asarray(MARKER_OFFSETS))) for q in qs]
    reload_err = float(np.max(np.abs(np.stack(check) - fit.predicted)))
    after_cm = (100 * fit.rms_after).tolist()
    metrics = {
        "status": "ok" if fit.status.ok else str(fit.status),
        "segments": robot0.n_segments, "link1_segments": settings["link1_segments"], "records": names,
        "fitted": {"E_Pa": E, "E_rel_std": float(fit.rel_std["modulus"][0]), "density_kg_m3": rho,
                   "density_rel_std": float(fit.rel_std["density"][0])},
        "nominal": {"E_Pa": E_NOMINAL, "density_kg_m3": RHO_NOMINAL},
        "rms_before_cm": (100 * fit.rms_before).tolist(), "rms_after_cm": after_cm,
        "soromox_rms_cm": SOROMOX_RMS_CM,
        "below_soromox": [a < s for a, s in zip(after_cm, SOROMOX_RMS_CM["after"])],
        "target_cm": TARGET_CM, "below_target": [a <= TARGET_CM for a in after_cm],
        "per_record_error_cm": (100 * np.linalg.norm(fit.predicted - markers, axis=-1)).tolist(),
        "solver": {"message": fit.message, "evaluations": fit.evaluations, "status": str(fit.status)},
        "fit_seconds": sw.seconds, "reload_max_difference_m": reload_err,
        "fitted_robot": toml.name,
    }
    _figure(plotting, back, tensions, qs, markers, fit.predicted, out)
    metrics["figures"] = ["tentacle_fit.png"]
    _common.write_metrics(out, metrics)
    return metrics


def _figure(plotting, robot, tensions, qs, markers, predicted, out):
    """One panel per tendon: its records' fitted backbones, measured and fitted markers."""
    plt = plotting.pyplot()
    fig = plt.figure(figsize=(11, 5.5))
    for tendon in (0, 1):
        ax = fig.add_subplot(1, 2, tendon + 1, projection="3d")
        pts = []
        for i in np.flatnonzero(tensions[:, tendon] > 0):
            bb = plotting.draw_robot(ax, robot, qs[i], color="0.3", lw=1.2, check_points=False)
            ax.scatter(*markers[i].T, color="tab:red", s=14, marker="o")
            ax.scatter(*predicted[i].T, color="tab:blue", s=14, marker="x")
            pts += [bb, markers[i]]
        plotting.set_equal_3d(ax, np.concatenate(pts))
        ax.view_init(elev=15, azim=(-30, 30)[tendon])  # across the bending plane (at +-60 deg from x)
        ax.set_title(f"tendon {tendon + 1}: measured (o) and fitted (x) markers, fitted backbones", fontsize=8)
    plotting.save_figure(fig, out / "tentacle_fit.png")


if __name__ == "__main__":
    sys.exit(_common.script_main(sys.modules[__name__]))
