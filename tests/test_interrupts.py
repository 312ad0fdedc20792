"""Stopping a run keeps it: SIGINT, SIGTERM and integrator failures end the run cleanly, write
what was run with a stop reason, and exit with 130, 143 or 1.

The signal tests start the real console script in a subprocess, wait for the line that shows
it is working, send the signal, and check the exit code, the files and the stop reason.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from ocp.closed_loop import run_loop
from ocp.mpc import MpcStep
from sphererobot import RobotParams, SphereRobot, simulate
from sphererobot.plant import Plant
from sphererobot.simulation import CHUNK, SimulationResult

CLI = [sys.executable, "-m", "ocp.cli"]


class Running:
    """The console script in a subprocess, its stdout and stderr read by threads."""

    def __init__(self, argv):
        self.proc = subprocess.Popen([*CLI, *argv], stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True)
        self.out: list[str] = []
        self.err: list[str] = []
        for stream, sink in ((self.proc.stdout, self.out), (self.proc.stderr, self.err)):
            threading.Thread(target=lambda s=stream, k=sink: k.extend(iter(s.readline, "")),
                             daemon=True).start()

    def wait_for(self, text: str, timeout: float = 120.0) -> None:
        end = time.monotonic() + timeout
        while not any(text in line for line in self.out + self.err):
            if self.proc.poll() is not None or time.monotonic() > end:
                self.proc.kill()
                pytest.fail(f"never printed {text!r}: {''.join(self.out + self.err)}")
            time.sleep(0.05)

    def stop(self, signum: int, timeout: float = 120.0) -> int:
        self.proc.send_signal(signum)
        code = self.proc.wait(timeout)
        time.sleep(0.1)  # let the reader threads drain
        return code


def _paper():
    return SphereRobot(RobotParams.paper(), "quaternion")


def test_mpc_sigint__ends_the_loop_writes_the_run_and_exits_130(tmp_path):
    run = Running(["mpc", "--duration", "60", "--out", str(tmp_path)])
    run.wait_for("/1200 steps")  # a progress line: the loop is running
    assert run.stop(signal.SIGINT) == 130, "".join(run.err)
    data = json.loads((tmp_path / "mpc.json").read_text())
    assert data["stop_reason"] == "interrupted (SIGINT)"
    assert data["stopped_early"] is True
    steps = data["steps"]
    assert 0 < steps < 1200
    assert np.asarray(data["tau"]).shape == (steps, 4)
    assert np.asarray(data["x"]).shape[0] == np.asarray(data["t"]).size == steps + 1
    assert (tmp_path / "mpc.npz").stat().st_size > 0 and (tmp_path / "mpc.png").exists()
    assert "Traceback" not in "".join(run.err)
    assert sum("stopped early" in line for line in run.err) == 1


@pytest.mark.slow
def test_mpc_full_scheme_sigterm__is_not_a_solver_failure_and_exits_143(tmp_path):
    run = Running(["mpc", "--scheme", "full", "--duration", "60", "--out", str(tmp_path)])
    run.wait_for("/1200 steps")
    assert run.stop(signal.SIGTERM) == 143, "".join(run.err)
    data = json.loads((tmp_path / "mpc.json").read_text())
    assert data["stop_reason"] == "terminated (SIGTERM)"
    # The signal did not reach IPOPT: no step was counted as failed because of it.
    assert data["solver_failures"] == 0
    assert 0 < data["steps"] < 1200


def test_plan_sigint_during_the_solve__writes_the_last_iterate_not_converged(tmp_path):
    run = Running(["plan", "--to", "1,0", "--intervals", "500", "--out", str(tmp_path)])
    run.wait_for("solving")
    time.sleep(1.0)
    assert run.stop(signal.SIGINT) == 130, "".join(run.out + run.err)
    data = json.loads((tmp_path / "plan.json").read_text())
    assert data["stop_reason"] == "interrupted (SIGINT)"
    assert data["success"] is False and data["outcome"] == "not_converged"
    assert data["status"] != "Solve_Succeeded"
    assert np.asarray(data["tau"]).shape == (500, 4)
    assert (tmp_path / "plan.npz").stat().st_size > 0 and (tmp_path / "plan.png").exists()


def test_simulate_sigterm__keeps_the_samples_so_far_and_exits_143(tmp_path):
    run = Running(["simulate", "--duration", "3600", "--euler", "0,1.5,0", "--rates", "1,20,1",
                   "--out", str(tmp_path)])
    run.wait_for("simulating")
    time.sleep(1.0)
    assert run.stop(signal.SIGTERM) == 143, "".join(run.err)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["stop_reason"].startswith("terminated (SIGTERM) at t=")
    assert 2 < summary["samples"] < 360_001  # stopped well before the end
    kept = SimulationResult.load(tmp_path / "trajectory.npz")
    assert kept.t.size == summary["samples"] and kept.stop_reason == summary["stop_reason"]
    assert np.all(np.isfinite(kept.x))


def test_run_loop__a_signal_stops_it_at_the_next_step_boundary():
    """A real SIGINT sent from inside step 3 (in the main thread, as a user's Ctrl-C)."""
    x0 = np.zeros(2)

    def control(k, t, y):
        if k == 3:
            os.kill(os.getpid(), signal.SIGINT)
        return MpcStep(u=np.array([1.0]), success=True, status="ok", iterations=1,
                       solve_time_s=0.0, fallback=False)

    loop = run_loop(x0=x0, steps=50, dt=0.1, control=control,
                    plant=lambda x, u, t, dt: x + dt * np.array([x[1], u[0]]),
                    measure=lambda x: x)
    # Step 3 finishes (its control was computed), step 4 never starts.
    assert loop.u.shape == (4, 1) and loop.x.shape == (5, 2)
    assert loop.stop_reason == "interrupted (SIGINT)" and loop.stopped_early
    np.testing.assert_allclose(loop.x[-1], [0.06, 0.4])  # the double integrator, 4 steps of 1


def test_run_loop__a_plant_integrator_failure_is_a_stop_reason():
    robot = _paper()
    plant = Plant(robot, tol=1e-30)  # cvodes refuses the accuracy asked: CV_TOO_MUCH_ACC
    x0 = robot.state_from_rotation(np.eye(3), position=(0, 0), d=[0.5] * 4)
    loop = run_loop(x0=x0, steps=5, dt=0.05, plant=lambda x, u, t, dt: plant.step(x, u, dt),
                    measure=lambda x: x,
                    control=lambda k, t, y: MpcStep(u=np.zeros(4), success=True, status="ok",
                                                    iterations=0, solve_time_s=0.0,
                                                    fallback=False))
    assert loop.stop_reason.startswith("plant integration failed at t=0 s")
    assert "CV_TOO_MUCH_ACC" in loop.stop_reason
    assert loop.u.shape == (0, 4) and loop.x.shape == (1, robot.nx)


def test_simulate__a_spin_too_fast_for_the_tolerance_ends_with_a_stop_reason():
    robot = _paper()
    x0 = robot.state_from_euler([0, 0, 0, 0, 0, 0.5, 0.5, 0.5, 0.5], [0, 1e6, 0, 0, 0, 0, 0])
    start = time.perf_counter()
    res = simulate(robot, x0, "hold", np.arange(0.0, 10.005, 0.01))
    assert time.perf_counter() - start < 60  # it hung for over 300 s before the bound
    assert res.failed and "CV_TOO_MUCH_WORK" in res.stop_reason
    assert "too fast for the tolerance" in res.stop_reason
    assert res.t.size == 1


def test_simulate__the_step_budget_ends_the_run_with_a_stop_reason():
    robot = _paper()
    x0 = robot.state_from_euler([0, 1.5, 0, 0, 0, 0.5, 0.5, 0.5, 0.5], [1, 20, 1, 0, 0, 0, 0])
    t = np.arange(0.0, 20.005, 0.01)
    res = simulate(robot, x0, "hold", t, max_steps=2000)
    assert res.failed and res.stop_reason.startswith("integrator work limit: more than 2000")
    assert 1 < res.t.size < t.size
    full = simulate(robot, x0, "hold", t[:res.t.size])
    np.testing.assert_allclose(res.x, full.x, atol=1e-8)  # what was kept is the real run


def test_simulate__stop_is_polled_between_chunks():
    robot = _paper()
    x0 = robot.state_from_euler([0, 1.5, 0, 0, 0, 0.5, 0.5, 0.5, 0.5], [0, 2, 0, 0, 0, 0, 0])
    calls = []

    def stop():
        calls.append(1)
        return "asked" if len(calls) > 2 else None

    res = simulate(robot, x0, "hold", np.arange(0.0, 10.005, 0.01), stop=stop)
    assert res.stop_reason == f"asked at t={2 * CHUNK * 0.01:.6g} s"
    assert res.t.size == 2 * CHUNK + 1 and not res.failed
