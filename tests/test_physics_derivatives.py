"""CasADi derivatives of the model against finite differences; RK4 order of convergence."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from test_physics_invariants import DAMPED, integrate_f, random_state

from sphererobot import SphereRobot

ORIENTATIONS = ("euler", "quaternion")
N_STATES = 5


@pytest.fixture(scope="module", params=ORIENTATIONS)
def robot(request):
    return SphereRobot(DAMPED, request.param)


def _num(v):
    return np.array(v, dtype=float).ravel()


def central_jacobian(fun, z, h=1e-6):
    """Central differences of ``fun(z) -> vector`` with a step relative to each entry."""
    z = np.asarray(z, dtype=float)
    cols = []
    for j in range(z.size):
        hj = h * max(1.0, abs(z[j]))
        zp, zm = z.copy(), z.copy()
        zp[j] += hj
        zm[j] -= hj
        cols.append((fun(zp) - fun(zm)) / (2 * hj))
    return np.column_stack(cols)


def assert_close_jac(J_ad, J_fd, rtol=1e-6):
    scale = max(1.0, np.abs(J_fd).max())
    err = np.abs(J_ad - J_fd).max()
    assert err <= rtol * scale, f"max |AD - FD| = {err:.3g} (scale {scale:.3g})"


def _inputs(robot, seed):
    rng = np.random.default_rng(seed)
    for _ in range(N_STATES):
        yield random_state(robot, rng, DAMPED), rng.normal(scale=2.0, size=4)


def _sym(robot):
    return ca.SX.sym("x", robot.nx), ca.SX.sym("u", robot.nu)


def test_jacobian_of_f__matches_central_differences(robot):
    x, u = _sym(robot)
    jac = ca.Function("J", [x, u], [ca.jacobian(robot.f(x, u), ca.vertcat(x, u))])
    for xs, tau in _inputs(robot, 50):
        z = np.concatenate([xs, tau])
        fd = central_jacobian(lambda zz: _num(robot.f(zz[:robot.nx], zz[robot.nx:])), z)
        assert_close_jac(np.array(jac(xs, tau), dtype=float), fd)


def test_jacobian_of_F__matches_central_differences(robot):
    x, u = _sym(robot)
    dt = ca.SX.sym("dt")
    F = robot.F
    jac = ca.Function("J", [x, u, dt], [ca.jacobian(F(x, u, dt), ca.vertcat(x, u, dt))])
    for xs, tau in _inputs(robot, 51):
        z = np.concatenate([xs, tau, [0.1]])
        fd = central_jacobian(
            lambda zz: _num(F(zz[:robot.nx], zz[robot.nx:robot.nx + 4], zz[-1])), z)
        assert_close_jac(np.array(jac(xs, tau, 0.1), dtype=float), fd)


def test_gradient_of_energy__matches_central_differences(robot):
    x, _ = _sym(robot)
    grad = ca.Function("g", [x], [ca.gradient(robot.energy(x), x)])
    for xs, _ in _inputs(robot, 52):
        fd = central_jacobian(lambda zz: _num(robot.energy(zz)), xs).ravel()
        assert_close_jac(_num(grad(xs)), fd)


def test_jacobian_of_contact_force__matches_central_differences(robot):
    x, u = _sym(robot)
    fr, n = robot.contact_force(x, u)
    out = ca.vertcat(fr, n)
    jac = ca.Function("J", [x, u], [ca.jacobian(out, ca.vertcat(x, u))])

    def fun(zz):
        a, b = robot.contact_force(zz[:robot.nx], zz[robot.nx:])
        return np.concatenate([_num(a), _num(b)])

    for xs, tau in _inputs(robot, 53):
        z = np.concatenate([xs, tau])
        assert_close_jac(np.array(jac(xs, tau), dtype=float), central_jacobian(fun, z))


def test_hessian_of_weighted_f__matches_differences_of_its_gradient(robot):
    x, u = _sym(robot)
    z = ca.vertcat(x, u)
    rng = np.random.default_rng(54)
    c = rng.normal(size=robot.nx)
    s = ca.dot(ca.DM(c), robot.f(x, u))
    hess = ca.Function("H", [x, u], [ca.hessian(s, z)[0]])
    grad = ca.Function("g", [x, u], [ca.gradient(s, z)])
    for xs, tau in _inputs(robot, 55):
        zz0 = np.concatenate([xs, tau])
        fd = central_jacobian(lambda zz: _num(grad(zz[:robot.nx], zz[robot.nx:])), zz0)
        H = np.array(hess(xs, tau), dtype=float)
        np.testing.assert_allclose(H, H.T, rtol=0, atol=1e-10 * max(1, np.abs(H).max()))
        assert_close_jac(H, fd)


@pytest.mark.parametrize("orientation", ORIENTATIONS)
def test_rk4_step__converges_at_fourth_order_against_cvodes(orientation):
    robot = SphereRobot(DAMPED, orientation)
    rng = np.random.default_rng(56)
    x0 = random_state(robot, rng, DAMPED)
    x0[robot.nx - 7:] *= 0.5  # moderate rates: the steps below are in the asymptotic range
    tau = rng.normal(scale=0.5, size=4)
    T = 0.5
    x_ref = integrate_f(robot, x0, tau, np.array([0.0, T]), tol=1e-12)[-1]
    ns = [8, 16, 32, 64]
    errs = np.array([np.abs(_num(robot.rk4_step(n)(x0, tau, T)) - x_ref).max() for n in ns])
    assert errs[-1] > 1e-9, "finest error too close to the reference's own accuracy"
    slopes = np.log2(errs[:-1] / errs[1:])
    assert np.all((slopes > 3.5) & (slopes < 4.5)), f"errors {errs}, slopes {slopes}"
    # F is rk4_step(substeps)
    np.testing.assert_allclose(_num(robot.F(x0, tau, T)),
                               _num(robot.rk4_step(robot.substeps)(x0, tau, T)), atol=0)
