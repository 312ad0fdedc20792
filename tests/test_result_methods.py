"""Plan and TrackingResult save and load themselves (one result family)."""

from __future__ import annotations

import numpy as np

from ocp.rolling.planning import Plan, RollTask, build_planner
from ocp.rolling.references import line
from ocp.rolling.tracking import TrackingResult, track
from sphererobot.floor import Floor


def test_plan__saves_and_loads_itself(robot, tmp_path):
    plan = build_planner(robot, RollTask(target=(0.5, 0.2), horizon=3.0, intervals=15)).solve(
        floor=Floor(slope_deg=1.0, heading_deg=30.0))
    plan.save(tmp_path)
    back = Plan.load(tmp_path)
    np.testing.assert_array_equal(back.result.u, plan.result.u)
    np.testing.assert_array_equal(back.result.x, plan.result.x)
    assert back.result.cost == plan.result.cost and back.outcome == plan.outcome
    assert back.robot_params == plan.robot_params and back.floor == plan.floor
    assert back.task.end_point == plan.task.end_point


def test_tracking_result__saves_and_loads_itself(tmp_path, short_tracker):
    result = track(short_tracker, line(1.0, speed=0.3), duration=0.5)
    for name in ("run.json", "run.npz"):
        result.save(tmp_path / name)
        back = TrackingResult.load(tmp_path / name)
        np.testing.assert_array_equal(back.tau, result.tau)
        np.testing.assert_array_equal(back.position, result.position)
        assert back.metrics()["rms_tracking_error_m"] == result.metrics()["rms_tracking_error_m"]
