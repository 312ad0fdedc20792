"""Simulation of the robot with a CasADi integrator (cvodes by default)."""

from __future__ import annotations

import csv
import json
import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import casadi as ca
import numpy as np

from .model import SphereRobot

__all__ = ["SimulationResult", "Simulator", "simulate"]

log = logging.getLogger(__name__)

TorqueInput = np.ndarray | Callable[[float], np.ndarray] | Literal["hold"] | float


@dataclass(frozen=True, kw_only=True)
class SimulationResult:
    """A simulated trajectory, time-major.

    Attributes
    ----------
    t : (T,) times [s].
    x : (T, nx) states; ``state_names`` names the columns.
    tau : (T, 4) the torques applied from each sample to the next [N m] (the last row repeats).
    energy : (T,) total energy ``K + U`` [J].
    rolling_residual : (T, 2) residuals of eqs. (24)-(25) [m/s].
    position : (T, 2) the centre's (x, y) [m].
    stop_reason : why the run ended before the last requested time, or ``None``.
    """

    t: np.ndarray
    x: np.ndarray
    tau: np.ndarray
    energy: np.ndarray
    rolling_residual: np.ndarray
    position: np.ndarray
    state_names: tuple[str, ...]
    control_names: tuple[str, ...]
    orientation: str
    params: dict = field(default_factory=dict)
    stop_reason: str | None = None

    @property
    def energy_drift(self) -> float:
        """Largest ``|E(t) - E(0)|`` relative to ``max(|E(0)|, (M + 4 m) g R)``.

        The floor ``(M + 4 m) g R`` (the robot's weight times its radius) keeps the figure
        meaningful where the energy happens to be near zero, as at rest with balanced masses.
        """
        p = self.params
        floor = (p.get("shell_mass", 0) + 4 * p.get("moving_mass", 0)) * p.get("gravity", 0) * (
            p.get("radius", 0))
        scale = max(abs(self.energy[0]), floor) or 1.0
        return float(np.max(np.abs(self.energy - self.energy[0])) / scale)

    @property
    def max_rolling_residual(self) -> float:
        """Largest ``|residual|`` of eqs. (24)-(25) along the run [m/s]."""
        return float(np.max(np.abs(self.rolling_residual)))

    def column(self, name: str) -> np.ndarray:
        """The state called ``name`` along the run."""
        if name not in self.state_names:
            raise ValueError(f"no state {name!r}; states are {', '.join(self.state_names)}")
        return self.x[:, self.state_names.index(name)]

    def save(self, path: str | Path) -> Path:
        """Write to ``.npz`` (all fields) or ``.csv`` (one row per sample) by the suffix."""
        path = Path(path)
        if path.suffix == ".npz":
            np.savez(
                path, t=self.t, x=self.x, tau=self.tau, energy=self.energy,
                rolling_residual=self.rolling_residual, position=self.position,
                state_names=np.array(self.state_names), control_names=np.array(self.control_names),
                orientation=self.orientation, params=json.dumps(self.params),
                stop_reason=json.dumps(self.stop_reason),
            )
        elif path.suffix == ".csv":
            with path.open("w", newline="") as fh:
                w = csv.writer(fh)
                w.writerow(["t", *self.state_names, *self.control_names, "energy",
                            "residual_x", "residual_y"])
                for k in range(self.t.size):
                    w.writerow([repr(float(v)) for v in (
                        self.t[k], *self.x[k], *self.tau[k], self.energy[k],
                        *self.rolling_residual[k])])
        else:
            raise ValueError(f"cannot save to {path.name!r}: suffix must be .npz or .csv")
        return path

    @classmethod
    def load(cls, path: str | Path) -> SimulationResult:
        """Read a result written by :meth:`save` to ``.npz``."""
        with np.load(Path(path), allow_pickle=False) as z:
            return cls(
                t=z["t"], x=z["x"], tau=z["tau"], energy=z["energy"],
                rolling_residual=z["rolling_residual"], position=z["position"],
                state_names=tuple(str(s) for s in z["state_names"]),
                control_names=tuple(str(s) for s in z["control_names"]),
                orientation=str(z["orientation"]), params=json.loads(str(z["params"])),
                stop_reason=json.loads(str(z["stop_reason"])),
            )


