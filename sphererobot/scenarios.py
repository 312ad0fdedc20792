"""Named simulation scenarios, such as the paper's Figure 4."""

from __future__ import annotations

import logging
import warnings
from dataclasses import dataclass

import numpy as np

from .model import Orientation, RollingConsistencyWarning, SphereRobot
from .params import RobotParams
from .simulation import SimulationResult, simulate

__all__ = ["SCENARIOS", "Scenario", "paper_fig4", "run_scenario", "scenario_start"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class Scenario:
    """A simulation set-up: parameters, initial state and torques."""

    name: str
    description: str
    params: RobotParams
    q0: tuple[float, ...]  # eq. (7) [rad, m]
    qdot0: tuple[float, ...]  # the paper's nine rates, xdot and ydot included
    tau: str | tuple[float, float, float, float]  # "hold" or constants [N m]
    duration: float  # [s]
    dt: float  # output step [s]
    orientation: Orientation = "euler"
    tolerance: float = 1e-12


def paper_fig4() -> Scenario:
    """The free roll of Figure 4: eq. (33), mass 1 on the shell held by its motor.

    Eq. (33) as printed sets ``xdot = ydot = 0`` while the sphere turns; the run uses the
    consistent velocities instead (docs/physics.md, item 5) and holds the masses (item 5b).
    """
    pi = np.pi
    return Scenario(
        name="paper-fig4",
        description="Figure 4: free roll with mass 1 extended (eq. 33, masses held)",
        params=RobotParams.paper(),
        q0=(0.0, pi / 2, pi / 2, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0),
        qdot0=(0.0, -2 * pi, 2 * pi, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        tau="hold",
        duration=10.0,
        dt=0.01,
    )


SCENARIOS = {"paper-fig4": paper_fig4}


def scenario_start(scenario: Scenario):
    """The robot, initial state, torques, time grid and notes of a scenario.

    Returns ``(robot, x0, tau, t, notes)``; the notes say what was adjusted to make the start
    consistent (eq. (33) as printed breaks rolling).
    """
    robot = SphereRobot(scenario.params, scenario.orientation)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RollingConsistencyWarning)
        x0 = robot.state_from_generalized(scenario.q0, scenario.qdot0)
    notes = [str(w.message) for w in caught]
    t = np.arange(0.0, scenario.duration + 0.5 * scenario.dt, scenario.dt)
    tau = scenario.tau if isinstance(scenario.tau, str) else np.asarray(scenario.tau)
    return robot, x0, tau, t, notes


def run_scenario(scenario: Scenario, *, stop=None) -> tuple[SimulationResult, list[str]]:
    """Simulate a scenario; returns the result and the notes on what was adjusted.

    ``stop`` is passed to :func:`~sphererobot.simulation.simulate` (polled during the run).
    """
    robot, x0, tau, t, notes = scenario_start(scenario)
    result = simulate(robot, x0, tau, t, rtol=scenario.tolerance, atol=scenario.tolerance,
                      stop=stop)
    return result, notes
