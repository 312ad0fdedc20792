"""Bad input raises ValueError naming the value; solver failures are reported, not raised."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from ocp_cases import REST_TO_REST, min_energy_problem

import ocp


def _problem(**overrides) -> ocp.Problem:
    kwargs = dict(model=ocp.DoubleIntegrator(), horizon=1.0, intervals=10)
    return ocp.Problem(**(kwargs | overrides))


@pytest.mark.parametrize(("overrides", "match"), [
    ({"intervals": 0}, "intervals=0"),
    ({"horizon": -1.0}, "horizon=-1.0"),
    ({"horizon": float("nan")}, "horizon=nan"),
    ({"lbx": [0.0]}, "lbx has 1 entries; 2"),
    ({"lbu": [1.0], "ubu": [0.0]}, "lbu > ubu"),
    ({"ubx": [np.nan, 1.0]}, "ubx=.*NaN"),
    ({"n_ref": -1}, "n_ref=-1"),
    ({"time_cost": 1.0}, "time_cost"),
    ({"free_time": True, "horizon": 5.0, "time_bounds": (0.1, 2.0)}, "horizon=5.0"),
    ({"stage_cost": lambda x, u, r: u * x}, "stage_cost must return a scalar"),
    ({"path_constraints": lambda x, u: x, "lbg": [0.0]}, "lbg has 1 entries; 2"),
    ({"lbg": [0.0]}, "without the constraint function"),
])
def test_problem__bad_value_raises_naming_it(overrides: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        _problem(**overrides)


def test_model__without_dynamics_raises() -> None:
    class NoF:
        nx, nu, state_names, control_names = 1, 1, ("x",), ("u",)

    with pytest.raises(ValueError, match="lacks 'f'"):
        _problem(model=NoF())


@pytest.mark.parametrize(("factory", "kwargs", "match"), [
    (ocp.MultipleShooting, {"integrator": "euler"}, "integrator='euler'.*rk4"),
    (ocp.MultipleShooting, {"substeps": 0}, "substeps=0"),
    (ocp.MultipleShooting, {"vectorised": 1}, "vectorised=1"),
    (ocp.MultipleShooting, {"integrator": "collocation"}, "expand=True"),
    (ocp.SolverOptions, {"solver": "snopt"}, "solver='snopt'.*ipopt"),
    (ocp.SolverOptions, {"hessian": "bfgs"}, "hessian='bfgs'"),
    (ocp.SolverOptions, {"qpsol": "osqp"}, "qpsol='osqp'"),
    (ocp.SolverOptions, {"solver": "fatrop", "hessian": "limited-memory"}, "fatrop"),
    (ocp.SolverOptions, {"max_iter": 0}, "max_iter=0"),
    (ocp.SolverOptions, {"tol": -1.0}, "tol=-1.0"),
    (ocp.SolverOptions, {"mu_strategy": "probing"}, "mu_strategy='probing'.*adaptive"),
    (ocp.SolverOptions, {"retry_monotone": 1}, "retry_monotone=1"),
])
def test_options__bad_value_raises_naming_it(factory, kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        factory(**kwargs)


def test_gauss_newton__without_residual_raises() -> None:
    with pytest.raises(ValueError, match="gauss-newton"):
        ocp.build_solver(ocp.transcribe(min_energy_problem(5)),
                         ocp.SolverOptions(hessian="gauss-newton"))


@pytest.mark.parametrize(("x0", "match"), [
    (np.zeros(3), r"x0 has shape \(3,\)"),
    (np.array([np.nan, 0.0]), "x0=.*nan.* not finite"),
])
def test_solve__bad_x0_raises_naming_it(x0: np.ndarray, match: str) -> None:
    solver = ocp.build_solver(ocp.transcribe(min_energy_problem(5)))
    with pytest.raises(ValueError, match=match):
        solver.solve(x0)


def test_solve__bad_refs_raise() -> None:
    problem = _problem(n_ref=2, terminal_cost=lambda x, r: ca.sumsqr(x - r))
    solver = ocp.build_solver(ocp.transcribe(problem))
    with pytest.raises(ValueError, match="refs are required"):
        solver.solve(np.zeros(2))
    with pytest.raises(ValueError, match=r"refs has shape \(3, 2\)"):
        solver.solve(np.zeros(2), refs=np.zeros((3, 2)))


@pytest.mark.parametrize("options", [
    ocp.SolverOptions(solver="ipopt"),
    ocp.SolverOptions(solver="fatrop", max_iter=200),
    ocp.SolverOptions(solver="sqp", max_iter=30),
], ids=["ipopt", "fatrop", "sqp"])
def test_infeasible_problem__returns_failure_with_status(options: ocp.SolverOptions) -> None:
    # |u| <= 1 needs T >= 2 s to go 0 -> 1 rest to rest; T = 1 s is infeasible.
    problem = _problem(lbu=[-1.0], ubu=[1.0], stage_cost=lambda x, u, r: ca.sumsqr(u),
                       terminal_constraints=lambda x, r: x - REST_TO_REST)
    result = ocp.build_solver(ocp.transcribe(problem), options).solve(np.zeros(2))
    assert result.success is False
    assert result.status not in ("Solve_Succeeded", "0", "")


def test_retry_monotone__solves_a_failed_problem_again_and_counts_both_attempts() -> None:
    """The infeasible roll fails with either barrier update; with the retry the result is
    the monotone attempt's, with the iterations and time of both."""
    problem = _problem(lbu=[-1.0], ubu=[1.0], stage_cost=lambda x, u, r: ca.sumsqr(u),
                       terminal_constraints=lambda x, r: x - REST_TO_REST)
    tr = ocp.transcribe(problem)

    def solve(**kw):
        return ocp.build_solver(tr, ocp.SolverOptions(max_iter=60, **kw)).solve(np.zeros(2))

    adaptive, monotone = solve(mu_strategy="adaptive"), solve()
    both = solve(mu_strategy="adaptive", retry_monotone=True)
    assert not (adaptive.success or monotone.success or both.success)
    assert both.status == monotone.status
    assert both.iterations == adaptive.iterations + monotone.iterations
    np.testing.assert_array_equal(both.w, monotone.w)
