"""The floor the robot rolls on: a plane, level or inclined.

The floor frame has its z axis along the floor's normal and x, y in the floor plane; the
model's ``x, y`` are coordinates in that plane. Gravity stays vertical: on a floor inclined by
``alpha`` whose downhill direction has the heading ``h`` (counter-clockwise from the floor's
+x axis), the upward vertical in floor coordinates is

    e_up = (-sin(alpha) cos(h), -sin(alpha) sin(h), cos(alpha)),

so a level floor (``alpha = 0``) gives exactly the flat-floor model (docs/physics.md, "Inclined
floor").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

__all__ = ["FLOOR_PARAM_NAMES", "Floor", "up_direction"]

#: The floor's entries at the end of the model's parameter vector (radians).
FLOOR_PARAM_NAMES: tuple[str, ...] = ("slope", "slope_heading")

#: Steepest slope accepted [deg]: beyond this no robot of this kind rests on the floor.
MAX_SLOPE_DEG = 60.0


@dataclass(frozen=True, kw_only=True)
class Floor:
    """An inclined plane with vertical gravity.

    Parameters
    ----------
    slope_deg : float
        Inclination ``alpha`` of the floor [deg], ``0 <= alpha <= 60``.
    heading_deg : float
        Heading of the downhill direction in the floor plane [deg], counter-clockwise from
        the floor's +x axis (0: downhill along +x).
    """

    slope_deg: float = 0.0  # alpha [deg]
    heading_deg: float = 0.0  # h [deg]

    def __post_init__(self) -> None:
        for name in ("slope_deg", "heading_deg"):
            try:
                v = float(getattr(self, name))
            except (TypeError, ValueError):
                raise ValueError(f"{name}={getattr(self, name)!r} is not a number") from None
            if not math.isfinite(v):
                raise ValueError(f"{name}={v!r} must be finite")
            object.__setattr__(self, name, v)
        if not 0.0 <= self.slope_deg <= MAX_SLOPE_DEG:
            raise ValueError(f"slope_deg={self.slope_deg!r} must be in [0, {MAX_SLOPE_DEG:g}] "
                             "degrees")

    @property
    def level(self) -> bool:
        """True for a horizontal floor."""
        return self.slope_deg == 0.0

    def to_vector(self) -> np.ndarray:
        """``(alpha, h)`` in radians, the floor's part of the model's parameter vector."""
        return np.radians([self.slope_deg, self.heading_deg])

    @classmethod
    def from_vector(cls, vector) -> Floor:
        """The inverse of :meth:`to_vector`."""
        v = np.asarray(vector, dtype=float).ravel()
        if v.size != 2:
            raise ValueError(f"a floor vector has 2 entries (slope, heading) [rad], got {v.size}")
        return cls(slope_deg=math.degrees(v[0]), heading_deg=math.degrees(v[1]))

    def downhill(self) -> np.ndarray:
        """Unit vector of the downhill direction in the floor plane."""
        h = math.radians(self.heading_deg)
        return np.array([math.cos(h), math.sin(h)])

    def to_dict(self) -> dict:
        return {"slope_deg": self.slope_deg, "heading_deg": self.heading_deg}


def up_direction(slope, heading):
    """The upward vertical ``e_up`` in floor coordinates (3), numbers or CasADi symbols."""
    sa = ca.sin(slope)
    return ca.vertcat(-sa * ca.cos(heading), -sa * ca.sin(heading), ca.cos(slope))
