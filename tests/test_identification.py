"""Parameter identification (pccjax.identification): recovery, gradients, inputs.

Data: a one-segment "true" robot whose parameters are 20-40 % off the nominal guess,
driven by the closed-loop PD controller (eq. 17 + allocation, with the nominal
model) along a sum-of-sines reference, simulated by pccjax.simulate (RK4, 1 ms,
zero-order hold, 3 s). The true parameters are the independent reference: the
recovered values are compared with them. The held-out record is a second motion
(another reference, another start) of the same robot. The two-segment tests (slow
tier, at the end) use a two-segment robot and the experiment's richer excitation.
"""

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import jax

if __name__ == "__main__":  # a case run by _run_optimised (conftest.py is not loaded)
    jax.config.update("jax_enable_x64", True)
    jax.config.update("jax_numpy_rank_promotion", "raise")
import jax.numpy as jnp
import numpy as np
import optax
import pytest

import pccjax as p
from pccjax._src.control.controller import PDController, Reference, State, default_gains
from pccjax._src.control.simulation import simulate, trajectory_reference
from pccjax.identification import (
    DEFAULT_PARAMETERS,
    FitOptions,
    ForcePlayback,
    MotionData,
    check_motion_data,
    equation_error_lstsq,
    fit_parameters,
    make_loss,
    motion_data_from_trajectory,
    savgol,
)

NOMINAL = p.make_robot(
    1, mass=0.4, bend_stiffness=0.1, axial_stiffness=100.0, bend_damping=0.02, axial_damping=0.2
)
# +25 %, +30 %, -20 %, +40 %, +35 % off the nominal
TRUE = p.make_robot(
    1, mass=0.5, bend_stiffness=0.13, axial_stiffness=80.0, bend_damping=0.028, axial_damping=0.27
)
NAMES = DEFAULT_PARAMETERS
DT = 1e-3
STEPS = 3000  # 3 s
NOISE = 1e-3  # 1 mm on dL, 1 mrad on kx, ky (1 mm at the tip of the 1 m segment)


def _sines(amp, freq, phase, offset):
    amp, freq, phase, offset = map(jnp.asarray, (amp, freq, phase, offset))
    return lambda t: offset + jnp.sum(amp * jnp.sin(freq * t + phase), axis=-1)


TRAIN_REF = _sines(
    [[0.5, 0.2], [0.4, 0.1], [0.05, 0.03]],
    [[2.1, 5.3], [3.2, 7.0], [6.1, 11.0]],
    [[0.0, 0.0], [1.0, 0.0], [0.0, 0.5]],
    [0.0, 0.0, -0.25],
)
HELD_OUT_REF = _sines(
    [[0.3, 0.25], [0.5, 0.1], [0.04, 0.03]],
    [[1.7, 4.1], [2.6, 6.3], [5.2, 9.0]],
    [[0.3, 1.0], [0.0, 2.0], [1.0, 0.0]],
    [0.1, -0.1, -0.2],
)


def record(ref_fn):
    """A closed-loop record of TRUE tracking ref_fn (one compilation for both
    references: the reference is passed as samples)."""
    ts = jnp.arange(STEPS) * DT
    ref = Reference(*jax.vmap(trajectory_reference(ref_fn, chart="curvature"))(ts))
    controller = PDController(default_gains(NOMINAL, bandwidth=8.0), model=NOMINAL)
    x0 = State(ref.k[0], jnp.zeros(3))
    traj = simulate(TRUE, controller, x0, dt=DT, n_steps=STEPS, reference=ref)
    assert bool(traj.finite)
    return traj


@pytest.fixture(scope="module")
def train():
    return motion_data_from_trajectory(record(TRAIN_REF))


@pytest.fixture(scope="module")
def held_out():
    return motion_data_from_trajectory(record(HELD_OUT_REF))


def noisy(data, seed=0):
    rng = np.random.default_rng(seed)
    return data._replace(q=data.q + NOISE * rng.normal(size=data.q.shape), qd=None)


def values(robot):
    return np.array([float(getattr(robot, n)[0]) for n in NAMES])


TRUE_VALUES = values(TRUE)


def rel_err(robot):
    return values(robot) / TRUE_VALUES - 1.0


_playback = jax.jit(
    lambda robot, f, k0, kd0, dt: simulate(robot, ForcePlayback(f, dt), State(k0, kd0), dt=dt, n_steps=STEPS).k
)


