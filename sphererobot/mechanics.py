"""Equations of motion in the body frame, shared by both orientation forms.

The rolling constraint (eqs. 24-25) is built into the velocities: the generalised speeds are the
body angular velocity ``w`` and the rail speeds ``d_dot``; the centre's velocity follows from
rolling, so the two multipliers of the paper's eq. (15) never appear and the residual of eqs.
(24)-(25) stays at rounding level (docs/physics.md, item 6).

Kane's equations with these speeds are the balance of angular momentum about the contact point
plus the four rail equations. Everything here is expressed in body coordinates; the orientation
enters only through ``k = R_WB^T e_z``, the world's vertical seen from the body. The 7 x 7 mass
matrix has the block ``m I_4`` for the rails, which is eliminated by its Schur complement, so the
only linear system solved at evaluation time is 3 x 3 (symmetric positive definite).

The parameters are symbols (:class:`ModelParams`), so one compiled model serves every design.
On an inclined floor gravity and the floor normal part: ``k`` is the floor normal seen from the
body (it fixes the contact point) and ``kg`` the upward vertical (it carries gravity); on a
level floor they are the same vector and the shell's own weight has no moment about the
contact point.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from .floor import FLOOR_PARAM_NAMES
from .geometry import RAIL_DIRECTIONS
from .params import PARAM_NAMES

__all__ = ["BodyDynamics", "ModelParams", "solve_spd3"]


def solve_spd3(a, b):
    """Solve ``a x = b`` for a symmetric positive definite 3 x 3 ``a`` by Cholesky.

    Written out so that the SX expression stays small (about 40 operations) and free of
    pivoting branches; ``a`` is a mass matrix, positive definite at every state.
    """
    l11 = ca.sqrt(a[0, 0])
    l21 = a[1, 0] / l11
    l31 = a[2, 0] / l11
    l22 = ca.sqrt(a[1, 1] - l21 * l21)
    l32 = (a[2, 1] - l31 * l21) / l22
    l33 = ca.sqrt(a[2, 2] - l31 * l31 - l32 * l32)
    y1 = b[0] / l11
    y2 = (b[1] - l21 * y1) / l22
    y3 = (b[2] - l31 * y1 - l32 * y2) / l33
    x3 = y3 / l33
    x2 = (y2 - l32 * x3) / l22
    x1 = (y1 - l21 * x2 - l31 * x3) / l11
    return ca.vertcat(x1, x2, x3)


@dataclass(frozen=True)
class ModelParams:
    """The model's parameters as CasADi expressions (or numbers), read from its ``p`` vector.

    Fields as :class:`~sphererobot.params.RobotParams` (SI units), ``inertia`` the three
    principal moments, plus the floor's ``slope`` and ``slope_heading`` [rad].
    """

    shell_mass: object
    moving_mass: object
    radius: object
    inertia: object  # (3,) principal moments [kg m^2]
    gravity: object
    pulley_radius: object
    motor_damping: object
    rolling_damping: object
    rail_min: object
    rail_max: object
    torque_limit: object
    friction_coefficient: object
    slope: object
    slope_heading: object

    #: The names of the entries of the vector, in order.
    names = PARAM_NAMES + FLOOR_PARAM_NAMES

    @classmethod
    def from_vector(cls, p) -> ModelParams:
        """Read the parameters from a vector laid out as :attr:`names`."""
        n = {name: p[i] for i, name in enumerate(cls.names)}
        inertia = ca.vertcat(n.pop("inertia_xx"), n.pop("inertia_yy"), n.pop("inertia_zz"))
        return cls(inertia=inertia, **n)

    @property
    def total_mass(self):
        """``M + 4 m`` [kg]."""
        return self.shell_mass + 4 * self.moving_mass


@dataclass(frozen=True)
class BodyDynamics:
    """Body-frame mechanics of the robot for given (symbolic) parameters.

    All methods take CasADi expressions: ``k`` the floor normal in body coordinates (3),
    ``kg`` the upward vertical in body coordinates (3; ``k`` on a level floor), ``w`` the body
    angular velocity [rad/s] (3), ``d`` the mass distances [m] (4), ``dd`` their rates [m/s]
    (4), ``tau`` the motor torques [N m] (4).
    """

    params: ModelParams

    @property
    def _inertia(self):
        return ca.diag(self.params.inertia)

    def mass_offsets(self, d):
        """Mass positions relative to the centre, body frame (3 x 4): ``d_i u_i``, eq. (6)."""
        return ca.horzcat(*[RAIL_DIRECTIONS[:, i] * d[i] for i in range(4)])

    def centre_velocity(self, k, w):
        """Centre velocity in body coordinates from rolling, ``v = R w x k`` (eqs. 24-25)."""
        return self.params.radius * ca.cross(w, k)

    def mass_velocities(self, k, w, d, dd):
        """Inertial velocities of the four masses, body coordinates (3 x 4)."""
        v = self.centre_velocity(k, w)
        r = self.mass_offsets(d)
        return ca.horzcat(
            *[v + ca.cross(w, r[:, i]) + RAIL_DIRECTIONS[:, i] * dd[i] for i in range(4)]
        )

    def kinetic_energy(self, k, w, d, dd):
        """``K`` of eqs. (17)-(20) [J]."""
        p = self.params
        v = self.centre_velocity(k, w)
        vm = self.mass_velocities(k, w, d, dd)
        k_masses = sum(ca.sumsqr(vm[:, i]) for i in range(4))
        return 0.5 * p.shell_mass * ca.sumsqr(v) + 0.5 * ca.bilin(self._inertia, w, w) + (
            0.5 * p.moving_mass * k_masses
        )

    def potential_energy(self, kg, d):
        """``U`` of eqs. (21)-(23) [J]: heights of the masses above the centre.

        The height of the centre itself, which changes only on an inclined floor, is added by
        the model (it depends on the position, not on the body-frame quantities here).
        """
        p = self.params
        heights = ca.mtimes(kg.T, self.mass_offsets(d))
        return p.moving_mass * p.gravity * ca.sum2(heights)

    def _terms(self, k, w, d, dd):
        """Lever arms from the contact point and the velocity-product accelerations."""
        p = self.params
        rho_s = p.radius * k  # contact point -> centre
        rho = [rho_s + RAIL_DIRECTIONS[:, i] * d[i] for i in range(4)]  # contact -> mass i
        r = self.mass_offsets(d)
        # Acceleration of mass i at zero (w_dot, d_ddot): centripetal and Coriolis parts.
        c = [
            ca.cross(w, ca.cross(w, r[:, i])) + 2 * dd[i] * ca.cross(w, RAIL_DIRECTIONS[:, i])
            for i in range(4)
        ]
        return rho_s, rho, c

    def _about_contact(self, k, kg, w, d, dd):
        """The rigid-body rows about the contact point: ``A_ww`` and its right-hand side.

        ``A_ww w_dot = rhs`` is the balance of angular momentum about the contact point with
        every mass held on its rail; gravity acts along ``-kg`` on the masses and on the
        shell (whose weight has a moment only on an inclined floor).
        """
        p = self.params
        m, g = p.moving_mass, p.gravity
        rho_s, rho, c = self._terms(k, w, d, dd)
        inertia = self._inertia
        v = self.centre_velocity(k, w)

        def about(x, mass):  # mass * (|x|^2 I - x x^T)
            return mass * (ca.sumsqr(x) * ca.DM.eye(3) - ca.mtimes(x, x.T))

        a_ww = about(rho_s, p.shell_mass) + inertia
        rhs_w = -ca.cross(w, ca.mtimes(inertia, w)) - p.rolling_damping * ca.cross(rho_s, v)
        rhs_w -= p.shell_mass * g * ca.cross(rho_s, kg)
        for i in range(4):
            a_ww += about(rho[i], m)
            rhs_w -= m * ca.cross(rho[i], c[i] + g * kg)
        return a_ww, rhs_w, rho, c

    def accelerations(self, k, kg, w, d, dd, tau, force=None):
        """``(w_dot, d_ddot)``: Kane's equations solved (the paper's eq. 15 reduced).

        Rows for ``w``: angular momentum about the contact point,
        ``A w_dot + sum m rho_i x u_i d_ddot_i = -w x I w - sum m rho_i x (c_i + g kg)
        - M g rho_s x kg - b_r rho_s x v``. Rows for ``d_i``: ``m (u_i x rho_i) . w_dot + m
        d_ddot_i = -m u_i . (c_i + g kg) + tau_i / r - b_m / r^2 d_dot_i`` (docs/physics.md,
        item 3, for the forces).

        ``force`` (body coordinates, 3) is an external force on the shell at its centre [N],
        such as a push; it enters the rows for ``w`` as ``rho_s x force``.
        """
        p = self.params
        m, g = p.moving_mass, p.gravity
        a_ww, rhs_w, rho, c = self._about_contact(k, kg, w, d, dd)
        if force is not None:
            rhs_w += ca.cross(p.radius * k, force)
        # Rail rows: m b_i^T w_dot + m d_ddot_i = f_i with b_i = rho_i x u_i.
        b = [ca.cross(rho[i], RAIL_DIRECTIONS[:, i]) for i in range(4)]
        f = [
            -m * ca.dot(RAIL_DIRECTIONS[:, i], c[i] + g * kg)
            + tau[i] / p.pulley_radius
            - p.motor_damping / p.pulley_radius**2 * dd[i]
            for i in range(4)
        ]
        # Schur complement of the rail block m I_4.
        a_red = a_ww - m * sum(ca.mtimes(b[i], b[i].T) for i in range(4))
        rhs_red = rhs_w - sum(b[i] * f[i] for i in range(4))
        w_dot = solve_spd3(a_red, rhs_red)
        d_ddot = ca.vertcat(*[f[i] / m - ca.dot(b[i], w_dot) for i in range(4)])
        return w_dot, d_ddot

    def holding_torque(self, k, kg, w, d, dd):
        """Motor torques that keep every mass at rest on its rail (``d_ddot = 0``) [N m].

        With the masses held the robot is one rigid body: ``A w_dot = rhs`` about the contact
        point, and the rail rows give the cable forces (docs/physics.md, item 5b).
        """
        p = self.params
        m, g = p.moving_mass, p.gravity
        a_ww, rhs_w, rho, c = self._about_contact(k, kg, w, d, dd)
        w_dot = solve_spd3(a_ww, rhs_w)
        forces = [
            m * ca.dot(ca.cross(rho[i], RAIL_DIRECTIONS[:, i]), w_dot)
            + m * ca.dot(RAIL_DIRECTIONS[:, i], c[i] + g * kg)
            + p.motor_damping / p.pulley_radius**2 * dd[i]
            for i in range(4)
        ]
        return p.pulley_radius * ca.vertcat(*forces)

    def contact_force(self, k, kg, w, d, dd, w_dot, d_ddot):
        """Force of the floor on the shell at the contact, body coordinates (3) [N].

        Newton's law for the whole robot: ``F = M a_s + sum m a_i + (M + 4 m) g kg + b_r v``;
        its part along ``k`` is the normal force, the rest the friction the paper's
        multipliers carry (docs/physics.md, item 8).
        """
        p = self.params
        m = p.moving_mass
        rho_s, rho, c = self._terms(k, w, d, dd)
        a_s = p.radius * ca.cross(w_dot, k)
        total = p.shell_mass * a_s
        r = self.mass_offsets(d)
        for i in range(4):
            a_i = a_s + ca.cross(w_dot, r[:, i]) + c[i] + RAIL_DIRECTIONS[:, i] * d_ddot[i]
            total += m * a_i
        v = self.centre_velocity(k, w)
        return total + p.total_mass * p.gravity * kg + p.rolling_damping * v
