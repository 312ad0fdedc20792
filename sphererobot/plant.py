"""A simulated robot to control: cvodes at tight tolerance, end stops on the rails, pushes.

The plant is what a controller is tested against, so it is never the controller's predictor:
it integrates the full model with a variable-step integrator, with its own parameters.

End stops: a mass that reaches an end of its rail stops there. The impact is inelastic in the
rail's direction only: the stop's impulse acts between the mass and the shell, so it reaches the
whole robot. With the generalised speeds ``nu = (w, d_dot)`` and the mass matrix ``M(x)`` of
the independent-velocity (Kane) equations, the impact is ``M nu+ = M nu- + E lambda`` with
``E^T nu+ = 0`` for the rails ``E`` on their stops: the generalised momentum of every other
speed is kept, which is the angular momentum about the contact point (the floor's impulses act
at the contact and rolling is kept), and the kinetic energy lost is
``1/2 (E^T nu-)^T (E^T M^-1 E)^-1 (E^T nu-) >= 0``. ``M`` is the Hessian of the kinetic energy
in ``nu`` (the potential does not depend on the velocities). While a mass rests on its stop,
the stop's reaction holds it (``d_ddot_i = 0``), and it leaves the stop as soon as the commanded
cable force would pull it away from the stop. The masses are coupled through the shell, so
which of those at their ends stay held (by impulses, then by forces) is a small
complementarity problem, solved over the subsets; impacts slower than ``REST_SPEED`` are
resting contact, which ends the Zeno sequences of coupled masses knocking each other off. An
impact whose impulse points up (a fast mass at an upper stop) would lift the shell off the
floor, which this model cannot do: it is counted in ``lift_offs`` and logged.
``end_stop="rail"`` is the older model that
only zeroes the rail speed (the impulse on the shell neglected), kept for comparison: it makes
every push that reaches a stop look worse than it is.
"""

from __future__ import annotations

import itertools
import logging
from dataclasses import dataclass, field
from typing import Literal

import casadi as ca
import numpy as np

from .model import SphereRobot

__all__ = ["EndStop", "Plant"]

log = logging.getLogger(__name__)

EndStop = Literal["momentum", "rail"]
_END_STOPS = ("momentum", "rail")

