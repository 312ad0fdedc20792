"""Regenerate the stored reference runs: ``python tests/data/make_reference_runs.py``.

Three small runs, each a function that ``tests/test_reference_runs.py`` calls again and
compares with the stored arrays tightly (the figures are far below what a plausible bug moves:
a wrong factor in a Jacobian, a swapped weight, a constraint one node late):

- ``simulation.npz``: the paper's robot released with one mass off balance, 1 s, cvodes;
- ``plan.npz``: a 0.5 m roll through a waypoint in 2 s (N = 10) with IPOPT, and its cvodes
  replay;
- ``mpc.npz``: 0.5 s of real-time-iteration tracking of a line against the nominal plant, with
  the default controller (the condensed C iteration); ``mpc_hpipm.npz`` the same with HPIPM.

Regenerate only after a change that is meant to move these numbers, and say why in the commit.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent


def simulation_run() -> dict[str, np.ndarray]:
    from sphererobot import RobotParams, SphereRobot, simulate

    robot = SphereRobot(RobotParams.paper())
    x0 = robot.state_from_rotation(np.eye(3), d=[0.35, 0.5, 0.55, 0.5],
                                   omega_body=(0.1, 0.0, 0.05))
    result = simulate(robot, x0, "hold", np.linspace(0.0, 1.0, 51))
    return {"t": result.t, "x": result.x, "u": result.u, "energy": result.energy}


def plan_run() -> dict[str, np.ndarray]:
    from ocp.rolling import RollTask, build_planner, replay
    from sphererobot import RobotParams, SphereRobot

    robot = SphereRobot(RobotParams.paper())
    task = RollTask(target=(0.5, 0.0), waypoints=((0.25, 0.05),), horizon=2.0, intervals=10)
    plan = build_planner(robot, task).solve()
    rep = replay(plan)
    return {"t": plan.result.t, "x": plan.result.x, "u": plan.result.u,
            "cost": np.array(plan.result.cost), "success": np.array(plan.result.success),
            "replay_end_m": np.array(rep["end_m"]),
            "replay_max_deviation_m": np.array(rep["max_deviation_m"])}


def mpc_run(qp: str = "auto") -> dict[str, np.ndarray]:
    from ocp.rolling.references import line
    from ocp.rolling.tracking import TrackingSpec, build_tracker, track
    from sphererobot import RobotParams, SphereRobot

    robot = SphereRobot(RobotParams.paper())
    tracker = build_tracker(robot, TrackingSpec(intervals=10, qp=qp))
    result = track(tracker, line(1.0, speed=0.4, ramp=0.5), duration=0.5)
    return {"t": result.t, "x": result.x, "u": result.tau, "position": result.position,
            "reference": result.reference, "success": result.success}


def mpc_hpipm_run() -> dict[str, np.ndarray]:
    return mpc_run("hpipm")


RUNS = {"simulation": simulation_run, "plan": plan_run, "mpc": mpc_run,
        "mpc_hpipm": mpc_hpipm_run}


def main() -> None:
    for name, run in RUNS.items():
        np.savez(HERE / f"{name}.npz", **run())
        print(f"wrote {HERE / f'{name}.npz'}")


if __name__ == "__main__":
    main()
