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


class _Fast:
    """A Function evaluated through CasADi's buffer interface (microseconds, not tens of).

    Not thread-safe: the outputs live in buffers of this object (copied on return).
    """

    def __init__(self, fn: ca.Function) -> None:
        self.fn = fn
        self._buf, self._eval = fn.buffer()
        self._out = [np.zeros(fn.nnz_out(i)) for i in range(fn.n_out())]
        self._shape = [fn.size_out(i) for i in range(fn.n_out())]
        for i, o in enumerate(self._out):
            self._buf.set_res(i, memoryview(o))

    def __call__(self, *args) -> list[np.ndarray]:
        # Column-major, as CasADi stores matrices (a copy only for 2-D arguments).
        keep = [np.asarray(a, dtype=float).ravel(order="F") for a in args]
        for i, a in enumerate(keep):
            self._buf.set_arg(i, memoryview(a))
        self._eval()
        return [o.reshape(sh, order="F") if sh[1] > 1 else o.copy()
                for o, sh in zip(self._out, self._shape)]


@dataclass(frozen=True, kw_only=True, eq=False)
class EstimationModel:
    """The compiled pieces both estimators evaluate (see :func:`build_estimation_model`).

    ``linearize(x, u, dt) -> (xf, A)``: the RK4 step and the error-state transition matrix;
    ``observe(x, u) -> (y, H)``: every measurement stacked and its error-state Jacobian;
    ``plus(x, dx)`` and ``minus(x1, x0)``; ``ekf_step(x, P, u, dt, y, mask, Qc) -> (x, P,
    nis)``: one prediction and correction of the filter in one compiled call. All outputs
    dense.
    """

    nx: int
    ndx: int
    nu: int
    linearize: ca.Function
    observe: ca.Function
    ekf_step: ca.Function
    plus: ca.Function
    minus: ca.Function
    rows: dict  # measurement name -> slice of the stacked outputs
    std: np.ndarray  # stacked noise standard deviations
    transition: str = "taylor"

    def __post_init__(self) -> None:
        for name in ("linearize", "observe", "plus", "minus", "ekf_step"):
            object.__setattr__(self, f"_{name}", _Fast(getattr(self, name)))

    def step(self, x, u, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """The predicted state and the error-state transition matrix over ``dt`` [s]."""
        xf, a = self._linearize(x, u, dt)  # type: ignore[attr-defined]
        return xf, a.copy()

    def measure(self, x, u) -> tuple[np.ndarray, np.ndarray]:
        """Every measurement's prediction (stacked) and its error-state Jacobian."""
        y, h = self._observe(x, u)  # type: ignore[attr-defined]
        return y, h.copy()

    def add(self, x, dx) -> np.ndarray:
        """``plus(x, dx)`` as a numpy vector."""
        return self._plus(x, dx)[0]  # type: ignore[attr-defined]

    def diff(self, x1, x0) -> np.ndarray:
        """``minus(x1, x0)`` as a numpy vector."""
        return self._minus(x1, x0)[0]  # type: ignore[attr-defined]

    def mapped(self, n: int):
        """``linearize``, ``observe`` and ``minus`` mapped over ``n`` nodes, ``plus`` over
        ``n + 1`` (fast evaluators, built once per ``n``)."""
        cache = self.__dict__.setdefault("_maps", {})
        if n not in cache:
            cache[n] = (_Fast(self.linearize.map(n)), _Fast(self.observe.map(n)),
                        _Fast(self.minus.map(n)), _Fast(self.plus.map(n + 1)))
        return cache[n]

    def ekf_batch(self, n: int):
        """``ekf_step`` folded over ``n`` samples (one call per control period)."""
        cache = self.__dict__.setdefault("_batches", {})
        if n not in cache:
            cache[n] = _Fast(self.ekf_step.mapaccum(f"ekf_batch_{n}", n, [0, 1], [0, 1]))
        return cache[n]

    def select(self, names: Sequence[str]) -> np.ndarray:
        """Row indices of the named measurements in the stacked outputs."""
        key = tuple(names)
        cache = self.__dict__.setdefault("_select_cache", {})
        if key in cache:
            return cache[key]
        idx = []
        for n in names:
            if n not in self.rows:
                raise ValueError(f"no measurement {n!r}; known: {', '.join(self.rows)}")
            s = self.rows[n]
            idx.extend(range(s.start, s.stop))
        cache[key] = np.asarray(idx, dtype=int)
        return cache[key]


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
                           transition: str = "taylor", name: str = "est") -> EstimationModel:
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
    transition : {"taylor", "exact"}
        The error-state transition matrix of a step: ``"taylor"``, ``I + M + M^2 / 2`` with
        ``M = J dt`` and ``J`` the continuous error-state Jacobian at the step's start (the
        usual EKF discretisation; exact where ``J^3 = 0``, as on a double integrator; on the
        robot several times cheaper than the alternative); ``"exact"``, the derivative of the
        whole RK4 step with its sub-steps.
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
    if transition not in ("taylor", "exact"):
        raise ValueError(f"transition={transition!r} is not allowed; choose taylor or exact")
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
    if transition == "exact":
        err = minus(_rk4(f, xp, u, dt, substeps), xf)
        a = ca.substitute(ca.jacobian(err, dx), dx, zero)
    else:
        # d/dt minus(x, x_hat) along the flow is d/de minus(x + e f(x), x_hat + e f(x_hat)) at
        # e = 0; its Jacobian in dx at dx = 0 is the continuous error-state Jacobian.
        eps = ca.SX.sym("eps")
        moved = minus(xp + eps * f(xp, u), xs + eps * f(xs, u))
        rate = ca.substitute(ca.jacobian(moved, eps), eps, 0)
        m = ca.substitute(ca.jacobian(rate, dx), dx, zero) * dt
        # exp(M) to second order, I + M + M^2 / 2, with the sparse M: its error in the
        # covariance, O(dt^3) a step, is far below the process noise added.
        a = ca.DM.eye(ndx) + m + ca.mtimes(m, m) / 2
    lin = ca.Function(f"{name}_linearize", [xs, u, dt], [xf, ca.densify(a)], ["x", "u", "dt"],
                      ["xf", "A"])
    ys, hs, rows, std, start = [], [], {}, [], 0
    for m in measurements:
        y = m.h(xp) if m.h.n_in() == 1 else m.h(xp, u)
        ys.append(ca.substitute(y, dx, zero))
        hs.append(ca.substitute(ca.jacobian(y, dx), dx, zero))
        rows[m.name] = slice(start, start + y.shape[0])
        start += y.shape[0]
        std.append(m.std)
    obs = ca.Function(f"{name}_observe", [xs, u],
                      [ca.densify(ca.vertcat(*ys)), ca.densify(ca.vertcat(*hs))],
                      ["x", "u"], ["y", "H"])
    if compiled:
        lin = compile_function(lin, jacobian=False)
        obs = compile_function(obs, jacobian=False)
        ekf = _ekf_step_function(lin, obs, plus, nx, ndx, nu, f"{name}_ekf_step", True)
    else:
        ekf = _ekf_step_function(lin, obs, plus, nx, ndx, nu, f"{name}_ekf_step")
    return EstimationModel(nx=nx, ndx=ndx, nu=nu, linearize=lin, observe=obs, ekf_step=ekf,
                           plus=plus,
                           minus=minus, rows=rows, std=np.concatenate(std),
                           transition=transition)


