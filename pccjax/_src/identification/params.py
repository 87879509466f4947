"""Which parameters are fitted, and the log-space parametrisation they are fitted in.

Each fitted parameter is optimised as ``u = log(value)``, so it stays positive
and the gradient is scale free. A parameter is either per segment (``u`` of shape
(n,)) or shared by all segments (shape (1,), broadcast to (n,)). :class:`Spec`
is the static (hashable) description of that selection; the value maps below turn
the variables back into parameter values and robots.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from pccjax._src.model.robot import Robot

LINEAR_PARAMETERS = (
    "mass",
    "bend_stiffness",
    "axial_stiffness",
    "bend_damping",
    "axial_damping",
    "delta",
)
"""Parameters that enter eq. 1 linearly (fittable by both methods)."""

FITTABLE = LINEAR_PARAMETERS + ("rest_length",)
"""Parameters :func:`fit_parameters` can fit (``rest_length``: rollout only)."""

DEFAULT_PARAMETERS = ("mass", "bend_stiffness", "axial_stiffness", "bend_damping", "axial_damping")
"""The parameters fitted when ``params`` is not given."""

METHODS = ("rollout", "equation_error")
"""The ``method=`` values of :func:`fit_parameters`."""


class Spec(NamedTuple):
    """Static description of the fitted parameters (hashable).

    Attributes:
      names: the fitted parameter names, in the order of every flat vector.
      shared: one bool per name: fitted as one value for all segments.
      n: the number of segments.
    """

    names: tuple
    shared: tuple  # bool per name
    n: int

    def sizes(self):
        """Number of variables per name: 1 if shared, else n."""
        return tuple(1 if s else self.n for s in self.shared)


def make_spec(robot0: Robot, params, shared, method) -> Spec:
    """Validates a parameter selection for ``method`` and returns its :class:`Spec`.

    Raises:
      ValueError: empty, unknown or duplicated names, a shared name not among
        ``params``, or a non-positive initial value (no logarithm).
    """
    if isinstance(params, str):
        params = (params,)
    params = tuple(params)
    if not params:
        raise ValueError("params: select at least one parameter")
    allowed = LINEAR_PARAMETERS if method == "equation_error" else FITTABLE
    for p in params:
        if p not in allowed:
            raise ValueError(
                f"params: {p!r} cannot be fitted by method={method!r}; choose from {allowed}"
            )
    if len(set(params)) != len(params):
        raise ValueError(f"params: duplicated names in {params}")
    if shared is True:
        shared = params
    elif shared is False or shared is None:
        shared = ()
    elif isinstance(shared, str):
        shared = (shared,)
    shared = tuple(shared)
    for s in shared:
        if s not in params:
            raise ValueError(f"shared: {s!r} is not among the fitted params {params}")
    for p in params:
        v = np.asarray(getattr(robot0, p))
        if not np.all(v > 0):
            raise ValueError(
                f"robot0.{p}: initial values must be > 0 to be fitted in log space, got {v}"
            )
    return Spec(params, tuple(p in shared for p in params), robot0.n_segments)


def initial_u(robot0: Robot, spec: Spec):
    """Log-space initial point: a dict name -> (n,) or (1,) (shared: log of the
    geometric mean of robot0's values)."""
    u = {}
    for name, sh in zip(spec.names, spec.shared):
        v = jnp.log(jnp.asarray(getattr(robot0, name)))
        u[name] = jnp.mean(v, keepdims=True) if sh else v
    return u


def values_from_log(spec: Spec, u):
    """Parameter values (n,) per name from the log-space variables ``u`` (a dict
    name -> (n,) or (1,))."""
    return {
        name: jnp.broadcast_to(jnp.exp(u[name]), (spec.n,)) if sh else jnp.exp(u[name])
        for name, sh in zip(spec.names, spec.shared)
    }


def values_from_flat(spec: Spec, z):
    """Split the concatenated parameter values z (P,) (spec order, one entry for a
    shared name) into (n,) arrays per name."""
    out, i = {}, 0
    for name, size in zip(spec.names, spec.sizes()):
        out[name] = jnp.broadcast_to(z[i : i + size], (spec.n,))
        i += size
    return out


def with_values(robot0: Robot, values) -> Robot:
    """robot0 with some fields replaced (no validation: values may be tracers)."""
    r = dataclasses.replace(robot0)  # a copy
    for k, v in values.items():
        object.__setattr__(r, k, v)
    return r


def robot_from_log_parameters(robot0: Robot, u) -> Robot:
    """The robot for log-space variables ``u`` (a dict name -> (n,) or (1,) array),
    as optimised by :func:`fit_parameters` (``value = exp(u)``; a (1,) entry is
    shared by all segments). Jittable."""
    n = robot0.n_segments
    vals = {
        k: jnp.broadcast_to(jnp.exp(jnp.asarray(v)), (n,)) for k, v in u.items()
    }
    return with_values(robot0, vals)