def prediction_rms(robot, data):
    """RMS error of an open-loop prediction of the held-out record (its measured
    forces played back from its measured initial state), in the units of q."""
    k = _playback(robot, jnp.asarray(data.f[:-1]), jnp.asarray(data.q[0]), jnp.asarray(data.qd[0]), DT)
    return float(np.sqrt(np.mean((np.asarray(k) - data.q) ** 2)))


# ---------------------------------------------------------------------------
# Equation error
# ---------------------------------------------------------------------------

LBFGS = optax.lbfgs()
EE = FitOptions(method="equation_error", filter_window=9, filter_order=6)
# with 1 mm noise: a wide, low-order filter (+-100 ms); narrower ones amplify the
# noise in kdd, which biases the fit (errors in the regressors)
EE_NOISY = FitOptions(method="equation_error", filter_window=201, filter_order=4)


def test_equation_error_noise_free_recovers_parameters(train):
    res = fit_parameters(NOMINAL, train, options=EE._replace(optimizer=LBFGS, n_steps=200))
    assert res.status.converged, res.status
    err = rel_err(res.robot)
    assert np.abs(err).max() < 1e-4, err
    assert res.losses[0] > 1e6 * res.losses[-1]
    # the same residual solved as linear least squares (no optimiser) agrees
    ls = equation_error_lstsq(NOMINAL, train, options=FitOptions(filter_window=9, filter_order=6))
    np.testing.assert_allclose(values(ls), values(res.robot), rtol=1e-7)
    # unfitted fields are untouched
    np.testing.assert_array_equal(res.robot.delta, NOMINAL.delta)
    assert set(res.history) == set(NAMES) and res.history["mass"].shape == (len(res.losses), 1)
    np.testing.assert_allclose(res.history["mass"][0], NOMINAL.mass)


def test_equation_error_adam_default(train):
    res = fit_parameters(NOMINAL, train, options=EE._replace(n_steps=1500))
    err = rel_err(res.robot)
    assert np.abs(err).max() < 1e-4, (err, res.status)


def test_equation_error_with_noise(train, held_out):
    data = noisy(train)
    res = fit_parameters(NOMINAL, data, options=EE_NOISY._replace(optimizer=LBFGS, n_steps=200))
    err = rel_err(res.robot)
    assert np.abs(err).max() < 0.02, err
    rms_fit, rms_nominal, rms_true = (prediction_rms(r, held_out) for r in (res.robot, NOMINAL, TRUE))
    assert rms_true < 1e-12
    # [rad or m]; measured (seed 0): 4.4e-5, the nominal model's 4.2e-2
    assert rms_fit < 2e-4, rms_fit
    assert rms_fit < 0.01 * rms_nominal, (rms_fit, rms_nominal)


def test_equation_error_levenberg_marquardt(train):
    res = fit_parameters(NOMINAL, train, options=EE._replace(optimizer="levenberg_marquardt"))
    assert res.status.converged and res.status.grad_evals <= 10, res.status  # measured: 5
    assert np.abs(rel_err(res.robot)).max() < 1e-4, rel_err(res.robot)
    res = fit_parameters(NOMINAL, noisy(train), options=EE_NOISY._replace(optimizer="levenberg_marquardt"))
    assert res.status.converged, res.status
    assert np.abs(rel_err(res.robot)).max() < 0.02, rel_err(res.robot)


def test_equation_error_shared_subset_and_loss_gradient(train):
    # a subset; the damping shared (one value for the one segment is the same value)
    loss = make_loss(NOMINAL, train, options=EE._replace(params=("mass", "bend_damping"), shared=("bend_damping",)))
    u, x0 = loss.variables
    assert u["mass"].shape == (1,) and x0 is None
    v, g = loss.value_and_grad(loss.variables, loss.aux)
    assert float(v) == pytest.approx(float(loss.fn(loss.variables, loss.aux)), rel=1e-14)
    f = jax.jit(loss.fn)
    for name in ("mass", "bend_damping"):
        h = 1e-6
        up = {**u, name: u[name] + h}
        dn = {**u, name: u[name] - h}
        fd = (float(f((up, None), loss.aux)) - float(f((dn, None), loss.aux))) / (2 * h)
        assert float(g[0][name][0]) == pytest.approx(fd, rel=1e-5), name


# ---------------------------------------------------------------------------
# Rollout (multiple shooting)
# ---------------------------------------------------------------------------