def _ekf_step_function(lin, obs, plus, nx: int, ndx: int, nu: int, name: str,
                       compiled: bool = False) -> ca.Function:
    """Prediction and correction in one Function, for the filter's inner loop.

    A reading that is absent has ``mask = 0``: its row of ``H`` and its innovation are set to
    zero, which removes it exactly, so one Function serves every combination of sensors.
    Readings are taken one at a time (the noise is independent): the same update as the
    batch one, for a quarter of the operations of solving with S. ``compiled``: an MX graph
    that calls the compiled ``lin``, ``obs`` and one reading's update (compiled as one SX
    expression the whole step was 43 k instructions for the robot, 1 MB of C and 18 s of
    gcc); else one SX Function.
    """
    ny = obs.size1_out(0)
    kind = ca.MX if compiled else ca.SX
    x, u, dt = kind.sym("x", nx), kind.sym("u", nu), kind.sym("dt")
    P = kind.sym("P", ndx, ndx)
    y, mask, r = kind.sym("y", ny), kind.sym("mask", ny), kind.sym("r", ny)
    qc = kind.sym("qc", ndx, ndx)
    xf, a = lin(x, u, dt)
    pp = ca.mtimes([a, P, a.T]) + qc * dt
    yh, h = obs(xf, u)
    update = _reading_update(ndx)
    if compiled:
        update = compile_function(update, jacobian=False)
    dx = kind.zeros(ndx)
    pn, nis = pp, kind(0)
    for i in range(ny):
        pn, dx, nis = update(pn, dx, nis, h[i, :].T, mask[i], y[i] - yh[i], r[i])
    xn = plus(xf, dx)
    pn = 0.5 * (pn + pn.T)
    return ca.Function(name, [x, P, u, dt, y, mask, r, qc], [xn, ca.densify(pn), nis],
                       ["x", "P", "u", "dt", "y", "mask", "r", "qc"], ["xn", "Pn", "nis"])


