"""A closed loop of the robot's tracker on any plant with the Plant interface (for the tests).

``ocp.rolling.tracking.track`` builds its own Plant; this drives the same loop
(``ocp.closed_loop.run_loop``, the tracker's RTI step and references, no noise) on a plant
handed in, so one controller can run against the Plant and MuJoCo alike.
"""

from __future__ import annotations

import numpy as np

from ocp.closed_loop import LoopLog, run_loop
from ocp.rolling.planning import rest_state
from ocp.rolling.references import PathReference
from ocp.rolling.tracking import Tracker


def run_closed_loop(tracker: Tracker, reference: PathReference, plant, duration: float, *,
                    push: tuple[float, float, float] | None = None,
                    push_duration: float = 0.2) -> tuple[LoopLog, np.ndarray]:
    """The loop's log and the tracking error at each period start [m].

    ``push`` is ``(t, F_x, F_y)`` [s, N, N], held for ``push_duration`` seconds.
    """
    robot, spec = tracker.robot, tracker.spec
    x0 = rest_state(robot, rail_range=tracker.rail_range)
    plant.reset()
    tracker.controller.reset()
    tracker.warm_up(x0, reference)
    tl = spec.torque_limit if spec.torque_limit is not None else robot.params.torque_limit

    def plant_step(x, u, t, dt):
        pushing = push is not None and push[0] <= t + 1e-9 < push[0] + push_duration
        return plant.step(x, u, dt, (push[1], push[2]) if pushing else (0.0, 0.0))

    loop = run_loop(
        x0=x0, steps=int(round(duration / spec.dt)), dt=spec.dt,
        control=lambda k, t, y: tracker.controller.step(y, tracker.refs(reference, t)),
        plant=plant_step, measure=lambda x: np.array(x, dtype=float),
        saturate=lambda u: np.clip(u, -tl, tl))
    ix, iy = robot.index("x"), robot.index("y")
    error = np.linalg.norm(loop.x[:, [ix, iy]] - reference.position(loop.t), axis=1)
    return loop, error


def rms(error: np.ndarray) -> float:
    """Root mean square of a tracking error [m]."""
    return float(np.sqrt(np.mean(np.square(error))))
