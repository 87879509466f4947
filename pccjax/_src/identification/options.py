"""The settings of a fit (:func:`pccjax.identification.fit_parameters`), of the loss it
minimises (:func:`pccjax.identification.make_loss`) and of the exact equation-error fit
(:func:`pccjax.identification.equation_error_lstsq`): one options type, each function
reading the fields it uses."""

from __future__ import annotations

from typing import Any, NamedTuple

from pccjax._src.identification.params import DEFAULT_PARAMETERS
from pccjax._src.common.options import options_or_default


class FitOptions(NamedTuple):
    """Settings of an identification (module docstring).

    Attributes:
      params: names from ``FITTABLE`` (``rest_length``: rollout only).
      shared: names among ``params`` fitted as one value for all segments (``True``:
        all of them); the start is the geometric mean of the initial robot's values.
      method: ``"rollout"`` or ``"equation_error"`` (:mod:`pccjax.identification`).
      window: rollout: steps per shooting window (``(T - 1) // window`` windows; the
        trailing samples are not used).
      free_initial_states: rollout: optimise the window initial states too.
      continuity: rollout with free initial states: weight of the continuity penalty.
      filter_window, filter_order: Savitzky-Golay window (odd, samples) and degree for
        the derivatives (equation error; rollout initial velocities when ``data.qd``
        is None).
      q_scale: rollout: what each configuration error is divided by. ``None``: the
        spread (std) of that coordinate over the record, so that every coordinate
        weighs alike whatever its units or amplitude. A number or a (3n,) array
        [rad, m]: that scale, e.g. the sensor noise std per coordinate, which makes
        the loss the Gaussian negative log-likelihood for independent noise. The
        velocity gaps of the continuity penalty are then divided by the velocity
        spread times ``q_scale`` / configuration spread.
      formulation: equation error: ``"acceleration"`` (eq. 1 on filtered
        accelerations) or ``"momentum"`` (eq. 1 integrated against smooth kernels,
        velocities only).
      kernel_window: ``formulation="momentum"``: samples per kernel (>= 4).
      optimizer: an optax ``GradientTransformation`` on the log-parameters; ``None``:
        Adam (step 0.03, halved every 100 steps); ``"levenberg_marquardt"``: the
        built-in Levenberg-Marquardt solver (each of its ``n_steps`` one evaluation of
        the residual Jacobian). The same object reuses its compiled steps across calls.
      n_steps: maximum optimiser steps.
      gtol: stop when the inf-norm of the gradient (log space) is below this.
      xtol: stop when the inf-norm of a step is below this.
    """

    params: tuple = DEFAULT_PARAMETERS
    shared: Any = ()
    method: str = "rollout"
    window: int = 50
    free_initial_states: bool = False
    continuity: float = 100.0
    filter_window: int = 21
    filter_order: int = 4
    q_scale: Any = None
    formulation: str = "acceleration"
    kernel_window: int = 200
    optimizer: Any = None
    n_steps: int = 500
    gtol: float = 1e-10
    xtol: float = 1e-12


def check_fit_options(options, name: str = "options") -> FitOptions:
    """``options`` (a :class:`FitOptions`, or None for the defaults); its fields are
    validated where they are used, with errors naming them."""
    return options_or_default(options, FitOptions, name, module="pccjax.identification")
