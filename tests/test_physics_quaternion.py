"""The singularity-free (quaternion) form: agreement with the Euler form, and physics through the
poses where the Euler form is singular (docs/physics.md, item 7)."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from reference_lagrange import omega_body_eq12, quaternion_to_matrix, random_euler_pose
from test_physics_invariants import (
    DAMPED,
    PAPER_Q,
    PAPER_RATES,
    eval_rows,
    measured_rocking_period,
    random_state,
)

from sphererobot import RobotParams, SphereRobot, simulate
from sphererobot.simulation import Simulator


def _num(v):
    return np.array(v, dtype=float).ravel()


def _qmul(a, b):
    return np.concatenate([[a[0] * b[0] - a[1:] @ b[1:]],
                           a[0] * b[1:] + b[0] * a[1:] + np.cross(a[1:], b[1:])])


# -- agreement with the Euler form -----------------------------------------------------------
def test_quaternion_and_euler_forms__give_same_path_on_paper_case_held():
    p = RobotParams.paper()
    t = np.linspace(0.0, 10.0, 201)
    runs = {}
    for o in ("euler", "quaternion"):
        robot = SphereRobot(p, o)
        x0 = robot.state_from_euler(PAPER_Q, PAPER_RATES)
        res = simulate(robot, x0, "hold", t, rtol=1e-12, atol=1e-12)
        assert res.stop_reason is None
        runs[o] = (robot, res)
    pe, pq = runs["euler"][1].position, runs["quaternion"][1].position
    assert np.linalg.norm(pe[-1]) > 10.0  # a long roll, not a trivial one
    assert np.abs(pe - pq).max() <= 1e-7
    Re = eval_rows(runs["euler"][0].rotation, runs["euler"][1].x)
    Rq = eval_rows(runs["quaternion"][0].rotation, runs["quaternion"][1].x)
    assert np.abs(Re - Rq).max() <= 1e-7


def test_quaternion_and_euler_f__agree_pointwise_at_random_states():
    """Same (q, rates) in both forms: same centre velocity, same rail accelerations, and the
    quaternion form's body angular acceleration equals d/dt of eq. (12) along the Euler flow."""
    p = DAMPED
    re, rq = SphereRobot(p, "euler"), SphereRobot(p, "quaternion")
    x = ca.SX.sym("x", 16)
    u = ca.SX.sym("u", 4)
    w = omega_body_eq12(x[1], x[2], x[9], x[10], x[11])
    wdot = ca.Function("wdot", [x, u], [ca.jtimes(w, x, re.f(x, u))])
    rng = np.random.default_rng(60)
    for _ in range(20):
        q = random_euler_pose(rng, p.rail_min, p.rail_max)
        rates = rng.normal(scale=2.0, size=7)
        tau = rng.normal(scale=2.0, size=4)
        xe = re.state_from_euler(q, rates)
        xq = rq.state_from_euler(q, rates)
        fe, fq = _num(re.f(xe, tau)), _num(rq.f(xq, tau))
        scale = max(1.0, np.abs(fe).max())
        np.testing.assert_allclose(fq[4:6], fe[3:5], atol=1e-12 * scale)  # xdot, ydot
        np.testing.assert_allclose(fq[6:10], fe[5:9], atol=1e-12 * scale)  # d_dot
        np.testing.assert_allclose(fq[13:17], fe[12:16], atol=1e-10 * scale)  # d_ddot
        np.testing.assert_allclose(fq[10:13], _num(wdot(xe, tau)), atol=1e-10 * scale)
        assert float(rq.energy(xq)) == pytest.approx(float(re.energy(xe)), rel=1e-12, abs=1e-12)
        fr_e, n_e = re.contact_force(xe, tau)
        fr_q, n_q = rq.contact_force(xq, tau)
        np.testing.assert_allclose(_num(fr_q), _num(fr_e), atol=1e-10 * scale)
        assert float(n_q) == pytest.approx(float(n_e), rel=1e-10)


