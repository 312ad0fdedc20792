"""The one rail-range check: is every moving mass on its rail, ``rail_min <= d_i <= rail_max``?

A start state, a simulated sample and a state built from coordinates all ask the same
question with the same tolerance, :data:`RAIL_TOLERANCE` times the shell radius: a mass placed
exactly at a rail end (``d_i = rail_max``, as the planner's bounds and the plant's end stops
put it) must pass after the rounding of a state's arithmetic, which is about 1e-16 m; a mass
1 nm (for R = 1 m) beyond the end is outside.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from .params import RobotParams

__all__ = ["RAIL_TOLERANCE", "check_rails", "rail_tolerance", "rail_violation"]

#: Tolerance of the rail-range check, relative to the radius R.
RAIL_TOLERANCE = 1e-9

End = Literal["rail_min", "rail_max"]


def rail_tolerance(params: RobotParams) -> float:
    """The tolerance of the rail-range check [m]: ``RAIL_TOLERANCE * R``."""
    return RAIL_TOLERANCE * params.radius


def rail_violation(params: RobotParams, d) -> tuple[int, End] | None:
    """The first mass off its rail and the end it passed, or ``None`` if all are on.

    Parameters
    ----------
    params : the robot's rail range ``[rail_min, rail_max]`` [m] and radius.
    d : the four positions ``d1..d4`` along the rails [m].

    Returns
    -------
    (i, end) or None
        ``i`` the mass (0-based), ``end`` ``"rail_max"`` or ``"rail_min"``. A NaN position is
        reported as beyond ``rail_max``.
    """
    tol = rail_tolerance(params)
    for i, di in enumerate(np.asarray(d, dtype=float).ravel()):
        if not di <= params.rail_max + tol:
            return i, "rail_max"
        if di < params.rail_min - tol:
            return i, "rail_min"
    return None


def check_rails(params: RobotParams, d, what: str = "") -> None:
    """Raise ``ValueError`` naming the mass, its position and the range if one is off its rail.

    ``what`` starts the message (for example ``"x0 puts "``).
    """
    bad = rail_violation(params, d)
    if bad is not None:
        i, _ = bad
        di = float(np.asarray(d, dtype=float).ravel()[i])
        raise ValueError(f"{what}d{i + 1}={di!r} is outside the rail range "
                         f"[{params.rail_min}, {params.rail_max}] m")