SHORT = 201  # samples of the rollout records below (4 windows of 50 steps)
WINDOW = 50
LM = "levenberg_marquardt"


def head(data, size=SHORT):
    qd = None if data.qd is None else data.qd[:size]
    return MotionData(t=data.t[:size], q=data.q[:size], f=data.f[:size], qd=qd)


def test_rollout_recovers_two_parameters_short(train):
    """The default method in the default tier, kept short: mass and bending stiffness
    (30 and 25 % off; the other parameters at their true values) from two 50-step
    windows of the closed-loop record, noise free, by Levenberg-Marquardt. The
    record comes from the closed loop (PD + allocation), the loss plays its forces
    back open loop, so the true values give a zero loss and nothing else does.
    Measured: converged in 5 Jacobian evaluations, both within 3e-12 (relative)."""
    start = TRUE.replace(mass=NOMINAL.mass, bend_stiffness=NOMINAL.bend_stiffness)
    res = fit_parameters(
        start,
        head(train, 2 * WINDOW + 1),
        options=FitOptions(params=("mass", "bend_stiffness"), method="rollout", window=WINDOW, optimizer=LM, n_steps=20),
    )
    assert res.status.converged, res.status
    for name in ("mass", "bend_stiffness"):
        fitted, true = float(getattr(res.robot, name)[0]), float(getattr(TRUE, name)[0])
        assert fitted == pytest.approx(true, rel=1e-6), (name, fitted, true, res.status)
    for name in ("axial_stiffness", "bend_damping", "axial_damping"):  # not fitted: kept
        assert float(getattr(res.robot, name)[0]) == float(getattr(TRUE, name)[0])
    assert res.status.grad_evals <= 10, res.status
    assert res.losses[0] > 1e10 * res.losses[-1]


# The rollout tests are in the slow tier: the forward-mode Jacobian of the rollout
# compiles in 30-45 s at O0 on the 2 loaded cores, and at O0 one evaluation
# (4 windows of 50 steps, 5 tangents) takes 1-4 s, about 25x the optimised build's
# time. The first two share one compiled function. Durations below: one run of
# `pytest -m "slow or not slow" -n 0`, 2 cores, load average 4-8.


@pytest.mark.slow  # 114 s (compile, then 12 evaluations at O0)
def test_rollout_loss_is_zero_at_the_true_parameters_and_gradient_matches_fd(train):
    data = head(train)
    at_true = make_loss(TRUE, data, options=FitOptions(method="rollout", window=WINDOW))
    v, g = at_true.value_and_grad(at_true.variables, at_true.aux)
    # ForcePlayback + simulate reproduce the closed-loop record exactly
    assert float(v) < 1e-26, float(v)
    loss = make_loss(NOMINAL, data, options=FitOptions(method="rollout", window=WINDOW))
    assert loss.value_and_grad is at_true.value_and_grad  # one compilation
    v, g = loss.value_and_grad(loss.variables, loss.aux)
    u = loss.variables[0]
    for name in NAMES:
        h = 1e-5
        vals = []
        for s in (1, -1):
            w = ({**u, name: u[name] + s * h}, None)
            vals.append(float(loss.value_and_grad(w, loss.aux)[0]))
        fd = (vals[0] - vals[1]) / (2 * h)
        assert float(g[0][name][0]) == pytest.approx(fd, rel=1e-5), name


@pytest.mark.slow  # 9.5 s after the test above (6 evaluations at O0)
def test_rollout_noise_free_recovers_parameters_levenberg_marquardt(train):
    res = fit_parameters(
        NOMINAL,
        head(train),
        options=FitOptions(method="rollout", window=WINDOW, optimizer=LM, n_steps=30),
    )
    assert res.status.converged, res.status
    err = rel_err(res.robot)
    assert np.abs(err).max() < 1e-4, (err, res.status)
    assert res.status.grad_evals <= 15, res.status  # measured: 6
    assert res.losses[0] > 1e10 * res.losses[-1]


