"""``sphererobot mpc`` (closed-loop tracking in simulation) and ``sphererobot demo``."""

from __future__ import annotations

import argparse
import dataclasses
import logging
import time
from pathlib import Path

from sphererobot.cli import (
    add_common,
    choice,
    floats,
    number,
    positive,
    positive_int,
    write_json,
)

__all__ = ["add_demo", "add_mpc", "run_demo", "run_mpc"]

log = logging.getLogger(__name__)

PATHS = ("line", "circle", "figure8")


def _path_arg(text: str) -> str:
    if text in PATHS or text.endswith(".csv"):
        return text
    raise argparse.ArgumentTypeError(
        f"unknown path {text!r}; allowed: {', '.join(PATHS)} or a FILE.csv of x,y waypoints")


def _push_arg(text: str) -> list[float]:
    values = floats(3, "--push")(text)
    if values[0] < 0:
        raise argparse.ArgumentTypeError(f"--push time {values[0]} must be >= 0")
    return values


def add_mpc(sub) -> None:
    """Register ``sphererobot mpc``."""
    p = sub.add_parser(
        "mpc", help="track a path in closed loop with MPC against a simulated plant",
        description="Track a reference path with model-predictive control. The plant is a "
                    "cvodes simulation of the robot with its own parameters (--mismatch), "
                    "measurement noise (--noise) and a push (--push); masses stop at their "
                    "rail ends in the plant.")
    p.add_argument("--path", type=_path_arg, default="figure8",
                   help="line, circle, figure8, or FILE.csv of x,y waypoints (default figure8)")
    p.add_argument("--radius", type=positive("--radius"), default=0.6,
                   help="circle radius / figure-eight half-width [m] (default 0.6)")
    p.add_argument("--speed", type=positive("--speed"), default=0.3,
                   help="speed along the path after a 1 s ramp [m/s] (default 0.3)")
    p.add_argument("--duration", type=positive("--duration"), default=10.0, help="[s]")
    p.add_argument("--rate", type=positive("--rate"), default=20.0, metavar="HZ",
                   help="control rate (default 20 Hz)")
    p.add_argument("--horizon", type=positive_int("--horizon"), default=20, metavar="N",
                   help="prediction intervals (default 20)")
    p.add_argument("--scheme", type=choice("scheme", ("rti", "full")), default="rti",
                   help="rti: one SQP step per period; full: solve to tolerance")
    p.add_argument("--mismatch", type=number("--mismatch", above=-0.5, below=1.0), default=0.0,
                   metavar="F",
                   help="plant parameters off by this fraction (masses, inertia, radius, "
                        "damping), e.g. 0.1")
    p.add_argument("--noise", type=number("--noise", at_least=0.0), default=0.0, metavar="SIGMA",
                   help="measurement noise on x, y and the mass distances [m]")
    p.add_argument("--push", type=_push_arg, metavar="T,FX,FY",
                   help="a 0.1 s horizontal push on the centre at time T [s, N, N]")
    p.add_argument("--seed", type=int, default=0, help="noise seed")
    add_common(p)
    p.set_defaults(run=run_mpc)


def _reference(args, params):
    from .rolling import references as refs

    if args.path == "line":
        return refs.line(length=args.speed * args.duration + 1.0, speed=args.speed)
    if args.path == "circle":
        return refs.circle(args.radius, speed=args.speed)
    if args.path == "figure8":
        return refs.figure_eight(args.radius, speed=args.speed)
    return refs.from_csv(Path(args.path), speed=args.speed)


def track_and_save(*, params, reference, duration, rate, horizon, scheme, mismatch, noise,
                   push, seed, out: Path, progress: bool | None = None):
    """Build the tracker, run the closed loop, write ``mpc.json``, ``mpc.npz`` and figures."""
    from sphererobot import SphereRobot

    from .rolling.tracking import TrackingSpec, build_tracker, mismatched, track
    from .rolling.tracking_plots import save_tracking_figures

    robot = SphereRobot(params, "quaternion")
    start = time.perf_counter()
    tracker = build_tracker(robot, TrackingSpec(intervals=horizon, dt=1.0 / rate,
                                                scheme=scheme))
    build_s = time.perf_counter() - start
    plant_params = mismatched(params, mismatch) if mismatch else params
    result = track(tracker, reference, duration=duration, plant_params=plant_params,
                   noise=noise, push=tuple(push) if push else None, seed=seed,
                   progress=progress)
    out.mkdir(parents=True, exist_ok=True)
    result.save(out / "mpc.json")
    result.save(out / "mpc.npz")
    save_tracking_figures(result, out)
    return result, build_s


