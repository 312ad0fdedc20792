"""State estimation on any model ``f(x, u[, p])``: an extended Kalman filter and a
moving-horizon estimator.

Both work on an error state ``dx`` of size ``ndx`` attached to the state by a ``plus(x, dx)``
and a ``minus(x1, x0)`` (a manifold, in the sense of the boxplus literature: Hertzberg et
al., "Integrating generic sensor fusion algorithms with sound state representations through
encapsulation of manifolds", Information Fusion 2013). On a vector space they are ``x + dx``
and ``x1 - x0``; for a unit quaternion ``plus`` multiplies by the rotation ``dx`` (a
multiplicative error state), so the estimate stays on the unit sphere and its covariance is
3 x 3 in the attitude instead of a singular 4 x 4.

Both estimators evaluate the same two compiled Functions (:class:`EstimationModel`): one RK4
step with its error-state Jacobian ``A = d minus(F(plus(x, dx)), F(x)) / d dx`` at ``dx = 0``,
and every measurement with its Jacobian ``H = d h(plus(x, dx), u) / d dx``.

The measurement at the end of an interval sees the control applied over it: ``y_{k+1} =
h(x_{k+1}, u_k) + v``, so an accelerometer's reading (which depends on the torques) is causal.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np
import scipy.linalg

from .compile import compile_function

__all__ = ["EstimationModel", "ExtendedKalmanFilter", "Measurement", "MovingHorizonEstimator",
           "build_estimation_model", "nees"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True, eq=False)
class Measurement:
    """A sensor: ``y = h(x, u) + v`` with independent noise of standard deviation ``std``.

    Parameters
    ----------
    name : str
        The key of its readings.
    h : casadi.Function
        ``x -> y`` or ``(x, u) -> y``.
    std : array_like (ny,)
        Standard deviation of each output's noise (its unit).
    """

    name: str
    h: ca.Function
    std: np.ndarray

    def __post_init__(self) -> None:
        if not isinstance(self.h, ca.Function) or self.h.n_in() not in (1, 2):
            raise ValueError(f"measurement {self.name!r}: h must be a casadi.Function of x or "
                             "(x, u)")
        std = np.asarray(self.std, dtype=float).ravel()
        ny = self.h.size1_out(0)
        if std.size == 1:
            std = np.full(ny, float(std[0]))
        if std.size != ny or not np.all(np.isfinite(std)) or np.any(std <= 0):
            raise ValueError(f"measurement {self.name!r}: std={std.tolist()} must be {ny} "
                             "finite numbers > 0")
        object.__setattr__(self, "std", std)


@dataclass(frozen=True, kw_only=True, eq=False)
class EstimationModel:
    """The compiled pieces both estimators evaluate (see :func:`build_estimation_model`)."""

    nx: int
    ndx: int
    nu: int
    linearize: ca.Function  # (x, u, dt) -> (xf, A)
    observe: ca.Function  # (x, u) -> (y, H), every measurement stacked
    plus: ca.Function  # (x, dx) -> xp
    minus: ca.Function  # (x1, x0) -> dx
    rows: dict  # measurement name -> slice of the stacked outputs
    std: np.ndarray  # stacked noise standard deviations

    def select(self, names: Sequence[str]) -> np.ndarray:
        """Row indices of the named measurements in the stacked outputs."""
        idx = []
        for n in names:
            if n not in self.rows:
                raise ValueError(f"no measurement {n!r}; known: {', '.join(self.rows)}")
            s = self.rows[n]
            idx.extend(range(s.start, s.stop))
        return np.asarray(idx, dtype=int)


def _rk4(f, x, u, dt, substeps: int):
    h = dt / substeps
    for _ in range(substeps):
        k1 = f(x, u)
        k2 = f(x + h / 2 * k1, u)
        k3 = f(x + h / 2 * k2, u)
        k4 = f(x + h * k3, u)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def build_estimation_model(model, measurements: Sequence[Measurement], *, plus=None,
                           minus=None, ndx: int | None = None, substeps: int = 1,
                           params=None, compiled: bool = True,
                           name: str = "est") -> EstimationModel:
    """Build the step, the measurements and their error-state Jacobians once.

    Parameters
    ----------
    model : object with ``nx``, ``nu`` and ``f``
        ``f(x, u) -> xdot`` or ``f(x, u, p) -> xdot`` (a casadi.Function).
    measurements : sequence of Measurement
    plus, minus : casadi.Function, optional
        ``(x, dx) -> x`` and ``(x1, x0) -> dx``; default the vector space (then ``ndx = nx``).
    ndx : int, optional
        Size of the error state (required with ``plus``).
    substeps : int
        RK4 sub-steps of the prediction.
    params : array_like, optional
        The parameter vector of a model with ``f(x, u, p)`` (default ``model.p_default``).
    compiled : bool
        Compile the Functions to C (:func:`ocp.compile.compile_function`).
    name : str
        Prefix of the Functions' names (the compile cache's key includes the code anyway).
    """
    nx, nu = int(model.nx), int(model.nu)
    if not measurements:
        raise ValueError("at least one measurement is needed")
    names = [m.name for m in measurements]
    if len(set(names)) != len(names):
        raise ValueError(f"measurement names {names} must be distinct")
    if isinstance(substeps, bool) or not isinstance(substeps, (int, np.integer)) or substeps < 1:
        raise ValueError(f"substeps={substeps!r} must be an integer >= 1")
    if (plus is None) != (minus is None):
        raise ValueError("give both plus and minus, or neither")
    xs = ca.SX.sym("x", nx)
    if plus is None:
        ndx = nx
        d = ca.SX.sym("dx", nx)
        x1 = ca.SX.sym("x1", nx)
        plus = ca.Function("plus", [xs, d], [xs + d], ["x", "dx"], ["xp"])
        minus = ca.Function("minus", [x1, xs], [x1 - xs], ["x1", "x0"], ["dx"])
    elif ndx is None or int(ndx) < 1:
        raise ValueError(f"ndx={ndx!r} must be given (an integer >= 1) with plus and minus")
    ndx = int(ndx)
    f = model.f
    if f.n_in() == 3:
        p = np.asarray(model.p_default if params is None else params, dtype=float).ravel()
        f_fixed = f

        def f(x, u):  # noqa: F811 - the parameters fixed at build time
            return f_fixed(x, u, p)
    u = ca.SX.sym("u", nu)
    dt = ca.SX.sym("dt")
    dx = ca.SX.sym("dx", ndx)
    zero = ca.DM.zeros(ndx)
    xp = plus(xs, dx)
    xf = _rk4(f, xs, u, dt, substeps)
    err = minus(_rk4(f, xp, u, dt, substeps), xf)
    a = ca.substitute(ca.jacobian(err, dx), dx, zero)
    lin = ca.Function(f"{name}_linearize", [xs, u, dt], [xf, a], ["x", "u", "dt"], ["xf", "A"])
    ys, hs, rows, std, start = [], [], {}, [], 0
    for m in measurements:
        y = m.h(xp) if m.h.n_in() == 1 else m.h(xp, u)
        ys.append(ca.substitute(y, dx, zero))
        hs.append(ca.substitute(ca.jacobian(y, dx), dx, zero))
        rows[m.name] = slice(start, start + y.shape[0])
        start += y.shape[0]
        std.append(m.std)
    obs = ca.Function(f"{name}_observe", [xs, u], [ca.vertcat(*ys), ca.vertcat(*hs)],
                      ["x", "u"], ["y", "H"])
    if compiled:
        lin = compile_function(lin, jacobian=False)
        obs = compile_function(obs, jacobian=False)
    return EstimationModel(nx=nx, ndx=ndx, nu=nu, linearize=lin, observe=obs, plus=plus,
                           minus=minus, rows=rows, std=np.concatenate(std))


def _vec(dm) -> np.ndarray:
    return np.asarray(dm, dtype=float).ravel()


def _check_cov(name: str, value, n: int) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 1:
        arr = np.diag(arr)
    if arr.shape != (n, n) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be {n} variances or an {n} x {n} matrix, got shape "
                         f"{arr.shape}")
    if np.any(np.linalg.eigvalsh(0.5 * (arr + arr.T)) <= 0):
        raise ValueError(f"{name} must be positive definite")
    return 0.5 * (arr + arr.T)


class ExtendedKalmanFilter:
    """An extended Kalman filter on an error state.

    Parameters
    ----------
    model : EstimationModel
    x0 : array_like (nx,)
        Initial estimate.
    P0 : array_like (ndx,) or (ndx, ndx)
        Its covariance (variances, or the matrix).
    process_noise : array_like (ndx,) or (ndx, ndx)
        Continuous-time process noise intensity ``Q_c``; one step of ``dt`` adds ``Q_c dt``.
    """

    def __init__(self, model: EstimationModel, *, x0, P0, process_noise) -> None:
        self.model = model
        x0 = np.asarray(x0, dtype=float).ravel()
        if x0.size != model.nx or not np.all(np.isfinite(x0)):
            raise ValueError(f"x0 must be {model.nx} finite numbers")
        self.x = x0
        self.P = _check_cov("P0", P0, model.ndx)
        self.Qc = _check_cov("process_noise", process_noise, model.ndx)
        self._R = model.std**2

    def predict(self, u, dt: float) -> None:
        """Advance the estimate by ``dt`` [s] with the control ``u`` held."""
        xf, a = self.model.linearize(self.x, u, dt)
        a = np.asarray(a, dtype=float)
        self.x = _vec(xf)
        self.P = a @ self.P @ a.T + self.Qc * dt

    def update(self, y: Mapping[str, np.ndarray], u) -> float:
        """Correct with the readings ``y`` (by measurement name); returns the NIS.

        The normalised innovation squared ``nu^T S^-1 nu`` is chi-squared with as many
        degrees of freedom as readings when the filter is consistent.
        """
        if not y:
            return 0.0
        idx = self.model.select(list(y))
        yv = np.concatenate([np.asarray(y[n], dtype=float).ravel() for n in y])
        if yv.size != idx.size:
            raise ValueError(f"readings have {yv.size} values, the measurements {idx.size}")
        yh, h = self.model.observe(self.x, u)
        h = np.asarray(h, dtype=float)[idx]
        innov = yv - _vec(yh)[idx]
        r = self._R[idx]
        ph = self.P @ h.T
        s = h @ ph + np.diag(r)
        cho = scipy.linalg.cho_factor(s)
        gain = scipy.linalg.cho_solve(cho, ph.T).T
        self.x = _vec(self.model.plus(self.x, gain @ innov))
        ikh = np.eye(self.model.ndx) - gain @ h
        self.P = ikh @ self.P @ ikh.T + (gain * r) @ gain.T  # Joseph form: stays symmetric PD
        return float(innov @ scipy.linalg.cho_solve(cho, innov))

    def step(self, u, dt: float, y: Mapping[str, np.ndarray]) -> np.ndarray:
        """Predict over ``dt`` with ``u``, then correct with the readings at the end."""
        self.predict(u, dt)
        self.update(y, u)
        return self.x


class MovingHorizonEstimator:
    """A moving-horizon estimator: a least-squares fit of the last ``window`` intervals.

    The decision variables are the states at the window's nodes (multiple shooting on the
    same step as the EKF); the cost is the arrival cost (the prior of the first node, from an
    EKF that follows the window's tail), the process noise on every interval weighted by
    ``(Q_c dt)^-1`` and the measurement residuals weighted by ``R^-1``. It is solved by a few
    Gauss-Newton iterations on the error state, warm-started from the previous window (the
    new node predicted by the step). The normal equations are block tridiagonal and solved as
    one banded Cholesky factorisation.

    Parameters
    ----------
    model, x0, P0, process_noise
        As for :class:`ExtendedKalmanFilter`.
    window : int
        Number of intervals in the window.
    iterations : int
        Gauss-Newton iterations per :meth:`solve`.
    """

    def __init__(self, model: EstimationModel, *, x0, P0, process_noise, window: int = 10,
                 iterations: int = 2) -> None:
        for nm, v in (("window", window), ("iterations", iterations)):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"{nm}={v!r} must be an integer >= 1")
        self.model = model
        self.window = int(window)
        self.iterations = int(iterations)
        self._arrival = ExtendedKalmanFilter(model, x0=x0, P0=P0, process_noise=process_noise)
        self.Qc = self._arrival.Qc
        self._xs = [self._arrival.x.copy()]
        self._us: list[np.ndarray] = []
        self._dts: list[float] = []
        self._ys: list[dict] = []
        self._w = 1.0 / model.std**2
        self.cost = 0.0
        self._hess: np.ndarray | None = None

    @property
    def x(self) -> np.ndarray:
        """The estimate at the newest node."""
        return self._xs[-1]

    def add(self, u, dt: float, y: Mapping[str, np.ndarray]) -> None:
        """Append one interval: control ``u`` over ``dt`` [s], then the readings ``y``."""
        u = np.asarray(u, dtype=float).ravel()
        xf, _ = self.model.linearize(self._xs[-1], u, dt)
        self._xs.append(_vec(xf))
        self._us.append(u)
        self._dts.append(float(dt))
        self._ys.append({k: np.asarray(v, dtype=float).ravel() for k, v in y.items()})
        while len(self._us) > self.window:
            ekf = self._arrival
            ekf.predict(self._us[0], self._dts[0])
            ekf.update(self._ys[0], self._us[0])
            self._xs.pop(0)
            self._us.pop(0)
            self._dts.pop(0)
            self._ys.pop(0)

    def solve(self) -> np.ndarray:
        """Gauss-Newton on the window; returns the estimate at the newest node."""
        m, D = self.model, self.model.ndx
        n = len(self._xs)
        for _ in range(self.iterations):
            hess = np.zeros((n * D, n * D))
            grad = np.zeros(n * D)
            prior = self._arrival
            w0 = np.linalg.inv(prior.P)
            r0 = _vec(m.minus(self._xs[0], prior.x))
            hess[:D, :D] += w0
            grad[:D] += w0 @ r0
            cost = r0 @ w0 @ r0
            for k in range(n - 1):
                u, dt = self._us[k], self._dts[k]
                xf, a = m.linearize(self._xs[k], u, dt)
                a = np.asarray(a, dtype=float)
                e = _vec(m.minus(self._xs[k + 1], xf))
                wq = np.linalg.inv(self.Qc * dt)
                i, j = slice(k * D, (k + 1) * D), slice((k + 1) * D, (k + 2) * D)
                wa = wq @ a
                hess[i, i] += a.T @ wa
                hess[i, j] -= wa.T
                hess[j, i] -= wa
                hess[j, j] += wq
                grad[i] -= wa.T @ e
                grad[j] += wq @ e
                cost += e @ wq @ e
                y = self._ys[k]
                if y:
                    idx = m.select(list(y))
                    yv = np.concatenate([y[nm] for nm in y])
                    yh, h = m.observe(self._xs[k + 1], u)
                    h = np.asarray(h, dtype=float)[idx]
                    res = _vec(yh)[idx] - yv
                    wr = self._w[idx]
                    hess[j, j] += (h.T * wr) @ h
                    grad[j] += h.T @ (wr * res)
                    cost += res @ (wr * res)
            step = _solve_banded_spd(hess, -grad, D)
            self._xs = [_vec(m.plus(self._xs[k], step[k * D:(k + 1) * D])) for k in range(n)]
            self.cost = 0.5 * float(cost)
            self._hess = hess
        return self._xs[-1]

    def step(self, u, dt: float, y: Mapping[str, np.ndarray]) -> np.ndarray:
        """:meth:`add` then :meth:`solve`."""
        self.add(u, dt, y)
        return self.solve()

    def covariance(self) -> np.ndarray:
        """Covariance of the newest node's error: its block of the inverse Gauss-Newton
        Hessian of the last iteration (``P0`` before the first :meth:`solve`)."""
        if self._hess is None:
            return self._arrival.P.copy()
        D = self.model.ndx
        n = self._hess.shape[0]
        e = np.zeros((n, D))
        e[-D:] = np.eye(D)
        return _solve_banded_spd(self._hess, e, D)[-D:]


def _solve_banded_spd(hess: np.ndarray, rhs: np.ndarray, block: int) -> np.ndarray:
    """Solve a symmetric positive definite system of bandwidth ``2 block - 1``."""
    n = hess.shape[0]
    bw = 2 * block - 1
    ab = np.zeros((bw + 1, n))
    for d in range(bw + 1):
        ab[bw - d, d:] = np.diagonal(hess, d)
    return scipy.linalg.solveh_banded(ab, rhs)


def nees(error: np.ndarray, covariance: np.ndarray) -> float:
    """Normalised estimation error squared ``e^T P^-1 e`` (chi-squared, ``len(e)`` dof)."""
    e = np.asarray(error, dtype=float).ravel()
    return float(e @ np.linalg.solve(covariance, e))

