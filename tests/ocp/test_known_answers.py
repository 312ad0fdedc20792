"""Known-answer OCPs on a double integrator, solved with every solver and compared."""

from __future__ import annotations

import numpy as np
import pytest
from ocp_cases import min_energy_problem, min_time_problem

import ocp

SOLVERS = {
    "ipopt": ocp.SolverOptions(solver="ipopt"),
    "fatrop": ocp.SolverOptions(solver="fatrop"),
    "sqp-hpipm": ocp.SolverOptions(solver="sqp", qpsol="hpipm"),
    "sqp-hpipm-gn": ocp.SolverOptions(solver="sqp", qpsol="hpipm", hessian="gauss-newton"),
    "ipopt-gn": ocp.SolverOptions(solver="ipopt", hessian="gauss-newton"),
    "ipopt-lbfgs": ocp.SolverOptions(solver="ipopt", hessian="limited-memory"),
    "sqp-qrqp": ocp.SolverOptions(solver="sqp", qpsol="qrqp"),
}


def _solve_min_energy(intervals: int, name: str) -> ocp.OcpResult:
    options = SOLVERS[name]
    problem = min_energy_problem(intervals, residual=options.hessian == "gauss-newton")
    result = ocp.build_solver(ocp.transcribe(problem), options).solve(np.zeros(2))
    assert result.success, result.status
    return result


def _errors(result: ocp.OcpResult) -> tuple[float, float]:
    """Cost error and max control error against u(t) = 6 - 12 t at interval midpoints."""
    mid = 0.5 * (result.t[:-1] + result.t[1:])
    return abs(result.cost - 12.0), float(np.max(np.abs(result.u[:, 0] - (6.0 - 12.0 * mid))))


@pytest.mark.parametrize("name", list(SOLVERS))
def test_min_energy__converges_to_closed_form_as_n_grows(name: str) -> None:
    coarse, fine = _errors(_solve_min_energy(10, name)), _errors(_solve_min_energy(40, name))
    assert fine[0] < 0.01 and fine[1] < 0.01
    assert fine[0] < coarse[0] / 4 and fine[1] < coarse[1] / 2


def test_min_energy__all_solvers_agree() -> None:
    results = {name: _solve_min_energy(20, name) for name in SOLVERS}
    ref = results["ipopt"]
    np.testing.assert_allclose(ref.x[-1], [1.0, 0.0], atol=1e-9)
    for name, result in results.items():
        np.testing.assert_allclose(result.u, ref.u, atol=1e-5, err_msg=name)
        np.testing.assert_allclose(result.x, ref.x, atol=1e-6, err_msg=name)
        assert result.cost == pytest.approx(ref.cost, abs=1e-6), name


def test_min_energy__collocation_agrees_with_rk4() -> None:
    # Both are exact for a double integrator under piecewise-constant u.
    problem = min_energy_problem(10)
    rk4 = ocp.build_solver(ocp.transcribe(problem)).solve(np.zeros(2))
    colloc = ocp.build_solver(ocp.transcribe(problem, ocp.MultipleShooting(
        integrator="collocation", expand=False))).solve(np.zeros(2))
    assert rk4.success and colloc.success
    np.testing.assert_allclose(colloc.u, rk4.u, atol=1e-6)


@pytest.mark.parametrize("name", ["ipopt", "fatrop"])
def test_min_time__is_two_seconds_bang_bang(name: str) -> None:
    n = 20
    solver = ocp.build_solver(ocp.transcribe(min_time_problem(n)), SOLVERS[name])
    result = solver.solve(np.zeros(2))
    assert result.success, result.status
    assert result.horizon == pytest.approx(2.0, abs=1e-4)
    np.testing.assert_allclose(result.u[: n // 2, 0], 1.0, atol=1e-3)
    np.testing.assert_allclose(result.u[n // 2:, 0], -1.0, atol=1e-3)
    np.testing.assert_allclose(result.x[-1], [1.0, 0.0], atol=1e-8)