@pytest.mark.slow  # 210 s: two more compilations (free starts; jax.grad), 30 LM evaluations
def test_rollout_free_initial_states_gradient_and_noise_free_recovery(train):
    data = head(train)
    loss = make_loss(NOMINAL, data, options=FitOptions(method="rollout", window=WINDOW, free_initial_states=True))
    v, g = loss.value_and_grad(loss.variables, loss.aux)
    f = jax.jit(loss.fn)  # the plain rollout (value only)
    assert float(f(loss.variables, loss.aux)) == pytest.approx(float(v), rel=1e-12)
    # jax.grad of loss.fn goes through its custom_vjp (the same forward-mode gradient)
    g2 = jax.jit(jax.grad(loss.fn))(loss.variables, loss.aux)
    for a, b in zip(jax.tree.leaves(g), jax.tree.leaves(g2)):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=0)
    u, (k0, kd0) = loss.variables
    for name in NAMES:
        h = 1e-5
        vals = [float(f(({**u, name: u[name] + s * h}, (k0, kd0)), loss.aux)) for s in (1, -1)]
        assert float(g[0][name][0]) == pytest.approx((vals[0] - vals[1]) / (2 * h), rel=1e-5), name
    for j in range(3):
        h = 1e-7
        vals = [float(f((u, (k0.at[1, j].add(s * h), kd0)), loss.aux)) for s in (1, -1)]
        assert float(g[1][0][1, j]) == pytest.approx((vals[0] - vals[1]) / (2 * h), rel=1e-5)
        vals = [float(f((u, (k0, kd0.at[2, j].add(s * h))), loss.aux)) for s in (1, -1)]
        assert float(g[1][1][2, j]) == pytest.approx((vals[0] - vals[1]) / (2 * h), rel=1e-5)
    res = fit_parameters(
        NOMINAL,
        data,
        options=FitOptions(method="rollout", window=WINDOW, free_initial_states=True, optimizer=LM, n_steps=60),
    )
    assert res.status.converged, res.status
    assert np.abs(rel_err(res.robot)).max() < 1e-4, (rel_err(res.robot), res.status)


def _lbfgs_rollout_case():
    """The noise-free rollout fit by optax.lbfgs (its zoom line search compiled with
    the loss inside the update)."""
    train = motion_data_from_trajectory(record(TRAIN_REF))
    t0 = time.perf_counter()
    res = fit_parameters(
        NOMINAL,
        head(train),
        options=FitOptions(method="rollout", window=WINDOW, optimizer=LBFGS, n_steps=200),
    )
    return dict(err=rel_err(res.robot).tolist(), status=res.status._asdict(),
                seconds=time.perf_counter() - t0)


@pytest.mark.slow  # 117 s: a subprocess at the default XLA level (537 s in-process at O0)
def test_rollout_noise_free_recovers_parameters_lbfgs():
    m = _run_optimised(__file__, "lbfgs_rollout")
    assert m["status"]["converged"], m
    assert np.abs(np.array(m["err"])).max() < 1e-4, m
    print(json.dumps(m))


ROLLOUT_NOISY = FitOptions(method="rollout", window=100, free_initial_states=True, optimizer=LM, n_steps=30,
                     filter_window=201, filter_order=4)


def _noisy_rollout_case():
    """The noisy rollout fit on the whole 3 s record (30 windows of 100 steps, free
    starts), from the equation-error fit. On 1 or 2 s the weakly excited axial
    damping is off by 3 % (seeds 0 and 1, measured), on 3 s by 0.7 % (seed 1)."""
    t0 = time.perf_counter()
    train, held = (motion_data_from_trajectory(record(r)) for r in (TRAIN_REF, HELD_OUT_REF))
    t_data = time.perf_counter() - t0
    data = noisy(train)
    ee = fit_parameters(NOMINAL, data, options=EE_NOISY._replace(optimizer=LM))
    t0 = time.perf_counter()
    res = fit_parameters(ee.robot, data, options=ROLLOUT_NOISY)
    t_fit = time.perf_counter() - t0
    return dict(
        ee_err=rel_err(ee.robot).tolist(),
        err=rel_err(res.robot).tolist(),
        status=res.status._asdict(),
        rms=dict(fit=prediction_rms(res.robot, held), ee=prediction_rms(ee.robot, held),
                 nominal=prediction_rms(NOMINAL, held)),
        seconds=dict(data=t_data, rollout_fit=t_fit),
    )


