"""Problems on a double integrator with known answers, shared by the ocp tests."""

from __future__ import annotations

import casadi as ca
import numpy as np

import ocp

REST_TO_REST = ca.DM([1.0, 0.0])  # target (position m, velocity m/s)


def min_energy_problem(intervals: int, *, residual: bool = False, **kwargs) -> ocp.Problem:
    """x: 0 -> 1 at rest in T = 1 s minimising int u^2 dt; optimum u = 6 - 12 t, cost 12."""
    cost = {"stage_residual": lambda x, u, r: np.sqrt(2.0) * u} if residual else \
        {"stage_cost": lambda x, u, r: ca.sumsqr(u)}
    return ocp.Problem(model=ocp.DoubleIntegrator(), horizon=1.0, intervals=intervals,
                       terminal_constraints=lambda x, r: x - REST_TO_REST, **cost, **kwargs)


def min_time_problem(intervals: int) -> ocp.Problem:
    """x: 0 -> 1 at rest with |u| <= 1 in minimum time; optimum T = 2 s, u = +1 then -1."""
    return ocp.Problem(model=ocp.DoubleIntegrator(), horizon=3.0, intervals=intervals,
                       lbu=[-1.0], ubu=[1.0], free_time=True, time_bounds=(0.1, 10.0),
                       time_cost=1.0, terminal_constraints=lambda x, r: x - REST_TO_REST)


