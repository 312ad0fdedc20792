"""Tests aimed at classes of bugs a looser suite let through.

Each test is written against an independent formula or a known answer, so that a plausible
slip (a wrong factor in a hand-written Jacobian, a constraint one node late, a weight swapped
for another) changes a number the test checks tightly:

- the hand-written RK4 step Jacobian against CasADi's AD of the same step, to 1e-10;
- the model's own RK4 step ``robot.F`` against the OCP layer's step, to 1e-15;
- path constraints with node-wise bounds on a double integrator whose answer is a linear
  least-norm problem solved here with numpy;
- the tracker's cost against its documented weights, by a formula written out here.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

import ocp
from ocp.integrators import compiled_step, make_step, rk4_step_jacobian
from ocp.rolling.tracking import TrackingSpec, build_tracker, tracking_residuals
from sphererobot import SphereRobot


def _random_state(robot: SphereRobot, rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    p = robot.params
    d = rng.uniform(p.rail_min + 0.2 * (p.rail_max - p.rail_min),
                    p.rail_max - 0.2 * (p.rail_max - p.rail_min), 4)
    return robot.state_from_rotation(q / np.linalg.norm(q), position=rng.normal(size=2), d=d,
                                     omega_body=rng.normal(size=3),
                                     d_dot=rng.normal(scale=0.1, size=4))


def _pendulum() -> ca.Function:
    """A small nonlinear model with parameters, (x, u, theta) -> xdot."""
    x, u, th = ca.SX.sym("x", 3), ca.SX.sym("u", 2), ca.SX.sym("th", 2)
    xdot = ca.vertcat(x[1], -th[0] * ca.sin(x[0]) + u[0] * ca.cos(x[2]),
                      th[1] * x[0] * x[1] - u[1] ** 3)
    return ca.Function("f", [x, u, th], [xdot])


# -- the hand-written step Jacobian against AD ---------------------------------------------------
@pytest.mark.parametrize("substeps", [1, 2, 3])
def test_rk4_step_jacobian__equals_casadi_ad_to_1e_10_on_a_nonlinear_model(substeps):
    f = _pendulum()
    hand = rk4_step_jacobian(f, 3, 2, substeps)
    ad = make_step(f, 3, 2, "rk4", substeps, theta_differentiable=False).jacobian()
    rng = np.random.default_rng(substeps)
    for _ in range(5):
        args = [rng.normal(size=3), rng.normal(size=2), rng.uniform(0.05, 0.5),
                rng.uniform(0.5, 2.0, size=2)]
        outs = [np.zeros((3, 1)), np.zeros((3, substeps - 1))]
        for a, b in zip(hand(*args, *outs), ad(*args, *outs), strict=True):
            np.testing.assert_allclose(np.array(a), np.array(b), rtol=0, atol=1e-10)


def test_rk4_step_jacobian__equals_casadi_ad_to_1e_10_on_the_robot(robot):
    hand = rk4_step_jacobian(robot.f, robot.nx, robot.nu, 2)
    ad = make_step(robot.f, robot.nx, robot.nu, "rk4", 2, theta_differentiable=False)
    ad = ad.expand().jacobian()
    rng = np.random.default_rng(7)
    for _ in range(3):
        args = [_random_state(robot, rng), rng.normal(scale=0.2, size=4), 0.05, robot.p_default]
        outs = [np.zeros(robot.nx), np.zeros((robot.nx, 1))]
        hand_out, ad_out = hand(*args, *outs), ad(*args, *outs)
        assert max(float(np.abs(np.array(b)).max()) for b in ad_out) > 0.1  # not all zero
        for a, b in zip(hand_out, ad_out, strict=True):
            np.testing.assert_allclose(np.array(a), np.array(b), rtol=0, atol=1e-10)


# -- one RK4 ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("substeps", [1, 2, 4])
def test_model_step__equals_the_ocp_step_to_1e_15(robot, substeps):
    """``robot.F`` and :func:`ocp.integrators.make_step` are the same RK4, step for step."""
    step = make_step(robot.f, robot.nx, robot.nu, "rk4", substeps)
    model_step = robot.rk4_step(substeps)
    rng = np.random.default_rng(substeps)
    for _ in range(3):
        x, tau = _random_state(robot, rng), rng.normal(scale=0.2, size=4)
        ours = np.array(model_step(x, tau, 0.05, robot.p_default)).ravel()
        theirs = np.array(step(x, tau, 0.05, robot.p_default)[0]).ravel()
        np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-15)


def test_compiled_step__and_its_jacobian_equal_the_interpreted_step(robot):
    fast = compiled_step(robot, substeps=2)
    step = make_step(robot.f, robot.nx, robot.nu, "rk4", 2, theta_differentiable=False)
    ad = step.expand().jacobian()
    rng = np.random.default_rng(2)
    x, tau = _random_state(robot, rng), rng.normal(scale=0.2, size=4)
    args = [x, tau, 0.05, robot.p_default]
    for a, b in zip(fast(*args), step(*args), strict=True):
        np.testing.assert_allclose(np.array(a), np.array(b), rtol=0, atol=1e-14)
    outs = [np.zeros(robot.nx), np.zeros((robot.nx, 1))]
    for a, b in zip(fast.jacobian()(*args, *outs), ad(*args, *outs), strict=True):
        np.testing.assert_allclose(np.array(a), np.array(b), rtol=0, atol=1e-10)


@pytest.mark.parametrize("substeps", [0, 1.5, True])
def test_compiled_step__refuses_a_bad_substep_count(robot, substeps):
    with pytest.raises(ValueError, match=f"substeps={substeps!r} must be an integer >= 1"):
        compiled_step(robot, substeps)


# -- constraints at the right node ---------------------------------------------------------------
N, T, PINNED, C = 8, 2.0, 3, 0.6  # 8 intervals in 2 s; position 0.6 m pinned at node 3


def _least_norm_answer() -> np.ndarray:
    """The controls of min sum dt u_k^2 with p_PINNED = C, p_N = 1, v_N = 0, from rest.

    The double integrator under piecewise-constant u is discretised exactly (RK4 is exact on
    it), so the problem is min |u|^2 subject to A u = b, whose answer is A^T (A A^T)^-1 b.
    """
    dt = T / N

    def row(node: int, what: str) -> np.ndarray:
        # p_n = sum_{k<n} (dt^2/2 + (n-1-k) dt^2) u_k, v_n = sum_{k<n} dt u_k (from rest).
        r = np.zeros(N)
        for k in range(node):
            r[k] = dt * dt * (0.5 + node - 1 - k) if what == "p" else dt
        return r

    a = np.array([row(PINNED, "p"), row(N, "p"), row(N, "v")])
    b = np.array([C, 1.0, 0.0])
    return a.T @ np.linalg.solve(a @ a.T, b)


def _pinned_problem() -> ocp.Problem:
    lbg = np.full((N, 1), -np.inf)
    ubg = np.full((N, 1), np.inf)
    lbg[PINNED] = ubg[PINNED] = C
    # dt u^2 as a least-squares stage: the compiled step has no second derivatives.
    return ocp.Problem(model=ocp.DoubleIntegrator(), horizon=T, intervals=N,
                       stage_residual=lambda x, u, r: np.sqrt(2.0) * u,
                       path_constraints=lambda x, u: x[0], lbg=lbg, ubg=ubg,
                       terminal_constraints=lambda x, r: x - ca.DM([1.0, 0.0]))


GN = {"hessian": "gauss-newton"}


@pytest.mark.parametrize("compiled, options", [
    (False, ocp.SolverOptions(solver="ipopt", **GN)),
    (True, ocp.SolverOptions(solver="ipopt", **GN)),
    (True, ocp.SolverOptions(solver="sqp", qpsol="hpipm", **GN)),
    (False, ocp.SolverOptions(solver="fatrop")),  # exact Hessian only: not compiled
], ids=["ipopt", "ipopt-compiled", "sqp-hpipm-compiled", "fatrop"])
def test_node_wise_path_constraint__holds_at_its_own_node_x_k(compiled, options):
    method = ocp.MultipleShooting(compiled=compiled)
    result = ocp.build_solver(ocp.transcribe(_pinned_problem(), method), options).solve(
        np.zeros(2))
    assert result.success, result.status
    assert result.x[PINNED, 0] == pytest.approx(C, abs=1e-8)
    # One node late would pin x_4 instead: it is nowhere near C in the answer.
    assert abs(result.x[PINNED + 1, 0] - C) > 0.05
    np.testing.assert_allclose(result.u[:, 0], _least_norm_answer(), rtol=0, atol=1e-6)


def test_path_constraint_with_u__sees_the_control_of_its_own_interval():
    """``h(x_k, u_k) = u_k`` bounded at node k only caps the control on [t_k, t_k+1)."""
    lbg = np.full((N, 1), -np.inf)
    ubg = np.full((N, 1), np.inf)
    ubg[0] = 0.5  # without it u_0 is about 1.9
    problem = ocp.Problem(model=ocp.DoubleIntegrator(), horizon=T, intervals=N,
                          stage_cost=lambda x, u, r: ca.sumsqr(u),
                          path_constraints=lambda x, u: u[0], lbg=lbg, ubg=ubg,
                          terminal_constraints=lambda x, r: x - ca.DM([1.0, 0.0]))
    result = ocp.build_solver(ocp.transcribe(problem)).solve(np.zeros(2))
    assert result.success, result.status
    assert result.u[0, 0] == pytest.approx(0.5, abs=1e-7)
    assert result.u[1, 0] > 0.6  # the next interval is free, and takes up the slack


# -- the tracker's cost against its documented weights --------------------------------------------
SPEC = TrackingSpec(position_weight=3.0, terminal_weight=5.0, torque_weight=0.11,
                    velocity_weight=0.7, intervals=4)


def _rotation(q: np.ndarray) -> np.ndarray:
    """Body to floor rotation of the unit quaternion (w, x, y, z)."""
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def _documented_stage_cost(robot, x, tau, r, spec) -> float:
    """Half the squared weighted errors, written out (a flat floor)."""
    i = robot.index
    rot = _rotation(x[0:4])
    omega = rot @ x[[i("wx"), i("wy"), i("wz")]]  # floor frame
    # Rolling without slip: v = omega x (R e_z), so (vx, vy) = R (omega_y, -omega_x).
    velocity = robot.params.radius * np.array([omega[1], -omega[0]])
    rail_speeds = x[[i(f"d{k}_dot") for k in range(1, 5)]]
    return 0.5 * (spec.position_weight ** 2 * np.sum((x[[i("x"), i("y")]] - r[0:2]) ** 2)
                  + spec.velocity_weight ** 2 * (np.sum((velocity - r[2:4]) ** 2)
                                                 + omega[2] ** 2 + np.sum(rail_speeds ** 2))
                  + spec.torque_weight ** 2 * np.sum(tau ** 2))


def _documented_terminal_cost(robot, x, r, spec) -> float:
    i = robot.index
    omega = _rotation(x[0:4]) @ x[[i("wx"), i("wy"), i("wz")]]
    velocity = robot.params.radius * np.array([omega[1], -omega[0]])
    return 0.5 * (spec.terminal_weight ** 2 * np.sum((x[[i("x"), i("y")]] - r[0:2]) ** 2)
                  + spec.velocity_weight ** 2 * np.sum((velocity - r[2:4]) ** 2))


def test_rotation_formula__is_the_models(robot):
    x = _random_state(robot, np.random.default_rng(3))
    np.testing.assert_allclose(np.array(robot.rotation(x)), _rotation(x[0:4]), atol=1e-14)


def test_tracking_residuals__cost_is_the_documented_weighted_sum(robot):
    stage, terminal = tracking_residuals(robot, SPEC)
    xs, us, rs = ca.SX.sym("x", robot.nx), ca.SX.sym("u", 4), ca.SX.sym("r", 4)
    stage_fn = ca.Function("l", [xs, us, rs], [0.5 * ca.sumsqr(stage(xs, us, rs))])
    terminal_fn = ca.Function("V", [xs, rs], [0.5 * ca.sumsqr(terminal(xs, rs))])
    rng = np.random.default_rng(11)
    for _ in range(5):
        x, tau, r = _random_state(robot, rng), rng.normal(size=4), rng.normal(size=4)
        assert float(stage_fn(x, tau, r)) == pytest.approx(
            _documented_stage_cost(robot, x, tau, r, SPEC), rel=1e-12)
        assert float(terminal_fn(x, r)) == pytest.approx(
            _documented_terminal_cost(robot, x, r, SPEC), rel=1e-12)


def test_tracker_objective__is_the_documented_cost_over_the_horizon(robot):
    """The built tracker's NLP objective: sum_k dt l(x_k, u_k, r_k) + V(x_N, r_N)."""
    tracker = build_tracker(robot, SPEC)
    tr = tracker.controller.transcription
    objective = ca.Function("J", [tr.nlp["x"], tr.nlp["p"]], [tr.nlp["f"]])
    rng = np.random.default_rng(5)
    x = np.array([_random_state(robot, rng) for _ in range(SPEC.intervals + 1)])
    u = rng.normal(scale=0.1, size=(SPEC.intervals, 4))
    refs = rng.normal(size=(SPEC.intervals + 1, 4))
    got = float(objective(tr.pack(x, u), tr.parameters(x[0], refs)))
    # The masses lie inside the soft rail range, so its slack terms are zero.
    want = sum(SPEC.dt * _documented_stage_cost(robot, x[k], u[k], refs[k], SPEC)
               for k in range(SPEC.intervals))
    want += _documented_terminal_cost(robot, x[-1], refs[-1], SPEC)
    assert got == pytest.approx(want, rel=1e-12)
