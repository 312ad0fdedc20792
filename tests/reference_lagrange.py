"""An independent reference for the robot's dynamics: the seed paper's own method.

Lagrange's equations in the nine generalised coordinates of eq. (7),
``q = [phi, theta, psi, x, y, d1, d2, d3, d4]``, with the two rolling constraints (eqs. 24-25)
kept as constraints with multipliers, as the paper does, corrected by the project's physics
notes (docs/physics.md):

- ``p_i = (x, y, 0) + R_WB d_i u_i`` with ``R_WB = Rz(phi) Rx(theta) Rz(psi)`` (items 1, eq. 6),
- ``K = 1/2 M (xdot^2 + ydot^2) + 1/2 w_B^T I_s w_B + sum 1/2 m |p_i dot|^2`` (item 2: ``m``),
- ``U = sum m g z_i``,
- generalised forces ``F_d_i = tau_i / r - b_m / r^2 d_i dot``, ``F_x = -b_r xdot``,
  ``F_y = -b_r ydot``, nothing on the angles (item 3),
- the differentiated constraints ``a_k^T qddot + qdot^T (d a_k / d q) qdot = 0`` (item 4).

At a given ``(q, qdot, tau)`` this solves the 11 x 11 system

    [ M9   -A^T ] [ qddot  ]   [ Q - V - G       ]
    [ A     0   ] [ lambda ] = [ -(dA/dq qdot) qdot ]

numerically (numpy). With the constraint written as the tangential velocity of the contact
point, ``A qdot = (xdot - R w_y^W, ydot + R w_x^W)``, the multipliers ``lambda`` are the
tangential force of the floor on the shell in world coordinates (the power of a force ``F`` at
the contact point is ``F . v_contact = lambda^T A qdot``).

This module deliberately does not import ``sphererobot``: the rails are re-derived from
``eps = acos(-1/3)`` and everything else is built here from the formulas above, with CasADi only
for automatic differentiation.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

EPS = float(np.arccos(-1.0 / 3.0))


def rz(a):
    c, s = ca.cos(a), ca.sin(a)
    return ca.vertcat(ca.horzcat(c, -s, 0), ca.horzcat(s, c, 0), ca.horzcat(0, 0, 1))


def rx(a):
    c, s = ca.cos(a), ca.sin(a)
    return ca.vertcat(ca.horzcat(1, 0, 0), ca.horzcat(0, c, -s), ca.horzcat(0, s, c))


def ry(a):
    c, s = ca.cos(a), ca.sin(a)
    return ca.vertcat(ca.horzcat(c, 0, s), ca.horzcat(0, 1, 0), ca.horzcat(-s, 0, c))


def rail_directions() -> np.ndarray:
    """Body-frame unit rail vectors as columns (3 x 4): u1 = e_z, u2 = Ry(eps) u1, u3/u4 = Rz(+-120) u2."""
    u1 = np.array([0.0, 0.0, 1.0])
    u2 = np.array(ca.mtimes(ry(EPS), ca.DM(u1)), dtype=float).ravel()
    u3 = np.array(ca.mtimes(rz(2 * np.pi / 3), ca.DM(u2)), dtype=float).ravel()
    u4 = np.array(ca.mtimes(rz(-2 * np.pi / 3), ca.DM(u2)), dtype=float).ravel()
    return np.column_stack([u1, u2, u3, u4])


def euler_rotation_np(phi: float, theta: float, psi: float) -> np.ndarray:
    return np.array(ca.mtimes([rz(phi), rx(theta), rz(psi)]), dtype=float)


def omega_body_eq12(theta, psi, phid, thetad, psid):
    """Body angular velocity from z-x'-z'' Euler rates, the paper's eq. (12)."""
    return ca.vertcat(
        ca.sin(psi) * ca.sin(theta) * phid + ca.cos(psi) * thetad,
        ca.cos(psi) * ca.sin(theta) * phid - ca.sin(psi) * thetad,
        ca.cos(theta) * phid + psid,
    )


@dataclass(frozen=True)
class RefParams:
    M: float
    m: float
    R: float
    inertia: tuple[float, float, float]
    g: float
    r: float
    b_m: float
    b_r: float

    @classmethod
    def from_robot_params(cls, p) -> RefParams:
        """Copy the numbers out of a ``RobotParams`` (only its plain fields are read)."""
        return cls(M=p.shell_mass, m=p.moving_mass, R=p.radius,
                   inertia=tuple(float(v) for v in p.shell_inertia), g=p.gravity,
                   r=p.pulley_radius, b_m=p.motor_damping, b_r=p.rolling_damping)


class LagrangeReference:
    """The constrained Lagrangian model of the paper, corrected per docs/physics.md."""

    def __init__(self, prm: RefParams) -> None:
        self.prm = prm
        q = ca.SX.sym("q", 9)
        qd = ca.SX.sym("qd", 9)
        tau = ca.SX.sym("tau", 4)
        phi, theta, psi, x, y = q[0], q[1], q[2], q[3], q[4]
        d = q[5:9]
        U_ = rail_directions()
        rot = ca.mtimes([rz(phi), rx(theta), rz(psi)])
        centre = ca.vertcat(x, y, 0)
        p = [centre + ca.mtimes(rot, ca.DM(U_[:, i])) * d[i] for i in range(4)]
        pd = [ca.jtimes(p[i], q, qd) for i in range(4)]
        w_b = omega_body_eq12(theta, psi, qd[0], qd[1], qd[2])
        w_w = ca.mtimes(rot, w_b)
        I_s = ca.DM(np.diag(prm.inertia))
        K = (0.5 * prm.M * (qd[3] ** 2 + qd[4] ** 2) + 0.5 * ca.bilin(I_s, w_b, w_b)
             + sum(0.5 * prm.m * ca.sumsqr(pd[i]) for i in range(4)))
        Upot = sum(prm.m * prm.g * p[i][2] for i in range(4))

        M9 = ca.hessian(K, qd)[0]
        dK_dqd = ca.gradient(K, qd)
        V = ca.mtimes(ca.jacobian(dK_dqd, q), qd) - ca.gradient(K, q)
        G = ca.gradient(Upot, q)
        Q = ca.vertcat(0, 0, 0, -prm.b_r * qd[3], -prm.b_r * qd[4],
                       tau / prm.r - prm.b_m / prm.r ** 2 * qd[5:9])
        # Contact-point tangential velocity: v + w x (-R e_z), x and y components (eqs. 24-25).
        c = ca.vertcat(qd[3] - prm.R * w_w[1], qd[4] + prm.R * w_w[0])
        A = ca.jacobian(c, qd)
        adot_qd = ca.mtimes(ca.jacobian(c, q), qd)  # qdot^T (d a_k / d q) qdot
        z = ca.vertcat(*[p[i][2] for i in range(4)])
        zd = ca.jtimes(z, q, qd)
        Jz = ca.jacobian(z, q)
        zdd_bias = ca.mtimes(ca.jacobian(zd, q), qd)

        self._parts = ca.Function("parts", [q, qd, tau],
                                  [M9, Q - V - G, A, adot_qd, Jz, zdd_bias])
        self.kinetic = ca.Function("K", [q, qd], [K])
        self.potential = ca.Function("U", [q], [Upot])
        self.constraint = ca.Function("c", [q, qd], [c])
        self.mass_positions = ca.Function("p", [q], [ca.horzcat(*p)])
        self.omega_world = ca.Function("w_w", [q, qd], [w_w])
        self.omega_body = ca.Function("w_b", [q, qd], [w_b])
        # omega_B from the rotation itself, vee(R^T Rdot), to check eq. (12).
        rd = ca.jtimes(ca.vec(rot), q, qd).reshape((3, 3))
        wh = ca.mtimes(rot.T, rd)
        self.omega_body_from_rotation = ca.Function(
            "w_b_rot", [q, qd], [ca.vertcat(wh[2, 1], wh[0, 2], wh[1, 0])])

    def mass_matrix(self, q, qd=None) -> np.ndarray:
        out = self._parts(q, np.zeros(9) if qd is None else qd, np.zeros(4))
        return np.array(out[0], dtype=float)

    def rolling_velocity(self, q, angle_rates) -> np.ndarray:
        """``(xdot, ydot)`` that satisfy eqs. (24)-(25) for the given Euler rates."""
        qd = np.concatenate([np.asarray(angle_rates, float)[:3], np.zeros(6)])
        w = np.array(self.omega_world(q, qd), dtype=float).ravel()
        R = self.prm.R
        return np.array([R * w[1], -R * w[0]])

    def solve(self, q, qd, tau):
        """``(qddot (9), lambda (2), zddot (4))`` at ``(q, qdot, tau)``: the 11 x 11 system."""
        M9, rhs, A, adot_qd, Jz, zb = (np.array(v, dtype=float) for v in self._parts(q, qd, tau))
        rhs, adot_qd, zb = rhs.ravel(), adot_qd.ravel(), zb.ravel()
        K = np.zeros((11, 11))
        K[:9, :9] = M9
        K[:9, 9:] = -A.T
        K[9:, :9] = A
        b = np.concatenate([rhs, -adot_qd])
        sol = np.linalg.solve(K, b)
        qdd, lam = sol[:9], sol[9:]
        zdd = Jz @ qdd + zb
        return qdd, lam, zdd

    def normal_force(self, q, qd, tau) -> float:
        """``N = (M + 4 m) g + m sum zddot_i`` (docs/physics.md, item 8)."""
        _, _, zdd = self.solve(q, qd, tau)
        prm = self.prm
        return (prm.M + 4 * prm.m) * prm.g + prm.m * float(np.sum(zdd))

    def energy(self, q, qd) -> float:
        return float(self.kinetic(q, qd)) + float(self.potential(q))


# -- sampling helpers shared by the physics tests (numpy only) ----------------------------------
def random_euler_pose(rng: np.random.Generator, rail_min: float, rail_max: float,
                      min_sin_theta: float = 0.3) -> np.ndarray:
    """Random ``q`` (9) of eq. (7) with ``sin(theta) >= min_sin_theta`` and ``d`` in the rails."""
    t0 = np.arcsin(min_sin_theta)
    return np.concatenate([
        [rng.uniform(-np.pi, np.pi), rng.uniform(t0, np.pi - t0), rng.uniform(-np.pi, np.pi)],
        rng.uniform(-2.0, 2.0, 2),
        rng.uniform(rail_min, rail_max, 4),
    ])


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A uniformly random rotation matrix (from a random unit quaternion)."""
    qv = rng.normal(size=4)
    w, x, y, z = qv / np.linalg.norm(qv)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def quaternion_to_matrix(q) -> np.ndarray:
    """Rotation matrix of a unit quaternion ``(w, x, y, z)`` (normalised here)."""
    w, x, y, z = np.asarray(q, float) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])
