"""Command-line pieces of the model: the parser, value parsing, and ``sphererobot simulate``.

The ``sphererobot`` console script lives in :mod:`ocp.cli`, which adds the planning and MPC
commands to the parser built here (the model package never imports the optimisation layer).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

__all__ = ["CliError", "OneLineParser", "add_simulate", "build_parser", "floats", "run"]

log = logging.getLogger(__name__)


class CliError(Exception):
    """A user error: printed as one line, exit code 2."""


class OneLineParser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are one line and exit with code 2."""

    def error(self, message: str):  # type: ignore[override]
        raise CliError(f"{self.prog}: {message}")


def floats(count: int | None, name: str) -> Callable[[str], list[float]]:
    """An argparse type: ``count`` comma-separated finite numbers (any count if ``None``)."""

    def parse(text: str) -> list[float]:
        try:
            values = [float(v) for v in text.split(",")]
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{name} {text!r} must be comma-separated numbers") from None
        if count is not None and len(values) != count:
            raise argparse.ArgumentTypeError(
                f"{name} {text!r} needs {count} comma-separated numbers, got {len(values)}")
        if not all(math.isfinite(v) for v in values):
            raise argparse.ArgumentTypeError(f"{name} {text!r} must be finite (no nan or inf)")
        return values

    return parse


def number(name: str, *, above: float | None = None, below: float | None = None,
           at_least: float | None = None) -> Callable[[str], float]:
    """An argparse type: a finite number, ``> above``, ``< below`` and ``>= at_least``."""
    parts = [f"> {above:g}" if above is not None else "",
             f">= {at_least:g}" if at_least is not None else "",
             f"< {below:g}" if below is not None else ""]
    allowed = " and ".join(p for p in parts if p)

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} {text!r} is not a number") from None
        ok = math.isfinite(v) and (above is None or v > above) and (
            below is None or v < below) and (at_least is None or v >= at_least)
        if not ok:
            raise argparse.ArgumentTypeError(
                f"{name} {text!r} must be a finite number" + (f" {allowed}" if allowed else ""))
        return v

    return parse


def positive(name: str) -> Callable[[str], float]:
    """An argparse type: a finite number > 0."""
    return number(name, above=0.0)