def _run_optimised(*args):
    """Runs ``python <args>`` (default: a case of this file) in a fresh
    interpreter with XLA's default optimisation level (conftest.py lowers it to
    O0 for this process: quick compiles, but the rollout Jacobian then runs ~25x
    slower, and these runs evaluate it on 20-30 windows). Returns the last
    stdout line parsed as JSON."""
    env = dict(os.environ)
    env["XLA_FLAGS"] = env.get("XLA_FLAGS", "").replace("--xla_backend_optimization_level=0", "").strip()
    root = str(Path(__file__).resolve().parents[1])
    env["PYTHONPATH"] = os.pathsep.join([root] + [p for p in [env.get("PYTHONPATH")] if p])
    out = subprocess.run([sys.executable, *args], env=env, capture_output=True, text=True,
                         timeout=1800, check=False)
    assert out.returncode == 0, out.stderr[-4000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.slow  # 220 s: a subprocess at the default XLA level (data, compile, 15 evaluations)
def test_rollout_with_noise_from_the_equation_error_fit():
    m = _run_optimised(__file__, "noisy_rollout")
    err = np.array(m["err"])
    assert m["status"]["converged"], m
    assert np.abs(err).max() < 0.02, m
    # held-out open-loop prediction error [rad or m]: the nominal model's is ~4e-2
    rms = m["rms"]
    assert rms["fit"] < 2e-4 and rms["fit"] < 0.01 * rms["nominal"], m
    print(json.dumps(m))


# ---------------------------------------------------------------------------
# Filter, playback, input checks
# ---------------------------------------------------------------------------


def test_savgol_matches_scipy():
    signal = pytest.importorskip("scipy.signal")
    rng = np.random.default_rng(1)
    y = rng.normal(size=(40, 2))
    dt = 0.01
    ys, yd, ydd = savgol(y, dt, window=9, order=3)
    for got, deriv in ((ys, 0), (yd, 1), (ydd, 2)):
        want = signal.savgol_filter(y, 9, 3, deriv=deriv, delta=dt, axis=0, mode="interp")
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9 * np.abs(want).max())
    # exact on polynomials of the filter's degree
    t = np.arange(30) * dt
    ys, yd, ydd = savgol(1 + 2 * t - 3 * t**2 + t**3, dt, window=7, order=3)
    np.testing.assert_allclose(ydd, -6 + 6 * t, rtol=1e-8, atol=1e-8)


def test_force_playback_indexes_by_step():
    f = jnp.arange(12.0).reshape(3, 4)
    c = ForcePlayback(f, 0.1, t0=1.0)
    for i in range(3):
        np.testing.assert_array_equal(c(None, 1.0 + i * 0.1, None, None)[0], f[i])
    np.testing.assert_array_equal(c(None, 5.0, None, None)[0], f[2])  # clipped


def _good(T=30, n=1):
    t = np.arange(T) * 0.01
    return MotionData(t=t, q=np.zeros((T, 3 * n)), f=np.zeros((T, 4 * n)), qd=None)


@pytest.mark.parametrize(
    "change, match",
    [
        (lambda d: d._replace(q=d.q[:-1]), "data.q"),
        (lambda d: d._replace(f=d.f[:, :3]), "data.f"),
        (lambda d: d._replace(qd=np.zeros((5, 3))), "data.qd"),
        (lambda d: d._replace(t=d.t[::-1].copy()), "strictly increasing"),
        (lambda d: d._replace(t=np.r_[d.t[:5], d.t[4], d.t[6:]]), "strictly increasing"),
        (lambda d: d._replace(t=d.t ** 1.1), "uniformly"),
        (lambda d: d._replace(q=np.where(np.arange(30)[:, None] == 3, np.nan, d.q)), "NaN"),
        (lambda d: d._replace(f=np.full_like(d.f, np.inf)), "inf"),
        (lambda d: d._replace(t=d.t[:2], q=d.q[:2], f=d.f[:2]), "at least 3"),
        (lambda d: tuple(d), "MotionData"),
    ],
)
def test_bad_data_raises(change, match):
    with pytest.raises(ValueError, match=match):
        check_motion_data(change(_good()), 1)
    with pytest.raises(ValueError, match=match):
        fit_parameters(NOMINAL, change(_good()), options=FitOptions(method="equation_error", filter_window=5))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(params=("gravity",)), "cannot be fitted"),
        (dict(params=("rest_length",), method="equation_error"), "cannot be fitted"),
        (dict(params=("mass", "mass")), "duplicated"),
        (dict(params=("mass",), shared=("delta",)), "shared"),
        (dict(method="magic"), "method"),
        (dict(window=0), "window"),
        (dict(window=100), "longer than the record"),
        (dict(n_steps=0), "n_steps"),
        (dict(optimizer="adam"), "optimizer"),
        (dict(filter_window=4), "filter_window"),
        (dict(filter_window=5, filter_order=5), "filter_order"),
        (dict(formulation="jerk"), "formulation"),
        (dict(kernel_window=2), "kernel_window"),
        (dict(q_scale=np.ones(2)), "q_scale"),
        (dict(q_scale=0.0), "q_scale"),
    ],
)
def test_bad_arguments_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        fit_parameters(NOMINAL, _good(), options=FitOptions(**kwargs))


