"""Parameters as inputs of the compiled model: one build serves every design (issue 9).

The reference for "another design" is always a model built with that design's parameters
baked in the old way (numbers, not the ``p`` input), or a planner built for that design.
"""

from __future__ import annotations

import dataclasses
import pickle
import subprocess
import sys
import textwrap
import threading

import casadi as ca
import numpy as np
import pytest

from ocp.compile import compile_stats, reset_compile_stats
from ocp.rolling.planning import RollTask, build_planner, replay
from ocp.rolling.references import circle
from ocp.rolling.tracking import TrackingSpec, build_tracker, track
from sphererobot import RobotParams, SphereRobot
from sphererobot.floor import Floor
from sphererobot.params import PARAM_NAMES

HEAVY = RobotParams.paper().replace(moving_mass=0.35, shell_inertia=(0.45, 0.42, 0.40),
                                    rolling_damping=0.05, motor_damping=0.01)


def _random_state(robot: SphereRobot, rng) -> np.ndarray:
    p = robot.params
    q = rng.normal(size=4)
    return robot.state_from_rotation(
        q, position=rng.normal(size=2), d=rng.uniform(p.rail_min, p.rail_max, 4),
        omega_body=rng.normal(size=3), d_dot=0.2 * rng.normal(size=4))


def test_param_vector__round_trips_every_field():
    p = RobotParams.prototype().replace(shell_inertia=(0.011, 0.012, 0.013), gravity=9.7)
    v = p.to_vector()
    assert v.shape == (len(PARAM_NAMES),) == (14,)
    assert RobotParams.from_vector(v) == p
    assert dict(zip(RobotParams.param_names, v))["inertia_yy"] == 0.012
    with pytest.raises(ValueError, match="14 entries"):
        RobotParams.from_vector(v[:-1])
    with pytest.raises(ValueError, match="moving_mass"):
        RobotParams.from_vector(np.where(np.arange(14) == 1, -1.0, v))


def test_model_params__are_the_robot_fields_then_the_floor():
    robot = SphereRobot(RobotParams.paper(), floor=Floor(slope_deg=10, heading_deg=90))
    assert robot.param_names == (*PARAM_NAMES, "slope", "slope_heading")
    np.testing.assert_allclose(robot.p_default[-2:], np.radians([10, 90]))
    assert robot.f.size_in(2) == (16, 1) and robot.F.name_in() == ["x0", "tau", "dt", "p"]


@pytest.mark.parametrize("orientation", ["quaternion", "euler"])
def test_second_design_through_p__equals_a_model_built_for_it(orientation):
    rng = np.random.default_rng(3)
    base = SphereRobot(RobotParams.paper(), orientation)
    other = SphereRobot(HEAVY, orientation)
    for _ in range(5):
        x = _random_state(base, rng)
        tau = rng.uniform(-2, 2, 4)
        got = np.array(base.f(x, tau, other.p_default), dtype=float)
        want = np.array(other.f(x, tau), dtype=float)
        assert np.abs(got - want).max() <= 1e-12 * max(1.0, np.abs(want).max())
        # ... and really differs from the base design's (the check can fail).
        assert np.abs(got - np.array(base.f(x, tau), dtype=float)).max() > 1e-3
        for name in ("energy", "holding_torque", "rolling_residual"):
            a = np.array(getattr(base, name)(x, other.p_default), dtype=float)
            b = np.array(getattr(other, name)(x), dtype=float)
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12, err_msg=name)


def test_default_p__keeps_every_existing_call_working(robot):
    x = robot.state_from_rotation(np.eye(3), d=[0.2, 0.4, 0.6, 0.8], omega_body=[0.1, 0, 0])
    explicit = np.array(robot.F(x, [1, 0, 0, 0], 0.05, robot.p_default))
    np.testing.assert_array_equal(np.array(robot.F(x, [1, 0, 0, 0], 0.05)), explicit)
    np.testing.assert_array_equal(
        np.array(robot.F(x0=x, tau=[1, 0, 0, 0], dt=0.05)["xf"]), explicit)
    mapped = np.array(robot.energy.map(3)(np.tile(x[:, None], 3)))
    np.testing.assert_allclose(mapped, float(robot.energy(x)), rtol=1e-15)
    assert isinstance(robot.f, ca.Function)