class Simulator:
    """A CasADi integrator for one robot, built once and reused over many intervals.

    The integrator runs on ``[0, 1]`` with time scaled by the interval's length, so one
    integrator serves any grid; the torques are held over each interval.

    Parameters
    ----------
    robot : SphereRobot
    integrator : str
        A CasADi integrator plugin (``"cvodes"``, ``"idas"``, ``"rk"``, ...).
    rtol, atol : float
        Relative and absolute tolerances (variable-step plugins).
    hold : bool
        The motors hold every mass still (torques from :attr:`SphereRobot.holding_torque`).
    """

    def __init__(self, robot: SphereRobot, *, integrator: str = "cvodes", rtol: float = 1e-10,
                 atol: float = 1e-10, hold: bool = False) -> None:
        for name, tol in (("rtol", rtol), ("atol", atol)):
            if not (np.isfinite(tol) and 0 < tol < 1):
                raise ValueError(f"{name}={tol!r} must be in (0, 1)")
        if integrator not in ("cvodes", "idas", "rk", "collocation"):
            raise ValueError(f"integrator={integrator!r}; allowed: cvodes, idas, rk, collocation")
        self.robot = robot
        self.hold = hold
        x = ca.SX.sym("x", robot.nx)
        tau = ca.SX.sym("tau", robot.nu)
        dt = ca.SX.sym("dt")
        applied = robot.holding_torque(x) if hold else tau
        ode = dt * robot.f(x, applied)
        opts: dict = {}
        if integrator in ("cvodes", "idas"):
            opts = {"reltol": rtol, "abstol": atol, "max_num_steps": 1_000_000}
        self._integrator = ca.integrator("sim", integrator,
                                         {"x": x, "p": ca.vertcat(tau, dt), "ode": ode},
                                         0.0, 1.0, opts)
        self._plugin, self._opts = integrator, opts
        self._dae = {"x": x, "p": tau, "ode": robot.f(x, applied)}

    def trajectory(self, x0: np.ndarray, tau: np.ndarray, t: np.ndarray) -> np.ndarray:
        """States on the grid ``t`` (rows) with ``tau`` held throughout, in one integration.

        Without torque jumps the integrator never restarts, which keeps its error to what its
        tolerances allow (a restart at every sample costs about a factor 10 in energy drift).
        """
        integ = ca.integrator("sim_grid", self._plugin, self._dae, float(t[0]), t[1:] if
                              t.size > 1 else t, self._opts)
        xf = np.asarray(integ(x0=x0, p=np.asarray(tau, float).ravel())["xf"], dtype=float)
        return np.vstack([x0, xf.T])

    def step(self, x0: np.ndarray, tau: np.ndarray, dt: float) -> np.ndarray:
        """The state ``dt`` seconds after ``x0`` with ``tau`` held [N m]."""
        out = self._integrator(x0=x0, p=np.concatenate([np.asarray(tau, float).ravel(), [dt]]))
        return np.asarray(out["xf"], dtype=float).ravel()

    def applied_torque(self, x: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """The torque the motors apply at ``x``: ``tau``, or the holding torque."""
        if self.hold:
            return np.asarray(self.robot.holding_torque(x), dtype=float).ravel()
        return np.asarray(tau, dtype=float).ravel()


def _torque_schedule(tau: TorqueInput, t: np.ndarray, nu: int) -> Callable[[int], np.ndarray]:
    if callable(tau):
        def at(k: int) -> np.ndarray:
            v = np.asarray(tau(float(t[k])), dtype=float).ravel()
            if v.size != nu or not np.all(np.isfinite(v)):
                raise ValueError(f"tau(t={t[k]}) returned {v.tolist()}; needs {nu} finite values")
            return v
        return at
    arr = np.asarray(tau, dtype=float)
    if arr.ndim == 0:
        arr = np.full(nu, float(arr))
    if arr.ndim == 1:
        if arr.size != nu:
            raise ValueError(f"tau has {arr.size} values; needs {nu} (one per motor)")
        arr = np.tile(arr, (t.size, 1))
    if arr.ndim != 2 or arr.shape[1] != nu or arr.shape[0] not in (t.size, t.size - 1):
        raise ValueError(f"tau of shape {arr.shape} does not fit the grid: needs ({t.size}, {nu}) "
                         f"or ({t.size - 1}, {nu})")
    if not np.all(np.isfinite(arr)):
        raise ValueError("tau must be finite")
    return lambda k: arr[min(k, arr.shape[0] - 1)]


def _check_grid(t) -> np.ndarray:
    t = np.asarray(t, dtype=float).ravel()
    if t.size < 2:
        raise ValueError(f"the time grid needs at least 2 points, got {t.size}")
    if not np.all(np.isfinite(t)):
        raise ValueError("the time grid must be finite")
    if np.any(np.diff(t) <= 0):
        raise ValueError("the time grid must be strictly increasing")
    return t


def _rail_violation(robot: SphereRobot, x: np.ndarray) -> tuple[int, str] | None:
    p = robot.params
    tol = 1e-9 * p.radius
    for i, idx in enumerate(robot.rail_indices):
        if x[idx] > p.rail_max + tol:
            return i, "rail_max"
        if x[idx] < p.rail_min - tol:
            return i, "rail_min"
    return None


def simulate(
    robot: SphereRobot,
    x0,
    tau: TorqueInput,
    t,
    *,
    integrator: str = "cvodes",
    rtol: float = 1e-10,
    atol: float = 1e-10,
    simulator: Simulator | None = None,
) -> SimulationResult:
    """Simulate the robot from ``x0`` over the grid ``t``.

    Parameters
    ----------
    robot : SphereRobot
    x0 : array_like (nx)
        Initial state (see :meth:`SphereRobot.state_from_euler`); the rolling constraint holds
        by the form of the state. A quaternion off unit norm is normalised.
    tau : array_like or callable or "hold"
        Motor torques [N m]: four constants; an array ``(len(t), 4)`` or ``(len(t) - 1, 4)``
        held from each sample to the next; a callable ``tau(t) -> (4,)`` sampled at the grid
        and held; or ``"hold"``, the torques that keep every mass still (PHYSICS.md item 5b).
    t : array_like
        Output grid [s], strictly increasing.
    integrator, rtol, atol :
        CasADi integrator plugin and tolerances.
    simulator : Simulator, optional
        A prebuilt simulator (to reuse its integrator over many calls).

    Returns
    -------
    SimulationResult
        When a mass reaches an end of its rail the run stops at that instant (found by
        bisection to 1e-9 of the interval), ``stop_reason`` says which mass and end, and a
        warning is logged: a mass never runs outside the shell.
    """
    t = _check_grid(t)
    x0 = np.asarray(x0, dtype=float).ravel()
    if x0.size != robot.nx or not np.all(np.isfinite(x0)):
        raise ValueError(f"x0 must hold {robot.nx} finite values, got {x0.tolist()}")
    if robot.orientation == "quaternion":
        n = np.linalg.norm(x0[0:4])
        if n < 1e-12:
            raise ValueError("x0 has a zero quaternion")
        if abs(n - 1) > 1e-6:
            log.warning("x0's quaternion has norm %.6g; normalised", n)
        x0 = x0.copy()
        x0[0:4] /= n
    bad = _rail_violation(robot, x0)
    if bad is not None:
        i, end = bad
        raise ValueError(f"x0 puts d{i + 1}={x0[robot.rail_indices[i]]!r} outside the rail range "
                         f"[{robot.params.rail_min}, {robot.params.rail_max}] m")
    hold = isinstance(tau, str)
    if hold and tau != "hold":
        raise ValueError(f"tau={tau!r}: a string must be 'hold'")
    sim = simulator or Simulator(robot, integrator=integrator, rtol=rtol, atol=atol, hold=hold)
    schedule = (lambda k: np.zeros(robot.nu)) if hold else _torque_schedule(tau, t, robot.nu)

    xs, taus, ts = [x0], [], [t[0]]
    stop_reason = None
    constant = hold or (not callable(tau) and np.asarray(tau, dtype=float).ndim <= 1)
    if constant:
        # One integration over the whole grid; the stepping loop below only replays the
        # interval where a mass first leaves its rail, if one does.
        X = sim.trajectory(x0, schedule(0), t)
        first = next((k for k in range(1, t.size) if not np.all(np.isfinite(X[k]))
                      or _rail_violation(robot, X[k]) is not None), t.size)
        xs = list(X[:first])
        ts = list(t[:first])
        taus = [sim.applied_torque(xk, schedule(0)) for xk in xs[:-1]]
    for k in range(len(xs) - 1, t.size - 1):
        u = schedule(k)
        taus.append(sim.applied_torque(xs[-1], u))
        dt = t[k + 1] - t[k]
        x_next = sim.step(xs[-1], u, dt)
        if not np.all(np.isfinite(x_next)):
            stop_reason = f"integration failed (non-finite state) at t={t[k]:.6g} s"
            break
        bad = _rail_violation(robot, x_next)
        if bad is not None:
            lo, hi = 0.0, dt
            for _ in range(60):
                mid = 0.5 * (lo + hi)
                if _rail_violation(robot, sim.step(xs[-1], u, mid)) is None:
                    lo = mid
                else:
                    hi = mid
                if hi - lo < 1e-9 * dt:
                    break
            i, end = bad
            xs.append(sim.step(xs[-1], u, lo))
            ts.append(t[k] + lo)
            stop_reason = (f"mass {i + 1} reached {end} "
                           f"({getattr(robot.params, end)} m) at t={t[k] + lo:.6g} s")
            break
        xs.append(x_next)
        ts.append(t[k + 1])
    if stop_reason:
        log.warning("simulation stopped: %s", stop_reason)
    taus.append(taus[-1] if taus else sim.applied_torque(xs[-1], schedule(0)))
    X = np.array(xs)
    return SimulationResult(
        t=np.array(ts), x=X, tau=np.array(taus),
        energy=_map(robot.energy, X).ravel(),
        rolling_residual=_map(robot.rolling_residual, X).reshape(-1, 2),
        position=X[:, [robot.index("x"), robot.index("y")]],
        state_names=robot.state_names, control_names=robot.control_names,
        orientation=robot.orientation, params=robot.params.to_dict(), stop_reason=stop_reason,
    )


def _map(fn: ca.Function, X: np.ndarray) -> np.ndarray:
    """Evaluate a Function of the state at every row of ``X``."""
    return np.asarray(fn.map(X.shape[0])(X.T), dtype=float).T