def test_zero_initial_value_cannot_be_fitted_in_log_space():
    robot0 = NOMINAL.replace(bend_damping=np.zeros(1))
    with pytest.raises(ValueError, match="bend_damping"):
        fit_parameters(robot0, _good())


@pytest.mark.slow  # 157 s
def test_experiment_small(tmp_path):
    """experiments/identify.py --small end to end (a subprocess at the default XLA
    level): files, and the fits it reports."""
    path = Path(__file__).resolve().parents[1] / "experiments" / "identify.py"
    _run_optimised(str(path), "--small", "--out", str(tmp_path), "--seed", "0", "--json")
    for name in ("loss.png", "parameters.png", "heldout.png", "metrics.json"):
        assert (tmp_path / name).stat().st_size > 0, name
    m = json.loads((tmp_path / "metrics.json").read_text())
    nominal_err = max(abs(e) for v in m["nominal_rel_error"].values() for e in v)
    assert 0.2 <= nominal_err <= 0.4
    assert set(m["status"]) == {"equation error", "rollout"}
    assert m["status"]["rollout"]["converged"], m["status"]
    # seed 0 (measured, 2 cores, the three-tone excitation): equation error (momentum
    # form) 2.1 % off (axial damping), rollout 0.12 %; held-out RMS 1.7e-3 and
    # 6.2e-5 against 0.25 nominal
    assert m["max_abs_rel_error"]["rollout"] < 0.02, m["max_abs_rel_error"]
    for label in ("equation error", "rollout"):
        assert m["heldout_rms"][label] < 0.02 * m["heldout_rms"]["nominal"], m["heldout_rms"]
    assert m["heldout_rms"]["rollout"] < 2e-4, m["heldout_rms"]
    print(json.dumps({k: m[k] for k in ("max_abs_rel_error", "heldout_rms", "timings_s")}))


# ---------------------------------------------------------------------------
# Two segments (the experiment's full size)
# ---------------------------------------------------------------------------

NOMINAL2 = p.make_robot(
    2, mass=0.4, bend_stiffness=0.1, axial_stiffness=100.0, bend_damping=0.02, axial_damping=0.2
)
# each parameter 20-40 % off the nominal, signs mixed
TRUE2 = NOMINAL2.replace(
    mass=np.array([0.5, 0.3]),  # +25 %, -25 %
    bend_stiffness=np.array([0.13, 0.075]),  # +30 %, -25 %
    axial_stiffness=np.array([80.0, 125.0]),  # -20 %, +25 %
    bend_damping=np.array([0.028, 0.015]),  # +40 %, -25 %
    axial_damping=np.array([0.27, 0.15]),  # +35 %, -25 %
)
TRUE2_VALUES = np.concatenate([np.asarray(getattr(TRUE2, n)) for n in NAMES])
STEPS2 = 3000
# three tones per coordinate, as experiments/identify.py: bending 0.15-0.5 rad at
# 1.5-10 rad/s, dL -0.25 m with 3-6 cm tones at 10-30 rad/s (a weaker excitation
# leaves the axial dampings and the base bending stiffness poorly determined:
# see experiments/identify.py, sines)
TRAIN_REF2 = _sines(
    [[0.4, 0.2, 0.15], [0.3, 0.25, 0.15], [0.05, 0.04, 0.03],
     [0.35, 0.2, 0.15], [0.45, 0.2, 0.15], [0.06, 0.04, 0.03]],
    [[1.7, 4.3, 8.9], [2.3, 5.9, 9.7], [11.0, 17.0, 27.0],
     [1.9, 3.7, 7.9], [2.9, 6.7, 9.1], [12.0, 19.0, 29.0]],
    [[0.0, 1.0, 2.0], [0.5, 1.5, 2.5], [0.0, 2.0, 4.0],
     [1.0, 2.0, 3.0], [1.5, 0.5, 3.5], [1.0, 3.0, 5.0]],
    [0.0, 0.0, -0.25, 0.0, 0.0, -0.25],
)
HELD_OUT_REF2 = _sines(
    [[0.3, 0.25, 0.1], [0.4, 0.15, 0.1], [0.04, 0.03, 0.03],
     [0.3, 0.3, 0.1], [0.4, 0.2, 0.1], [0.05, 0.03, 0.03]],
    [[1.3, 3.1, 7.1], [2.1, 4.9, 8.3], [10.0, 15.0, 23.0],
     [1.5, 3.3, 6.1], [2.7, 5.3, 8.7], [13.0, 21.0, 25.0]],
    [[0.3, 1.0, 0.0], [0.0, 2.0, 1.0], [1.0, 0.0, 2.0],
     [0.7, 1.3, 0.2], [0.1, 2.1, 1.1], [2.0, 1.0, 0.0]],
    [0.1, -0.1, -0.2, -0.1, 0.1, -0.3],
)