# -- at random states ---------------------------------------------------------------------------
def test_quaternion_form__conserves_energy_and_rolls_exactly_at_random_states():
    p = RobotParams.paper()
    robot = SphereRobot(p, "quaternion")
    x = ca.SX.sym("x", robot.nx)
    u = ca.SX.sym("u", robot.nu)
    edot = ca.Function("edot", [x, u], [ca.jtimes(robot.energy(x), x, robot.f(x, u))])
    rng = np.random.default_rng(61)
    for _ in range(20):
        xs = random_state(robot, rng, p)
        xdot = _num(robot.f(xs, np.zeros(4)))
        assert abs(float(edot(xs, np.zeros(4)))) <= 1e-11 * (1 + abs(float(robot.energy(xs))))
        # rolling: the contact point (-R e_z from the centre) is at rest, with the rotation and
        # the world angular velocity computed here from the quaternion
        rot = quaternion_to_matrix(xs[0:4])
        w_world = rot @ xs[10:13]
        v = np.array([xdot[4], xdot[5], 0.0])
        v_contact = v + np.cross(w_world, [0.0, 0.0, -p.radius])
        np.testing.assert_allclose(v_contact, 0.0, atol=1e-13)
        # quaternion kinematics: qdot = 1/2 q (x) (0, w_body), and |q| stays 1
        np.testing.assert_allclose(xdot[0:4], 0.5 * _qmul(xs[0:4], np.r_[0.0, xs[10:13]]),
                                   atol=1e-14)
        assert abs(xs[0:4] @ xdot[0:4]) <= 1e-14


def test_quaternion_norm__attracted_back_to_one_off_the_unit_sphere(robot):
    rng = np.random.default_rng(62)
    xs = random_state(robot, rng, robot.params)
    for scale in (0.9, 1.1):
        xo = xs.copy()
        xo[0:4] *= scale
        rate = xo[0:4] @ _num(robot.f(xo, np.zeros(4)))[0:4]  # 1/2 d|q|^2/dt
        assert np.sign(rate) == np.sign(1 - scale)


# -- through the Euler singularity --------------------------------------------------------------
def test_small_rocking__period_matches_pendulum_formula_quaternion_rail1_down(robot):
    rot = np.diag([1.0, -1.0, -1.0])  # Rx(pi): rail 1 straight down, sin(theta) = 0
    for l in (0.3, 0.8):
        measured, expected = measured_rocking_period(robot, rot, rail=0, l=l)
        assert measured == pytest.approx(expected, rel=1e-3)


def test_quaternion_norm__stays_one_over_60s_held_roll():
    p = RobotParams.paper()
    robot = SphereRobot(p, "quaternion")
    x0 = robot.state_from_euler(PAPER_Q, PAPER_RATES)
    t = np.linspace(0.0, 60.0, 601)
    res = simulate(robot, x0, "hold", t, rtol=1e-12, atol=1e-12)
    assert res.stop_reason is None
    assert np.abs(robot.quaternion_norm(res.x) - 1).max() <= 1e-9
    assert res.max_rolling_residual <= 1e-10
    assert res.energy_drift <= 1e-8