def test_planner_for_a_second_design__solves_it_without_a_rebuild_or_a_compile(robot):
    task = RollTask(target=(1.0, 0.5), horizon=4.0, intervals=20)
    planner = build_planner(robot, task)
    reset_compile_stats()
    lighter = RobotParams.paper().replace(moving_mass=0.3, torque_limit=4.0, rail_max=0.95)
    via_params = planner.solve(params=lighter)
    assert compile_stats()["compiled"] == 0
    direct = build_planner(SphereRobot(lighter), task).solve()
    assert compile_stats()["compiled"] == 0  # the same structure: the cached library
    assert via_params.success and direct.success
    assert via_params.robot_params == lighter
    assert via_params.result.cost == pytest.approx(direct.result.cost, rel=1e-7)
    np.testing.assert_allclose(via_params.result.u, direct.result.u, atol=1e-6)
    # The design's own bounds were used: its torque limit, not the built robot's 5 N m.
    assert np.abs(via_params.result.u).max() <= 4.0 + 1e-7
    own = planner.solve()
    assert abs(own.result.cost - via_params.result.cost) > 1e-3 * own.result.cost


def test_planner_on_a_slope__uses_the_floor_given_at_solve_time(robot):
    task = RollTask(target=(1.0, 0.0), horizon=4.0, intervals=20)
    planner = build_planner(robot, task)
    slope = Floor(slope_deg=2.0, heading_deg=180.0)  # downhill is -x: the roll climbs
    uphill = planner.solve(floor=slope)
    assert uphill.success and uphill.floor == slope
    # Replayed by cvodes on that slope it arrives; on the level floor it overshoots.
    on_slope = replay(uphill, tol=1e-10)
    flat = replay(dataclasses.replace(uphill, floor=Floor()), tol=1e-10)
    assert on_slope["miss_to_target_m"] < 1e-3
    assert flat["miss_to_target_m"] > 0.02


def test_tracker__predictor_params_set_apart_from_the_plant(robot):
    tracker = build_tracker(robot, TrackingSpec(intervals=10, dt=0.05))
    ref = circle(0.6, speed=0.3)
    heavy = RobotParams.paper().replace(moving_mass=0.3, shell_mass=1.2)
    matched = track(tracker, ref, duration=1.5, plant_params=heavy, predictor_params=heavy)
    nominal = track(tracker, ref, duration=1.5, plant_params=heavy)
    built = track(build_tracker(SphereRobot(heavy), TrackingSpec(intervals=10, dt=0.05)), ref,
                  duration=1.5)
    assert matched.params == heavy.to_dict() and nominal.params == robot.params.to_dict()
    np.testing.assert_allclose(matched.tau, built.tau, atol=1e-8)
    assert np.abs(matched.tau - nominal.tau).max() > 1e-3


def test_tracker__refuses_a_second_thread_while_running(short_tracker):
    tracker = short_tracker  # TrackingSpec(intervals=10): the lock is released below
    errors = []
    tracker.lock.acquire()  # as a run in another thread holds it
    try:
        def other():
            try:
                track(tracker, circle(0.6), duration=0.2)
            except RuntimeError as exc:
                errors.append(str(exc))
        th = threading.Thread(target=other)
        th.start()
        th.join(60)
    finally:
        tracker.lock.release()
    assert errors and "another thread" in errors[0]


def test_robot_planner_tracker__pickle_as_recipes_and_work_in_another_process(tmp_path):
    robot = SphereRobot(HEAVY, floor=Floor(slope_deg=1.0))
    task = RollTask(target=(0.5, 0.0), horizon=3.0, intervals=15)
    planner = build_planner(robot, task)
    tracker = build_tracker(robot, TrackingSpec(intervals=10))
    blob = tmp_path / "objects.pkl"
    blob.write_bytes(pickle.dumps((robot, planner, tracker)))
    here = planner.solve()
    code = textwrap.dedent(f"""
        import pickle, json, sys
        import numpy as np
        from ocp.compile import compile_stats
        robot, planner, tracker = pickle.loads(open({str(blob)!r}, "rb").read())
        plan = planner.solve()
        x = robot.state_from_rotation(np.eye(3), d=[0.2, 0.4, 0.6, 0.8])
        print(json.dumps({{"cost": plan.result.cost, "slope": robot.floor.slope_deg,
                          "m": robot.params.moving_mass, "spec_n": tracker.spec.intervals,
                          "compiled": compile_stats()["compiled"],
                          "f": np.array(robot.f(x, [0.1, 0, 0, 0])).ravel().tolist()}}))
    """)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=600, check=True)
    import json
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    x = robot.state_from_rotation(np.eye(3), d=[0.2, 0.4, 0.6, 0.8])
    assert out["slope"] == 1.0 and out["m"] == HEAVY.moving_mass and out["spec_n"] == 10
    assert out["compiled"] == 0  # rebuilt from this machine's cache
    assert out["cost"] == pytest.approx(here.result.cost, rel=1e-9)
    np.testing.assert_allclose(out["f"], np.array(robot.f(x, [0.1, 0, 0, 0])).ravel(),
                               rtol=1e-14)
