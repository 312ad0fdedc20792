"""Planning tasks beyond point to point: following a path in time, a fixed final orientation."""

from __future__ import annotations

import numpy as np
import pytest

from ocp.rolling import RollTask, build_planner, line, replay


def test_path_following__stays_near_the_path_and_ends_at_rest_at_its_end(robot):
    path = line(1.0, speed=0.3, ramp=1.0)
    plan = build_planner(robot, RollTask(path=path, horizon=4.5)).solve()
    assert plan.success, plan.result.status
    r = plan.result
    pos = r.x[:, [robot.index("x"), robot.index("y")]]
    ref = path.position(r.t)
    err = np.linalg.norm(pos - ref, axis=1)
    # The robot starts at rest and must first shift its masses, so it lags the ramp a little.
    assert np.sqrt(np.mean(err**2)) < 0.05
    np.testing.assert_allclose(pos[-1], [1.0, 0.0], atol=1e-6)
    vel = [robot.index(n) for n in ("wx", "wy", "wz", "d1_dot", "d2_dot", "d3_dot", "d4_dot")]
    assert np.abs(r.x[-1, vel]).max() < 1e-6
    assert replay(plan)["miss_to_target_m"] < 1e-2


def test_fixed_final_orientation__is_reached(robot):
    # The orientation a detour through (0.5, 0.5) ends with: rolling is not integrable, so
    # the straight roll to the same point ends turned otherwise, and the constraint must make
    # the planner find a route with the detour's orientation.
    detour = build_planner(robot, RollTask(target=(1.0, 0.0), horizon=5.0,
                                           waypoints=((0.5, 0.5),))).solve()
    free = build_planner(robot, RollTask(target=(1.0, 0.0), horizon=5.0)).solve()
    assert detour.success and free.success
    target_q = detour.result.x[-1, 0:4] / np.linalg.norm(detour.result.x[-1, 0:4])
    fixed = build_planner(robot, RollTask(target=(1.0, 0.0), horizon=5.0,
                                          final_orientation=tuple(target_q))).solve()
    assert fixed.success, fixed.result.status
    R_end = np.array(robot.rotation(fixed.result.x[-1]))
    R_target = np.array(robot.rotation(detour.result.x[-1]))
    np.testing.assert_allclose(R_end, R_target, atol=1e-6)
    np.testing.assert_allclose(fixed.result.x[-1, [robot.index("x"), robot.index("y")]],
                               [1.0, 0.0], atol=1e-6)
    # Without the constraint the final orientation is another one: the test can fail.
    R_free = np.array(robot.rotation(free.result.x[-1]))
    assert np.abs(R_free - R_target).max() > 1e-2


def test_roll_task__bad_values_raise_naming_them():
    with pytest.raises(ValueError, match="target"):
        RollTask(target=(float("nan"), 0.0))
    with pytest.raises(ValueError, match="horizon"):
        RollTask(target=(1.0, 0.0), horizon=-1.0)
    with pytest.raises(ValueError, match="final_orientation"):
        RollTask(target=(1.0, 0.0), final_orientation=(0, 0, 0, 0))
    with pytest.raises(ValueError, match="target .* or a path"):
        RollTask()


@pytest.mark.parametrize(("margin", "lo", "hi"), [(None, 0.01, 0.99), (1e-3, 0.001, 0.999)],
                         ids=["default-1-percent", "1-mm"])
def test_rail_margin__a_demanding_roll_keeps_its_masses_that_far_from_the_stops(
        robot, margin, lo, hi):
    """1.5 m in 4 s needs the masses at the ends of their rails: by default 1 % of the
    1 m span (10 mm) from the stops, as the tracker's soft range, and no nearer."""
    task = RollTask(target=(1.5, 0.0), horizon=4.0, intervals=20, rail_margin=margin)
    plan = build_planner(robot, task).solve()
    assert plan.success, plan.result.status
    d = plan.result.x[:, robot.rail_indices]
    assert d.min() >= lo - 1e-7 and d.max() <= hi + 1e-7
    # The margin is what holds them: some mass sits on it.
    assert min(abs(d.min() - lo), abs(d.max() - hi)) < 1e-6
