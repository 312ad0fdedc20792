"""The Euler model against an independent constrained-Lagrangian derivation (reference_lagrange).

The model (sphererobot.mechanics) uses Kane's equations in the seven independent speeds with the
rolling constraint built in; the reference uses the paper's method: nine coordinates, two
multipliers, an 11 x 11 linear system. They share no code.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from reference_lagrange import (
    EPS,
    LagrangeReference,
    RefParams,
    euler_rotation_np,
    rail_directions,
    random_euler_pose,
)

from sphererobot import RobotParams, SphereRobot

N_STATES = 20

PARAM_SETS = {
    "paper": RobotParams.paper(),
    # Damping on, pulley radius != 1, anisotropic shell: every term of PHYSICS item 3 shows.
    "damped_anisotropic": RobotParams.paper().replace(
        motor_damping=0.3, rolling_damping=0.2, pulley_radius=0.7,
        shell_inertia=(0.3, 0.4, 0.5), gravity=9.81),
}


@pytest.fixture(scope="module", params=list(PARAM_SETS))
def case(request):
    p = PARAM_SETS[request.param]
    robot = SphereRobot(p, orientation="euler")
    ref = LagrangeReference(RefParams.from_robot_params(p))
    x = ca.SX.sym("x", robot.nx)
    u = ca.SX.sym("u", robot.nu)
    fx = robot.f(x, u)
    # All nine second derivatives of q: Euler angles, (x, y) by differentiating the rolling
    # velocity along the flow, and the rails.
    acc = ca.Function("acc", [x, u], [ca.vertcat(fx[9:12], ca.jtimes(fx[3:5], x, fx), fx[12:16])])
    return robot, ref, acc, p


def _states(p, seed, n=N_STATES):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        q = random_euler_pose(rng, p.rail_min, p.rail_max)
        rates = rng.normal(scale=2.0, size=7)
        tau = rng.normal(scale=2.0, size=4)
        yield q, rates, tau


def _qdot(ref, q, rates):
    return np.concatenate([rates[:3], ref.rolling_velocity(q, rates), rates[3:]])


# -- the reference itself -------------------------------------------------------------------
def test_reference_rails__are_unit_tetrahedral_and_sum_to_zero():
    u = rail_directions()
    np.testing.assert_allclose(np.linalg.norm(u, axis=0), 1.0, atol=1e-15)
    np.testing.assert_allclose(u.sum(axis=1), 0.0, atol=1e-15)
    gram = u.T @ u
    off = gram[~np.eye(4, dtype=bool)]
    np.testing.assert_allclose(off, np.cos(EPS), atol=1e-15)
    np.testing.assert_allclose(np.cos(EPS), -1 / 3, atol=1e-15)


def test_reference_eq12_body_rates__equal_vee_of_RT_Rdot():
    ref = LagrangeReference(RefParams.from_robot_params(RobotParams.paper()))
    rng = np.random.default_rng(1)
    for _ in range(10):
        q = random_euler_pose(rng, 0, 1)
        qd = rng.normal(size=9)
        np.testing.assert_allclose(np.array(ref.omega_body(q, qd)).ravel(),
                                   np.array(ref.omega_body_from_rotation(q, qd)).ravel(),
                                   rtol=0, atol=1e-13)


# -- the model against the reference ----------------------------------------------------------
def test_accelerations__equal_constrained_lagrangian_reference(case):
    _robot, ref, acc, p = case
    worst = 0.0
    for q, rates, tau in _states(p, seed=10):
        x = np.concatenate([q, rates])
        qdd_ref, _, _ = ref.solve(q, _qdot(ref, q, rates), tau)
        qdd = np.array(acc(x, tau), dtype=float).ravel()
        err = np.abs(qdd - qdd_ref).max() / max(1.0, np.abs(qdd_ref).max())
        worst = max(worst, err)
    assert worst <= 1e-9, f"largest relative acceleration error {worst:.3g}"


def test_rolling_velocity__equals_eqs_24_25_of_reference(case):
    robot, ref, _, p = case
    for q, rates, tau in _states(p, seed=11):
        x = np.concatenate([q, rates])
        xdot = np.array(robot.f(x, tau), dtype=float).ravel()
        np.testing.assert_allclose(xdot[3:5], ref.rolling_velocity(q, rates), rtol=0, atol=1e-12)
        np.testing.assert_allclose(xdot[0:3], rates[0:3], atol=0)
        np.testing.assert_allclose(xdot[5:9], rates[3:7], atol=0)


def test_friction__equals_reference_multipliers(case):
    """The multipliers of the rolling constraints are the floor's tangential force (item 8).

    Sign convention: the reference's constraint is the contact point's tangential velocity, so
    ``lambda`` is the force of the floor on the shell, world x and y. The rolling damping
    ``-b_r v`` is a separate generalised force on (x, y) in the reference (item 3), and the
    model's ``contact_force`` adds ``+ b_r v`` to Newton's resultant so that it, too, excludes
    the damping: the two agree directly, with no correction term.
    """
    robot, ref, _, p = case
    for q, rates, tau in _states(p, seed=12):
        x = np.concatenate([q, rates])
        _, lam, _ = ref.solve(q, _qdot(ref, q, rates), tau)
        fric, _ = robot.contact_force(x, tau)
        fric = np.array(fric, dtype=float).ravel()
        np.testing.assert_allclose(fric, lam, rtol=0, atol=1e-9 * max(1.0, np.abs(lam).max()))


def test_normal_force__equals_total_weight_plus_mass_accelerations(case):
    robot, ref, _, p = case
    for q, rates, tau in _states(p, seed=13):
        x = np.concatenate([q, rates])
        n_ref = ref.normal_force(q, _qdot(ref, q, rates), tau)
        _, n = robot.contact_force(x, tau)
        assert float(n) == pytest.approx(n_ref, rel=1e-9, abs=1e-9)


def test_normal_force__is_weight_at_rest_with_held_equal_masses():
    p = RobotParams.paper()
    robot = SphereRobot(p, "euler")
    x = np.concatenate([[0.3, 1.0, -0.4, 0, 0], [0.5] * 4, np.zeros(7)])
    tau = np.array(robot.holding_torque(x), dtype=float).ravel()
    fric, n = robot.contact_force(x, tau)
    assert float(n) == pytest.approx(p.total_mass * p.gravity, rel=1e-12)
    np.testing.assert_allclose(np.array(fric).ravel(), 0.0, atol=1e-12)


def test_holding_torque__gives_zero_rail_acceleration_in_reference(case):
    robot, ref, _, p = case
    for q, rates, _ in _states(p, seed=14):
        x = np.concatenate([q, rates])
        tau = np.array(robot.holding_torque(x), dtype=float).ravel()
        qdd_ref, _, _ = ref.solve(q, _qdot(ref, q, rates), tau)
        assert np.abs(qdd_ref[5:9]).max() <= 1e-9 * max(1.0, np.abs(qdd_ref).max())


def test_energy__equals_reference_kinetic_plus_potential(case):
    robot, ref, _, p = case
    for q, rates, _ in _states(p, seed=15):
        x = np.concatenate([q, rates])
        e_ref = ref.energy(q, _qdot(ref, q, rates))
        assert float(robot.energy(x)) == pytest.approx(e_ref, rel=1e-12, abs=1e-12)


def test_mass_positions__equal_reference_eq6(case):
    robot, ref, _, p = case
    for q, rates, _ in _states(p, seed=16, n=5):
        x = np.concatenate([q, rates])
        np.testing.assert_allclose(np.array(robot.mass_positions(x)),
                                   np.array(ref.mass_positions(q)), rtol=0, atol=1e-14)
        np.testing.assert_allclose(np.array(robot.rotation(x)), euler_rotation_np(*q[:3]),
                                   rtol=0, atol=1e-15)


def test_motor_power__is_torque_times_rail_speed_over_pulley_radius(case):
    robot, _, _, p = case
    for q, rates, tau in _states(p, seed=17, n=5):
        x = np.concatenate([q, rates])
        assert float(robot.motor_power(x, tau)) == pytest.approx(
            tau @ rates[3:7] / p.pulley_radius, rel=1e-14)
