"""State bounds hold at the integrator's inner sub-step states, not only at the nodes."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

import ocp

N, T, SUBSTEPS, Q_MAX = 3, 2.0, 4, 0.5


def _positions_at_substeps(result: ocp.OcpResult) -> np.ndarray:
    """Exact positions at the inner sub-step times under the piecewise-constant controls."""
    s = np.arange(1, SUBSTEPS) * (T / N) / SUBSTEPS
    q, v, a = result.x[:-1, :1], result.x[:-1, 1:], result.u[:, :1]
    return q + v * s + 0.5 * a * s**2


def _solve(bound_substeps: bool) -> ocp.OcpResult:
    # Launched upwards at 2 m/s, back to rest at 0: the position peaks between nodes.
    problem = ocp.Problem(model=ocp.DoubleIntegrator(), horizon=T, intervals=N,
                          ubx=[Q_MAX, np.inf], stage_cost=lambda x, u, r: ca.sumsqr(u),
                          terminal_constraints=lambda x, r: x)
    method = ocp.MultipleShooting(substeps=SUBSTEPS, bound_substeps=bound_substeps)
    result = ocp.build_solver(ocp.transcribe(problem, method)).solve(np.array([0.0, 2.0]))
    assert result.success, result.status
    return result


@pytest.mark.parametrize("bound_substeps", [False, True])
def test_node_bounds__hold_either_way(bound_substeps: bool) -> None:
    assert _solve(bound_substeps).x[:, 0].max() <= Q_MAX + 1e-6


def test_substep_states__overshoot_without_substep_bounds() -> None:
    # Guards the next test: this case does overshoot between nodes when only nodes are bounded.
    assert _positions_at_substeps(_solve(False)).max() > Q_MAX + 0.02


def test_substep_states__stay_within_bounds_with_substep_bounds() -> None:
    assert _positions_at_substeps(_solve(True)).max() <= Q_MAX + 1e-6


def test_substep_bounds__add_rows_only_for_bounded_states() -> None:
    problem = ocp.Problem(model=ocp.DoubleIntegrator(), horizon=T, intervals=N,
                          ubx=[Q_MAX, np.inf])
    on = ocp.transcribe(problem, ocp.MultipleShooting(substeps=SUBSTEPS))
    off = ocp.transcribe(problem, ocp.MultipleShooting(substeps=SUBSTEPS, bound_substeps=False))
    assert on.ng - off.ng == N * (SUBSTEPS - 1)  # one bounded state, 3 inner states per stage