#: Rail speed into a stop below which an impact is resting contact [m/s].
REST_SPEED = 1e-6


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
    end_stop : {"momentum", "rail"}
        The impact at a rail end: ``"momentum"`` (the stop's impulse acts on the whole robot;
        the module's docstring) or ``"rail"`` (only the rail speed is zeroed; the older,
        pessimistic model).

    Attributes
    ----------
    impacts : int
        End-stop impacts since the last :meth:`reset`.
    energy_lost : float
        Kinetic energy lost in those impacts [J].
    lift_offs : int
        Impacts whose impulse would lift the shell off the floor (a mass hitting an upper
        stop fast): the floor would have to pull, which this model, with the centre at a
        fixed height, does (a MuJoCo shell hops instead). Logged as warnings.
    """

    robot: SphereRobot
    tol: float = 1e-10
    max_substep: float = 0.01
    end_stop: EndStop = "momentum"
    impacts: int = 0
    energy_lost: float = 0.0
    lift_offs: int = 0
    _integrators: dict = field(default_factory=dict, repr=False)
    _torques: dict = field(default_factory=dict, repr=False)
    _stopped: np.ndarray = field(default=None, repr=False)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        if not (np.isfinite(self.tol) and 0 < self.tol < 1):
            raise ValueError(f"tol={self.tol!r} must be in (0, 1)")
        if not (np.isfinite(self.max_substep) and self.max_substep > 0):
            raise ValueError(f"max_substep={self.max_substep!r} must be > 0")
        if self.end_stop not in _END_STOPS:
            raise ValueError(f"end_stop={self.end_stop!r} is not known; allowed: "
                             f"{', '.join(_END_STOPS)}")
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
        # The seven generalised speeds are the state's last seven entries in both forms.
        nu = x[robot.nx - 7:]
        mass_matrix, _ = ca.hessian(robot.energy(x), nu)
        self._mass_matrix = ca.Function("mass_matrix", [x], [mass_matrix], ["x"], ["M"])
        # The floor's impulse in an impact is the change of the robot's vertical momentum
        # (the centre stays at its height): it must push, or the shell would leave the floor.
        rates = robot.f(x, ca.DM.zeros(4))  # the coordinates' rates do not need the forces
        heights = robot.mass_positions(x)[2, :]
        p_z = robot.params.moving_mass * ca.sum2(ca.jtimes(heights, x, rates))
        self._vertical_momentum = ca.Function("vertical_momentum", [x], [p_z])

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

    def _torque(self, held: tuple[int, ...]) -> ca.Function:
        if held not in self._torques:
            x, tau, force, _ = self._sym
            self._torques[held] = ca.Function("held_torque", [x, tau, force],
                                              [self._held_torque(held)])
        return self._torques[held]

    def _integrator(self, held: tuple[int, ...]):
        if held not in self._integrators:
            x, tau, force, _ = self._sym
            dt = ca.SX.sym("dt")
            ode = dt * self._pushed(x, self._held_torque(held), force)
            self._integrators[held] = ca.integrator(
                f"plant_{''.join(map(str, held)) or 'free'}", "cvodes",
                {"x": x, "p": ca.vertcat(tau, force, dt), "ode": ode}, 0.0, 1.0,
                {"reltol": self.tol, "abstol": self.tol, "max_num_steps": 200000})
        return self._integrators[held]

    def applied_torque(self, x: np.ndarray, tau: np.ndarray, force=(0.0, 0.0)) -> np.ndarray:
        """The cable torques plus the stops' reactions (as torques) on the held masses."""
        held = tuple(int(i) for i in np.flatnonzero(self._stopped))
        return np.asarray(self._torque(held)(x, tau, force), dtype=float).ravel()

    def _update_release(self, x: np.ndarray, tau: np.ndarray, force) -> None:
        """Keep on its stop each mass the contact conditions hold there; release the others.

        A held mass needs a reaction that pushes (inwards at ``rail_max``); a released one
        must not accelerate into its stop. The masses are coupled through the shell, so the
        subsets of those on their stops are tried from the largest down (at most 16): the
        first consistent one is the solution of this small complementarity problem.
        """
        on = [int(i) for i in np.flatnonzero(self._stopped)]
        if not on:
            return
        side = self._stopped
        tol_r = 1e-12 * max(1.0, float(np.abs(tau).max()))
        for size in range(len(on), -1, -1):
            for keep in itertools.combinations(on, size):
                tau_eff = np.asarray(self._torque(keep)(x, tau, force), dtype=float).ravel()
                if any(side[i] * (tau_eff[i] - tau[i]) > tol_r for i in keep):
                    continue
                acc = np.asarray(self._accel(x, tau_eff, force), dtype=float).ravel()
                free = [i for i in on if i not in keep]
                if any(side[i] * acc[i] > 1e-12 * max(1.0, float(np.abs(acc).max()))
                       for i in free):
                    continue
                self._stopped[free] = 0
                return
        log.warning("no consistent set of held masses at the stops; keeping them held")

    # -- end stops ---------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget which masses rest on their stops; zero the impact count."""
        self._stopped[:] = 0
        self.impacts = 0
        self.energy_lost = 0.0
        self.lift_offs = 0

    def mass_matrix(self, x: np.ndarray) -> np.ndarray:
        """``M(x)`` (7 x 7) of the generalised speeds ``(w, d_dot)`` (the state's last seven)."""
        return np.asarray(self._mass_matrix(x), dtype=float)

    def impact(self, x: np.ndarray, stops) -> np.ndarray:
        """The state just after the masses on ``stops`` hit (or rest on) their end stops.

        Parameters
        ----------
        x : the state at the impact; the masses on their stops are placed at the rail ends.
        stops : 4 ints
            ``+1`` for a mass at ``rail_max``, ``-1`` at ``rail_min``, ``0`` for a free one.

        Returns
        -------
        The state with the stopped masses' rail speeds zero and, with ``end_stop="momentum"``,
        the other speeds from ``M nu+ = M nu- + E lambda``. A mass resting on its stop that
        the impulse would have to pull on leaves the stop instead.
        """
        stops = np.asarray(stops)
        if stops.shape != (4,) or not np.all(np.isin(stops, (-1, 0, 1))):
            raise ValueError(f"stops={stops.tolist()} must be 4 values of -1, 0 or +1")
        return self._impact(np.asarray(x, dtype=float), stops.astype(int))[0]

    def _impact(self, x: np.ndarray, stops: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x, stops = x.copy(), stops.copy()
        p = self.robot.params
        for i in np.flatnonzero(stops):
            x[self.robot.rail_indices[i]] = p.rail_max if stops[i] > 0 else p.rail_min
        if self.end_stop == "rail":
            x[[self.robot.rail_rate_indices[i] for i in np.flatnonzero(stops)]] = 0.0
            return x, stops
        n0 = self.robot.nx - 7
        nu = x[n0:]
        mass = self.mass_matrix(x)
        on = [int(i) for i in np.flatnonzero(stops)]
        tol_v = 1e-12 * max(1.0, float(np.abs(nu).max()))
        # The impulse problem is complementary too: a mass stays on its stop only if the stop
        # pushes it; one that leaves must not move into the stop. Largest subsets first. Masses
        # coupled through the shell can knock each other off their stops in a sequence of ever
        # slower impacts (a Zeno sequence); below REST_SPEED it ends in resting contact, all
        # held, and the contact conditions on the accelerations decide which leave.
        resting = max(stops[i] * nu[3 + i] for i in on) < REST_SPEED if on else False
        for size in range(len(on), -1, -1):
            for keep in itertools.combinations(on, size):
                cols = 3 + np.array(keep, dtype=int)
                nu_plus = nu.copy()
                if keep:
                    minv_e = np.linalg.solve(mass, np.eye(7)[:, cols])
                    lam = np.linalg.solve(minv_e[cols, :], -nu[cols])
                    pulls = stops[list(keep)] * lam > 1e-12 * max(1.0, np.abs(lam).max())
                    if np.any(pulls) and not resting:
                        continue
                    nu_plus += minv_e @ lam
                    nu_plus[cols] = 0.0
                free = [i for i in on if i not in keep]
                if any(stops[i] * nu_plus[3 + i] > tol_v for i in free):
                    continue
                stops[free] = 0
                x[n0:] = nu_plus
                return x, stops
        raise RuntimeError("no consistent end-stop impulse; the mass matrix is singular")

    # -- stepping ----------------------------------------------------------------------------
    def step(self, x: np.ndarray, tau, dt: float, force=(0.0, 0.0)) -> np.ndarray:
        """The state ``dt`` seconds on, with ``tau`` held [N m] and ``force`` on the centre [N]."""
        x = np.asarray(x, dtype=float).copy()
        tau = np.asarray(tau, dtype=float).ravel()
        force = np.asarray(force, dtype=float).ravel()
        n = max(1, int(np.ceil(dt / self.max_substep - 1e-9)))
        h = dt / n
        for _ in range(n):
            remaining = h
            for _attempt in range(8):
                self._update_release(x, tau, force)
                held = tuple(int(i) for i in np.flatnonzero(self._stopped))
                integ = self._integrator(held)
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
                stops = self._stopped.copy()
                for i, end in self._ends(x):
                    stops[i] = end
                    speed = end * x[self.robot.rail_rate_indices[i]]
                    if speed >= REST_SPEED:  # not the tail of a Zeno sequence
                        self.impacts += 1
                        log.info("mass %d hit its stop at %s at %.3g m/s", i + 1,
                                 "rail_max" if end > 0 else "rail_min", speed)
                energy, p_z = float(self.robot.energy(x)), float(self._vertical_momentum(x))
                x, self._stopped[:] = self._impact(x, stops)
                self.energy_lost += energy - float(self.robot.energy(x))
                floor_impulse = float(self._vertical_momentum(x)) - p_z
                if floor_impulse < -1e-9:
                    self.lift_offs += 1
                    log.warning("an end-stop impact would lift the shell off the floor (the "
                                "floor would pull with %.3g N s); the model keeps it down",
                                -floor_impulse)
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

