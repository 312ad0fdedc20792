"""Re-solves with new parameters rebuild nothing, and warm starts save iterations."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

import ocp


def _target_problem() -> ocp.Problem:
    # Minimum energy to a target r_N given as a parameter; |u| <= 5 is active at both ends.
    return ocp.Problem(model=ocp.DoubleIntegrator(), horizon=1.0, intervals=20, lbu=[-5.0],
                       ubu=[5.0], n_ref=2, stage_cost=lambda x, u, r: ca.sumsqr(u),
                       terminal_constraints=lambda x, r: x - r)


def test_resolve__follows_new_reference_and_x0() -> None:
    solver = ocp.build_solver(ocp.transcribe(_target_problem()))
    first = solver.solve(np.zeros(2), refs=[1.0, 0.0])
    second = solver.solve(np.array([0.1, 0.0]), refs=np.tile([1.1, 0.0], (21, 1)))
    assert first.success and second.success
    np.testing.assert_allclose(first.x[-1], [1.0, 0.0], atol=1e-8)
    np.testing.assert_allclose(second.x[0], [0.1, 0.0], atol=1e-12)
    np.testing.assert_allclose(second.x[-1], [1.1, 0.0], atol=1e-8)
    # A shift of everything by 0.1 in position is the same problem: same controls.
    np.testing.assert_allclose(second.u, first.u, atol=1e-6)


@pytest.mark.parametrize("solver_name", ["ipopt", "sqp"])
def test_warm_start__from_nearby_solution_lowers_iterations(solver_name: str) -> None:
    solver = ocp.build_solver(ocp.transcribe(_target_problem()),
                              ocp.SolverOptions(solver=solver_name))
    nearby = solver.solve(np.zeros(2), refs=[1.0, 0.0])
    cold = solver.solve(np.zeros(2), refs=[1.02, 0.0])
    warm = solver.solve(np.zeros(2), refs=[1.02, 0.0], warm_start=nearby)
    assert nearby.success and cold.success and warm.success
    np.testing.assert_allclose(warm.u, cold.u, atol=1e-6)
    if solver_name == "ipopt":
        assert warm.iterations < cold.iterations
    else:  # a QP: SQP needs one iteration cold, and none more warm
        assert warm.iterations <= cold.iterations


def test_warm_start__at_the_solution_needs_at_most_one_sqp_iteration() -> None:
    solver = ocp.build_solver(ocp.transcribe(_target_problem()), ocp.SolverOptions(solver="sqp"))
    first = solver.solve(np.zeros(2), refs=[1.0, 0.0])
    again = solver.solve(np.zeros(2), refs=[1.0, 0.0], warm_start=first)
    assert again.success and again.iterations <= 1