def positive_int(name: str) -> Callable[[str], int]:
    """An argparse type: an integer >= 1."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} {text!r} is not an integer") from None
        if v < 1:
            raise argparse.ArgumentTypeError(f"{name} {text!r} must be >= 1")
        return v

    return parse


def choice(name: str, allowed: Sequence[str]) -> Callable[[str], str]:
    """An argparse type: one of ``allowed``, with the allowed values in the error."""

    def parse(text: str) -> str:
        if text not in allowed:
            raise argparse.ArgumentTypeError(
                f"unknown {name} {text!r}; allowed: {', '.join(allowed)}")
        return text

    return parse


def add_common(p: argparse.ArgumentParser) -> None:
    """Options every command shares."""
    p.add_argument("--preset", type=choice("preset", ("paper", "prototype")), default="paper",
                   help="robot parameters (default: paper)")
    p.add_argument("--out", required=True, type=Path, help="folder for the files written")


def write_json(path: Path, data: dict) -> Path:
    """Write ``data`` as indented JSON (numpy arrays as lists)."""

    def default(o):
        if isinstance(o, np.ndarray):
            return o.tolist()
        if isinstance(o, np.generic):
            return o.item()
        raise TypeError(f"cannot write {type(o).__name__} to JSON")

    path.write_text(json.dumps(data, indent=1, default=default))
    return path


# -- simulate -----------------------------------------------------------------------------------
def add_simulate(sub) -> None:
    """Register ``sphererobot simulate``."""
    from .scenarios import SCENARIOS

    p = sub.add_parser(
        "simulate", help="simulate the robot and plot path, energy and rolling residual",
        description="Simulate the robot with cvodes. --scenario paper-fig4 reproduces the seed "
                    "paper's Figure 4; otherwise the initial state is built from the options.")
    p.add_argument("--scenario", type=choice("scenario", tuple(SCENARIOS)),
                   help="a named scenario (overrides the state options)")
    add_common(p)
    p.add_argument("--orientation", type=choice("orientation", ("quaternion", "euler")),
                   default="quaternion", help="state form (default: quaternion)")
    p.add_argument("--euler", type=floats(3, "--euler"), default=[0.0, 0.0, 0.0],
                   metavar="PHI,THETA,PSI", help="initial z-x-z Euler angles [rad]")
    p.add_argument("--d", type=floats(4, "--d"), metavar="D1,D2,D3,D4",
                   help="initial mass distances [m] (default: mid-rail)")
    p.add_argument("--rates", type=floats(3, "--rates"), default=[0.0, 0.0, 0.0],
                   metavar="PHIDOT,THETADOT,PSIDOT", help="initial Euler rates [rad/s]")
    p.add_argument("--tau", default="hold", type=_torques, metavar="T1,T2,T3,T4|hold",
                   help="constant motor torques [N m], or 'hold' to keep the masses still")
    p.add_argument("--duration", type=positive("--duration"), default=10.0, help="[s]")
    p.add_argument("--dt", type=positive("--dt"), default=0.01, help="output step [s]")
    p.add_argument("--tol", type=positive("--tol"), default=1e-10,
                   help="cvodes relative and absolute tolerance")
    p.set_defaults(run=run_simulate)


def _torques(text: str):
    return "hold" if text == "hold" else floats(4, "--tau")(text)


def run_simulate(args) -> int:
    from .model import SphereRobot
    from .params import RobotParams
    from .plotting import save_simulation_figures
    from .scenarios import SCENARIOS, run_scenario
    from .simulation import simulate

    notes: list[str] = []
    if args.scenario:
        scenario = SCENARIOS[args.scenario]()
        result, notes = run_scenario(scenario)
        label = scenario.description
    else:
        params = RobotParams.preset(args.preset)
        robot = SphereRobot(params, args.orientation)
        d = args.d if args.d is not None else [0.5 * (params.rail_min + params.rail_max)] * 4
        x0 = robot.state_from_euler([*args.euler, 0.0, 0.0, *d], [*args.rates, 0, 0, 0, 0])
        tau = args.tau if isinstance(args.tau, str) else np.array(args.tau)
        if args.tol >= 1:
            raise ValueError(f"--tol {args.tol} must be < 1")
        t = np.arange(0.0, args.duration + 0.5 * args.dt, args.dt)
        if t.size < 2:
            raise ValueError(f"--duration {args.duration} is shorter than --dt {args.dt}")
        result = simulate(robot, x0, tau, t, rtol=args.tol, atol=args.tol)
        label = f"{args.preset} preset"
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    result.save(out / "trajectory.csv")
    result.save(out / "trajectory.npz")
    figures = save_simulation_figures(result, out)
    summary = {
        "scenario": args.scenario, "description": label, "orientation": result.orientation,
        "duration_s": float(result.t[-1] - result.t[0]), "samples": int(result.t.size),
        "energy_initial_J": float(result.energy[0]), "energy_drift": result.energy_drift,
        "max_abs_rolling_residual": result.max_rolling_residual,
        "final_position_m": result.position[-1].tolist(), "stop_reason": result.stop_reason,
        "notes": notes, "params": result.params, "files": [p.name for p in figures] + [
            "trajectory.csv", "trajectory.npz"],
    }
    write_json(out / "summary.json", summary)
    print(f"simulated {summary['duration_s']:.3g} s: energy drift {result.energy_drift:.2e}, "
          f"max |rolling residual| {result.max_rolling_residual:.2e}, "
          f"end at ({result.position[-1, 0]:.4f}, {result.position[-1, 1]:.4f}) m")
    for note in notes:
        print(f"note: {note}")
    if result.stop_reason:
        print(f"stopped early: {result.stop_reason}")
    print(f"wrote {out}")
    return 0


# -- entry --------------------------------------------------------------------------------------
def build_parser(extra: Sequence[Callable] = ()) -> OneLineParser:
    """The ``sphererobot`` parser with ``simulate`` and the commands ``extra`` registers."""
    parser = OneLineParser(prog="sphererobot", description="Plan, track and simulate the "
                           "spherical robot with four cable-driven masses.")
    parser.add_argument("--verbose", "-v", action="store_true", help="log progress")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=OneLineParser)
    add_simulate(sub)
    add_animate(sub)
    add_export(sub)
    for register in extra:
        register(sub)
    return parser


def run(argv: Sequence[str] | None = None, extra: Sequence[Callable] = ()) -> int:
    """Parse ``argv`` and run the command; user errors print one line and return 2."""
    parser = build_parser(extra)
    try:
        args = parser.parse_args(argv)
        if args.command is None:
            parser.print_help()
            print("error: sphererobot: a command is required (see the list above)",
                  file=sys.stderr)
            return 2
        logging.basicConfig(level=logging.INFO if args.verbose else logging.ERROR,
                            format="%(levelname)s %(name)s: %(message)s")
        return int(args.run(args) or 0)
    except CliError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except OSError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1


# -- animate ------------------------------------------------------------------------------------
def add_animate(sub) -> None:
    """Register ``sphererobot animate``."""
    p = sub.add_parser(
        "animate", help="3-D animation of a simulation, plan or closed loop (GIF or MP4)",
        description="Animate a saved result: a simulation's trajectory.npz, a plan's plan.json "
                    "or a closed loop's mpc.json. Writes GIF (Pillow) or MP4 (needs ffmpeg).")
    p.add_argument("result", type=Path, metavar="RESULT", help="trajectory.npz, plan.json or "
                   "mpc.json")
    p.add_argument("--out", required=True, type=Path, metavar="FILE",
                   help="the animation to write (.gif or .mp4)")
    p.add_argument("--fps", type=positive("--fps"), default=20.0, help="frames per second")
    p.add_argument("--speed", type=positive("--speed"), default=1.0,
                   help="seconds of the result per second of playback")
    p.add_argument("--max-frames", type=positive_int("--max-frames"), default=300,
                   help="at most this many frames (default 300)")
    p.add_argument("--view", type=choice("view", ("auto", "fixed", "follow")), default="auto",
                   help="frame the whole path, follow the robot, or choose by the path's length")
    p.set_defaults(run=run_animate)


def run_animate(args) -> int:
    from .animation import animate, frame_times
    from .results import load_trajectory

    if args.out.suffix.lower() not in (".gif", ".mp4"):
        raise CliError(f"--out {str(args.out)!r}: suffix must be .gif or .mp4")
    traj = load_trajectory(args.result)
    frames = frame_times(traj.t, fps=args.fps, speed=args.speed, max_frames=args.max_frames).size
    animate(traj, args.out, fps=args.fps, speed=args.speed, max_frames=args.max_frames,
            view=args.view)
    print(f"animated {traj.kind} of {traj.duration:.3g} s in {frames} frames at "
          f"{args.fps:g} fps; wrote {args.out}")
    return 0


# -- export -------------------------------------------------------------------------------------
def add_export(sub) -> None:
    """Register ``sphererobot export``."""
    p = sub.add_parser(
        "export", help="write f, F and their Jacobians as C code and serialized CasADi Functions",
        description="Export the dynamics f, the RK4 step F and their Jacobians as C source "
                    "with a header (CasADi code generation), as .casadi files that "
                    "casadi.Function.load reads, with a README.txt and a manifest.json.")
    add_common(p)
    p.add_argument("--orientation", type=choice("orientation", ("quaternion", "euler")),
                   default="quaternion", help="state form (default: quaternion)")
    p.add_argument("--substeps", type=positive_int("--substeps"), default=2,
                   help="RK4 sub-steps of F (default 2)")
    p.set_defaults(run=run_export)


def run_export(args) -> int:
    from .export import export

    manifest = export(args.out, preset=args.preset, orientation=args.orientation,
                      substeps=args.substeps).manifest
    print(f"exported {', '.join(manifest['functions'])} ({args.preset} preset, "
          f"{args.orientation}, nx={manifest['nx']}, nu={manifest['nu']}); wrote {args.out}")
    return 0
