"""Slopes and obstacles: the climbing figures of the presets and the cost of terrain in a plan.

Run: ``python benchmarks/terrain.py [--repeats 5] [--no-capability]``. Prints

1. for the paper preset and the prototype: the static holding bound ``asin(delta / R)`` (the
   centre of mass must sit above the contact point) and what planning reaches: the steepest
   slope held still from rest (a plan that ends at rest on the spot) and the steepest climbed
   from rest (rest to rest, a robot's diameter uphill in 6 s), by bisection
   (:func:`ocp.rolling.capability.capability`, 5 halvings);
2. the speed target of issue 10: the reference plan (paper preset, rest to rest from the
   origin to (2, 0) m in 4 s, N = 40) on a level, empty floor against the same plan on a
   3 degree slope (downhill heading 30 deg) with 3 obstacles, one of them across the straight
   line: the median solve time of ``--repeats`` solves each, and their ratio (target <= 2).
"""

from __future__ import annotations

import argparse
import statistics

from ocp.rolling.capability import CapabilityOptions, capability
from ocp.rolling.planning import RollTask, build_planner
from ocp.rolling.terrain import Obstacle, clearance
from sphererobot import RobotParams, SphereRobot
from sphererobot.floor import Floor

OBSTACLES = (Obstacle(x=1.0, y=1.05, radius=0.1), Obstacle(x=1.2, y=-1.4, radius=0.1),
             Obstacle(x=2.6, y=1.4, radius=0.1))
SLOPE = Floor(slope_deg=3.0, heading_deg=30.0)


def solve_times(floor: Floor, obstacles, repeats: int) -> tuple[float, int, bool, float]:
    p = RobotParams.paper()
    robot = SphereRobot(p, "quaternion", floor=floor)
    planner = build_planner(robot, RollTask(target=(2.0, 0.0), horizon=4.0, intervals=40,
                                            obstacles=obstacles))
    plans = [planner.solve() for _ in range(repeats)]
    r = plans[-1].result
    ix, iy = robot.index("x"), robot.index("y")
    gap = clearance(obstacles, r.x[:, [ix, iy]], p.radius).min() if obstacles else float("nan")
    return (statistics.median(pl.result.solve_time_s for pl in plans), r.iterations,
            r.success, gap)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--no-capability", action="store_true", help="skip the climbing figures")
    args = ap.parse_args()
    if not args.no_capability:
        print("| preset | static holding bound [deg] | held, planned [deg] | climbed, planned "
              "[deg] |")
        print("|---|---|---|---|")
        for preset in ("paper", "prototype"):
            cap = capability(RobotParams.preset(preset), CapabilityOptions(
                horizons=(4.0,), speeds=(0.3,), bisection_steps=5))
            print(f"| {preset} | {cap.holding_bound_deg:.2f} | {cap.hold_deg:.2f} | "
                  f"{cap.climb_deg:.2f} ({cap.climb_distance_m:g} m) |", flush=True)
    flat = solve_times(Floor(), (), args.repeats)
    rough = solve_times(SLOPE, OBSTACLES, args.repeats)
    print("\n| plan (2 m in 4 s, N = 40) | solve [s] | iterations | success | least clearance "
          "[m] |")
    print("|---|---|---|---|---|")
    print(f"| level, no obstacles | {flat[0]:.3g} | {flat[1]} | {flat[2]} | - |")
    print(f"| 3 deg slope, 3 obstacles | {rough[0]:.3g} | {rough[1]} | {rough[2]} | "
          f"{rough[3]:.2g} |")
    print(f"\nratio {rough[0] / flat[0]:.2f} (target <= 2)")


if __name__ == "__main__":
    main()
