"""``sphererobot plan``: plan the four motor torques for a rest-to-rest roll and plot it.

Writes ``plan.json`` (:meth:`~ocp.rolling.planning.Plan.to_json`), ``plan.npz`` (the
:class:`~ocp.result.OcpResult`) and ``plan.png``. A failed solve says why on one line, still
writes what it has, and exits with code 1; bad flags exit with code 2.
"""

from __future__ import annotations

import dataclasses
import logging
import sys
from pathlib import Path

from sphererobot.cli import add_common, choice, floats, positive, positive_int, write_json

__all__ = ["add_plan", "run_plan"]

log = logging.getLogger(__name__)

# The planner's solver names, repeated here so that building the parser does not import the
# optimisation layer; a test holds them equal to ``PLAN_SOLVERS``.
SOLVER_CHOICES = ("ipopt", "sqp-hpipm", "fatrop", "ipopt-exact")
DEFAULT_HORIZON = 4.0  # [s]


def add_plan(sub) -> None:
    """Register ``sphererobot plan``."""
    p = sub.add_parser(
        "plan", help="plan motor torques for a rest-to-rest roll to a target",
        description="Plan the four motor torques that roll the robot from rest at the origin "
                    "to rest at --to, in a given time or in minimum time, with every mass "
                    "inside its rail range and |tau_i| <= the torque limit. The quaternion "
                    "state form is used (the Euler form is singular at the rest pose).")
    p.add_argument("--to", required=True, type=floats(2, "--to"), metavar="X,Y",
                   help="target of the centre [m]")
    timing = p.add_mutually_exclusive_group()
    timing.add_argument("--horizon", type=positive("--horizon"), metavar="T",
                        help=f"duration [s] (default {DEFAULT_HORIZON:g})")
    timing.add_argument("--minimum-time", action="store_true",
                        help="minimise the duration instead of fixing it")
    p.add_argument("--intervals", type=positive_int("--intervals"), default=40, metavar="N",
                   help="shooting intervals (default 40)")
    p.add_argument("--substeps", type=positive_int("--substeps"), default=None, metavar="K",
                   help="RK4 sub-steps per interval (default: a quarter of the robot's time "
                        "scale sqrt(R/g) or finer, at least 2; 2 for the paper preset)")
    p.add_argument("--through", type=floats(2, "--through"), action="append", default=[],
                   metavar="X,Y", help="a waypoint of the centre [m]; repeat for more")
    add_common(p)
    p.add_argument("--solver", type=choice("solver", SOLVER_CHOICES), default="ipopt",
                   help="solver set-up (default: ipopt, Gauss-Newton with a compiled step)")
    p.add_argument("--no-slip", action="store_true",
                   help="require |F_t| <= mu N and N > 0 at the nodes")
    p.add_argument("--rail-range", type=floats(2, "--rail-range"), metavar="LO,HI",
                   help="planning range of the masses along their rails [m] "
                        "(default: the preset's rail range)")
    p.add_argument("--torque-limit", type=positive("--torque-limit"), metavar="T",
                   help="|tau_i| bound [N m] (default: the preset's)")
    p.add_argument("--verify", action="store_true",
                   help="replay the torques through a cvodes simulation and report the miss")
    p.set_defaults(run=run_plan)


def _task(args, params):
    from .rolling.planning import RollTask

    if args.rail_range is not None:
        lo, hi = args.rail_range
        if not params.rail_min <= lo < hi <= params.rail_max:
            raise ValueError(f"--rail-range {lo:g},{hi:g} must satisfy rail_min={params.rail_min:g}"
                             f" <= LO < HI <= rail_max={params.rail_max:g} m")
    return RollTask(
        target=tuple(args.to), horizon=args.horizon or DEFAULT_HORIZON,
        minimum_time=args.minimum_time, intervals=args.intervals, substeps=args.substeps,
        waypoints=tuple(tuple(w) for w in args.through),
        rail_range=tuple(args.rail_range) if args.rail_range is not None else None,
        torque_limit=args.torque_limit, no_slip=args.no_slip)


def _verify(plan) -> dict:
    from .rolling.planning import replay

    try:
        return replay(plan)
    except RuntimeError as exc:
        # cvodes can give up on the torques of a failed plan; say so instead of a traceback.
        if plan.success:
            raise
        return {"error": " ".join(str(exc).split())}


def run_plan(args) -> int:
    import time

    from sphererobot import RobotParams, SphereRobot

    from .rolling.planning import build_planner
    from .rolling.plots import save_plan_figure

    params = RobotParams.preset(args.preset)
    task = _task(args, params)
    robot = SphereRobot(params, "quaternion")
    start = time.perf_counter()
    planner = build_planner(robot, task, args.solver)
    build_s = time.perf_counter() - start
    plan = planner.solve()
    if args.verify:
        plan = dataclasses.replace(plan, verify=_verify(plan))

    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    data = plan.to_json() | {"solver": args.solver, "preset": args.preset,
                             "build_time_s": build_s}
    write_json(out / "plan.json", data)
    plan.result.save(out / "plan.npz")
    save_plan_figure(plan, out / "plan.png", robot=robot)

    r = plan.result
    print(f"plan {'succeeded' if r.success else 'FAILED'}: status {r.status}, "
          f"{r.iterations} iterations, solve {r.solve_time_s:.3g} s (build {build_s:.3g} s), "
          f"objective {r.cost:.6g}, horizon {r.horizon:.4g} s, {task.intervals} intervals, "
          f"solver {args.solver}")
    if plan.verify:
        v = plan.verify
        if "error" in v:
            print(f"verify: replay failed: {v['error']}")
        else:
            print(f"verify: replayed end ({v['end_m'][0]:.6g}, {v['end_m'][1]:.6g}) m, "
                  f"miss to target {v['miss_to_target_m']:.3g} m, "
                  f"miss to plan {v['miss_to_plan_m']:.3g} m, "
                  f"max deviation {v['max_deviation_m']:.3g} m"
                  + (f", stopped: {v['stop_reason']}" if v["stop_reason"] else ""))
            if v["miss_to_plan_m"] > 1e-2 or v["stop_reason"]:
                print("warning: open loop the replay leaves the plan (the roll is sensitive to "
                      "small errors); try more --substeps or --intervals, or track the plan "
                      "with feedback (sphererobot mpc)")
    print(f"wrote {out / 'plan.json'}, {out / 'plan.npz'}, {out / 'plan.png'}")
    if not r.success:
        print(f"error: {' '.join(plan.message.split())}", file=sys.stderr)
        return 1
    return 0

