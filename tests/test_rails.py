"""One rail-range check with one tolerance, the same for every caller."""

import numpy as np
import pytest

from sphererobot import RobotParams
from sphererobot.rails import RAIL_TOLERANCE, check_rails, rail_tolerance, rail_violation
from sphererobot.simulation import check_start


def test_rail_tolerance__is_relative_to_the_radius():
    p = RobotParams.paper()
    small = p.replace(radius=0.1, rail_max=0.09)
    assert rail_tolerance(p) == RAIL_TOLERANCE * p.radius
    assert rail_tolerance(small) == pytest.approx(0.1 * rail_tolerance(p) / p.radius)


@pytest.mark.parametrize("end, sign", [("rail_max", 1), ("rail_min", -1)])
def test_rail_violation__passes_within_the_tolerance_and_names_the_end_beyond(end, sign):
    p = RobotParams.paper()
    tol = rail_tolerance(p)
    edge = getattr(p, end)
    d = np.full(4, 0.5 * (p.rail_min + p.rail_max))
    d[2] = edge + sign * 0.5 * tol
    assert rail_violation(p, d) is None
    d[2] = edge + sign * 2 * tol
    assert rail_violation(p, d) == (2, end)


def test_rail_violation__reports_nan_as_off_the_rail():
    p = RobotParams.paper()
    assert rail_violation(p, [0.5, np.nan, 0.5, 0.5]) == (1, "rail_max")


def test_check_start_and_state_construction__agree_at_the_rail_end(robot):
    """The start check and the model's state constructors draw the line at the same place."""
    p = robot.params
    tol = rail_tolerance(p)
    inside = [0.5, 0.5, 0.5, p.rail_max + 0.5 * tol]
    outside = [0.5, 0.5, 0.5, p.rail_max + 2 * tol]
    x = robot.state_from_rotation(np.eye(3), d=inside)
    check_start(robot, x)  # passes
    with pytest.raises(ValueError, match="outside the rail range"):
        robot.state_from_rotation(np.eye(3), d=outside)
    x[robot.rail_indices[3]] = outside[3]
    with pytest.raises(ValueError, match=r"x0 puts d4=.* outside the rail range \[0.0, "):
        check_start(robot, x)


def test_check_rails__names_the_mass_its_position_and_the_range():
    p = RobotParams.paper()
    with pytest.raises(ValueError, match=rf"start: d1=-0.5 is outside the rail range "
                                         rf"\[{p.rail_min}, {p.rail_max}\] m"):
        check_rails(p, [-0.5, 0.5, 0.5, 0.5], "start: ")