def _rail_targets(tk):
    """Smooth steps: mass 2, 3, 1 and 4 in turn out to 0.8 m, the others at 0.35 m."""
    order = [1, 2, 0, 3]
    ph = min(int(tk // 15), 3)
    new = np.full(4, 0.35)
    new[order[ph]] = 0.8
    old = np.full(4, 0.5) if ph == 0 else np.full(4, 0.35)
    if ph > 0:
        old[order[ph - 1]] = 0.8
    s = min(1.0, (tk - 15 * ph) / 2.0)
    s = s * s * (3 - 2 * s)
    return old + s * (new - old)


@pytest.fixture(scope="module")
def torque_driven_roll():
    """60 s from rest with rail 1 straight up; torques piecewise constant on a 0.04 s grid.

    The torque at each sample is the holding torque plus a PD term toward the rail targets
    (feedback, so the masses stay in their rails; open loop the roll is chaotic, PHYSICS item
    9). The run is one uninterrupted chain of the package's integrator steps; it is replayed
    with ``simulate`` second by second from the same states to check ``stop_reason``.
    """
    p = RobotParams.paper()
    robot = SphereRobot(p, "quaternion")
    x0 = robot.state_from_rotation(np.eye(3), (0.0, 0.0), [0.5] * 4, (0, 0, 0), (0, 0, 0, 0))
    dt = 0.04
    t = np.linspace(0.0, 60.0, 1501)
    kp = 30.0
    kd = 2 * np.sqrt(kp * p.moving_mass)
    sim = Simulator(robot, rtol=1e-12, atol=1e-12)
    X, taus = [x0], []
    x = x0
    for tk in t[:-1]:
        d, dd = x[robot.rail_indices], x[robot.rail_rate_indices]
        u = _num(robot.holding_torque(x)) + p.pulley_radius * (kp * (_rail_targets(tk) - d)
                                                                - kd * dd)
        taus.append(u)
        x = sim.step(x, u, dt)
        X.append(x)
    return robot, t, np.array(X), np.array(taus), sim


def test_torque_driven_roll__simulate_replays_it_within_rails(torque_driven_roll):
    robot, t, X, taus, sim = torque_driven_roll
    seg = 25
    worst = 0.0
    for s0 in range(0, t.size - 1, seg):
        s1 = min(s0 + seg, t.size - 1)
        res = simulate(robot, X[s0], taus[s0:s1], t[s0:s1 + 1], rtol=1e-12, atol=1e-12,
                       simulator=sim)
        assert res.stop_reason is None, res.stop_reason
        np.testing.assert_allclose(res.tau[:-1], taus[s0:s1], atol=0)
        worst = max(worst, np.abs(res.x - X[s0:s1 + 1]).max())
    assert worst <= 1e-9
    d = X[:, robot.rail_indices]
    assert d.min() >= robot.params.rail_min and d.max() <= robot.params.rail_max
    assert np.abs(taus).max() <= robot.params.torque_limit


def test_torque_driven_roll__passes_near_vertical_rail_poses(torque_driven_roll):
    robot, t, X, _, _ = torque_driven_roll
    R = np.array([np.array(robot.rotation(xk), dtype=float) for xk in X])
    sin_theta = np.sqrt(np.clip(1 - R[:, 2, 2] ** 2, 0, None))
    assert sin_theta[t > 2.0].min() < 1e-2  # rail 1 close to vertical again mid-run
    assert R[:, 2, 2].min() < -0.5  # and far from it: rail 1 below the horizon
    assert np.abs(np.diff(X[:, 4:6], axis=0)).sum() > 10.0  # it rolls a long way


def test_torque_driven_roll__energy_change_equals_motor_work(torque_driven_roll):
    """No damping: E(t) - E(0) = int tau . d_dot / r dt, which for torques constant on each
    interval is exactly sum_k tau_k . (d(t_k+1) - d(t_k)) / r."""
    robot, _t, X, taus, _ = torque_driven_roll
    r = robot.params.pulley_radius
    dd = np.diff(X[:, robot.rail_indices], axis=0)
    W = np.concatenate([[0.0], np.cumsum(np.einsum("ki,ki->k", taus, dd) / r)])
    E = eval_rows(robot.energy, X).ravel()
    assert np.abs(W).max() > 1.0  # the motors do real work
    err = np.abs((E - E[0]) - W).max()
    assert err <= 1e-8 * np.abs(W).max(), f"energy balance error {err:.3g}"


def test_torque_driven_roll__rolls_exactly_and_keeps_unit_quaternion(torque_driven_roll):
    robot, _t, X, taus, _ = torque_driven_roll
    assert np.abs(eval_rows(robot.rolling_residual, X)).max() <= 1e-10
    # independent rolling check: contact point at rest, from the quaternion computed here
    R = robot.params.radius
    worst = 0.0
    for xk, uk in zip(X[:-1], taus):
        xdot = _num(robot.f(xk, uk))
        w_world = quaternion_to_matrix(xk[0:4]) @ xk[10:13]
        v_c = np.array([xdot[4], xdot[5], 0.0]) + np.cross(w_world, [0.0, 0.0, -R])
        worst = max(worst, np.abs(v_c).max())
    assert worst <= 1e-10
    assert np.abs(robot.quaternion_norm(X) - 1).max() <= 1e-9
