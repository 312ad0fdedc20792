"""The model on an inclined floor, held against facts that do not come from the model's code:
energy with the slope's potential, rolling at rounding, the static holding bound
``sin(alpha) <= delta / R`` and the closed-form acceleration of a rolling sphere."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from ocp.rolling.planning import balance_residual, max_com_offset
from sphererobot import RobotParams, SphereRobot, simulate
from sphererobot.floor import Floor

FLOOR = Floor(slope_deg=12.0, heading_deg=35.0)


def _tilted_start(robot: SphereRobot) -> np.ndarray:
    # Rail 1 off the vertical and the masses off-centre, spinning a little: a generic state.
    return robot.state_from_euler([0.3, 1.1, 0.7, 0.2, -0.1, 0.5, 0.3, 0.6, 0.4],
                                  [0.2, -0.4, 0.5, 0.0, 0.0, 0.0, 0.0])


@pytest.mark.parametrize("orientation", ["quaternion", "euler"])
def test_energy__with_the_slope_potential_is_constant_without_damping_or_torque(orientation):
    robot = SphereRobot(RobotParams.paper(), orientation, floor=FLOOR)
    x0 = _tilted_start(robot)
    # Zero torque: the masses slide freely on their rails (until one reaches an end).
    free = simulate(robot, x0, [0.0] * 4, np.linspace(0.0, 0.3, 61))
    # Held masses: the motors do no work (d_dot = 0), so the energy is still conserved.
    held = simulate(robot, x0, "hold", np.linspace(0.0, 3.0, 301))
    for run in (free, held):
        assert run.energy_drift < 1e-8
        assert run.max_rolling_residual < 1e-12
    # Not a trivial constant: the robot moves, trading height for motion.
    assert np.linalg.norm(held.position[-1] - held.position[0]) > 0.1


def test_energy__slope_potential_is_the_height_of_the_centre():
    # The same state moved 1 m downhill: the energy falls by (M + 4m) g sin(alpha).
    p = RobotParams.paper()
    robot = SphereRobot(p, "quaternion", floor=FLOOR)
    x = _tilted_start(robot)
    moved = x.copy()
    moved[[robot.index("x"), robot.index("y")]] += FLOOR.downhill()
    drop = float(robot.energy(x)) - float(robot.energy(moved))
    assert drop == pytest.approx(p.total_mass * p.gravity * math.sin(math.radians(12.0)),
                                 rel=1e-12)


def _least_imbalance(robot: SphereRobot, floor: Floor, starts: int = 8) -> float:
    """Smallest horizontal distance of the centre of mass from the contact point over every
    orientation and every mass position on the rails [m] (multi-start IPOPT)."""
    p = robot.params
    q, d = ca.SX.sym("q", 4), ca.SX.sym("d", 4)
    x = ca.vertcat(q / ca.norm_2(q), 0, 0, d, ca.SX.zeros(7))
    theta = robot.parameter_vector(p, floor)
    r = balance_residual(robot, x, theta)
    nlp = {"x": ca.vertcat(q, d), "f": ca.sumsqr(r), "g": ca.sumsqr(q)}
    solver = ca.nlpsol("s", "ipopt", nlp, {"print_time": False,
                                            "ipopt": {"print_level": 0, "tol": 1e-14}})
    rng = np.random.default_rng(1)
    best = math.inf
    for _ in range(starts):
        w0 = np.concatenate([rng.normal(size=4), rng.uniform(p.rail_min, p.rail_max, 4)])
        sol = solver(x0=w0, lbx=[-2] * 4 + [p.rail_min] * 4, ubx=[2] * 4 + [p.rail_max] * 4,
                     lbg=0.25, ubg=4.0)
        best = min(best, math.sqrt(max(float(sol["f"]), 0.0)))
    return best


@pytest.mark.parametrize("preset", ["paper", "prototype"])
def test_holding_bound__centre_of_mass_reaches_the_contact_vertical_iff_sin_alpha_le_delta_over_R(
        preset):
    p = RobotParams.preset(preset)
    robot = SphereRobot(p, "quaternion")
    delta = max_com_offset(p, (p.rail_min, p.rail_max))
    bound = math.degrees(math.asin(delta / p.radius))
    # Below the bound a balanced configuration exists; above it the centre of mass stays at
    # least R sin(alpha) - delta from the vertical through the contact point (geometry).
    below = _least_imbalance(robot, Floor(slope_deg=0.9 * bound, heading_deg=20.0))
    assert below < 1e-7
    alpha = math.radians(min(1.3 * bound, 60.0))
    above = _least_imbalance(robot, Floor(slope_deg=math.degrees(alpha), heading_deg=20.0))
    assert above == pytest.approx(p.radius * math.sin(alpha) - delta, rel=1e-5)


@pytest.mark.parametrize(("inertia_ratio", "name"), [(0.4, "homogeneous (5/7 g sin a)"),
                                                      (0.5, "shell plus core")])
def test_rolling_sphere__accelerates_at_g_sin_alpha_over_one_plus_I_over_MR2(inertia_ratio, name):
    # The masses at the centre (rail_min = 0, d = 0): the robot is a sphere of total mass
    # M + 4m and inertia I about its centre; rolling down an incline it accelerates at
    # a = g sin(alpha) / (1 + I / ((M + 4m) R^2)), 5/7 g sin(alpha) for I = 2/5 (M + 4m) R^2.
    base = RobotParams.paper()
    mt = base.total_mass
    p = base.replace(shell_inertia=(inertia_ratio * mt * base.radius**2,) * 3)
    floor = Floor(slope_deg=10.0, heading_deg=30.0)
    robot = SphereRobot(p, "quaternion", floor=floor)
    x0 = robot.state_from_rotation(np.eye(3), d=[0.0] * 4)
    t = np.linspace(0.0, 1.0, 11)
    run = simulate(robot, x0, "hold", t)
    a = p.gravity * math.sin(math.radians(10.0)) / (1 + inertia_ratio)
    if inertia_ratio == 0.4:
        assert a == pytest.approx(5 / 7 * p.gravity * math.sin(math.radians(10.0)))
    expected = 0.5 * a * t[:, None] ** 2 * floor.downhill()
    np.testing.assert_allclose(run.position, expected, atol=1e-9, err_msg=name)


# --- planning on a slope ------------------------------------------------------------------

@pytest.fixture(scope="module")
def planners():
    from ocp.rolling.planning import RollTask, build_planner

    robot = SphereRobot(RobotParams.paper(), "quaternion")
    return robot, {tgt: build_planner(robot, RollTask(target=tgt, horizon=4.0))
                   for tgt in ((0.0, 0.0), (-1.0, 0.0), (1.0, 0.0))}


def test_plan_on_a_slope__holds_position_and_stays_there(planners):
    robot, built = planners
    floor = Floor(slope_deg=5.0)
    plan = built[(0.0, 0.0)].solve(floor=floor)
    assert plan.success, plan.message
    # The plan's end, held by the motors on the same floor, does not move: it is balanced.
    held = simulate(SphereRobot(robot.params, "quaternion", floor=floor), plan.result.x[-1],
                    "hold", np.linspace(0.0, 1.0, 11))
    assert np.abs(held.position - held.position[0]).max() < 1e-5


@pytest.mark.parametrize(("target", "way"), [((-1.0, 0.0), "uphill"), ((1.0, 0.0), "downhill")])
def test_plan_on_a_slope__rolls_rest_to_rest_and_replays_on_the_slope(planners, target, way):
    from ocp.rolling.planning import replay

    _, built = planners
    plan = built[target].solve(floor=Floor(slope_deg=5.0))
    assert plan.success, plan.message
    assert replay(plan)["miss_to_target_m"] < 2e-3, way
    # The slope costs effort: uphill the masses must also hold the robot against gravity.
    flat = built[target].solve()
    assert plan.result.cost > flat.result.cost


def test_plan_on_a_slope__beyond_the_holding_bound_is_infeasible_with_the_reason(planners):
    from ocp.rolling.planning import holding_slope

    robot, built = planners
    p = robot.params
    bound = holding_slope(p, _default_rails(p))
    plan = built[(1.0, 0.0)].solve(floor=Floor(slope_deg=bound + 1.5))
    assert plan.outcome == "infeasible"
    assert "steeper than this design can hold" in plan.message
    assert f"{bound:.3g} deg" in plan.message


def _default_rails(p) -> tuple[float, float]:
    """The planner's default range: 1 % of the span inside each rail end."""
    span = p.rail_max - p.rail_min
    return p.rail_min + 0.01 * span, p.rail_max - 0.01 * span
