"""Objects many test modules need, built once per session, and the ``fast`` marker.

The shared objects are ones the tests only read: a robot (its CasADi functions are built once
and never changed) and trackers, which keep the controller's iterate between steps but are
reset and warmed up at the start of every run by ``track`` / ``run_tracking_loop``. A test
that steps a controller by hand, or relies on a fresh one, builds its own.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import casadi as ca
import pytest

from sphererobot import RobotParams, SphereRobot

TESTS = Path(__file__).resolve().parent

# -- the fast selection ---------------------------------------------------------------------
# ``pytest -m fast``: tests that need no C compile and no long solve (the generic core on a
# double integrator, the physics, argument parsing and bad input), a run of well under a
# minute. Whole modules by their path under tests/, or single tests by their node id's start
# (a prefix also takes every parameter of a parametrized test).
FAST_MODULES = {
    "ocp/test_known_answers.py",
    "ocp/test_result.py",
    "ocp/test_substep_bounds.py",
    "ocp/test_transcription.py",
    "ocp/test_warm_start.py",
    "ocp/test_failures.py",
    "ocp/test_estimation.py",
    "test_physics_derivatives.py",
    "test_physics_invariants.py",
    "test_physics_quaternion.py",
    "test_physics_reference.py",
    "test_rails.py",
    "test_limits.py",
    "test_layering.py",
    "test_cli_errors.py",
}
FAST_TESTS: tuple[str, ...] = (
    "ocp/test_sweep.py::test_run_sweep__bad_cases_raise_value_error",
    "ocp/test_sweep.py::test_case_seed__rejects_negative",
    "ocp/test_sweep.py::test_progress__",
    "test_cli_plan.py::test_plan__bad_flag_gives_one_line_and_exit_2",
    "test_cli_plan.py::test_plan_solver_choices__are_the_planner_solvers",
    "test_cli_simulate.py::test_simulate__bad_value_gives_one_line_and_exit_2",
    "test_obstacles.py::test_loaders__",
    "test_obstacles.py::test_cli__bad_terrain_is_one_line_and_exit_2",
    "test_tracking.py::test_tracking_spec__bad_value_raises_naming_it",
    "test_tracking.py::test_mismatched__bad_fraction_raises_naming_it",
    "test_mujoco.py::test_missing_mujoco__raises_import_error_saying_how_to_install",
    "test_mujoco.py::test_mujoco_plant__bad_option_raises_naming_it",
)


def pytest_collection_modifyitems(config, items):  # noqa: ARG001 (pytest's signature)
    for item in items:
        rel = Path(item.fspath).resolve().relative_to(TESTS).as_posix()
        nodeid = f"{rel}::{item.nodeid.split('::', 1)[1]}" if "::" in item.nodeid else rel
        if rel in FAST_MODULES or nodeid.startswith(FAST_TESTS):
            item.add_marker(pytest.mark.fast)


# -- shared objects -------------------------------------------------------------------------
@pytest.fixture(scope="session")
def robot() -> SphereRobot:
    """``SphereRobot(RobotParams.paper(), "quaternion")``, the robot most tests use (a module
    that needs another defines its own ``robot``)."""
    return SphereRobot(RobotParams.paper(), "quaternion")


@pytest.fixture(scope="session")
def rti_tracker(robot):
    """The default tracker (``TrackingSpec()``: RTI, its default horizon) of the paper robot.

    Only for runs through ``track`` / ``run_tracking_loop``, which reset it first.
    """
    from ocp.rolling.tracking import TrackingSpec, build_tracker

    return build_tracker(robot, TrackingSpec())


@pytest.fixture(scope="session")
def short_tracker(robot):
    """``build_tracker(robot, TrackingSpec(intervals=10))``; runs reset it, as above."""
    from ocp.rolling.tracking import TrackingSpec, build_tracker

    return build_tracker(robot, TrackingSpec(intervals=10))


# -- "before any work" ----------------------------------------------------------------------
@pytest.fixture
def no_work(monkeypatch):
    """Fail on any solver or integrator build and any subprocess (a C compiler) started.

    Yields the list of what was attempted, empty when the code under test refused its input
    before doing any work: what "checked up front" means, without timing it.
    """
    attempts: list[str] = []

    def refuse(name, real):
        def refused(*args, **kwargs):
            attempts.append(f"{name}{tuple(a for a in args[:2] if isinstance(a, str))}")
            raise AssertionError(f"{name} called before the input was checked")
        refused.__wrapped__ = real
        return refused

    for name in ("nlpsol", "integrator", "qpsol", "conic", "external"):
        monkeypatch.setattr(ca, name, refuse(f"casadi.{name}", getattr(ca, name)))
    monkeypatch.setattr(subprocess, "Popen", refuse("subprocess.Popen", subprocess.Popen))
    return attempts
