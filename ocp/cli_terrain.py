"""The floor's command-line options, shared by ``plan``, ``mpc`` and ``capability``:
``--slope DEG[,HEADING]``, ``--obstacle X,Y,RADIUS`` (repeatable), ``--obstacles FILE`` and
``--obstacle-margin M``. Parsing only: the values become a :class:`~sphererobot.floor.Floor`
and :class:`~ocp.rolling.terrain.Obstacle` objects, whose own checks give the one-line errors.
"""

from __future__ import annotations

from pathlib import Path

from sphererobot.cli import LIMITS, CliError, floats, number

__all__ = ["add_terrain", "terrain_from_args"]


def add_terrain(p, *, obstacles: bool = True) -> None:
    """Register the floor's options on the parser ``p``."""
    p.add_argument("--slope", type=floats(None, "--slope"), metavar="DEG[,HEADING]",
                   help="an inclined floor: slope [deg, 0..60] and the heading of the downhill "
                        "direction [deg, counter-clockwise from the floor's +x; default 0]; "
                        "x, y are floor-plane coordinates, gravity stays vertical")
    if not obstacles:
        return
    p.add_argument("--obstacle", type=floats(3, "--obstacle", limit=LIMITS["coordinate_m"]),
                   action="append", default=[], metavar="X,Y,RADIUS",
                   help="a circular keep-out disc on the floor [m]; the shell stays clear of it "
                        "(repeat for more)")
    p.add_argument("--obstacles", type=Path, metavar="FILE",
                   help="obstacles from a JSON (list of {x, y, radius}) or CSV (columns x, y, "
                        "radius) file")
    p.add_argument("--obstacle-margin", type=number("--obstacle-margin", at_least=0.0,
                                                    at_most=10.0), default=0.0, metavar="M",
                   help="extra clearance of the shell from every obstacle [m] (default 0)")


def terrain_from_args(args):
    """``(floor, obstacles, margin)`` from the parsed options; ``CliError`` for bad ones."""
    from sphererobot.floor import Floor

    from .rolling.terrain import as_obstacles, load_obstacles

    floor = Floor()
    if getattr(args, "slope", None) is not None:
        values = args.slope
        if len(values) not in (1, 2):
            raise CliError(f"--slope takes DEG or DEG,HEADING, got {len(values)} numbers")
        try:
            floor = Floor(slope_deg=values[0], heading_deg=values[1] if len(values) > 1
                          else 0.0)
        except ValueError as exc:
            raise CliError(f"--slope: {exc}") from None
    if not hasattr(args, "obstacle"):
        return floor, (), 0.0
    try:
        items = list(as_obstacles(args.obstacle))
        if args.obstacles is not None:
            items += load_obstacles(args.obstacles)
        obstacles = as_obstacles(items)
    except ValueError as exc:
        raise CliError(f"--obstacle: {exc}") from None
    return floor, obstacles, args.obstacle_margin
