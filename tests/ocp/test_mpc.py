"""MPC on a double integrator: set-point convergence, warm starts, the failure fallback and the
closed loop's bookkeeping (failures counted, an interrupted run kept)."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

import ocp
from ocp.closed_loop import run_loop
from ocp.mpc import MpcController, MpcOptions, MpcStep

DT = 0.1  # control period and interval length [s]
N = 20  # horizon intervals
U_MAX = 2.0  # |u| bound [m/s^2]
TARGET = np.array([1.0, 0.0])  # position 1 m, at rest

# The exact zero-order-hold discretisation of q'' = u, written out here rather than taken
# from the predictor.
A = np.array([[1.0, DT], [0.0, 1.0]])
B = np.array([0.5 * DT**2, DT])


def _plant(x: np.ndarray, u: np.ndarray, t: float = 0.0, dt: float = DT) -> np.ndarray:
    assert dt == DT
    return A @ x + B * float(np.asarray(u).ravel()[0])


def _setpoint_problem(**extra) -> ocp.Problem:
    """Least-squares tracking of a reference (position, velocity) r, with |u| <= U_MAX."""
    return ocp.Problem(
        model=ocp.DoubleIntegrator(), horizon=N * DT, intervals=N, lbu=[-U_MAX], ubu=[U_MAX],
        n_ref=2, stage_residual=lambda x, u, r: ca.vertcat(10 * (x[0] - r[0]), x[1] - r[1],
                                                          0.1 * u),
        terminal_residual=lambda x, r: 10 * (x - r), **extra)


@pytest.fixture(scope="module")
def setpoint() -> ocp.Transcription:
    return ocp.transcribe(_setpoint_problem())


@pytest.fixture(scope="module")
def hard_terminal() -> ocp.Transcription:
    # x(T) = r exactly: a start beyond reach in N * DT = 2 s with |u| <= 2 is infeasible.
    return ocp.transcribe(_setpoint_problem(terminal_constraints=lambda x, r: x - r))


def _closed_loop(controller: MpcController, steps: int, x0=(0.0, 0.0)):
    x, xs, log = np.array(x0, float), [np.array(x0, float)], []
    for _ in range(steps):
        s = controller.step(x, TARGET)
        log.append(s)
        x = _plant(x, s.u)
        xs.append(x)
    return np.array(xs), log


@pytest.mark.parametrize("scheme", ["rti", "full"])
def test_mpc__converges_to_set_point_from_rest(setpoint: ocp.Transcription, scheme: str) -> None:
    xs, log = _closed_loop(MpcController(setpoint, MpcOptions(scheme=scheme)), 30)
    assert all(s.success and not s.fallback for s in log)
    u = np.array([s.u[0] for s in log])
    assert np.all(np.abs(u) <= U_MAX + 1e-9)
    assert np.max(np.abs(u)) > U_MAX - 1e-6  # the bound is active: not a trivial case
    # Within 25 periods (2.5 s) at the set-point to 1 mm and 1 mm/s, and it stays there.
    assert np.max(np.abs(xs[25:] - TARGET)) < 1e-3
    assert np.max(np.abs(xs[30] - TARGET)) < 1e-4


def test_mpc__rti_and_full_agree_on_a_linear_quadratic_problem(
        setpoint: ocp.Transcription) -> None:
    # On an LQ problem one SQP step is the solution: the two schemes give the same loop.
    xs_rti, _ = _closed_loop(MpcController(setpoint, MpcOptions(scheme="rti")), 20)
    xs_full, _ = _closed_loop(MpcController(setpoint, MpcOptions(scheme="full")), 20)
    np.testing.assert_allclose(xs_rti, xs_full, atol=1e-5)


def test_full_scheme__warm_start_lowers_iterations(setpoint: ocp.Transcription) -> None:
    _, log = _closed_loop(MpcController(setpoint, MpcOptions(scheme="full")), 15)
    cold = log[0].iterations
    later = [s.iterations for s in log[1:]]
    assert cold >= 5
    assert max(later) < cold
    assert np.median(later) <= cold / 3


@pytest.mark.parametrize("steps_before", [1, 3, 8, 14])
def test_rti__shifted_warm_start_needs_fewer_qp_iterations_than_a_reset(
        setpoint: ocp.Transcription, steps_before: int) -> None:
    controller = MpcController(setpoint, MpcOptions(scheme="rti"))
    xs, _ = _closed_loop(controller, steps_before)
    x = xs[-1]
    warm = controller.step(x, TARGET)
    controller.reset()
    cold = controller.step(x, TARGET)
    assert warm.success and cold.success
    assert warm.iterations < cold.iterations
    np.testing.assert_allclose(warm.u, cold.u, atol=1e-3)  # same problem, same answer


@pytest.mark.parametrize("scheme", ["rti", "full"])
def test_fallback__applies_the_shifted_plan_when_a_solve_fails(
        hard_terminal: ocp.Transcription, scheme: str) -> None:
    controller = MpcController(hard_terminal, MpcOptions(scheme=scheme))
    target = np.array([0.02, 0.0])  # near enough that the planned controls are not at a bound
    first = controller.step(np.zeros(2), target)
    assert first.success and not first.fallback
    _, plan = controller.planned()
    assert abs(plan[1, 0] - plan[0, 0]) > 0.1 and np.max(np.abs(plan)) < U_MAX - 0.1
    # 50 m away: no |u| <= 2 reaches the target in 2 s, so the solve fails.
    failed = controller.step(np.array([50.0, 0.0]), target)
    assert failed.fallback and not failed.success
    np.testing.assert_allclose(failed.u, plan[1], atol=1e-12)
    # The controller recovers on the next feasible measurement.
    recovered = controller.step(_plant(_plant(np.zeros(2), plan[0]), plan[1]), target)
    assert recovered.success and not recovered.fallback
    assert abs(recovered.u[0]) <= U_MAX + 1e-9


@pytest.mark.parametrize("scheme", ["rti", "full"])
def test_run_loop__counts_failures_and_keeps_going(hard_terminal: ocp.Transcription,
                                                   scheme: str) -> None:
    controller = MpcController(hard_terminal, MpcOptions(scheme=scheme))
    steps, glitch = 12, 4

    def control(k: int, t: float, y: np.ndarray) -> MpcStep:
        return controller.step(y, TARGET)

    calls = []

    def measure(x: np.ndarray) -> np.ndarray:
        # One wild measurement (a sensor glitch) makes one step infeasible.
        calls.append(1)
        return x + np.array([50.0, 0.0]) if len(calls) == glitch + 1 else x

    loop = run_loop(x0=np.zeros(2), steps=steps, dt=DT, control=control, plant=_plant,
                    measure=measure, saturate=lambda u: np.clip(u, -U_MAX, U_MAX))
    assert not loop.stopped_early
    assert loop.u.shape == (steps, 1) and loop.x.shape == (steps + 1, 2)
    assert loop.fallback.tolist() == [k == glitch for k in range(steps)]
    assert int(np.sum(~loop.success)) == 1
    assert np.all(np.isfinite(loop.x))
    # The glitch did not throw the plant off: it is still heading to the target.
    assert loop.x[-1, 0] > loop.x[glitch, 0] > 0


def test_run_loop__interrupted_run_returns_what_it_has(setpoint: ocp.Transcription) -> None:
    controller = MpcController(setpoint, MpcOptions(scheme="rti"))
    stop_at = 5

    def control(k: int, t: float, y: np.ndarray) -> MpcStep:
        if k == stop_at:
            raise KeyboardInterrupt
        return controller.step(y, TARGET)

    loop = run_loop(x0=np.zeros(2), steps=20, dt=DT, control=control, plant=_plant,
                    measure=lambda x: x)
    assert loop.stopped_early
    assert loop.u.shape == (stop_at, 1)
    assert loop.x.shape == (stop_at + 1, 2) and loop.t.shape == (stop_at + 1,)
    assert loop.step_time.shape == loop.success.shape == (stop_at,)
    assert len(loop.status) == stop_at
    # What was kept is the real trajectory: replaying the logged controls reproduces it.
    x = np.zeros(2)
    for k in range(stop_at):
        x = _plant(x, loop.u[k])
        np.testing.assert_allclose(loop.x[k + 1], x, atol=1e-14)


def test_run_loop__completed_run_is_not_marked_stopped(setpoint: ocp.Transcription) -> None:
    controller = MpcController(setpoint, MpcOptions(scheme="rti"))
    loop = run_loop(x0=np.zeros(2), steps=6, dt=DT, plant=_plant, measure=lambda x: x,
                    control=lambda k, t, y: controller.step(y, TARGET))
    assert not loop.stopped_early and loop.u.shape == (6, 1) and loop.success.all()


def test_mpc_options__bad_scheme_raises_naming_it() -> None:
    with pytest.raises(ValueError, match="scheme='sqp'"):
        MpcOptions(scheme="sqp")
