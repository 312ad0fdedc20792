"""Time-parametrised references for the centre of the robot: lines, circles, figure-eights,
waypoints from a file, and the MPC benchmark's ramp-straight-circle.

A geometric path (a polyline, densely sampled for curves) is followed at a speed that ramps up
from zero; the reference is the point reached by arc length ``s(t)``.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sphererobot.io import read_input_text

__all__ = ["PathReference", "benchmark_path", "circle", "figure_eight", "from_csv", "line",
           "named_path", "polyline"]


#: Largest distance of a path point from the origin [m]: beyond it the arc length loses the
#: precision to move the reference (a 1e300 m path never moved at all).
MAX_EXTENT = 1e6
#: Largest cruise speed [m/s] (the robots here roll below 2 m/s).
MAX_SPEED = 100.0


def _finite_positive(name: str, value: float) -> float:
    v = float(value)
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f"{name}={value!r} must be a finite number > 0")
    return v


@dataclass(frozen=True, kw_only=True)
class PathReference:
    """A geometric path travelled at ``speed`` after a linear ramp from rest.

    Parameters
    ----------
    points : (K, 2) array
        The path as a polyline [m]; curves are passed densely sampled.
    speed : float
        Cruise speed along the path [m/s].
    ramp : float
        Time to reach the cruise speed from rest [s] (0: start at speed).
    loop : bool
        After the last point, go round again (closed paths); otherwise stop at the end.
    name : str
        A label for plots and files.
    """

    points: np.ndarray
    speed: float
    ramp: float = 1.0
    loop: bool = False
    name: str = "path"
    _s: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        pts = np.asarray(self.points, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 2:
            raise ValueError(f"points must be (K >= 2, 2) coordinates, got shape {pts.shape}")
        if not np.all(np.isfinite(pts)):
            raise ValueError("points must be finite")
        if np.max(np.abs(pts)) > MAX_EXTENT:
            raise ValueError(f"points reach {np.max(np.abs(pts)):.3g} m from the origin; the "
                             f"limit is {MAX_EXTENT:g} m")
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        keep = np.concatenate([[True], seg > 1e-12])
        pts = pts[keep]
        if pts.shape[0] < 2:
            raise ValueError("the path has no length: all its points coincide")
        _finite_positive("speed", self.speed)
        if self.speed > MAX_SPEED:
            raise ValueError(f"speed={self.speed!r} m/s is above the limit {MAX_SPEED:g} m/s")
        if not (math.isfinite(self.ramp) and 0 <= self.ramp <= 1e6):
            raise ValueError(f"ramp={self.ramp!r} must be a finite number in [0, 1e6] s")
        pts.flags.writeable = False
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
        s.flags.writeable = False
        object.__setattr__(self, "points", pts)
        object.__setattr__(self, "_s", s)

    @property
    def length(self) -> float:
        """Length of the path [m]."""
        return float(self._s[-1])

    def distance(self, t) -> np.ndarray:
        """Arc length travelled by time ``t`` [m]."""
        t = np.maximum(np.asarray(t, dtype=float), 0.0)
        v, r = self.speed, self.ramp
        s = np.where(t < r, 0.5 * v * t**2 / r if r > 0 else v * t, v * (t - 0.5 * r))
        return s if self.loop else np.minimum(s, self.length)

    @property
    def duration(self) -> float:
        """Time to reach the end of the path [s] (one lap for a loop)."""
        v, r = self.speed, self.ramp
        ramp_dist = 0.5 * v * r
        if self.length <= ramp_dist:
            return math.sqrt(2 * self.length * r / v)
        return r + (self.length - ramp_dist) / v

    def position(self, t) -> np.ndarray:
        """Reference position(s) (..., 2) at time(s) ``t`` [m]."""
        s = self.distance(t)
        if self.loop:
            s = np.mod(s, self.length)
        x = np.interp(s, self._s, self.points[:, 0])
        y = np.interp(s, self._s, self.points[:, 1])
        return np.stack([x, y], axis=-1)

    def velocity(self, t, dt: float = 1e-4) -> np.ndarray:
        """Reference velocity (..., 2) at ``t`` [m/s], by central differences."""
        t = np.asarray(t, dtype=float)
        return (self.position(t + dt) - self.position(np.maximum(t - dt, 0.0))) / (
            t + dt - np.maximum(t - dt, 0.0))[..., None]


def polyline(points: Sequence[Sequence[float]], *, speed: float, ramp: float = 1.0,
             name: str = "waypoints") -> PathReference:
    """Straight segments through ``points`` [m]."""
    return PathReference(points=np.asarray(points, dtype=float), speed=speed, ramp=ramp,
                         name=name)


def line(length: float = 2.0, *, speed: float = 0.4, ramp: float = 1.0,
         heading: float = 0.0, start=(0.0, 0.0)) -> PathReference:
    """A straight line of ``length`` [m] from ``start`` along ``heading`` [rad]."""
    _finite_positive("length", length)
    d = np.array([math.cos(heading), math.sin(heading)])
    start = np.asarray(start, dtype=float)
    return PathReference(points=np.array([start, start + length * d]), speed=speed, ramp=ramp,
                         name="line")


def circle(radius: float = 0.6, *, speed: float = 0.4, ramp: float = 1.0,
           samples: int = 721) -> PathReference:
    """A circle of ``radius`` [m] from the origin, counter-clockwise, centre at (0, radius)."""
    _finite_positive("radius", radius)
    a = np.linspace(-math.pi / 2, 1.5 * math.pi, samples)
    pts = np.stack([radius * np.cos(a), radius + radius * np.sin(a)], axis=1)
    return PathReference(points=pts, speed=speed, ramp=ramp, loop=True, name="circle")


def figure_eight(radius: float = 0.6, *, speed: float = 0.4, ramp: float = 1.0,
                 samples: int = 1441) -> PathReference:
    """A figure-eight (lemniscate of Gerono) of half-width ``radius`` [m] through the origin."""
    _finite_positive("radius", radius)
    a = np.linspace(0.0, 2 * math.pi, samples)
    pts = np.stack([radius * np.sin(a), radius * np.sin(a) * np.cos(a)], axis=1)
    return PathReference(points=pts, speed=speed, ramp=ramp, loop=True, name="figure8")


def benchmark_path(*, speed: float = 0.4, ramp: float = 1.0, straight: float = 1.2,
                   radius: float = 0.6, samples: int = 721) -> PathReference:
    """The MPC benchmark: along +x for ``straight`` m, then round a circle of ``radius``."""
    a = np.linspace(-math.pi / 2, 1.5 * math.pi, samples)
    arc = np.stack([straight + radius * np.cos(a), radius + radius * np.sin(a)], axis=1)
    pts = np.vstack([[0.0, 0.0], arc])
    return PathReference(points=pts, speed=speed, ramp=ramp, name="benchmark")


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def from_csv(path: str | Path, *, speed: float = 0.4, ramp: float = 1.0) -> PathReference:
    """Waypoints from a CSV file of ``x,y`` rows [m].

    A first row of two names (``x,y``) is a header and skipped; blank lines and lines starting
    with ``#`` are skipped. Any other row must be two numbers: a first row with one number is
    an error, not a header, so no waypoint is dropped silently.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"waypoint file {str(path)!r} does not exist")
    rows = []
    seen = 0
    text = read_input_text(path, "waypoint file", "CSV of 'x,y' rows")
    for k, row in enumerate(csv.reader(text.splitlines())):
        cells = [c.strip() for c in row]
        while cells and not cells[-1]:
            cells.pop()
        if not cells or cells[0].startswith("#"):
            continue
        seen += 1
        numeric = [_is_number(c) for c in cells]
        if seen == 1 and len(cells) == 2 and not any(numeric):
            continue  # a header of two names
        if len(cells) != 2 or not all(numeric):
            raise ValueError(f"{path.name} line {k + 1}: {','.join(row)!r} is not 'x,y' "
                             "(two numbers in metres; a header, if any, is two names "
                             "on the first line)")
        rows.append([float(cells[0]), float(cells[1])])
    if len(rows) < 2:
        raise ValueError(f"{path.name} holds {len(rows)} waypoints; at least 2 are needed")
    return polyline(rows, speed=speed, ramp=ramp, name=path.stem)


def named_path(path: str, *, radius: float, speed: float, duration: float) -> PathReference:
    """A scenario's reference: ``"line"``, ``"circle"``, ``"figure8"`` or a CSV file of
    waypoints (what ``sphererobot mpc --path`` and ``sweep mc --path`` take).

    A line is long enough for ``duration`` seconds at ``speed`` (plus 1 m); a circle has
    ``radius``; a figure-eight has ``radius`` as its half-width.
    """
    if path == "line":
        return line(length=speed * duration + 1.0, speed=speed)
    if path == "circle":
        return circle(radius, speed=speed)
    if path == "figure8":
        return figure_eight(radius, speed=speed)
    return from_csv(Path(path), speed=speed)
