"""The vectorised linearisation of the planner's NLP Jacobian (:mod:`ocp.rk4`).

Four stages per vector instruction, the RK4 loop and its chain rule in hand-written C: every
output of every stage is held against CasADi's own AD of the RK4 step, evaluated stage by
stage, and the NLP Jacobian built on it against the one CasADi's AD assembles.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

import ocp
from ocp.integrators import JACOBIAN_BLOCKS, make_step, mapped_linearisation
from ocp.rk4 import kernel_units
from ocp.simd import mapped_reference


def _pendulum(erf: bool = False) -> ca.Function:
    """A small nonlinear model with parameters, (x, u, theta) -> xdot."""
    x, u, th = ca.SX.sym("x", 3), ca.SX.sym("u", 2), ca.SX.sym("th", 2)
    drive = ca.erf(u[0]) if erf else u[0] * ca.cos(x[2])
    xdot = ca.vertcat(x[1], -th[0] * ca.sin(x[0]) + drive, th[1] * x[0] * x[1] - u[1] ** 3)
    return ca.Function("f", [x, u, th], [xdot])


def _check_stages(f, nx, nu, substeps, n, X, U, P, theta, atol):
    mapped = mapped_linearisation(f, nx, nu, substeps, n)
    assert mapped is not None and mapped.is_a("External")  # compiled, not the stand-in
    out = mapped(X, U, P, theta)
    step = make_step(f, nx, nu, "rk4", substeps, theta_differentiable=False).expand()
    ad = step.jacobian()
    n_inner = substeps - 1
    for k in range(n):
        args = [X[:, k], U[:, k], P[0, k], theta]
        xf, xs = step(*args)
        blocks = ad(*args, xf, xs)
        expected = [xf, xs, *(blocks[j] for j in JACOBIAN_BLOCKS)]
        for i, want in enumerate(expected):
            want = np.array(ca.densify(want))
            cols = want.shape[1]
            got = np.array(ca.densify(out[i]))[:, k * cols:(k + 1) * cols]
            if i == 1:  # xs: n_inner columns per stage
                got = np.array(out[1])[:, k * n_inner:(k + 1) * n_inner]
            np.testing.assert_allclose(got, want, rtol=0, atol=atol,
                                       err_msg=f"output {mapped.name_out(i)}, stage {k}")
    return out


@pytest.mark.parametrize("n", [1, 6])
def test_mapped_linearisation__every_stage_equals_casadi_ad_of_the_step(n):
    """n = 6 leaves two lanes of the second vector unused (they repeat the last stage)."""
    rng = np.random.default_rng(n)
    X, U = rng.normal(size=(3, n)), rng.normal(size=(2, n))
    P = rng.uniform(0.05, 0.3, size=(1, n))  # a different step length at each stage
    out = _check_stages(_pendulum(), 3, 2, 2, n, X, U, P, np.array([1.3, 0.7]), atol=1e-12)
    assert float(np.abs(np.array(ca.densify(out[2]))).max()) > 0.5  # not all zero


def test_mapped_linearisation__on_the_robot_equals_casadi_ad_to_1e_10(robot):
    rng = np.random.default_rng(3)
    n = 5
    X = np.zeros((robot.nx, n))
    X[0:4] = rng.normal(size=(4, n))
    X[0:4] /= np.linalg.norm(X[0:4], axis=0)
    X[4:6] = rng.normal(size=(2, n))
    X[6:10] = rng.uniform(0.2, 0.7, size=(4, n))  # the masses on their rails [m]
    X[10:13] = rng.normal(size=(3, n))
    X[13:17] = rng.normal(scale=0.1, size=(4, n))
    U = rng.normal(scale=0.5, size=(4, n))
    _check_stages(robot.f, robot.nx, robot.nu, 2, n, X, U, np.full((1, n), 0.1),
                  robot.p_default, atol=1e-10)


def test_kernel__refuses_an_operation_without_a_vector_form():
    x, u = ca.SX.sym("x"), ca.SX.sym("u")
    f = ca.Function("g", [x, u], [ca.erf(x) + u])
    with pytest.raises(ValueError, match="no vector translation"):
        kernel_units(f, 1, 1)
    assert mapped_linearisation(f, 1, 1, 2, 4) is None  # the caller's fallback
    assert mapped_reference(f, 4).size_in(0) == (1, 4)


class _Pendulum:
    nx, nu = 3, 2
    state_names, control_names = ("a", "b", "c"), ("u1", "u2")
    p_default = np.array([1.3, 0.7])

    def __init__(self, erf: bool):
        self.f = _pendulum(erf)


@pytest.mark.parametrize(("erf", "vectorised"), [(False, True), (True, True), (False, False)],
                         ids=["vectorised", "scalar-fallback", "scalar-by-option"])
def test_nlp_jacobian__equals_casadi_ad_of_g_with_and_without_the_vector_code(erf, vectorised):
    """With ``erf`` (no vector form) the transcription falls back to the scalar compiled
    Jacobian, as it does with ``vectorised=False``; all must give CasADi's AD of the NLP's
    constraints (with the state bounds at the inner sub-steps and a path constraint, whose
    rows the placement also fills)."""
    problem = ocp.Problem(
        model=_Pendulum(erf), horizon=1.0, intervals=6, lbx=[-2.0, -np.inf, -1.0],
        ubx=[2.0, np.inf, 1.0], lbu=[-3.0, -3.0], ubu=[3.0, 3.0],
        stage_residual=lambda x, u, r: ca.vertcat(u, x[1]),
        path_constraints=lambda x, u, r: x[0] * u[1], lbg=[-1.0], ubg=[1.0],
        terminal_constraints=lambda x, r: x[0:2])
    tr = ocp.transcribe(problem, ocp.MultipleShooting(substeps=3, compiled=True,
                                                      vectorised=vectorised))
    rng = np.random.default_rng(1)
    w, p = rng.normal(size=tr.nw), rng.normal(size=tr.np)
    g, ours = tr.jac_g_function(w, p)
    ad = ca.Function("ad", [tr.nlp["x"], tr.nlp["p"]],
                     [tr.nlp["g"], ca.jacobian(tr.nlp["g"], tr.nlp["x"])])
    g_ad, jac_ad = ad(w, p)
    np.testing.assert_allclose(np.array(g).ravel(), np.array(g_ad).ravel(), rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.array(ca.densify(ours)), np.array(ca.densify(jac_ad)),
                               rtol=0, atol=1e-10)
    assert float(np.abs(np.array(ca.densify(ours))).max()) > 0.5


@pytest.mark.parametrize("substeps", [1, 2, 3])
def test_compiled_step__and_its_jacobian_equal_the_sx_chain_rule_at_every_substep_count(
        substeps, robot):
    """The compiled step (the model's kernel with this sub-step count given at run time) has
    the signature, the Jacobian's names and sparsity, and the values of the SX step and of
    :func:`~ocp.integrators.rk4_step_jacobian`."""
    from ocp.integrators import compiled_step, rk4_step_jacobian

    nx, nu = robot.nx, robot.nu
    step = compiled_step(robot, substeps)
    assert step.is_a("External")
    ref = make_step(robot.f, nx, nu, "rk4", substeps, theta_differentiable=False).expand()
    jac, jac_ref = step.jacobian(), rk4_step_jacobian(robot.f, nx, nu, substeps)
    assert jac.name_in() == jac_ref.name_in() and jac.name_out() == jac_ref.name_out()
    rng = np.random.default_rng(substeps)
    x = np.concatenate([[0.6, 0.0, 0.8, 0.0], [0.3, -0.2], rng.uniform(0.2, 0.7, 4),
                        rng.normal(size=3), rng.normal(scale=0.1, size=4)])
    u, dt = rng.normal(scale=0.5, size=4), 0.12
    got, want = step(x, u, dt, robot.p_default), ref(x, u, dt, robot.p_default)
    for a, b in zip(got, want, strict=True):
        np.testing.assert_allclose(np.array(a), np.array(b), rtol=0, atol=1e-13)
    blocks = jac(x, u, dt, robot.p_default, *got)
    blocks_ref = jac_ref(x, u, dt, robot.p_default, *want)
    for i, (a, b) in enumerate(zip(blocks, blocks_ref, strict=True)):
        assert jac.sparsity_out(i) == jac_ref.sparsity_out(i), jac.name_out(i)
        np.testing.assert_allclose(np.array(ca.densify(a)), np.array(ca.densify(b)), rtol=0,
                                   atol=1e-12, err_msg=jac.name_out(i))
    assert float(np.abs(np.array(ca.densify(blocks[0]))).max()) > 0.5
