"""The Plant's end stops keep momentum: the stop's impulse acts on the whole robot.

At an impact the angular momentum about the contact point is kept (computed here from the
masses' positions and velocities, not from the mass matrix the Plant uses), the kinetic energy
never grows, and the stopped rail speeds are zero. A push that drives masses into their stops
gives the same closed loop as MuJoCo, where the stop's impulse reaches the shell by itself.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from closed_loop_cases import rms, run_closed_loop

from ocp.rolling.planning import rest_state
from ocp.rolling.references import circle
from sphererobot import RobotParams, SphereRobot
from sphererobot.plant import Plant

PUSH = (3.0, 3.0, 0.0)  # at 3 s, 3 N along +x for 0.2 s: drives two masses into their stops


@pytest.fixture(scope="module")
def plant(robot) -> Plant:
    return Plant(robot, tol=1e-10)


@pytest.fixture(scope="module")
def momentum(robot):
    """``x -> angular momentum about the contact point`` (world frame) [kg m^2/s]."""
    p = robot.params
    x = ca.SX.sym("x", robot.nx)
    xdot = robot.f(x, ca.DM.zeros(4))  # the coordinates' rates do not depend on the forces
    ix, iy = robot.index("x"), robot.index("y")
    centre = ca.vertcat(x[ix], x[iy], 0)
    contact = ca.vertcat(x[ix], x[iy], -p.radius)
    v_centre = ca.vertcat(xdot[ix], xdot[iy], 0)
    rot = robot.rotation(x)
    w = x[[robot.index(n) for n in ("wx", "wy", "wz")]]
    h = p.shell_mass * ca.cross(centre - contact, v_centre)
    h += ca.mtimes([rot, ca.DM(np.diag(p.shell_inertia)), w])
    positions = robot.mass_positions(x)
    velocities = ca.reshape(ca.jtimes(ca.vec(positions), x, xdot), 3, 4)
    for i in range(4):
        h += p.moving_mass * ca.cross(positions[:, i] - contact, velocities[:, i])
    return ca.Function("h_contact", [x], [h])


def _random_state(robot: SphereRobot, rng) -> np.ndarray:
    p = robot.params
    return robot.state_from_rotation(
        rng.normal(size=4), position=rng.normal(size=2),
        d=rng.uniform(p.rail_min + 0.1, p.rail_max - 0.1, 4),
        omega_body=rng.normal(size=3), d_dot=rng.normal(size=4))


@pytest.mark.parametrize("stops", [(1, 0, 0, 0), (0, -1, 0, 0), (0, 1, -1, 0), (1, 1, -1, -1)])
def test_impact__keeps_angular_momentum_about_the_contact_point(robot, plant, momentum,
                                                                stops) -> None:
    rng = np.random.default_rng(sum((i + 2) * s for i, s in enumerate(stops)) + 11)
    p = robot.params
    for _ in range(5):
        x = _random_state(robot, rng)
        for i, end in enumerate(stops):  # on the stop, moving into it
            if end:
                x[robot.rail_indices[i]] = p.rail_max if end > 0 else p.rail_min
                x[robot.rail_rate_indices[i]] = end * (0.5 + abs(x[robot.rail_rate_indices[i]]))
        after = plant.impact(x, stops)
        h0, h1 = (np.asarray(momentum(v), dtype=float).ravel() for v in (x, after))
        assert np.max(np.abs(h1 - h0)) < 1e-12 * max(1.0, np.max(np.abs(h0)))
        # The shell's rotation changed: the impulse reached it (the old model kept w).
        assert np.max(np.abs(after[10:13] - x[10:13])) > 1e-3


def test_impact__is_the_same_in_the_euler_and_quaternion_forms(robot, plant) -> None:
    # The Euler form's speeds are the angle rates: another mass matrix, the same physics.
    euler = SphereRobot(robot.params, "euler")
    q = [0.3, 1.2, -0.4, 0.1, 0.2, 1.0, 0.3, 0.5, 0.6]  # mass 1 on rail_max
    rates = [0.2, -0.5, 0.7, 1.5, -0.2, 0.3, 0.1]
    after_euler = Plant(euler).impact(euler.state_from_euler(q, rates), [1, 0, 0, 0])
    after = plant.impact(robot.state_from_euler(q, rates), [1, 0, 0, 0])
    np.testing.assert_allclose(robot.state_from_euler(after_euler[:9], after_euler[9:]), after,
                               atol=1e-13)
    assert abs(after[11] - robot.state_from_euler(q, rates)[11]) > 1e-3  # w did change


def test_impact__never_increases_kinetic_energy_and_stops_the_rails(robot, plant) -> None:
    rng = np.random.default_rng(5)
    p = robot.params
    losses = []
    for _ in range(20):
        x = _random_state(robot, rng)
        stops = rng.choice([-1, 0, 1], size=4)
        if not np.any(stops):
            stops[0] = 1
        for i, end in enumerate(stops):
            if end:
                x[robot.rail_indices[i]] = p.rail_max if end > 0 else p.rail_min
                x[robot.rail_rate_indices[i]] = end * abs(x[robot.rail_rate_indices[i]])
        after = plant.impact(x, stops)
        # Positions are unchanged, so the change of K + U is the change of K.
        losses.append(float(robot.energy(x)) - float(robot.energy(after)))
        assert np.all(after[[robot.rail_rate_indices[i] for i in np.flatnonzero(stops)]] == 0)
        np.testing.assert_array_equal(after[:robot.nx - 7], x[:robot.nx - 7])
    assert min(losses) >= -1e-12
    assert max(losses) > 1e-2  # something was lost: the check is not 0 = 0


def test_impact__resting_mass_pulled_by_the_impulse_leaves_its_stop(robot, plant) -> None:
    # Mass 1 rests on rail_max; mass 2 hits rail_min hard. Where holding mass 1 would need the
    # stop to pull, mass 1 must come off its stop inwards instead (and never into it).
    rng = np.random.default_rng(2)
    p = robot.params
    seen_release = False
    for _ in range(40):
        x = _random_state(robot, rng)
        x[robot.rail_indices[0]], x[robot.rail_rate_indices[0]] = p.rail_max, 0.0
        x[robot.rail_indices[1]], x[robot.rail_rate_indices[1]] = p.rail_min, -3.0
        after = plant.impact(x, (1, -1, 0, 0))
        assert after[robot.rail_rate_indices[0]] <= 1e-12  # never into its stop
        assert after[robot.rail_rate_indices[1]] == 0.0
        seen_release |= after[robot.rail_rate_indices[0]] < -1e-6
    assert seen_release


def test_plant__coupled_masses_on_stops_come_to_rest_instead_of_chattering() -> None:
    # Masses that knock each other off their stops (prototype preset, three masses at their
    # ends) make a sequence of ever slower impacts; it must end in resting contact.
    robot = SphereRobot(RobotParams.prototype(), "quaternion")
    p = robot.params
    plant = Plant(robot, tol=1e-10)
    x = rest_state(robot)
    base = np.asarray(robot.holding_torque(x), dtype=float).ravel()
    wave = 0.06 * p.torque_limit / 0.3 * np.array([0.3, -0.2, 0.1, -0.2])
    for k in range(40):
        x = plant.step(x, base + wave * np.sin(0.3 * k), 0.05)
    # Measured: 29 impacts (967 when every tiny impact was counted and re-solved).
    assert 5 <= plant.impacts < 60
    assert plant.energy_lost > 0
    assert np.all((x[robot.rail_indices] >= p.rail_min) & (x[robot.rail_indices] <= p.rail_max))


@pytest.mark.parametrize(("rail", "lifts"), [(0, 1), (1, 0)])
def test_plant__impact_that_would_lift_the_shell_is_reported(robot, rail, lifts) -> None:
    # Rail 1 points up: its mass hitting rail_max throws the robot upwards (the floor would
    # have to pull); rail 2 points down and out, so the floor pushes back.
    plant = Plant(robot, tol=1e-10)
    x = rest_state(robot)
    extra = np.eye(4)[rail]
    for _ in range(12):
        x = plant.step(x, np.asarray(robot.holding_torque(x), dtype=float).ravel() + extra, 0.05)
    assert plant.impacts == 1
    assert plant.lift_offs == lifts


def test_plant__bad_end_stop_raises_naming_it(robot) -> None:
    with pytest.raises(ValueError, match="end_stop='elastic'"):
        Plant(robot, end_stop="elastic")
    with pytest.raises(ValueError, match=r"stops=\[2, 0, 0, 0\]"):
        Plant(robot).impact(rest_state(robot), [2, 0, 0, 0])


@pytest.mark.slow
def test_plant__push_into_stops_tracks_like_mujoco(robot, rti_tracker) -> None:
    pytest.importorskip("mujoco")
    from sphererobot.mujoco import MujocoPlant

    tracker = rti_tracker  # TrackingSpec(); run_closed_loop resets and warms it up
    reference = circle(0.6, speed=0.3)
    runs = {}
    for name, plant in [("momentum", Plant(robot, tol=1e-10)),
                        ("rail", Plant(robot, tol=1e-10, end_stop="rail")),
                        ("mujoco", MujocoPlant(robot.params))]:
        runs[name] = (*run_closed_loop(tracker, reference, plant, 10.0, push=PUSH), plant)
    loop_mj, error_mj, mj = runs["mujoco"]
    assert mj.impacts >= 1 and runs["momentum"][2].impacts >= 1  # the push reached the stops
    for name in ("momentum", "rail"):
        loop, error, _ = runs[name]
        assert np.sum(~loop.success) == 0
        runs[name] = (np.max(np.linalg.norm(loop.x[:, 4:6] - loop_mj.x[:, 4:6], axis=1)),
                      abs(rms(error) / rms(error_mj) - 1))
    # Measured: 9.9e-5 m apart over 10 s and the RMS within 0.01 % (32.4 mm both); the
    # older stop (impulse on the shell neglected) parts by 3.4 cm, 38.6 mm RMS (+19 %).
    assert runs["momentum"][0] < 1e-3 and runs["momentum"][1] < 0.10
    assert runs["rail"][0] > 1e-2 and runs["rail"][1] > 0.10
