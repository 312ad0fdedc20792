"""The robot's rolling tasks on top of the generic layer: planning, references and MPC.

Unlike the core of :mod:`ocp`, this subpackage knows the robot (:mod:`sphererobot`).
"""

from ..compile import set_cache_app
from .planning import PLAN_SOLVERS, Plan, Planner, RollTask, build_planner, rest_state
from .replays import Replay, replay
from .results_io import load_plan, load_tracking
from .references import (
    PathReference,
    benchmark_path,
    circle,
    figure_eight,
    from_csv,
    line,
    polyline,
)

# The robot's compiled code is cached under ~/.cache/sphererobot (or $SPHEREROBOT_CACHE).
set_cache_app("sphererobot")

__all__ = ["PLAN_SOLVERS", "PathReference", "Plan", "Planner", "Replay", "RollTask",
           "benchmark_path",
           "load_plan", "load_tracking",
           "build_planner", "circle", "figure_eight", "from_csv", "line", "polyline", "replay",
           "rest_state"]