def run_mpc(args) -> int:
    from sphererobot import RobotParams

    params = RobotParams.preset(args.preset)
    reference = _reference(args, params)
    result, build_s = track_and_save(
        params=params, reference=reference, duration=args.duration, rate=args.rate,
        horizon=args.horizon, scheme=args.scheme, mismatch=args.mismatch, noise=args.noise,
        push=args.push, seed=args.seed, out=args.out)
    m = result.metrics()
    print(f"tracked {reference.name} for {result.t[-1]:.3g} s ({args.scheme}, built in "
          f"{build_s:.1f} s): RMS error {1e3 * m['rms_tracking_error_m']:.1f} mm, max "
          f"{1e3 * m['max_tracking_error_m']:.1f} mm; step time median "
          f"{1e3 * m['step_time_median_s']:.2f} ms, p95 {1e3 * m['step_time_p95_s']:.2f} ms, "
          f"max {1e3 * m['step_time_max_s']:.2f} ms; solver failures {m['solver_failures']}")
    if result.stopped_early:
        print("stopped early: the files hold the run so far")
    print(f"wrote {args.out}")
    return 0


def add_demo(sub) -> None:
    """Register ``sphererobot demo``."""
    p = sub.add_parser(
        "demo", help="plan a roll, then track a figure-eight under mismatch, with plots",
        description="The toolkit in one command: plan a rest-to-rest roll to (1.5, 0.5) m in "
                    "4 s and check it against a cvodes replay, then track a figure-eight for "
                    "12 s with MPC against a plant whose parameters are 10 %% off. Writes "
                    "DIR/plan/ and DIR/mpc/.")
    p.add_argument("--out", required=True, type=Path, help="folder for the files written")
    p.add_argument("--duration", type=positive("--duration"), default=12.0,
                   help="length of the tracking run [s] (default 12)")
    p.set_defaults(run=run_demo, preset="paper")


def run_demo(args) -> int:
    from sphererobot import RobotParams, SphereRobot

    from .rolling import references
    from .rolling.planning import RollTask, build_planner, replay
    from .rolling.plots import save_plan_figure

    out: Path = args.out
    params = RobotParams.paper()
    robot = SphereRobot(params, "quaternion")
    t0 = time.perf_counter()
    task = RollTask(target=(1.5, 0.5), horizon=4.0)
    plan = build_planner(robot, task).solve()
    plan_dir = out / "plan"
    plan_dir.mkdir(parents=True, exist_ok=True)
    verify = replay(plan) if plan.success else {}
    plan = dataclasses.replace(plan, verify=verify)
    write_json(plan_dir / "plan.json", plan.to_json())
    plan.result.save(plan_dir / "plan.npz")
    save_plan_figure(plan, plan_dir / "plan.png", robot=robot)
    r = plan.result
    print(f"plan: {r.status} in {r.iterations} iterations, {r.solve_time_s:.3f} s; "
          f"objective {r.cost:.4g}" + (f"; replay misses the target by "
                                       f"{verify['miss_to_target_m']:.2e} m" if verify else ""))
    if not plan.success:
        print(f"error: {plan.message}")
        return 1
    reference = references.figure_eight(0.6, speed=0.3)
    result, build_s = track_and_save(
        params=params, reference=reference, duration=args.duration, rate=20.0, horizon=20,
        scheme="rti", mismatch=0.1, noise=1e-3, push=None, seed=0, out=out / "mpc")
    m = result.metrics()
    print(f"mpc: figure-eight {result.t[-1]:.3g} s with 10 % mismatch and 1 mm noise: RMS "
          f"{1e3 * m['rms_tracking_error_m']:.1f} mm, max {1e3 * m['max_tracking_error_m']:.1f}"
          f" mm, step median {1e3 * m['step_time_median_s']:.2f} ms, failures "
          f"{m['solver_failures']}")
    print(f"demo done in {time.perf_counter() - t0:.1f} s; wrote {out}/plan and {out}/mpc")
    return 0