def _reading_update(ndx: int) -> ca.Function:
    """One reading's correction: ``(P, dx, nis, h, mask, innovation, r) -> (P, dx, nis)``
    with ``h`` the reading's row of ``H`` (as a column) and ``r`` its noise variance."""
    pn, dx, nis = ca.SX.sym("P", ndx, ndx), ca.SX.sym("dx", ndx), ca.SX.sym("nis")
    h, mask, inno, r = ca.SX.sym("h", ndx), ca.SX.sym("mask"), ca.SX.sym("e"), ca.SX.sym("r")
    hi = mask * h.T
    ph = ca.mtimes(pn, hi.T)
    si = ca.mtimes(hi, ph) + r
    e = mask * inno - ca.mtimes(hi, dx)
    k = ph / si
    return ca.Function("ekf_reading_update", [pn, dx, nis, h, mask, inno, r],
                       [ca.densify(pn - ca.mtimes(k, ph.T)), dx + k * e, nis + e * e / si],
                       ["P", "dx", "nis", "h", "mask", "e", "r"], ["Pn", "dxn", "nisn"])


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
        self.nis = 0.0

    def predict(self, u, dt: float) -> None:
        """Advance the estimate by ``dt`` [s] with the control ``u`` held."""
        self.x, a = self.model.step(self.x, u, dt)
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
        yh, h = self.model.measure(self.x, u)
        h = h[idx]
        innov = yv - yh[idx]
        r = self._R[idx]
        ph = self.P @ h.T
        s = h @ ph
        s.flat[::s.shape[0] + 1] += r
        sol = np.linalg.solve(s, np.column_stack([ph.T, innov]))
        gain = sol[:, :-1].T
        self.x = self.model.add(self.x, gain @ innov)
        p = self.P - gain @ ph.T
        self.P = 0.5 * (p + p.T)
        return float(innov @ sol[:, -1])

    def run(self, us, dt: float, ys: Sequence[Mapping[str, np.ndarray]]) -> np.ndarray:
        """:meth:`step` over several samples of length ``dt`` in one call (the same
        arithmetic; less Python per sample)."""
        m = self.model
        n = len(ys)
        if n == 0:
            return self.x
        ny = m.std.size
        Y = np.zeros((ny, n))
        mask = np.zeros((ny, n))
        for k, y in enumerate(ys):
            for name, v in y.items():
                if name not in m.rows:
                    raise ValueError(f"no measurement {name!r}; known: {', '.join(m.rows)}")
                sl = m.rows[name]
                Y[sl, k] = v
                mask[sl, k] = 1.0
        U = np.asarray(us, dtype=float).reshape(n, -1).T
        x, P, nis = m.ekf_batch(n)(self.x, self.P, U, np.full((1, n), dt), Y, mask,
                                   np.repeat(self._R[:, None], n, 1), np.tile(self.Qc, (1, n)))
        # mapaccum returns every sample's state and covariance side by side: keep the last.
        self.x = x.reshape(m.nx, n)[:, -1].copy()
        self.P = P.reshape(m.ndx, m.ndx * n)[:, -m.ndx:].copy()
        self.nis = float(np.asarray(nis).ravel()[-1])
        return self.x

    def step(self, u, dt: float, y: Mapping[str, np.ndarray]) -> np.ndarray:
        """Predict over ``dt`` with ``u``, then correct with the readings at the end.

        The same as :meth:`predict` then :meth:`update`, in one compiled call.
        """
        m = self.model
        yv = np.zeros(m.std.size)
        mask = np.zeros(m.std.size)
        for name, v in y.items():
            if name not in m.rows:
                raise ValueError(f"no measurement {name!r}; known: {', '.join(m.rows)}")
            sl = m.rows[name]
            yv[sl] = v
            mask[sl] = 1.0
        x, P, nis = m._ekf_step(self.x, self.P, u, dt, yv, mask, self._R,  # type: ignore
                                self.Qc)
        self.x, self.P, self.nis = x, P.copy(), float(nis[0])
        return self.x