def record2(ref_fn, steps=STEPS2):
    ts = jnp.arange(steps) * DT
    ref = Reference(*jax.vmap(trajectory_reference(ref_fn, chart="curvature"))(ts))
    controller = PDController(default_gains(NOMINAL2, bandwidth=8.0), model=NOMINAL2)
    x0 = State(ref.k[0], jnp.zeros(6))
    traj = simulate(TRUE2, controller, x0, dt=DT, n_steps=steps, reference=ref)
    assert bool(traj.finite)
    return motion_data_from_trajectory(traj)


def rel_err2(robot):
    return np.concatenate([np.asarray(getattr(robot, n)) for n in NAMES]) / TRUE2_VALUES - 1.0


def prediction_rms2(robot, data):
    steps = data.t.shape[0] - 1
    traj = simulate(robot, ForcePlayback(jnp.asarray(data.f[:-1]), DT),
                    State(jnp.asarray(data.q[0]), jnp.asarray(data.qd[0])), dt=DT, n_steps=steps)
    return float(np.sqrt(np.mean((np.asarray(traj.k) - data.q) ** 2)))


MOMENTUM = FitOptions(method="equation_error", formulation="momentum", kernel_window=200)


@pytest.mark.slow  # 216 s (2 cores, load average 5): data, three regressions, at O0
def test_two_segments_equation_error():
    """Both forms of the equation error exact on noise-free two-segment data; the
    momentum form on noisy data (a usable start for the rollout fit, where the
    acceleration form is tens of percent off); its loss gradient against central
    differences."""
    train = record2(TRAIN_REF2)
    for form in (EE._replace(formulation="acceleration"), MOMENTUM._replace(filter_window=9, filter_order=6)):
        res = fit_parameters(NOMINAL2, train, options=form._replace(optimizer=LM))
        assert res.status.converged, (form, res.status)
        assert np.abs(rel_err2(res.robot)).max() < 1e-4, (form, rel_err2(res.robot))
    ls = equation_error_lstsq(
        NOMINAL2,
        train,
        options=FitOptions(filter_window=9, filter_order=6, formulation="momentum"),
    )
    np.testing.assert_allclose(rel_err2(ls), rel_err2(res.robot), atol=1e-8)
    data = noisy(train)
    res = fit_parameters(NOMINAL2, data, options=MOMENTUM._replace(optimizer=LM, filter_window=21))
    assert res.status.converged, res.status
    err = rel_err2(res.robot)
    # measured: 5.8 % (bend_damping[0]; axial dampings -5.3 %, -4.6 %), the others
    # within 1.5 %: a start for the rollout fit, not the 2 % of that fit
    assert np.abs(err).max() < 0.1, err
    loss = make_loss(NOMINAL2, data, options=MOMENTUM._replace(filter_window=21))
    v, g = loss.value_and_grad(loss.variables, loss.aux)
    f = jax.jit(loss.fn)
    u = loss.variables[0]
    h = 1e-6
    for name in NAMES:
        for i in range(2):
            vals = [float(f(({**u, name: u[name].at[i].add(s * h)}, None), loss.aux)) for s in (1, -1)]
            fd = (vals[0] - vals[1]) / (2 * h)
            assert float(g[0][name][i]) == pytest.approx(fd, rel=1e-5), (name, i)


ROLLOUT2 = FitOptions(method="rollout", window=100, free_initial_states=True, optimizer=LM, n_steps=30,
                filter_window=21, filter_order=4, q_scale=NOISE)


