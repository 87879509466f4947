"""The fused margin kernel of the batched feasibility checks (Algorithm 2's samples).

It computes exactly the quantities of :func:`pccjax._margins.margins` (a test holds
the two equal to round-off), organised for throughput: XLA recomputes a
transcendental function in every consumer it fuses it into, so the kernel computes
``S, C, A`` of every segment once (:func:`pccjax._special.sca`, one ``sincos(theta /
2)``) and gets the gravity force from the chain recursion below instead of reverse
mode over the whole chain of frames.

With the frames (R_j, o_j) of the segment bases, the local end rotation rho_j, end
offset t_j and arc centroid a_j of segment j (all functions of its own k_j), and
g_j = R_j^T g, the gravitational energy's dependence on k_j is

    U_j(k_j) = -g_j . (m_j a_j + M_{>j} t_j + rho_j P_{>j}),

where M_{>j} is the mass beyond segment j and P_{>j} its first moment in frame j+1,
P_{>j-1} = m_j a_j + M_{>j} t_j + rho_j P_{>j}, P_{>n-1} = 0. So G_j = dU_j/dk_j needs
only the local Jacobians of a, t, rho (forward mode, 3 tangents, all segments at once).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from . import _chain
from ._dynamics import stiffness_diag
from ._kinematics import to_curvature
from ._margins import Margins, actuation_margin, assemble, banded_actuation
from ._robot import Robot
from ._scenario import Scenario
from ._special import sca


def _local_parts(k_i, length):
    """rho (3, 3), t (3,), a (3,) of one segment, and (S, A) for the actuation map."""
    kx, ky, dl = k_i[0], k_i[1], k_i[2]
    L = length + dl
    u = kx * kx + ky * ky
    S, C, A = sca(u)[0]
    rho = jnp.stack(
        [
            jnp.stack([1 - kx * kx * C, -kx * ky * C, -kx * S]),
            jnp.stack([-kx * ky * C, 1 - ky * ky * C, -ky * S]),
            jnp.stack([kx * S, ky * S, 1 - u * C]),
        ]
    )
    t = L * jnp.stack([-kx * C, -ky * C, S])
    a = L * jnp.stack([-kx * A, -ky * A, C])
    return (rho, t, a), (S, A)


def fast_margins(robot: Robot, scenario: Scenario, q, variant: str) -> Margins:
    """:func:`config_margins` for one configuration, fused (the Alg. 2 kernel)."""
    n = robot.n_segments
    dtype = q.dtype
    qs = q.reshape(n, 3)
    k = to_curvature(q).reshape(n, 3)
    L0 = robot.rest_length
    eye = jnp.eye(3, dtype=dtype)

    def parts_and_jac(k_i, length):
        f = lambda x: _local_parts(x, length)[0]
        primal, tang = jax.vmap(lambda v: jax.jvp(f, (k_i,), (v,)), out_axes=(None, -1))(eye)
        _, (S, A) = _local_parts(k_i, length)
        return primal, tang, S, A

    (rho, t, a), (drho, dt, da), S, A = jax.vmap(parts_and_jac)(k, L0)
    # mid points: the same arc with theta/2, L/2
    Sm, Cm, _ = sca(0.25 * (k[:, 0] ** 2 + k[:, 1] ** 2))[0]
    Lh = 0.5 * (L0 + k[:, 2])
    t_mid = Lh[:, None] * jnp.stack([-0.5 * k[:, 0] * Cm, -0.5 * k[:, 1] * Cm, Sm], axis=-1)
    # forward chain: frames, check points, gravity in each base frame
    Rw, ow = eye, jnp.zeros(3, dtype=dtype)
    pts, gs, Rs, os = [], [], [], []
    for j in range(n):
        Rs.append(Rw)
        os.append(ow)
        gs.append(Rw.T @ robot.gravity)
        pts.append(ow + Rw @ t_mid[j])
        ow = ow + Rw @ t[j]
        pts.append(ow)
        if j + 1 < n:
            Rw = Rw @ rho[j]
    pts = jnp.stack(pts)
    # backward recursion for the gravity force in the curvature chart
    m = robot.mass
    P = jnp.zeros(3, dtype=dtype)
    M = jnp.zeros((), dtype=dtype)
    G = [None] * n
    for j in reversed(range(n)):
        dW = m[j] * da[j] + M * dt[j] + jnp.einsum("abc,b->ac", drho[j], P)  # (3, 3 coords)
        G[j] = -(gs[j] @ dW)
        P = m[j] * a[j] + M * t[j] + rho[j] @ P
        M = M + m[j]
    Gk = jnp.concatenate(G)
    if variant == "curvature":
        x = k.reshape(-1)
        tau = (Gk + stiffness_diag(robot, "curvature") * x).reshape(n, 3)
        kx, ky = k[:, 0], k[:, 1]
        L = L0 + k[:, 2]
        tx, ty, tz = tau[:, 0], tau[:, 1], tau[:, 2]
        # alpha_k^-1 tau = w_num / S (alpha_inv_numerator)
        nx = kx * ky * A * tx - (1 - ky * ky * A) * ty + L * A * ky * tz
        ny = (1 - kx * kx * A) * tx - kx * ky * A * ty - L * A * kx * tz
        w_num = jnp.stack([nx, ny, tz], axis=-1)

        def wrench(band):
            r = 1.0 / jnp.where(band, 1.0, S)
            return jnp.stack([nx * r, ny * r, tz * r], axis=-1)

        actuation, force = banded_actuation(robot, w_num, S, scenario.singular_force, wrench)
    else:
        E = jax.vmap(_chain.dk_dq)(qs)
        Gq = jnp.einsum("nab,na->nb", E, Gk.reshape(n, 3)).reshape(-1)
        tau = Gq + stiffness_diag(robot, "paper") * q
        actuation, force = actuation_margin(robot, q, q, tau, "paper", scenario.singular_force)
    return assemble(robot, scenario, q, k, actuation, force, pts, (jnp.stack(Rs), jnp.stack(os)))
