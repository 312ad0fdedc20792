"""Physical invariants the model must satisfy (docs/physics.md, "Checks a correct model passes")."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from reference_lagrange import (
    LagrangeReference,
    RefParams,
    euler_rotation_np,
    rail_directions,
    random_euler_pose,
    random_rotation,
)
from scipy.interpolate import CubicSpline

from sphererobot import RobotParams, SphereRobot, simulate

ORIENTATIONS = ("euler", "quaternion")

# Paper case, consistent form of eq. (33) (PHYSICS item 5): the rates fix xdot, ydot by rolling.
PAPER_Q = [0.0, np.pi / 2, np.pi / 2, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]
PAPER_RATES = [0.0, -2 * np.pi, 2 * np.pi, 0.0, 0.0, 0.0, 0.0]
PAPER_END = (-2.8265, 4.9907)  # docs/physics.md, section 3: masses free, no rail stops, 10 s

DAMPED = RobotParams.paper().replace(motor_damping=0.3, rolling_damping=0.2, pulley_radius=0.7,
                                     shell_inertia=(0.3, 0.4, 0.5))


def integrate_f(robot, x0, tau, t, tol):
    """``robot.f`` integrated by cvodes on the output grid ``t`` (no rail stops), rows = times."""
    x = ca.SX.sym("x", robot.nx)
    u = ca.SX.sym("u", robot.nu)
    integ = ca.integrator("ref", "cvodes", {"x": x, "p": u, "ode": robot.f(x, u)}, float(t[0]),
                          list(t[1:]), {"reltol": tol, "abstol": tol, "max_num_steps": 10**6})
    xf = np.array(integ(x0=x0, p=tau)["xf"], dtype=float).T
    return np.vstack([x0, xf])


def eval_rows(fn, X):
    return np.array(fn.map(X.shape[0])(X.T), dtype=float).T


def random_state(robot, rng, params):
    """A random state: Euler angles away from the singularity, or a random rotation."""
    if robot.orientation == "euler":
        q = random_euler_pose(rng, params.rail_min, params.rail_max)
        return np.concatenate([q, rng.normal(scale=2.0, size=7)])
    return robot.state_from_rotation(random_rotation(rng), rng.uniform(-2, 2, 2),
                                     rng.uniform(params.rail_min, params.rail_max, 4),
                                     rng.normal(scale=2.0, size=3), rng.normal(scale=2.0, size=4))


def velocity_split(robot):
    """Indices of the coordinates and of the independent velocities in the state."""
    nv = 7
    return list(range(robot.nx - nv)), list(range(robot.nx - nv, robot.nx))


# -- energy ----------------------------------------------------------------------------------
@pytest.mark.parametrize("orientation", ORIENTATIONS)
def test_energy__conserved_on_paper_case_with_free_masses(orientation):
    robot = SphereRobot(RobotParams.paper(), orientation)
    x0 = robot.state_from_euler(PAPER_Q, PAPER_RATES)
    t = np.linspace(0.0, 10.0, 201)
    X = integrate_f(robot, x0, np.zeros(4), t, tol=1e-10)
    E = eval_rows(robot.energy, X).ravel()
    assert E[0] == pytest.approx(99.683, abs=1e-3)  # docs/physics.md, section 3: 99.683 J
    drift = np.abs(E - E[0]).max() / abs(E[0])
    assert drift <= 1e-8, f"relative energy drift {drift:.3g}"
    xy = X[-1, [robot.index("x"), robot.index("y")]]
    np.testing.assert_allclose(xy, PAPER_END, atol=1e-3)


@pytest.mark.parametrize("orientation", ORIENTATIONS)
@pytest.mark.parametrize("params", [RobotParams.paper(), DAMPED], ids=["undamped", "damped"])
def test_energy_rate__equals_motor_power_minus_damping_losses(orientation, params):
    robot = SphereRobot(params, orientation)
    x = ca.SX.sym("x", robot.nx)
    u = ca.SX.sym("u", robot.nu)
    edot = ca.Function("edot", [x, u], [ca.jtimes(robot.energy(x), x, robot.f(x, u))])
    rng = np.random.default_rng(20)
    p = params
    dd_idx = robot.rail_rate_indices
    xy_idx = [robot.index("x"), robot.index("y")]
    for _ in range(20):
        xs = random_state(robot, rng, p)
        tau = rng.normal(scale=2.0, size=4)
        xdot = np.array(robot.f(xs, tau), dtype=float).ravel()
        dd, v = xs[dd_idx], xdot[xy_idx]
        power = tau @ dd / p.pulley_radius
        losses = p.motor_damping / p.pulley_radius**2 * dd @ dd + p.rolling_damping * v @ v
        got = float(edot(xs, tau))
        scale = abs(power) + losses + 1.0
        assert abs(got - (power - losses)) <= 1e-11 * scale, (got, power, losses)
        # and with no torque and no damping the energy is constant
    if p.motor_damping == 0 and p.rolling_damping == 0:
        for _ in range(10):
            xs = random_state(robot, rng, p)
            assert abs(float(edot(xs, np.zeros(4)))) <= 1e-11 * (1 + float(robot.energy(xs)))


# -- equal masses -----------------------------------------------------------------------------
@pytest.mark.parametrize("orientation", ORIENTATIONS)
def test_centre_of_mass__is_at_centre_for_equal_distances(orientation):
    p = RobotParams.paper()
    robot = SphereRobot(p, orientation)
    rng = np.random.default_rng(30)
    for _ in range(10):
        xs = random_state(robot, rng, p)
        dval = rng.uniform(p.rail_min, p.rail_max)
        xs[robot.rail_indices] = dval
        pm = np.array(robot.mass_positions(xs), dtype=float)
        centre = np.array([xs[robot.index("x")], xs[robot.index("y")], 0.0])
        com = (p.shell_mass * centre + p.moving_mass * pm.sum(axis=1)) / p.total_mass
        np.testing.assert_allclose(com, centre, atol=1e-14)
        # each mass at d from the centre
        np.testing.assert_allclose(np.linalg.norm(pm - centre[:, None], axis=0), dval, atol=1e-14)


def _constant_velocity_start(orientation, rng):
    robot = SphereRobot(RobotParams.paper(), orientation)
    if orientation == "euler":
        # Rail 1 horizontal along -y (theta = pi/2, phi = 0), turning about itself: theta stays
        # at pi/2, away from the Euler singularity.
        rot = euler_rotation_np(0.0, np.pi / 2, 0.3)
        w_world = np.array([0.0, -2.0, 0.0])
    else:
        rot = random_rotation(rng)
        w_world = rng.normal(scale=2.0, size=3)  # any axis, spin included
    x0 = robot.state_from_rotation(rot, (0.5, -0.2), [0.6] * 4, rot.T @ w_world, np.zeros(4))
    return robot, x0


@pytest.mark.parametrize("orientation", ORIENTATIONS)
def test_equal_held_masses__roll_at_constant_velocity(orientation):
    robot, x0 = _constant_velocity_start(orientation, np.random.default_rng(31))
    t = np.linspace(0.0, 5.0, 51)
    res = simulate(robot, x0, "hold", t, rtol=1e-12, atol=1e-12)
    assert res.stop_reason is None
    taus = res.tau
    V = np.array([np.array(robot.f(xk, uk), dtype=float).ravel()[[robot.index("x"),
                                                                  robot.index("y")]]
                  for xk, uk in zip(res.x, taus)])
    assert np.abs(V[0]).max() > 0.5  # it does roll
    np.testing.assert_allclose(V, np.tile(V[0], (t.size, 1)), rtol=0, atol=1e-8)
    np.testing.assert_allclose(res.position, res.position[0] + np.outer(t, V[0]), rtol=0,
                               atol=1e-8)
    # the held masses stay put
    np.testing.assert_allclose(res.x[:, robot.rail_indices], 0.6, atol=1e-9)


# -- small rocking -----------------------------------------------------------------------------
def rocking_period(params, l):
    p = params
    I_s = p.shell_inertia[0]
    R, M, m = p.radius, p.shell_mass, p.moving_mass
    omega2 = m * p.gravity * l / (I_s + M * R**2 + 3 * m * R**2 + m * (R - l) ** 2)
    return 2 * np.pi / np.sqrt(omega2)


def measured_rocking_period(robot, rot, rail, l):
    """Period of a small roll (masses held) from the zero crossings of y(t)."""
    T = rocking_period(robot.params, l)
    d = np.zeros(4)
    d[rail] = l
    u_down = rot @ rail_directions()[:, rail]
    np.testing.assert_allclose(u_down, [0, 0, -1], atol=1e-12)  # the loaded rail points down
    w0 = rot.T @ np.array([1e-3, 0.0, 0.0])  # small push about world x: rolls along y
    x0 = robot.state_from_rotation(rot, (0.0, 0.0), d, w0, np.zeros(4))
    t = np.linspace(0.0, 2.2 * T, 1001)
    res = simulate(robot, x0, "hold", t, rtol=1e-12, atol=1e-12)
    assert res.stop_reason is None
    y = res.position[:, 1]
    assert 1e-4 < np.abs(y).max() < 1e-2  # a small oscillation
    roots = CubicSpline(t, y).roots(extrapolate=False)
    assert roots.size >= 4
    half = np.polyfit(np.arange(roots.size), roots, 1)[0]
    return 2 * half, T


@pytest.mark.parametrize("l", [0.3, 0.8])
def test_small_rocking__period_matches_pendulum_formula_euler_rail2_down(l):
    robot = SphereRobot(RobotParams.paper(), "euler")
    # R_WB u2 = -e_z: k = R^T e_z = (s_th s_psi, s_th c_psi, c_th) = -u2 = (-2 sqrt2/3, 0, 1/3).
    rot = euler_rotation_np(0.0, np.arccos(1.0 / 3.0), -np.pi / 2)
    measured, expected = measured_rocking_period(robot, rot, rail=1, l=l)
    assert measured == pytest.approx(expected, rel=1e-3)


# -- mass matrix -----------------------------------------------------------------------------
def _mass_matrix_function(robot):
    """Hessian of the energy wrt the seven independent velocities (U does not depend on them)."""
    pos_idx, vel_idx = velocity_split(robot)
    qs = ca.SX.sym("q", len(pos_idx))
    vs = ca.SX.sym("v", len(vel_idx))
    x = ca.vertcat(qs, vs)
    e = robot.energy(x)
    return ca.Function("H", [x], [ca.hessian(e, vs)[0]]), pos_idx, vel_idx


@pytest.mark.parametrize("orientation", ORIENTATIONS)
def test_mass_matrix__is_symmetric_positive_definite_and_kinetic_energy_quadratic(orientation):
    p = DAMPED
    robot = SphereRobot(p, orientation)
    Hf, _pos_idx, vel_idx = _mass_matrix_function(robot)
    rng = np.random.default_rng(40)
    for _ in range(20):
        xs = random_state(robot, rng, p)
        H = np.array(Hf(xs), dtype=float)
        np.testing.assert_allclose(H, H.T, rtol=0, atol=1e-13)
        assert np.linalg.eigvalsh(H).min() > 1e-6
        # K = 1/2 v^T H v exactly: no velocity-linear term, energy at rest is U
        x_rest = xs.copy()
        x_rest[vel_idx] = 0
        v = xs[vel_idx]
        K = float(robot.energy(xs)) - float(robot.energy(x_rest))
        assert K == pytest.approx(0.5 * v @ H @ v, rel=1e-12)
        # f's torque response is H^-1 [0; I/r]: the same mass matrix drives the dynamics
        x = ca.SX.sym("x", robot.nx)
        u = ca.SX.sym("u", robot.nu)
        J = np.array(ca.Function("J", [x, u], [ca.jacobian(robot.f(x, u)[vel_idx], u)])(
            xs, np.zeros(4)), dtype=float)
        B = np.vstack([np.zeros((3, 4)), np.eye(4) / p.pulley_radius])
        np.testing.assert_allclose(H @ J, B, rtol=0, atol=1e-10)


def test_mass_matrix__equals_reference_reduced_by_rolling():
    """``T^T M9 T`` with ``T`` the map of the 7 Euler speeds to the 9 ``qdot`` by rolling."""
    p = DAMPED
    robot = SphereRobot(p, "euler")
    ref = LagrangeReference(RefParams.from_robot_params(p))
    Hf, _, _ = _mass_matrix_function(robot)
    rng = np.random.default_rng(41)
    for _ in range(20):
        xs = random_state(robot, rng, p)
        q = xs[:9]
        T = np.zeros((9, 7))
        T[0:3, 0:3] = np.eye(3)
        T[5:9, 3:7] = np.eye(4)
        for j in range(3):
            e = np.zeros(3)
            e[j] = 1
            T[3:5, j] = ref.rolling_velocity(q, e)
        M_ref = T.T @ ref.mass_matrix(q) @ T
        np.testing.assert_allclose(np.array(Hf(xs)), M_ref, rtol=0,
                                   atol=1e-12 * np.abs(M_ref).max())


# -- rolling along a run ------------------------------------------------------------------------
def test_rolling_residual__at_rounding_level_along_figure4_held_run():
    """Figure 4 (PHYSICS item 5b): mass 1 at d = R held, 10 s. Residual by the reference's own
    constraint ``A(q) qdot`` with the model's (x, y) rates, and the model's residual."""
    p = RobotParams.paper()
    robot = SphereRobot(p, "euler")
    ref = LagrangeReference(RefParams.from_robot_params(p))
    x0 = robot.state_from_euler(PAPER_Q, PAPER_RATES)
    t = np.linspace(0.0, 10.0, 201)
    res = simulate(robot, x0, "hold", t, rtol=1e-12, atol=1e-12)
    assert res.stop_reason is None
    assert res.max_rolling_residual <= 1e-10
    worst = 0.0
    for xk, uk in zip(res.x, res.tau):
        xdot = np.array(robot.f(xk, uk), dtype=float).ravel()
        qdot = np.concatenate([xk[9:12], xdot[3:5], xk[12:16]])
        worst = max(worst, np.abs(np.array(ref.constraint(xk[:9], qdot))).max())
    assert worst <= 1e-10
    # held masses do no work: energy constant; the masses stay put
    assert res.energy_drift <= 1e-8
    np.testing.assert_allclose(res.x[:, robot.rail_indices], [[1.0, 0, 0, 0]] * t.size,
                               atol=1e-9)
    # it really rolls (PHYSICS: the sphere rolls on its side)
    assert np.linalg.norm(res.position[-1]) > 10.0


# -- eq. (33) and Figure 4 as printed (PHYSICS items 5 and 5b) ------------------------------------
def test_paper_eq33_start__is_made_rolling_consistent_with_a_warning():
    from sphererobot import RollingConsistencyWarning

    robot = SphereRobot(RobotParams.paper(), "euler")
    qdot_printed = [0.0, -2 * np.pi, 2 * np.pi, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]  # xdot = ydot = 0
    with pytest.warns(RollingConsistencyWarning):
        x = robot.state_from_generalized(PAPER_Q, qdot_printed)
    np.testing.assert_allclose(x, robot.state_from_euler(PAPER_Q, PAPER_RATES), atol=0)
    xdot = np.array(robot.f(x, np.zeros(4)), dtype=float).ravel()
    np.testing.assert_allclose(xdot[3:5], [-2 * np.pi, 2 * np.pi], atol=1e-12)  # item 5
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error", RollingConsistencyWarning)
        robot.state_from_generalized(PAPER_Q, [0, -2 * np.pi, 2 * np.pi, -2 * np.pi, 2 * np.pi,
                                               0, 0, 0, 0])


def test_free_masses__mass1_passes_the_shell_within_a_tenth_of_a_second():
    """With tau = 0 the masses are free (item 5b): mass 1, starting at d = R, moves outward."""
    robot = SphereRobot(RobotParams.paper(), "euler")
    x0 = robot.state_from_euler(PAPER_Q, PAPER_RATES)
    t = np.linspace(0.0, 0.1, 11)
    X = integrate_f(robot, x0, np.zeros(4), t, tol=1e-10)
    assert X[-1, robot.index("d1")] > robot.params.radius
    res = simulate(robot, x0, np.zeros(4), t)
    assert res.stop_reason is not None and "mass 1" in res.stop_reason
    assert res.t[-1] < 0.1
