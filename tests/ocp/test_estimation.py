"""The generic EKF and MHE (ocp.estimation) on small models with known answers."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from scipy.stats import chi2

from ocp.estimation import (
    ExtendedKalmanFilter,
    Measurement,
    MovingHorizonEstimator,
    build_estimation_model,
    nees,
)
from ocp.examples import DoubleIntegrator

DT = 0.1


class Pendulum:
    """A damped pendulum, ``q'' = -sin q - 0.1 q' + u``: a nonlinear test model."""

    nx, nu = 2, 1

    def __init__(self):
        x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 1)
        self.f = ca.Function("f", [x, u], [ca.vertcat(x[1], -ca.sin(x[0]) - 0.1 * x[1] + u)])


def _position(nx: int) -> Measurement:
    x = ca.SX.sym("x", nx)
    return Measurement(name="q", h=ca.Function("h", [x], [x[0]]), std=0.05)


def _rk4_matrix(a: np.ndarray, b: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """The exact transition of one RK4 step on x' = A x + B u (u held)."""
    n = a.shape[0]
    phi = np.eye(n) + h * a + (h * a) @ (h * a) / 2 + np.linalg.matrix_power(h * a, 3) / 6 \
        + np.linalg.matrix_power(h * a, 4) / 24
    gam = h * (np.eye(n) + h * a / 2 + (h * a) @ (h * a) / 6
               + np.linalg.matrix_power(h * a, 3) / 24) @ b
    return phi, gam


def _linear_run(steps=60, seed=1):
    model = DoubleIntegrator(dim=1)
    est = build_estimation_model(model, [_position(2)], compiled=False)
    rng = np.random.default_rng(seed)
    us = rng.normal(0, 1, steps)
    ys = np.cumsum(np.cumsum(us)) * DT**2 + rng.normal(0, 0.05, steps)
    return est, us, ys


def test_ekf_on_a_linear_system__equals_the_kalman_filter():
    est, us, ys = _linear_run()
    qc = np.array([1e-3, 2e-2])
    ekf = ExtendedKalmanFilter(est, x0=[0.3, -0.2], P0=[1.0, 0.5], process_noise=qc)
    phi, gam = _rk4_matrix(np.array([[0, 1], [0, 0.0]]), np.array([[0], [1.0]]), DT)
    x, P = np.array([0.3, -0.2]), np.diag([1.0, 0.5])
    C, R = np.array([[1.0, 0]]), 0.05**2
    for u, y in zip(us, ys):
        x = phi @ x + gam[:, 0] * u
        P = phi @ P @ phi.T + np.diag(qc) * DT
        S = C @ P @ C.T + R
        K = P @ C.T / S
        x = x + (K * (y - C @ x)).ravel()
        P = (np.eye(2) - K @ C) @ P
        ekf.step([u], DT, {"q": [y]})
        np.testing.assert_allclose(ekf.x, x, rtol=0, atol=1e-10)
        np.testing.assert_allclose(ekf.P, P, rtol=0, atol=1e-10)


def test_mhe_on_a_linear_system__equals_the_kalman_filter_at_its_newest_node():
    # Linear and Gaussian, with the arrival cost from the filter: the window's least-squares
    # fit at its last node is the filter's estimate, at every step (one Gauss-Newton step
    # solves a linear least-squares problem exactly).
    est, us, ys = _linear_run()
    kw = dict(x0=[0.3, -0.2], P0=[1.0, 0.5], process_noise=[1e-3, 2e-2])
    ekf = ExtendedKalmanFilter(est, **kw)
    mhe = MovingHorizonEstimator(est, window=8, iterations=1, **kw)
    for u, y in zip(us, ys):
        ekf.step([u], DT, {"q": [y]})
        mhe.step([u], DT, {"q": [y]})
        np.testing.assert_allclose(mhe.x, ekf.x, rtol=0, atol=1e-8)
    np.testing.assert_allclose(mhe.covariance(), ekf.P, rtol=1e-6, atol=1e-12)


def _pendulum_truth(est, steps, qc, rng, noisy=True):
    x = np.array([1.0, 0.0])
    xs, ys, us = [], [], []
    for k in range(steps):
        u = 0.5 * np.sin(0.3 * k)
        xf, _ = est.linearize(x, [u], DT)
        x = np.asarray(xf).ravel()
        if noisy:
            x = x + rng.normal(0, np.sqrt(qc * DT))
        xs.append(x)
        us.append(u)
        ys.append(x[0] + (rng.normal(0, 0.05) if noisy else 0.0))
    return np.array(xs), np.array(us), np.array(ys)


def test_ekf_error__is_consistent_with_its_covariance():
    est = build_estimation_model(Pendulum(), [_position(2)], compiled=False)
    qc = np.array([1e-4, 1e-2])
    rng = np.random.default_rng(7)
    values = []
    for _run in range(10):
        xs, us, ys = _pendulum_truth(est, 100, qc, rng)
        x0 = np.array([1.0, 0.0]) + rng.normal(0, [0.1, 0.1])
        ekf = ExtendedKalmanFilter(est, x0=x0, P0=[0.01, 0.01], process_noise=qc)
        for x, u, y in zip(xs, us, ys):
            ekf.step([u], DT, {"q": [y]})
            values.append(nees(ekf.x - x, ekf.P))
    # The mean of K chi-squared(2) values lies in chi2(2K)/K's 99.9 % interval.
    k = len(values)
    lo, hi = chi2.ppf([0.0005, 0.9995], 2 * k) / k
    assert lo < np.mean(values) < hi


def test_mhe_and_ekf__agree_on_a_noiseless_run():
    est = build_estimation_model(Pendulum(), [_position(2)], compiled=False)
    qc = np.array([1e-4, 1e-2])
    xs, us, ys = _pendulum_truth(est, 80, qc, np.random.default_rng(0), noisy=False)
    kw = dict(x0=[1.1, 0.2], P0=[0.05, 0.05], process_noise=qc)
    ekf = ExtendedKalmanFilter(est, **kw)
    mhe = MovingHorizonEstimator(est, window=10, iterations=3, **kw)
    for x, u, y in zip(xs, us, ys):
        ekf.step([u], DT, {"q": [y]})
        mhe.step([u], DT, {"q": [y]})
    # Both have converged onto the noiseless truth from a wrong start, and onto each other.
    assert np.abs(ekf.x - xs[-1]).max() < 2e-3
    assert np.abs(mhe.x - xs[-1]).max() < 2e-3
    assert np.abs(mhe.x - ekf.x).max() < 2e-3


def test_bad_inputs__raise_value_errors_naming_them():
    est = build_estimation_model(DoubleIntegrator(dim=1), [_position(2)], compiled=False)
    with pytest.raises(ValueError, match="P0"):
        ExtendedKalmanFilter(est, x0=[0, 0], P0=[1.0, -1.0], process_noise=[1, 1])
    with pytest.raises(ValueError, match="x0"):
        ExtendedKalmanFilter(est, x0=[0, 0, 0], P0=[1, 1], process_noise=[1, 1])
    with pytest.raises(ValueError, match="window"):
        MovingHorizonEstimator(est, x0=[0, 0], P0=[1, 1], process_noise=[1, 1], window=0)
    with pytest.raises(ValueError, match="std"):
        _ = Measurement(name="q", h=_position(2).h, std=[0.0])
    ekf = ExtendedKalmanFilter(est, x0=[0, 0], P0=[1, 1], process_noise=[1, 1])
    with pytest.raises(ValueError, match="no measurement 'gps'"):
        ekf.update({"gps": [1.0]}, [0.0])


def test_ekf_run__equals_stepping_sample_by_sample():
    est, us, ys = _linear_run(steps=12)
    kw = dict(x0=[0.3, -0.2], P0=[1.0, 0.5], process_noise=[1e-3, 2e-2])
    one, batch = ExtendedKalmanFilter(est, **kw), ExtendedKalmanFilter(est, **kw)
    readings = [{"q": [y]} if k % 3 else {} for k, y in enumerate(ys)]  # some samples empty
    for u, y in zip(us, readings):
        one.step([u], DT, y)
    batch.run(us[:, None], DT, readings)
    np.testing.assert_allclose(batch.x, one.x, atol=1e-12)
    np.testing.assert_allclose(batch.P, one.P, atol=1e-12)
