"""Layout and the NLP functions an RTI scheme uses, checked against finite differences."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from ocp_cases import min_energy_problem, min_time_problem

import ocp


def _fd_jacobian(fun, w: np.ndarray, p: np.ndarray, h: float = 1e-6) -> np.ndarray:
    base = np.asarray(fun(w, p)).ravel()
    cols = []
    for i in range(w.size):
        dw = np.zeros_like(w)
        dw[i] = h
        cols.append((np.asarray(fun(w + dw, p)).ravel() - np.asarray(fun(w - dw, p)).ravel())
                    / (2 * h))
    return np.column_stack(cols) if cols else np.zeros((base.size, 0))


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(0)


def test_pack_unpack__round_trips_and_is_stage_wise(rng: np.random.Generator) -> None:
    tr = ocp.transcribe(min_time_problem(5))
    x, u = rng.normal(size=(6, 2)), rng.normal(size=(5, 1))
    w = tr.pack(x, u, T=2.5)
    x2, u2, T = tr.unpack(w)
    np.testing.assert_array_equal(x2, x)
    np.testing.assert_array_equal(u2, u)
    assert T == 2.5
    # stage k = [x_k, T_k, u_k]
    np.testing.assert_array_equal(w[:4], [x[0, 0], x[0, 1], 2.5, u[0, 0]])


def test_jac_g__matches_finite_differences(rng: np.random.Generator) -> None:
    tr = ocp.transcribe(min_time_problem(4))
    w, p = rng.normal(size=tr.nw) + 1.0, tr.parameters(np.array([0.1, -0.2]))
    jac = tr.jac_g_function(w, p)[1].full()
    fd = _fd_jacobian(lambda a, b: tr.g_function(a, b).full(), w, p)
    np.testing.assert_allclose(jac, fd, atol=1e-6)


def test_residual__gives_the_cost_and_its_jacobian(rng: np.random.Generator) -> None:
    tr = ocp.transcribe(min_energy_problem(6, residual=True))
    w, p = rng.normal(size=tr.nw), tr.parameters(np.zeros(2))
    res, jac = (a.full() for a in tr.residual_function(w, p))
    assert float(tr.f_function(w, p)) == pytest.approx(0.5 * float(res.ravel() @ res.ravel()))
    np.testing.assert_allclose(jac, _fd_jacobian(
        lambda a, b: tr.residual_function(a, b)[0].full(), w, p), atol=1e-6)
    grad = tr.grad_f_function(w, p)[1].full().ravel()
    np.testing.assert_allclose(grad, jac.T @ res.ravel(), atol=1e-10)


def test_gaps__vanish_on_an_exact_simulation() -> None:
    # RK4 is exact for a double integrator under constant u, so exact states close every gap.
    tr = ocp.transcribe(min_energy_problem(5))
    t = np.linspace(0.0, 1.0, 6)
    u = np.full((5, 1), 0.7)
    x = np.column_stack([0.35 * t**2, 0.7 * t])
    g = tr.g_function(tr.pack(x, u), tr.parameters(np.zeros(2))).full().ravel()
    # Equality rows: gaps, x_0 - x0, then x_N - target last; all but the last vanish.
    np.testing.assert_allclose(g[tr.equality][:-2], 0.0, atol=1e-12)
    assert np.abs(g[tr.equality][-2:]).max() > 0.1


def test_stage_structure__sums_to_the_nlp_size() -> None:
    tr = ocp.transcribe(min_time_problem(7), ocp.MultipleShooting(substeps=3))
    assert sum(tr.stage_nx) + sum(tr.stage_nu) == tr.nw
    assert sum(tr.stage_nx[1:]) + sum(tr.stage_ng) == tr.ng
    jac = ca.Function("j", [tr.nlp["x"], tr.nlp["p"]],
                      [ca.jacobian(tr.nlp["g"], tr.nlp["x"])]).sparsity_out(0)
    # Each constraint row touches at most two consecutive stages (banded, stage-wise).
    stage_of = np.repeat(np.arange(8), [a + b for a, b in zip(tr.stage_nx, tr.stage_nu,
                                                                strict=True)])
    rows, cols = jac.get_triplet()
    for r in set(rows):
        stages = {stage_of[c] for c, rr in zip(cols, rows, strict=True) if rr == r}
        assert max(stages) - min(stages) <= 1
