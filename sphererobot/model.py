"""The robot model: its equations of motion as named CasADi Functions."""

from __future__ import annotations

import logging
import warnings
from typing import Literal

import casadi as ca
import numpy as np

from .geometry import (
    euler_rotation,
    euler_to_quaternion,
    quaternion_rotation,
    rotation_to_quaternion,
)
from .floor import Floor, up_direction
from .mechanics import BodyDynamics, ModelParams
from .params import RobotParams
from .rails import check_rails

__all__ = ["Orientation", "ParametricFunction", "RollingConsistencyWarning", "SphereRobot"]

log = logging.getLogger(__name__)

Orientation = Literal["euler", "quaternion"]
_ORIENTATIONS = ("euler", "quaternion")

#: Gain [1/s] of the term that pulls the quaternion back to unit norm: with it the unit sphere
#: attracts, so neither an integrator nor an OCP needs a hard norm equality.
QUATERNION_NORM_GAIN = 1.0

_D = ["d1", "d2", "d3", "d4"]
_DD = ["d1_dot", "d2_dot", "d3_dot", "d4_dot"]


class RollingConsistencyWarning(UserWarning):
    """A user's initial velocity broke rolling (eqs. 24-25) and was made consistent."""


def _euler_body_rates(theta, psi, rates):
    """Body angular velocity from Euler rates, eq. (12)."""
    phid, thetad, psid = rates[0], rates[1], rates[2]
    return ca.vertcat(
        ca.sin(psi) * ca.sin(theta) * phid + ca.cos(psi) * thetad,
        ca.cos(psi) * ca.sin(theta) * phid - ca.sin(psi) * thetad,
        ca.cos(theta) * phid + psid,
    )


def _euler_world_rates(phi, theta, rates):
    """World angular velocity from Euler rates, eq. (11)."""
    phid, thetad, psid = rates[0], rates[1], rates[2]
    return ca.vertcat(
        thetad * ca.cos(phi) + psid * ca.sin(phi) * ca.sin(theta),
        thetad * ca.sin(phi) - psid * ca.cos(phi) * ca.sin(theta),
        phid + psid * ca.cos(theta),
    )


class ParametricFunction(ca.Function):
    """A ``casadi.Function`` whose last input, the parameter vector ``p``, has a default.

    Called with ``p`` left out (positionally or by name) it uses the values it was made with,
    so ``robot.f(x, tau)`` is ``robot.f(x, tau, robot.p_default)``. Everything else (``map``,
    ``jacobian``, ``expand``, code generation, calls from other CasADi code) is the plain
    Function with ``p`` as an ordinary input (``map`` keeps the default, repeated).
    """

    def __init__(self, fn: ca.Function, default) -> None:
        super().__init__(fn)
        self.p_default = ca.DM(default)
        self._p_name = fn.name_in(fn.n_in() - 1)

    def __call__(self, *args, **kwargs):
        if args and not kwargs and len(args) == self.n_in() - 1:
            args = (*args, self.p_default)
        elif kwargs and not args and self._p_name not in kwargs:
            kwargs = {**kwargs, self._p_name: self.p_default}
        return super().__call__(*args, **kwargs)

    def map(self, *args, **kwargs) -> ParametricFunction:
        """``Function.map`` keeping the default ``p`` (one column, repeated by the map)."""
        return ParametricFunction(super().map(*args, **kwargs), self.p_default)


def _rebuild(params, orientation, substeps, floor):
    return SphereRobot(params, orientation, substeps=substeps, floor=floor)


