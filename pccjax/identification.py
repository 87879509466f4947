"""Differentiable identification of the robot's parameters from measured motion.

The model is eq. 1 of the paper in the curvature chart ``k = (kx, ky, dL)`` per
segment (the chart of :func:`pccjax.simulate`)::

    g(k) f = B(k) kdd + C(k, kd) kd + G(k) + K k + D kd                    (eq. 1)

:func:`fit_parameters` fits it to a record :class:`MotionData` ``(t, q, f, qd)``
in one of two ways:

``method="rollout"`` (output error)
  The record is cut into windows of ``window`` steps. Each window is simulated with
  :func:`pccjax.simulate` from the measured state at its start, driven by the
  measured chamber forces played back by :class:`ForcePlayback` (zero-order hold,
  ``f[i]`` over ``[t_i, t_{i+1})``, as :func:`pccjax.simulate` itself applies
  forces), and the simulated configurations are compared with the measured ones.
  Short windows (multiple shooting) keep the loss smooth and the gradient well
  conditioned on long or lightly damped records, where one long open-loop rollout
  drifts. With ``free_initial_states=True`` the window initial states are
  optimisation variables too (started from the data), tied together by a
  continuity penalty on the gap between each window's end and the next window's
  start. Without a measured ``qd`` the window starts are taken from the
  Savitzky-Golay fit of ``q`` (smoothed configuration and its derivative), not
  from the raw samples. With noisy data the starts should be free: fixed starts
  carry the estimation error of the smoothed state into every window and bias
  the parameters. The integrator is :func:`pccjax.simulate`'s RK4 with the
  record's own step, so a record produced by :func:`pccjax.simulate` is
  reproduced exactly by the true parameters.

  The gradient is computed by forward mode: each window's trajectory depends on
  the P log-parameters and on its own 6n-dimensional start only, so
  ``jax.jacfwd`` with P (+ 6n) tangents per window, vmapped over the windows,
  gives the whole residual Jacobian, from which the gradient ``J^T r`` follows.
  It is exact, and it compiles much faster than reverse mode through the
  checkpointed scans of the simulator. The rollout loss is a ``jax.custom_vjp``
  so that ``jax.grad`` of it (inside an optax line search, say) uses the same
  forward-mode gradient.

``method="equation_error"``
  Eq. 1 is evaluated on the record with ``k`` and its derivatives from a
  Savitzky-Golay (local polynomial) filter of the measured ``q`` (:func:`savgol`),
  and its residual is minimised; ``formulation="acceleration"`` (the default)
  evaluates it at every sample with filtered accelerations,
  ``formulation="momentum"`` integrates its momentum form ``dp/dt = h`` against
  smooth kernels and needs no accelerations (more accurate on noisy records).
  Every fittable parameter of this method enters eq. 1 linearly, so the residual
  is an affine function ``A theta + b`` of the parameter values; ``A`` is
  evaluated once by forward mode and the gradient fit runs on it, which is fast.
  The same system solved by linear least squares is :func:`equation_error_lstsq`
  (no optimiser; a reference and an initial guess). The derivation, the force
  quadrature under the zero-order hold and the kernels are explained in
  ``pccjax/_src/identification/equation_error.py``.

Parameters are optimised in log space (``value = exp(u)``, so they stay positive
and the gradient is scale free), any subset of :data:`FITTABLE`, each either per
segment ((n,) values) or shared by all segments (one value). The optimiser is any
optax transformation: Adam by default; :func:`optax.lbfgs` (with its zoom line
search, driven through :func:`optax.value_and_grad_from_state`) converges in far
fewer gradient evaluations on these smooth least-squares losses. Both losses
are sums of squares, and ``optimizer="levenberg_marquardt"`` (the string
:data:`LEVENBERG_MARQUARDT`) selects a built-in Levenberg-Marquardt solver on
the residual Jacobian (the forward-mode one above for the rollout, ``A diag(z)``
for the equation error), with Marquardt's column scaling, Nielsen's damping
update and a trust region of a factor ``e^0.5`` per step on the parameters. It
runs the one compiled Jacobian function and solves the small normal equations
with NumPy on the host, so nothing else is compiled, and it converges in a
handful of evaluations, where L-BFGS needs many more and its line search must be
compiled with the loss inside it (``benchmarks/bench_identify.py`` compares them).

The losses are pure, jittable functions of the parameters; :func:`make_loss`
exposes them. Compiled steps are cached per (method, robot structure, parameter
selection, record and window sizes, optimiser object): fitting a second record of
the same shape with the same optimiser object does not recompile.

Layout (``pccjax/_src/identification/``): ``data`` (records, validation, :func:`savgol`), ``params`` (parameter
selection, log-space value maps), ``rollout`` (multiple shooting, forward-mode
Jacobians, :class:`ForcePlayback`), ``equation_error`` (the two regression
formulations, :func:`equation_error_lstsq`), ``loss`` (:func:`make_loss`, the
compiled-evaluation cache), ``solvers`` (Levenberg-Marquardt), ``fit``
(:func:`fit_parameters`, :class:`FitStatus`, :class:`FitResult`), ``static_fit``
(:func:`fit_static`: factors on a robot's modulus, stiffnesses and density fitted to
static equilibria with markers, :class:`StaticData`, through the implicit derivatives
of :func:`pccjax.static_equilibrium`).
"""