class MovingHorizonEstimator:
    """A moving-horizon estimator: a least-squares fit of the last ``window`` intervals.

    The decision variables are the states at the window's nodes (multiple shooting on the
    same step as the EKF); the cost is the arrival cost (the prior of the first node, from an
    EKF that follows the window's tail), the process noise on every interval weighted by
    ``(Q_c dt)^-1`` and the measurement residuals weighted by ``R^-1``. It is solved by a few
    Gauss-Newton iterations on the error state, warm-started from the previous window (the
    new node predicted by the step). The normal equations are block tridiagonal and solved by
    block elimination (a backward Riccati-like sweep), in time linear in the window.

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
        self._last_cov: np.ndarray | None = None
        self._wq_cache: dict = {}

    @property
    def x(self) -> np.ndarray:
        """The estimate at the newest node."""
        return self._xs[-1]

    def add(self, u, dt: float, y: Mapping[str, np.ndarray]) -> None:
        """Append one interval: control ``u`` over ``dt`` [s], then the readings ``y``."""
        u = np.asarray(u, dtype=float).ravel()
        xf, _ = self.model.step(self._xs[-1], u, dt)
        self._xs.append(xf)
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
        if n < 2:
            return self._xs[-1]
        lin, obs, minus, plus = m.mapped(n - 1)
        ny = m.std.size
        U = np.array(self._us).T
        dts = np.array(self._dts)[None, :]
        # Readings stacked with a mask (zero weight where a sensor took no sample).
        Y = np.zeros((n - 1, ny))
        W = np.zeros((n - 1, ny))
        for k, y in enumerate(self._ys):
            for name, v in y.items():
                sl = m.rows[name]
                Y[k, sl] = v
                W[k, sl] = self._w[sl]
        WQ = np.array([self._wq(dt) for dt in self._dts])
        for _ in range(self.iterations):
            X = np.array(self._xs)
            xf, a = lin(X[:-1].T, U, dts)
            A = a.reshape(D, n - 1, D).transpose(1, 0, 2)
            E = minus(X[1:].T, xf)[0].T.reshape(n - 1, D)
            yh, h = obs(X[1:].T, U)
            H = h.reshape(ny, n - 1, D).transpose(1, 0, 2)
            R = yh.reshape(ny, n - 1).T - Y
            WA = WQ @ A
            WH = H * W[:, :, None]
            prior = self._arrival
            w0 = np.linalg.inv(prior.P)
            r0 = m.diff(self._xs[0], prior.x)
            diag = np.zeros((n, D, D))
            grad = np.zeros((n, D))
            diag[0] += w0
            grad[0] += w0 @ r0
            diag[:-1] += A.transpose(0, 2, 1) @ WA
            diag[1:] += WQ + H.transpose(0, 2, 1) @ WH
            upper = -WA.transpose(0, 2, 1)
            grad[:-1] -= np.einsum("kji,kj->ki", WA, E)
            grad[1:] += np.einsum("kij,kj->ki", WQ, E) + np.einsum("kyi,ky->ki", WH, R)
            cost = r0 @ w0 @ r0 + np.einsum("ki,kij,kj->", E, WQ, E) + np.sum(W * R * R)
            step, self._last_cov = _solve_block_tridiagonal(list(diag), list(upper),
                                                            list(-grad))
            new = plus(X.T, np.array(step).T)[0]
            new = new.reshape(m.nx, n) if new.ndim == 2 else new.reshape(n, m.nx).T
            self._xs = [new[:, k].copy() for k in range(n)]
            self.cost = 0.5 * float(cost)
        return self._xs[-1]

    def _wq(self, dt: float) -> np.ndarray:
        key = round(dt, 12)
        if key not in self._wq_cache:
            self._wq_cache[key] = np.linalg.inv(self.Qc * dt)
        return self._wq_cache[key]

    def step(self, u, dt: float, y: Mapping[str, np.ndarray]) -> np.ndarray:
        """:meth:`add` then :meth:`solve`."""
        self.add(u, dt, y)
        return self.solve()

    def covariance(self) -> np.ndarray:
        """Covariance of the newest node's error: its block of the inverse Gauss-Newton
        Hessian of the last iteration (``P0`` before the first :meth:`solve`)."""
        if self._last_cov is None:
            return self._arrival.P.copy()
        return self._last_cov.copy()


def _solve_block_tridiagonal(diag, upper, rhs):
    """Solve a symmetric positive definite block-tridiagonal system by block elimination.

    Returns the solution blocks and the inverse of the last Schur complement, which is the
    last diagonal block of the matrix's inverse (the newest node's covariance).
    """
    n = len(diag)
    schur, g = [diag[0]], [rhs[0]]
    for k in range(n - 1):
        lk = np.linalg.solve(schur[k], upper[k]).T  # B_k^T S_k^-1
        schur.append(diag[k + 1] - lk @ upper[k])
        g.append(rhs[k + 1] - lk @ g[k])
    x = [None] * n
    x[-1] = np.linalg.solve(schur[-1], g[-1])
    for k in range(n - 2, -1, -1):
        x[k] = np.linalg.solve(schur[k], g[k] - upper[k] @ x[k + 1])
    cov = np.linalg.inv(schur[-1])
    return x, 0.5 * (cov + cov.T)


def nees(error: np.ndarray, covariance: np.ndarray) -> float:
    """Normalised estimation error squared ``e^T P^-1 e`` (chi-squared, ``len(e)`` dof)."""
    e = np.asarray(error, dtype=float).ravel()
    return float(e @ np.linalg.solve(covariance, e))

