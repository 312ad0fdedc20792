"""A simulated robot to control: cvodes at tight tolerance, end stops on the rails, pushes.

The plant is what a controller is tested against, so it is never the controller's predictor:
it integrates the full model with a variable-step integrator, with its own parameters.

End stops: a mass that reaches an end of its rail stops there (a perfectly inelastic impact:
its rail speed becomes zero; the impulse on the shell is neglected). While it rests on the
stop, the stop's reaction holds it (``d_ddot_i = 0``), and it leaves the stop as soon as the
commanded cable force would pull it away from the stop.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .model import SphereRobot

__all__ = ["Plant"]

log = logging.getLogger(__name__)


@dataclass(eq=False)
class Plant:
    """The robot as a plant: ``step(x, tau, dt, force)`` advances it by ``dt``.

    Parameters
    ----------
    robot : SphereRobot
        The plant's model (with the plant's own parameters).
    tol : float
        cvodes relative and absolute tolerance.
    max_substep : float
        Longest integration interval between end-stop checks [s].
    """

    robot: SphereRobot
    tol: float = 1e-10
    max_substep: float = 0.01
    impacts: int = 0
    _integrators: dict = field(default_factory=dict, repr=False)
    _stopped: np.ndarray = field(default=None, repr=False)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        if not (np.isfinite(self.tol) and 0 < self.tol < 1):
            raise ValueError(f"tol={self.tol!r} must be in (0, 1)")
        if not (np.isfinite(self.max_substep) and self.max_substep > 0):
            raise ValueError(f"max_substep={self.max_substep!r} must be > 0")
        self._stopped = np.zeros(4, dtype=int)  # -1 at rail_min, +1 at rail_max, 0 free
        robot = self.robot
        x = ca.SX.sym("x", robot.nx)
        tau = ca.SX.sym("tau", 4)
        force = ca.SX.sym("force", 2)
        self._pushed = robot.pushed()
        xdot = self._pushed(x, tau, force)
        d_ddot = xdot[robot.rail_rate_indices]
        self._accel = ca.Function("rail_accel", [x, tau, force], [d_ddot])
        self._sym = (x, tau, force, d_ddot)

    # -- dynamics with some masses held by their stops ----------------------------------------
    def _held_torque(self, held: tuple[int, ...]):
        """Torque expression with the held masses' torques set so their d_ddot is zero."""
        x, tau, force, d_ddot = self._sym
        if not held:
            return tau
        # d_ddot is affine in tau: d_ddot = a + B tau.
        B = ca.jacobian(d_ddot, tau)
        a = ca.substitute(d_ddot, tau, ca.DM.zeros(4))
        free = [i for i in range(4) if i not in held]
        h = list(held)
        rhs = -(a[h] + (ca.mtimes(B[h, free], tau[free]) if free else 0))
        tau_h = ca.solve(B[h, h], rhs)
        out = [tau[i] for i in range(4)]
        for j, i in enumerate(h):
            out[i] = tau_h[j]
        return ca.vertcat(*out)

    def _integrator(self, held: tuple[int, ...]):
        if held not in self._integrators:
            x, tau, force, _ = self._sym
            dt = ca.SX.sym("dt")
            tau_eff = self._held_torque(held)
            ode = dt * self._pushed(x, tau_eff, force)
            integ = ca.integrator(
                f"plant_{''.join(map(str, held)) or 'free'}", "cvodes",
                {"x": x, "p": ca.vertcat(tau, force, dt), "ode": ode}, 0.0, 1.0,
                {"reltol": self.tol, "abstol": self.tol, "max_num_steps": 200000})
            torque = ca.Function("held_torque", [x, tau, force], [tau_eff])
            self._integrators[held] = (integ, torque)
        return self._integrators[held]

    def applied_torque(self, x: np.ndarray, tau: np.ndarray, force=(0.0, 0.0)) -> np.ndarray:
        """The cable torques plus the stops' reactions (as torques) on the held masses."""
        held = tuple(int(i) for i in np.flatnonzero(self._stopped))
        return np.asarray(self._integrator(held)[1](x, tau, force), dtype=float).ravel()

    def _update_release(self, x: np.ndarray, tau: np.ndarray, force) -> None:
        """Release a held mass when its commanded force pulls it off the stop."""
        for _ in range(4):
            held = tuple(int(i) for i in np.flatnonzero(self._stopped))
            if not held:
                return
            tau_eff = self.applied_torque(x, tau, force)
            changed = False
            for i in held:
                # The stop pushes inward at rail_max (tau_eff <= tau), outward at rail_min.
                reaction = tau_eff[i] - tau[i]
                if self._stopped[i] * reaction > 0:
                    self._stopped[i] = 0
                    changed = True
            if not changed:
                return

    # -- stepping ----------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget which masses rest on their stops."""
        self._stopped[:] = 0
        self.impacts = 0

    def step(self, x: np.ndarray, tau, dt: float, force=(0.0, 0.0)) -> np.ndarray:
        """The state ``dt`` seconds on, with ``tau`` held [N m] and ``force`` on the centre [N]."""
        x = np.asarray(x, dtype=float).copy()
        tau = np.asarray(tau, dtype=float).ravel()
        force = np.asarray(force, dtype=float).ravel()
        p = self.robot.params
        n = max(1, int(np.ceil(dt / self.max_substep - 1e-9)))
        h = dt / n
        for _ in range(n):
            remaining = h
            for _attempt in range(8):
                self._update_release(x, tau, force)
                held = tuple(int(i) for i in np.flatnonzero(self._stopped))
                integ, _ = self._integrator(held)
                arg = np.concatenate([tau, force, [remaining]])
                x_new = np.asarray(integ(x0=x, p=arg)["xf"], dtype=float).ravel()
                hit = self._crossing(x_new)
                if hit is None:
                    x = x_new
                    break
                # Find the impact instant by bisection, stop the mass there, go on.
                lo, hi = 0.0, remaining
                for _ in range(40):
                    mid = 0.5 * (lo + hi)
                    arg[-1] = mid
                    xm = np.asarray(integ(x0=x, p=arg)["xf"], dtype=float).ravel()
                    if self._crossing(xm) is None:
                        lo = mid
                    else:
                        hi = mid
                arg[-1] = hi
                x = np.asarray(integ(x0=x, p=arg)["xf"], dtype=float).ravel()
                for i, end in self._ends(x):
                    idx = self.robot.rail_indices[i]
                    x[idx] = p.rail_max if end > 0 else p.rail_min
                    x[self.robot.rail_rate_indices[i]] = 0.0
                    self._stopped[i] = end
                    self.impacts += 1
                    log.info("mass %d hit its stop at %s", i + 1,
                             "rail_max" if end > 0 else "rail_min")
                remaining -= hi
                if remaining <= 1e-12:
                    break
        if self.robot.orientation == "quaternion":
            x[0:4] /= np.linalg.norm(x[0:4])
        return x

    def _ends(self, x: np.ndarray):
        p = self.robot.params
        for i, idx in enumerate(self.robot.rail_indices):
            if self._stopped[i]:
                continue
            if x[idx] >= p.rail_max - 1e-12:
                yield i, 1
            elif x[idx] <= p.rail_min + 1e-12:
                yield i, -1

    def _crossing(self, x: np.ndarray):
        p = self.robot.params
        for i, idx in enumerate(self.robot.rail_indices):
            if self._stopped[i]:
                continue
            if x[idx] > p.rail_max or x[idx] < p.rail_min:
                return i
        return None