from pccjax._src.identification.data import MotionData as MotionData
from pccjax._src.identification.data import check_motion_data as check_motion_data
from pccjax._src.identification.data import motion_data_from_trajectory as motion_data_from_trajectory
from pccjax._src.identification.data import savgol as savgol
from pccjax._src.identification.equation_error import FORMULATIONS as FORMULATIONS
from pccjax._src.identification.equation_error import equation_error_lstsq as equation_error_lstsq
from pccjax._src.identification.fit import FitResult as FitResult
from pccjax._src.identification.fit import FitStatus as FitStatus
from pccjax._src.identification.fit import fit_parameters as fit_parameters
from pccjax._src.identification.loss import Loss as Loss
from pccjax._src.identification.options import FitOptions as FitOptions
from pccjax._src.identification.loss import make_loss as make_loss
from pccjax._src.identification.params import DEFAULT_PARAMETERS as DEFAULT_PARAMETERS
from pccjax._src.identification.params import FITTABLE as FITTABLE
from pccjax._src.identification.params import LINEAR_PARAMETERS as LINEAR_PARAMETERS
from pccjax._src.identification.params import METHODS as METHODS
from pccjax._src.identification.params import robot_from_log_parameters as robot_from_log_parameters
from pccjax._src.identification.rollout import ForcePlayback as ForcePlayback
from pccjax._src.identification.solvers import LEVENBERG_MARQUARDT as LEVENBERG_MARQUARDT
from pccjax._src.identification.static_fit import STATIC_PARAMETERS as STATIC_PARAMETERS
from pccjax._src.identification.static_fit import StaticData as StaticData
from pccjax._src.identification.static_fit import StaticFit as StaticFit
from pccjax._src.identification.static_fit import StaticFitOptions as StaticFitOptions
from pccjax._src.identification.static_fit import fit_static as fit_static

__all__ = [
    "DEFAULT_PARAMETERS",
    "FITTABLE",
    "FORMULATIONS",
    "FitOptions",
    "FitResult",
    "FitStatus",
    "ForcePlayback",
    "LEVENBERG_MARQUARDT",
    "LINEAR_PARAMETERS",
    "Loss",
    "METHODS",
    "MotionData",
    "STATIC_PARAMETERS",
    "StaticData",
    "StaticFit",
    "StaticFitOptions",
    "check_motion_data",
    "equation_error_lstsq",
    "fit_parameters",
    "fit_static",
    "make_loss",
    "motion_data_from_trajectory",
    "robot_from_log_parameters",
    "savgol",
]
