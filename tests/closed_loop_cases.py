"""A closed loop of the robot's tracker on any plant with the Plant interface (for the tests).

The tracker's own loop (``ocp.rolling.tracking.run_tracking_loop``: the lock, warm-up, RTI
step with the predictor's parameters and saturation; no noise) on a plant handed in, so one
controller can run against the Plant and MuJoCo alike, with a push.
"""

from __future__ import annotations

import numpy as np

from ocp.closed_loop import LoopLog
from ocp.rolling.planning import rest_state
from ocp.rolling.references import PathReference
from ocp.rolling.tracking import Tracker, run_tracking_loop


def run_closed_loop(tracker: Tracker, reference: PathReference, plant, duration: float, *,
                    push: tuple[float, float, float] | None = None,
                    push_duration: float = 0.2) -> tuple[LoopLog, np.ndarray]:
    """The loop's log and the tracking error at each period start [m].

    ``push`` is ``(t, F_x, F_y)`` [s, N, N], held for ``push_duration`` seconds.
    """
    robot = tracker.robot
    x0 = rest_state(robot, rail_range=tracker.rail_range)
    plant.reset()

    def plant_step(x, u, t, dt):
        pushing = push is not None and push[0] <= t + 1e-9 < push[0] + push_duration
        return plant.step(x, u, dt, (push[1], push[2]) if pushing else (0.0, 0.0))

    loop = run_tracking_loop(
        tracker, reference, predictor_params=robot.params, x0=x0,
        steps=int(round(duration / tracker.spec.dt)), plant_step=plant_step,
        measure=lambda x: np.array(x, dtype=float), label="closed loop", progress=False)
    ix, iy = robot.index("x"), robot.index("y")
    error = np.linalg.norm(loop.x[:, [ix, iy]] - reference.position(loop.t), axis=1)
    return loop, error


def rms(error: np.ndarray) -> float:
    """Root mean square of a tracking error [m]."""
    return float(np.sqrt(np.mean(np.square(error))))
