"""Identification: the generic multiple-shooting fit (ocp.identification) and the robot's."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from ocp.identification import FitMeasurement, fit_parameters


class Oscillator:
    """``q'' = -k q - c q' + u`` with ``p = (k, c)``."""

    nx, nu = 2, 1

    def __init__(self):
        x, u, p = ca.SX.sym("x", 2), ca.SX.sym("u", 1), ca.SX.sym("p", 2)
        self.f = ca.Function("f", [x, u, p], [ca.vertcat(x[1], -p[0] * x[0] - p[1] * x[1] + u)])


def _oscillator_log(p_true, K=400, dt=0.02, std=0.01, seed=0):
    model = Oscillator()
    x, u, p = ca.SX.sym("x", 2), ca.SX.sym("u", 1), ca.SX.sym("p", 2)
    step = ca.Function("F", [x, u, p], [ca.integrator("i", "cvodes", {
        "x": x, "p": ca.vertcat(u, p), "ode": model.f(x, u, p)}, 0, dt,
        {"abstol": 1e-12, "reltol": 1e-12})(x0=x, p=ca.vertcat(u, p))["xf"]])
    rng = np.random.default_rng(seed)
    us = np.sin(np.arange(K) * dt * 3.0)[:, None] + 0.5 * np.sign(np.sin(np.arange(K) * dt))[:, None]
    xs = [np.zeros(2)]
    for k in range(K):
        xs.append(np.ravel(step(xs[-1], us[k], p_true)))
    xs = np.array(xs)
    y = xs[1:, :1] + rng.normal(0, std, (K, 1))
    return model, np.arange(K + 1) * dt, us, xs, y


def _measure_q():
    x = ca.SX.sym("x", 2)
    return FitMeasurement(name="q", h=ca.Function("h", [x], [x[0]]), std=0.01)


def test_fit__recovers_stiffness_and_damping_within_its_standard_deviations():
    p_true = np.array([4.0, 0.3])
    model, t, u, xs, y = _oscillator_log(p_true)
    guess = np.column_stack([np.concatenate([[0], y[:, 0]]), np.zeros(len(t))])
    res = fit_parameters(model, [_measure_q()], t=t, u=u, y={"q": y}, p_nominal=[3.0, 0.5],
                         directions=np.diag([3.0, 0.5]), names=["k", "c"], x_guess=guess,
                         substeps=4)
    assert res.converged, res.status
    err = res.estimate - p_true
    assert np.all(np.abs(err) < 3 * res.std)
    assert np.all(res.std < 0.02 * p_true)  # a well-excited log pins them down
    assert res.residual_rms == pytest.approx(1.0, abs=0.15)  # the noise as stated
    np.testing.assert_allclose(res.p, res.estimate)


def test_fit__standard_deviations_match_the_spread_over_noise_draws():
    p_true = np.array([4.0, 0.3])
    ests, stds = [], []
    for seed in range(12):
        model, t, u, xs, y = _oscillator_log(p_true, K=200, seed=seed)
        res = fit_parameters(model, [_measure_q()], t=t, u=u, y={"q": y},
                             p_nominal=[4.0, 0.3], directions=np.diag([4.0, 0.3]),
                             names=["k", "c"], x_guess=xs, substeps=4)
        ests.append(res.estimate)
        stds.append(res.std)
    spread = np.std(ests, axis=0, ddof=1)
    # 12 draws: the sample standard deviation is within about 40 % of the true one.
    np.testing.assert_allclose(spread, np.mean(stds, axis=0), rtol=0.5)


def test_fit__bad_inputs_raise_value_errors():
    model, t, u, xs, y = _oscillator_log(np.array([4.0, 0.3]), K=20)
    kw = dict(u=u, y={"q": y}, p_nominal=[4.0, 0.3], directions=np.eye(2), names=["k", "c"],
              x_guess=xs)
    with pytest.raises(ValueError, match="strictly increasing"):
        fit_parameters(model, [_measure_q()], t=t[::-1], **kw)
    with pytest.raises(ValueError, match="no readings"):
        fit_parameters(model, [_measure_q()], t=t, **{**kw, "y": {}})
    with pytest.raises(ValueError, match="directions"):
        fit_parameters(model, [_measure_q()], t=t, **{**kw, "directions": np.eye(3)})
