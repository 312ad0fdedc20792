"""Obstacles on the floor: circular keep-out discs, and their loaders.

An :class:`Obstacle` is a disc in the floor plane (centre ``x, y`` and ``radius`` in floor
coordinates, metres). The shell stays clear of it when the sphere's centre is at least
``radius + R + margin`` from the disc's centre. The planner imposes that at the shooting
nodes and at the RK4 sub-steps between them; the tracker penalises its violation.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from sphererobot.io import read_input_text

__all__ = ["Obstacle", "check_clear", "clearance", "load_obstacles", "obstacle_rows"]

#: Most obstacles a file or a task may hold (each adds a constraint per node and sub-step).
MAX_OBSTACLES = 50


@dataclass(frozen=True, kw_only=True)
class Obstacle:
    """A circular keep-out region of the floor.

    Parameters
    ----------
    x, y : float
        Centre of the disc in the floor plane [m].
    radius : float
        Radius of the disc [m], > 0.
    """

    x: float
    y: float
    radius: float

    def __post_init__(self) -> None:
        for name in ("x", "y", "radius"):
            v = getattr(self, name)
            try:
                v = float(v)
            except (TypeError, ValueError):
                raise ValueError(f"obstacle {name}={getattr(self, name)!r} is not a "
                                 "number") from None
            if not math.isfinite(v):
                raise ValueError(f"obstacle {name}={v!r} must be finite")
            object.__setattr__(self, name, v)
        if self.radius <= 0:
            raise ValueError(f"obstacle radius={self.radius!r} must be > 0 m")

    @property
    def centre(self) -> np.ndarray:
        return np.array([self.x, self.y])

    def to_dict(self) -> dict:
        return {"x": self.x, "y": self.y, "radius": self.radius}


def as_obstacles(items: Iterable) -> tuple[Obstacle, ...]:
    """Obstacles from :class:`Obstacle` objects, ``(x, y, radius)`` triples or dicts."""
    out = []
    for item in items:
        if isinstance(item, Obstacle):
            out.append(item)
        elif isinstance(item, dict):
            try:
                out.append(Obstacle(x=item["x"], y=item["y"], radius=item["radius"]))
            except KeyError as exc:
                raise ValueError(f"obstacle {item!r} lacks {exc.args[0]!r}; an obstacle has "
                                 "x, y, radius") from None
        else:
            try:
                x, y, r = item
            except (TypeError, ValueError):
                raise ValueError(f"obstacle {item!r} must be (x, y, radius)") from None
            out.append(Obstacle(x=x, y=y, radius=r))
    if len(out) > MAX_OBSTACLES:
        raise ValueError(f"{len(out)} obstacles; the limit is {MAX_OBSTACLES}")
    return tuple(out)


def load_obstacles(path: str | Path) -> tuple[Obstacle, ...]:
    """Read obstacles from a JSON or CSV file.

    JSON: a list of ``{"x": .., "y": .., "radius": ..}`` (or ``[x, y, radius]``), or an object
    with such a list under ``"obstacles"``. CSV: a header naming ``x, y, radius`` and one
    obstacle per row. Lengths in metres.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"obstacle file {str(path)!r} does not exist")
    if path.suffix.lower() not in (".json", ".csv"):
        raise ValueError(f"obstacle file {path.name!r}: the suffix must be .json or .csv")
    text = read_input_text(path, "obstacle file", "JSON, or CSV with the columns x, y, radius")
    if path.suffix.lower() == ".json":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ValueError(f"obstacle file {path.name!r} is not valid JSON: {exc.msg} "
                             f"(line {exc.lineno})") from None
        if isinstance(data, dict):
            data = data.get("obstacles")
        if not isinstance(data, list):
            raise ValueError(f"obstacle file {path.name!r} must hold a list of obstacles "
                             "(or {\"obstacles\": [...]})")
        return as_obstacles(data)
    reader = csv.DictReader(text.splitlines())
    rows = list(reader)
    if not {"x", "y", "radius"} <= {k.strip() for k in reader.fieldnames or () if k}:
        raise ValueError(f"obstacle file {path.name!r} needs a header with the columns x, y, "
                         "radius")
    if not rows:
        raise ValueError(f"obstacle file {path.name!r} holds no obstacles (one row each under "
                         "its header x, y, radius)")
    return as_obstacles({k.strip(): v for k, v in row.items() if k} for row in rows)


def clearance(obstacles: Sequence[Obstacle], points, radius: float,
              margin: float = 0.0) -> np.ndarray:
    """Signed clearance of the shell from each obstacle at each point, (n, k) [m]:
    ``|p - c| - (r + R + margin)``; negative inside."""
    pts = np.atleast_2d(np.asarray(points, dtype=float))
    if not obstacles:
        return np.zeros((pts.shape[0], 0))
    c = np.array([o.centre for o in obstacles])
    r = np.array([o.radius for o in obstacles])
    dist = np.linalg.norm(pts[:, None, :] - c[None, :, :], axis=2)
    return dist - (r + radius + margin)[None, :]


def check_clear(obstacles: Sequence[Obstacle], point, radius: float, margin: float,
                what: str) -> None:
    """Raise ``ValueError`` if the shell at ``point`` overlaps an obstacle."""
    if not obstacles:
        return
    gap = clearance(obstacles, [point], radius, margin)[0]
    k = int(np.argmin(gap))
    if gap[k] < 0:
        o = obstacles[k]
        raise ValueError(f"the {what} ({point[0]:g}, {point[1]:g}) m is inside obstacle "
                         f"{k + 1} at ({o.x:g}, {o.y:g}) m of radius {o.radius:g} m: the "
                         f"shell (R = {radius:g} m, margin {margin:g} m) needs "
                         f"{o.radius + radius + margin:.3g} m from its centre")


def obstacle_rows(obstacles: Sequence[Obstacle], px, py, radius, margin: float):
    """The keep-out constraints, ``>= 0`` when clear: ``|p - c|^2 / rho^2 - 1`` with
    ``rho = r + R + margin`` (squared distances: smooth everywhere; scaled by rho^2 so every
    row is of order one). ``radius`` may be a CasADi expression (the model's R)."""
    rows = []
    for o in obstacles:
        rho = o.radius + radius + margin
        rows.append(((px - o.x) ** 2 + (py - o.y) ** 2) / rho**2 - 1)
    return ca.vertcat(*rows)
