"""MuJoCo as an independent plant (issue 13): our Plant and MuJoCo side by side.

Run: ``python benchmarks/mujoco.py [--duration 10]`` (needs the ``mujoco`` extra).

Rows, paper preset unless said: open loop, the same torques (a rail servo computed on the
Plant's state) on the Plant and on MuJoCo for 2 s, paper and prototype presets; closed loop,
the RTI tracker (20 Hz, N = 20) on the circle, the figure-eight (radius 0.6 m, 0.3 m/s) and
the benchmark path (the MPC benchmark's set-up: rails 0.01-0.9 m, 5 N m), 10 s, on the Plant
and on MuJoCo; a 3 N push along +x for 0.2 s at 3 s on the circle, which drives two masses
into their stops, on the Plant with the momentum-keeping stop, on the Plant with the older
stop (rail speed zeroed, the impulse on the shell neglected) and on MuJoCo; the circle on
floors of friction 0.1 and 0.05 (slip from rest); a plan (1 m in 4 s) replayed open loop in
MuJoCo; MuJoCo's point-mass inertia raised 10^4 times (taken off the shell, so the robot's
inertia is unchanged) against the default; the plants' wall time per control period.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import time
from pathlib import Path

# Run as a script, this file's folder leads sys.path, and its name would shadow MuJoCo's.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import numpy as np  # noqa: E402

from ocp.rolling import RollTask, build_planner, replay  # noqa: E402
from ocp.rolling.planning import rest_state  # noqa: E402
from ocp.rolling.references import (  # noqa: E402
    PathReference,
    benchmark_path,
    circle,
    figure_eight,
)
from ocp.rolling.tracking import (  # noqa: E402
    Tracker,
    TrackingSpec,
    build_tracker,
    run_tracking_loop,
)
from sphererobot import RobotParams, SphereRobot  # noqa: E402
from sphererobot.mujoco import MujocoPlant, replay_mujoco  # noqa: E402
from sphererobot.plant import Plant  # noqa: E402

PUSH = (3.0, 3.0, 0.0)  # [s, N, N]
PUSH_DURATION = 0.2  # [s]


def closed_loop(tracker: Tracker, reference: PathReference, plant, duration: float,
                push=None) -> dict:
    """The tracker on ``plant``: error, positions, failures, wall time per period."""
    robot = tracker.robot
    x0 = rest_state(robot, rail_range=tracker.rail_range)
    plant.reset()
    plant_time = []

    def plant_step(x, u, t, dt):
        on = push is not None and push[0] <= t + 1e-9 < push[0] + PUSH_DURATION
        t0 = time.perf_counter()
        out = plant.step(x, u, dt, (push[1], push[2]) if on else (0.0, 0.0))
        plant_time.append(time.perf_counter() - t0)
        return out

    loop = run_tracking_loop(
        tracker, reference, predictor_params=robot.params, x0=x0,
        steps=int(round(duration / tracker.spec.dt)), plant_step=plant_step,
        measure=lambda x: np.array(x, dtype=float), label="closed loop", progress=False)
    error = np.linalg.norm(loop.x[:, 4:6] - reference.position(loop.t), axis=1)
    return {"position": loop.x[:, 4:6], "rms_m": float(np.sqrt(np.mean(error**2))),
            "max_m": float(error.max()), "failures": int(np.sum(~loop.success)),
            "impacts": int(plant.impacts), "plant_period_ms": 1e3 * float(np.median(plant_time)),
            **({"slip_time_s": plant.slip_time, "max_slip_speed_m_s": plant.max_slip_speed}
               if isinstance(plant, MujocoPlant) else {})}


def open_loop(preset: str, seconds: float = 2.0) -> dict:
    """Plant and MuJoCo under the same torques: a rail servo computed on the Plant's state."""
    params = RobotParams.preset(preset)
    robot = SphereRobot(params, "quaternion")
    plant, mj = Plant(robot, tol=1e-10), MujocoPlant(params)
    x = y = rest_state(robot)
    mid, span, omega = 0.5 * (params.rail_min + params.rail_max), params.rail_max - \
        params.rail_min, 10.0
    worst = 0.0
    for k in range(int(round(seconds / 0.05))):
        d_ref = mid + 0.3 * span * np.array([1.0, -2 / 3, 1 / 3, -2 / 3]) * math.sin(0.3 * k)
        servo = params.moving_mass * (omega**2 * (d_ref - x[6:10]) - 2 * omega * x[13:17])
        tau = np.asarray(robot.holding_torque(x), dtype=float).ravel() + \
            params.pulley_radius * servo
        x, y = plant.step(x, tau, 0.05), mj.step(y, tau, 0.05)
        worst = max(worst, float(np.max(np.abs(x[4:6] - y[4:6]))))
    return {"max_position_difference_m": worst, "rolled_m": float(np.hypot(*x[4:6])),
            "max_state_difference": float(np.max(np.abs(x - y)))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=10.0, help="closed-loop runs [s]")
    args = parser.parse_args()
    logging.disable(logging.WARNING)
    start = time.perf_counter()
    record: dict = {"open_loop": {}, "closed_loop": {}, "push": {}, "friction": {}}
    print("open loop, same torques, 2 s: largest |x, y| difference Plant - MuJoCo")
    for preset in ("paper", "prototype"):
        r = record["open_loop"][preset] = open_loop(preset)
        print(f"  {preset:10s} {r['max_position_difference_m']:.1e} m "
              f"(rolled {r['rolled_m']:.3f} m; state {r['max_state_difference']:.1e})")

    robot = SphereRobot(RobotParams.paper(), "quaternion")
    tracker = build_tracker(robot, TrackingSpec())
    bench = build_tracker(robot, TrackingSpec(rail_range=(0.01, 0.9), torque_limit=5.0))
    print(f"\nclosed loop, RTI, {args.duration:g} s: RMS / max error, failures, plant ms/period")
    cases = [("circle", tracker, circle(0.6, speed=0.3)),
             ("figure8", tracker, figure_eight(0.6, speed=0.3)),
             ("benchmark", bench, benchmark_path())]
    for name, trk, ref in cases:
        runs = {"plant": closed_loop(trk, ref, Plant(robot, tol=1e-10), args.duration),
                "mujoco": closed_loop(trk, ref, MujocoPlant(robot.params), args.duration)}
        apart = float(np.max(np.linalg.norm(runs["plant"]["position"]
                                            - runs["mujoco"]["position"], axis=1)))
        for which, r in runs.items():
            print(f"  {name:9s} {which:7s} {1e3 * r['rms_m']:6.2f} / {1e3 * r['max_m']:6.1f} mm,"
                  f" {r['failures']} failures, {r['plant_period_ms']:5.1f} ms")
        print(f"  {name:9s} paths apart by at most {apart:.1e} m")
        record["closed_loop"][name] = {k: {kk: vv for kk, vv in v.items() if kk != "position"}
                                       for k, v in runs.items()} | {"apart_m": apart}

    print(f"\npush {PUSH[1]:g} N along +x for {PUSH_DURATION:g} s at {PUSH[0]:g} s, circle")
    runs = {"plant (momentum stop)": closed_loop(tracker, cases[0][2], Plant(robot, tol=1e-10),
                                                 args.duration, PUSH),
            "plant (older stop)": closed_loop(tracker, cases[0][2],
                                              Plant(robot, tol=1e-10, end_stop="rail"),
                                              args.duration, PUSH),
            "mujoco": closed_loop(tracker, cases[0][2], MujocoPlant(robot.params),
                                  args.duration, PUSH)}
    for name, r in runs.items():
        apart = float(np.max(np.linalg.norm(r["position"] - runs["mujoco"]["position"], axis=1)))
        print(f"  {name:22s} RMS {1e3 * r['rms_m']:5.1f} mm, {r['impacts']} impacts, apart from"
              f" MuJoCo by at most {apart:.1e} m")
        record["push"][name] = {k: v for k, v in r.items() if k != "position"} | {
            "apart_m": apart}

    print("\nlow friction, circle from rest")
    for mu in (0.1, 0.05):
        r = closed_loop(tracker, cases[0][2], MujocoPlant(robot.params, friction=mu),
                        args.duration)
        print(f"  mu = {mu:4g}: slips {1e3 * r['slip_time_s']:.0f} ms (up to "
              f"{1e2 * r['max_slip_speed_m_s']:.1f} cm/s), RMS {1e3 * r['rms_m']:.1f} mm, "
              f"{r['failures']} failures")
        record["friction"][str(mu)] = {k: v for k, v in r.items() if k != "position"}

    plan = build_planner(robot, RollTask(target=(1.0, 0.0), horizon=4.0)).solve()
    t0 = time.perf_counter()
    rep = replay_mujoco(plan.start, plan.result.t, plan.result.u, plan.robot_params)
    replay_s = time.perf_counter() - t0
    miss = float(np.linalg.norm(rep.position[-1] - np.asarray(plan.task.end_point)))
    record["plan_replay"] = {"miss_mujoco_m": miss, "miss_cvodes_m":
                             replay(plan)["miss_to_target_m"], "replay_s": replay_s,
                             "slip_time_s": rep.slip_time, "impacts": rep.impacts}
    print(f"\nplan 1 m in 4 s replayed in MuJoCo: misses the target by {miss:.1e} m "
          f"(cvodes on our model: {record['plan_replay']['miss_cvodes_m']:.1e} m), "
          f"{replay_s:.2f} s")

    base = MujocoPlant(robot.params)
    heavy = MujocoPlant(robot.params, point_inertia=1e-2 * min(robot.params.shell_inertia))
    x = y = rest_state(robot)
    tau = np.asarray(robot.holding_torque(x), dtype=float).ravel() + [0.0, 0.3, -0.2, 0.1]
    for _ in range(40):
        x, y = base.step(x, tau, 0.05), heavy.step(y, tau, 0.05)
    record["point_inertia_effect_m"] = float(np.max(np.abs(x[4:6] - y[4:6])))
    print(f"point-mass inertia 1e-6 -> 1e-2 of the shell's (compensated): paths differ by "
          f"{record['point_inertia_effect_m']:.1e} m over 2 s")
    print("\n" + json.dumps(record, indent=1, default=float))
    print(f"\ntotal benchmark time {time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    main()