def _two_segment_noisy_rollout_case():
    """Two segments, 1 mm noise: the momentum-form equation error, then the rollout
    fit (free starts, errors divided by the noise std) on the first second (10
    windows; experiments/identify.py fits 3 s, about 15 min on 2 loaded cores)."""
    t0 = time.perf_counter()
    train, held = record2(TRAIN_REF2), record2(HELD_OUT_REF2, steps=2000)
    t_data = time.perf_counter() - t0
    data = noisy(train)
    ee = fit_parameters(NOMINAL2, data, options=MOMENTUM._replace(optimizer=LM, filter_window=21))
    t0 = time.perf_counter()
    res = fit_parameters(ee.robot, head(data, 1001), options=ROLLOUT2)
    t_fit = time.perf_counter() - t0
    return dict(
        ee_err=rel_err2(ee.robot).tolist(),
        err=rel_err2(res.robot).tolist(),
        status=res.status._asdict(),
        rms=dict(fit=prediction_rms2(res.robot, held), ee=prediction_rms2(ee.robot, held),
                 nominal=prediction_rms2(NOMINAL2, held), true=prediction_rms2(TRUE2, held)),
        seconds=dict(data=t_data, rollout_fit=t_fit),
    )


@pytest.mark.slow  # 400-560 s at load average 6-7 (data 70-145 s, fit 250-285 s): over the ~4 min of a slow test
def test_two_segments_rollout_with_noise():
    m = _run_optimised(__file__, "two_segment_noisy_rollout")
    print(json.dumps(m))
    err = np.array(m["err"])
    assert m["status"]["converged"], m
    assert np.abs(err).max() < 0.02, m
    rms = m["rms"]
    assert rms["true"] < 1e-12, m
    # measured: worst parameter 1.23 % (axial_damping[1]; the linearised std on 1 s
    # is about 1 %), loss 0.49 (the noise floor is 0.5), 22 evaluations.
    # held-out open-loop prediction error [rad or m] over 2 s; measured 2.6e-4
    # against 0.37 for the nominal model (the fit on 1 s; the experiment's 3 s
    # fits reach 2-5e-5)
    assert rms["fit"] < 5e-4 and rms["fit"] < 2e-3 * rms["nominal"], m


def _two_segment_clean_rollout_case():
    """Two segments, noise-free, 4 windows of 50 steps: zero loss at the truth, the
    gradient against central differences, the fit from the nominal guess."""
    data = head(record2(TRAIN_REF2))
    at_true = make_loss(TRUE2, data, options=FitOptions(method="rollout", window=WINDOW))
    v_true = float(at_true.value_and_grad(at_true.variables, at_true.aux)[0])
    loss = make_loss(NOMINAL2, data, options=FitOptions(method="rollout", window=WINDOW))
    v, g = loss.value_and_grad(loss.variables, loss.aux)
    u = loss.variables[0]
    fd_rel = []
    for name in NAMES:
        for i in range(2):
            h = 1e-5
            vals = [float(loss.value_and_grad(({**u, name: u[name].at[i].add(s * h)}, None), loss.aux)[0])
                    for s in (1, -1)]
            fd = (vals[0] - vals[1]) / (2 * h)
            fd_rel.append(abs(float(g[0][name][i]) - fd) / abs(fd))
    res = fit_parameters(
        NOMINAL2,
        data,
        options=FitOptions(method="rollout", window=WINDOW, optimizer=LM, n_steps=30),
    )
    return dict(v_true=v_true, fd_rel=fd_rel, err=rel_err2(res.robot).tolist(), status=res.status._asdict())


@pytest.mark.slow  # 263 s at load average 6 (a subprocess: data, two compilations, 30 evaluations)
def test_two_segments_rollout_noise_free_and_gradient():
    m = _run_optimised(__file__, "two_segment_clean_rollout")
    assert m["v_true"] < 1e-24, m
    assert max(m["fd_rel"]) < 1e-5, m
    assert m["status"]["converged"], m
    assert np.abs(np.array(m["err"])).max() < 1e-4, m
    print(json.dumps(m))


CASES = {
    "noisy_rollout": _noisy_rollout_case,
    "lbfgs_rollout": _lbfgs_rollout_case,
    "two_segment_noisy_rollout": _two_segment_noisy_rollout_case,
    "two_segment_clean_rollout": _two_segment_clean_rollout_case,
}

if __name__ == "__main__":
    print(json.dumps(CASES[sys.argv[1]]()))