class SphereRobot:
    """The spherical robot with four cable-driven masses, as CasADi Functions.

    The model is built once, in SX, when the object is made. The rolling constraint is built
    into the state (docs/physics.md, item 6): the state holds the coordinates and the independent
    velocities only, and ``xdot, ydot`` follow from eqs. (24)-(25).

    The physical parameters are an input of every Function (the last, ``p``, laid out as
    :attr:`param_names`: the fields of :class:`RobotParams` and the floor's slope and
    heading), so one compiled model serves every design; left out, ``p`` is this robot's own
    (:attr:`p_default`). A robot pickles as its recipe (parameters, orientation, sub-steps,
    floor) and is rebuilt on loading.

    Parameters
    ----------
    params : RobotParams
        Physical parameters.
    orientation : {"quaternion", "euler"}
        ``"euler"``: the paper's z-x'-z'' angles, state (16)
        ``[phi, theta, psi, x, y, d1..d4, phi_dot, theta_dot, psi_dot, d1_dot..d4_dot]``;
        singular where ``sin(theta) = 0`` (rail 1 vertical). ``"quaternion"``: a unit
        quaternion and the body angular velocity, state (17)
        ``[qw, qx, qy, qz, x, y, d1..d4, wx, wy, wz, d1_dot..d4_dot]``; singularity-free.
    substeps : int
        RK4 sub-steps of the discrete step :attr:`F`.
    floor : Floor, optional
        The floor (default level). ``x, y`` are coordinates in the floor plane.

    Attributes
    ----------
    f : casadi.Function
        ``(x, tau, p) -> xdot``, the continuous dynamics; ``tau`` the four motor torques [N m].
        The Euler form returns NaN where ``sin(theta) = 0`` (its singularity).
    F : casadi.Function
        ``(x0, tau, dt, p) -> xf``, one RK4 step of length ``dt`` [s] with ``substeps``
        sub-steps, torques held constant, named like ``casadi.integrator``.
    position, rotation, mass_positions : casadi.Function
        Kinematics of the state ``x`` (no parameters): the centre's ``(x, y)`` in the floor
        plane [m]; the body-to-floor rotation (3 x 3); the masses' positions (3 x 4) [m]
        relative to the floor point below the origin, the centre at height 0.
    energy, rolling_residual, holding_torque, centre_velocity : casadi.Function
        ``(x, p)``: the total energy ``K + U`` [J] (with the centre's height on a slope); the
        residuals of eqs. (24)-(25) [m/s]; the torques that hold every mass still [N m]; the
        centre's velocity in the floor plane from rolling, eqs. (24)-(25) [m/s].
    contact_force : casadi.Function
        ``(x, tau, p) -> (friction, normal)``: the floor's tangential force (2, floor plane)
        and normal force (1) on the shell [N].
    motor_power : casadi.Function
        ``(x, tau, p) -> power``: the motors' mechanical power [W].
    param_names : tuple of str
        Names of the entries of ``p``; the floor's ``slope, slope_heading`` are in rad.
    """

    def __init__(
        self, params: RobotParams | None = None, orientation: Orientation = "quaternion", *,
        substeps: int = 2, floor: Floor | None = None,
    ) -> None:
        if orientation not in _ORIENTATIONS:
            raise ValueError(
                f"orientation={orientation!r} is not known; allowed: {', '.join(_ORIENTATIONS)}"
            )
        if not isinstance(substeps, (int, np.integer)) or substeps < 1:
            raise ValueError(f"substeps={substeps!r} must be a positive integer")
        self.params = params if params is not None else RobotParams.paper()
        if not isinstance(self.params, RobotParams):
            raise ValueError(f"params={params!r} must be a RobotParams")
        self.floor = Floor() if floor is None else floor
        if not isinstance(self.floor, Floor):
            raise ValueError(f"floor={floor!r} must be a Floor")
        self.orientation: Orientation = orientation
        self.substeps = int(substeps)
        self.param_names: tuple[str, ...] = ModelParams.names
        self.np = len(self.param_names)
        self.p_default = self.parameter_vector()
        if orientation == "euler":
            self.state_names = ("phi", "theta", "psi", "x", "y", *_D,
                                "phi_dot", "theta_dot", "psi_dot", *_DD)
        else:
            self.state_names = ("qw", "qx", "qy", "qz", "x", "y", *_D, "wx", "wy", "wz", *_DD)
        self.control_names = ("tau1", "tau2", "tau3", "tau4")
        self.nx = len(self.state_names)
        self.nu = 4
        self._build()

    def parameter_vector(self, params: RobotParams | None = None,
                         floor: Floor | None = None) -> np.ndarray:
        """The model's ``p`` for ``params`` and ``floor`` (default: this robot's own)."""
        params = self.params if params is None else params
        floor = self.floor if floor is None else floor
        if not isinstance(params, RobotParams):
            raise ValueError(f"params={params!r} must be a RobotParams")
        if not isinstance(floor, Floor):
            raise ValueError(f"floor={floor!r} must be a Floor")
        return np.concatenate([params.to_vector(), floor.to_vector()])

    def __reduce__(self):
        return _rebuild, (self.params, self.orientation, self.substeps, self.floor)

    # -- state layout ------------------------------------------------------------------------
    def index(self, name: str) -> int:
        """Position of the state called ``name``."""
        try:
            return self.state_names.index(name)
        except ValueError:
            raise ValueError(
                f"no state {name!r}; states are {', '.join(self.state_names)}") from None

    @property
    def rail_indices(self) -> list[int]:
        """Indices of ``d1..d4`` in the state."""
        return [self.index(n) for n in _D]

    @property
    def rail_rate_indices(self) -> list[int]:
        """Indices of ``d1_dot..d4_dot`` in the state."""
        return [self.index(n) for n in _DD]

    # -- symbolic build --------------------------------------------------------------------------
    def _split(self, x):
        """Rotation, ``k``, body angular velocity, d, d_dot and the orientation's own parts."""
        if self.orientation == "euler":
            phi, theta, psi = x[0], x[1], x[2]
            d, rates, dd = x[5:9], x[9:12], x[12:16]
            rot = euler_rotation(phi, theta, psi)
            w = _euler_body_rates(theta, psi, rates)
        else:
            q = x[0:4]
            d, w, dd = x[6:10], x[10:13], x[13:17]
            rot = quaternion_rotation(q)
        k = rot[2, :].T  # world vertical in body coordinates
        return rot, k, w, d, dd

    def _fn(self, name, inputs, outputs, names_in, names_out) -> ParametricFunction:
        """A named Function of the model whose last input is ``p``, defaulting to ours."""
        return ParametricFunction(ca.Function(name, inputs, outputs, names_in, names_out),
                                  self.p_default)

    def _build(self) -> None:
        x = ca.SX.sym("x", self.nx)
        tau = ca.SX.sym("tau", 4)
        p = ca.SX.sym("p", self.np)
        mp = ModelParams.from_vector(p)
        mech = self._mech = BodyDynamics(mp)
        R = mp.radius
        rot, k, w, d, dd = self._split(x)
        up = up_direction(mp.slope, mp.slope_heading)
        kg = ca.mtimes(rot.T, up)  # the upward vertical seen from the body
        w_world = ca.mtimes(rot, w)
        w_dot, d_ddot = mech.accelerations(k, kg, w, d, dd, tau)
        vxy = R * ca.vertcat(w_world[1], -w_world[0])  # eqs. (24)-(25)

        if self.orientation == "euler":
            theta, rates = x[1], x[9:12]
            xdot = ca.vertcat(rates, vxy, dd, self._rate_accelerations(x, w_dot), d_ddot)
            w_w = _euler_world_rates(x[0], theta, rates)  # eq. (11), an independent path
            residual = vxy - R * ca.vertcat(w_w[1], -w_w[0])
        else:
            q = x[0:4]
            qw, qv = q[0], q[1:4]
            # q_dot = 1/2 q (x) (0, w), plus a term that makes |q| = 1 attracting.
            q_dot = 0.5 * ca.vertcat(-ca.dot(qv, w), qw * w + ca.cross(qv, w))
            q_dot += QUATERNION_NORM_GAIN * (1 - ca.sumsqr(q)) * q
            xdot = ca.vertcat(q_dot, vxy, dd, w_dot, d_ddot)
            # Rolling from an independent path: world angular velocity as the derivative of R.
            omega_hat = ca.mtimes(ca.jtimes(ca.vec(rot), q, q_dot).reshape((3, 3)), rot.T)
            residual = vxy - R * ca.vertcat(omega_hat[0, 2], -omega_hat[2, 1])
        self.f = self._fn("f", [x, tau, p], [xdot], ["x", "tau", "p"], ["xdot"])

        pos = mech.mass_offsets(d)
        centre = ca.vertcat(x[self.index("x")], x[self.index("y")], 0)
        world_masses = ca.mtimes(rot, pos) + ca.repmat(centre, 1, 4)
        # The centre's height changes only on an inclined floor: (M + 4 m) g e_up . centre.
        energy = mech.kinetic_energy(k, w, d, dd) + mech.potential_energy(kg, d) + (
            mp.total_mass * mp.gravity * ca.dot(up, centre))
        force_body = mech.contact_force(k, kg, w, d, dd, w_dot, d_ddot)
        force = ca.mtimes(rot, force_body)
        self.position = ca.Function("position", [x], [centre[0:2]], ["x"], ["position"])
        self.centre_velocity = self._fn("centre_velocity", [x, p], [vxy], ["x", "p"],
                                        ["velocity"])
        self.rotation = ca.Function("rotation", [x], [rot], ["x"], ["rotation"])
        self.mass_positions = ca.Function("mass_positions", [x], [world_masses], ["x"],
                                          ["mass_positions"])
        self.energy = self._fn("energy", [x, p], [energy], ["x", "p"], ["energy"])
        self.rolling_residual = self._fn("rolling_residual", [x, p], [residual], ["x", "p"],
                                         ["residual"])
        self.contact_force = self._fn("contact_force", [x, tau, p], [force[0:2], force[2]],
                                      ["x", "tau", "p"], ["friction", "normal"])
        self.holding_torque = self._fn("holding_torque", [x, p],
                                       [mech.holding_torque(k, kg, w, d, dd)], ["x", "p"],
                                       ["tau"])
        self.motor_power = self._fn("motor_power", [x, tau, p],
                                    [ca.dot(tau, dd) / mp.pulley_radius],
                                    ["x", "tau", "p"], ["power"])
        self.F = self.rk4_step(self.substeps)
        self._x_sym, self._tau_sym, self._p_sym, self._kg = x, tau, p, kg

    def pushed(self) -> ca.Function:
        """``(x, tau, force, p) -> xdot``: the dynamics with a force on the centre.

        ``force`` is ``(F_x, F_y)`` in the floor plane [N], an external push on the shell at
        its centre (for closed-loop tests); ``f`` is this with ``force = 0``.
        """
        x, tau, p, kg = self._x_sym, self._tau_sym, self._p_sym, self._kg
        force = ca.SX.sym("force", 2)
        rot, k, w, d, dd = self._split(x)
        f_body = ca.mtimes(rot.T, ca.vertcat(force, 0))
        w_dot, d_ddot = self._mech.accelerations(k, kg, w, d, dd, tau, force=f_body)
        nq = self.nx - 7  # coordinates; their rates do not depend on the force
        xdot = ca.vertcat(self.f(x, tau, p)[:nq], self._rate_accelerations(x, w_dot), d_ddot)
        return self._fn("f_pushed", [x, tau, force, p], [xdot], ["x", "tau", "force", "p"],
                        ["xdot"])

    def _rate_accelerations(self, x, w_dot):
        """Time derivative of the state's angular velocity part, from the body ``w_dot``."""
        if self.orientation == "quaternion":
            return w_dot
        theta, psi, rates = x[1], x[2], x[9:12]
        # w = E(theta, psi) rates  =>  rates_dot = E^-1 (w_dot - dE/dt rates), eq. (12)
        e_dot_rates = ca.jtimes(_euler_body_rates(theta, psi, rates), x[1:3], rates[1:3])
        rhs = w_dot - e_dot_rates
        st, ct, sp, cp = ca.sin(theta), ca.cos(theta), ca.sin(psi), ca.cos(psi)
        # At sin(theta) = 0 the angles are singular: NaN there, never a silent inf.
        phi_dd = ca.if_else(st == 0, np.nan, (sp * rhs[0] + cp * rhs[1]) / st)
        return ca.vertcat(phi_dd, cp * rhs[0] - sp * rhs[1], rhs[2] - ct * phi_dd)

    def rk4_step(self, substeps: int) -> ca.Function:
        """Discrete step ``(x0, tau, dt, p) -> xf``: ``substeps`` RK4 steps, torques held."""
        if not isinstance(substeps, (int, np.integer)) or substeps < 1:
            raise ValueError(f"substeps={substeps!r} must be a positive integer")
        x0 = ca.SX.sym("x0", self.nx)
        tau = ca.SX.sym("tau", 4)
        dt = ca.SX.sym("dt")
        p = ca.SX.sym("p", self.np)
        h = dt / substeps
        xk = x0
        for _ in range(int(substeps)):
            k1 = self.f(xk, tau, p)
            k2 = self.f(xk + h / 2 * k1, tau, p)
            k3 = self.f(xk + h / 2 * k2, tau, p)
            k4 = self.f(xk + h * k3, tau, p)
            xk = xk + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return self._fn("F", [x0, tau, dt, p], [xk], ["x0", "tau", "dt", "p"], ["xf"])

    # -- states ------------------------------------------------------------------------------
    def _check_vector(self, name: str, value, size: int) -> np.ndarray:
        arr = np.asarray(value, dtype=float).reshape(-1)
        if arr.size != size:
            raise ValueError(f"{name} must have {size} values, got {arr.size}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name}={arr.tolist()} must be finite")
        return arr

    def _check_rails(self, d: np.ndarray) -> None:
        check_rails(self.params, d)  # the one rail-range check (sphererobot.rails)

    def state_from_euler(self, q, rates) -> np.ndarray:
        """State of this model from the paper's coordinates.

        Parameters
        ----------
        q : array_like (9)
            ``[phi, theta, psi, x, y, d1, d2, d3, d4]`` of eq. (7) [rad, m].
        rates : array_like (7)
            ``[phi_dot, theta_dot, psi_dot, d1_dot..d4_dot]`` [rad/s, m/s]; ``xdot, ydot`` then
            follow from rolling, eqs. (24)-(25).
        """
        q = self._check_vector("q", q, 9)
        rates = self._check_vector("rates", rates, 7)
        self._check_rails(q[5:9])
        if self.orientation == "euler":
            return np.concatenate([q, rates])
        quat = euler_to_quaternion(*q[0:3])
        w = np.array(_euler_body_rates(q[1], q[2], rates[0:3]), dtype=float).reshape(-1)
        return np.concatenate([quat, q[3:5], q[5:9], w, rates[3:7]])

    def state_from_rotation(self, rotation, position=(0.0, 0.0), d=None, omega_body=(0, 0, 0),
                            d_dot=(0, 0, 0, 0)) -> np.ndarray:
        """State from a rotation matrix or quaternion and the body angular velocity.

        Expresses starts that Euler angles cannot (rail 1 vertical with the robot turning).

        Parameters
        ----------
        rotation : array_like (3 x 3) or (4)
            Body-to-world rotation matrix, or quaternion ``(w, x, y, z)`` (normalised here).
        position : (x, y) of the centre [m].
        d : distances of the masses [m]; default: all at the middle of the rails.
        omega_body : body angular velocity [rad/s].
        d_dot : rail speeds [m/s].
        """
        rot = np.asarray(rotation, dtype=float)
        if rot.shape == (4,):
            if not np.all(np.isfinite(rot)) or np.linalg.norm(rot) < 1e-12:
                raise ValueError(f"quaternion={rot.tolist()} must be finite and non-zero")
            quat = rot / np.linalg.norm(rot)
        elif rot.shape == (3, 3):
            quat = rotation_to_quaternion(rot)
        else:
            raise ValueError(f"rotation must be a 3x3 matrix or a quaternion, got {rot.shape}")
        p = self.params
        mid = [0.5 * (p.rail_min + p.rail_max)] * 4
        d = self._check_vector("d", d if d is not None else mid, 4)
        self._check_rails(d)
        pos = self._check_vector("position", position, 2)
        w = self._check_vector("omega_body", omega_body, 3)
        dd = self._check_vector("d_dot", d_dot, 4)
        if self.orientation == "quaternion":
            return np.concatenate([quat, pos, d, w, dd])
        from .geometry import quaternion_to_euler

        ang = quaternion_to_euler(quat)
        st = np.sin(ang[1])
        if abs(st) < 1e-9:
            raise ValueError("this rotation has sin(theta) = 0, where Euler angles are singular; "
                             "use orientation='quaternion'")
        sp, cp = np.sin(ang[2]), np.cos(ang[2])
        phid = (sp * w[0] + cp * w[1]) / st
        rates = [phid, cp * w[0] - sp * w[1], w[2] - np.cos(ang[1]) * phid]
        return np.concatenate([ang, pos, d, rates, dd])

    def state_from_generalized(self, q, qdot, *, warn: bool = True) -> np.ndarray:
        """State from the paper's ``q`` (9) and ``qdot`` (9), as in eq. (33).

        The paper's ``qdot`` holds ``xdot, ydot``; where they break rolling (eqs. 24-25) they are
        replaced by the consistent values and a :class:`RollingConsistencyWarning` says so
        (docs/physics.md, item 5).
        """
        q = self._check_vector("q", q, 9)
        qdot = self._check_vector("qdot", qdot, 9)
        rates = np.concatenate([qdot[0:3], qdot[5:9]])
        w_world = np.array(_euler_world_rates(q[0], q[1], qdot[0:3]), dtype=float).reshape(-1)
        R = self.params.radius
        consistent = np.array([R * w_world[1], -R * w_world[0]])
        miss = np.abs(qdot[3:5] - consistent).max()
        if miss > 1e-9 * max(1.0, np.abs(consistent).max()) and warn:
            msg = (f"initial xdot, ydot = {qdot[3:5].tolist()} break rolling (eqs. 24-25) by "
                   f"{miss:.3g} m/s; using the consistent {consistent.tolist()}")
            log.warning(msg)
            warnings.warn(msg, RollingConsistencyWarning, stacklevel=2)
        return self.state_from_euler(q, rates)

    def quaternion_norm(self, x) -> np.ndarray:
        """``|q|`` along states (quaternion form), ``1`` for the Euler form."""
        xs = np.atleast_2d(np.asarray(x, dtype=float))
        if self.orientation != "quaternion":
            return np.ones(xs.shape[0])
        return np.linalg.norm(xs[:, 0:4], axis=1)

    def __repr__(self) -> str:
        floor = "" if self.floor.level else f", floor={self.floor!r}"
        return f"SphereRobot(orientation={self.orientation!r}, params={self.params!r}{floor})"
